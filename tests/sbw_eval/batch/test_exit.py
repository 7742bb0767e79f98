"""``sbw-eval batch`` exits 0 only when every run is ok, 1 when some failed (tables written)."""

import json
from pathlib import Path

import pandas as pd
import pytest

from sbw_eval.batch.outcome import EXIT_OK, EXIT_RUNS_FAILED
from sbw_eval.cli import main
from sbw_eval.stack.controllers import FeelController
from sbw_eval.stack.controllers.builtin import POSITION_ERROR


def _raise_at_first_step(sig, a, b, rho, p, x):
    raise RuntimeError("plug-in step refused to steer")


RAISING = FeelController(
    name="raising",
    step=_raise_at_first_step,
    parameters=POSITION_ERROR.parameters,
    adapts_rack_stiffness=False,
)
"""A plug-in whose step raises at its first call (a plain-Python step)."""

ROAD = """
name = "{name}"
env = "road"
duration_s = 1.0
controller = "{controller}"

[speed]
kph = 50.0

[[segments]]
length_m = 1600.0
surface = "dry"
"""

BROKEN_SUMO = """
name = "broken_network"
env = "sumo"
duration_s = 1.0

[speed]
kph = 50.0

[[segments]]
surface = "dry"

[network]
net_file = "bad.net.xml"
route_file = "r.rou.xml"
"""


def _sweep(tmp_path: Path, scenarios: dict[str, str]) -> Path:
    (tmp_path / "bad.net.xml").write_text("<net><edge id='x'/></net>")
    (tmp_path / "r.rou.xml").write_text("<routes/>")
    for name, text in scenarios.items():
        (tmp_path / f"{name}.toml").write_text(text)
    listed = ", ".join(f'"{n}.toml"' for n in scenarios)
    sweep = tmp_path / "w.toml"
    sweep.write_text(f'name = "w"\nscenarios = [{listed}]\n')
    return sweep


def _batch(capsys, sweep: Path, out: Path) -> tuple[int, dict, str]:
    code = main(["batch", str(sweep), "--out", str(out), "--json", "--max-attempts", "1"])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def _road(name: str, controller: str = "proposed") -> str:
    return ROAD.format(name=name, controller=controller)


@pytest.mark.slow
def test_all_runs_ok_exits_0(tmp_path, capsys):
    sweep = _sweep(tmp_path, {"a": _road("a"), "b": _road("b", "rack-force")})
    code, result, _ = _batch(capsys, sweep, tmp_path / "out")
    assert code == EXIT_OK
    assert result["ok"] == 2 and result["failed"] == 0 and result["failed_run_ids"] == []
    assert result["exit_status"] == 0
    code, result, _ = _batch(capsys, sweep, tmp_path / "out")  # resumed: all skipped, all ok
    assert code == EXIT_OK and result["skipped"] == 2 and result["ok"] == 2


@pytest.mark.slow
def test_one_raising_plug_in_run_exits_1_with_the_tables_and_its_reason(tmp_path, capsys):
    plug_in = "tests.sbw_eval.batch.test_exit:RAISING"
    sweep = _sweep(tmp_path, {"a": _road("a"), "p": _road("p", plug_in)})
    out = tmp_path / "out"
    code, result, _ = _batch(capsys, sweep, out)
    assert code == EXIT_RUNS_FAILED and result["exit_status"] == EXIT_RUNS_FAILED
    assert result["runs"] == 2 and result["ok"] == 1 and result["failed"] == 1
    ep = pd.read_csv(out / "episodes.csv")
    bad = ep[ep["status"] == "failed"]
    assert list(bad["run_id"]) == result["failed_run_ids"]
    assert "refused to steer" in bad["error"].iloc[0]
    assert result["reasons"] == str(out / "episodes.csv")
    record = json.loads((out / "runs" / f"{bad['run_id'].iloc[0]}.json").read_text())
    assert "refused to steer" in record["episode"]["error"]
    for table in ("segments.parquet", "passivity_gamma.parquet", ".sbw-batch/tables.json"):
        assert (out / table).is_file()  # the report's inputs are written all the same
    # the plain summary: one line naming how many failed and where the reasons are
    code = main(["batch", str(sweep), "--out", str(tmp_path / "plain"), "--max-attempts", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_RUNS_FAILED
    assert err[-1].startswith("batch: 1 of 2 runs failed")
    assert "episodes.csv" in err[-1] and "refused to steer" in err[-1]


@pytest.mark.slow
def test_all_runs_failed_exits_1(tmp_path, capsys):
    sweep = _sweep(tmp_path, {"broken": BROKEN_SUMO})
    code, result, _ = _batch(capsys, sweep, tmp_path / "out")
    assert code == EXIT_RUNS_FAILED
    assert result["ok"] == 0 and result["failed"] == result["runs"] == 1
    assert (tmp_path / "out" / "episodes.parquet").is_file()


@pytest.mark.slow
def test_bad_input_still_exits_2(tmp_path, capsys):
    (tmp_path / "w.toml").write_text('name = "w"\nscenarios = ["missing.toml"]\n')
    assert main(["batch", str(tmp_path / "w.toml"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("error: ")


@pytest.mark.slow
def test_a_ray_address_nothing_answers_at_is_refused_before_anything_is_written(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sweep = _sweep(tmp_path, {"a": _road("a")})
    out = tmp_path / "out"
    code = main(["batch", str(sweep), "--out", str(out), "--engine", "ray",
                 "--ray-address", f"127.0.0.1:{port}"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("error: ray_address: no Ray cluster answers at 127.0.0.1:")
    assert not out.exists()
