"""``reset(options=...)`` of the environments: one parser for the shared keys."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from sbw_eval.errors import ParameterError
from sbw_eval.validation import in_range

SPEED_RANGE_KPH = (10.0, 200.0)
"""Allowed ``speed_kph`` [km/h]."""


def parse_reset_options(
    options: Mapping[str, Any] | None,
    allowed: Iterable[str],
    default_speed_kph: float | None,
    speed_range_kph: tuple[float, float] = SPEED_RANGE_KPH,
) -> tuple[dict[str, Any], float | None, float]:
    """Validate reset options: ``(options, speed_kph, theta_init_rad)``.

    Parameters
    ----------
    options
        What the caller passed (``None`` for none).
    allowed
        Keys the environment accepts; others raise naming them.
    default_speed_kph
        Speed when ``speed_kph`` is not given (``None``: keep the env's own).
    speed_range_kph
        Allowed speed range [km/h].

    Raises
    ------
    ParameterError
        Options that are not a mapping, an unknown key, a speed outside the
        range or an initial hand-wheel angle outside ±1 rad.
    """
    if options is not None and not isinstance(options, Mapping):
        raise ParameterError(
            "options", f"must be a mapping (dict) or None, got {type(options).__name__}"
        )
    opts = dict(options or {})
    keys = list(allowed)
    unknown = set(opts) - set(keys)
    if unknown:
        raise ParameterError("options", f"unknown key(s) {sorted(unknown)}; allowed {keys}")
    speed = opts.get("speed_kph", default_speed_kph)
    if speed is not None:
        speed = in_range("options.speed_kph", speed, *speed_range_kph)
    theta0 = in_range("options.theta_init_rad", opts.get("theta_init_rad", 0.0), -1.0, 1.0)
    return opts, speed, theta0
