"""Paths and helpers that test modules need at import time (fixtures are in ``conftest.py``).

The repository root is found from this file, once, so a test file can move to
another folder of ``tests/`` without counting ``Path(__file__).parents``.
"""

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The repository root (the folder holding ``pyproject.toml``)."""

SWEEPS = REPO_ROOT / "scenarios" / "sweeps"
CATALOGUE = REPO_ROOT / "scenarios" / "catalogue"
SMOKE_SWEEP = SWEEPS / "smoke.toml"
"""The smoke sweep: 8 runs, two surfaces, two controllers, two envs."""

SUBPROCESS_ENV = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
"""The environment of a child ``python -m sbw_eval.cli …``: this checkout first on its path."""


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (exited, not yet reaped); Linux."""
    try:
        stat = (Path("/proc") / str(pid) / "stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # the state follows the command's ")"
