"""Kill a local Ray cluster once the batch process that started it is gone.

Run as ``python -m sbw_eval.batch.reaper PARENT PID...`` in a session of its
own (:func:`sbw_eval.batch.ray_engine.start_ray_reaper`): it waits until the
batch process ``PARENT`` has exited (or is a zombie), then SIGKILLs those of
the given processes that still exist and are still Ray's (their command line
names Ray, so a reused process id is left alone).  After a normal
``ray.shutdown()`` it finds them gone and exits.  Imports nothing heavy.
"""

from __future__ import annotations

import os
import signal
import sys
import time

POLL_S = 0.2
"""How often the batch process is looked at [s]."""


def gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (no ``/proc`` entry, or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


def kill_if_ray(pid: int) -> bool:
    """SIGKILL ``pid`` if its command line names Ray; whether it was sent."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            if b"ray" not in f.read():
                return False
        os.kill(pid, signal.SIGKILL)
    except OSError:
        return False
    return True


def main(argv: list[str]) -> int:
    """Wait for ``argv[0]`` (the batch process), then kill the Ray processes ``argv[1:]``."""
    parent, pids = int(argv[0]), [int(p) for p in argv[1:]]
    while not gone(parent):
        time.sleep(POLL_S)
    for pid in pids:
        kill_if_ray(pid)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
