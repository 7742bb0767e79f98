"""Validation of the rack-loop verdict against closed-loop runs (docs/rack-loop.md).

Every configuration of a grid — rack sensor rate × resolution × speed ×
surface × controller — is judged by :func:`sbw_eval.stack.rack_loop.analyze_rack_loop`
before it runs, then run on the studies' weave (the 0.3 g weave of
:mod:`sbw_eval.studies.road_estimate`) and scored as one segment by
:func:`sbw_eval.metrics.segments.score_segments`.  A run *breaks* when it
generates energy above the scorer's tolerance (``generated_energy_j > 0``),
turns the on-centre gradient negative, or diverges; the verdict — the whole
loop's (R.9): the rack loop's margin and whether the controller's rendering is
covered by the passivity analysis — must then be ``unstable`` (no false
``stable``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.history import STEP_COLUMNS, EpisodeHistory
from sbw_eval.metrics.segments import score_segments
from sbw_eval.stack import kernel as K
from sbw_eval.stack.faults import Faults, SensorFault
from sbw_eval.stack.rack_loop import (
    RackLoopDesign,
    analyze_rack_loop,
    judge_loop,
    schedule_rack_gains,
)
from sbw_eval.stack.simulate import SbwConfig, simulate_batch
from sbw_eval.studies.road_estimate import study_config, weave_inputs
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range

RATES_HZ = (1000, 500, 250)
"""Rack-sensor rates of the grid [Hz] (they divide the 1 kHz loop)."""
RESOLUTIONS_DEG = (0.05, 0.1, 0.2)
"""Rack-sensor resolutions of the grid [deg]."""
SPEEDS_KPH = (20.0, 35.0, 50.0, 80.0)
"""Speeds of the grid [km/h]."""
SURFACES = ("dry", "wet")
"""Surfaces of the grid."""
CONTROLLERS = ("proposed", "rack-force", "position-error")
"""Controllers of the grid."""
STEPS_PER_S = 50
"""Decisions per second of the scored history (as the envs) [1/s]."""
RACK_LOST_DEG = 5.0
"""Tracking error (rack − hand wheel) past which the rack has lost the wheel [deg]."""
BATCH = 24
"""Runs per call of the compiled kernel (bounds the memory of one call)."""


@dataclass(frozen=True, kw_only=True)
class GridPoint:
    """One configuration of the grid."""

    controller: str
    rate_hz: int
    resolution_deg: float
    speed_kph: float
    surface: str
    scheduled: bool = False

    def config(self) -> SbwConfig:
        """The study configuration with this rack sensor (its gains scheduled, (R.8), if asked)."""
        if 1000 % self.rate_hz:
            raise ParameterError("rate_hz", f"must divide 1000, got {self.rate_hz}")
        fault = SensorFault(
            period_samples=1000 // self.rate_hz, resolution_rad=np.deg2rad(self.resolution_deg)
        )
        config = replace(study_config(self.controller), faults=Faults(rack_sensor=fault))
        return schedule_rack_gains(config, self.speed_kph / 3.6) if self.scheduled else config


def grid(
    controllers: tuple[str, ...] = CONTROLLERS,
    rates_hz: tuple[int, ...] = RATES_HZ,
    resolutions_deg: tuple[float, ...] = RESOLUTIONS_DEG,
    speeds_kph: tuple[float, ...] = SPEEDS_KPH,
    surfaces: tuple[str, ...] = SURFACES,
    scheduled: bool = False,
) -> list[GridPoint]:
    """The full factorial grid (as configured, or with the gains scheduled by (R.8))."""
    return [
        GridPoint(
            controller=c, rate_hz=r, resolution_deg=d, speed_kph=v, surface=s, scheduled=scheduled
        )
        for c, r, d, v, s in itertools.product(
            controllers, rates_hz, resolutions_deg, speeds_kph, surfaces
        )
    ]


def _history(df: pd.DataFrame, point: GridPoint, design: RackLoopDesign) -> EpisodeHistory:
    """The run as a one-segment episode history."""
    samples = df[list(K.OUT_NAMES)].to_numpy()
    sps = round(1.0 / (STEPS_PER_S * 1e-3))
    n_steps = samples.shape[0] // sps
    samples = np.ascontiguousarray(samples[: n_steps * sps])
    idx = np.arange(n_steps) * sps
    steps = pd.DataFrame(
        {
            "time_s": df["time_s"].to_numpy()[idx],
            "s_m": df["speed_mps"].to_numpy()[idx] * df["time_s"].to_numpy()[idx],
            "lateral_offset_m": np.zeros(n_steps),
            "mu": df["mu"].to_numpy()[idx],
            "segment_id": ["weave"] * n_steps,
            "surface": [point.surface] * n_steps,
            "true_stiffness_ratio": df["true_stiffness_ratio"].to_numpy()[idx],
            "speed_mps": df["speed_mps"].to_numpy()[idx],
        },
        columns=list(STEP_COLUMNS),
    )
    meta = {
        "run_id": f"{point.controller}-{point.rate_hz}-{point.resolution_deg:g}-"
        f"{point.speed_kph:g}-{point.surface}",
        "scenario": "rack_loop_grid",
        "env": "sim",
        "controller": point.controller,
        "driver": "weave",
        "seed": 0,
    }
    return EpisodeHistory(
        meta=meta, samples=samples, steps=steps, samples_per_step=sps, sample_time_s=1e-3,
        extra={"rack_loop": design},
    )  # fmt: skip


def run_grid(points: list[GridPoint], duration_s: float = 8.0) -> pd.DataFrame:
    """Judge, run and score every point.

    Returns
    -------
    pandas.DataFrame
        One row per point: the grid keys, ``loop_verdict`` (the whole loop's,
        (R.9)), ``loop_verdict_reason``, ``rack_loop_verdict`` (the rack loop's
        alone), ``min_rack_loop_margin`` [1/s] (all before the run),
        ``segment_loop_verdict`` (the scored segment's), and of the run
        ``max_tracking_error_deg``, ``rms_tracking_error_deg`` (rack − hand
        wheel), ``generated_energy_j``, ``torque_gradient_nm_per_deg``,
        ``diverged``, ``broke`` (energy above tolerance, negative gradient or
        divergence), ``rack_lost`` (tracking error past :data:`RACK_LOST_DEG`
        or divergence) and ``false_stable`` (broke with ``loop_verdict = stable``).
    """
    in_range("duration_s", duration_s, 2.0, 120.0)
    rows: list[dict[str, Any]] = []
    for start in range(0, len(points), BATCH):
        chunk = points[start : start + BATCH]
        configs = [p.config() for p in chunk]
        designs = [RackLoopDesign.from_config(c) for c in configs]
        verdicts = [
            judge_loop(d, analyze_rack_loop(d, p.speed_kph / 3.6))
            for d, p in zip(designs, chunk, strict=True)
        ]
        inputs = [weave_inputs(p.speed_kph, surface_mu(p.surface), duration_s) for p in chunk]
        frames = simulate_batch(configs, inputs)
        for p, d, v, df in zip(chunk, designs, verdicts, frames, strict=True):
            seg = score_segments(_history(df, p, d)).iloc[0]
            err = np.rad2deg(df["rack_steer_rad"].to_numpy() - df["theta_rad"].to_numpy())
            energy = float(seg["generated_energy_j"])
            gradient = float(seg["torque_gradient_nm_per_deg"])
            diverged = bool(df["diverged"].any())
            broke = diverged or energy > 0.0 or gradient < 0.0
            lost = diverged or float(np.nanmax(np.abs(err))) > RACK_LOST_DEG
            rows.append(
                {
                    "controller": p.controller, "rate_hz": p.rate_hz,
                    "resolution_deg": p.resolution_deg, "speed_kph": p.speed_kph,
                    "surface": p.surface, "scheduled": p.scheduled, "loop_verdict": v.verdict,
                    "loop_verdict_reason": v.reason,
                    "rack_loop_verdict": v.rack_loop.verdict if v.rack_loop else "unstable",
                    "min_rack_loop_margin": v.margin_per_s,
                    "segment_loop_verdict": str(seg["loop_verdict"]),
                    "max_tracking_error_deg": float(np.nanmax(np.abs(err))),
                    "rms_tracking_error_deg": float(np.sqrt(np.nanmean(err**2))),
                    "generated_energy_j": energy, "torque_gradient_nm_per_deg": gradient,
                    "diverged": diverged, "broke": broke, "rack_lost": lost,
                    "false_stable": broke and v.verdict == "stable",
                }
            )  # fmt: skip
    return pd.DataFrame(rows)


def confusion(table: pd.DataFrame, outcome_column: str = "broke") -> dict[str, int]:
    """Counts of verdict against outcome.

    Keys ``stable_held``, ``stable_broke``, ``unstable_held``, ``unstable_broke``;
    ``outcome_column`` is ``broke`` (the issue's criterion) or ``rack_lost``.
    """
    out = {}
    for verdict in ("stable", "unstable"):
        for outcome, broke in (("held", False), ("broke", True)):
            sel = (table["loop_verdict"] == verdict) & (table[outcome_column] == broke)
            out[f"{verdict}_{outcome}"] = int(sel.sum())
    return out
