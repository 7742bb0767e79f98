"""Weave, then straight: the estimate and the rendering once there is nothing to identify.

The studies' 0.3 g weave (:mod:`sbw_eval.studies.road_estimate`) for
``weave_s``, stopped at a zero crossing, then a straight of ``straight_s``
with the hand wheel near the centre: either held exactly at zero, or
(``lane_keeping_deg`` > 0) with the small corrections of a driver keeping a
lane, a slow random steer of that RMS at the hand wheel (band-limited noise
below :data:`LANE_KEEPING_HZ`, drawn from an explicit generator).  A straight
carries no information about the road (its rack excitation is far below the
identifiability threshold, :mod:`sbw_eval.metrics.identifiability`); the
estimate and the rendering should hold what the weave left them
(:class:`sbw_eval.stack.estimator.EstimatorParams`' excitation gate).

``python -m sbw_eval.studies.weave_straight`` prints the gate on and off for
dry at 35 km/h and snow at 110 km/h.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sbw_eval.stack.simulate import SbwInputs, simulate
from sbw_eval.studies.road_estimate import WEAVE_HZ, study_config, weave_amplitude_rad
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range, non_negative

LANE_KEEPING_HZ = 0.5
"""Upper edge of the lane-keeping corrections' band [Hz]."""
SETTLE_S = 0.0
"""Default time after the weave stops from which the move is measured [s]: from the stop."""


@dataclass(frozen=True)
class WeaveStraightResult:
    """Outcome of :func:`run_weave_straight` (the estimate and ρ's across the stop).

    Attributes
    ----------
    at_stop
        ``Δ̂_k``, ``ρ_d``, ``ρ_f``, ``ρ_k`` when the weave stops, or ``settle_s``
        after (:func:`run_weave_straight`) [-].
    at_end
        The same at the end of the straight [-].
    max_move
        Largest ``|x(t) / x(stop) − 1|`` over the straight from then, per quantity [-].
    excited_fraction
        Share of the straight's samples with the gate open [-].
    """

    at_stop: dict[str, float]
    at_end: dict[str, float]
    max_move: dict[str, float]
    excited_fraction: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dictionary."""
        return {
            "at_stop": self.at_stop,
            "at_end": self.at_end,
            "max_move": self.max_move,
            "excited_fraction": self.excited_fraction,
        }


COLUMNS = {"stiffness_ratio": "est_stiffness_ratio", "rho_d": "rho_d", "rho_f": "rho_f",
           "rho_k": "rho_k"}  # fmt: skip
"""Quantities followed across the stop and their history columns."""


def run_weave_straight(
    surface: str = "dry",
    speed_kph: float = 35.0,
    weave_s: float = 20.0,
    straight_s: float = 60.0,
    lane_keeping_deg: float = 0.0,
    gate: bool = True,
    seed: int = 0,
    controller: str = "proposed",
    settle_s: float = SETTLE_S,
) -> WeaveStraightResult:
    """Weave for ``weave_s``, then drive straight for ``straight_s``.

    Parameters
    ----------
    surface
        Surface name (:func:`sbw_eval.surfaces.surface_mu`).
    speed_kph
        Constant speed [km/h], 10 … 200.
    weave_s
        Weave duration [s], rounded to whole half-cycles of the 0.3 Hz weave so
        that it stops at the centre, >= 5.
    straight_s
        Straight after it [s], 1 … 600.
    lane_keeping_deg
        RMS of the hand-wheel corrections on the straight [deg], 0 … 5.
    gate
        Whether the estimator's gates on information are on (off: excitation
        threshold 0 and no stick band (4.12s), the behaviour before either;
        each alone holds a straight: a hands-on straight's slow rack is
        mostly inside the stick band).
    seed
        Seed of the corrections' generator.
    controller
        Feel controller.
    settle_s
        Time after the stop at which the reference ``x(stop)`` is taken and
        from which the move is measured [s], 0 … 10 and at most half the
        straight: 0 measures from the stop, the weave's last half-cycle
        included; one excitation window (0.5 s) measures what the straight
        alone does, once the gate's window has taken in the end of the weave.
    """
    v = in_range("speed_kph", speed_kph, 10.0, 200.0) / 3.6
    half = 0.5 / WEAVE_HZ
    w = max(1, round(in_range("weave_s", weave_s, 5.0, 600.0) / half)) * half
    s = in_range("straight_s", straight_s, 1.0, 600.0)
    rms = np.deg2rad(in_range("lane_keeping_deg", lane_keeping_deg, 0.0, 5.0))
    non_negative("seed", seed)
    settle = round(in_range("settle_s", settle_s, 0.0, min(10.0, 0.5 * s)) * 1000)
    n_w, n = round(w * 1000), round((w + s) * 1000)
    t = np.arange(n) * 1e-3
    target = weave_amplitude_rad(v) * np.sin(2 * np.pi * WEAVE_HZ * t)
    target[n_w:] = 0.0
    if rms > 0.0:
        rng = np.random.default_rng(seed)
        white = rng.standard_normal(n - n_w)
        spec = np.fft.rfft(white)
        spec[np.fft.rfftfreq(white.size, 1e-3) > LANE_KEEPING_HZ] = 0.0
        slow = np.fft.irfft(spec, white.size)
        ramp = np.minimum(np.arange(slow.size) * 1e-3, 1.0)  # from the centre, over 1 s
        target[n_w:] = rms * ramp * slow / max(float(np.std(slow)), 1e-12)
    cfg = study_config(controller)
    if not gate:
        cfg = replace(
            cfg,
            estimator=replace(
                cfg.estimator,
                excitation_threshold_rad=0.0,
                stick_band_rad_s=0.0,
                stick_band_quanta=0.0,
            ),
        )
    df = simulate(
        cfg, SbwInputs(duration_s=w + s, target_angle_rad=target, speed_mps=v,
                       mu=surface_mu(surface)),
    )  # fmt: skip
    after = df.iloc[n_w + settle :]
    stop = df.iloc[n_w - 1 + settle]
    at_stop = {k: float(stop[c]) for k, c in COLUMNS.items()}
    at_end = {k: float(df[c].iloc[-1]) for k, c in COLUMNS.items()}
    max_move = {
        k: float(np.max(np.abs(after[c].to_numpy() / at_stop[k] - 1.0))) for k, c in COLUMNS.items()
    }
    exc = after["est_excitation_rad"].to_numpy()
    fraction = float(np.mean(exc >= cfg.estimator.excitation_threshold_rad))
    return WeaveStraightResult(at_stop, at_end, max_move, fraction)


def main() -> None:  # pragma: no cover - a printout for the docs
    """Print the study for the gate off and on."""
    for surface, speed, lk in (("dry", 35.0, 0.0), ("dry", 35.0, 0.5), ("snow", 110.0, 0.5)):
        for gate in (False, True):
            r = run_weave_straight(surface, speed, lane_keeping_deg=lk, gate=gate)
            print(surface, speed, f"lane keeping {lk} deg", "gate" if gate else "no gate",
                  r.to_dict())  # fmt: skip


if __name__ == "__main__":  # pragma: no cover
    main()
