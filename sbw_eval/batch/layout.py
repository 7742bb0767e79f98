"""The names of a batch folder and the checksum both the engine and the report use.

Kept free of heavy imports: :mod:`reports` checks a batch folder's tables
with it without importing an environment or a simulator.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, BinaryIO

STATE_DIR = ".sbw-batch"
"""The engine's own sub-folder of a batch folder: lock, table checksums, temporary files."""

TABLE_MANIFEST = "tables.json"
"""File in :data:`STATE_DIR` with the SHA-256, size and rows of every table the batch wrote."""

BATCH_MANIFEST = "manifest.json"
"""File in :data:`STATE_DIR` with the batch's provenance (:mod:`sbw_eval.batch.provenance`)."""

REPORT_MANIFEST = "report.json"
"""File in :data:`STATE_DIR` listing the files the report wrote, with their SHA-256."""

PASSIVITY_CURVES = "passivity_gamma"
"""Stem of the table of passivity margins and effective damping over γ, per case."""

PASSIVITY_CHOICES = "gamma_choice"
"""Stem of the table of the γ chosen by the update (6.5, 6.6), per case."""

PASSIVITY_SETUP = "passivity_setup.json"
"""The configuration the passivity tables were computed for (display text per item)."""


def tmp_dir_of(out_dir: Path) -> Path:
    """The folder of the temporary files of the batch folder ``out_dir``."""
    return out_dir / STATE_DIR / "tmp"


def manifest_path(out_dir: Path) -> Path:
    """The table manifest of the batch folder ``out_dir``."""
    return out_dir / STATE_DIR / TABLE_MANIFEST


def batch_manifest_path(out_dir: Path) -> Path:
    """The batch manifest (provenance) of the batch folder ``out_dir``."""
    return out_dir / STATE_DIR / BATCH_MANIFEST


def report_manifest_path(out_dir: Path) -> Path:
    """The list of the report's own files in the batch folder ``out_dir``."""
    return out_dir / STATE_DIR / REPORT_MANIFEST


def file_digest(path: Path) -> dict[str, Any]:
    """SHA-256 and size of a file: ``{"sha256": hex, "bytes": n}``."""
    with path.open("rb") as fh:
        return stream_digest(fh)


def stream_digest(fh: BinaryIO) -> dict[str, Any]:
    """:func:`file_digest` of what is left to read of an open binary file."""
    h = hashlib.sha256()
    size = 0
    for block in iter(lambda: fh.read(1 << 20), b""):
        h.update(block)
        size += len(block)
    return {"sha256": h.hexdigest(), "bytes": size}


CONTROLLERS_FILE = "controllers.json"
"""What each controller of the batch declares: its name, whether it renders the steering model."""

AXIS_OVERRIDES = "axis_overrides.json"
"""The sweep axes the command line replaced (``{}``: none), listed in the table manifest."""
