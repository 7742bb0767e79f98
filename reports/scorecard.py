"""The report's scorecard: controllers side by side, each paired against a reference.

Runs are *matched* when they share the scenario, surface, speed, driver, seed
and fault preset (:data:`MATCH_KEY`) and differ only in the controller.  For
each surface, each controller and each scorecard metric (:data:`SCORE_METRICS`)
the scorecard gives the controller's mean over its runs and, against the
reference controller, the mean paired difference ``controller − reference``
over the matched runs with a 95 % percentile bootstrap interval
(:data:`BOOTSTRAP_RESAMPLES` resamples of the matched runs, drawn by one
``numpy.random.Generator`` seeded with :data:`BOOTSTRAP_SEED`, so the report is
reproducible).

A run's value of a metric is the mean over its segments on that surface of
:func:`reports.report.scored_view` (the estimator over identifiable segments
only).  Seeds that give a scenario identical results (the own road without
traffic does not use its seed) are counted once: of the matched pairs that
differ only in the seed and agree in every metric of both controllers, one is
kept, and the scorecard says how many were dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sbw_eval.tables import EPISODES, TEXT_DTYPES

MATCH_KEY = ("scenario", "surface", "speed_kph", "driver", "seed", "faults")
"""Columns two runs share to be matched (they differ in the controller only)."""
SCORE_METRICS: dict[str, tuple[str, str]] = {
    "torque_gradient_nm_per_deg": ("torque gradient [N·m/deg]", "target"),
    "hysteresis_area_nm_deg": ("hysteresis area [N·m·deg]", "target"),
    "hf_torque_rms_nm": ("HF torque RMS [N·m]", "lower"),
    "abs_estimate_error": ("|estimate error| [-]", "lower"),
    "converged_fraction": ("converged [k/n]", "higher"),
    "convergence_time_s": ("convergence time [s]", "lower"),
}
"""Scorecard metrics: header (unit in brackets) and which direction is better
(``target``: a design choice, no best is marked)."""
BOOTSTRAP_SEED = 20261224
"""Seed of the bootstrap's ``numpy.random.Generator``."""
BOOTSTRAP_RESAMPLES = 2000
"""Bootstrap resamples of the matched runs."""
CONFIDENCE = 0.95
"""Coverage of the bootstrap interval."""


def bootstrap_mean_ci(
    values: np.ndarray, rng: np.random.Generator, resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float, float]:
    """Mean of ``values`` and its percentile bootstrap interval.

    Parameters
    ----------
    values
        Finite paired differences (1-D).
    rng
        The generator the resamples are drawn from.
    resamples
        Number of resamples, ≥ 1.

    Returns
    -------
    mean, low, high
        ``low``/``high`` are NaN for fewer than two values; identical values
        give an interval of width 0.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(v.mean())
    if v.size < 2:
        return mean, math.nan, math.nan
    idx = rng.integers(0, v.size, size=(resamples, v.size))
    means = v[idx].mean(axis=1)
    tail = 100.0 * (1.0 - CONFIDENCE) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return mean, float(min(low, mean)), float(max(high, mean))


def run_values(scored: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per run and surface: the match key, the controller and each metric.

    Parameters
    ----------
    scored
        Per-segment table as :func:`reports.report.scored_view` gives it.
    episodes
        Episode table (for ``speed_kph`` and ``scenario`` where the segments lack them).
    """
    seg = scored.copy()
    ep = episodes.set_index("run_id")
    for col in ("scenario", "speed_kph", "driver", "seed", "faults"):
        if col not in seg.columns or col == "speed_kph":
            if col in ep.columns:
                seg[col] = seg["run_id"].map(ep[col])
            else:
                seg[col] = "—" if col != "speed_kph" else math.nan
    if "estimate_error" in seg:
        seg["abs_estimate_error"] = seg["estimate_error"].astype(float).abs()
    ident = (
        seg["identifiable"].astype("boolean").fillna(False).astype(bool)
        if "identifiable" in seg
        else pd.Series(False, index=seg.index)
    )
    if "converged" in seg:
        conv = seg["converged"].astype("boolean").fillna(False).astype(float)
        seg["converged_fraction"] = conv.where(ident)
        seg["_k"] = conv.where(ident).fillna(0.0)
    else:
        seg["converged_fraction"] = math.nan
        seg["_k"] = 0.0
    seg["_n"] = ident.astype(float)
    if "convergence_time_s" in seg and "converged" in seg:
        ok = seg["converged"].astype("boolean").fillna(False).astype(bool)
        seg["convergence_time_s"] = seg["convergence_time_s"].astype(float).where(ok)
    metrics = list(SCORE_METRICS)
    for m in metrics:
        if m not in seg:
            seg[m] = math.nan
        seg[m] = seg[m].astype(np.float64)
    keys = ["run_id", "controller", *MATCH_KEY]
    for k in MATCH_KEY:
        if EPISODES[k].dtype not in TEXT_DTYPES:  # speed_kph, seed
            seg[k] = pd.to_numeric(seg[k], errors="coerce").astype(np.float64).fillna(-1.0)
        else:
            seg[k] = seg[k].astype(str)
    grouped = seg.groupby(keys, sort=True, dropna=False)
    out = grouped[metrics].mean()
    out["k"] = grouped["_k"].sum()
    out["n"] = grouped["_n"].sum()
    return out.reset_index()


