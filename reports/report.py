"""The batch report: Markdown and self-contained HTML from a batch output folder.

A batch output folder ``DIR`` holds

* ``segments.parquet`` (or ``segments.csv``): one row per road segment per run;
* ``episodes.parquet`` (or ``episodes.csv``): one row per run, ``status`` ``"ok"``
  or ``"failed"`` with its ``error``;
* ``histories/<run_id>.parquet``: the stored 100 Hz history of each successful
  run (:data:`sbw_eval.history.STORED_COLUMNS`), optional per run;
* ``sweep.json``: the expanded sweep, optional (used to list planned runs that
  have no episode row);
* ``passivity_gamma`` and ``gamma_choice`` (Parquet or CSV) and
  ``passivity_setup.json``: the passivity margins and the γ choice the batch
  computed when it assembled its tables (:mod:`sbw_eval.metrics.passivity_gamma`);
  a folder without them gets a note in their place.

:func:`write_report` reads them and writes ``DIR/report.md``,
``DIR/report.html`` (figures embedded as base64 PNG, no external resources),
the figures as PNG files in ``DIR/figures/`` and the aggregate tables as
tidy CSV files in ``DIR/tables/``.

Aggregates are two-stage: each run's segments in a group are averaged first,
then the report gives mean ± standard deviation over the runs of the group
(seeds, speeds, …) and the number of runs with a value, ``mean ± std (n)``.
The estimator is scored only on identifiable segments
(:mod:`sbw_eval.metrics.identifiability`): the fraction converged counts
those, and the estimate, the truth and the estimate error are averaged over
the same (paired) segments, so their ``n`` agree.  A return test whose window
was cut short (``return_window_complete`` false) is left out of the return
aggregates.  The report reads tables only: it imports neither the stack nor a
study, and computes no physics of its own.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from reports.html_tables import datatable_html, datatables_assets
from reports.integrity import REBUILD, check_file, check_report_outputs, check_tables, table_file
from reports.outputs import ReportOutputs
from reports.plots import (
    FEEL_METRICS,
    plot_convergence,
    plot_feel_comparison,
    plot_paired_differences,
    plot_paired_estimates,
    plot_passivity_gamma,
    plot_time_history,
)
from reports.provenance import (
    provenance_line,
    provenance_table,
    read_batch_provenance,
    runs_by_provenance,
)
from reports.scorecard import (
    SCORE_METRICS,
    Scorecard,
    build_scorecard,
    cell_text,
    run_values,
    scorecard_frame,
)
from sbw_eval.batch.files import write_text
from sbw_eval.batch.layout import (
    CONTROLLERS_FILE,
    PASSIVITY_CHOICES,
    PASSIVITY_CURVES,
    PASSIVITY_SETUP,
)
from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.tables import EPISODES, FLAG_DTYPES, SEGMENTS, TEXT_DTYPES

MISSING_TEXT = "—"
"""How a missing text value is shown (the same as :data:`MISSING`)."""
SEGMENT_REQUIRED = ("run_id", "surface", "controller", "driver", "seed", "segment_id")
"""Columns ``segments`` must have; every metric column is optional."""
EPISODE_REQUIRED = ("run_id", "status")
"""Columns ``episodes`` must have; the others are filled in when absent."""
TEXT_COLUMNS = tuple(dict.fromkeys(SEGMENTS.of(*TEXT_DTYPES) + EPISODES.of(*TEXT_DTYPES)))
"""Columns read as text (missing values become ``"—"``, ``error`` becomes ``""``): the text
columns of :data:`sbw_eval.tables.SEGMENTS` and :data:`~sbw_eval.tables.EPISODES`
(``loop_verdict`` among them: read as a number before the schema, it showed ``—``)."""
BOOL_COLUMNS = tuple(dict.fromkeys(SEGMENTS.of(*FLAG_DTYPES) + EPISODES.of(*FLAG_DTYPES)))
"""Columns read as nullable booleans: the flags of the two tables."""
EPISODE_DEFAULTS: dict[str, Any] = {
    "scenario": "—", "env": "—", "controller": "—", "driver": "—", "surface": "—",
    "speed_kph": math.nan, "seed": math.nan, "error": "", "attempts": math.nan,
    "end_reason": MISSING_TEXT, "requested_duration_s": math.nan, "duration_s": math.nan,
    "collided": False, "left_road": False, "diverged": False,
    "diverged_at_s": math.nan, "max_abs_lateral_offset_m": math.nan, "n_segments": math.nan,
    "wall_s": math.nan,
}  # fmt: skip
"""Values of episode columns that the file does not have."""

KEY_METRICS: dict[str, str] = {
    "torque_gradient_nm_per_deg": "torque gradient [N·m/deg]",
    "hysteresis_area_nm_deg": "hysteresis area [N·m·deg]",
    "hf_torque_rms_nm": "HF torque RMS [N·m]",
    "min_margin_5_35": "min margin (5.35) [N·m]",
    "convergence_time_s": "convergence time [s]",
    "est_rmse": "estimator RMSE [-]",
    "final_estimated_stiffness_ratio": "final est. stiffness ratio [-]",
    "settled_true_stiffness_ratio": "settled true stiffness ratio [-]",
    "estimate_error": "estimate error (est − true)/true [-]",
    "final_gamma": "final γ [-]",
}
"""Metrics of the aggregate tables and their column headers (units in brackets)."""
CONVERGED_HEADER = "converged [fraction (k/N identifiable)]"
PAIRED_METRICS = (
    "final_estimated_stiffness_ratio", "settled_true_stiffness_ratio", "estimate_error",
    "est_rmse", "est_bias", "est_final_error", "convergence_time_s",
)  # fmt: skip
"""Estimator columns averaged only over identifiable segments with estimate and truth."""
RETURN_METRICS = ("return_overshoot_deg", "return_remaining_deg")
"""Return-test columns averaged only over complete return windows."""
SEGMENT_FAMILIES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    (
        "Where and how fast",
        "One row per road segment of a run: its scenario, surface and μ, when it starts and "
        "ends, the speeds, and the grip demand (peak |a_y| over μ·g; above 1 the manoeuvre "
        "asks more than the road gives).",
        ("scenario", "env", "controller", "driver", "faults", "seed", "surface", "mu", "start_s",
         "end_s", "duration_s", "speed_min_kph", "speed_max_kph", "grip_demand_ratio"),
    ),
    (
        "Feel",
        "Hand-wheel feel of the driven part of the segment (ISO 13674-1/-2): on-centre "
        "torque, gradient and hysteresis need a weave (— otherwise), transition metrics a "
        "ramp driver, the high-frequency torque 0.2 s of driving.",
        ("torque_at_zero_deg_nm", "torque_gradient_nm_per_deg", "hysteresis_area_nm_deg",
         "hysteresis_width_deg", "hysteresis_torque_width_nm",
         "steering_sensitivity_g_per_100deg", "transition_torque_deadband_deg",
         "transition_torque_at_5deg_nm", "transition_torque_at_10deg_nm",
         "transition_gradient_5_10_nm_per_deg", "hf_torque_rms_nm"),
    ),
    (
        "Return test and passivity",
        "Overshoot and remaining angle of the 4 s after a hands-off release (only on the "
        "segment that holds it; return_window_complete false: the run ended inside the "
        "window and the two numbers describe a cut window), the least passivity margins, "
        "the energy the rendering generated and the limit-cycle flag.",
        ("return_overshoot_deg", "return_remaining_deg", "return_window_complete",
         "min_margin_5_33a", "min_margin_5_35", "generated_energy_j", "limit_cycle"),
    ),
    (
        "Road estimator",
        "identifiable: the segment excites the stiffness ratio (rack-steer movement of at "
        "least 0.01 rad RMS beyond what damping, friction and a steady offset explain, over "
        "1 s or more and over its last 3.33 s); "
        "otherwise every estimator column is —. The settled truth is a least-squares fit "
        "over the segment's last 3.33 s; convergence time runs from the segment start until the "
        "estimate stays within max(10 %, 0.02) of it; estimate error = (est − true)/true at "
        "the segment end (— where |true| < 0.02, a truth that is zero within the band).",
        ("identifiable", "excitation_rad", "converged", "convergence_time_s", "est_rmse",
         "est_bias", "est_final_error", "estimate_error", "final_estimated_stiffness_ratio",
         "settled_true_stiffness_ratio", "final_rho_d", "final_rho_f", "final_rho_k",
         "final_gamma"),
    ),
)  # fmt: skip
"""Column families of the per-segment tables: title, how to read it, columns."""
GRIP_LIMIT = 0.98
"""Peak grip demand (|a_y| over μ·g) from which a run is said to be at the friction limit [-]."""
SEGMENT_KEY = ("run_id", "segment_index", "segment_id")
"""Columns that lead every per-segment table."""
GROUPINGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("surface", ("surface",)),
    ("controller", ("controller",)),
    ("driver", ("driver",)),
    ("surface_controller", ("surface", "controller")),
)
"""Aggregate tables: file stem and grouping columns."""
PROPOSED = "proposed"
"""The controller whose runs the time-history figures prefer."""
MISSING = "—"
"""How a missing value is shown."""

_CSS = """
body { font-family: sans-serif; margin: 1em auto; max-width: 1360px; padding: 0 12px;
       color: #222; }
nav.toc { font-size: 13px; margin: -0.5em 0 1em 0; }
.scorewrap { max-width: 100%; overflow-x: auto; }
table.scorecard { width: 100%; table-layout: fixed; font-size: 13px; }
table.scorecard td, table.scorecard th { white-space: normal; text-align: center;
       padding: 4px 6px; position: static; }
table.scorecard th.metric { text-align: left; background: #f6f8fa; }
table.scorecard td.best { background: #e3f4e1; font-weight: bold; }
table.scorecard small { font-weight: normal; color: #555; }
div.dt { max-width: 100%; overflow-x: auto; margin-bottom: 1.5em; font-size: 12px; }
div.dt table { font-size: 12px; }
h1, h2, h3 { color: #123; }
table { border-collapse: separate; border-spacing: 0; font-size: 12px; margin: 0.5em 0 1.2em 0; }
th, td { border: 1px solid #bbb; padding: 2px 6px; text-align: right; white-space: nowrap; }
th { background: #eef2f6; position: sticky; top: 0; z-index: 1; }
td:first-child, th:first-child { text-align: left; position: sticky; left: 0; }
td:first-child { background: #fff; }
th:first-child { z-index: 2; }
.wide { overflow: auto; max-height: 75vh; }
figure { margin: 1em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 13px; color: #444; }
.note { font-size: 12px; color: #8a4b00; }
"""


# --------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class BatchTables:
    """The tables of one batch output folder, with normalised dtypes.

    Attributes
    ----------
    root
        The batch output folder.
    segments
        One row per road segment per run.
    episodes
        One row per run.
    sweep
        The expanded sweep (list of run dicts), ``None`` when absent.
    notes
        What was missing or unreadable but optional.
    """

    root: Path
    segments: pd.DataFrame
    episodes: pd.DataFrame
    sweep: list[dict[str, Any]] | None = None
    notes: list[str] = field(default_factory=list)

    def history_path(self, run_id: str) -> Path:
        """Path of the stored history of ``run_id``."""
        return self.root / "histories" / f"{run_id}.parquet"


def _read_table(root: Path, stem: str, required: tuple[str, ...]) -> pd.DataFrame:
    """Read ``root/stem.parquet`` (or ``.csv``); raise :class:`ConfigFileError` naming it."""
    parquet, csv = root / f"{stem}.parquet", root / f"{stem}.csv"
    path = parquet if parquet.is_file() else csv if csv.is_file() else None
    if path is None:
        raise ConfigFileError(str(parquet), f"missing: the batch writes {stem}.parquet (or .csv)")
    try:
        df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except Exception as exc:  # any reader failure: corrupt, truncated, not a table
        raise ConfigFileError(str(path), f"cannot be read as a table: {exc}") from exc
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise ConfigFileError(str(path), f"missing columns {missing}; has {list(df.columns)}")
    return df


def _as_bool(values: pd.Series) -> pd.Series:
    """Nullable booleans from bools, 0/1 or ``"true"``/``"false"`` text."""
    mapping = {"true": True, "false": False, "1": True, "0": False, "1.0": True, "0.0": False}

    def one(v: Any) -> Any:
        if v is None or (isinstance(v, float) and math.isnan(v)) or v is pd.NA:
            return pd.NA
        if isinstance(v, bool | np.bool_):
            return bool(v)
        if isinstance(v, int | float | np.integer | np.floating):
            return bool(v)
        return mapping.get(str(v).strip().lower(), pd.NA)

    return pd.Series([one(v) for v in values], index=values.index, dtype="boolean")


def _normalise(df: pd.DataFrame) -> pd.DataFrame:
    """Text columns as ``str``, flag columns as booleans, the rest as floats."""
    out = df.copy()
    for col in out.columns:
        if col in TEXT_COLUMNS:
            fill = "" if col == "error" else MISSING
            s = out[col].astype(object).where(out[col].notna(), fill)
            out[col] = s.astype(str)
        elif col in BOOL_COLUMNS:
            out[col] = _as_bool(out[col])
        else:
            out[col] = pd.to_numeric(out[col], errors="coerce").astype(np.float64)
    return out


def _label_actuators(df: pd.DataFrame) -> pd.DataFrame:
    """Controller labels that name a hand-wheel actuator other than ``direct``.

    A batch with an actuators axis runs one controller on several actuators;
    ``proposed (geared)`` keeps them apart in every table grouped by
    controller.  A table without an ``actuator`` column (a batch of a version
    before actuators existed) is all ``direct``.
    """
    if "actuator" not in df.columns:
        return df
    act = df["actuator"].astype(str)
    other = ~act.isin(("direct", MISSING))
    if other.any():
        df = df.copy()
        df.loc[other, "controller"] = df.loc[other, "controller"] + " (" + act[other] + ")"
    return df


MODEL_RENDERING_BUILT_INS = ("proposed", "proposed-no-update")
"""Controllers taken to render the steering model in a folder without ``controllers.json``."""
MARGIN_COLUMNS = ("min_margin_5_33a", "min_margin_5_35")
"""Passivity margins of the rendering: empty for a controller that does not render the model."""


def read_declarations(root: Path, notes: list[str]) -> dict[str, dict[str, Any]] | None:
    """What the batch's controllers declare (``controllers.json``); ``None`` if absent.

    Raises
    ------
    ConfigFileError
        The file differs from the batch's manifest (damaged).
    """
    path = root / CONTROLLERS_FILE
    if not path.is_file():
        notes.append(
            f"{CONTROLLERS_FILE} absent (a batch of an older version): controllers are shown "
            "by their references, passivity margins for "
            f"{', '.join(MODEL_RENDERING_BUILT_INS)} only"
        )
        return None
    check_file(root, path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigFileError(str(path), f"cannot be read as JSON: {exc}; {REBUILD}") from exc
    if not isinstance(data, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("name"), str) for v in data.values()
    ):
        raise ConfigFileError(str(path), f"is not an object of controller declarations; {REBUILD}")
    return data


def _declared(df: pd.DataFrame, declared: dict[str, dict[str, Any]] | None) -> pd.DataFrame:
    """Controllers by their declared names; margins emptied where the model is not rendered.

    A declared name that two references share keeps the references apart
    (the reference is kept for both).
    """
    if "controller" not in df.columns:
        return df
    df = df.copy()
    refs = df["controller"].astype(str)
    if declared is None:
        renders = refs.isin(MODEL_RENDERING_BUILT_INS)
    else:
        renders = refs.map(
            lambda r: bool(declared.get(r, {}).get("renders_steering_model", False))
        ).astype(bool)
        names = {r: str(v["name"]) for r, v in declared.items()}
        taken = pd.Series(list(names.values())).value_counts()
        mapping = {r: n if taken[n] == 1 else r for r, n in names.items()}
        df["controller"] = refs.map(lambda r: mapping.get(r, r))
    for col in MARGIN_COLUMNS:
        if col in df.columns:
            df[col] = df[col].astype(np.float64).where(renders.to_numpy())
    return df


def _read_sweep(root: Path, notes: list[str]) -> list[dict[str, Any]] | None:
    """The runs of ``sweep.json`` (a list, or an object with ``runs``); ``None`` if absent."""
    path = root / "sweep.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        notes.append(f"sweep.json ignored: cannot be read ({exc})")
        return None
    runs = data.get("runs") if isinstance(data, dict) else data
    if not isinstance(runs, list) or not all(isinstance(r, dict) and "run_id" in r for r in runs):
        notes.append("sweep.json ignored: expected a list of run objects with 'run_id'")
        return None
    return runs


def _merge_bookkeeping(root: Path, episodes: pd.DataFrame, notes: list[str]) -> None:
    """Fill ``attempts``/``wall_s`` from ``runs.csv`` where the episodes lack them.

    The batch engine keeps these non-reproducible numbers out of the episode
    table, in ``runs.csv`` (``run_id, attempts, wall_s``).
    """
    wanted = [c for c in ("attempts", "wall_s") if c not in episodes.columns]
    path = root / "runs.csv"
    if not wanted or not path.is_file():
        return
    try:
        book = pd.read_csv(path)
    except Exception as exc:  # optional file: note it and go on
        notes.append(f"runs.csv ignored: cannot be read ({exc})")
        return
    if "run_id" not in book.columns:
        notes.append("runs.csv ignored: no run_id column")
        return
    book = book.drop_duplicates("run_id", keep="last").set_index("run_id")
    book.index = book.index.astype(str)
    ids = episodes["run_id"].astype(str)
    for col in wanted:
        if col in book.columns:
            episodes[col] = ids.map(book[col]).to_numpy()


def load_batch(out_dir: str | Path) -> BatchTables:
    """Read and validate the tables of a batch output folder.

    Parameters
    ----------
    out_dir
        The batch output folder.

    Raises
    ------
    ConfigFileError
        The folder, ``segments`` or ``episodes`` is missing or unreadable, a
        required column is absent, or a table is damaged (not what the batch
        wrote, :mod:`reports.integrity`); the error names the path.
    """
    root = Path(out_dir)
    if not root.exists():
        raise ConfigFileError(str(root), "batch output folder does not exist")
    if not root.is_dir():
        raise ConfigFileError(str(root), "is not a folder (expected a batch output folder)")
    raw_segments = _read_table(root, "segments", SEGMENT_REQUIRED)
    episodes = _read_table(root, "episodes", EPISODE_REQUIRED)
    check_tables(root, {"episodes": episodes, "segments": raw_segments})  # damaged: refused
    notes: list[str] = []
    declared = read_declarations(root, notes)
    segments = _label_actuators(_declared(_normalise(raw_segments), declared))
    _merge_bookkeeping(root, episodes, notes)
    absent = [c for c in EPISODE_DEFAULTS if c not in episodes.columns]
    for col in absent:
        episodes[col] = EPISODE_DEFAULTS[col]
    if absent:
        notes.append(f"episodes table lacks {absent}; shown as defaults")
    episodes = _label_actuators(_declared(_normalise(episodes), declared))
    episodes["status"] = episodes["status"].str.strip().str.lower()
    sort = [c for c in ("run_id", "segment_index", "start_s") if c in segments.columns]
    segments = segments.sort_values(sort, kind="stable").reset_index(drop=True)
    episodes = episodes.sort_values("run_id", kind="stable").reset_index(drop=True)
    return BatchTables(root, segments, episodes, _read_sweep(root, notes), notes)


# --------------------------------------------------------------------------- numbers
def fmt_number(x: Any, digits: int = 4) -> str:
    """A cell: ``digits`` significant digits, integers as integers, NaN as ``—``."""
    if x is None or x is pd.NA:
        return MISSING
    if isinstance(x, bool | np.bool_):
        return str(bool(x))
    if isinstance(x, int | np.integer):
        return str(int(x))
    if isinstance(x, float | np.floating):
        v = float(x)
        if math.isnan(v):
            return MISSING
        if v.is_integer() and abs(v) < 1e9:
            return str(int(v))
        return f"{v:.{digits}g}"
    return str(x)


def fmt_mean_std(mean: float, std: float, n: int) -> str:
    """``mean ± std (n)``; ``—`` without values, ``± —`` for a single value."""
    if n == 0 or not np.isfinite(mean):
        return MISSING
    s = f"{std:.2g}" if np.isfinite(std) else MISSING
    m = f"{mean:#.3g}".rstrip(".")  # keep significant zeros (1.00), drop a bare "105."
    return f"{m} ± {s} ({n})"


def _formatted(df: pd.DataFrame, digits: int = 4) -> pd.DataFrame:
    """Every cell of ``df`` as display text."""
    return pd.DataFrame(
        {c: [fmt_number(v, digits) for v in df[c].tolist()] for c in df.columns}, dtype=object
    )


# --------------------------------------------------------------------------- tables
def _flag(segments: pd.DataFrame, name: str, default: bool) -> pd.Series:
    """A boolean column with missing values as ``default`` (all ``default`` if absent)."""
    if name not in segments:
        return pd.Series(default, index=segments.index, dtype=bool)
    return segments[name].astype("boolean").fillna(default).astype(bool)


def identifiable_mask(segments: pd.DataFrame) -> pd.Series:
    """Segments whose estimator score counts: identifiable, with an estimate and a truth.

    Tables without ``identifiable`` (older batches) count the segments with a
    finite ``est_rmse``.
    """
    if "identifiable" in segments:
        ok = _flag(segments, "identifiable", False)
    elif "est_rmse" in segments:
        ok = segments["est_rmse"].notna()
    else:
        return pd.Series(False, index=segments.index, dtype=bool)
    for col in ("final_estimated_stiffness_ratio", "settled_true_stiffness_ratio"):
        if col in segments:
            ok &= segments[col].notna()
    return ok


def scored_view(segments: pd.DataFrame) -> pd.DataFrame:
    """The segments with every number the aggregates must not use set to NaN.

    Estimator columns (:data:`PAIRED_METRICS`) outside
    :func:`identifiable_mask` and return-test columns (:data:`RETURN_METRICS`)
    of a cut window (``return_window_complete`` false) become NaN, so the
    estimate and the truth are averaged over the same segments.
    """
    out = segments.copy()
    paired = identifiable_mask(segments)
    for col in PAIRED_METRICS:
        if col in out:
            out[col] = out[col].astype(np.float64).where(paired)
    if "return_window_complete" in out:
        cut = ~_flag(segments, "return_window_complete", True)
        for col in RETURN_METRICS:
            if col in out:
                out[col] = out[col].astype(np.float64).where(~cut)
    return out


def aggregate(
    segments: pd.DataFrame, by: tuple[str, ...], metrics: tuple[str, ...] = tuple(KEY_METRICS)
) -> pd.DataFrame:
    """Mean, standard deviation and count over runs of each metric per group.

    Each run's segments within a group are averaged first (NaN skipped), so
    ``n`` counts runs with a value and ``std`` is the spread over runs
    (seeds, speeds, scenarios).  The numbers are those of
    :func:`scored_view`: estimator metrics over paired identifiable segments,
    return metrics over complete windows.

    Parameters
    ----------
    segments
        Per-segment table.
    by
        Grouping columns (e.g. ``("surface", "controller")``).
    metrics
        Metric columns; absent ones give ``n = 0``.

    Returns
    -------
    pandas.DataFrame
        Tidy: ``*by, metric, mean, std, n``.
    """
    cols = list(by)
    if segments.empty:
        return pd.DataFrame(columns=[*cols, "metric", "mean", "std", "n"])
    segments = scored_view(segments)
    work = segments[[*cols, "run_id"]].copy()
    for m in metrics:
        work[m] = segments[m].astype(np.float64) if m in segments else np.nan
    per_run = work.groupby([*cols, "run_id"], sort=False)[list(metrics)].mean().reset_index()
    long = per_run.melt(id_vars=[*cols, "run_id"], value_vars=list(metrics), var_name="metric")
    stats = (
        long.groupby([*cols, "metric"], sort=False)["value"]
        .agg(mean="mean", std="std", n="count")
        .reset_index()
    )
    stats["n"] = stats["n"].astype(int)
    return stats


def converged_counts(segments: pd.DataFrame, by: tuple[str, ...]) -> pd.DataFrame:
    """Converged segments ``k`` of ``N`` scored ones (:func:`identifiable_mask`) per group."""
    cols = list(by)
    if segments.empty or "converged" not in segments:
        return pd.DataFrame(columns=[*cols, "k", "N"])
    scored = identifiable_mask(segments)
    work = segments.loc[scored, cols].copy()
    work["k"] = segments.loc[scored, "converged"].fillna(False).astype(int)
    out = work.groupby(cols, sort=False)["k"].agg(k="sum", N="count").reset_index()
    return out


def summary_table(segments: pd.DataFrame, by: tuple[str, ...]) -> pd.DataFrame:
    """Display table per group: runs, segments and ``mean ± std (n)`` per key metric.

    Parameters
    ----------
    segments
        Per-segment table.
    by
        Grouping columns.
    """
    cols = list(by)
    if segments.empty:
        return pd.DataFrame(columns=[*cols, "runs", "segments", *KEY_METRICS.values()])
    stats = aggregate(segments, by)
    counts = converged_counts(segments, by)
    cell = {
        (tuple(r[c] for c in cols), str(r["metric"])): (
            float(r["mean"]),
            float(r["std"]),
            int(r["n"]),
        )
        for r in stats.to_dict("records")
    }
    conv = {
        tuple(r[c] for c in cols): (int(r["k"]), int(r["N"])) for r in counts.to_dict("records")
    }
    rows = []
    for key, g in segments.groupby(cols, sort=True):
        key_t = key if isinstance(key, tuple) else (key,)
        row: dict[str, Any] = dict(zip(cols, key_t, strict=True))
        row["runs"] = str(g["run_id"].nunique())
        row["segments"] = str(len(g))
        for m, header in KEY_METRICS.items():
            row[header] = fmt_mean_std(*cell.get((key_t, m), (math.nan, math.nan, 0)))
            if m == "convergence_time_s":
                k, n = conv.get(key_t, (0, 0))
                row[CONVERGED_HEADER] = f"{k / n:.2f} ({k}/{n})" if n else MISSING
        rows.append(row)
    return pd.DataFrame(rows, dtype=object)


def estimator_table(segments: pd.DataFrame) -> pd.DataFrame:
    """Paired estimate against truth per surface and controller.

    Columns: segments, identifiable ones, the paired mean estimate and mean
    settled truth (same segments, ``n`` shown once), the mean estimate error
    ``(est − true)/true`` with its spread over segments, the converged
    fraction and the least and median convergence time of the converged ones.
    """
    cols = ["surface", "controller"]
    header = [
        *cols, "segments", "identifiable", "paired n", "mean estimate [-]",
        "mean settled truth [-]", "mean estimate error [-]", "converged (k/n)",
        "convergence time min / median [s]",
    ]  # fmt: skip
    if segments.empty or not all(c in segments for c in cols):
        return pd.DataFrame(columns=header)
    paired = identifiable_mask(segments)
    rows = []
    for key, g in segments.groupby(cols, sort=True):
        m = paired.loc[g.index]
        p = g[m]
        n = len(p)
        est = p.get("final_estimated_stiffness_ratio", pd.Series(dtype=float)).astype(float)
        tru = p.get("settled_true_stiffness_ratio", pd.Series(dtype=float)).astype(float)
        err = p.get("estimate_error", pd.Series(dtype=float)).astype(float)
        conv = _flag(p, "converged", False)
        k = int(conv.sum())
        ct = (
            p.loc[conv.to_numpy(bool), "convergence_time_s"].astype(float).dropna()
            if "convergence_time_s" in p
            else pd.Series(dtype=float)
        )
        rows.append(
            {
                "surface": key[0],
                "controller": key[1],
                "segments": str(len(g)),
                "identifiable": str(int(_flag(g, "identifiable", False).sum())),
                "paired n": str(n),
                "mean estimate [-]": fmt_number(est.mean() if n else math.nan),
                "mean settled truth [-]": fmt_number(tru.mean() if n else math.nan),
                "mean estimate error [-]": fmt_mean_std(
                    float(err.mean()) if n else math.nan, float(err.std()), int(err.notna().sum())
                ),
                "converged (k/n)": f"{k}/{n}" if n else MISSING,
                "convergence time min / median [s]": (
                    f"{ct.min():.3g} / {ct.median():.3g}" if len(ct) else MISSING
                ),
            }
        )
    return pd.DataFrame(rows, columns=header, dtype=object)


def return_table(segments: pd.DataFrame) -> pd.DataFrame:
    """Return tests per scenario and controller: complete windows and their scores.

    Only segments that hold a release (``return_window_complete`` not NA);
    overshoot and remaining angle are ``mean ± std (n)`` over the complete
    windows alone.
    """
    cols = ["scenario", "controller"]
    header = [*cols, "releases", "complete windows", *RETURN_METRICS]
    if segments.empty or "return_window_complete" not in segments:
        return pd.DataFrame(columns=header)
    has = segments["return_window_complete"].astype("boolean").notna()
    rel = segments[has]
    if rel.empty or not all(c in rel for c in cols):
        return pd.DataFrame(columns=header)
    view = scored_view(rel)
    rows = []
    for key, g in view.groupby(cols, sort=True):
        row = {"scenario": key[0], "controller": key[1], "releases": str(len(g))}
        whole = _flag(rel.loc[g.index], "return_window_complete", False)
        row["complete windows"] = str(int(whole.sum()))
        for m in RETURN_METRICS:
            v = g[m].astype(float) if m in g else pd.Series(dtype=float)
            row[m] = fmt_mean_std(float(v.mean()), float(v.std()), int(v.notna().sum()))
        rows.append(row)
    return pd.DataFrame(rows, columns=header, dtype=object)


def _why(row: pd.Series, grip: float) -> str:
    """A sentence on why a run collided, left the road or diverged."""
    reason = str(row.get("end_reason", MISSING))
    if reason == "diverged" or bool(row.get("diverged", False)):
        if math.isfinite(grip) and grip >= GRIP_LIMIT:
            return (
                f"the hand wheel ran to its divergence bound with the car at the friction limit "
                f"(peak grip demand {grip:.2f} of μ·g): the driver kept turning as the tyres "
                "slid, against a feel the road estimate had lightened"
            )
        return "the hand wheel diverged (the rendering overpowered the hands or went unstable)"
    if reason == "collided" or bool(row.get("collided", False)):
        return "hit another vehicle"
    if math.isfinite(grip) and grip >= GRIP_LIMIT:
        return (
            f"reached the friction limit (peak grip demand {grip:.2f} of μ·g): the road could "
            "not give the car the lateral force its path asked for"
        )
    if math.isfinite(grip):
        return (
            f"left the lane within the grip (peak grip demand {grip:.2f} of μ·g): the driver "
            "and the feel did not hold the path"
        )
    return "left the lane"


def run_summary(
    episodes: pd.DataFrame, segments: pd.DataFrame, sweep: list[dict[str, Any]] | None = None
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Counts of the batch, the failed runs and the runs with an incident.

    Returns
    -------
    summary
        ``quantity, value`` rows (runs ok/failed, collisions, off-road,
        divergences, segments with a limit cycle or a negative margin, …).
    failed
        One row per failed run with its error message.
    incidents
        Runs that collided, left the road or diverged.
    """
    ok = episodes["status"] == "ok"

    def flag(name: str) -> pd.Series:
        return episodes[name].fillna(False).astype(bool)

    rows: list[tuple[str, str]] = []
    if sweep is not None:
        planned = {str(r["run_id"]) for r in sweep}
        missing = sorted(planned - set(episodes["run_id"]))
        rows.append(("runs planned (sweep.json)", str(len(planned))))
        rows.append(("planned runs without an episode row", str(len(missing))))
    rows += [
        ("runs in episodes", str(len(episodes))),
        ("runs ok", str(int(ok.sum()))),
        ("runs failed", str(int((~ok).sum()))),
        ("runs that collided", str(int(flag("collided").sum()))),
        ("runs that left the road", str(int(flag("left_road").sum()))),
        ("runs that diverged", str(int(flag("diverged").sum()))),
        ("segments scored", str(len(segments))),
    ]
    if "end_reason" in episodes:
        counts = episodes["end_reason"].value_counts()
        for reason in sorted(counts.index):
            rows.append((f"runs ended by {reason}", str(int(counts[reason]))))
    if "identifiable" in segments:
        rows.append(
            ("segments identifiable for the estimator", str(int(identifiable_mask(segments).sum())))
        )
    if "return_window_complete" in segments:
        rw = segments["return_window_complete"].astype("boolean")
        rows.append(
            (
                "return windows complete / releases",
                f"{int(rw.fillna(False).sum())}/{int(rw.notna().sum())}",
            )
        )
    if "limit_cycle" in segments:
        rows.append(("segments with a limit cycle", str(int(segments["limit_cycle"].sum()))))
    if "min_margin_5_35" in segments:
        rows.append(
            (
                "segments with min margin (5.35) < 0",
                str(int((segments["min_margin_5_35"] < 0).sum())),
            )
        )
    if "generated_energy_j" in segments and segments["generated_energy_j"].notna().any():
        top = float(segments["generated_energy_j"].max())
        rows.append(("largest energy generated in a segment [J]", fmt_number(top)))
    rows.append(("simulated time [s]", fmt_number(float(episodes["duration_s"].sum()))))
    rows.append(("wall time, sum over runs [s]", fmt_number(float(episodes["wall_s"].sum()))))
    summary = pd.DataFrame(rows, columns=["quantity", "value"], dtype=object)

    fcols = ["run_id", "scenario", "surface", "controller", "driver", "seed", "attempts", "error"]
    failed = _formatted(episodes.loc[~ok, fcols].reset_index(drop=True))
    failed["error"] = [e if e.strip() else "(no message)" for e in failed["error"]]
    icols = [
        "run_id", "scenario", "surface", "controller", "driver", "speed_kph", "seed",
        "end_reason", "duration_s", "requested_duration_s", "diverged_at_s",
        "max_abs_lateral_offset_m",
    ]  # fmt: skip
    icols = [c for c in icols if c in episodes]
    hit = flag("collided") | flag("left_road") | flag("diverged")
    grip = (
        segments.groupby("run_id")["grip_demand_ratio"].max()
        if "grip_demand_ratio" in segments and len(segments)
        else pd.Series(dtype=float)
    )
    rows_hit = episodes.loc[hit]
    peak = [float(grip.get(r, math.nan)) for r in rows_hit["run_id"]]
    incidents = _formatted(rows_hit[icols].reset_index(drop=True))
    incidents["peak grip demand [-]"] = [fmt_number(g) for g in peak]
    incidents["why"] = [_why(r, g) for (_, r), g in zip(rows_hit.iterrows(), peak, strict=True)]
    return summary, failed, incidents


def segment_table(segments: pd.DataFrame) -> pd.DataFrame:
    """The full per-segment table, every number to 4 significant digits."""
    return _formatted(segments)


def segment_tables(
    segments: pd.DataFrame, formatted: bool = True
) -> list[tuple[str, str, pd.DataFrame]]:
    """The per-segment table split into :data:`SEGMENT_FAMILIES`.

    ``formatted`` gives display text (4 significant digits); otherwise the
    raw values (for the sortable HTML tables).

    Returns
    -------
    list of tuple
        ``(title, how to read it, table)``; each table leads with
        :data:`SEGMENT_KEY` and holds the family's columns that the segments
        have; columns of no family come last in an "Other columns" table.
    """
    key = [c for c in SEGMENT_KEY if c in segments]
    show = _formatted if formatted else (lambda df: df.reset_index(drop=True))
    out: list[tuple[str, str, pd.DataFrame]] = []
    used = set(key)
    for title, how, cols in SEGMENT_FAMILIES:
        have = [c for c in cols if c in segments]
        used.update(have)
        if have:
            out.append((title, how, show(segments[[*key, *have]])))
    rest = [c for c in segments.columns if c not in used]
    if rest:
        out.append(("Other columns", "Columns of the table that no family above holds.",
                    show(segments[[*key, *rest]])))  # fmt: skip
    return out


MODEL_BASED = "model-based"
"""The driver whose runs the time-history figures prefer (its weave excites the estimator)."""


def select_history_runs(
    batch: BatchTables, max_runs: int = 16, reference: str = PROPOSED
) -> tuple[list[str], list[str]]:
    """One run per surface for the time-history figures.

    Among successful runs with a stored history on a single surface, prefers
    the model-based driver, then runs whose segments are identifiable for
    the estimator (the most identifiable first), then the reference
    controller, then the own road, then the first seed.

    Returns
    -------
    run_ids
        Selected runs, by surface.
    notes
        Surfaces without a stored history, and a note when ``max_runs`` cut the list.
    """
    ep = batch.episodes[batch.episodes["status"] == "ok"].copy()
    if "surface" not in ep or (ep["surface"] == MISSING).all():
        first = batch.segments.groupby("run_id", sort=False)["surface"].first()
        ep["surface"] = ep["run_id"].map(first).fillna(MISSING)
    if "env" not in ep:
        ep["env"] = MISSING
    ident = identifiable_mask(batch.segments)
    per_run = ident.groupby(batch.segments["run_id"]).sum()
    ep["_ident"] = -ep["run_id"].map(per_run).fillna(0).astype(float)
    ep["_driver"] = (ep["driver"] != MODEL_BASED).astype(int)
    ep["_rank"] = (ep["controller"] != reference).astype(int)
    ep["_env"] = (ep["env"] != "sbw/Road-v0").astype(int)
    ep = ep.sort_values(
        ["surface", "_driver", "_ident", "_rank", "_env", "seed", "run_id"],
        kind="stable", na_position="last",
    )  # fmt: skip
    chosen: list[str] = []
    notes: list[str] = []
    for surface, g in ep.groupby("surface", sort=True):
        if surface in (MISSING, "mixed"):
            continue
        found = [r for r in g["run_id"] if batch.history_path(r).is_file()]
        if found:
            chosen.append(found[0])
        else:
            notes.append(f"no stored history for any successful run on {surface!r}")
    if len(chosen) > max_runs:
        notes.append(f"time histories limited to {max_runs} of {len(chosen)} surfaces")
    return chosen[:max_runs], notes


# --------------------------------------------------------------------------- passivity
CURVE_REQUIRED = (
    "case", "gamma", "e_f_rad_s", "margin_5_33a", "margin_5_34a", "margin_5_34b",
    "margin_5_35", "passive", "effective_damping_nms_per_rad", "candidate",
)  # fmt: skip
CHOICE_REQUIRED = ("case", "gamma", "effective_damping_nms_per_rad", "scale", "reduced")

NO_PASSIVITY_TABLES = (
    "This batch folder holds no passivity tables ({names}): a batch writes them when it "
    "assembles its tables. Rerunning `sbw-eval batch` with the same sweep and --out keeps "
    "every finished run and adds them."
)
"""Shown in section 4 for a folder written before the batch stored its passivity tables."""


@dataclass(frozen=True)
class PassivityTables:
    """The passivity-vs-γ tables a batch stored (:mod:`sbw_eval.metrics.passivity_gamma`).

    Attributes
    ----------
    curves
        Margins and effective damping over γ, per case.
    choices
        The γ chosen by the update (6.5, 6.6), per case.
    setup
        The plant, sensor, bounds and model they were computed for (display text).
    """

    curves: pd.DataFrame
    choices: pd.DataFrame
    setup: dict[str, str]

    @property
    def candidates(self) -> tuple[float, ...]:
        """The candidate set of γ (6.6) [-], as marked in :attr:`curves`."""
        flag = _as_bool(self.curves["candidate"]).fillna(False).astype(bool)
        marked = self.curves.loc[flag, "gamma"]
        return tuple(sorted(float(g) for g in marked.unique()))


def read_passivity_tables(root: Path) -> PassivityTables | None:
    """Read the passivity tables a batch stored in ``root``.

    Returns ``None`` for a folder with none of them (an older batch); the
    report says so instead of computing them.

    Raises
    ------
    ConfigFileError
        Only some of the three files are there, one cannot be read, lacks a
        column, or differs from the batch's manifest; the error names the file.
    """
    files = {
        PASSIVITY_CURVES: table_file(root, PASSIVITY_CURVES),
        PASSIVITY_CHOICES: table_file(root, PASSIVITY_CHOICES),
        PASSIVITY_SETUP: root / PASSIVITY_SETUP if (root / PASSIVITY_SETUP).is_file() else None,
    }
    if all(f is None for f in files.values()):
        return None
    for name, f in files.items():
        if f is None:
            raise ConfigFileError(
                str(root / name), f"missing beside the other passivity tables; {REBUILD}"
            )
    curves = _read_table(root, PASSIVITY_CURVES, CURVE_REQUIRED)
    choices = _read_table(root, PASSIVITY_CHOICES, CHOICE_REQUIRED)
    check_tables(root, {PASSIVITY_CURVES: curves, PASSIVITY_CHOICES: choices})
    setup_path = root / PASSIVITY_SETUP
    check_file(root, setup_path)
    try:
        setup = json.loads(setup_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigFileError(str(setup_path), f"cannot be read ({err}); {REBUILD}") from None
    if not isinstance(setup, dict) or not all(isinstance(v, str) for v in setup.values()):
        raise ConfigFileError(str(setup_path), f"is not an object of display texts; {REBUILD}")
    return PassivityTables(curves, choices, {str(k): v for k, v in setup.items()})


# --------------------------------------------------------------------------- documents
MAX_INLINE_ROWS = 1000
"""Most rows of a per-segment table written into the report (the rest: segments.csv)."""
MAX_LIST_ROWS = 200
"""Most rows of the failed-run and incident tables written into the report."""


@dataclass(frozen=True)
class _Block:
    """One element of the document, rendered to both Markdown and HTML.

    ``raw`` carries its own HTML (``html``) beside the Markdown ``text``;
    ``datatable`` is a sortable table of raw values (``table``, id ``text``).
    """

    kind: Literal["h1", "h2", "h3", "p", "list", "table", "figure", "raw", "datatable"]
    text: str = ""
    items: tuple[str, ...] = ()
    table: pd.DataFrame | None = None
    path: Path | None = None
    wide: bool = False
    html: str = ""


def _md_cell(text: Any) -> str:
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ").strip()


def _md_table(df: pd.DataFrame) -> str:
    header = "| " + " | ".join(_md_cell(c) for c in df.columns) + " |"
    rule = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(_md_cell(v) for v in row) + " |" for row in df.itertuples(False)]
    return "\n".join([header, rule, *body])


def _render_md(blocks: list[_Block], root: Path, links: dict[Path, str] | None = None) -> str:
    out: list[str] = []
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            out.append("#" * int(b.kind[1]) + " " + b.text)
        elif b.kind in ("p", "raw"):
            out.append(b.text)
        elif b.kind == "list":
            out.append("\n".join(f"- {i}" for i in b.items))
        elif b.kind == "table" and b.table is not None:
            out.append(_md_table(b.table) if len(b.table) else "*(no rows)*")
        elif b.kind == "datatable" and b.table is not None:
            out.append(_md_table(_formatted(b.table)) if len(b.table) else "*(no rows)*")
        elif b.kind == "figure" and b.path is not None:
            rel = (links or {}).get(b.path) or b.path.relative_to(root).as_posix()
            out.append(f"![{b.text}]({rel})\n\n*{b.text}*")
            if b.items:
                out.append("\n".join(f"- note: {i}" for i in b.items))
    return "\n\n".join(out) + "\n"


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


def _render_html(blocks: list[_Block], title: str) -> str:
    esc = html.escape
    tables = [b for b in blocks if b.kind == "datatable" and b.table is not None and len(b.table)]
    dt_head, dt_body = datatables_assets() if tables else ("", "")
    h2 = [b.text for b in blocks if b.kind == "h2"]
    nav = " · ".join(f'<a href="#{_slug(t)}">{esc(t)}</a>' for t in h2)
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style>{dt_head}</head><body>",
    ]
    for b in blocks:
        if b.kind == "h1":
            out.append(f"<h1>{esc(b.text)}</h1>")
            if nav:
                out.append(f'<nav class="toc">{nav}</nav>')
        elif b.kind == "h2":
            out.append(f'<h2 id="{_slug(b.text)}">{esc(b.text)}</h2>')
        elif b.kind == "h3":
            out.append(f"<h3>{esc(b.text)}</h3>")
        elif b.kind == "p":
            out.append(f"<p>{esc(b.text)}</p>")
        elif b.kind == "raw":
            out.append(b.html)
        elif b.kind == "list":
            out.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in b.items) + "</ul>")
        elif b.kind == "table" and b.table is not None:
            if len(b.table):
                t = b.table.to_html(index=False, escape=True, border=0, na_rep=MISSING)
                out.append(f'<div class="wide">{t}</div>' if b.wide else t)
            else:
                out.append("<p><em>(no rows)</em></p>")
        elif b.kind == "datatable" and b.table is not None:
            if len(b.table):
                out.append(f'<div class="dt">{datatable_html(b.text, b.table)}</div>')
            else:
                out.append("<p><em>(no rows)</em></p>")
        elif b.kind == "figure" and b.path is not None:
            data = base64.b64encode(b.path.read_bytes()).decode("ascii")
            notes = "".join(f'<p class="note">note: {esc(i)}</p>' for i in b.items)
            out.append(
                f'<figure><img src="data:image/png;base64,{data}" alt="{esc(b.text)}">'
                f"<figcaption>{esc(b.text)}</figcaption>{notes}</figure>"
            )
    out.append(dt_body)
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically (the project's :func:`sbw_eval.batch.files.write_text`)."""
    write_text(path, text)


def provenance_blocks(root: Path) -> tuple[list[_Block], list[_Block]]:
    """The batch's provenance: one line for the header, and the details of a mixed batch.

    The header line names the code, libraries, CPU and BLAS kernel the results
    come from (:mod:`reports.provenance`); a folder resumed with
    ``--allow-mixed-provenance`` gets a warning there and, in a section of its
    own after the scorecard, one column per provenance and the runs of each.
    """
    prov = read_batch_provenance(root)
    if prov.note:
        return [_Block("p", f"Provenance: {prov.note}.")], []
    if len(prov.provenances) == 1:
        ((pid, p),) = prov.provenances.items()
        text = "Provenance (code, libraries, CPU, BLAS kernel; each run's input files are in "
        text += "runs/<run_id>.json): " + provenance_line(pid, p) + "."
        return [_Block("p", text)], []
    header = _Block(
        "p",
        f"Provenance: results of {len(prov.provenances)} provenances — the runs came from "
        "different code, libraries, CPU or BLAS (resumed with --allow-mixed-provenance); "
        "compare them with care (section Provenance).",
    )
    details = [
        _Block("h2", "Provenance"),
        _Block("table", table=provenance_table(prov), wide=True),
        _Block("list", items=tuple(runs_by_provenance(prov))),
    ]
    return [header], details


def _safe_name(run_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", run_id).strip("._") or "run"


def _history_title(episodes: pd.DataFrame, run_id: str) -> str:
    row = episodes[episodes["run_id"] == run_id]
    if row.empty:
        return run_id
    r = row.iloc[0]
    return (
        f"{run_id}: {r['scenario']}, {r['surface']}, {fmt_number(r['speed_kph'])} km/h, "
        f"controller {r['controller']}, driver {r['driver']}, seed {fmt_number(r['seed'])}"
    )


def _scorecard_html(card: Scorecard, surface: str) -> str:
    """One surface's scorecard: metrics down, controllers across, best cell marked."""
    esc = html.escape
    head = "".join(
        f'<th class="{"ref" if c == card.reference else ""}">{esc(c)}'
        + ("<br><small>reference</small>" if c == card.reference else "")
        + "</th>"
        for c in card.controllers
    )
    body = []
    for m, (header, direction) in SCORE_METRICS.items():
        cells = []
        for c in card.controllers:
            value, diff = cell_text(card, surface, c, m)
            best = c in card.best.get((surface, m), ())
            cls = ' class="best"' if best else ""
            star = " ★" if best else ""
            sub = f"<br><small>{esc(diff)}</small>" if diff and diff != "reference" else ""
            cells.append(f"<td{cls}>{esc(value)}{star}{sub}</td>")
        hint = {"lower": "lower is better", "higher": "higher is better"}.get(
            direction, "a design target"
        )
        body.append(
            f'<tr><th class="metric">{esc(header)}<br><small>{hint}</small></th>'
            + "".join(cells)
            + "</tr>"
        )
    return (
        f'<table class="scorecard"><thead><tr><th>{esc(surface)}</th>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _bounded(df: pd.DataFrame, limit: int, what: str) -> tuple[pd.DataFrame, str]:
    """The first ``limit`` rows of ``df`` and a sentence when rows were left out."""
    if len(df) <= limit:
        return df, ""
    return df.head(limit), (
        f"The first {limit} of {len(df)} {what} are shown; the whole table is in the batch "
        "folder's CSV/Parquet files."
    )


def write_report(
    out_dir: str | Path, max_history_runs: int = 16, reference: str | None = None
) -> tuple[Path, Path]:
    """Write the batch report of a batch output folder.

    The report answers first: a scorecard per surface (controllers side by
    side, paired against ``reference`` over matched runs,
    :mod:`reports.scorecard`), then incidents and the run summary, the
    aggregates, the figures, the passivity tables and last the per-segment
    tables (sortable and filterable; at most :data:`MAX_INLINE_ROWS` rows
    each in the page).

    Parameters
    ----------
    out_dir
        The batch output folder ``DIR`` (see the module docstring).
    max_history_runs
        Most time-history figures (one per surface).
    reference
        Controller (declared name) the scorecard pairs the others against;
        ``None``: ``proposed`` where the batch ran it, else the first
        controller by name (the report says so).

    Returns
    -------
    markdown, html
        ``DIR/report.md`` and the self-contained ``DIR/report.html``; the
        figures are in ``DIR/figures/`` and the tidy aggregates in
        ``DIR/tables/``.

    Raises
    ------
    ConfigFileError
        ``DIR``, ``segments`` or ``episodes`` is missing or unreadable; nothing
        is written then.
    ParameterError
        ``reference`` is not a controller of the batch.
    """
    batch = load_batch(out_dir)
    root, seg, ep = batch.root, batch.segments, batch.episodes
    controllers = sorted((set(seg["controller"]) | set(ep["controller"])) - {MISSING})
    if reference is None:
        reference = PROPOSED if PROPOSED in controllers or not controllers else controllers[0]
        if reference != PROPOSED:
            batch.notes.append(
                f"no {PROPOSED!r} runs: the scorecard pairs against {reference!r} "
                "(choose with --reference)"
            )
    elif controllers and reference not in controllers:
        raise ParameterError(
            "--reference", f"must be a controller of the batch, one of {controllers}"
        )
    check_report_outputs(root)
    out = ReportOutputs(root)  # its files only: staged in .sbw-batch/tmp, then renamed
    try:
        return _write_report(batch, out, max_history_runs, reference)
    finally:
        out.discard()


def _write_report(
    batch: BatchTables, out: ReportOutputs, max_history_runs: int, reference: str
) -> tuple[Path, Path]:
    root, seg, ep = batch.root, batch.segments, batch.episodes
    controllers = sorted((set(seg["controller"]) | set(ep["controller"])) - {MISSING})
    summary, failed, incidents = run_summary(ep, seg, batch.sweep)
    history_runs, history_notes = select_history_runs(batch, max_history_runs, reference)
    passivity = read_passivity_tables(root)
    feel_stats = aggregate(seg, ("surface", "controller"), tuple(FEEL_METRICS))
    card = build_scorecard(run_values(scored_view(seg), ep), reference)

    figures = [f"history_{_safe_name(r)}.png" for r in history_runs] + [
        "paired_differences.png", "convergence.png", "paired_estimates.png",
        "feel_comparison.png", "passivity_gamma.png",
    ]  # fmt: skip
    tables = [f"by_{name}.csv" for name, _ in GROUPINGS] + [
        "scorecard.csv", "passivity_gamma.csv", "gamma_choice.csv",
    ]  # fmt: skip
    out.check(
        [
            "report.md",
            "report.html",
            *(f"figures/{f}" for f in figures),
            *(f"tables/{t}" for t in tables),
        ]
    )  # fmt: skip  (before any figure is made)
    links: dict[Path, str] = {}

    def figure(name: str) -> Path:
        links[path := out.stage(f"figures/{name}")] = f"figures/{name}"
        return path

    for name, by in GROUPINGS:
        aggregate(seg, by).to_csv(out.stage(f"tables/by_{name}.csv"), index=False)
    card.tidy.to_csv(out.stage("tables/scorecard.csv"), index=False)
    if passivity is not None:
        passivity.curves.to_csv(out.stage("tables/passivity_gamma.csv"), index=False)
        passivity.choices.to_csv(out.stage("tables/gamma_choice.csv"), index=False)
    provenance_header, provenance_details = provenance_blocks(root)

    blocks = _header_blocks(batch, controllers) + provenance_header
    blocks += _scorecard_blocks(card, reference, figure)
    blocks += provenance_details
    blocks += _incident_blocks(failed, incidents)
    blocks += _summary_blocks(batch, summary)
    blocks += _figure_blocks(batch, history_runs, history_notes, feel_stats, passivity, figure)
    blocks += _passivity_blocks(passivity)
    blocks += _segment_blocks(seg)

    md_path, html_path = root / "report.md", root / "report.html"
    out.stage("report.md").write_text(_render_md(blocks, root, links), encoding="utf-8")
    html_text = _render_html(blocks, f"SBW batch report: {root.name}")
    out.stage("report.html").write_text(html_text, encoding="utf-8")
    out.publish()  # every file into place at once, over the last report's files only
    return md_path, html_path


def _header_blocks(batch: BatchTables, controllers: list[str]) -> list[_Block]:
    """The report's title, its one-line inventory and the loader's notes."""
    root, seg, ep = batch.root, batch.segments, batch.episodes
    surfaces = sorted((set(seg["surface"]) | set(ep["surface"])) - {MISSING})
    drivers = sorted((set(seg["driver"]) | set(ep["driver"])) - {MISSING})
    n_ok = int((ep["status"] == "ok").sum())
    blocks: list[_Block] = [
        _Block("h1", f"Steer-by-wire batch report: {root.name}"),
        _Block(
            "p",
            f"{len(ep)} runs ({n_ok} ok, {len(ep) - n_ok} failed), {len(seg)} road segments. "
            f"Surfaces: {', '.join(surfaces) or MISSING}. Controllers: "
            f"{', '.join(controllers) or MISSING}. Drivers: {', '.join(drivers) or MISSING}.",
        ),
    ]
    if batch.notes:
        blocks.append(_Block("list", items=tuple(batch.notes)))
    return blocks


def _scorecard_blocks(
    card: Scorecard, reference: str, figure: Callable[[str], Path]
) -> list[_Block]:
    """Section 1: the scorecard per surface and the paired-difference figure."""
    blocks: list[_Block] = []
    blocks.append(_Block("h2", "Scorecard"))
    dup = (
        f" Seeds that gave a scenario identical results are counted once "
        f"({card.duplicate_seeds} duplicate runs or pairs left out)."
        if card.duplicate_seeds
        else " No two seeds gave identical results."
    )
    blocks.append(
        _Block(
            "p",
            f"How to read this: per surface, each controller's mean over its runs and, below "
            f"it, the paired difference against the reference {reference!r} (controller − "
            "reference) over matched runs (same scenario, speed, driver, seed and faults) with "
            "its 95 % bootstrap interval and the number of matched runs n. ★ marks the best "
            "mean where a direction is better (HF torque and the estimator); torque gradient "
            "and hysteresis are design targets and have no best. The estimator counts "
            "identifiable segments only (converged k of n identifiable). Tidy numbers: "
            "tables/scorecard.csv." + dup,
        )
    )
    if not card.surfaces:
        blocks.append(_Block("p", "No run has a single-surface segment to score."))
    for surface in card.surfaces:
        frame = scorecard_frame(card, surface)
        blocks.append(
            _Block(
                "raw",
                f"**{surface}**\n\n" + _md_table(frame),
                html=f'<div class="scorewrap">{_scorecard_html(card, surface)}</div>',
            )
        )
    p, notes = plot_paired_differences(
        card.tidy, {m: h for m, (h, _) in SCORE_METRICS.items()}, reference,
        figure("paired_differences.png"),
    )  # fmt: skip
    blocks.append(
        _Block(
            "figure",
            f"Paired difference of each controller against {reference} per surface: dot the "
            "mean over matched runs, bar its 95 % bootstrap interval.",
            items=tuple(notes),
            path=p,
        )
    )

    return blocks


def _incident_blocks(failed: pd.DataFrame, incidents: pd.DataFrame) -> list[_Block]:
    """Section 2: failed runs, and runs that collided, left the road or diverged."""
    blocks: list[_Block] = []
    blocks.append(_Block("h2", "Incidents"))
    blocks.append(_Block("h3", "Failed runs"))
    if len(failed):
        shown, cut = _bounded(failed, MAX_LIST_ROWS, "failed runs")
        blocks.append(_Block("table", table=shown, wide=True))
        if cut:
            blocks.append(_Block("p", cut))
    else:
        blocks.append(_Block("p", "No run failed."))
    blocks.append(_Block("h3", "Collisions, off-road and divergences"))
    blocks.append(
        _Block(
            "p",
            "How to read this: one row per run that collided, left the road or diverged; "
            "end_reason says what ended it (duration, route_end, left_road, collided, "
            "diverged, error), duration_s how long it ran of requested_duration_s, and why "
            "the likely cause from the run's peak grip demand (peak |a_y| over μ·g of its "
            "segments): from 0.98 on the car is at the friction limit, the manoeuvre asking "
            "more than the road can give.",
        )
    )
    if len(incidents):
        shown, cut = _bounded(incidents, MAX_LIST_ROWS, "incidents")
        blocks.append(_Block("table", table=shown, wide=True))
        if cut:
            blocks.append(_Block("p", cut))
    else:
        blocks.append(_Block("p", "No run collided, left the road or diverged."))

    return blocks


def _summary_blocks(batch: BatchTables, summary: pd.DataFrame) -> list[_Block]:
    """Section 3: the run summary, planned runs without a row, and the aggregates."""
    seg, ep = batch.segments, batch.episodes
    blocks = [_Block("h2", "Run summary"), _Block("table", table=summary)]
    if batch.sweep is not None:
        missing = sorted({str(r["run_id"]) for r in batch.sweep} - set(ep["run_id"]))
        if missing:
            shown_ids = missing[:20] + (
                [f"… and {len(missing) - 20} more"] if len(missing) > 20 else []
            )
            blocks.append(_Block("p", "Planned runs without an episode row (batch incomplete?):"))
            blocks.append(_Block("list", items=tuple(shown_ids)))

    blocks += [
        _Block("h2", "Aggregates"),
        _Block(
            "p",
            "Cells are mean ± std (n): each run's segments in the group are averaged first, "
            "then mean and standard deviation are taken over the runs (seeds, speeds, "
            "scenarios, drivers: a spread over different conditions, not an error bar; the "
            "scorecard above pairs the runs instead); n counts runs with a value, — means no "
            "value. The estimator columns use only identifiable segments, the estimate and "
            "the settled truth the same ones (paired), so their n agree; convergence time is "
            "over converged segments only and the converged fraction counts identifiable "
            "segments. Return-test numbers use complete windows only. Passivity margins are "
            "given only for controllers that render the steering model. Tidy numbers: "
            "tables/by_*.csv.",
        ),
        _Block("h3", "Road estimator, paired per surface × controller"),
        _Block(
            "p",
            "How to read this: of the segments of each surface and controller, those that "
            "excite the stiffness ratio (identifiable) are scored; the mean estimate and the "
            "mean settled truth are over the same paired n segments, and the estimate error "
            "is (est − true)/true per segment, mean ± std (n; segments whose truth is below "
            "0.02 have none). Converged: the estimate ends "
            "within max(10 % of the truth, 0.02) of it; its time runs from the segment start.",
        ),
        _Block("table", table=estimator_table(seg), wide=True),
        _Block("h3", "Return tests"),
        _Block(
            "p",
            "How to read this: one row per return-test scenario and controller; complete "
            "windows counts the releases whose 4 s window the run held whole, and overshoot "
            "and remaining angle are mean ± std (n) over those windows only.",
        ),
        _Block("table", table=return_table(seg), wide=True),
    ]
    titles = {
        "surface": "Per surface",
        "controller": "Per controller",
        "driver": "Per driver",
        "surface_controller": "Per surface × controller",
    }
    for name, by in GROUPINGS:
        blocks.append(_Block("h3", titles[name]))
        blocks.append(_Block("table", table=summary_table(seg, by), wide=True))

    return blocks


def _figure_blocks(
    batch: BatchTables,
    history_runs: list[str],
    history_notes: list[str],
    feel_stats: pd.DataFrame,
    passivity: PassivityTables | None,
    figure: Callable[[str], Path],
) -> list[_Block]:
    """Section 4: the time histories and the batch's figures (each drawn here)."""
    seg, ep = batch.segments, batch.episodes
    blocks: list[_Block] = []
    blocks.append(_Block("h2", "Figures"))
    for run_id in history_runs:
        path = figure(f"history_{_safe_name(run_id)}.png")
        try:
            hist = pd.read_parquet(batch.history_path(run_id))
        except Exception as exc:  # an optional file: report it, do not fail the report
            history_notes.append(f"history of {run_id} unreadable: {exc}")
            continue
        title = _history_title(ep, run_id)
        p, notes = plot_time_history(hist, path, title)
        blocks.append(
            _Block(
                "figure",
                f"Time history of {title} (chapter 7 style); dotted lines: segment boundaries.",
                items=tuple(notes),
                path=p,
            )
        )
    if history_notes:
        blocks.append(_Block("list", items=tuple(f"note: {n}" for n in history_notes)))
    p, notes = plot_convergence(seg, figure("convergence.png"))
    blocks.append(
        _Block(
            "figure",
            "Estimator convergence per surface on identifiable segments: convergence time "
            "against the segment's settled truth (left) and the estimate at the segment end "
            "against that truth, with the identity line and the band max(10 %, 0.02) (right).",
            items=tuple(notes),
            path=p,
        )
    )
    p, notes = plot_paired_estimates(seg, figure("paired_estimates.png"))
    blocks.append(
        _Block(
            "figure",
            "Paired estimate against settled truth per controller, one dot per identifiable "
            "segment coloured by surface (n per surface in the legend); title: paired n and "
            "mean (est − true)/true.",
            items=tuple(notes),
            path=p,
        )
    )
    p, notes = plot_feel_comparison(feel_stats, figure("feel_comparison.png"))
    blocks.append(
        _Block(
            "figure",
            "Feel metrics per controller and surface: torque gradient, hysteresis area and "
            "high-frequency torque RMS (mean ± std over runs of different conditions; the "
            "scorecard's paired differences are the comparison).",
            items=tuple(notes),
            path=p,
        )
    )
    if passivity is not None:
        observed = seg[["surface", "final_gamma"]] if "final_gamma" in seg else None
        p, notes = plot_passivity_gamma(
            passivity.curves, passivity.choices, figure("passivity_gamma.png"), observed,
            passivity.candidates,
        )  # fmt: skip
        blocks.append(
            _Block(
                "figure",
                "Passivity margins of (5.34a/b), corrected (5.35) and (5.33a), and effective "
                "damping (6.5) against γ; green: nominal rendering passive; grey: candidate γ "
                "(6.6); ★: chosen γ.",
                items=tuple(notes),
                path=p,
            )
        )

    return blocks


def _passivity_blocks(passivity: PassivityTables | None) -> list[_Block]:
    """Section 5: the passivity set-up, the nominal rendering per γ and the γ choices."""
    blocks: list[_Block] = []
    blocks.append(_Block("h2", "Passivity and the γ choice"))
    if passivity is None:
        names = f"{PASSIVITY_CURVES}, {PASSIVITY_CHOICES}, {PASSIVITY_SETUP}"
        blocks.append(_Block("p", NO_PASSIVITY_TABLES.format(names=names)))
    else:
        curves = passivity.curves
        blocks.append(_Block("list", items=tuple(f"{k}: {v}" for k, v in passivity.setup.items())))
        blocks.append(_Block("h3", "Nominal rendering per candidate γ"))
        candidate = _as_bool(curves["candidate"]).fillna(False).astype(bool)
        nominal = curves[(curves["case"] == curves["case"].iloc[0]) & candidate]
        blocks.append(
            _Block(
                "table", table=_formatted(nominal.drop(columns=["case", "candidate"])), wide=True
            )
        )
        blocks.append(_Block("h3", "γ chosen by the update (6.5, 6.6) per case"))
        blocks.append(_Block("table", table=_formatted(passivity.choices), wide=True))

    return blocks


def _segment_blocks(seg: pd.DataFrame) -> list[_Block]:
    """Section 6: every scored segment, in column families, bounded inline."""
    blocks: list[_Block] = []
    blocks.append(_Block("h2", "Per-segment results"))
    blocks.append(
        _Block(
            "p",
            "Every scored road segment, numbers to 4 significant digits, split into column "
            "families; each table leads with the run, the segment's index in the run and its "
            "id, so rows of the same segment line up across tables. Click a header to sort, "
            "type in the boxes under it to filter. Passivity margins are empty for "
            "controllers that do not render the steering model. The whole table is "
            "segments.csv / segments.parquet.",
        )
    )
    families = segment_tables(seg, formatted=False)
    for i, (title, how, table) in enumerate(families):
        shown, cut = _bounded(table, MAX_INLINE_ROWS, "segments")
        blocks.append(_Block("h3", title))
        blocks.append(_Block("p", "How to read this: " + how + (" " + cut if cut else "")))
        blocks.append(_Block("datatable", f"segments-{i}", table=shown, wide=True))

    return blocks
