"""The report in a real browser: headless Chromium (Debian's ``chromium``).

Checked at 1,400 × 900 px: the scorecard is on the first screen and the page
needs no horizontal scrolling, every image loads, clicking a per-segment
table's header sorts it, and the page logs no error.  A screenshot of the
first screen is written to the test's folder.  Skipped, with a notice, where
no Chromium is installed (``.ci/run`` installs it).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from reports.report import write_report
from tests.reports.test_report import build_batch_dir

WIDTH, HEIGHT = 1400, 900
BROWSERS = ("chromium", "chromium-browser", "google-chrome")

# Runs in the page: errors are recorded from the start, the checks once the tables are built.
PROBE_HEAD = """<script>
window.__errors = [];
window.addEventListener("error", (e) => window.__errors.push(String(e.message || e)));
window.addEventListener("unhandledrejection", (e) => window.__errors.push(String(e.reason)));
const __error = console.error;
console.error = (...a) => { window.__errors.push(a.join(" ")); __error(...a); };
</script>"""
PROBE_BODY = """<script>
function __report(result) {
  const pre = document.createElement("pre");
  pre.id = "sbw-probe";
  pre.textContent = JSON.stringify(result);
  document.body.appendChild(pre);
}
function __cells(table, col) {
  return [...table.querySelectorAll("tbody tr")].map((tr) => tr.children[col].textContent);
}
function __probe() {
  if (!document.body.hasAttribute("data-tables-ready")) { setTimeout(__probe, 50); return; }
  const card = document.querySelector("table.scorecard");
  const heading = document.getElementById("scorecard");
  const images = [...document.images];
  const table = document.getElementById("segments-0");
  const box = table.closest(".dt-container") || document;
  const click = [...box.querySelectorAll("thead th[data-dt-column]")].find(
    (th) => th.textContent.trim() === "segment_index");
  const col = Number(click.getAttribute("data-dt-column"));
  const button = click.querySelector(".dt-column-order") || click;
  const before = __cells(table, col);
  const wait = () => new Promise((ok) => setTimeout(ok, 500));  // DataTables draws after a tick
  button.click();
  wait().then(() => {
    const asc = __cells(table, col);
    button.click();
    return wait().then(() => {
      __report({
        width: window.innerWidth,
        scroll_width: document.documentElement.scrollWidth,
        heading_top: heading.getBoundingClientRect().top,
        card_right: card.getBoundingClientRect().right,
        card_top: card.getBoundingClientRect().top,
        images: images.length,
        broken: images.filter((i) => !(i.complete && i.naturalWidth > 0)).length,
        before: before, asc: asc, desc: __cells(table, col),
        errors: window.__errors,
      });
    });
  });
}
window.addEventListener("load", () => setTimeout(__probe, 0));
</script>"""


def _browser() -> str | None:
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    return None


def _run(browser: str, profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    flags = [
        "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", f"--window-size={WIDTH},{HEIGHT}", "--hide-scrollbars",
        "--virtual-time-budget=30000",
    ]  # fmt: skip
    env = {**os.environ, "HOME": str(profile)}
    return subprocess.run(
        [browser, *flags, *args], capture_output=True, text=True, timeout=180, env=env
    )


@pytest.fixture(scope="module")
def page(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("browser") / "out"
    build_batch_dir(root)
    _, html = write_report(root)
    return html


@pytest.mark.slow
def test_report_in_headless_chromium(page: Path, tmp_path: Path) -> None:
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium found (apt-get install chromium; .ci/run installs it)")
    probe = tmp_path / "probe.html"
    text = page.read_text(encoding="utf-8")
    text = text.replace("<head>", "<head>" + PROBE_HEAD, 1).replace(
        "</body>", PROBE_BODY + "</body>", 1
    )
    probe.write_text(text, encoding="utf-8")
    done = _run(browser, tmp_path / "profile-probe", "--dump-dom", probe.as_uri())
    found = re.search(r'<pre id="sbw-probe">(.*?)</pre>', done.stdout, re.S)
    assert found, f"the probe did not report: {done.stderr[-2000:]}"
    r = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert r["errors"] == []
    assert r["width"] == WIDTH and r["scroll_width"] <= WIDTH  # no horizontal scrolling
    assert r["heading_top"] < HEIGHT and r["card_top"] < HEIGHT  # the first screen
    assert r["card_right"] <= WIDTH
    assert r["images"] >= 5 and r["broken"] == 0
    asc, desc = [int(v) for v in r["asc"]], [int(v) for v in r["desc"]]
    assert asc == sorted(asc) and desc == sorted(desc, reverse=True) and asc != desc
    assert [int(v) for v in r["before"]] != asc  # it was not sorted before the click

    shot = tmp_path / "report-first-screen.png"
    done = _run(browser, tmp_path / "profile-shot", f"--screenshot={shot}", page.as_uri())
    assert shot.is_file() and shot.stat().st_size > 10_000, done.stderr[-2000:]
