"""``tools/estimate_grid.py``'s tables: misses marked, unidentifiable runs named, counts right."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import pytest

from tests.support import REPO_ROOT


@pytest.fixture()
def grid() -> Iterator[ModuleType]:
    sys.path.insert(0, str(REPO_ROOT / "tools"))
    try:
        yield importlib.import_module("estimate_grid")
    finally:
        sys.path.remove(str(REPO_ROOT / "tools"))


def _highway(controller: str, surface: str, weave_hz: float, err: float | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "controller": controller, "surface": surface, "weave_hz": weave_hz,
        "mean_speed_kph": 77.0, "end_speed_kph": 75.0, "relative_error": err,
    }  # fmt: skip
    if err is None:
        row["relative_error_reason"] = "the truth is not identifiable"
    return row


def test_the_highway_table_marks_misses_and_counts_the_runs_with_a_truth(
    grid: ModuleType,
) -> None:
    rows = [
        _highway(c, s, f, None if f == 0.0 and s != "gravel" else err)
        for s in grid.SURFACES
        for f in grid.HIGHWAY_WEAVES_HZ
        for c, err in zip(grid.ESTIMATE_CONTROLLERS, (0.04, -0.02, 0.06), strict=True)
    ]
    text = grid.markdown([], rows)
    # proposed +4 % misses its 3 %, rack-force −2 % meets 5 %, position-error +6 % misses 5 %
    assert "| dry | weave 1 Hz | +4.0 ✗ | -2.0 | +6.0 ✗ |" in text
    assert "| dry | lane keeping | n/a | n/a | n/a |" in text
    assert "| gravel | lane keeping | +4.0 ✗ | -2.0 | +6.0 ✗ |" in text
    n_truth = 3 * (len(grid.SURFACES) * (len(grid.HIGHWAY_WEAVES_HZ) - 1) + 1)
    n_null = 3 * (len(grid.SURFACES) - 1)
    assert f"{n_truth // 3} of the {n_truth} runs with a truth meet the target" in text
    assert f"{n_null} are not identifiable" in text
    assert "drove 75–77 km/h" in text


def test_the_amplitude_table_has_a_cell_per_case_and_counts_per_amplitude(
    grid: ModuleType,
) -> None:
    errors = {"proposed": 0.031, "rack-force": -0.049, "position-error": None}
    keys = ("controller", "surface", "speed_kph", "weave_hz", "weave_lat_acc_mps2")
    rows = [
        dict(zip(keys, (c, s, v, f, a), strict=True)) | {"relative_error": e}
        for s in grid.AMPLITUDE_SURFACES
        for v in grid.AMPLITUDE_SPEEDS_KPH
        for f in grid.AMPLITUDE_FREQUENCIES_HZ
        for a in grid.AMPLITUDE_LAT_ACC_MPS2
        for c, e in errors.items()
    ]
    text = grid.markdown([], [], rows)
    cell = "+3.1✗ / -4.9 / n/a"  # 3.1 % misses 3 %, −4.9 % meets 5 %, no truth is a miss
    n_rows = (
        len(grid.AMPLITUDE_SURFACES)
        * len(grid.AMPLITUDE_SPEEDS_KPH)
        * len(grid.AMPLITUDE_FREQUENCIES_HZ)
    )
    amplitude = text[text.index("### the weave's amplitude") :]
    lines = [ln for ln in amplitude.splitlines() if ln.startswith(("| dry |", "| snow |"))]
    assert len(lines) == n_rows
    assert all(ln.count(cell) == len(grid.AMPLITUDE_LAT_ACC_MPS2) for ln in lines)
    per = n_rows * len(errors)
    assert f"{n_rows} of {per} at 1.5 m/s²" in text
