"""Drivers by name, for the command line and the batch runner."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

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

DRIVERS: dict[str, Callable[..., Driver]] = {
    "weave": WeaveDriver,
    "transition": TransitionDriver,
    "hands-off": HandsOffDriver,
    "step": TorqueStepDriver,
    "lane-change": LaneChangeDriver,
    "model-based": PreviewDriver,
}
"""Driver classes by name; each takes ``decision_dt_s`` and its own keyword parameters."""

POLICY_PREFIX = "policy:"
"""``policy:PATH`` names a PPO model saved by :mod:`drivers.train` (a zip file)."""


def driver_parameters(name: str) -> tuple[str, ...]:
    """Keyword parameters a named driver accepts (besides ``decision_dt_s`` and ``arm``)."""
    try:
        sig = inspect.signature(DRIVERS[name])
    except KeyError:
        raise ParameterError(
            "driver", f"must be one of {sorted(DRIVERS)} or {POLICY_PREFIX}PATH, got {name!r}"
        ) from None
    return tuple(p for p in sig.parameters if p not in ("decision_dt_s", "arm", "vehicle"))


def make_driver(name: str, decision_dt_s: float = 0.02, **params: Any) -> Driver:
    """A driver by name.

    Parameters
    ----------
    name
        A key of :data:`DRIVERS`, or ``policy:PATH`` for a saved
        Stable-Baselines3 PPO model (:meth:`drivers.learned.Sb3Driver.load`).
    decision_dt_s
        Time between decisions [s]; a learned policy ignores it (it acts at
        the rate it was trained at).
    **params
        Constructor parameters of the driver (:func:`driver_parameters`);
        unknown names raise.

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
        if params:
            raise ParameterError("driver.params", f"a policy takes no parameters, got {params}")
        return Sb3Driver.load(path)
    allowed = driver_parameters(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ParameterError(
            "driver.params", f"unknown for {name!r}: {unknown}; allowed {list(allowed)}"
        )
    return DRIVERS[name](decision_dt_s=decision_dt_s, **params)


def lets_go_of_the_wheel(driver: Driver) -> bool:
    """Whether a driver releases the wheel (then no passive hand damping belongs in the loop)."""
    return isinstance(driver, HandsOffDriver)
