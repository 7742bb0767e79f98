"""The batch folder: owned, locked, resumed only from sound files, never losing a user's data.

One fault test per data-loss case of the batch: a user's files next to or in
the output folder, a scenario name that looks like a temporary file, a second
sweep into a batch folder, killed and signalled parents, two batches into one
folder, damaged run files and tables.
"""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from drivers.catalogue import LEARNED_BUNDLE
from reports.report import write_report
from sbw_eval.batch.engine import descendants, run_batch
from sbw_eval.errors import ConfigFileError
from tests.support import SUBPROCESS_ENV as ENV
from tests.support import process_alive as _alive

ROAD = """
name = "short_road"
env = "road"
duration_s = {duration}

[speed]
kph = 50.0

[[segments]]
length_m = 400.0
surface = "dry"

[[segments]]
length_m = 1600.0
surface = "wet"
"""


def _sweep(folder, name="tiny", seeds=(0, 1, 2), duration=2.0, scenario_name="short_road"):
    folder.mkdir(parents=True, exist_ok=True)
    text = ROAD.format(duration=duration).replace('"short_road"', f'"{scenario_name}"')
    (folder / "road.toml").write_text(text)
    path = folder / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenarios = ["road.toml"]\nseeds = {list(seeds)}\n')
    return path


def _tables(out):
    return [pd.read_parquet(out / f"{t}.parquet") for t in ("segments", "episodes")]


def _same(a, b):
    for x, y in zip(_tables(a), _tables(b), strict=True):
        pd.testing.assert_frame_equal(x, y)
    for f in sorted((a / "histories").glob("*.parquet")):
        assert f.read_bytes() == (b / "histories" / f.name).read_bytes()


def _no_temporary_files(out):
    tmp = out / ".sbw-batch" / "tmp"
    assert not tmp.is_dir() or not list(tmp.iterdir())


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("reference")
    sweep = _sweep(root)
    out = root / "out"
    summary = run_batch(sweep, out)
    assert summary.failed == 0 and summary.total == 3
    return sweep, out


def _snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ 1. the user's files
@pytest.mark.slow
def test_a_folder_holding_a_users_files_is_refused_and_left_as_it_was(reference, tmp_path):
    sweep, _ = reference
    out = tmp_path / "mine"
    out.mkdir()
    (out / "episodes.csv").write_text("my,own\n1,2\n")
    (out / ".draft.tmp-1").write_text("keep me")
    before = _snapshot(out)
    with pytest.raises(ConfigFileError, match="not a batch folder"):
        run_batch(sweep, out)
    assert _snapshot(out) == before and sorted(p.name for p in out.iterdir()) == [
        ".draft.tmp-1",
        "episodes.csv",
    ]


@pytest.mark.slow
def test_a_users_temporary_looking_file_inside_a_batch_folder_survives_a_resume(
    reference, tmp_path
):
    sweep, ref = reference
    out = tmp_path / "copy"
    run_batch(sweep, out)
    mine = [out / ".notes.tmp-7", out / "runs" / ".x.tmp-1", out / "histories" / ".y.tmp-2"]
    for f in mine:
        f.write_text("the user's")
    summary = run_batch(sweep, out)
    assert summary.skipped == 3
    assert all(f.read_text() == "the user's" for f in mine)
    _same(ref, out)


# ------------------------------------------------------------------ 2. a name like a temp file
def test_a_scenario_named_like_a_temporary_file_is_refused_before_anything_is_written(tmp_path):
    sweep = _sweep(tmp_path, scenario_name=".a.tmp-b")
    out = tmp_path / "out"
    with pytest.raises(ConfigFileError, match="must start with a letter or digit"):
        run_batch(sweep, out)
    assert not out.exists()


def test_a_run_id_over_the_file_name_limit_is_refused_before_anything_is_written(tmp_path):
    _sweep(tmp_path, scenario_name="n" * 90)
    policy = tmp_path / ("p" * 200)  # the driver's name goes into the run id
    shutil.copytree(LEARNED_BUNDLE, policy)
    (tmp_path / "w.toml").write_text(
        f'name = "w"\nscenarios = ["road.toml"]\ndrivers = ["policy:{policy}"]\n'
    )
    with pytest.raises(ConfigFileError, match=r"run id is .* bytes, at most 200"):
        run_batch(tmp_path / "w.toml", tmp_path / "out")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ 3. a second sweep
