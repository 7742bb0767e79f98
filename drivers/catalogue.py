"""Drivers by name, for the command line and the batch runner."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.base import Driver
from drivers.learned import PolicyDriver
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
"""``policy:PATH`` names a policy bundle (:mod:`drivers.bundle`: data, never pickles)."""

TORCH_PREFIX = "torch:"
"""``torch:PATH`` names a TorchScript file: a program, so refused, naming the import command."""

LEARNED = "learned"
"""The shipped learned driver: the bundle :data:`LEARNED_BUNDLE` (README: how it was trained)."""

LEARNED_BUNDLE = Path(__file__).resolve().parent / "models" / "learned"
"""Folder of the shipped bundle (package data)."""

NAMES = (*DRIVERS, LEARNED)
"""Every driver name (besides ``policy:PATH`` and ``torch:PATH``)."""


def is_policy_name(name: str) -> bool:
    """Whether a driver name reads a policy from disk (``learned``, ``policy:``, ``torch:``)."""
    return name == LEARNED or name.startswith((POLICY_PREFIX, TORCH_PREFIX))


def policy_path(name: str) -> Path | None:
    """The file or folder a policy driver name reads (``None`` for other drivers)."""
    if name == LEARNED:
        return LEARNED_BUNDLE
    for prefix in (POLICY_PREFIX, TORCH_PREFIX):
        if name.startswith(prefix):
            return Path(name[len(prefix) :])
    return None


def with_base(name: str, base: Path) -> str:
    """The driver name with a relative policy path resolved against ``base``."""
    for prefix in (POLICY_PREFIX, TORCH_PREFIX):
        if name.startswith(prefix):
            path = Path(name[len(prefix) :])
            if name[len(prefix) :] and not path.is_absolute():
                return prefix + str((base / path).resolve())
    return name


def driver_parameters(name: str) -> tuple[str, ...]:
    """Keyword parameters a named driver accepts (besides ``decision_dt_s`` and ``arm``)."""
    if is_policy_name(name):
        return ()
    try:
        return _keyword_parameters(DRIVERS[name])
    except KeyError:
        raise ParameterError(
            "driver",
            f"must be one of {sorted(NAMES)}, {POLICY_PREFIX}PATH or {TORCH_PREFIX}PATH, "
            f"got {name!r}",
        ) from None


@functools.cache
def _keyword_parameters(driver: Callable[..., Driver]) -> tuple[str, ...]:
    """The keyword parameters of a driver class (or callable), read from its signature once.

    All but ``decision_dt_s``, ``arm`` and ``vehicle``.  Kept per class:
    ``inspect.signature`` is dear, and a batch makes a driver every run.
    """
    sig = inspect.signature(driver)
    return tuple(p for p in sig.parameters if p not in ("decision_dt_s", "arm", "vehicle"))


def make_driver(name: str, decision_dt_s: float = 0.02, **params: Any) -> Driver:
    """A driver by name.

    Parameters
    ----------
    name
        A key of :data:`DRIVERS`; ``learned`` (the shipped bundle);
        ``policy:PATH`` for a policy bundle
        (:func:`drivers.bundle.load_policy`).  ``torch:PATH`` (a TorchScript
        file) is refused: TorchScript is a program; ``sbw-eval bundle import
        PATH --out DIR --trust-pickle`` converts a plain one into a bundle.
    decision_dt_s
        Time between decisions [s]; a learned policy ignores it (it acts at
        the rate it was trained at).
    **params
        Constructor parameters of the driver (:func:`driver_parameters`);
        unknown names raise.

    Raises
    ------
    ParameterError
        For an unknown name (field ``driver``), a missing or unreadable
        policy file (field ``path``), a pickle-bearing path or TorchScript
        file (field ``policy``) or a policy whose observation does not match
        (field ``observation``).
    ConfigFileError
        A bundle file with bad content (names the file and key).
    """
    path = policy_path(name)
    if path is not None:
        if not str(path) or str(path) == ".":
            raise ParameterError("driver", f"{name.split(':')[0]}:PATH needs a path, got {name!r}")
        if params:
            raise ParameterError("driver.params", f"a policy takes no parameters, got {params}")
        from drivers.bundle import load_policy, load_torch_policy

        if name.startswith(TORCH_PREFIX):
            return PolicyDriver(load_torch_policy(path))  # refused: no trust from a name
        return PolicyDriver(load_policy(path))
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
