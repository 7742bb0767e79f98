"""The scorecard: paired differences against a reference over matched runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from reports.report import load_batch, write_report
from reports.scorecard import (
    BOOTSTRAP_SEED,
    bootstrap_mean_ci,
    build_scorecard,
    run_values,
    scorecard_frame,
)
from sbw_eval.errors import ParameterError
from tests.reports.test_report import build_batch_dir


def _segments(rows: list[dict[str, object]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    seg = pd.DataFrame(rows)
    for col, value in (("scenario", "weave"), ("driver", "model-based"), ("faults", "nominal")):
        seg[col] = value
    seg["identifiable"] = pd.array([True] * len(seg), dtype="boolean")
    seg["converged"] = pd.array([True] * len(seg), dtype="boolean")
    ep = seg.groupby("run_id", as_index=False).first()[["run_id", "scenario"]]
    ep["speed_kph"] = 60.0
    return seg, ep


def _row(run: str, controller: str, seed: int, hf: float, surface: str = "wet") -> dict:
    return {
        "run_id": run, "controller": controller, "seed": seed, "surface": surface,
        "hf_torque_rms_nm": hf, "torque_gradient_nm_per_deg": 0.05, "estimate_error": -0.1,
        "convergence_time_s": 1.0,
    }  # fmt: skip


def test_a_constant_offset_is_the_difference_with_a_zero_width_interval() -> None:
    rows = []
    for s, base in enumerate((0.1, 0.2, 0.4)):
        rows.append(_row(f"a{s}", "proposed", s, base))
        rows.append(_row(f"b{s}", "rack-force", s, base + 0.5))
    seg, ep = _segments(rows)
    card = build_scorecard(run_values(seg, ep), "proposed")
    cell = card.cells[("wet", "rack-force", "hf_torque_rms_nm")]
    assert cell.pairs == 3
    assert cell.diff == pytest.approx(0.5) and cell.low == pytest.approx(0.5)
    assert cell.high == pytest.approx(0.5)
    assert card.best[("wet", "hf_torque_rms_nm")] == ("proposed",)
    assert ("wet", "torque_gradient_nm_per_deg") not in card.best  # a target: no best
    ref = card.cells[("wet", "proposed", "hf_torque_rms_nm")]
    assert math.isnan(ref.diff) and ref.mean == pytest.approx(0.7 / 3)
    frame = scorecard_frame(card, "wet")
    assert list(frame.columns) == ["metric", "proposed", "rack-force"]


def test_unmatched_runs_are_not_paired() -> None:
    seg, ep = _segments(
        [_row("a0", "proposed", 0, 0.1), _row("b1", "rack-force", 1, 0.3)]  # other seed
    )
    card = build_scorecard(run_values(seg, ep), "proposed")
    cell = card.cells[("wet", "rack-force", "hf_torque_rms_nm")]
    assert cell.pairs == 0 and math.isnan(cell.diff) and cell.mean == pytest.approx(0.3)


def test_seeds_with_identical_results_are_counted_once() -> None:
    rows = [_row(f"a{s}", "proposed", s, 0.1) for s in range(3)]
    rows += [_row(f"b{s}", "rack-force", s, 0.3) for s in range(3)]
    seg, ep = _segments(rows)
    card = build_scorecard(run_values(seg, ep), "proposed")
    cell = card.cells[("wet", "rack-force", "hf_torque_rms_nm")]
    assert cell.pairs == 1 and cell.runs == 1
    assert card.duplicate_seeds > 0


def test_bootstrap_interval_is_reproducible_and_covers_the_mean() -> None:
    values = np.random.default_rng(3).normal(1.0, 0.5, 40)
    one = bootstrap_mean_ci(values, np.random.default_rng(BOOTSTRAP_SEED))
    two = bootstrap_mean_ci(values, np.random.default_rng(BOOTSTRAP_SEED))
    assert one == two
    mean, low, high = one
    assert low < mean < high and mean == pytest.approx(values.mean())
    assert high - low == pytest.approx(2 * 1.96 * values.std(ddof=0) / np.sqrt(40), rel=0.25)
    assert all(math.isnan(v) for v in bootstrap_mean_ci(np.zeros(0), np.random.default_rng(0)))


@pytest.mark.slow
def test_report_opens_with_the_scorecard_and_declared_names(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    (root / "controllers.json").write_text(
        json.dumps(
            {
                "proposed": {"name": "proposed", "renders_steering_model": True},
                "rack-force": {"name": "spring-damper", "renders_steering_model": False},
            }
        ),
        encoding="utf-8",
    )
    batch = load_batch(root)
    assert set(batch.segments["controller"]) == {"proposed", "spring-damper"}
    other = batch.segments[batch.segments["controller"] == "spring-damper"]
    assert other["min_margin_5_35"].isna().all()  # does not render the steering model
    mine = batch.segments[batch.segments["controller"] == "proposed"]
    assert mine["min_margin_5_35"].notna().all()
    md, html = write_report(root)
    text = md.read_text(encoding="utf-8")
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings[0] == "## Scorecard" and headings[1] == "## Incidents"
    assert headings[-1] == "## Per-segment results"
    assert "| spring-damper |" in text and "| rack-force |" not in text
    page = html.read_text(encoding="utf-8")
    assert page.index('<h2 id="scorecard">Scorecard</h2>') < page.index('<h2 id="incidents">')
    assert (root / "tables" / "scorecard.csv").is_file()
    with pytest.raises(ParameterError, match="--reference"):
        write_report(root, reference="no-such-controller")
    md2, _ = write_report(root, reference="spring-damper")
    assert "against the reference 'spring-damper'" in md2.read_text(encoding="utf-8")


@pytest.mark.slow
def test_per_segment_tables_are_bounded_in_the_page(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import reports.report as report

    monkeypatch.setattr(report, "MAX_INLINE_ROWS", 5)
    root = tmp_path / "out"
    build_batch_dir(root)
    md, html = write_report(root)
    page = html.read_text(encoding="utf-8")
    data = page.split('id="segments-0-data">', 1)[1].split("</script>", 1)[0]
    assert len(json.loads(data)) == 5
    assert "The first 5 of 24 segments are shown" in md.read_text(encoding="utf-8")


@pytest.mark.slow
def test_without_proposed_runs_the_first_controller_is_the_reference(tmp_path: Path) -> None:
    root = tmp_path / "out"
    build_batch_dir(root)
    (root / "controllers.json").write_text(
        json.dumps({"proposed": {"name": "zeta"}, "rack-force": {"name": "alpha"}}),
        encoding="utf-8",
    )
    md, _ = write_report(root)
    text = md.read_text(encoding="utf-8")
    assert "no 'proposed' runs: the scorecard pairs against 'alpha'" in text
    assert "against the reference 'alpha'" in text
