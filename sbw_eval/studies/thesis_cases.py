"""The five passivity cases of 7.1 as hands-off return tests from θ_ini = 0.66 rad.

Each case is a linear rendering model (5.5) on the Table 2 plant with the
quantized 1 kHz sensor.  For each case we report the analytic margins and
verdict (5.33a, corrected 5.35) and, from the simulation, the motion figures
and the energy bookkeeping (5.6–5.14).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.stack.energy import EnergyReport, energy_bookkeeping
from sbw_eval.stack.handwheel import HandWheelRun, HandWheelScenario, simulate_handwheel
from sbw_eval.stack.passivity import MotionBounds, PassivityResult, analyze
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import RenderingCoefficients
from sbw_eval.studies.motion import summarize_motion

THETA_INI_RAD = 0.66
"""Initial angle of the return tests of 7.1 [rad] (Table 2)."""

CASES: dict[str, tuple[str, RenderingCoefficients, float]] = {
    "7.1": ("stable", RenderingCoefficients(b_m=0.012, f_m=0.35, k_f=0.15, k_m=1.4), 0.93),
    "7.2": ("unstable", RenderingCoefficients(b_m=0.005, f_m=0.0, k_f=0.0, k_m=33.0), 0.92),
    "7.3": ("unintended 1", RenderingCoefficients(b_m=0.01, f_m=0.6, k_f=2.0, k_m=3.0), 0.96),
    "7.4": ("unintended 2", RenderingCoefficients(b_m=0.01, f_m=0.6, k_f=3.0, k_m=1.5), 0.9),
    "7.5": ("limit cycle", RenderingCoefficients(b_m=0.01, f_m=0.6, k_f=200.0, k_m=3.0), 0.93),
}
"""Rendering models (7.1)–(7.5): name, coefficients and IIR γ."""


@dataclass(frozen=True)
class CaseResult:
    """Analysis and simulation of one case."""

    case: str
    name: str
    analysis: PassivityResult
    run: HandWheelRun
    energy: EnergyReport
    row: dict[str, Any]


def run_thesis_cases(
    duration_s: float = 10.0,
    plant: HandWheelParams | None = None,
    bounds: MotionBounds | None = None,
) -> list[CaseResult]:
    """Analyse and simulate the five cases of 7.1 in one compiled batch.

    Parameters
    ----------
    duration_s
        Simulated time per case [s].
    plant
        Hand-wheel plant; Table 2 by default.
    bounds
        Motion bounds for ``E_F``.
    """
    p = plant if plant is not None else HandWheelParams()
    scenarios = [
        HandWheelScenario(
            mode="linear",
            theta_init_rad=THETA_INI_RAD,
            duration_s=duration_s,
            rendering=coeffs,
            plant=p,
            sensor=SensorParams(iir_gamma=gamma),
        )
        for _, coeffs, gamma in CASES.values()
    ]
    runs = simulate_handwheel(scenarios)
    results = []
    for (case, (name, coeffs, gamma)), sc, run in zip(CASES.items(), scenarios, runs, strict=True):
        res = analyze(coeffs, gamma, p, sc.sensor, bounds)
        theta = run.signals["theta_rad"]
        omega = run.signals["omega_rad_s"]
        energy = energy_bookkeeping(
            theta, omega, k_m=coeffs.k_m, inertia_kgm2=p.inertia_kgm2,
            resolution_rad=sc.sensor.resolution_rad,
        )  # fmt: skip
        motion = summarize_motion(
            theta, omega, sample_time_s=sc.sensor.sample_time_s,
            resolution_rad=sc.sensor.resolution_rad, diverged=run.diverged_at_s is not None,
        )  # fmt: skip
        row: dict[str, Any] = {"case": case, "name": name, **res.to_dict()}
        row.update(
            final_angle_deg=motion.final_angle_deg,
            tail_peak_to_peak_deg=motion.tail_peak_to_peak_deg,
            max_abs_angle_deg=motion.max_abs_angle_deg,
            energy_generated_j=energy.generated_j,
            diverged=motion.diverged,
            diverged_at_s=run.diverged_at_s,
            limit_cycle=motion.limit_cycle,
            energy_generated=energy.energy_generated,
            restarts=motion.restarts,
            tail_reversals=motion.tail_reversals,
        )
        results.append(CaseResult(case, name, res, run, energy, row))
    return results


def cases_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per case, the columns of the ``thesis-cases --json`` contract and more."""
    return pd.DataFrame([r.row for r in results])


def cases_histories(results: list[CaseResult]) -> pd.DataFrame:
    """Long table of the time histories (angle, motor torque, stored energy) of all cases."""
    frames = []
    for r in results:
        df = r.run.to_pandas()
        df["stored_energy_j"] = r.energy.stored_j
        df["angle_deg"] = np.rad2deg(df["theta_rad"])
        df.insert(0, "case", r.case)
        frames.append(df)
    return pd.concat(frames, ignore_index=True)
