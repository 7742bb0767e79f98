"""Atomic files: every file the batch writes appears whole or not at all.

A file is written under a temporary name (in the batch's own
``.sbw-batch/tmp/``, or beside the target), flushed to disk and renamed over
the target (``os.replace``): a reader, a resume or a crash never sees a
truncated file.  The one implementation of the project; kept free of heavy
imports (:mod:`reports` may use it).
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sbw_eval.batch.layout import file_digest, tmp_dir_of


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
        :func:`~sbw_eval.batch.layout.file_digest` of the written file.
    """
    folder = path.parent if tmp_dir is None else tmp_dir
    tmp = folder / f"{os.getpid()}-{threading.get_ident()}-{path.name}"
    try:
        write(tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        digest = file_digest(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return digest


def write_text(path: Path, text: str, tmp_dir: Path | None = None) -> dict[str, Any]:
    """Write ``text`` (UTF-8) to ``path`` atomically; its digest (:func:`atomic_write`)."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"), tmp_dir)


def write_json(path: Path, data: Any, tmp_dir: Path | None = None) -> None:
    """Write ``data`` as sorted, indented JSON (no NaN) to ``path`` atomically."""
    text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    atomic_write(path, lambda p: p.write_text(text), tmp_dir)


def temporary_files(out_dir: str | Path) -> list[Path]:
    """Temporary files left in a batch folder (none after a batch ends or is stopped)."""
    tmp = tmp_dir_of(Path(out_dir))
    return sorted(tmp.iterdir()) if tmp.is_dir() else []


def remove_temporary(out: Path) -> None:
    """Delete the temporary files a batch (or a killed worker) left in ``out``."""
    for stale in temporary_files(out):
        stale.unlink(missing_ok=True)
