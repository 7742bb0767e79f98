"""How the report's time and size grow with the batch: synthetic batches of N runs.

Writes, for each N, a batch folder of synthesised tables in the batch formats
(6 surfaces × 5 controllers × drivers × seeds, 3 segments per run, one stored
history per surface, the passivity tables the batch stores) and times
``write_report`` on it in a fresh process, so every N pays the same imports::

    python tools/report_scale.py --runs 100 1000 10000 --out /tmp/scale

It prints one line per N (runs, segments, seconds, report.html bytes) and,
with ``--markdown``, the table the docs show (docs/results/report-scale.md).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

SURFACES = {"dry": 0.9, "wet": 0.6, "snow": 0.3, "ice": 0.1, "gravel": 0.6, "curb": 0.9}
CONTROLLERS = ("proposed", "rack-force", "position-error", "torque-feedback-smc", "admittance")
SEGMENTS = 3


def synthesise(root: Path, runs: int, seed: int = 0) -> None:
    """A batch folder of ``runs`` synthetic runs at ``root`` (tables only, a few histories)."""
    from sbw_eval.history import STORED_COLUMNS
    from sbw_eval.metrics.passivity_gamma import passivity_vs_gamma
    from sbw_eval.metrics.segments import SEGMENT_COLUMNS

    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=False)
    (root / "histories").mkdir()
    i = np.arange(runs)
    surface = np.array(list(SURFACES))[i % len(SURFACES)]
    controller = np.array(CONTROLLERS)[(i // len(SURFACES)) % len(CONTROLLERS)]
    cond = i // (len(SURFACES) * len(CONTROLLERS))
    driver = np.where(cond % 2 == 0, "model-based", "learned")
    seeds = cond // 2
    run_id = np.array([f"r{k:05d}-{s}-{c}" for k, s, c in zip(i, surface, controller, strict=True)])
    ep = pd.DataFrame(
        {
            "run_id": run_id, "scenario": "road_surface", "env": "sbw/Road-v0",
            "controller": controller, "actuator": "direct", "driver": driver, "surface": surface,
            "speed_kph": 80.0, "faults": "nominal", "seed": seeds, "status": "ok", "error": "",
            "end_reason": "duration", "requested_duration_s": 30.0, "duration_s": 30.0,
            "collided": False, "left_road": rng.random(runs) < 0.01, "diverged": False,
            "diverged_at_s": np.nan, "max_abs_lateral_offset_m": rng.uniform(0, 1, runs),
            "n_segments": SEGMENTS, "attempts": 1, "wall_s": rng.uniform(1, 2, runs),
        }
    )  # fmt: skip
    ep["end_reason"] = np.where(ep["left_road"], "left_road", "duration")
    n = runs * SEGMENTS
    rep = np.repeat(np.arange(runs), SEGMENTS)
    seg = pd.DataFrame({c: rng.normal(1.0, 0.1, n) for c in SEGMENT_COLUMNS})
    for col in ("run_id", "scenario", "env", "controller", "actuator", "driver", "faults",
                "seed", "surface"):  # fmt: skip
        seg[col] = ep[col].to_numpy()[rep]
    seg["segment_index"] = np.tile(np.arange(SEGMENTS), runs)
    seg["segment_id"] = [f"s{k}" for k in seg["segment_index"]]
    seg["mu"] = seg["surface"].map(SURFACES)
    seg["start_s"] = seg["segment_index"] * 10.0
    seg["end_s"] = seg["start_s"] + 10.0
    seg["duration_s"] = 10.0
    ident = rng.random(n) < 0.6
    seg["identifiable"] = ident
    seg["converged"] = ident & (rng.random(n) < 0.8)
    seg["return_window_complete"] = None
    seg["limit_cycle"] = False
    for col in ("estimate_error", "est_rmse", "final_estimated_stiffness_ratio",
                "settled_true_stiffness_ratio", "convergence_time_s"):  # fmt: skip
        seg[col] = seg[col].where(ident)
    seg = seg[list(SEGMENT_COLUMNS)]
    seg.to_parquet(root / "segments.parquet")
    ep.to_parquet(root / "episodes.parquet")
    (root / "sweep.json").write_text(json.dumps([{"run_id": r} for r in run_id]))
    curves, choices, setup = passivity_vs_gamma(seg)
    curves.to_parquet(root / "passivity_gamma.parquet")
    choices.to_parquet(root / "gamma_choice.parquet")
    (root / "passivity_setup.json").write_text(json.dumps(setup))
    t = np.arange(1, 3001) / 100.0
    for k in range(min(runs, len(SURFACES))):  # one history per surface (the report draws those)
        # smooth signals like a weave's (noise would make the figures unlike a real batch's)
        h = pd.DataFrame(
            {c: np.sin(2 * np.pi * 0.3 * t + j) + 0.01 * rng.normal(0, 1, t.size)
             for j, c in enumerate(STORED_COLUMNS)}
        )  # fmt: skip
        h["time_s"] = t
        h["segment_id"] = [f"s{int(x // 10)}" for x in t]
        h.to_parquet(root / "histories" / f"{run_id[k]}.parquet")


def measure(root: Path) -> tuple[float, float, int]:
    """Wall and CPU seconds of ``sbw-eval report`` in a fresh process, report.html [bytes]."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "sbw_eval.cli", "report", str(root)], check=True,
        capture_output=True,
    )  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, (root / "report.html").stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--out", required=True, help="folder for the synthetic batches (new)")
    ap.add_argument("--markdown", action="store_true", help="print the docs table")
    args = ap.parse_args()
    rows = []
    for runs in args.runs:
        root = Path(args.out) / f"runs_{runs}"
        synthesise(root, runs)
        wall, cpu, size = measure(root)
        rows.append((runs, runs * SEGMENTS, wall, cpu, size))
        print(f"{runs} runs, {runs * SEGMENTS} segments: {wall:.1f} s wall, {cpu:.1f} s CPU, "
              f"{size / 1e6:.2f} MB")  # fmt: skip
    if args.markdown:
        print("\n| runs | segments | wall [s] | CPU [s] | report.html [MB] |")
        print("|---|---|---|---|---|")
        for runs, segs, wall, cpu, size in rows:
            print(f"| {runs:,} | {segs:,} | {wall:.1f} | {cpu:.1f} | {size / 1e6:.2f} |")


if __name__ == "__main__":
    main()