@dataclass(frozen=True)
class ScoreCell:
    """One controller on one metric of one surface.

    Attributes
    ----------
    mean
        The controller's mean over its runs (duplicate seeds counted once).
    runs
        Runs with a value.
    diff, low, high
        Paired difference against the reference and its 95 % interval (NaN
        for the reference itself or without matched runs).
    pairs
        Matched runs with a value for both.
    k, n
        Converged and identifiable segments (the converged metric only).
    """

    mean: float
    runs: int
    diff: float = math.nan
    low: float = math.nan
    high: float = math.nan
    pairs: int = 0
    k: int = 0
    n: int = 0


@dataclass(frozen=True)
class Scorecard:
    """The scorecard of a batch.

    Attributes
    ----------
    reference
        The reference controller.
    surfaces, controllers
        In display order (the reference first).
    cells
        ``(surface, controller, metric) -> ScoreCell``.
    best
        ``(surface, metric) -> controllers`` with the best mean (metrics with
        a direction only; none where every controller ties).
    duplicate_seeds
        Matched pairs dropped because another seed gave identical results.
    tidy
        One row per surface, controller and metric (``tables/scorecard.csv``).
    """

    reference: str
    surfaces: tuple[str, ...]
    controllers: tuple[str, ...]
    cells: dict[tuple[str, str, str], ScoreCell]
    best: dict[tuple[str, str], tuple[str, ...]]
    duplicate_seeds: int
    tidy: pd.DataFrame


