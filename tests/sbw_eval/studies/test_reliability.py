import pytest

from sbw_eval.studies.reliability import run_reliability
from tests.support import SWEEPS

SWEEP = SWEEPS / "reliability.toml"


@pytest.mark.slow
def test_crashes_signals_damage_and_foreign_folders_leave_the_uninterrupted_tables(tmp_path):
    r = run_reliability(SWEEP, tmp_path, workers=2)
    assert r["runs"] >= 20
    assert r["failed_runs"] == 4 and all("broken.net.xml" in e for e in r["failed_errors"])
    assert r["worker_killed"] and r["worker_killed_batch_exit_status"] == 1  # 4 runs failed
    assert r["runs_retried_after_worker_crash"] >= 1
    assert r["parent_killed_before_tables"] and r["resume_skipped_runs"] > 0
    assert r["identical_after_worker_crash"] and r["identical_after_resume"]
    assert r["histories_hashed"] == r["runs"] - r["failed_runs"]
    assert r["temporary_files_left"] == []
    # SIGKILL of the parent: its workers and resource tracker end by themselves
    assert r["parent_killed_processes"] >= 2
    assert r["seconds_until_no_batch_process_alive"] is not None
    assert r["seconds_until_no_batch_process_alive"] <= 5.0
    # SIGTERM: one line, status 143, nothing left behind, the resume is identical
    assert r["sigterm_exit_status"] == 143 and not r["sigterm_traceback"]
    assert "runs done" in r["sigterm_message"] and "run the same command" in r["sigterm_message"]
    assert r["sigterm_seconds_until_no_batch_process_alive"] is not None
    assert r["sigterm_temporary_files"] == [] and r["identical_after_sigterm_resume"]
    assert "PID" in r["second_batch_refused"]
    # damaged history and run record: exactly those two reruns
    assert r["damaged_runs_rerun"] == 2 and r["identical_after_damage_rerun"]
    assert "not a batch folder" in r["users_folder_refused"]
    assert "different sweep" in r["other_sweep_refused"]


@pytest.mark.slow
def test_the_same_trials_on_the_ray_engine_give_the_same_figures(tmp_path):
    pytest.importorskip("ray")
    r = run_reliability(SWEEP, tmp_path, workers=2, engine="ray")
    assert r["engine"] == "ray" and r["runs"] >= 20 and r["failed_runs"] == 4
    assert r["worker_killed"] and r["worker_killed_batch_exit_status"] == 1  # 4 runs failed
    assert r["runs_retried_after_worker_crash"] >= 1  # the killed worker's run, not charged
    assert r["identical_after_worker_crash"] and r["identical_after_resume"]
    assert r["seconds_until_no_batch_process_alive"] is not None  # the reaper ends the cluster
    assert r["sigterm_exit_status"] == 143 and not r["sigterm_traceback"]
    assert r["identical_after_sigterm_resume"] and r["identical_after_damage_rerun"]
    assert r["damaged_runs_rerun"] == 2 and r["temporary_files_left"] == []
