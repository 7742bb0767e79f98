"""Calibration of the estimator's lateral load model ``K̄_r(v)`` on dry runs.

The linear bicycle model behind (4.3)–(4.8) ignores the pneumatic-trail
collapse of a real tyre, so on dry asphalt at a driver's lateral acceleration
the true rack stiffness is 10–20 % below it (SPEC 3.5).  As the dissertation
did for Fig. 4.2, ``A_1..A_3`` are refitted to the truth: dry weaves sized
for 0.3 g are simulated with the proposed controller's update switched off
at every speed of :data:`CALIBRATION_SPEEDS_KPH` and every frequency of
:data:`CALIBRATION_FREQUENCIES_HZ` (0.1–1.2 Hz: the load model carries the
vehicle's and the tyres' dynamics, so one static stiffness must serve every
frequency), the true rack stiffness ``K_true(v, f) = Δ_true · K̄_r(v)`` is read
from the windowed ground truth, and ``1/K = (A_1/A_3)/v² + A_2/A_3`` is fitted
by linear least squares of the **relative** error ``K_true/K̄_r − 1`` (every
speed counts alike) with ``A_1 = L²`` held over the runs up to
:data:`STIFFNESS_MAX_HZ` whose front tyre stays in its near-linear range (peak
slip at most :data:`LINEAR_RANGE_SLIP_FRACTION` of the brush tyre's sliding
slip).  Dry then reads ≈ 1 where drivers are (0.99–1.00 at 35–130 km/h up to
0.3 Hz; an unweighted fit in ``1/K`` let the low speeds dominate and read dry
1.06–1.13 at 80–130 km/h).  Why not every run: a weave of
fixed hand-wheel amplitude drives the tyre harder as it gets faster (the
yaw response lags, the slip grows: at 20 km/h and 1.2 Hz the front tyre
slides, at 35 km/h its peak slip doubles from 0.1 to 1.2 Hz), so the true
ratio falls with frequency through the trail collapse — a property of the
road and the manoeuvre that the truth reports and the estimator must follow,
not one the nominal stiffness should absorb.

The same dry weaves give the nominal **tyre damping** ``b̄_t(v)`` of
:class:`~sbw_eval.stack.lateral_load.LateralLoadModel`: per speed, the rate
coefficient of the least-squares fit of the truth regressors
``[θ̇_r, sgn(θ̇_r), K̄_r θ_d]`` (:mod:`sbw_eval.stack.truth`) to the noise-free
rack load over all the frequencies' runs after 5 s pooled
(:func:`calibrate_tyre_damping`, the runs in the near-linear range): what the
linear model with relaxation leaves of the load in phase with the rack rate
(the brush tyre's trail collapse and its nonlinear lag), over the whole band
rather than at one frequency.

The shipped constants (:data:`~sbw_eval.stack.simulate.DRY_CALIBRATED`) are
the output of :func:`calibrate` and :func:`calibrate_tyre_damping`
(``python -m sbw_eval.studies.calibration`` prints them); a slow test reruns
both.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from sbw_eval.stack.lateral_load import LateralLoadModel
from sbw_eval.stack.simulate import TYRE_DAMPING_SPEEDS_KPH, SbwConfig, simulate_batch
from sbw_eval.stack.truth import (
    DEFAULT_SIGN_DEADBAND_RAD_S,
    deadband_sign,
    half_cycle_window_s,
    windowed_stiffness_ratio,
)
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.studies.road_estimate import study_config, weave_inputs

CALIBRATION_SPEEDS_KPH = (15.0, 20.0, 35.0, 50.0, 80.0, 110.0, 130.0)
"""Speeds of the stiffness calibration runs [km/h]."""
CALIBRATION_FREQUENCIES_HZ = (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.2)
"""Weave frequencies of every calibration [Hz]."""
STIFFNESS_MAX_HZ = 0.3
"""Fastest weave of the stiffness fit [Hz] (the load dynamics carry the rest)."""
LINEAR_RANGE_SLIP_FRACTION = 0.5
"""Largest peak front slip of a calibration run, as a fraction of the brush tyre's
sliding slip ``atan(3 μ F_z / C_α)`` [-]."""
DRY_MU = 0.85
"""Friction of the calibration road (dry asphalt) [-]."""


def _linear_range(df: pd.DataFrame, vehicle: VehicleParams) -> bool:
    """Whether a run's front slip stays within the near-linear range after 5 s."""
    fz = vehicle.static_axle_loads_n()[0]
    sliding = math.atan(3.0 * DRY_MU * fz / vehicle.cornering_stiffness_front_n_per_rad)
    peak = float(df.loc[df["time_s"] >= 5.0, "alpha_front_rad"].abs().max())
    return peak <= LINEAR_RANGE_SLIP_FRACTION * sliding


def _dry_weaves(
    cfg: SbwConfig,
    speeds_kph: tuple[float, ...],
    frequencies_hz: tuple[float, ...],
    duration_s: float,
) -> list[tuple[float, float, pd.DataFrame]]:
    """``(speed, frequency, history)`` of dry 0.3 g weaves, the truth over whole half-cycles."""
    cases = [(v, f) for v in speeds_kph for f in frequencies_hz]
    runs = simulate_batch(
        [cfg] * len(cases), [weave_inputs(v, DRY_MU, duration_s, f) for v, f in cases]
    )
    out = []
    for (v, f), df in zip(cases, runs, strict=True):
        df["true_stiffness_ratio"] = windowed_stiffness_ratio(
            df["time_s"].to_numpy(), df["rack_load_nm"].to_numpy(),
            df["rack_steer_dynamic_rad"].to_numpy(), df["rack_omega_rad_s"].to_numpy(),
            df["kbar_nm_per_rad"].to_numpy(), window_s=half_cycle_window_s(f),
        )  # fmt: skip
        out.append((v, f, df))
    return out


