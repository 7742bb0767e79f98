"""The documentation's results pages, generated from a ``make demo`` folder (never typed).

``results_pages(DEMO_OUT)`` reads what ``sbw-eval demo`` wrote — the studies'
JSON files and the batch folder with its report — and returns the Markdown of
``results/demo.md``: the batch's counts, its scorecard (the report's own
section), the per-surface estimator of the reference controller and the
studies' tables.  The MkDocs hook (``tools/mkdocs_hooks.py``) adds the page
to the site when it is built; ``python tools/results_pages.py DEMO_OUT``
prints it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

STUDIES = (
    ("thesis_cases.json", "Passivity cases of 7.1 (hands-off from 0.66 rad)"),
    ("estimate.json", "Road estimate: 0.3 Hz weave sized for 0.3 g on dry"),
    ("compare_feel.json", "Feel on gravel with a curb strike, equal gradient"),
    ("controllers.json", "Every controller: return test, flip test, hysteresis"),
)
"""The studies' files of a demo folder and their titles."""


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, dict)):
        return json.dumps(v)[:60]
    return str(v).replace("|", "\\|")


def _table(rows: list[dict[str, Any]]) -> str:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(_cell(r.get(c, "—")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def _tables(obj: Any) -> list[tuple[str, list[dict[str, Any]]]]:
    """The tables of a study's JSON: a list of rows, a dict of rows or of lists of rows."""
    if isinstance(obj, list) and all(isinstance(r, dict) for r in obj):
        return [("", obj)]
    if isinstance(obj, dict):
        if all(isinstance(v, dict) for v in obj.values()):
            return [("", [{"name": k, **v} for k, v in obj.items()])]
        out = []
        for k, v in obj.items():
            if isinstance(v, list) and v and all(isinstance(r, dict) for r in v):
                out.append((k, v))
        return out
    return []


def _section(report_md: str, title: str) -> str:
    """The ``## title`` section of a report, figures left out."""
    lines = report_md.splitlines()
    try:
        start = lines.index(f"## {title}")
    except ValueError:
        return ""
    body = []
    for line in lines[start + 1 :]:
        if line.startswith("## "):
            break
        if line.startswith("![") or (line.startswith("*") and line.endswith("*")):
            continue
        body.append(line)
    return "\n".join(body).strip()


def results_pages(demo_dir: str | Path) -> dict[str, str]:
    """``{"results/demo.md": markdown}`` from the demo folder ``demo_dir``."""
    demo = Path(demo_dir)
    head = "# Results of `make demo`\n\n"
    if not demo.is_dir():
        return {
            "results/demo.md": head + f"No demo folder at `{demo}` when the site was built: run "
            "`make demo` (it writes `demo_out/`), then `make docs`; set `DEMO_OUT` for "
            "another folder.  Every number of this page is read from that folder.\n"
        }
    parts = [head + f"Generated from `{demo}` when the site was built (`tools/results_pages.py`)."]
    batch = demo / "batch"
    if (batch / "segments.parquet").is_file() or (batch / "segments.csv").is_file():
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from reports.report import identifiable_mask, load_batch

        tables = load_batch(batch)
        seg, ep = tables.segments, tables.episodes
        ok = int((ep["status"] == "ok").sum())
        ends = ep["end_reason"].value_counts().sort_index()
        parts.append(
            "## The default sweep\n\n"
            f"{len(ep)} runs ({ok} ok, {len(ep) - ok} failed), {len(seg)} segments, "
            f"{int(identifiable_mask(seg).sum())} identifiable for the estimator.  Runs ended "
            + ", ".join(f"{int(n)} × `{k}`" for k, n in ends.items())
            + ".  The whole report: `batch/report.html`."
        )
        report = batch / "report.md"
        if report.is_file():
            card = _section(report.read_text(encoding="utf-8"), "Scorecard")
            if card:
                parts.append("## Scorecard\n\n" + card)
    for name, title in STUDIES:
        path = demo / name
        if not path.is_file():
            continue
        found = _tables(json.loads(path.read_text(encoding="utf-8")))
        if not found:
            continue
        text = [f"## {title}\n\nFrom `{name}`."]
        for sub, rows in found:
            text.append((f"### {sub}\n\n" if sub else "") + _table(rows))
        parts.append("\n\n".join(text))
    return {"results/demo.md": "\n\n".join(parts) + "\n"}


if __name__ == "__main__":
    for text in results_pages(sys.argv[1] if len(sys.argv) > 1 else "demo_out").values():
        sys.stdout.write(text)
