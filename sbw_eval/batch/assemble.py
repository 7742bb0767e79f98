"""The batch's tables, assembled from its run records in sweep order.

``episodes`` (one row per run, failed runs included), ``segments`` (every
per-segment row), the passivity tables over γ, ``runs.csv`` (attempts and
wall times), the controllers' declarations and the axis overrides, each
written atomically (parquet and CSV), then their SHA-256, size and rows in
``.sbw-batch/tables.json``.  1 or N workers, the local or the Ray engine:
the same records give the same tables.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from sbw_eval.batch.files import atomic_write, write_json
from sbw_eval.batch.layout import (
    AXIS_OVERRIDES,
    CONTROLLERS_FILE,
    PASSIVITY_CHOICES,
    PASSIVITY_CURVES,
    PASSIVITY_SETUP,
    manifest_path,
    tmp_dir_of,
)
from sbw_eval.batch.records import read_record
from sbw_eval.batch.runner import EPISODE_COLUMNS
from sbw_eval.errors import SimulationError
from sbw_eval.tables import SEGMENTS
from scenarios.sweep import Run


def _write_table(df: pd.DataFrame, stem: Path, tmp_dir: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for suffix, write in (
        (".parquet", lambda p: df.to_parquet(p, index=False)),
        (".csv", lambda p: df.to_csv(p, index=False)),
    ):
        target = stem.with_suffix(suffix)
        out[target.name] = {**atomic_write(target, write, tmp_dir), "rows": len(df)}
    return out


def assemble(
    out_dir: Path, runs: Iterable[Run], overrides: dict[str, list[Any]] | None = None
) -> None:
    """Write the batch's tables from its run records, in sweep order, and their manifest.

    Raises
    ------
    SimulationError
        A run record was damaged during the batch, or an ok run's segment
        table is missing.
    """
    runs = list(runs)
    tmp = tmp_dir_of(out_dir)
    episodes, segments, book = [], [], []
    for run in runs:
        rec = read_record(out_dir, run.run_id)
        if rec is None:
            raise SimulationError(
                f"{out_dir / 'runs' / (run.run_id + '.json')}: run record damaged during the "
                "batch; run the same command again to rerun it"
            )
        episodes.append(rec["episode"])
        book.append(
            {
                "run_id": run.run_id,
                "attempts": rec["attempts"],
                "reruns_after_crash": rec.get("reruns_after_crash", 0),
                "wall_s": rec["wall_s"],
            }
        )
        seg_file = out_dir / "runs" / f"{run.run_id}.segments.parquet"
        if rec["episode"]["status"] == "ok":
            if not seg_file.is_file():  # e.g. Ray workers on a cluster without a shared folder
                raise SimulationError(
                    f"run {run.run_id} is ok but its segment table {seg_file} is missing "
                    "(on a Ray cluster the output folder must be shared by every node)"
                )
            segments.append(pd.read_parquet(seg_file))
    ep = pd.DataFrame(episodes, columns=list(EPISODE_COLUMNS))
    ep["diverged_at_s"] = ep["diverged_at_s"].astype(float)  # null (not diverged) → NaN
    ep["duration_s"] = ep["duration_s"].astype(float)
    ep["max_abs_lateral_offset_m"] = ep["max_abs_lateral_offset_m"].astype(float)
    manifest = _write_table(ep, out_dir / "episodes", tmp)
    if segments:
        seg = pd.concat(segments, ignore_index=True)
    else:
        seg = pd.DataFrame(columns=list(SEGMENTS.names))
    manifest.update(_write_table(seg, out_dir / "segments", tmp))
    from sbw_eval.metrics.passivity_gamma import passivity_vs_gamma

    curves, choices, setup = passivity_vs_gamma(seg)  # stored: the report reads, never computes
    manifest.update(_write_table(curves, out_dir / PASSIVITY_CURVES, tmp))
    manifest.update(_write_table(choices, out_dir / PASSIVITY_CHOICES, tmp))
    manifest[PASSIVITY_SETUP] = atomic_write(
        out_dir / PASSIVITY_SETUP,
        lambda p: p.write_text(json.dumps(setup, indent=2, ensure_ascii=False), encoding="utf-8"),
        tmp,
    )
    bk = pd.DataFrame(book)
    manifest["runs.csv"] = {
        **atomic_write(out_dir / "runs.csv", lambda p: bk.to_csv(p, index=False), tmp),
        "rows": len(bk),
    }
    from sbw_eval.batch.declared import declarations_text

    declared = declarations_text(r.scenario.controller for r in runs)
    manifest[CONTROLLERS_FILE] = atomic_write(
        out_dir / CONTROLLERS_FILE, lambda p: p.write_text(declared, encoding="utf-8"), tmp
    )
    axes = json.dumps(overrides or {}, indent=2, sort_keys=True)
    manifest[AXIS_OVERRIDES] = atomic_write(
        out_dir / AXIS_OVERRIDES, lambda p: p.write_text(axes, encoding="utf-8"), tmp
    )
    write_json(manifest_path(out_dir), manifest, tmp)
