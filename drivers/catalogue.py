"""Drivers by name, for the command line and the batch runner."""

from __future__ import annotations

from collections.abc import Callable

from drivers.base import Driver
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


def make_driver(name: str, decision_dt_s: float = 0.02) -> Driver:
    """A driver by name (see :data:`DRIVERS`)."""
    try:
        return DRIVERS[name](decision_dt_s)
    except KeyError:
        raise ParameterError("driver", f"must be one of {sorted(DRIVERS)}, got {name!r}") from None
