"""The batch report on a synthetic batch output folder.

:func:`build_batch_dir` writes a folder in the documented batch format:
2 surfaces × 2 controllers × 2 seeds of successful runs (3 road segments each,
a stored 100 Hz history each) and one failed run, from seeded random data.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from reports import write_report as reexported
from reports.report import (
    aggregate,
    estimator_table,
    fmt_mean_std,
    load_batch,
    return_table,
    run_summary,
    scored_view,
    segment_tables,
    write_report,
)
from sbw_eval.errors import ConfigFileError
from sbw_eval.history import STORED_COLUMNS
from sbw_eval.metrics.passivity_gamma import passivity_vs_gamma

SURFACES = {"dry": 0.85, "wet": 0.5}
CONTROLLERS = ("proposed", "rack-force")
SEEDS = (0, 1)
FAILED_RUN = "weave-wet-position-error-s0"
FAILED_MSG = "SimulationError: hand-wheel angle diverged at t = 3.20 s"
SEGMENT_S = 3.0
N_SEGMENTS = 3

SEGMENT_METRICS = (
    "torque_at_zero_deg_nm", "torque_gradient_nm_per_deg", "hysteresis_area_nm_deg",
    "hysteresis_width_deg", "hysteresis_torque_width_nm", "steering_sensitivity_g_per_100deg",
    "transition_torque_deadband_deg", "transition_torque_at_5deg_nm",
    "transition_torque_at_10deg_nm", "transition_gradient_5_10_nm_per_deg",
    "return_overshoot_deg", "return_remaining_deg", "hf_torque_rms_nm", "min_margin_5_33a",
    "min_margin_5_35", "generated_energy_j",
)  # fmt: skip


def run_id_of(surface: str, controller: str, seed: int) -> str:
    return f"weave-{surface}-{controller}-s{seed}"


def _history(rng: np.random.Generator, mu: float, proposed: bool, nan_estimator: bool):
    t = np.arange(1, int(N_SEGMENTS * SEGMENT_S * 100) + 1) / 100.0
    theta = 20.0 * np.sin(2 * np.pi * 0.3 * t) + rng.normal(0, 0.05, t.size)
    true = np.where(t < 1.0, np.nan, 1.0 - 0.25 * (0.85 - mu))
    est = true + 0.3 * np.exp(-t / 1.5) + rng.normal(0, 0.01, t.size)
    rho = np.clip(est, 0.2, 1.0) if proposed else np.ones_like(t)
    cols = {
        "time_s": t,
        "theta_deg": theta,
        "omega_dps": np.gradient(theta, t),
        "driver_torque_nm": 0.08 * theta + rng.normal(0, 0.05, t.size),
        "motor_torque_nm": 0.07 * theta + rng.normal(0, 0.05, t.size),
        "rack_load_nm": 30.0 * theta,
        "mu": np.full(t.size, mu),
        "estimated_stiffness_ratio": np.full(t.size, np.nan) if nan_estimator else est,
        "true_stiffness_ratio": np.full(t.size, np.nan) if nan_estimator else true,
        "rho_d": rho,
        "rho_f": rho,
        "rho_k": rho,
        "gamma": np.where(t < 1.0, 0.93, 0.85),
        "margin_5_33a": np.full(t.size, 0.0102),
        "margin_5_35": np.full(t.size, 0.066),
        "speed_kph": np.full(t.size, 60.0),
        "lateral_acc_mps2": 3.0 * np.sin(2 * np.pi * 0.3 * t),
        "lateral_offset_m": 0.1 * np.sin(t),
        "segment_id": [f"s{int(x // SEGMENT_S)}" for x in t - 1e-9],
    }
    return pd.DataFrame(cols, columns=list(STORED_COLUMNS))


def build_batch_dir(
    root: Path,
    *,
    fmt: str = "parquet",
    nan_estimator: bool = False,
    passivity: bool = True,
    runs_csv: bool = False,
    seed: int = 7,
) -> dict[str, object]:
    """Write a synthetic batch output folder at ``root``; return what it holds.

    With ``runs_csv`` the ``attempts`` and ``wall_s`` columns go to ``runs.csv``
    instead of the episode table, as the batch engine writes them.  With
    ``passivity`` the passivity tables are stored beside them as the batch
    stores them (:mod:`sbw_eval.metrics.passivity_gamma`).
    """
    rng = np.random.default_rng(seed)
    (root / "histories").mkdir(parents=True)
    seg_rows, ep_rows, sweep = [], [], []
    for surface, mu in SURFACES.items():
        for controller in CONTROLLERS:
            for s in SEEDS:
                rid = run_id_of(surface, controller, s)
                ident = {"run_id": rid, "scenario": "weave", "env": "sbw/Road-v0",
                         "controller": controller, "driver": "weave"}  # fmt: skip
                sweep.append({**ident, "surface": surface, "speed_kph": 60.0, "seed": s})
                proposed = controller == "proposed"
                for k in range(N_SEGMENTS):
                    m = {c: float(rng.normal(1.0, 0.1)) for c in SEGMENT_METRICS}
                    m["return_overshoot_deg"] = np.nan  # not a return test: NaN-only column
                    m["return_remaining_deg"] = np.nan
                    m["torque_gradient_nm_per_deg"] = (0.06 if mu > 0.6 else 0.045) * m[
                        "torque_gradient_nm_per_deg"
                    ]
                    m["hf_torque_rms_nm"] *= 0.05 if proposed else 0.12
                    m["min_margin_5_35"] = 0.06 + rng.normal(0, 0.005)
                    # the last segment of each run excites nothing: no estimator score
                    excited = k < N_SEGMENTS - 1 and not nan_estimator
                    conv = bool(rng.random() < 0.75) and excited
                    true = 1.0 - 0.25 * (0.85 - mu)
                    est = true + rng.normal(0, 0.03)
                    e = {
                        "identifiable": excited,
                        "excitation_rad": 0.05 if excited else 0.002,
                        "est_rmse": abs(rng.normal(0.05, 0.01)) if excited else np.nan,
                        "est_bias": rng.normal(0, 0.02) if excited else np.nan,
                        "est_final_error": est - true if excited else np.nan,
                        "estimate_error": (est - true) / true if excited else np.nan,
                        "final_estimated_stiffness_ratio": est if excited else np.nan,
                        "settled_true_stiffness_ratio": true if excited else np.nan,
                    }
                    seg_rows.append(
                        {
                            **ident, "seed": s, "segment_index": k, "segment_id": f"s{k}",
                            "surface": surface, "mu": mu, "start_s": k * SEGMENT_S,
                            "end_s": (k + 1) * SEGMENT_S, "duration_s": SEGMENT_S,
                            "speed_min_kph": 59.0, "speed_max_kph": 61.0, **m,
                            "limit_cycle": False, "converged": conv,
                            "convergence_time_s": float(rng.uniform(0.5, 2.5)) if conv else np.nan,
                            "grip_demand_ratio": 0.3 / mu, "return_window_complete": None, **e,
                            "final_rho_d": min(est, 1.0) if proposed else np.nan,
                            "final_rho_f": min(est, 1.0) if proposed else np.nan,
                            "final_rho_k": min(est, 1.0) if proposed else np.nan,
                            "final_gamma": 0.85 if proposed else 0.93,
                        }
                    )  # fmt: skip
                ep_rows.append(
                    {
                        **ident, "surface": surface, "speed_kph": 60.0, "seed": s, "status": "ok",
                        "error": "", "attempts": 1, "duration_s": N_SEGMENTS * SEGMENT_S,
                        "requested_duration_s": N_SEGMENTS * SEGMENT_S,
                        "end_reason": "left_road" if surface == "wet" and s == 1 else "duration",
                        "collided": False, "left_road": surface == "wet" and s == 1,
                        "diverged": False, "diverged_at_s": np.nan,
                        "max_abs_lateral_offset_m": 0.4, "n_segments": N_SEGMENTS, "wall_s": 1.2,
                    }
                )  # fmt: skip
                hist = _history(rng, mu, proposed, nan_estimator)
                hist.to_parquet(root / "histories" / f"{rid}.parquet")
    ep_rows.append(
        {
            "run_id": FAILED_RUN, "scenario": "weave", "env": "sbw/Road-v0",
            "controller": "position-error", "driver": "weave", "surface": "wet",
            "speed_kph": 60.0, "seed": 0, "status": "failed", "error": FAILED_MSG, "attempts": 2,
            "end_reason": "error", "requested_duration_s": 8.0, "duration_s": np.nan,
            "collided": False, "left_road": False, "diverged": True,
            "diverged_at_s": 3.2, "max_abs_lateral_offset_m": np.nan, "n_segments": 0,
            "wall_s": 0.4,
        }
    )  # fmt: skip
    sweep.append({"run_id": FAILED_RUN, "surface": "wet", "controller": "position-error"})
    segments, episodes = pd.DataFrame(seg_rows), pd.DataFrame(ep_rows)
    if runs_csv:
        episodes[["run_id", "attempts", "wall_s"]].to_csv(root / "runs.csv", index=False)
        episodes = episodes.drop(columns=["attempts", "wall_s"])
    if fmt == "parquet":
        segments.to_parquet(root / "segments.parquet")
        episodes.to_parquet(root / "episodes.parquet")
    else:
        segments.to_csv(root / "segments.csv", index=False)
        episodes.to_csv(root / "episodes.csv", index=False)
    (root / "sweep.json").write_text(json.dumps(sweep), encoding="utf-8")
    if passivity:
        curves, choices, setup = passivity_vs_gamma(segments)
        for stem, table in (("passivity_gamma", curves), ("gamma_choice", choices)):
            if fmt == "parquet":
                table.to_parquet(root / f"{stem}.parquet")
            else:
                table.to_csv(root / f"{stem}.csv", index=False)
        (root / "passivity_setup.json").write_text(json.dumps(setup), encoding="utf-8")
    return {"segments": segments, "episodes": episodes}


def _assert_image(path: Path) -> None:
    assert path.read_bytes()[:4] == b"\x89PNG"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 150 and img.shape[1] > 150, img.shape
    pixels = img.reshape(-1, img.shape[-1])
    assert len(np.unique(pixels[:: max(1, len(pixels) // 20000)], axis=0)) > 10, "one colour"


EXPECTED_FIGURES = {
    "convergence.png",
    "feel_comparison.png",
    "passivity_gamma.png",
    "paired_estimates.png",
    "paired_differences.png",
} | {f"history_{run_id_of(s, 'proposed', 0)}.png" for s in SURFACES}


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("batch") / "out"
    build_batch_dir(root)
    md, html = write_report(root)
    return root, md, html


@pytest.mark.slow
def test_writes_report_and_every_figure(report: tuple[Path, Path, Path]) -> None:
    root, md, html = report
    assert md == root / "report.md" and html == root / "report.html"
    assert md.stat().st_size > 1000 and html.stat().st_size > 10000
    figures = {p.name for p in (root / "figures").glob("*.png")}
    assert figures == EXPECTED_FIGURES
    for name in figures:
        _assert_image(root / "figures" / name)
    assert not list(root.rglob("*.tmp*"))
    assert {p.name for p in (root / "tables").glob("*.csv")} >= {
        "by_surface.csv", "by_controller.csv", "by_driver.csv", "by_surface_controller.csv",
        "passivity_gamma.csv", "gamma_choice.csv",
    }  # fmt: skip


@pytest.mark.slow
def test_html_is_self_contained_with_tables(report: tuple[Path, Path, Path]) -> None:
    _, _, html_path = report
    html = html_path.read_text(encoding="utf-8")
    assert html.count('<img src="data:image/png;base64,') == len(EXPECTED_FIGURES)
    assert "http://" not in html and "https://" not in html and "<link" not in html
    # scripts: the embedded DataTables bundle, its start-up module and the tables' rows only
    scripts = re.findall(r"<script([^>]*)>", html)
    assert scripts and all("src=" not in a for a in scripts)
    assert {a.strip() for a in scripts} <= {
        'type="module"',
        'type="application/octet-stream" id="sbw-dt-src"',
        'type="application/octet-stream" id="sbw-dt-css"',
    } | {f'type="application/json" id="segments-{i}-data"' for i in range(8)}
    # the per-segment table: its header and one row per (run, segment)
    assert "<th>hysteresis_area_nm_deg</th>" in html and "<th>final_rho_k</th>" in html
    for surface in SURFACES:
        for controller in CONTROLLERS:
            for s in SEEDS:
                assert html.count(f'["{run_id_of(surface, controller, s)}",') >= N_SEGMENTS
    assert FAILED_RUN in html and "diverged at t = 3.20 s" in html


@pytest.mark.slow
def test_markdown_content(report: tuple[Path, Path, Path]) -> None:
    _, md_path, _ = report
    md = md_path.read_text(encoding="utf-8")
    for word in (*SURFACES, *CONTROLLERS, "weave"):
        assert word in md
    assert FAILED_RUN in md and FAILED_MSG in md
    for heading in ("Per surface", "Per controller", "Per driver", "Per surface × controller"):
        assert f"### {heading}\n" in md
    assert "| runs failed | 1 |" in md and "| runs ok | 8 |" in md
    assert "| runs that left the road | 2 |" in md
    assert " ± " in md and "(4)" in md  # mean ± std (n) over 4 runs per surface
    for name in EXPECTED_FIGURES:
        assert f"(figures/{name})" in md
    assert "| return_overshoot_deg |" in md or "return_overshoot_deg" in md


@pytest.mark.slow
def test_aggregate_is_over_runs(report: tuple[Path, Path, Path]) -> None:
    root, _, _ = report
    batch = load_batch(root)
    stats = aggregate(batch.segments, ("surface",), ("torque_gradient_nm_per_deg",))
    dry = stats[stats["surface"] == "dry"].iloc[0]
    per_run = batch.segments[batch.segments["surface"] == "dry"].groupby("run_id")[
        "torque_gradient_nm_per_deg"
    ]
    assert dry["n"] == 4
    assert np.isclose(dry["mean"], per_run.mean().mean())
    assert np.isclose(dry["std"], per_run.mean().std())
    assert fmt_mean_std(0.1234, 0.0123, 4) == "0.123 ± 0.012 (4)"
    assert fmt_mean_std(float("nan"), float("nan"), 0) == "—"
    assert fmt_mean_std(1.0, 0.0, 2) == "1.00 ± 0 (2)"
    assert fmt_mean_std(105.2, 44.0, 3) == "105 ± 44 (3)"
    assert fmt_mean_std(0.5, float("nan"), 1) == "0.500 ± — (1)"


@pytest.mark.slow
def test_nan_columns_and_csv_input(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root, fmt="csv", nan_estimator=True, runs_csv=True)
    md, html = reexported(root)
    text = md.read_text(encoding="utf-8")
    assert "skipped" in text  # the NaN-only estimator panels say so
    assert "lacks" not in text  # attempts and wall_s came from runs.csv
    assert f"| {FAILED_RUN} | weave | wet | position-error | weave | 0 | 2 |" in text
    assert "| wall time, sum over runs [s] | 10 |" in text
    for p in (root / "figures").glob("*.png"):
        _assert_image(p)
    assert len(list((root / "figures").glob("*.png"))) == len(EXPECTED_FIGURES)
    assert html.read_text(encoding="utf-8").count('<img src="data:image/png;base64,') == len(
        EXPECTED_FIGURES
    )


def test_missing_dir_raises_and_writes_nothing(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(ConfigFileError, match="nope"):
        write_report(missing)
    assert not missing.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("table", ["segments", "episodes"])
def test_missing_table_raises_and_writes_nothing(tmp_path: Path, table: str) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    (root / f"{table}.parquet").unlink()
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    with pytest.raises(ConfigFileError, match=f"{table}.parquet"):
        write_report(root)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    assert not (root / "report.md").exists() and not (root / "figures").exists()


def test_missing_required_column_names_file(tmp_path: Path) -> None:
    root = tmp_path / "out"
    data = build_batch_dir(root)
    seg = data["segments"]
    assert isinstance(seg, pd.DataFrame)
    seg.drop(columns=["surface"]).to_parquet(root / "segments.parquet")
    with pytest.raises(ConfigFileError, match=r"segments\.parquet.*surface"):
        write_report(root)
    assert not (root / "report.html").exists()


@pytest.mark.slow
def test_all_runs_failed_and_metric_columns_absent(tmp_path: Path) -> None:
    root = tmp_path / "out"
    data = build_batch_dir(root)
    seg, ep = data["segments"], data["episodes"]
    assert isinstance(seg, pd.DataFrame) and isinstance(ep, pd.DataFrame)
    seg.iloc[:0][["run_id", "surface", "controller", "driver", "seed", "segment_id"]].to_parquet(
        root / "segments.parquet"
    )
    ep.assign(status="failed", error="boom")[["run_id", "status", "error"]].to_parquet(
        root / "episodes.parquet"
    )
    md, _ = write_report(root)
    text = md.read_text(encoding="utf-8")
    assert "| runs failed | 9 |" in text and "*(no rows)*" in text
    figures = sorted((root / "figures").glob("*.png"))
    assert [p.name for p in figures] == [
        "convergence.png",
        "feel_comparison.png",
        "paired_differences.png",
        "paired_estimates.png",
        "passivity_gamma.png",
    ]
    for p in figures:
        _assert_image(p)


@pytest.mark.slow
def test_estimator_aggregates_are_paired(report: tuple[Path, Path, Path]) -> None:
    root, md_path, _ = report
    batch = load_batch(root)
    stats = aggregate(
        batch.segments, ("surface",),
        ("final_estimated_stiffness_ratio", "settled_true_stiffness_ratio", "estimate_error"),
    )  # fmt: skip
    for _, g in stats.groupby("surface"):
        assert g["n"].nunique() == 1  # estimate, truth and error over the same runs
    # a segment with an estimate but no identifiable excitation is left out
    seg = batch.segments.copy()
    last = seg["segment_index"] == seg["segment_index"].max()
    seg.loc[last, "final_estimated_stiffness_ratio"] = -0.113  # a drifting, unscored estimate
    view = scored_view(seg)
    assert view.loc[last, "final_estimated_stiffness_ratio"].isna().all()
    dry = aggregate(seg, ("surface",), ("final_estimated_stiffness_ratio",))
    assert (dry["mean"] > 0.5).all()
    table = estimator_table(batch.segments)
    row = table[(table["surface"] == "dry") & (table["controller"] == "proposed")].iloc[0]
    assert row["segments"] == "6" and row["identifiable"] == "4" and row["paired n"] == "4"
    md = md_path.read_text(encoding="utf-8")
    assert "Road estimator, paired per surface × controller" in md
    assert "| segments identifiable for the estimator | 16 |" in md


def test_cut_return_windows_are_left_out() -> None:
    seg = pd.DataFrame(
        {
            "run_id": ["a", "b", "c"], "scenario": "ret", "controller": "proposed",
            "surface": "dry", "segment_index": 0,
            "return_overshoot_deg": [2.0, 4.0, 30.0], "return_remaining_deg": [1.0, 1.0, 20.0],
            "return_window_complete": pd.array([True, True, False], dtype="boolean"),
        }
    )  # fmt: skip
    stats = aggregate(seg, ("surface",), ("return_overshoot_deg",))
    assert stats["mean"].iloc[0] == pytest.approx(3.0) and stats["n"].iloc[0] == 2
    table = return_table(seg)
    assert table.iloc[0]["releases"] == "3" and table.iloc[0]["complete windows"] == "2"
    assert table.iloc[0]["return_overshoot_deg"].startswith("3.00")


@pytest.mark.slow
def test_incidents_say_why_and_end_reasons_are_counted(report: tuple[Path, Path, Path]) -> None:
    root, _, _ = report
    batch = load_batch(root)
    summary, _, incidents = run_summary(batch.episodes, batch.segments, batch.sweep)
    rows = dict(zip(summary["quantity"], summary["value"], strict=True))
    assert rows["runs ended by duration"] == "6" and rows["runs ended by left_road"] == "2"
    assert rows["runs ended by error"] == "1"
    left = incidents[incidents["end_reason"] == "left_road"]
    assert len(left) == 2 and (left["surface"] == "wet").all()
    assert all(w.startswith("left the lane within the grip") for w in left["why"])
    assert left["peak grip demand [-]"].tolist() == ["0.6", "0.6"]


@pytest.mark.slow
def test_segment_table_is_split_into_families(report: tuple[Path, Path, Path]) -> None:
    root, md_path, html_path = report
    batch = load_batch(root)
    tables = segment_tables(batch.segments)
    titles = [t for t, _, _ in tables]
    assert titles[:4] == [
        "Where and how fast", "Feel", "Return test and passivity", "Road estimator",
    ]  # fmt: skip
    for _, how, table in tables:
        assert list(table.columns[:3]) == ["run_id", "segment_index", "segment_id"]
        assert how and len(table.columns) <= 18
    every = {c for _, _, t in tables for c in t.columns}
    assert every == set(batch.segments.columns)
    md = md_path.read_text(encoding="utf-8")
    assert md.count("How to read this:") >= 7
    html = html_path.read_text(encoding="utf-8")
    assert "position: sticky" in html


@pytest.mark.slow
def test_report_reads_the_stored_passivity_tables(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    curves = pd.read_parquet(root / "passivity_gamma.parquet")
    curves.loc[curves["candidate"], "margin_5_33a"] = 123.456  # a value only the file holds
    curves.to_parquet(root / "passivity_gamma.parquet")
    md, _ = write_report(root)
    assert "123.5" in md.read_text(encoding="utf-8")
    assert pd.read_csv(root / "tables" / "passivity_gamma.csv")["margin_5_33a"].max() == 123.456


@pytest.mark.slow
def test_folder_without_passivity_tables_says_so(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root, passivity=False)
    md, _ = write_report(root)
    text = md.read_text(encoding="utf-8")
    assert "holds no passivity tables" in text
    assert not (root / "figures" / "passivity_gamma.png").exists()
    assert not (root / "tables" / "passivity_gamma.csv").exists()


def test_partial_passivity_tables_are_refused(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    (root / "passivity_setup.json").unlink()
    with pytest.raises(ConfigFileError, match=r"passivity_setup\.json"):
        write_report(root)
    assert not (root / "report.md").exists()


@pytest.mark.slow
def test_a_non_direct_actuator_is_kept_apart_in_the_controller_tables(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    for stem in ("segments", "episodes"):
        df = pd.read_parquet(root / f"{stem}.parquet")
        df["actuator"] = np.where(df["run_id"].str.endswith("-s1"), "geared", "direct")
        df.to_parquet(root / f"{stem}.parquet")
    batch = load_batch(root)
    labels = set(batch.segments["controller"])
    assert {"proposed", "proposed (geared)", "rack-force (geared)"} <= labels
    write_report(root)
    by = pd.read_csv(root / "tables" / "by_controller.csv")
    assert {"proposed", "proposed (geared)"} <= set(by["controller"])


@pytest.mark.parametrize(
    ("grip", "start"),
    [
        (1.0, "the hand wheel ran to its divergence bound with the car at the friction limit"),
        (0.4, "the hand wheel diverged (the rendering"),
        (float("nan"), "the hand wheel diverged (the rendering"),
    ],
)
def test_a_divergence_at_the_friction_limit_is_told_apart(grip: float, start: str) -> None:
    from reports.report import _why

    row = pd.Series({"end_reason": "diverged", "diverged": True})
    assert _why(row, grip).startswith(start)
