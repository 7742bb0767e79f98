import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sbw_eval.batch.engine import descendants, pool_workers, run_batch, temporary_files
from sbw_eval.batch.layout import file_digest
from sbw_eval.batch.runner import run_scenario
from sbw_eval.cli import main
from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.metrics.passivity_gamma import passivity_vs_gamma
from sbw_eval.studies.reliability import history_hashes
from scenarios.schema import load_scenario
from scenarios.sweep import load_sweep
from tests.support import CATALOGUE
from tests.support import SMOKE_SWEEP as SMOKE
from tests.support import process_alive as _alive


def tables(out):
    seg = pd.read_parquet(out / "segments.parquet")
    ep = pd.read_parquet(out / "episodes.parquet")
    return seg, ep


def assert_same_tables(a, b):
    for x, y in zip(tables(a), tables(b), strict=True):
        pd.testing.assert_frame_equal(x, y)
    ha, hb = history_hashes(a), history_hashes(b)
    assert ha and ha == hb  # bit-identical time histories


@pytest.mark.slow
def test_smoke_batch_writes_every_table_and_history(smoke_one_worker):
    out = smoke_one_worker
    seg, ep = tables(out)
    assert len(ep) >= 8 and (ep["status"] == "ok").all()
    assert set(ep["surface"]) == {"dry", "wet"} and set(ep["controller"]) == {
        "proposed",
        "rack-force",
    }
    assert set(ep["env"]) == {"sbw/Road-v0", "sbw/Highway-v0"}
    assert set(seg["run_id"]) == set(ep["run_id"])
    for run_id in ep["run_id"]:
        hist = pd.read_parquet(out / "histories" / f"{run_id}.parquet")
        assert len(hist) > 100 and np.isfinite(hist["theta_deg"]).all()
    assert (out / "segments.csv").is_file() and (out / "episodes.csv").is_file()
    assert json.loads((out / "sweep.json").read_text())[0]["run_id"] == ep["run_id"][0]
    assert temporary_files(out) == []  # the batch's own temporary folder is empty


@pytest.mark.slow
def test_batch_stores_the_passivity_tables_in_its_manifest(smoke_one_worker):
    out = smoke_one_worker
    seg, _ = tables(out)
    curves = pd.read_parquet(out / "passivity_gamma.parquet")
    choices = pd.read_parquet(out / "gamma_choice.parquet")
    want_curves, want_choices, want_setup = passivity_vs_gamma(seg)
    pd.testing.assert_frame_equal(curves, want_curves)
    pd.testing.assert_frame_equal(choices, want_choices)
    assert json.loads((out / "passivity_setup.json").read_text()) == want_setup
    # one nominal case and one per surface of the proposed runs
    assert str(choices["case"].iloc[0]).startswith("nominal") and len(choices) == 1 + 2
    manifest = json.loads((out / ".sbw-batch" / "tables.json").read_text())
    for name in (
        "passivity_gamma.parquet",
        "passivity_gamma.csv",
        "gamma_choice.parquet",
        "gamma_choice.csv",
        "passivity_setup.json",
    ):
        assert manifest[name]["sha256"] == file_digest(out / name)["sha256"], name


@pytest.mark.slow
def test_an_edited_passivity_setup_is_refused_by_the_report(smoke_one_worker, tmp_path):
    import shutil

    from reports.report import write_report

    out = tmp_path / "copy"
    shutil.copytree(smoke_one_worker, out)
    setup = json.loads((out / "passivity_setup.json").read_text())
    setup["plant"] = "B_s = 0 N·m·s/rad"
    (out / "passivity_setup.json").write_text(json.dumps(setup))
    with pytest.raises(ConfigFileError, match=r"passivity_setup\.json"):
        write_report(out)


@pytest.mark.slow
def test_two_workers_and_ray_give_identical_tables(smoke_one_worker, tmp_path):
    run_batch(SMOKE, tmp_path / "w2", workers=2)
    assert_same_tables(smoke_one_worker, tmp_path / "w2")
    pytest.importorskip("ray")
    run_batch(SMOKE, tmp_path / "ray", engine="ray")
    assert_same_tables(smoke_one_worker, tmp_path / "ray")


