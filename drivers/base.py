"""The driver interface: anything with ``reset(seed)`` and ``act(obs, info) → N·m``.

A driver reads the observation vector of :mod:`envs.observation` (and, if it
wants, the env's ``info``) once per decision and returns the torque it
applies to the hand wheel [N·m].  Environments take actions normalised to
[-1, 1]; :func:`to_action` scales a torque by the env's ``max_torque_nm``.
"""

from __future__ import annotations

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
    """The env action for a torque: ``torque / max_torque`` clipped to [-1, 1]."""
    if not np.isfinite(torque_nm):
        raise ParameterError("torque_nm", f"must be finite, got {torque_nm}")
    return np.array([np.clip(torque_nm / max_torque_nm, -1.0, 1.0)], dtype=np.float32)
