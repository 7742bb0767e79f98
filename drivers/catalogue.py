"""Drivers by name, for the command line and the batch runner."""

from __future__ import annotations

from collections.abc import Callable

from drivers.base import Driver
from drivers.learned import Sb3Driver
from drivers.preview import PreviewDriver
from drivers.scripted import (
    HandsOffDriver,
    LaneChangeDriver,
    TorqueStepDriver,
    TransitionDriver,
    WeaveDriver,
)
from sbw_eval.errors import ParameterError

DRIVERS: dict[str, Callable[[float], Driver]] = {
    "weave": lambda dt: WeaveDriver(decision_dt_s=dt),
    "transition": lambda dt: TransitionDriver(decision_dt_s=dt),
    "hands-off": lambda dt: HandsOffDriver(decision_dt_s=dt),
    "step": lambda dt: TorqueStepDriver(decision_dt_s=dt),
    "lane-change": lambda dt: LaneChangeDriver(decision_dt_s=dt),
    "model-based": lambda dt: PreviewDriver(decision_dt_s=dt),
}
"""Constructors by name, each taking the decision period [s]."""

POLICY_PREFIX = "policy:"
"""``policy:PATH`` names a PPO model saved by :mod:`drivers.train` (a zip file)."""


def make_driver(name: str, decision_dt_s: float = 0.02) -> Driver:
    """A driver by name.

    Parameters
    ----------
    name
        A key of :data:`DRIVERS`, or ``policy:PATH`` for a saved
        Stable-Baselines3 PPO model (:meth:`drivers.learned.Sb3Driver.load`).
    decision_dt_s
        Time between decisions [s]; a learned policy ignores it (it acts at
        the rate it was trained at).

    Raises
    ------
    ParameterError
        For an unknown name (field ``driver``) or a missing or unreadable
        policy file (field ``path``).
    """
    if name.startswith(POLICY_PREFIX):
        path = name[len(POLICY_PREFIX) :]
        if not path:
            raise ParameterError("driver", f"{POLICY_PREFIX}PATH needs a path, got {name!r}")
        return Sb3Driver.load(path)
    try:
        return DRIVERS[name](decision_dt_s)
    except KeyError:
        raise ParameterError(
            "driver", f"must be one of {sorted(DRIVERS)} or {POLICY_PREFIX}PATH, got {name!r}"
        ) from None
