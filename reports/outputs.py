"""The report's own files in a batch folder: staged in ``.sbw-batch/tmp``, replacing only its own.

The batch folder is the user's: next to the report a user may keep notes, a
``report.md.tmp`` of their own, their own figure in ``figures/``.  So the
report

* writes every file first under a temporary name in ``.sbw-batch/tmp/``
  (``report-<pid>-…``, the engine's own temporary folder, same file system)
  and renames it into place only when the whole report is made;
* replaces or deletes only files it wrote itself: ``.sbw-batch/report.json``
  lists each file the last report wrote with its SHA-256; a file at one of
  the report's paths that is not listed there, or that was changed since, is
  the user's and the report is refused naming it (nothing written);
* deletes a figure of an earlier report that this one does not make (a
  history of a run no longer chosen) only while it is as that report wrote
  it.

A ``.sbw-batch`` or ``.sbw-batch/tmp`` that is a symbolic link is refused.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

from sbw_eval.batch.layout import STATE_DIR, file_digest, report_manifest_path, tmp_dir_of
from sbw_eval.errors import ConfigFileError

MOVE_AWAY = "it is not a file the report wrote ({why}); move it away and run the report again"
"""What to do about a user's file where the report writes one of its own."""


class ReportOutputs:
    """Stage the report's files and publish them over files the report wrote only.

    Parameters
    ----------
    root
        The batch folder.

    Raises
    ------
    ConfigFileError
        ``.sbw-batch`` or its ``tmp`` is a symbolic link, or the report's
        list of its files cannot be read.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        for sub in (root / STATE_DIR, tmp_dir_of(root)):
            if sub.is_symlink():
                raise ConfigFileError(
                    str(sub), "is a symbolic link; the report keeps its temporary files in a "
                    "plain folder of the batch (remove the link)",
                )  # fmt: skip
        self.tmp = tmp_dir_of(root)
        self.previous = self._read_previous()
        self.staged: dict[str, Path] = {}

    def _read_previous(self) -> dict[str, str]:
        path = report_manifest_path(self.root)
        if not path.is_file():
            return {}
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ConfigFileError(
                str(path), f"cannot be read ({err}); delete it and the report's files to rewrite"
            ) from None
        files = data.get("files") if isinstance(data, dict) else None
        if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
            raise ConfigFileError(str(path), "is not the report's list of its files")
        return dict(files)

    def _is_ours(self, rel: str) -> bool:
        target = self.root / rel
        want = self.previous.get(rel)
        if want is None or target.is_symlink() or not target.is_file():
            return False
        try:
            return bool(file_digest(target)["sha256"] == want)
        except OSError:
            return False

    def check(self, rels: Iterable[str]) -> None:
        """Refuse before anything is made if a path the report writes holds a user's file.

        Raises
        ------
        ConfigFileError
            Naming the first such file.
        """
        for rel in rels:
            target = self.root / rel
            if not (target.exists() or target.is_symlink()) or self._is_ours(rel):
                continue
            why = (
                "a symbolic link" if target.is_symlink()
                else f"not in {STATE_DIR}/{report_manifest_path(self.root).name}"
                if rel not in self.previous else "changed since the report wrote it"
            )  # fmt: skip
            raise ConfigFileError(str(target), MOVE_AWAY.format(why=why))

    def stage(self, rel: str) -> Path:
        """The temporary path the report writes ``root/rel`` to first."""
        self.tmp.mkdir(parents=True, exist_ok=True)
        path = self.tmp / f"report-{os.getpid()}-{rel.replace('/', '--')}"
        self.staged[rel] = path
        return path

    def publish(self) -> None:
        """Move every staged file into place, drop the last report's stale files, list the new.

        Raises
        ------
        ConfigFileError
            A user's file appeared at one of the paths meanwhile, or the
            folder refused a write.
        """
        self.check(self.staged)
        written: dict[str, str] = {}
        try:
            for rel, path in self.staged.items():
                target = self.root / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                written[rel] = str(file_digest(path)["sha256"])
                os.replace(path, target)
            for rel in sorted(set(self.previous) - set(written)):
                if self._is_ours(rel):  # an earlier report's figure, unchanged: ours to delete
                    (self.root / rel).unlink()
            listing = self.stage(str(report_manifest_path(self.root).name))
            listing.write_text(
                json.dumps({"files": dict(sorted(written.items()))}, indent=1), encoding="utf-8"
            )
            os.replace(listing, report_manifest_path(self.root))
        except OSError as err:
            raise ConfigFileError(
                str(self.root), f"cannot write the report's files ({err.strerror or err})"
            ) from None

    def discard(self) -> None:
        """Remove what is left of the staged files (after a failure)."""
        for path in self.staged.values():
            for leftover in (path, path.with_name(path.name + ".tmp.png")):
                leftover.unlink(missing_ok=True)
