"""Sortable, filterable tables in a self-contained HTML file (DataTables, offline).

The JavaScript and CSS are DataTables as the ``itables`` package ships them
(``itables/html/dt_bundle.js`` and ``.css``, MIT), embedded once per page so
the report opens without a network.  The bundle is an ES module of 620 kB
whose text cannot sit raw inside a ``<script>`` element (it holds ``<!--``
and ``<script``); it is embedded gzip-compressed and base64-encoded (235 kB),
unpacked in the browser with the standard ``DecompressionStream`` and
imported from a ``blob:`` URL, the way itables' own offline mode imports it.  Each table's rows
are a compact JSON array in a ``<script type="application/json">`` element;
one module script builds every table with ``itables``' ``ITable`` (sorting,
a search box, per-column filters under the table, horizontal scrolling inside
the page's width).
"""

from __future__ import annotations

import base64
import functools
import gzip
import html
import json
import math
from importlib import resources
from typing import Any

import pandas as pd

from sbw_eval.errors import ConfigFileError

_INIT = """
<script type="module">
async function unpack(id) {
  const packed = document.getElementById(id).textContent.trim();
  const bytes = Uint8Array.from(atob(packed), (c) => c.charCodeAt(0));
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  return await new Response(stream).text();
}
const style = document.createElement("style");
style.textContent = await unpack("sbw-dt-css");
document.head.appendChild(style);
const src = await unpack("sbw-dt-src");
const url = URL.createObjectURL(new Blob([src], {type: "text/javascript"}));
const { ITable } = await import(url);
URL.revokeObjectURL(url);
for (const table of document.querySelectorAll("table[data-sbw-table]")) {
  const data = document.getElementById(table.id + "-data").textContent;
  new ITable(table, {
    data_json: data,
    classes: ["display", "compact", "nowrap", "cell-border"],
    style: {"width": "100%", "margin": "0"},
    column_filters: "footer",
    scrollX: true,
    pageLength: 25,
    lengthMenu: [10, 25, 100, 500],
    order: [],
    columnDefs: [{targets: "_all", defaultContent: "\\u2014"}],
  });
  table.setAttribute("data-sbw-ready", "1");
}
document.body.setAttribute("data-tables-ready", "1");
</script>
"""


def _asset(name: str) -> str:
    try:
        return (resources.files("itables") / "html" / name).read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError, OSError) as exc:
        raise ConfigFileError(
            f"itables/html/{name}", f"cannot be read (install the itables package): {exc}"
        ) from exc


@functools.lru_cache(maxsize=1)
def datatables_assets() -> tuple[str, str]:
    """What the head needs (nothing) and the scripts for the end of the body.

    The bundle's CSS is packed like its JavaScript and added to the head
    when the page starts.  The gzip stream is written with a zero time stamp, so the same bundle
    always gives the same report bytes.

    Raises
    ------
    ConfigFileError
        The itables package or its bundle is missing.
    """
    js, css = _asset("dt_bundle.js"), _asset("dt_bundle.css")

    def packed(text: str) -> str:
        return base64.b64encode(gzip.compress(text.encode("utf-8"), 9, mtime=0)).decode("ascii")

    body = (
        f'<script type="application/octet-stream" id="sbw-dt-src">{packed(js)}</script>'
        f'<script type="application/octet-stream" id="sbw-dt-css">{packed(css)}</script>{_INIT}'
    )
    return "", body


def _json_value(v: Any) -> Any:
    if v is None or v is pd.NA:
        return None
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        if math.isnan(v) or math.isinf(v):
            return None
        if v.is_integer() and abs(v) < 1e9:
            return int(v)
        return float(f"{v:.4g}")
    return str(v)


def datatable_html(table_id: str, df: pd.DataFrame) -> str:
    """A table element (header only) and its rows as JSON, for :func:`datatables_assets`.

    Numbers keep 4 significant digits and stay numbers (so they sort as
    numbers); a missing value is ``null`` (shown as ``—``).
    """
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    rows = [[_json_value(v) for v in row] for row in df.astype(object).itertuples(False)]
    data = json.dumps(rows, ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    data = data.replace("</", "<\\/")
    return (
        f'<table id="{table_id}" data-sbw-table="1"><thead><tr>{head}</tr></thead>'
        f"<tfoot><tr>{head}</tr></tfoot></table>"
        f'<script type="application/json" id="{table_id}-data">{data}</script>'
    )
