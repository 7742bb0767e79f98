"""Passivity margins and effective damping against γ, stored with every batch.

The batch engine (:mod:`sbw_eval.batch.engine`) calls :func:`passivity_vs_gamma`
when it assembles a batch's tables and writes the result next to them
(:data:`~sbw_eval.batch.layout.PASSIVITY_CURVES` and
:data:`~sbw_eval.batch.layout.PASSIVITY_CHOICES` as Parquet and CSV,
:data:`~sbw_eval.batch.layout.PASSIVITY_SETUP`; all in the batch's manifest);
the report (:mod:`reports.report`) only reads them.  The nominal case is the
shipped steering model linearised at 10 km/h (6.4, ρ = 1); one more case per
surface scales it by the median final ``ρ_d, ρ_f, ρ_k`` of that surface's
segments, as the update does (6.4), and the γ choice of each case follows
(6.5, 6.6).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.stack.passivity import (
    GAMMA_SET,
    MotionBounds,
    analyze,
    effective_damping,
    select_gamma,
)
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    LOW_SPEED_KPH,
    ArtificialSteeringModel,
    RenderingCoefficients,
    load_table,
)

PROPOSED = "proposed"
"""The controller whose segments give the per-surface ρ (when present)."""


def passivity_vs_gamma(
    segments: pd.DataFrame, gammas: np.ndarray | None = None
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, str]]:
    """Passivity margins and effective damping over γ for the default configuration.

    The nominal case renders the shipped steering model linearised at
    10 km/h (6.4, ρ = 1); one more case per surface scales it by the median
    final ``ρ_d, ρ_f, ρ_k`` of that surface's segments (proposed controller
    where present), as the update does (6.4).  Plant, sensor and motion
    bounds are the defaults :class:`sbw_eval.stack.simulate.SbwConfig` uses
    (Table 2 plant and sensor, :class:`~sbw_eval.stack.passivity.MotionBounds`),
    taken from their own modules.

    Parameters
    ----------
    segments
        Per-segment table (``surface``, ``controller``, ``final_rho_*``,
        ``final_gamma``; all optional).
    gammas
        Grid of γ [-] in [0, 1); default 0.50 … 0.99 plus the candidate set.

    Returns
    -------
    curves
        ``case, gamma, e_f_rad_s, margin_5_33a, margin_5_34a, margin_5_34b,
        margin_5_35, passive, effective_damping_nms_per_rad, candidate``.
    choices
        The γ selection (6.5, 6.6) per case: coefficients, chosen γ, its
        effective damping and margins, the scale applied, and the median
        final γ the runs reported.
    setup
        The configuration used, as display text.
    """
    # the defaults of sbw_eval.stack.simulate.SbwConfig (plant, sensor, bounds, shipped table)
    plant, sensor, bounds = HandWheelParams(), SensorParams(), MotionBounds()
    base = ArtificialSteeringModel(load_table()).linearize(LOW_SPEED_KPH)  # (6.4), ρ = 1
    if gammas is None:
        gammas = np.concatenate([np.arange(0.50, 0.99 + 1e-9, 0.005), np.asarray(GAMMA_SET)])
    grid = np.unique(np.round(np.asarray(gammas, dtype=np.float64), 6))

    cases: list[tuple[str, tuple[float, float, float], str]] = [
        ("nominal (ρ = 1)", (1.0, 1.0, 1.0), "")
    ]
    rho_cols = ["final_rho_d", "final_rho_f", "final_rho_k"]
    if all(c in segments for c in rho_cols) and len(segments):
        src = segments
        if (segments["controller"] == PROPOSED).any():
            src = segments[segments["controller"] == PROPOSED]
        src = src[np.isfinite(src[rho_cols].to_numpy(np.float64)).all(axis=1)]
        for surface, g in src.groupby("surface", sort=True):
            med = g[rho_cols].median()
            rho = (float(med.iloc[0]), float(med.iloc[1]), float(med.iloc[2]))
            cases.append((f"{surface} (median ρ of runs)", rho, str(surface)))

    curve_rows: list[dict[str, Any]] = []
    choice_rows: list[dict[str, Any]] = []
    candidates = set(np.round(GAMMA_SET, 6))
    for name, (rd, rf, rk), surface in cases:
        coeffs = RenderingCoefficients(
            b_m=rd * base.b_m, f_m=rf * base.f_m, k_f=base.k_f, k_m=rk * base.k_m
        )  # (6.4)
        for g in grid:
            res = analyze(coeffs, float(g), plant, sensor, bounds)
            curve_rows.append(
                {
                    "case": name,
                    "gamma": float(g),
                    "e_f_rad_s": res.e_f,
                    "margin_5_33a": res.margin_5_33a,
                    "margin_5_34a": res.margin_5_34a,
                    "margin_5_34b": res.margin_5_34b,
                    "margin_5_35": res.margin_5_35,
                    "passive": res.passive,
                    "effective_damping_nms_per_rad": effective_damping(
                        coeffs.b_m, float(g), sensor.sample_time_s
                    ),  # (6.5)
                    "candidate": float(g) in candidates,
                }
            )
        choice = select_gamma(coeffs, plant, sensor, bounds)  # (6.5, 6.6)
        observed = math.nan
        if surface and "final_gamma" in segments:
            og = segments.loc[segments["surface"] == surface, "final_gamma"]
            if (segments["controller"] == PROPOSED).any():
                og = segments.loc[
                    (segments["surface"] == surface) & (segments["controller"] == PROPOSED),
                    "final_gamma",
                ]
            observed = float(og.median()) if og.notna().any() else math.nan
        choice_rows.append(
            {
                "case": name,
                "rho_d": rd,
                "rho_f": rf,
                "rho_k": rk,
                "B_m [N·m·s/rad]": coeffs.b_m,
                "F_m [N·m]": coeffs.f_m,
                "k_f [s/rad]": coeffs.k_f,
                "K_m [N·m/rad]": coeffs.k_m,
                "gamma": choice.gamma,
                "effective_damping_nms_per_rad": choice.effective_damping,
                "margin_5_33a": choice.result.margin_5_33a,
                "margin_5_35": choice.result.margin_5_35,
                "scale": choice.scale,
                "reduced": choice.reduced,
                "median final γ of runs": observed,
            }
        )
    setup = {
        "plant": f"B_s = {plant.damping_nms_per_rad:g} N·m·s/rad, F_s = {plant.friction_nm:g} N·m",
        "sensor": f"Δ_s = {np.rad2deg(sensor.resolution_rad):g} deg, "
        f"T = {sensor.sample_time_s * 1e3:g} ms",
        "bounds": f"|θ̇| ≤ {bounds.max_rate_rad_s:g} rad/s, "
        f"|θ̈| ≤ {bounds.max_accel_rad_s2:g} rad/s²",
        "model": f"shipped steering model at {LOW_SPEED_KPH:g} km/h: B_m = {base.b_m:.4g} "
        f"N·m·s/rad, F_m = {base.f_m:.4g} N·m, k_f = {base.k_f:.4g} s/rad, "
        f"K_m = {base.k_m:.4g} N·m/rad",
    }
    return pd.DataFrame(curve_rows), pd.DataFrame(choice_rows), setup
