"""The report stages its files under ``.sbw-batch/tmp`` and replaces or deletes only its own.

A batch folder is the user's: a ``report.md.tmp`` or a ``figures/history_mine.png``
of theirs survives any number of reports; a file at one of the report's own
paths that the report did not write (or that was changed since) is refused,
naming it, and nothing is written; a symbolic link as ``.sbw-batch`` is refused.
"""

import hashlib
import json
from pathlib import Path

import pytest

from reports.report import write_report
from sbw_eval.errors import ConfigFileError
from tests.reports.test_report import build_batch_dir


def _files(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture()
def batch(tmp_path: Path) -> Path:
    root = tmp_path / "out"
    build_batch_dir(root)
    return root


@pytest.mark.slow
def test_a_users_report_md_tmp_and_own_figure_survive_two_reports(batch: Path) -> None:
    mine = {
        batch / "report.md.tmp": b"my draft",
        batch / "figures" / "history_mine.png": b"mine",
        batch / "report.html.tmp": b"mine too",
        batch / "tables" / "notes.csv": b"a,b\n",
    }
    for path, data in mine.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    write_report(batch)
    write_report(batch)
    assert all(path.read_bytes() == data for path, data in mine.items())
    assert (batch / "report.md").is_file() and (batch / "figures" / "convergence.png").is_file()


@pytest.mark.slow
def test_the_report_leaves_no_temporary_file_and_lists_its_own_files(batch: Path) -> None:
    write_report(batch)
    assert list((batch / ".sbw-batch" / "tmp").iterdir()) == []
    listed = json.loads((batch / ".sbw-batch" / "report.json").read_text())["files"]
    assert {"report.md", "report.html", "figures/convergence.png"} <= set(listed)
    assert not [p for p in batch.rglob("*.tmp*") if ".sbw-batch" not in p.parts]


@pytest.mark.slow
def test_a_stale_history_figure_of_an_earlier_report_is_deleted_but_an_edited_one_kept(
    batch: Path,
) -> None:
    write_report(batch)
    listing = batch / ".sbw-batch" / "report.json"
    data = json.loads(listing.read_text())
    stale, edited = batch / "figures" / "history_gone.png", batch / "figures" / "history_kept.png"
    stale.write_bytes(b"old figure")
    edited.write_bytes(b"old figure")
    digest = hashlib.sha256(b"the figure as the report wrote it").hexdigest()
    data["files"]["figures/history_gone.png"] = hashlib.sha256(b"old figure").hexdigest()
    data["files"]["figures/history_kept.png"] = digest  # the user changed it since
    listing.write_text(json.dumps(data))
    write_report(batch)
    assert not stale.exists()
    assert edited.read_bytes() == b"old figure"


@pytest.mark.parametrize("name", ["report.md", "figures/convergence.png", "tables/by_surface.csv"])
def test_a_users_file_at_a_report_path_is_refused_naming_it_and_nothing_is_written(
    batch: Path, name: str
) -> None:
    target = batch / name
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(b"the user's own")
    before = _files(batch)
    with pytest.raises(ConfigFileError, match=name.split("/")[-1]):
        write_report(batch)
    after = {p: d for p, d in _files(batch).items() if ".sbw-batch" not in p.parts}
    assert after == {p: d for p, d in before.items() if ".sbw-batch" not in p.parts}


@pytest.mark.slow
def test_a_report_file_edited_by_the_user_is_not_replaced(batch: Path) -> None:
    write_report(batch)
    md = batch / "report.md"
    md.write_text(md.read_text() + "\nmy notes\n")
    with pytest.raises(ConfigFileError, match="changed since the report wrote it"):
        write_report(batch)
    assert md.read_text().endswith("my notes\n")


def test_a_symlinked_state_folder_is_refused_and_its_target_untouched(
    batch: Path, tmp_path: Path
) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("keep")
    (batch / ".sbw-batch").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(ConfigFileError, match="symbolic link"):
        write_report(batch)
    assert sorted(p.name for p in elsewhere.iterdir()) == ["keep.txt"]
    assert not (batch / "report.md").exists()


def test_a_cli_report_over_a_users_file_is_one_line_and_exit_2(batch: Path, capsys) -> None:
    from sbw_eval.cli import main

    (batch / "report.html").write_text("<p>mine</p>")
    assert main(["report", str(batch)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "report.html" in err[0]
    assert (batch / "report.html").read_text() == "<p>mine</p>"