@pytest.mark.slow
def test_a_different_sweep_into_a_batch_folder_is_refused_and_the_first_batch_kept(
    reference, tmp_path
):
    sweep, _ = reference
    out = tmp_path / "first"
    run_batch(sweep, out)
    before = _snapshot(out)
    other = _sweep(tmp_path / "other", name="other", seeds=(5,))
    with pytest.raises(ConfigFileError, match="different sweep"):
        run_batch(other, out)
    assert _snapshot(out) == before


# ------------------------------------------------------------------ 4. parents, locks
def _cli_batch(sweep, out, workers=1):
    return subprocess.Popen(
        [sys.executable, "-m", "sbw_eval.cli", "batch", str(sweep), "--out", str(out),
         "--workers", str(workers), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV,
    )  # fmt: skip


def _wait_for_records(out, count, proc, timeout_s=180.0):
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        runs = out / "runs"
        if runs.is_dir() and len(list(runs.glob("*.json"))) >= count:
            return
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        time.sleep(0.05)
    raise AssertionError("the batch made no progress")


def seconds_until_no_process_alive(pids, limit_s):
    """Seconds until none of ``pids`` is alive, or ``None`` past ``limit_s``."""
    start = time.monotonic()
    while time.monotonic() - start < limit_s:
        if not any(_alive(p) for p in pids):
            return time.monotonic() - start
        time.sleep(0.05)
    return None


@pytest.mark.slow
def test_after_a_sigkill_of_the_parent_no_process_of_the_batch_lives_and_resume_is_identical(
    tmp_path,
):
    sweep = _sweep(tmp_path, name="long", seeds=(0, 1, 2, 3, 4, 5), duration=12.0)
    ref = tmp_path / "ref"
    run_batch(sweep, ref, workers=2)
    out = tmp_path / "killed"
    proc = _cli_batch(sweep, out, workers=2)
    _wait_for_records(out, 1, proc)
    family = descendants(proc.pid)
    assert len(family) >= 2  # the pool workers (and the resource tracker)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    gone_after = seconds_until_no_process_alive(family, 5.0)
    assert gone_after is not None, [p for p in family if _alive(p)]
    summary = run_batch(sweep, out, workers=2)
    assert 0 < summary.skipped < summary.total
    _same(ref, out)
    _no_temporary_files(out)


def _cli_ray_batch(sweep, out):
    return subprocess.Popen(
        [sys.executable, "-m", "sbw_eval.cli", "batch", str(sweep), "--out", str(out),
         "--workers", "2", "--engine", "ray", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV,
    )  # fmt: skip


@pytest.mark.slow
def test_after_a_sigkill_of_the_parent_the_local_ray_cluster_is_gone_too(tmp_path):
    """Ray's agents outlived a SIGKILLed batch (they were still there 35 s later)."""
    pytest.importorskip("ray")
    sweep = _sweep(tmp_path, name="long", seeds=(0, 1, 2, 3, 4, 5), duration=12.0)
    out = tmp_path / "ray_killed"
    proc = _cli_ray_batch(sweep, out)
    _wait_for_records(out, 1, proc, timeout_s=240.0)
    family = descendants(proc.pid)
    ray_family = [p for p in family if b"ray" in _cmdline(p)]
    assert len(ray_family) >= 2  # GCS, raylet, agents, workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    gone_after = seconds_until_no_process_alive(family, 5.0)
    assert gone_after is not None, [(p, _cmdline(p)[:60]) for p in family if _alive(p)]
    summary = run_batch(sweep, out, workers=2)
    assert 0 < summary.skipped < summary.total
    _no_temporary_files(out)


def _cmdline(pid):
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes()
    except OSError:
        return b""


@pytest.mark.slow
@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_or_sigint_ends_the_batch_in_one_line_and_a_rerun_resumes(tmp_path, sig, status):
    sweep = _sweep(tmp_path, name="long", seeds=(0, 1, 2, 3, 4, 5), duration=12.0)
    out = tmp_path / "stopped"
    proc = _cli_batch(sweep, out, workers=2)
    _wait_for_records(out, 1, proc)
    family = descendants(proc.pid)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    text = err.decode()
    assert proc.returncode == status, text
    assert "Traceback" not in text
    line = [ln for ln in text.splitlines() if ln.startswith("interrupted:")]
    assert len(line) == 1 and "runs done" in line[0] and "run the same command again" in line[0]
    assert seconds_until_no_process_alive(family, 5.0) is not None
    _no_temporary_files(out)
    summary = run_batch(sweep, out, workers=2)
    assert summary.skipped >= 1 and summary.failed == 0
    ref = tmp_path / "ref"
    run_batch(sweep, ref, workers=2)
    _same(ref, out)


@pytest.mark.slow
def test_a_second_batch_into_the_same_folder_is_refused_naming_the_holder(tmp_path):
    sweep = _sweep(tmp_path, name="long", seeds=(0, 1, 2, 3), duration=12.0)
    out = tmp_path / "shared"
    proc = _cli_batch(sweep, out)
    try:
        _wait_for_records(out, 1, proc)
        with pytest.raises(ConfigFileError, match=f"PID {proc.pid}"):
            run_batch(sweep, out)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    assert proc.returncode == 143


# ------------------------------------------------------------------ 7. resume checks its files
@pytest.mark.slow
def test_a_truncated_history_marked_ok_is_rerun_on_resume(reference, tmp_path):
    sweep, ref = reference
    out = tmp_path / "trunc"
    run_batch(sweep, out)
    hist = sorted((out / "histories").glob("*.parquet"))[0]
    hist.write_bytes(hist.read_bytes()[: hist.stat().st_size // 2])
    summary = run_batch(sweep, out)
    assert summary.ran == 1 and summary.skipped == 2
    _same(ref, out)


@pytest.mark.slow
@pytest.mark.parametrize(
    "record", ["[1, 2]", '{"episode": {"status": "ok"}}', "{not json", '"ok"', ""]
)
def test_a_damaged_run_record_is_rerun_not_fatal(reference, tmp_path, record):
    sweep, ref = reference
    out = tmp_path / "rec"
    run_batch(sweep, out)
    marker = sorted(p for p in (out / "runs").glob("*.json"))[1]
    marker.write_text(record)
    summary = run_batch(sweep, out)
    assert summary.ran == 1 and summary.failed == 0
    assert json.loads(marker.read_text())["episode"]["status"] == "ok"
    _same(ref, out)


# ------------------------------------------------------------------ 6. report integrity
@pytest.mark.slow
def test_report_refuses_a_truncated_episodes_csv_when_the_parquet_is_gone(reference, tmp_path):
    sweep, _ = reference
    out = tmp_path / "rep"
    run_batch(sweep, out)
    (out / "episodes.parquet").unlink()
    csv = out / "episodes.csv"
    csv.write_bytes(csv.read_bytes()[: csv.stat().st_size * 2 // 3])
    with pytest.raises(ConfigFileError, match=r"episodes.csv"):
        write_report(out)
    assert not (out / "report.md").exists()


@pytest.mark.slow
def test_report_refuses_a_truncated_segments_csv(reference, tmp_path):
    sweep, _ = reference
    out = tmp_path / "seg"
    run_batch(sweep, out)
    (out / "segments.parquet").unlink()
    csv = out / "segments.csv"
    csv.write_bytes(csv.read_bytes()[: csv.stat().st_size * 3 // 4])
    with pytest.raises(ConfigFileError, match=r"segments.csv.*damaged"):
        write_report(out)


@pytest.mark.slow
def test_report_checks_rows_against_run_records_without_a_manifest(reference, tmp_path):
    sweep, _ = reference
    out = tmp_path / "old"
    run_batch(sweep, out)
    (out / ".sbw-batch" / "tables.json").unlink()  # as in a folder of an older batch
    seg = pd.read_parquet(out / "segments.parquet")
    seg.iloc[:-1].to_parquet(out / "segments.parquet", index=False)
    with pytest.raises(ConfigFileError, match=r"segments.parquet.*segment rows"):
        write_report(out)


@pytest.mark.slow
def test_rerunning_the_batch_rebuilds_damaged_tables(reference, tmp_path):
    sweep, ref = reference
    out = tmp_path / "rebuild"
    run_batch(sweep, out)
    (out / "segments.parquet").write_bytes(b"PAR1")
    assert run_batch(sweep, out).ran == 0
    _same(ref, out)
    write_report(out)
