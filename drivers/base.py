"""The driver interface: anything with ``reset(seed)`` and ``act(obs, info) → N·m``.

A driver reads the observation vector of :mod:`envs.observation` (and, if it
wants, the env's ``info``) once per decision and returns the torque it
applies to the hand wheel [N·m].  Environments take actions normalised to
[-1, 1]; :func:`to_action` scales a torque by the env's ``max_torque_nm``.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sbw_eval.errors import ParameterError


@runtime_checkable
class Driver(Protocol):
    """A hand-wheel torque agent."""

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (clear internal state; seed any randomness)."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque for this decision [N·m]."""


def to_action(torque_nm: float, max_torque_nm: float) -> np.ndarray:
    """The env action for a torque: ``torque / max_torque`` clipped to [-1, 1].

    Called once per decision: plain float arithmetic (the value of
    ``np.clip`` for a finite float, without numpy's scalar dispatch).
    """
    if not math.isfinite(torque_nm):
        raise ParameterError("torque_nm", f"must be finite, got {torque_nm}")
    return np.array([min(1.0, max(-1.0, torque_nm / max_torque_nm))], dtype=np.float32)
