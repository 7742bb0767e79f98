"""``sbw-eval compare``: two batch folders paired run by run."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from reports.compare import compare_batches
from sbw_eval.cli import main
from sbw_eval.errors import ConfigFileError, ParameterError
from tests.reports.test_report import build_batch_dir


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    base = tmp_path_factory.mktemp("compare")
    a, same, changed = base / "a", base / "same", base / "changed"
    for root in (a, same, changed):
        build_batch_dir(root)  # the same seed: the same tables
    seg = pd.read_parquet(changed / "segments.parquet")
    rack = seg["controller"] == "rack-force"  # its parameter changed: its feel moves
    for col in ("hf_torque_rms_nm", "torque_gradient_nm_per_deg"):
        seg.loc[rack, col] = seg.loc[rack, col] * 1.2
    seg.to_parquet(changed / "segments.parquet")
    return a, same, changed


def test_a_folder_with_itself_agrees_everywhere(
    folders: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, same, _ = folders
    status = main(["compare", str(a), str(same), "--tolerance", "0", "--json",
                   "--out", str(tmp_path)])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert status == 0 and out["within_tolerance"] is True
    assert out["matched_runs"] == 8 and out["only_in_a"] == [] and out["only_in_b"] == []
    assert out["metrics"]["hf_torque_rms_nm"]["n"] == 8
    for stats in out["metrics"].values():
        assert stats["mean_difference"] in (0.0, None)
        assert stats["ci95_low"] in (0.0, None) and stats["ci95_high"] in (0.0, None)
    assert (tmp_path / "compare.md").is_file() and (tmp_path / "compare.html").is_file()


@pytest.mark.slow
def test_the_changed_controller_differs_and_the_other_does_not(
    folders: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, changed = folders
    result = compare_batches(a, changed, tolerance=0.01, reference="proposed")
    assert result.within_tolerance is False
    rack = result.by_controller["rack-force"]["hf_torque_rms_nm"]
    mine = result.by_controller["proposed"]["hf_torque_rms_nm"]
    assert rack["mean_difference"] is not None and rack["mean_difference"] > 0
    assert rack["ci95_low"] is not None and rack["ci95_low"] > 0  # the interval excludes 0
    assert mine["mean_difference"] == 0.0 and mine["ci95_high"] == 0.0
    assert all("rack-force" in d for d in result.differences)
    moved = result.against_reference["rack-force"]["torque_gradient_nm_per_deg"]
    assert moved["mean_difference"] is not None and moved["mean_difference"] > 0
    status = main(["compare", str(a), str(changed), "--tolerance", "0.01",
                   "--out", str(tmp_path)])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 1 and err.startswith("differ: ") and "rack-force" in err


def test_runs_in_one_folder_only_are_listed(folders: tuple[Path, Path, Path]) -> None:
    a, _, _ = folders
    b = a.parent / "fewer"
    build_batch_dir(b)
    seg = pd.read_parquet(b / "segments.parquet")
    seg[seg["run_id"] != "weave-dry-proposed-s0"].to_parquet(b / "segments.parquet")
    result = compare_batches(a, b)
    assert result.only_in_a == ["weave-dry-proposed-s0"] and result.only_in_b == []
    assert result.matched_runs == 7 and result.within_tolerance is None


@pytest.mark.slow
def test_bad_inputs_are_refused(
    folders: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, _ = folders
    with pytest.raises(ConfigFileError):
        compare_batches(a, tmp_path)  # an empty folder is not a batch folder
    with pytest.raises(ParameterError, match="--tolerance"):
        compare_batches(a, a, tolerance=-1.0)
    with pytest.raises(ParameterError, match="--reference"):
        compare_batches(a, a, reference="nobody")
    assert main(["compare", str(a), str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


@pytest.mark.slow
def test_a_real_parameter_change_moves_that_controller_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)  # the plug-ins are imported from the project root
    smoke = root / "scenarios" / "sweeps" / "smoke.toml"
    before, after = tmp_path / "before", tmp_path / "after"
    for out, plugin in (
        (before, "examples.custom_controller.spring_damper:SPRING_DAMPER"),
        (after, "tests.reports.stiff_spring:STIFF"),
    ):
        assert main(["batch", str(smoke), "--out", str(out), "--surfaces", "dry",
                     "--controllers", f"proposed,{plugin}", "--json"]) == 0  # fmt: skip
    capsys.readouterr()
    result = compare_batches(before, after, tolerance=1e-9)
    assert result.matched_runs == 4 and not result.only_in_a and not result.only_in_b
    spring = result.by_controller["spring-damper"]["torque_gradient_nm_per_deg"]
    assert spring["mean_difference"] is not None and spring["mean_difference"] > 0
    for stats in result.by_controller["proposed"].values():
        assert stats["mean_difference"] in (0.0, None)
    assert result.within_tolerance is False
    assert all("spring-damper" in d for d in result.differences)
