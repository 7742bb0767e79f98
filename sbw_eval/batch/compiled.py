"""numba's compiled code for the batch: a cache kept in step with its sources, warmed once.

:func:`refresh_numba_cache` drops numba's on-disk cache when any compiled
source changed (numba itself only looks at a function's own file), and
:func:`compile_before_fan_out` compiles (or loads) every per-decision
compiled function once, before the workers start: in the fork server
(:mod:`sbw_eval.batch.warm`, :data:`PRELOAD_MODULES`) or, for spawned
workers, in the batch process.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from sbw_eval.batch.files import write_text

COMPILED_SOURCE_DIRS = ("sbw_eval/stack", "envs", "sbw_eval/metrics")
"""Packages (relative to the repository root) whose functions numba compiles and caches
(the scorer's storage search calls :mod:`sbw_eval.stack.energy`'s loop: another file)."""

_ROOT = Path(__file__).resolve().parents[2]
_STAMP = _ROOT / "sbw_eval" / "__pycache__" / "numba_sources.sha256"


def compiled_sources_digest(root: Path = _ROOT) -> str:
    """SHA-256 over the path and text of every source file of :data:`COMPILED_SOURCE_DIRS`."""
    digest = hashlib.sha256()
    for folder in COMPILED_SOURCE_DIRS:
        for path in sorted((root / folder).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def refresh_numba_cache(root: Path = _ROOT, stamp: Path = _STAMP) -> bool:
    """Drop numba's on-disk cache of the compiled packages when any of their sources changed.

    numba keys a cached function on its own file only: an edit to a
    function it calls in another file leaves the cache in use, stale.  The
    digest of all the compiled sources (:func:`compiled_sources_digest`) is
    kept in a stamp file; when it differs, every ``*.nbi``/``*.nbc`` file under
    the packages' ``__pycache__`` folders is deleted and the code recompiles.

    Returns
    -------
    bool
        Whether the cache was dropped.
    """
    digest = compiled_sources_digest(root)
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass
    for folder in COMPILED_SOURCE_DIRS:
        for pattern in ("*.nbi", "*.nbc"):
            for path in (root / folder).rglob(f"__pycache__/{pattern}"):
                path.unlink(missing_ok=True)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    write_text(stamp, digest + "\n")  # atomic: a concurrent batch reads the old or the new stamp
    return True


def compile_before_fan_out() -> None:
    """Compile (or load) every per-decision compiled function once, in this process.

    Runs a 0.1 s own-road episode over gravel (the serial kernel, its state
    set-up, the env glue, the running truth, the gravel filter), the SUMO
    lane helpers and the scorer's compiled loops (the zero-phase filter, the
    storage search).  Run by the fork server (:mod:`sbw_eval.batch.warm`), whose
    workers inherit the code; before spawned workers, so that they find
    numba's disk cache warm and load the code instead of all compiling it at
    once.  numba writes a cache file under a temporary name and renames it,
    so workers that do compile something concurrently never read a torn file.
    """
    import numpy as np

    from envs.road_env import SbwRoadEnv
    from envs.road_geometry import RoadSpec
    from envs.sumo_net import compile_lane_helpers

    road = RoadSpec(segments=((1.0, "gravel"), (1.0, "curb"), (1600.0, "dry")))
    env = SbwRoadEnv(road=road, duration_s=0.1)
    env.reset(seed=0)
    zero = np.zeros(1, dtype=np.float32)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(zero)
        done = term or trunc
    compile_lane_helpers()
    _compile_scorer()


def _compile_scorer() -> None:
    """Compile (or load) the segment scorer's loops on a few samples."""
    import numpy as np
    from scipy import signal as sps

    from sbw_eval.metrics.feel import zero_phase_filter
    from sbw_eval.metrics.segments import _min_quadratic_storage

    sos = sps.butter(2, 0.1, output="sos")
    zero_phase_filter(sos, sps.sosfilt_zi(sos), np.linspace(0.0, 1.0, 8), 3)
    ramp = np.linspace(0.0, 1.0, 4)
    _min_quadratic_storage(ramp, ramp, 1.0)


PRELOAD_MODULES = (
    "sbw_eval.batch.engine",
    "sbw_eval.batch.task",
    "sbw_eval.batch.runner",
    "sbw_eval.history",
    "sbw_eval.metrics.segments",
    "scenarios.adapters",
    "scenarios.schema",
    "envs.road_env",
    "envs.highway",
    "envs.sumo_env",
    "sbw_eval.batch.warm",
)
"""Modules the fork server imports before it forks workers: what a run imports, every env,
and :mod:`sbw_eval.batch.warm` (the compiled code)."""
