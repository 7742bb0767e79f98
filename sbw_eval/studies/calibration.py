"""Calibration of the estimator's lateral load model ``K̄_r(v)`` on dry runs.

The linear bicycle model behind (4.3)–(4.8) ignores the pneumatic-trail
collapse of a real tyre, so on dry asphalt at a driver's lateral acceleration
the true rack stiffness is 10–20 % below it (SPEC 3.5).  As the dissertation
did for Fig. 4.2, ``A_1..A_3`` are refitted to the truth: for each speed a
dry weave sized for 0.3 g is simulated with the proposed controller's update
switched off, the true rack stiffness ``K_true(v) = Δ_true · K̄_r(v)`` is
read from the windowed ground truth, and ``1/K = (A_1/A_3)/v² + A_2/A_3`` is
fitted by linear least squares with ``A_1 = L²`` held.  Dry then reads ≈ 1
where drivers are.

The same dry weaves, at more speeds, give the nominal **tyre damping**
``b̄_t(v)`` of :class:`~sbw_eval.stack.lateral_load.LateralLoadModel`: the
rate coefficient of the least-squares fit of the truth regressors
``[θ̇_r, sgn(θ̇_r), K̄_r θ_r]`` (:mod:`sbw_eval.stack.truth`) to the
noise-free rack load over the run after 5 s (:func:`calibrate_tyre_damping`).

The shipped constants (:data:`~sbw_eval.stack.simulate.DRY_CALIBRATED`) are
the output of :func:`calibrate` and :func:`calibrate_tyre_damping`; a test
reruns both.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sbw_eval.stack.lateral_load import LateralLoadModel
from sbw_eval.stack.simulate import TYRE_DAMPING_SPEEDS_KPH, SbwConfig, simulate_batch
from sbw_eval.stack.truth import DEFAULT_SIGN_DEADBAND_RAD_S, deadband_sign
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.studies.road_estimate import study_config, weave_inputs

CALIBRATION_SPEEDS_KPH = (20.0, 35.0, 50.0, 80.0, 110.0)
"""Speeds of the calibration runs [km/h]."""
DRY_MU = 0.85
"""Friction of the calibration road (dry asphalt) [-]."""


def true_rack_stiffness(
    speeds_kph: tuple[float, ...] = CALIBRATION_SPEEDS_KPH, duration_s: float = 15.0
) -> np.ndarray:
    """Mean true rack stiffness [N·m/rad] of dry 0.3 g weaves, one per speed."""
    cfg: SbwConfig = replace(study_config("proposed-no-update"))
    runs = simulate_batch(
        [cfg] * len(speeds_kph), [weave_inputs(v, DRY_MU, duration_s) for v in speeds_kph]
    )
    out = []
    for df in runs:
        late = df[df["time_s"] >= 5.0]
        k = (late["true_stiffness_ratio"] * late["kbar_nm_per_rad"]).dropna()
        out.append(float(k.mean()))
    return np.array(out)


def calibrate(
    vehicle: VehicleParams | None = None, speeds_kph: tuple[float, ...] = CALIBRATION_SPEEDS_KPH
) -> LateralLoadModel:
    """Fit ``A_2, A_3`` of ``K̄_r(v)`` to the dry truth with ``A_1 = L²`` held."""
    p = vehicle if vehicle is not None else VehicleParams()
    k_true = true_rack_stiffness(speeds_kph)
    v = np.asarray(speeds_kph) / 3.6
    x = np.column_stack((1.0 / v**2, np.ones_like(v)))
    (slope, intercept), *_ = np.linalg.lstsq(x, 1.0 / k_true, rcond=None)
    a1 = p.wheelbase_m**2
    a3 = a1 / slope
    return LateralLoadModel(a1_m2=a1, a2_s2=intercept * a3, a3_kgm2=a3)


def calibrate_tyre_damping(
    base: LateralLoadModel,
    speeds_kph: tuple[float, ...] = TYRE_DAMPING_SPEEDS_KPH,
    duration_s: float = 20.0,
) -> LateralLoadModel:
    """Fit the nominal tyre damping ``b̄_t(v)`` of ``base`` to dry 0.3 g weaves.

    Parameters
    ----------
    base
        The calibrated ``K̄_r(v)`` (its stiffness column scales the fit).
    speeds_kph
        Table speeds [km/h], ascending.
    duration_s
        Length of each run [s]; the fit uses the samples after 5 s.

    Returns
    -------
    LateralLoadModel
        ``base`` with the table set.
    """
    cfg = replace(study_config("proposed-no-update"), load_model=base)
    runs = simulate_batch(
        [cfg] * len(speeds_kph), [weave_inputs(v, DRY_MU, duration_s) for v in speeds_kph]
    )
    values = []
    for df in runs:
        late = (df["time_s"] >= 5.0).to_numpy()
        omega = df["rack_omega_rad_s"].to_numpy()[late]
        cols = np.column_stack(
            (
                omega,
                deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S),
                (df["kbar_nm_per_rad"] * df["rack_steer_rad"]).to_numpy()[late],
            )
        )
        coef, *_ = np.linalg.lstsq(cols, df["rack_load_nm"].to_numpy()[late], rcond=None)
        values.append(float(coef[0]))
    return replace(
        base,
        tyre_damping_speeds_mps=tuple(float(v) / 3.6 for v in speeds_kph),
        tyre_damping_nms_per_rad=tuple(values),
    )
