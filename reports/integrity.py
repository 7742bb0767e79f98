"""Integrity of a batch folder's tables, checked before a report is made of them.

The batch engine (:mod:`sbw_eval.batch.engine`) writes, next to the tables,
``.sbw-batch/tables.json``: the SHA-256, size and row count of every table,
and per run ``runs/<run_id>.json`` with the episode row.  The report reads
``episodes`` and ``segments`` from the Parquet file, or from the CSV file
when the Parquet file is missing; a file that is not what the batch wrote
(truncated, edited, half-copied) would silently change the report — a
made-up failed run, segments dropped or a partial row averaged in.  So:

* a table listed in the manifest must match its SHA-256 and size;
* without a manifest (a folder of an older batch), the tables are checked
  against the run records: one episode row per recorded run, with its
  status, and per ok run as many segment rows as its record says.

A damaged table is refused with a :class:`~sbw_eval.errors.ConfigFileError`
naming the file; rerunning the batch with the same sweep rebuilds it.
:func:`check_report_outputs` checks, before any figure is made, that the
report's own outputs can be written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pandas as pd

from sbw_eval.batch.layout import file_digest, manifest_path
from sbw_eval.errors import ConfigFileError

REBUILD = "rerun `sbw-eval batch` with the same sweep and --out to rebuild the tables"
"""What to do about a damaged table."""


def table_file(root: Path, stem: str) -> Path | None:
    """The file the report reads for ``stem``: Parquet, else CSV, else ``None``."""
    for suffix in (".parquet", ".csv"):
        path = root / f"{stem}{suffix}"
        if path.is_file():
            return path
    return None


def _manifest(root: Path) -> dict[str, Any] | None:
    path = manifest_path(root)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigFileError(str(path), f"cannot be read ({err}); {REBUILD}") from None
    if not isinstance(data, dict):
        raise ConfigFileError(str(path), f"is not a table manifest (an object); {REBUILD}")
    return data


def _records(root: Path) -> dict[str, dict[str, Any]] | None:
    """Episode rows of the run records of the runs in ``sweep.json`` (``None``: no records)."""
    try:
        sweep = json.loads((root / "sweep.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(sweep, list):
        return None
    out: dict[str, dict[str, Any]] = {}
    for entry in sweep:
        run_id = entry.get("run_id") if isinstance(entry, dict) else None
        if not isinstance(run_id, str):
            return None
        try:
            rec = json.loads((root / "runs" / f"{run_id}.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        ep = rec.get("episode") if isinstance(rec, dict) else None
        if isinstance(ep, dict):
            out[run_id] = ep
    return out or None


def _check_against_records(
    path: Path, table: pd.DataFrame, stem: str, records: dict[str, dict[str, Any]]
) -> None:
    ids = table["run_id"].astype(str) if "run_id" in table.columns else pd.Series(dtype=str)
    if stem == "episodes":
        if sorted(ids) != sorted(records):
            missing = sorted(set(records) - set(ids))[:3]
            extra = sorted(set(ids) - set(records))[:3]
            raise ConfigFileError(
                str(path),
                f"damaged: {len(table)} episode rows for {len(records)} recorded runs "
                f"(missing {missing}, not recorded {extra}); {REBUILD}",
            )
        status = table.set_index(ids)["status"].astype(str).str.strip().str.lower()
        for run_id, ep in records.items():
            if status.get(run_id) != ep.get("status"):
                raise ConfigFileError(
                    str(path),
                    f"damaged: run {run_id} is {status.get(run_id)!r} in the table but "
                    f"{ep.get('status')!r} in its run record; {REBUILD}",
                )
        return
    counts = ids.value_counts()
    for run_id, ep in records.items():
        want = ep.get("n_segments", 0) if ep.get("status") == "ok" else 0
        have = int(counts.get(run_id, 0))
        if isinstance(want, int) and have != want:
            raise ConfigFileError(
                str(path),
                f"damaged: run {run_id} has {have} segment rows, its run record says "
                f"{want}; {REBUILD}",
            )


def check_tables(root: Path, tables: dict[str, pd.DataFrame]) -> None:
    """Refuse tables of a batch folder that are not what the batch wrote.

    Parameters
    ----------
    root
        The batch folder.
    tables
        ``{stem: df}`` as read from :func:`table_file`: ``episodes``,
        ``segments`` and the stored passivity tables.

    Raises
    ------
    ConfigFileError
        A table's SHA-256 or size differs from the manifest, or (without a
        manifest) its rows disagree with the run records; the file is named.
    """
    manifest = _manifest(root)
    records = None
    for stem, table in tables.items():
        path = table_file(root, stem)
        if path is None:
            continue
        if _check_digest(path, manifest):
            continue
        if stem not in ("episodes", "segments"):
            continue  # only the run records' own tables can be checked without a manifest
        if records is None:
            records = _records(root) or {}
        if records:
            _check_against_records(path, table, stem, records)


def _check_digest(path: Path, manifest: dict[str, Any] | None) -> bool:
    """Refuse ``path`` if the manifest lists it with another SHA-256 or size; ``True`` if listed."""
    want = manifest.get(path.name) if manifest is not None else None
    if not isinstance(want, dict):
        return False
    have = file_digest(path)
    if have != {"sha256": want.get("sha256"), "bytes": want.get("bytes")}:
        raise ConfigFileError(
            str(path),
            f"damaged: {have['bytes']} bytes, SHA-256 {have['sha256'][:12]}…, but the "
            f"batch wrote {want.get('bytes')} bytes, SHA-256 "
            f"{str(want.get('sha256'))[:12]}…; {REBUILD}",
        )
    return True


def check_file(root: Path, path: Path) -> None:
    """Refuse a file of the batch folder ``root`` that differs from the batch's manifest.

    Raises
    ------
    ConfigFileError
        The manifest lists the file with another SHA-256 or size.
    """
    _check_digest(path, _manifest(root))


def check_report_outputs(root: Path) -> None:
    """Check that the report's files and folders can be written into ``root``.

    Raises
    ------
    ConfigFileError
        ``figures`` or ``tables`` exists and is not a folder, ``report.md``
        or ``report.html`` is a folder, or the folder is not writable.
    """
    for name in ("figures", "tables"):
        if (root / name).exists() and not (root / name).is_dir():
            raise ConfigFileError(
                str(root / name), "exists and is not a folder; the report writes its files there"
            )
    for name in ("report.md", "report.html"):
        if (root / name).is_dir():
            raise ConfigFileError(str(root / name), "is a folder; the report writes this file")
    if not os.access(root, os.W_OK | os.X_OK):
        raise ConfigFileError(str(root), "the folder is not writable; the report is written there")
