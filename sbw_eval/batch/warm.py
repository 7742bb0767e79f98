"""Loads the compiled code in the local engine's fork server before it forks any worker.

The fork server (:func:`sbw_eval.batch.pool.start_method`) imports the
modules of :data:`sbw_eval.batch.compiled.PRELOAD_MODULES`, this one last;
importing it runs :func:`~sbw_eval.batch.compiled.compile_before_fan_out`
once, so that every worker forked afterwards inherits the compiled
functions instead of each loading them from numba's disk cache (about
0.4 s of CPU per worker), and a cold cache is compiled once, not by every
worker at the same time.  Nothing else imports this module.  Should the
warm-up fail, the server goes on without it: the workers load (or compile)
the code themselves, and a run that cannot is recorded with its error.
"""

from __future__ import annotations

import contextlib

from sbw_eval.batch.compiled import compile_before_fan_out

with contextlib.suppress(Exception):  # left to the runs, which record what fails
    compile_before_fan_out()
