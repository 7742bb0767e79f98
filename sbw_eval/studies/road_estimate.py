"""Road-condition estimation study: a constant-speed weave on one surface.

The driver's arm tracks a sinusoidal (0.3 Hz by default) hand-wheel angle whose amplitude
would give 0.3 g on dry asphalt in the linear bicycle model (SPEC 3.5: a
manoeuvre meant to reveal a wet road must excite a meaningful share of the
friction limit); a gentler or a harder weave is sized for another lateral
acceleration (``lat_acc_mps2``, ``estimate --weave-lat-acc-mps2``).  The run is
scored against the windowed ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import SimulationError
from sbw_eval.metrics.convergence import (
    ABS_BAND,
    convergence_time_s,
    rmse,
    settled_convergence_time_s,
)
from sbw_eval.metrics.feel import highpass_rms
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, simulate
from sbw_eval.stack.truth import half_cycle_window_s, windowed_stiffness_ratio
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range

WEAVE_HZ = 0.3
"""Weave frequency [Hz]."""
REFERENCE_LAT_ACC_MPS2 = 0.3 * 9.81
"""Lateral acceleration the weave amplitude is sized for, on dry [m/s²]."""
MIN_WEAVE_LAT_ACC_MPS2 = 0.1
"""Gentlest weave of the study [m/s²] (a lane-keeping correction)."""
MAX_WEAVE_LAT_ACC_MPS2 = 8.0
"""Hardest weave of the study [m/s²] (about the dry road's limit)."""
ARM_STIFFNESS_NM_PER_RAD = 30.0
"""Driver arm stiffness of the studies (a relaxed grip) [N·m/rad]."""
ARM_DAMPING_NMS_PER_RAD = 0.3
"""Driver arm damping of the studies [N·m·s/rad]."""


def study_config(controller: str = "proposed") -> SbwConfig:
    """The whole-vehicle configuration of the studies: defaults plus the study arm."""
    return SbwConfig(
        controller=controller,
        arm_stiffness_nm_per_rad=ARM_STIFFNESS_NM_PER_RAD,
        arm_damping_nms_per_rad=ARM_DAMPING_NMS_PER_RAD,
    )


def weave_amplitude_rad(
    speed_mps: float,
    vehicle: VehicleParams | None = None,
    lat_acc_mps2: float = REFERENCE_LAT_ACC_MPS2,
) -> float:
    """Hand-wheel amplitude [rad] of a weave sized for a lateral acceleration.

    Parameters
    ----------
    speed_mps
        Speed [m/s], > 0.
    vehicle
        The vehicle (its wheelbase, understeer gradient and steering ratio);
        the defaults if ``None``.
    lat_acc_mps2
        Steady-state lateral acceleration on dry the amplitude is sized for
        [m/s²] (:data:`REFERENCE_LAT_ACC_MPS2` by default).

    Notes
    -----
    The linear bicycle model's steady-state steer ``δ = (L / v² + K_us) a_y``
    times the steering ratio.
    """
    p = vehicle if vehicle is not None else VehicleParams()
    delta = (p.wheelbase_m / speed_mps**2 + p.understeer_gradient_rad_s2_per_m()) * lat_acc_mps2
    return float(p.steering_ratio * delta)


def weave_inputs(
    speed_kph: float,
    mu: float | np.ndarray,
    duration_s: float,
    weave_hz: float = WEAVE_HZ,
    lat_acc_mps2: float = REFERENCE_LAT_ACC_MPS2,
) -> SbwInputs:
    """Inputs of a constant-speed weave at ``weave_hz`` [Hz], sized by :func:`weave_amplitude_rad`.

    The amplitude does not depend on the frequency (the same hand-wheel sweep);
    ``lat_acc_mps2`` [m/s²] is the lateral acceleration it is sized for.
    """
    v = speed_kph / 3.6
    t = np.arange(round(duration_s * 1000)) * 1e-3
    amp = weave_amplitude_rad(v, lat_acc_mps2=lat_acc_mps2)
    return SbwInputs(
        duration_s=duration_s,
        target_angle_rad=amp * np.sin(2 * np.pi * weave_hz * t),
        speed_mps=v,
        mu=mu,
    )


@dataclass(frozen=True)
class EstimateResult:
    """Outcome of :func:`run_estimate`.

    Attributes
    ----------
    surface, speed_kph
        The run's surface (the one after the step, if any) and speed.
    history
        The time history (:func:`sbw_eval.stack.simulate.simulate`).
    step_s
        Time of the friction step [s], or ``None``.
    step_from
        Surface before the step, or ``None``.
    controller
        Feel controller of the run.
    rho_floor
        The update's ratio floor (for the floor fractions).
    weave_hz
        The weave's frequency [Hz].
    weave_lat_acc_mps2
        The lateral acceleration the weave's amplitude is sized for [m/s²].
    """

    surface: str
    speed_kph: float
    history: pd.DataFrame
    step_s: float | None = None
    step_from: str | None = None
    controller: str = "proposed"
    rho_floor: float = 0.3
    weave_hz: float = WEAVE_HZ
    weave_lat_acc_mps2: float = REFERENCE_LAT_ACC_MPS2

    def to_dict(self) -> dict[str, Any]:
        """The JSON contract of ``sbw-eval estimate --json``."""
        df = self.history
        t = df["time_s"].to_numpy()
        est = df["est_stiffness_ratio"].to_numpy()
        truth = df["true_stiffness_ratio"].to_numpy()
        out: dict[str, Any] = {
            "surface": self.surface,
            "speed_kph": self.speed_kph,
            "true_stiffness_ratio": _finite_or_none(float(truth[-1])),
            "estimated_stiffness_ratio": float(est[-1]),
            "convergence_time_s": _scored_or_none(settled_convergence_time_s, t, est, truth),
            "rmse": _scored_or_none(rmse, t, est, truth, start_s=5.0),
            "max_lateral_acc_mps2": float(df["ay_mps2"].abs().max()),
            "weave_hz": self.weave_hz,
            "weave_lat_acc_mps2": self.weave_lat_acc_mps2,
            "controller": self.controller,
            **relative_error(float(est[-1]), float(truth[-1])),
            **update_diagnostics(df, self.rho_floor),
        }
        if self.step_s is not None:
            before = df["time_s"] < self.step_s
            out["step_from"] = self.step_from
            out["step_s"] = self.step_s
            out["stiffness_ratio_before_step"] = float(
                df.loc[before, "est_stiffness_ratio"].iloc[-1]
            )
            out["reconvergence_time_s"] = _scored_or_none(
                settled_convergence_time_s, t, est, truth, start_s=self.step_s
            )
            # 90 % tracked: the estimate has covered 90 % of its own change across the
            # step (pre-step value → final value) and stays there
            pre = out["stiffness_ratio_before_step"]
            final = float(est[-1])
            # the band is absolute (10 % of the change): a change to a final estimate of 0
            # (a sliding tyre on ice) has a band as well
            band_abs = 0.1 * abs(pre - final)
            out["tracking_90_time_s"] = (
                convergence_time_s(
                    t, est, final, band=1e-12, abs_band=band_abs, start_s=self.step_s
                )
                if band_abs > 0
                else 0.0
            )
        return out


def _finite_or_none(value: float) -> float | None:
    """``value``, or ``None`` for NaN (JSON has no NaN)."""
    return value if math.isfinite(value) else None


def _scored_or_none(fn: Callable[..., float | None], *args: Any, **kwargs: Any) -> float | None:
    """A convergence metric, or ``None`` where the run has no known truth to score against."""
    try:
        return fn(*args, **kwargs)
    except SimulationError:
        return None


def relative_error(estimate: float, truth: float) -> dict[str, Any]:
    """``relative_error`` of the JSON contract, or ``None`` with ``relative_error_reason``.

    The error relative to the truth is reported only where the truth is known
    (a finite windowed truth: the run's end was identifiable) and at least
    :data:`~sbw_eval.metrics.convergence.ABS_BAND` in magnitude; a smaller truth
    (a tyre sliding on ice, its aligning moment gone) is zero within the
    convergence band, and an error relative to it would be a ratio of two
    roundings (as the segment table's ``estimate_error``).  ``absolute_error``
    (estimate − truth [-]) is reported whenever the truth is known.
    """
    if not math.isfinite(truth):
        return {
            "relative_error": None,
            "absolute_error": None,
            "relative_error_reason": "the truth is not identifiable at the end of the run "
            "(too little excitation or an ill-conditioned window)",
        }
    out: dict[str, Any] = {"absolute_error": estimate - truth}
    if abs(truth) < ABS_BAND:
        out["relative_error"] = None
        out["relative_error_reason"] = (
            f"|truth| = {abs(truth):.4f} is below the identifiability floor {ABS_BAND} "
            "(zero within the convergence band)"
        )
    else:
        out["relative_error"] = (estimate - truth) / truth
    return out


DIAGNOSTIC_START_S = 5.0
"""Start of the window of the floor fractions [s] (the first seconds converge)."""
HF_CORNER_HZ = 50.0
"""Lower edge of the rack-acceleration diagnostic [Hz]: the sliding-mode chatter band,
from there to the Nyquist frequency (500 Hz at 1 kHz)."""
ESTIMATE_CONTROLLERS = ("proposed", "rack-force", "position-error")
"""Controllers of the study's own figures (any controller runs, :func:`run_estimate`)."""


def update_diagnostics(df: pd.DataFrame, rho_floor: float) -> dict[str, Any]:
    """Update and rack diagnostics of a history: final ρ's and γ, floor fractions, HF rack.

    ``rho_d_floor_fraction`` and ``rho_f_floor_fraction`` are the fractions of
    the samples after :data:`DIAGNOSTIC_START_S` at the ratio floor;
    ``gamma_changes`` counts the samples at which γ differs from the sample
    before; ``rack_accel_hf_rms_rad_s2`` is the RMS of the true rack-steer
    acceleration (the backward difference of its rate) above :data:`HF_CORNER_HZ`
    (:func:`sbw_eval.metrics.feel.highpass_rms`) after :data:`DIAGNOSTIC_START_S`.
    """
    t = df["time_s"].to_numpy()
    late = t >= DIAGNOSTIC_START_S
    if not late.any():
        late = np.ones_like(t, dtype=bool)
    dt = float(t[1] - t[0]) if t.size > 1 else 1e-3
    floor = rho_floor * (1.0 + 1e-9)
    gamma = df["gamma"].to_numpy()
    accel = np.diff(df["rack_omega_rad_s"].to_numpy()) / dt
    return {
        "rho_d_final": float(df["rho_d"].iloc[-1]),
        "rho_f_final": float(df["rho_f"].iloc[-1]),
        "rho_k_final": float(df["rho_k"].iloc[-1]),
        "rho_d_floor_fraction": float((df["rho_d"].to_numpy()[late] <= floor).mean()),
        "rho_f_floor_fraction": float((df["rho_f"].to_numpy()[late] <= floor).mean()),
        "gamma_final": float(gamma[-1]),
        "gamma_changes": int(np.count_nonzero(np.diff(gamma))),
        "rack_accel_hf_rms_rad_s2": highpass_rms(accel[late[1:]], dt, HF_CORNER_HZ),
    }


MIN_WEAVE_HZ = 0.05
"""Slowest weave of the study [Hz] (a half-cycle of 10 s)."""
MAX_WEAVE_HZ = 3.0
"""Fastest weave of the study [Hz] (a driver's hands do not weave faster)."""


def _with_truth_window(df: pd.DataFrame, weave_hz: float) -> pd.DataFrame:
    """Refit the windowed truth over whole half-cycles of the weave (SPEC §3.5 trap)."""
    df["true_stiffness_ratio"] = windowed_stiffness_ratio(
        df["time_s"].to_numpy(),
        df["rack_load_nm"].to_numpy(),
        df["rack_steer_dynamic_rad"].to_numpy(),
        df["rack_omega_rad_s"].to_numpy(),
        df["kbar_nm_per_rad"].to_numpy(),
        window_s=half_cycle_window_s(weave_hz),
    )
    return df


def run_estimate(
    surface: str,
    speed_kph: float,
    duration_s: float = 30.0,
    step_from: str | None = None,
    controller: str = "proposed",
    weave_hz: float = WEAVE_HZ,
    lat_acc_mps2: float = REFERENCE_LAT_ACC_MPS2,
) -> EstimateResult:
    """Run the weave on one surface.

    Parameters
    ----------
    surface
        ``dry``, ``wet``, ``snow``, ``ice`` or ``gravel`` (its friction; the
        gravel's rack noise is left out so the estimate is read on the road
        alone).
    speed_kph
        Constant speed [km/h], 10 … 200 (no estimation below 10 km/h).
    duration_s
        Simulated time [s], ≥ 10.
    step_from
        If given, the first half of the run is on this surface and the
        friction steps to ``surface`` at half time; the result then reports
        the re-convergence time after the step (back for good within the band
        of :func:`sbw_eval.metrics.convergence.band_half_width` around the
        truth settled at the end of the run) and the time until the estimate has made 90 % of its
        change across the step.
    controller
        Any feel controller: a built-in name or ``package.module:Name``.
    weave_hz
        Weave frequency [Hz], in [:data:`MIN_WEAVE_HZ`, :data:`MAX_WEAVE_HZ`].
        The windowed truth is refitted over the whole number of half-cycles
        closest to 3 s (:func:`sbw_eval.stack.truth.half_cycle_window_s`), or
        it ripples by 1–2 % (SPEC §3.5).
    lat_acc_mps2
        Lateral acceleration on dry the weave's amplitude is sized for [m/s²], in
        [:data:`MIN_WEAVE_LAT_ACC_MPS2`, :data:`MAX_WEAVE_LAT_ACC_MPS2`]
        (:func:`weave_amplitude_rad`).
    """
    from sbw_eval.stack.controllers import resolve

    resolve(controller)  # an unknown name or a broken plug-in path is refused here
    mu = surface_mu(surface)
    v = in_range("speed_kph", speed_kph, 10.0, 200.0)
    d = in_range("duration_s", duration_s, 10.0, 600.0)
    f = in_range("weave_hz", weave_hz, MIN_WEAVE_HZ, MAX_WEAVE_HZ)
    a = in_range("weave_lat_acc_mps2", lat_acc_mps2, MIN_WEAVE_LAT_ACC_MPS2, MAX_WEAVE_LAT_ACC_MPS2)
    cfg = study_config(controller)
    floor = cfg.update.rho_floor
    if step_from is None:
        df = _with_truth_window(simulate(cfg, weave_inputs(v, mu, d, f, a)), f)
        return EstimateResult(
            surface, v, df, controller=controller, rho_floor=floor, weave_hz=f,
            weave_lat_acc_mps2=a,
        )  # fmt: skip
    mu0 = surface_mu(step_from)
    n = round(d * 1000)
    mu_path = np.where(np.arange(n) < n // 2, mu0, mu)
    df = _with_truth_window(simulate(cfg, weave_inputs(v, mu_path, d, f, a)), f)
    return EstimateResult(
        surface, v, df, step_s=(n // 2) * 1e-3, step_from=step_from,
        controller=controller, rho_floor=floor, weave_hz=f, weave_lat_acc_mps2=a,
    )  # fmt: skip
