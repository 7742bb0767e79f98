import numpy as np
import pytest

from sbw_eval.studies.thesis_cases import cases_table, run_thesis_cases


@pytest.fixture(scope="module")
def table():
    return cases_table(run_thesis_cases(duration_s=10.0)).set_index("case")


@pytest.mark.slow
def test_analytic_verdicts(table):
    assert table.loc["7.1", "passive"]
    assert table.loc["7.2", "margin_5_33a"] < 0
    for case in ("7.3", "7.4", "7.5"):
        assert table.loc[case, "margin_5_33a"] >= 0 > table.loc[case, "margin_5_35"]


def test_stable_case_comes_to_rest_near_ten_degrees_without_generating_energy(table):
    row = table.loc["7.1"]
    assert 9.0 < row["final_angle_deg"] < 11.0  # the text reports about 10 deg
    # at rest where K_m theta = F_s: 0.25 / 1.4 rad
    assert row["final_angle_deg"] == pytest.approx(np.rad2deg(0.25 / 1.4), abs=0.2)
    assert row["tail_peak_to_peak_deg"] == 0.0
    assert not row["energy_generated"] and row["energy_generated_j"] == 0.0
    assert not row["diverged"] and not row["limit_cycle"]


def test_unstable_case_diverges_and_generates_energy(table):
    row = table.loc["7.2"]
    assert row["diverged"] and row["energy_generated"]
    assert row["max_abs_angle_deg"] > 360.0


def test_limit_cycle_case_keeps_oscillating(table):
    row = table.loc["7.5"]
    assert row["limit_cycle"] and not row["diverged"]
    assert row["tail_peak_to_peak_deg"] >= 0.1
    assert row["energy_generated"]


def test_unintended_cases_differ_from_the_passive_return(table):
    assert table.loc["7.3", "energy_generated"]
    # 7.4 moves and stops over and over (stick-slip), unlike the smooth passive return
    assert table.loc["7.4", "restarts"] > 20 * max(1, table.loc["7.1", "restarts"])


@pytest.mark.slow
def test_reversal_excitation_shows_the_energy_case_7_4_generates():
    rows = cases_table(run_thesis_cases(excitation="reversal")).set_index("case")
    assert not rows.loc["7.1", "energy_generated"]
    for case in ("7.2", "7.3", "7.4", "7.5"):
        assert rows.loc[case, "energy_generated"], case
    assert 3e-5 < rows.loc["7.4", "energy_generated_j"] < 1e-3
    hands_off = cases_table(run_thesis_cases()).set_index("case")
    assert not hands_off.loc["7.4", "energy_generated"]  # the return alone cannot show it
    assert (rows["verdict"] == hands_off["verdict"]).all()


def test_unknown_excitation_is_refused():
    from sbw_eval.errors import ParameterError

    with pytest.raises(ParameterError, match="excitation"):
        run_thesis_cases(excitation="sine")
    with pytest.raises(ParameterError, match="duration_s"):  # no reversal within 5.5 s
        run_thesis_cases(duration_s=5.5, excitation="reversal")
