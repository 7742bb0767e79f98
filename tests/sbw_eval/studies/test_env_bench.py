import pytest

from sbw_eval.studies.env_bench import env_bench


@pytest.mark.slow
def test_env_bench_reports_every_figure():
    d = env_bench(repeats=1, sim_s=2.0)
    keys = {
        "road_env_rtf",
        "highway_env_rtf",
        "highway_stock_rtf",
        "highway_over_stock",
        "highway_stock_1hz_rtf",
        "highway_over_stock_1hz",
        "sumo_env_rtf",
    }
    assert keys <= set(d)
    assert all(d[k] > 0 for k in keys)
    assert d["highway_over_stock"] == pytest.approx(d["highway_env_rtf"] / d["highway_stock_rtf"])


@pytest.mark.slow
def test_env_cpu_bench_reports_cpu_and_wall_time_per_decision():
    from sbw_eval.studies.env_bench import env_cpu_bench

    d = env_cpu_bench(repeats=1, sim_s=1.0, processes=3)
    keys = {
        "road_env_cpu_us_per_decision", "road_env_wall_us_per_decision",
        "sumo_env_cpu_us_per_decision", "sumo_env_wall_us_per_decision",
        "sumo_libsumo_cpu_us_per_decision", "sumo_over_libsumo",
    }  # fmt: skip
    assert keys <= set(d)
    assert all(d[k] > 0 for k in keys)
    assert set(d["highway_stock_cpu_ms_per_tick"]) == {"10", "20", "50"}
    for env in ("road", "sumo"):  # the median over three fresh processes
        by_process = d[f"{env}_env_cpu_us_by_process"]
        assert len(by_process) == 3
        assert d[f"{env}_env_cpu_us_per_decision"] == sorted(by_process)[1]
    assert d["sumo_over_libsumo"] > 1.0  # the env does more than SUMO's own step
