"""A worker's run writes the frames' files; the overhead figure splits into drive and engine."""

import io
import pickle
import time
from dataclasses import replace

import pytest
from threadpoolctl import threadpool_info

from sbw_eval.batch.layout import file_digest
from sbw_eval.batch.runner import run_scenario
from sbw_eval.batch.task import execute_run, payload
from sbw_eval.errors import SbwError
from sbw_eval.history import write_stored_history
from sbw_eval.studies.batch_overhead import one_second_sweep, worker_cpu_ms_per_run
from scenarios.sweep import load_sweep, substitute


def test_a_worker_s_files_are_those_written_through_the_frames(tmp_path):
    """The segment table from the rows' arrow table, the history from its arrays: same bytes."""
    _, runs = load_sweep(one_second_sweep(tmp_path, 1))
    run = replace(runs[0], scenario=substitute(runs[0].scenario, duration_s=0.5))
    out = tmp_path / "out"
    for sub in ("runs", "histories", ".sbw-batch/tmp"):
        (out / sub).mkdir(parents=True)
    cpu = time.process_time()
    res = execute_run(payload(run, out))
    cpu = time.process_time() - cpu
    assert 0.0 < res["drive_cpu_s"] < cpu
    assert all(i["num_threads"] == 1 for i in threadpool_info() if i["user_api"] == "blas")
    here = run_scenario(run.scenario, run.run_id, run.surface)  # in this process, through pandas
    buf = io.BytesIO()
    here.segments.to_parquet(buf, index=False)
    seg = out / "runs" / f"{run.run_id}.segments.parquet"
    assert seg.read_bytes() == buf.getvalue()
    assert res["files"]["segments"]["rows"] == len(here.segments) == res["episode"]["n_segments"]
    write_stored_history(here.history, tmp_path / "h.parquet")
    hist = out / "histories" / f"{run.run_id}.parquet"
    assert file_digest(hist) == file_digest(tmp_path / "h.parquet")
    assert {k: res["files"]["history"][k] for k in ("sha256", "bytes")} == file_digest(hist)


def test_a_worker_is_sent_the_validated_scenario_and_its_plain_values_give_the_same_files(
    tmp_path,
):
    """The payload holds the sweep's Scenario (not validated again); a dict is validated."""
    _, runs = load_sweep(one_second_sweep(tmp_path, 1))
    run = replace(runs[0], scenario=substitute(runs[0].scenario, duration_s=0.3))
    out = tmp_path / "out"
    for sub in ("runs", "histories", ".sbw-batch/tmp"):
        (out / sub).mkdir(parents=True)
    sent = payload(run, out)
    assert sent["scenario"] is run.scenario
    assert pickle.loads(pickle.dumps(sent))["scenario"] == run.scenario  # what a pool sends
    files = execute_run(sent)["files"]
    plain = {**sent, "scenario": run.scenario.model_dump(mode="json")}
    assert execute_run(plain)["files"] == files
    bad = {**plain, "scenario": {**plain["scenario"], "surprise": 1}}
    with pytest.raises(SbwError, match="surprise"):
        execute_run(bad)


@pytest.mark.slow
def test_the_overhead_figure_splits_into_drive_and_engine():
    figures = worker_cpu_ms_per_run(processes=1, runs=3)  # a fresh process, 2 runs timed
    total = figures["batch_overhead_cpu_ms_per_run"]
    drive = figures["batch_overhead_drive_cpu_ms_per_run"]
    rest = figures["batch_overhead_engine_cpu_ms_per_run"]
    assert 0.0 < drive < total and 0.0 < rest < total
    assert drive + rest == pytest.approx(total)  # one process: the two add up exactly
    assert figures["batch_overhead_engine_cpu_ms_per_run_by_process"] == [rest]
