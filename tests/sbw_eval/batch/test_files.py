"""Atomic files: bytes written whole, their digest without reading them back; parquet buffered."""

import os

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sbw_eval.batch import files
from sbw_eval.batch.layout import file_digest


def test_bytes_are_written_whole_with_the_digest_of_the_file(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    target = tmp_path / "a.json"
    target.write_text("old")
    data = ("é" * 70_000).encode("utf-8")  # more than one page
    digest = files.atomic_write_bytes(target, data, tmp)
    assert target.read_bytes() == data and digest == file_digest(target)
    assert list(tmp.iterdir()) == []
    assert files.write_text(tmp_path / "b.txt", "x\n") == file_digest(tmp_path / "b.txt")


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "a.json"
    target.write_text("old")

    def no_space(fd, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "write", no_space)
    with pytest.raises(OSError, match="No space"):
        files.atomic_write_bytes(target, b"new", tmp_path)
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]


def test_a_parquet_file_through_the_buffered_stream_has_the_bytes_of_one_written_to_its_path(
    tmp_path,
):
    frame = pd.DataFrame({"x": [0.5, float("nan"), 2.0] * 5000, "s": ["a", "b", "c"] * 5000})
    table = pa.Table.from_pandas(frame, preserve_index=False)
    pq.write_table(table, tmp_path / "direct.parquet", compression="snappy")
    digest = files.atomic_write(
        tmp_path / "buffered.parquet",
        lambda p: files.write_parquet_file(
            p, lambda sink: pq.write_table(table, sink, compression="snappy")
        ),
    )
    direct = (tmp_path / "direct.parquet").read_bytes()
    assert (tmp_path / "buffered.parquet").read_bytes() == direct
    assert digest == file_digest(tmp_path / "direct.parquet")


def test_a_parquet_file_built_in_memory_has_the_bytes_of_one_written_to_its_path(tmp_path):
    frame = pd.DataFrame({"x": [0.5, float("nan"), 2.0] * 5000, "s": ["a", "b", "c"] * 5000})
    table = pa.Table.from_pandas(frame, preserve_index=False)
    pq.write_table(table, tmp_path / "direct.parquet", compression="snappy")
    data = files.parquet_bytes(lambda sink: pq.write_table(table, sink, compression="snappy"))
    digest = files.atomic_write_bytes(tmp_path / "memory.parquet", data, tmp_path)
    assert (tmp_path / "memory.parquet").read_bytes() == (tmp_path / "direct.parquet").read_bytes()
    assert digest == file_digest(tmp_path / "direct.parquet")


def test_a_long_history_is_streamed_and_a_short_one_built_in_memory(tmp_path, monkeypatch):
    """The same files either way; a history over one row group never wholly in memory."""
    from dataclasses import replace

    from sbw_eval.batch import task
    from sbw_eval.studies.batch_overhead import one_second_sweep
    from scenarios.sweep import load_sweep, substitute

    _, runs = load_sweep(one_second_sweep(tmp_path, 1))
    run = replace(runs[0], scenario=substitute(runs[0].scenario, duration_s=0.2))
    streamed: list[object] = []
    real = files.write_parquet_file

    def spy(path, write):
        streamed.append(path)
        return real(path, write)

    monkeypatch.setattr(task, "write_parquet_file", spy)
    got = {}
    for limit in (10**9, 100):  # 0.2 s = 200 samples: in memory, then streamed
        out = tmp_path / f"out{limit}"
        for sub in ("runs", "histories", ".sbw-batch/tmp"):
            (out / sub).mkdir(parents=True)
        monkeypatch.setattr(task, "_IN_MEMORY_HISTORY_SAMPLES", limit)
        got[limit] = task.execute_run(task.payload(run, out))["files"]
    assert len(streamed) == 1  # only the history over the limit went through a file stream
    assert got[10**9] == got[100]


def test_a_worker_freezes_its_objects_once_after_its_first_run(monkeypatch):
    """The collector's full scans of the worker's long-lived objects stop after one run."""
    import gc

    from sbw_eval.batch import task

    calls: list[str] = []
    monkeypatch.setattr(task, "_SETTLED", [])
    monkeypatch.setattr(gc, "collect", lambda *a: calls.append("collect") or 0)
    monkeypatch.setattr(gc, "freeze", lambda: calls.append("freeze"))
    task._settle_after_first_run()
    task._settle_after_first_run()
    assert calls == ["collect", "freeze"]
