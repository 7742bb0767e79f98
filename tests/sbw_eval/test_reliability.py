from pathlib import Path

from sbw_eval.studies.reliability import run_reliability

SWEEP = Path(__file__).resolve().parents[2] / "scenarios" / "sweeps" / "reliability.toml"


def test_killed_worker_and_killed_parent_give_the_uninterrupted_tables(tmp_path):
    r = run_reliability(SWEEP, tmp_path, workers=2)
    assert r["runs"] >= 20
    assert r["failed_runs"] == 4 and all("broken.net.xml" in e for e in r["failed_errors"])
    assert r["worker_killed"] and r["worker_killed_batch_exit_status"] == 0
    assert r["runs_retried_after_worker_crash"] >= 1
    assert r["parent_killed_before_tables"] and r["resume_skipped_runs"] > 0
    assert r["identical_after_worker_crash"] and r["identical_after_resume"]
    assert r["histories_hashed"] == r["runs"] - r["failed_runs"]
    assert r["temporary_files_left"] == []