def _dedupe(values: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Drop runs of a controller that repeat another seed's results exactly."""
    metrics = [*SCORE_METRICS, "k", "n"]
    no_seed = ["controller", *(k for k in MATCH_KEY if k != "seed")]
    rounded = values[metrics].round(12).fillna(-9.87654321e300)
    dup = pd.concat([values[no_seed], rounded], axis=1).duplicated(keep="first")
    return values[~dup], int(dup.sum())


def _fmt_ci(low: float, high: float) -> str:
    return "" if not (math.isfinite(low) and math.isfinite(high)) else f"[{low:+.3g}, {high:+.3g}]"


def build_scorecard(values: pd.DataFrame, reference: str) -> Scorecard:
    """The scorecard of the per-run values of :func:`run_values`.

    Parameters
    ----------
    values
        One row per run and surface.
    reference
        Controller the others are paired against; when it has no runs the
        scorecard shows the means alone.
    """
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    surfaces = tuple(sorted(set(values["surface"]) - {"—", "mixed"}))
    named = sorted(set(values["controller"]) - {"—"})
    controllers = tuple([reference] if reference in named else []) + tuple(
        c for c in named if c != reference
    )
    deduped, dropped = _dedupe(values)
    pair_key = [k for k in MATCH_KEY if k != "surface"]
    cells: dict[tuple[str, str, str], ScoreCell] = {}
    best: dict[tuple[str, str], tuple[str, ...]] = {}
    rows = []
    duplicate_pairs = 0
    for surface in surfaces:
        on = values[values["surface"] == surface]
        on_dedup = deduped[deduped["surface"] == surface]
        ref = on[on["controller"] == reference].set_index(pair_key)
        for c in controllers:
            mine_all = on[on["controller"] == c]
            mine = on_dedup[on_dedup["controller"] == c]
            paired = None
            if c != reference and not ref.empty:
                joined = mine_all.set_index(pair_key).join(
                    ref[[*SCORE_METRICS, "k", "n"]], how="inner", suffixes=("", "_ref")
                )
                cols = [*SCORE_METRICS, "k", "n"]
                both = joined[cols + [f"{m}_ref" for m in cols]].round(12)
                both = both.fillna(-9.87654321e300).reset_index()
                no_seed = [k for k in pair_key if k != "seed"]
                dup = both[[*no_seed, *cols, *(f"{m}_ref" for m in cols)]].duplicated()
                duplicate_pairs += int(dup.sum())
                paired = joined[~dup.to_numpy()]
            for m in SCORE_METRICS:
                v = mine[m].dropna()
                kk, nn = int(mine["k"].sum()), int(mine["n"].sum())
                mean = float(kk / nn) if m == "converged_fraction" and nn else float(v.mean())
                if m == "converged_fraction" and not nn:
                    mean = math.nan
                cell = ScoreCell(mean=mean, runs=len(v), k=kk, n=nn)
                if paired is not None:
                    d = (paired[m] - paired[f"{m}_ref"]).dropna().to_numpy()
                    diff, low, high = bootstrap_mean_ci(d, rng)
                    cell = ScoreCell(
                        mean=mean, runs=len(v), diff=diff, low=low, high=high,
                        pairs=int(d.size), k=kk, n=nn,
                    )  # fmt: skip
                cells[(surface, c, m)] = cell
                rows.append(
                    {
                        "surface": surface, "controller": c, "metric": m, "mean": cell.mean,
                        "runs": cell.runs, "reference": reference,
                        "mean_difference": cell.diff, "ci95_low": cell.low,
                        "ci95_high": cell.high, "pairs": cell.pairs,
                    }
                )  # fmt: skip
        for m, (_, direction) in SCORE_METRICS.items():
            if direction == "target":
                continue
            scored = [
                (cells[(surface, c, m)].mean, c)
                for c in controllers
                if math.isfinite(cells[(surface, c, m)].mean)
            ]
            means = {round(v, 12) for v, _ in scored}
            if len(scored) >= 2 and len(means) > 1:
                top = min(means) if direction == "lower" else max(means)
                best[(surface, m)] = tuple(c for v, c in scored if round(v, 12) == top)
    return Scorecard(
        reference, surfaces, controllers, cells, best, dropped + duplicate_pairs,
        pd.DataFrame(rows),
    )  # fmt: skip


def cell_text(card: Scorecard, surface: str, controller: str, metric: str) -> tuple[str, str]:
    """The two lines of a scorecard cell: the value, and the paired difference."""
    cell = card.cells[(surface, controller, metric)]
    if not math.isfinite(cell.mean):
        return "—", ""
    if metric == "converged_fraction":
        value = f"{cell.k}/{cell.n}"
    else:
        value = f"{cell.mean:.3g}"
    if controller == card.reference:
        return value, "reference"
    if not math.isfinite(cell.diff):
        return value, "no matched runs"
    return value, f"Δ {cell.diff:+.3g} {_fmt_ci(cell.low, cell.high)} (n={cell.pairs})".strip()


def scorecard_frame(card: Scorecard, surface: str) -> pd.DataFrame:
    """The scorecard of one surface as display text: rows metrics, columns controllers."""
    rows = []
    for m, (header, _) in SCORE_METRICS.items():
        row = {"metric": header}
        for c in card.controllers:
            value, diff = cell_text(card, surface, c, m)
            mark = " ★" if c in card.best.get((surface, m), ()) else ""
            row[c] = f"{value}{mark}" + (f" · {diff}" if diff else "")
        rows.append(row)
    return pd.DataFrame(rows, columns=["metric", *card.controllers], dtype=object)


def controllers_in(values: pd.DataFrame) -> Sequence[str]:
    """Controllers with at least one run."""
    return sorted(set(values["controller"]) - {"—"})
