"""Two batch folders compared run by run: is the new version better, or the same.

Runs of the two folders are paired by what they ran (:data:`PAIR_KEY`:
scenario, surface, speed, controller by its declared name, driver, seed and
faults), not by run id, so a folder of a changed code version or another
machine pairs with the old one.  For every numeric per-segment metric the
comparison gives, over the paired runs, the mean difference ``B − A`` of the
runs' means (estimator columns over identifiable segments only, as in the
report) with a 95 % percentile bootstrap interval
(:func:`reports.scorecard.bootstrap_mean_ci`, fixed seed), overall and per
controller, and lists the runs found in one folder only.

With a relative tolerance the comparison is a check: every value the two
folders share — each metric of each paired segment (same run key and segment
index) — must agree within ``|b − a| ≤ tol · max(|a|, |b|)`` (NaN agrees with
NaN only); the first differences are named.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from reports.report import (
    MISSING,
    _Block,
    _render_html,
    _render_md,
    _write_text,
    load_batch,
    scored_view,
)
from reports.scorecard import BOOTSTRAP_SEED, bootstrap_mean_ci
from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.tables import EPISODES, TEXT_DTYPES

PAIR_KEY = ("scenario", "surface", "speed_kph", "controller", "driver", "seed", "faults")
"""What two runs share to be paired."""
NOT_METRICS = frozenset(
    {"segment_index", "seed", "speed_kph", "start_s", "end_s", "duration_s", "mu"}
)
"""Numeric columns that describe the segment rather than score it."""
MAX_LISTED = 20
"""Most differences named in the text and on stderr."""


@dataclass(frozen=True)
class Comparison:
    """The comparison of two batch folders (see the module docstring).

    Attributes
    ----------
    a, b
        The two folders.
    matched_runs
        Runs paired between them (a run over several surfaces is paired per
        surface, and counted once here).
    only_in_a, only_in_b
        Run ids found in one folder only (sorted).
    metrics
        ``metric -> {"mean_difference", "ci95_low", "ci95_high", "n"}`` (B − A).
    by_controller
        ``controller -> metric -> same``.
    reference, against_reference
        With a reference controller: per other controller and metric, the
        change of its paired difference to the reference,
        ``(B_c − B_ref) − (A_c − A_ref)`` over the conditions all four share.
    tolerance
        The relative tolerance checked, or ``None``.
    differences
        With a tolerance: the shared values outside it, as sentences (at most
        :data:`MAX_LISTED`), and ``n_differences`` their number.
    notes
        Runs that could not be paired unambiguously.
    """

    a: Path
    b: Path
    matched_runs: int
    only_in_a: list[str]
    only_in_b: list[str]
    metrics: dict[str, dict[str, float | int | None]]
    by_controller: dict[str, dict[str, dict[str, float | int | None]]]
    tolerance: float | None = None
    differences: list[str] = field(default_factory=list)
    n_differences: int = 0
    notes: list[str] = field(default_factory=list)
    reference: str | None = None
    against_reference: dict[str, dict[str, dict[str, float | int | None]]] = field(
        default_factory=dict
    )

    @property
    def within_tolerance(self) -> bool | None:
        """Whether every shared value agrees within :attr:`tolerance` (``None`` without one)."""
        return None if self.tolerance is None else self.n_differences == 0

    def to_json(self) -> dict[str, Any]:
        """The ``compare --json`` object."""
        out: dict[str, Any] = {
            "a": str(self.a), "b": str(self.b), "matched_runs": self.matched_runs,
            "only_in_a": self.only_in_a, "only_in_b": self.only_in_b,
            "metrics": self.metrics, "by_controller": self.by_controller, "notes": self.notes,
        }  # fmt: skip
        if self.reference is not None:
            out["reference"] = self.reference
            out["against_reference"] = self.against_reference
        if self.tolerance is not None:
            out["tolerance"] = self.tolerance
            out["within_tolerance"] = self.within_tolerance
            out["differences"] = self.differences
            out["n_differences"] = self.n_differences
        return out


def _keyed(seg: pd.DataFrame, ep: pd.DataFrame) -> pd.DataFrame:
    """Segments with the pair key filled from the episodes and made comparable."""
    out = seg.copy()
    epi = ep.drop_duplicates("run_id").set_index("run_id")
    for col in PAIR_KEY:
        if col in epi.columns and (col not in out.columns or col == "speed_kph"):
            out[col] = out["run_id"].map(epi[col])
        elif col not in out.columns:
            out[col] = MISSING
    for col in PAIR_KEY:
        if EPISODES[col].dtype not in TEXT_DTYPES:  # speed_kph, seed
            out[col] = pd.to_numeric(out[col], errors="coerce").astype(float).round(6).fillna(-1)
        else:
            out[col] = out[col].astype(str)
    return out


def _run_key(seg: pd.DataFrame) -> pd.Series:
    return seg[list(PAIR_KEY)].astype(str).agg("|".join, axis=1)


def _metric_columns(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    cols = []
    for c in a.columns:
        if c in b.columns and c not in NOT_METRICS and c not in PAIR_KEY:
            if pd.api.types.is_float_dtype(a[c]) and pd.api.types.is_float_dtype(b[c]):
                cols.append(c)
    return cols


def _stats(d: pd.DataFrame, metrics: list[str], rng: np.random.Generator) -> dict[str, Any]:
    out: dict[str, dict[str, float | int | None]] = {}
    for m in metrics:
        v = d[m].dropna().to_numpy(dtype=float)
        mean, low, high = bootstrap_mean_ci(v, rng)
        out[m] = {
            "mean_difference": _num(mean), "ci95_low": _num(low), "ci95_high": _num(high),
            "n": int(v.size),
        }  # fmt: skip
    return out


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _differs(a: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    both_nan = np.isnan(a) & np.isnan(b)
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(invalid="ignore"):
        close = np.abs(b - a) <= tol * scale
    return ~(both_nan | close)


def compare_batches(
    a_dir: str | Path,
    b_dir: str | Path,
    tolerance: float | None = None,
    reference: str | None = None,
) -> Comparison:
    """Compare two batch folders.

    Parameters
    ----------
    a_dir, b_dir
        The batch folders (A the baseline, differences are B − A).
    tolerance
        Relative tolerance of the check, 0 … 1; ``None``: no check.
    reference
        A controller of both folders to give the other controllers' change
        against (``None``: none).

    Raises
    ------
    ConfigFileError
        A folder is not a readable batch folder (:func:`reports.report.load_batch`).
    ParameterError
        ``tolerance`` out of range, or ``reference`` not a controller of both.
    """
    if tolerance is not None and not (math.isfinite(tolerance) and 0.0 <= tolerance <= 1.0):
        raise ParameterError(
            "--tolerance", f"must be a relative tolerance in [0, 1], got {tolerance}"
        )
    ta, tb = load_batch(a_dir), load_batch(b_dir)
    notes: list[str] = []
    sa = _keyed(scored_view(ta.segments), ta.episodes)
    sb = _keyed(scored_view(tb.segments), tb.episodes)
    sa["_key"], sb["_key"] = _run_key(sa), _run_key(sb)
    metrics = _metric_columns(sa, sb)

    def runs_of(s: pd.DataFrame, name: str) -> pd.DataFrame:
        ids = s.groupby("_key")["run_id"].nunique()
        twice = ids[ids > 1]
        if len(twice):
            notes.append(
                f"{name}: {len(twice)} run keys name more than one run (the first is paired)"
            )
        first = s.drop_duplicates("_key")[["_key", "run_id", "controller"]]
        return first.set_index("_key")

    ra, rb = runs_of(sa, "A"), runs_of(sb, "B")
    shared = ra.index.intersection(rb.index)
    only_a = sorted(ra.loc[ra.index.difference(rb.index), "run_id"].astype(str))
    only_b = sorted(rb.loc[rb.index.difference(ra.index), "run_id"].astype(str))
    keep_a = sa[sa["run_id"].isin(ra.loc[shared, "run_id"])]
    keep_b = sb[sb["run_id"].isin(rb.loc[shared, "run_id"])]
    mean_a = keep_a.groupby("_key")[metrics].mean()
    mean_b = keep_b.groupby("_key")[metrics].mean()
    diff = (mean_b - mean_a.reindex(mean_b.index)).reindex(shared)
    diff["controller"] = ra.loc[shared, "controller"].to_numpy()
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    overall = _stats(diff, metrics, rng)
    per_controller = {
        str(c): _stats(g, metrics, rng) for c, g in diff.groupby("controller", sort=True)
    }
    against: dict[str, dict[str, dict[str, float | int | None]]] = {}
    if reference is not None:
        both = set(sa["controller"]) & set(sb["controller"])
        if reference not in both:
            raise ParameterError(
                "--reference", f"must be a controller of both folders, one of {sorted(both)}"
            )
        cond = (
            diff.index.to_series()
            .str.split("|")
            .map(
                lambda parts: "|".join(
                    p for i, p in enumerate(parts) if i != PAIR_KEY.index("controller")
                )
            )
        )
        d = diff.assign(_cond=cond.to_numpy())
        ref = d[d["controller"] == reference].set_index("_cond")[metrics]
        for c, g in d[d["controller"] != reference].groupby("controller", sort=True):
            rel = g.set_index("_cond")[metrics].sub(ref, fill_value=np.nan).dropna(how="all")
            rel = rel.loc[rel.index.intersection(ref.index)]
            against[str(c)] = _stats(rel, metrics, rng)
    differences: list[str] = []
    n_diff = 0
    if tolerance is not None:
        idx = "segment_index" if "segment_index" in sa.columns else "segment_id"
        ja = keep_a.set_index(["_key", idx])
        jb = keep_b.set_index(["_key", idx])
        common = ja.index.intersection(jb.index)
        ja, jb = ja.loc[common], jb.loc[common]
        for m in metrics:
            bad = _differs(ja[m].to_numpy(float), jb[m].to_numpy(float), tolerance)
            n_diff += int(bad.sum())
            for pos in np.flatnonzero(bad)[: max(0, MAX_LISTED - len(differences))]:
                run = f"{ja['run_id'].iloc[pos]} ({ja['controller'].iloc[pos]})"
                seg = ja.index[pos][1]
                va, vb = float(ja[m].iloc[pos]), float(jb[m].iloc[pos])
                differences.append(f"{run} segment {seg}: {m} {va:.6g} (A) vs {vb:.6g} (B)")
    return Comparison(
        Path(a_dir), Path(b_dir), int(ra.loc[shared, "run_id"].nunique()), only_a, only_b,
        overall, per_controller,
        tolerance, differences, n_diff, notes, reference, against,
    )  # fmt: skip


def _table(stats: dict[str, dict[str, float | int | None]]) -> pd.DataFrame:
    def f(v: float | int | None) -> str:
        return MISSING if v is None else f"{v:.4g}"

    rows = [
        {
            "metric": m, "mean difference (B − A)": f(s["mean_difference"]),
            "95 % interval": (
                MISSING if s["ci95_low"] is None else f"[{f(s['ci95_low'])}, {f(s['ci95_high'])}]"
            ),
            "paired runs": str(s["n"]),
        }
        for m, s in stats.items()
    ]  # fmt: skip
    return pd.DataFrame(rows, columns=["metric", "mean difference (B − A)", "95 % interval",
                                       "paired runs"])  # fmt: skip


def write_comparison(result: Comparison, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``compare.md`` and ``compare.html`` (the report's style) into ``out_dir``.

    Raises
    ------
    ConfigFileError
        ``out_dir`` exists and is not a folder.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigFileError(str(out), "exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    blocks = [
        _Block("h1", f"Batch comparison: {result.a.name} (A) → {result.b.name} (B)"),
        _Block(
            "p",
            f"A = {result.a}, B = {result.b}. {result.matched_runs} runs paired by scenario, "
            "surface, speed, controller, driver, seed and faults; differences are B − A of "
            "each run's mean over its segments (the estimator over identifiable segments), "
            "averaged over the paired runs with a 95 % bootstrap interval.",
        ),
    ]
    if result.tolerance is not None:
        verdict = (
            f"every shared value agrees within a relative {result.tolerance:g}"
            if result.within_tolerance
            else f"{result.n_differences} shared values differ by more than a relative "
            f"{result.tolerance:g}"
        )
        blocks += [_Block("h2", "Tolerance check"), _Block("p", verdict + ".")]
        if result.differences:
            blocks.append(_Block("list", items=tuple(result.differences)))
    if result.notes:
        blocks.append(_Block("list", items=tuple(result.notes)))
    blocks += [_Block("h2", "Every controller"), _Block("table", table=_table(result.metrics))]
    for c, stats in result.by_controller.items():
        blocks += [_Block("h3", c), _Block("table", table=_table(stats))]
    if result.reference is not None:
        blocks.append(_Block("h2", f"Change against {result.reference}"))
        blocks.append(
            _Block(
                "p",
                f"(B_c − B_ref) − (A_c − A_ref) with ref = {result.reference}: how much a "
                "controller's difference to the reference moved between the folders.",
            )
        )
        for c, stats in result.against_reference.items():
            blocks += [_Block("h3", c), _Block("table", table=_table(stats))]
    blocks.append(_Block("h2", "Runs in one folder only"))
    for name, ids in (("A", result.only_in_a), ("B", result.only_in_b)):
        shown = ids[:MAX_LISTED] + ([f"… and {len(ids) - MAX_LISTED} more"] if len(ids) >
                                    MAX_LISTED else [])  # fmt: skip
        blocks.append(_Block("p", f"Only in {name}: {len(ids)} runs."))
        if shown:
            blocks.append(_Block("list", items=tuple(shown)))
    md, html = out / "compare.md", out / "compare.html"
    _write_text(md, _render_md(blocks, out))
    _write_text(html, _render_html(blocks, "SBW batch comparison"))
    return md, html


def comparison_json(result: Comparison) -> str:
    """The ``compare --json`` text."""
    return json.dumps(result.to_json(), indent=2, allow_nan=False)