def true_rack_stiffness(
    speeds_kph: tuple[float, ...] = CALIBRATION_SPEEDS_KPH,
    frequencies_hz: tuple[float, ...] = CALIBRATION_FREQUENCIES_HZ,
    duration_s: float = 15.0,
    vehicle: VehicleParams | None = None,
) -> np.ndarray:
    """Mean true rack stiffness [N·m/rad] of dry 0.3 g weaves, (speeds, frequencies).

    NaN for a run whose front tyre leaves the near-linear range (:func:`_linear_range`).
    """
    p = vehicle if vehicle is not None else VehicleParams()
    cfg = replace(
        study_config("proposed-no-update"), vehicle=p, load_model=LateralLoadModel.from_vehicle(p)
    )
    out = np.empty((len(speeds_kph), len(frequencies_hz)))
    for i, (_, _, df) in enumerate(_dry_weaves(cfg, speeds_kph, frequencies_hz, duration_s)):
        late = df[df["time_s"] >= 5.0]
        k = (late["true_stiffness_ratio"] * late["kbar_nm_per_rad"]).dropna()
        out.flat[i] = float(k.mean()) if _linear_range(df, p) else math.nan
    return out


def calibrate(
    vehicle: VehicleParams | None = None,
    speeds_kph: tuple[float, ...] = CALIBRATION_SPEEDS_KPH,
    frequencies_hz: tuple[float, ...] = CALIBRATION_FREQUENCIES_HZ,
) -> LateralLoadModel:
    """Fit ``A_2, A_3`` of ``K̄_r(v)`` to the dry truth of every weave, ``A_1 = L²`` held.

    The model keeps the vehicle's load dynamics (``dynamics``); the tyre-damping
    table is left empty (:func:`calibrate_tyre_damping` adds it).
    """
    p = vehicle if vehicle is not None else VehicleParams()
    freqs = tuple(f for f in frequencies_hz if f <= STIFFNESS_MAX_HZ)
    k_true = true_rack_stiffness(speeds_kph, freqs, vehicle=p).ravel()
    v = np.repeat(np.asarray(speeds_kph) / 3.6, len(freqs))
    keep = np.isfinite(k_true)
    v, k_true = v[keep], k_true[keep]
    # least squares of the relative error K_true/K̄ − 1 (rows of 1/K scaled by K_true):
    # unweighted in 1/K, the low speeds' large 1/K dominated and dry read 1.06–1.13
    # at 80–130 km/h
    x = np.column_stack((1.0 / v**2, np.ones_like(v))) * k_true[:, None]
    (slope, intercept), *_ = np.linalg.lstsq(x, np.ones_like(v), rcond=None)
    a1 = p.wheelbase_m**2
    a3 = a1 / slope
    return LateralLoadModel(a1_m2=a1, a2_s2=intercept * a3, a3_kgm2=a3, dynamics=p)


def calibrate_tyre_damping(
    base: LateralLoadModel,
    speeds_kph: tuple[float, ...] = TYRE_DAMPING_SPEEDS_KPH,
    duration_s: float = 15.0,
    frequencies_hz: tuple[float, ...] = CALIBRATION_FREQUENCIES_HZ,
) -> LateralLoadModel:
    """Fit the nominal tyre damping ``b̄_t(v)`` of ``base`` to dry 0.3 g weaves.

    Parameters
    ----------
    base
        The calibrated ``K̄_r(v)`` with its load dynamics (the stiffness column
        of the fit).
    speeds_kph
        Table speeds [km/h], ascending.
    duration_s
        Length of each run [s]; the fit uses the samples after 5 s.
    frequencies_hz
        Weave frequencies pooled at each speed [Hz].

    Returns
    -------
    LateralLoadModel
        ``base`` with the table set.
    """
    cfg = replace(study_config("proposed-no-update"), load_model=base)
    runs = _dry_weaves(cfg, speeds_kph, frequencies_hz, duration_s)
    values = []
    for j in range(len(speeds_kph)):
        rows, loads = [], []
        for _, _, df in runs[j * len(frequencies_hz) : (j + 1) * len(frequencies_hz)]:
            if not _linear_range(df, base.dynamics or VehicleParams()):
                continue
            late = (df["time_s"] >= 5.0).to_numpy()
            omega = df["rack_omega_rad_s"].to_numpy()[late]
            rows.append(
                np.column_stack(
                    (
                        omega,
                        deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S),
                        (df["kbar_nm_per_rad"] * df["rack_steer_dynamic_rad"]).to_numpy()[late],
                    )
                )
            )
            loads.append(df["rack_load_nm"].to_numpy()[late])
        coef, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(loads), rcond=None)
        values.append(float(coef[0]))
    return replace(
        base,
        tyre_damping_speeds_mps=tuple(float(v) / 3.6 for v in speeds_kph),
        tyre_damping_nms_per_rad=tuple(values),
    )


def main() -> None:
    """Print the shipped constants: ``python -m sbw_eval.studies.calibration``."""
    model = calibrate_tyre_damping(calibrate())
    print(f"a1_m2={model.a1_m2:.6g}, a2_s2={model.a2_s2:.6g}, a3_kgm2={model.a3_kgm2:.6g}")
    print("TYRE_DAMPING_NMS_PER_RAD = (")
    print("    " + ", ".join(f"{b:.4f}" for b in model.tyre_damping_nms_per_rad) + ",")
    print(")")


if __name__ == "__main__":
    main()
