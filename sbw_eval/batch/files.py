"""Atomic files: every file the batch writes appears whole or not at all.

A file is written under a temporary name (in the batch's own
``.sbw-batch/tmp/``, or beside the target), flushed to disk and renamed over
the target (``os.replace``): a reader, a resume or a crash never sees a
truncated file.  The one implementation of the project; kept free of heavy
imports (:mod:`reports` may use it).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sbw_eval.batch.layout import stream_digest, tmp_dir_of


def atomic_write(
    path: Path, write: Callable[[Path], Any], tmp_dir: Path | None = None
) -> dict[str, Any]:
    """Write ``path`` through ``write(tmp)`` then rename: never a truncated file.

    Parameters
    ----------
    path
        The file to write.
    write
        Writes the content to the path it is given.
    tmp_dir
        Folder of the temporary file, on the same file system as ``path``
        (a batch's own ``.sbw-batch/tmp``); ``None``: the folder of ``path``.

    Returns
    -------
    dict
        :func:`~sbw_eval.batch.layout.file_digest` of the written file (read
        back through the descriptor that flushes it to disk).
    """
    tmp = _tmp_name(path, tmp_dir)
    try:
        write(tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
            digest = stream_digest(fh)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return digest


def atomic_write_bytes(
    path: Path, data: bytes | memoryview, tmp_dir: Path | None = None
) -> dict[str, Any]:
    """Write ``data`` to ``path`` as :func:`atomic_write` does; its digest, from ``data``.

    The bytes are written with one ``write`` call (looped for a partial
    write), flushed to disk (``fsync``) and renamed over ``path``; the SHA-256
    and size are those of ``data``, the bytes that were written, so the file
    is not read back.
    """
    tmp = _tmp_name(path, tmp_dir)
    view = memoryview(data)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            done = 0
            while done < len(view):
                done += os.write(fd, view[done:])
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"sha256": hashlib.sha256(view).hexdigest(), "bytes": len(view)}


PARQUET_BUFFER_BYTES = 1 << 20
"""Buffer of :func:`write_parquet_file` [bytes]: a run's file goes out in one or a few writes."""


def write_parquet_file(path: Path, write: Callable[[Any], Any]) -> None:
    """Call ``write(sink)`` with a buffered native pyarrow file on ``path`` (created or truncated).

    What a parquet writer is given in place of the path: the same bytes,
    without pyarrow's file-system lookup of a path and its many small
    ``write`` calls (a per-run file of some 20 kB went out in hundreds);
    :data:`PARQUET_BUFFER_BYTES` of it in memory at a time.
    """
    import pyarrow as pa

    with (
        pa.OSFile(str(path), "wb") as raw,
        pa.BufferedOutputStream(raw, PARQUET_BUFFER_BYTES) as sink,
    ):
        write(sink)


def parquet_bytes(write: Callable[[Any], Any]) -> memoryview:
    """What ``write(sink)`` writes to an in-memory pyarrow stream, as bytes (a view, not copied).

    For a small file (a run's segment table, the history of a short run):
    :func:`atomic_write_bytes` then writes it in one call and takes its digest
    from memory, without opening it for writing through pyarrow and again to
    read it back (about 0.2 ms per file of a one-second run; the same bytes).
    """
    import pyarrow as pa

    sink = pa.BufferOutputStream()
    write(sink)
    return memoryview(sink.getvalue())


def _tmp_name(path: Path, tmp_dir: Path | None) -> Path:
    """The temporary name of ``path`` for this process and thread (module docstring)."""
    folder = path.parent if tmp_dir is None else tmp_dir
    return folder / f"{os.getpid()}-{threading.get_ident()}-{path.name}"


def write_text(path: Path, text: str, tmp_dir: Path | None = None) -> dict[str, Any]:
    """Write ``text`` (UTF-8) to ``path`` atomically; its digest (:func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"), tmp_dir)


def write_json(path: Path, data: Any, tmp_dir: Path | None = None) -> None:
    """Write ``data`` as sorted, indented JSON (no NaN) to ``path`` atomically."""
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    atomic_write_bytes(path, text.encode("utf-8"), tmp_dir)


def temporary_files(out_dir: str | Path) -> list[Path]:
    """Temporary files left in a batch folder (none after a batch ends or is stopped)."""
    tmp = tmp_dir_of(Path(out_dir))
    return sorted(tmp.iterdir()) if tmp.is_dir() else []


def remove_temporary(out: Path) -> None:
    """Delete the temporary files a batch (or a killed worker) left in ``out``."""
    for stale in temporary_files(out):
        stale.unlink(missing_ok=True)