@pytest.mark.slow
def test_histories_are_bit_identical_to_an_in_process_run(smoke_one_worker):
    from sbw_eval.history import stored_history
    from scenarios.sweep import load_sweep

    _, runs = load_sweep(SMOKE)
    run = runs[0]
    here = stored_history(run_scenario(run.scenario, run.run_id, run.surface).history)
    there = pd.read_parquet(smoke_one_worker / "histories" / f"{run.run_id}.parquet")
    pd.testing.assert_frame_equal(here, there)
    assert history_hashes(smoke_one_worker)[run.run_id]


def test_divergence_ends_the_episode_cleanly_with_its_time():
    scenario = load_scenario(CATALOGUE / "diverge_torque_step.toml")
    result = run_scenario(scenario, "div")
    ep = result.episode
    assert ep["status"] == "ok" and ep["diverged"] and ep["end_reason"] == "diverged"
    assert 0.5 < ep["diverged_at_s"] < 3.0 and ep["duration_s"] < scenario.duration_s
    assert ep["requested_duration_s"] == scenario.duration_s
    assert np.isfinite(result.history.samples).all()
    seg = result.segments
    for col in (
        "duration_s",
        "min_margin_5_33a",
        "min_margin_5_35",
        "final_estimated_stiffness_ratio",
    ):
        assert np.isfinite(seg[col]).all()


@pytest.mark.slow
def test_rerun_skips_finished_runs(smoke_one_worker):
    summary = run_batch(SMOKE, smoke_one_worker, workers=1)
    assert summary.ran == 0 and summary.skipped == summary.total


