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
