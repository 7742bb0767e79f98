import pytest

from sbw_eval.studies.env_bench import env_bench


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