def _start_batch(out, workers, max_attempts=2):
    code = (
        "from sbw_eval.batch.engine import run_batch; "
        f"run_batch({str(SMOKE)!r}, {str(out)!r}, workers={workers}, max_attempts={max_attempts})"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def _wait_for_runs(out, count, proc, timeout_s=120.0):
    start = time.time()
    while time.time() - start < timeout_s:
        done = list((out / "runs").glob("*.json")) if (out / "runs").is_dir() else []
        if len(done) >= count:
            return
        assert proc.poll() is None, "batch ended before it could be interrupted"
        time.sleep(0.05)
    raise AssertionError("batch made no progress")


@pytest.mark.slow
def test_sigkill_of_the_parent_then_rerun_finishes_with_the_same_tables(smoke_one_worker, tmp_path):
    out = tmp_path / "killed"
    proc = _start_batch(out, workers=1)
    _wait_for_runs(out, 2, proc)
    workers = pool_workers(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for pid in workers:  # the orphaned pool would finish its run; end it like a crash would
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not (out / "episodes.parquet").exists()
    summary = run_batch(SMOKE, out, workers=1)
    assert 0 < summary.skipped < summary.total
    assert_same_tables(smoke_one_worker, out)
    assert temporary_files(out) == []  # the batch's own temporary folder is empty


@pytest.mark.slow
def test_sigkill_of_a_worker_is_retried_and_the_batch_finishes(smoke_one_worker, tmp_path):
    out = tmp_path / "worker"
    # one attempt only: a run that shared the pool with the killed worker must not be failed
    proc = _start_batch(out, workers=2, max_attempts=1)
    _wait_for_runs(out, 1, proc)
    workers = pool_workers(proc.pid)
    assert workers
    os.kill(workers[0], signal.SIGKILL)
    assert proc.wait(timeout=240) == 0
    assert_same_tables(smoke_one_worker, out)
    book = pd.read_csv(out / "runs.csv")
    assert book["reruns_after_crash"].max() >= 1  # the runs in flight ran again, one at a time
    assert book["attempts"].max() == 1  # and none was charged: none crashed on its own


def _forked_batch(out, workers):
    """A batch in a fresh interpreter that prints its workers' start method first."""
    code = (
        "import sbw_eval.batch.engine as e; "
        "print(e.start_method(), flush=True); "
        f"e.run_batch({str(SMOKE)!r}, {str(out)!r}, workers={workers})"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
    )


def _parent(pid):
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork server and /proc: Linux")
def test_sigkill_of_a_batch_leaves_no_fork_server_or_worker_behind(tmp_path):
    out = tmp_path / "killed"
    proc = _forked_batch(out, workers=2)
    assert proc.stdout.readline().decode().strip() == "forkserver"
    _wait_for_runs(out, 1, proc)
    workers = pool_workers(proc.pid)
    assert len(workers) == 2
    servers = {_parent(pid) for pid in workers}  # forked by one server, a child of the batch
    assert len(servers) == 1 and _parent(next(iter(servers))) == proc.pid
    server = next(iter(servers))
    assert b"forkserver" in Path(f"/proc/{server}/cmdline").read_bytes()
    family = [proc.pid, *descendants(proc.pid)]
    assert server in family and set(workers) <= set(family)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 5.0
    while any(_alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.02)
    left = [p for p in family if _alive(p)]
    for pid in left:  # only if the test fails: leave nothing running
        os.kill(pid, signal.SIGKILL)
    assert left == []
    assert not (out / "episodes.parquet").exists()


def _digests(out):
    """SHA-256 of every table in the batch's manifest but the bookkeeping (wall times)."""
    manifest = json.loads((out / ".sbw-batch" / "tables.json").read_text())
    return {name: d["sha256"] for name, d in manifest.items() if name != "runs.csv"}


@pytest.mark.slow
def test_forked_and_spawned_workers_give_identical_tables(smoke_one_worker, tmp_path, monkeypatch):
    import sbw_eval.batch.pool as pool

    forked = tmp_path / "forked"
    proc = _forked_batch(forked, workers=2)
    assert proc.stdout.readline().decode().strip() == "forkserver"
    assert proc.wait(timeout=240) == 0
    monkeypatch.setattr(pool, "start_method", lambda: "spawn")
    spawned = tmp_path / "spawned"
    run_batch(SMOKE, spawned, workers=2)
    for out in (forked, spawned):
        assert_same_tables(smoke_one_worker, out)
        assert _digests(out) == _digests(smoke_one_worker)  # byte for byte
    tables_compared = {"episodes.parquet", "segments.parquet", "passivity_gamma.parquet",
                       "gamma_choice.parquet", "passivity_setup.json"}  # fmt: skip
    assert tables_compared <= set(_digests(forked))


@pytest.mark.slow
def test_workers_start_from_the_same_state_whatever_the_batch_process_changed(
    smoke_one_worker, tmp_path, monkeypatch
):
    """Class-level settings changed in the batch process do not reach the workers."""
    from highway_env.vehicle.behavior import IDMVehicle

    _, runs = load_sweep(SMOKE)
    run = next(r for r in runs if r.scenario.env == "highway")
    sweep = tmp_path / "one.toml"
    sweep.write_text(
        SMOKE.read_text()
        .replace('"../catalogue/road_surface.toml", ', "")
        .replace('"../catalogue/', f'"{CATALOGUE}/')
        .replace('surfaces = ["dry", "wet"]', f'surfaces = ["{run.surface}"]')
    )
    # what highway-env's intersection scenario leaves on the class, in any process it ran in
    monkeypatch.setattr(IDMVehicle, "DISTANCE_WANTED", 7.0)
    monkeypatch.setattr(IDMVehicle, "COMFORT_ACC_MAX", 6.0)
    monkeypatch.setattr(IDMVehicle, "COMFORT_ACC_MIN", -3.0)
    changed = run_scenario(run.scenario, run.run_id, run.surface).segments
    run_batch(sweep, tmp_path / "out", workers=1)
    seg, _ = tables(tmp_path / "out")
    want, _ = tables(smoke_one_worker)
    mine = seg[seg["run_id"] == run.run_id].reset_index(drop=True)
    pd.testing.assert_frame_equal(mine, want[want["run_id"] == run.run_id].reset_index(drop=True))
    # the settings matter to this run: in this process it drives differently
    assert not np.allclose(changed["speed_min_kph"], mine["speed_min_kph"])


BROKEN_SUMO = """
name = "broken_network"
env = "sumo"
duration_s = 2.0

[speed]
kph = 50.0

[[segments]]
surface = "dry"

[network]
net_file = "bad.net.xml"
route_file = "r.rou.xml"
"""

ROAD = """
name = "short_road"
env = "road"
duration_s = 2.0

[speed]
kph = 50.0

[[segments]]
length_m = 1600.0
surface = "dry"
"""


@pytest.mark.slow
def test_a_run_that_fails_is_recorded_and_the_others_complete(tmp_path):
    (tmp_path / "bad.net.xml").write_text("<net><edge id='x'/></net>")  # segfaults SUMO
    (tmp_path / "r.rou.xml").write_text("<routes/>")
    (tmp_path / "broken.toml").write_text(BROKEN_SUMO)
    (tmp_path / "road.toml").write_text(ROAD)
    (tmp_path / "w.toml").write_text('name = "w"\nscenarios = ["broken.toml", "road.toml"]\n')
    summary = run_batch(tmp_path / "w.toml", tmp_path / "out", workers=1, max_attempts=2)
    assert summary.failed == 1
    _, ep = tables(tmp_path / "out")
    bad = ep[ep["scenario"] == "broken_network"].iloc[0]
    assert bad["status"] == "failed" and "bad.net.xml" in bad["error"]
    assert bad["end_reason"] == "error" and bad["requested_duration_s"] > 0.0
    assert ep[ep["scenario"] == "short_road"].iloc[0]["status"] == "ok"
    assert ep["end_reason"].notna().all()
    attempts = pd.read_csv(tmp_path / "out" / "runs.csv").set_index("run_id")["attempts"]
    assert attempts[bad["run_id"]] == 1  # bad input found at run time is not retried


@pytest.mark.parametrize(
    "sweep, error",
    [
        ('name = "w"\nscenarios = [', "malformed TOML"),
        ('name = "w"\nscenarios = ["missing.toml"]\n', "missing.toml"),
        ('name = "w"\nscenarios = []\n', "scenarios"),
        ('name = "w"\nscenarios = ["road.toml"]\nsurfaces = ["lava"]\n', "lava"),
    ],
)
def test_bad_sweeps_write_nothing(tmp_path, capsys, sweep, error):
    (tmp_path / "road.toml").write_text(ROAD.replace('"dry"', '"{surface}"'))
    (tmp_path / "w.toml").write_text(sweep)
    out = tmp_path / "out"
    with pytest.raises(ConfigFileError, match=error):
        run_batch(tmp_path / "w.toml", out)
    assert not out.exists()
    code = main(["batch", str(tmp_path / "w.toml"), "--out", str(out)])
    assert code == 2 and not out.exists() and error in capsys.readouterr().err


@pytest.mark.parametrize(
    "kwargs, field", [({"workers": 0}, "workers"), ({"engine": "spark"}, "engine")]
)
def test_bad_batch_options(tmp_path, kwargs, field):
    with pytest.raises(ParameterError, match=field):
        run_batch(SMOKE, tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists()


def test_dry_wet_dry_segments_converge_and_wet_reads_lower():
    scenario = load_scenario(CATALOGUE / "road_dry_wet_dry.toml")
    result = run_scenario(scenario, "dwd")
    seg = result.segments
    assert list(seg["surface"]) == ["dry", "wet", "dry"]
    assert seg["converged"].all()
    dry1, wet, dry2 = seg["final_estimated_stiffness_ratio"]
    assert wet < dry1 - 0.05 and wet < dry2 - 0.05
    t1, tw, t2 = seg["settled_true_stiffness_ratio"]
    assert tw < t1 and tw < t2
    assert result.episode["status"] == "ok" and not result.episode["left_road"]


def test_run_command_prints_the_segment_table(capsys):
    code = main(["run", str(CATALOGUE / "sim_return_80.toml"), "--json"])
    assert code == 0
    d = json.loads(capsys.readouterr().out)
    assert d["episode"]["env"] == "sbw/Road-v0" and d["segments"]
    seg = d["segments"][0]
    # the hands-off driver lets go at 1 s: the return test is scored, on a test pad, whole
    assert seg["return_overshoot_deg"] is not None and seg["return_remaining_deg"] is not None
    assert seg["return_window_complete"] is True
    ep = d["episode"]
    assert ep["end_reason"] == "duration" and ep["requested_duration_s"] == ep["duration_s"]


def test_return_tests_keep_their_whole_window():
    for name in ("sim_return_80", "vt6_dry_return_25"):
        result = run_scenario(load_scenario(CATALOGUE / f"{name}.toml"), name)
        assert result.segments["return_window_complete"].iloc[0], name
        assert result.episode["end_reason"] == "duration" and not result.episode["left_road"]


def test_friction_step_stays_on_the_road_within_the_grip():
    result = run_scenario(load_scenario(CATALOGUE / "sim_friction_step.toml"), "fs")
    assert result.episode["end_reason"] == "duration"
    seg = result.segments
    assert list(seg["surface"]) == ["dry", "snow"]
    assert (seg["grip_demand_ratio"] < 1.0).all()
