"""The output folder of a batch: which folders a batch may write into, and its lock.

A batch writes into an empty (or new) folder or into a batch folder of the
*same* sweep (resumed); anything else is refused, naming what to do
(:func:`check_output_folder`).  One batch per folder: :func:`batch_lock`
holds ``fcntl.flock`` on ``.sbw-batch/lock`` for the whole batch, waits for
the workers of an earlier, killed batch to end and clears its temporary files.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

from sbw_eval.batch.files import remove_temporary
from sbw_eval.batch.folder_guard import open_lock_file, refuse_symlinked_state
from sbw_eval.batch.layout import STATE_DIR, tmp_dir_of
from sbw_eval.errors import ConfigFileError
from scenarios.sweep import Run

LEFTOVER_WORKER_WAIT_S = 10.0
"""Longest wait for the workers of an earlier, killed batch to end before starting [s]."""


def _sweep_ids(out: Path) -> list[str] | None:
    """Run ids of the batch folder's ``sweep.json`` (``None``: absent or not a batch's)."""
    try:
        data = json.loads((out / "sweep.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, list) or not all(
        isinstance(r, dict) and isinstance(r.get("run_id"), str) for r in data
    ):
        return None
    return [r["run_id"] for r in data]


def check_output_folder(out: Path, runs: list[Run]) -> None:
    """Refuse an output folder the batch does not own (nothing is written).

    Accepted: a missing or empty folder, or a batch folder of the same
    sweep (resumed).

    Raises
    ------
    ConfigFileError
        ``out`` is not a folder, is under a file, is a non-empty folder that
        is not a batch folder, or holds a batch of a different sweep.
    """
    for parent in (out, *out.parents):
        if parent.exists():
            if not parent.is_dir():
                where = "is a file" if parent == out else f"is under the file {parent}"
                raise ConfigFileError(str(out), f"output path {where}; give a folder")
            break
    if not out.is_dir():
        return
    try:
        entries = [e.name for e in out.iterdir()]
    except OSError as err:
        raise ConfigFileError(str(out), f"cannot list the output folder ({err.strerror})") from None
    if not entries:
        return
    ids = _sweep_ids(out)
    if ids is None:
        if (out / "sweep.json").exists():
            raise ConfigFileError(
                str(out / "sweep.json"),
                "cannot be read as a batch's sweep; give a new --out folder (or delete this "
                "folder to start the batch again)",
            )
        if (out / STATE_DIR).is_dir() and set(entries) <= {STATE_DIR, "runs", "histories"}:
            return  # a batch of ours stopped before it wrote sweep.json
        shown = ", ".join(sorted(entries)[:3]) + (", …" if len(entries) > 3 else "")
        raise ConfigFileError(
            str(out),
            f"is not empty ({shown}) and is not a batch folder (no sweep.json); the batch "
            "writes only into an empty folder or its own: give a new or empty --out folder",
        )
    new = [r.run_id for r in runs]
    if ids != new:
        common = len(set(ids) & set(new))
        raise ConfigFileError(
            str(out),
            f"holds a batch of a different sweep ({len(ids)} runs, {common} of them in this "
            f"sweep of {len(new)}); give a new --out folder, or delete this one to replace it",
        )


def writable_folder(out: Path) -> None:
    """Create ``out`` and the engine's folders; an OS refusal names the folder."""
    refuse_symlinked_state(out)
    try:
        for sub in (STATE_DIR, f"{STATE_DIR}/tmp"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        probe = tmp_dir_of(out) / f"{os.getpid()}-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ConfigFileError(
            str(out), f"cannot write the output folder ({err.strerror or err}); give a writable one"
        ) from None


@contextlib.contextmanager
def batch_lock(out: Path) -> Iterator[None]:
    """Hold the exclusive lock of a batch folder; wait for leftover workers; clean temp files.

    Raises
    ------
    ConfigFileError
        Another batch holds the lock (its PID is named), or workers of an
        earlier batch are still alive after :data:`LEFTOVER_WORKER_WAIT_S`.
    """
    path = out / STATE_DIR / "lock"
    fd = open_lock_file(path)  # a symbolic link is refused, its target untouched
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise ConfigFileError(
                str(out),
                f"another batch (PID {holder}) is running into this folder; wait for it to "
                "end, or give another --out folder",
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _wait_for_leftover_workers(out)
        remove_temporary(out)  # their writers are gone: we hold the lock
        yield
    finally:
        os.close(fd)  # releases the lock


def _wait_for_leftover_workers(out: Path) -> None:
    fd = open_lock_file(out / STATE_DIR / "workers.lock")
    try:
        deadline = time.monotonic() + LEFTOVER_WORKER_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise ConfigFileError(
                        str(out),
                        "worker processes of an earlier batch into this folder are still "
                        "running; end them, then run the command again",
                    ) from None
                time.sleep(0.05)
    finally:
        os.close(fd)
