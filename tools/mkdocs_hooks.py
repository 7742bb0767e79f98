"""MkDocs hook: pages generated at build time.

The results pages come from the demo folder: ``DEMO_OUT`` (default
``demo_out`` beside ``mkdocs.yml``) names the folder ``make demo`` wrote;
:func:`results_pages.results_pages` turns it into pages.  The table-column
reference (:data:`TABLE_COLUMNS_PAGE`) is generated from the declarations of
:mod:`sbw_eval.tables`, so that it cannot drift from what the batch writes.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

HERE = Path(__file__).resolve().parent
TABLE_COLUMNS_PAGE = "reference/table-columns.md"


def on_files(files: Files, config: Any) -> Files:
    """Add the generated results pages to the site's files."""
    sys.path.insert(0, str(HERE))
    try:
        from results_pages import results_pages
    finally:
        sys.path.remove(str(HERE))
    demo = Path(os.environ.get("DEMO_OUT", HERE.parent / "demo_out"))
    for path, text in results_pages(demo).items():
        files.append(File.generated(config, path, content=text))
    files.append(File.generated(config, TABLE_COLUMNS_PAGE, content=table_columns_page()))
    return files


def table_columns_page() -> str:
    """The Markdown of :data:`TABLE_COLUMNS_PAGE`.

    Every table of :data:`sbw_eval.tables.TABLES`, then the 1 kHz kernel
    outputs they are made from (:data:`sbw_eval.history.SAMPLES`, the
    kernel's layout).
    """
    sys.path.insert(0, str(HERE.parent))
    try:
        from sbw_eval.history import SAMPLES
        from sbw_eval.tables import TABLES, reference_markdown
    finally:
        sys.path.remove(str(HERE.parent))
    return reference_markdown((*TABLES, SAMPLES))
