"""The documentation: README size, the site's pages, the tutorials' commands, the results pages.

The tutorials' command blocks marked ``<!-- tested -->`` are run as written,
in a scratch folder that sees the project's ``scenarios`` and ``examples``
(and ``sbw-eval`` on the path), so a tutorial cannot rot.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sbw_eval.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.md"))
MARK = re.compile(r"<!-- tested -->\s*\n```sh\n(.*?)\n```", re.S)


def marked_blocks(page: Path) -> list[str]:
    """The ``sh`` blocks of ``page`` marked ``<!-- tested -->``, in order."""
    return MARK.findall(page.read_text(encoding="utf-8"))


def test_readme_is_short_and_links_resolve() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target


def test_every_command_is_in_the_cli_reference() -> None:
    text = (DOCS / "reference" / "cli.md").read_text(encoding="utf-8")
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:  # type: ignore[union-attr]
        assert f"sbw-eval {name}" in text, name


def test_every_tutorial_has_tested_commands() -> None:
    assert {p.stem for p in TUTORIALS} == {"own-controller", "learned-driver", "sumo-network"}
    for page in TUTORIALS:
        assert marked_blocks(page), page.name


@pytest.mark.slow
@pytest.mark.parametrize("page", TUTORIALS, ids=[p.stem for p in TUTORIALS])
def test_tutorial_commands_run(page: Path, tmp_path: Path) -> None:
    for name in ("scenarios", "examples", "drivers"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
    }
    for block in marked_blocks(page):
        done = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env,
            capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        tail = done.stdout[-2000:] + done.stderr[-3000:]
        assert done.returncode == 0, f"{page.name}:\n{block}\n{tail}"


@pytest.mark.slow
def test_results_pages_are_generated_from_a_demo_folder(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from results_pages import results_pages
    finally:
        sys.path.remove(str(ROOT / "tools"))
    from reports.report import identifiable_mask, load_batch, write_report
    from tests.reports.test_report import build_batch_dir

    demo = tmp_path / "demo_out"
    build_batch_dir(demo / "batch")
    write_report(demo / "batch")
    rows = [{"case": "7.1", "verdict": "passive", "margin_5_33a": 0.0103}]
    (demo / "thesis_cases.json").write_text(json.dumps(rows), encoding="utf-8")
    pages = results_pages(demo)
    page = pages["results/demo.md"]
    batch = load_batch(demo / "batch")
    n_ident = int(identifiable_mask(batch.segments).sum())
    assert f"{len(batch.episodes)} runs" in page and f"{n_ident} identifiable" in page
    assert "## Scorecard" in page and "| 7.1 | passive | 0.0103 |" in page
    missing = results_pages(tmp_path / "nowhere")["results/demo.md"]
    assert "make demo" in missing and "## Scorecard" not in missing
