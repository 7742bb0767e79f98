"""Run records: ``runs/<run_id>.json``, the single account of what ran.

A finished run leaves its record last, after its segment table and history,
sealed (:func:`sbw_eval.batch.provenance.seal`) and holding the SHA-256, size
and rows of both files.  A run counts as done (:func:`done`) only when its
record is sound and its files match it; anything else is rerun.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sbw_eval.batch import provenance
from sbw_eval.batch.files import write_json
from sbw_eval.batch.layout import file_digest, tmp_dir_of
from sbw_eval.batch.runner import EPISODE_COLUMNS, json_safe
from scenarios.sweep import Run

RUN_FILES = {"segments": "runs/{}.segments.parquet", "history": "histories/{}.parquet"}
"""The stored files of a finished run, relative to the batch folder."""


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def read_record(out_dir: Path, run_id: str) -> dict[str, Any] | None:
    """The run record ``runs/<run_id>.json`` if it is present and sound, else ``None``.

    Sound: a JSON object with the episode row (every column, this run's id,
    status ``ok`` or ``failed``), counts, wall time and, for an ok run, the
    SHA-256, size and rows of its two files.
    """
    path = out_dir / "runs" / f"{run_id}.json"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or not provenance.is_sealed(rec):  # edited: not trusted
        return None
    ep = rec.get("episode")
    if not isinstance(ep, dict) or any(c not in ep for c in EPISODE_COLUMNS):
        return None
    if ep["run_id"] != run_id or ep["status"] not in ("ok", "failed"):
        return None
    if not (rec.get("attempts") is None or _is_count(rec.get("attempts"))):
        return None
    if not _is_count(rec.get("reruns_after_crash", 0)):
        return None
    wall = rec.get("wall_s")
    if isinstance(wall, bool) or not isinstance(wall, int | float):
        return None
    files = rec.get("files")
    if not isinstance(files, dict):
        return None
    if ep["status"] == "ok":
        for key in RUN_FILES:
            f = files.get(key)
            if not (
                isinstance(f, dict)
                and isinstance(f.get("sha256"), str)
                and _is_count(f.get("bytes"))
                and _is_count(f.get("rows"))
            ):
                return None
        if files["segments"]["rows"] != ep["n_segments"]:
            return None
    return rec


def _parquet_rows(path: Path) -> int | None:
    import pyarrow.parquet as pq

    try:
        return int(pq.ParquetFile(path).metadata.num_rows)
    except Exception:  # any reader failure: truncated, not parquet
        return None


def verify_run_files(out_dir: Path, run_id: str, rec: dict[str, Any]) -> str | None:
    """Why the files of an ok run do not match its record (``None``: they match)."""
    for key, pattern in RUN_FILES.items():
        path = out_dir / pattern.format(run_id)
        want = rec["files"][key]
        if not path.is_file():
            return f"{path} is missing"
        try:
            have = file_digest(path)
        except OSError as err:
            return f"{path} cannot be read ({err.strerror})"
        if have != {"sha256": want["sha256"], "bytes": want["bytes"]}:
            return f"{path} differs from its record (size or SHA-256)"
        if _parquet_rows(path) != want["rows"]:
            return f"{path} does not hold the {want['rows']} rows of its record"
    return None


def done(out_dir: Path, run: Run) -> bool:
    """Whether a run is finished: a sound ok record whose files match it."""
    rec = read_record(out_dir, run.run_id)
    if rec is None or rec["episode"]["status"] != "ok":
        return False
    if rec.get("inputs") != provenance.run_inputs(run.scenario):  # a file it read changed
        return False
    return verify_run_files(out_dir, run.run_id, rec) is None


def write_record(
    out_dir: Path, run: Run, episode: dict[str, Any], attempts: int | None, wall_s: float,
    reruns: int = 0, files: dict[str, Any] | None = None,
) -> None:  # fmt: skip
    """Write the sealed record ``runs/<run_id>.json`` of a finished (or failed) run (last)."""
    write_json(
        out_dir / "runs" / f"{run.run_id}.json",
        provenance.seal(
            {
                "episode": json_safe(episode),
                "attempts": attempts,
                "reruns_after_crash": reruns,
                "wall_s": wall_s,
                "files": files or {},
                **provenance.record_fields(run),  # where it comes from
            }
        ),
        tmp_dir_of(out_dir),
    )
