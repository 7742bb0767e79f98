"""MkDocs hook: the results pages are generated from the demo folder at build time.

``DEMO_OUT`` (default ``demo_out`` beside ``mkdocs.yml``) names the folder
``make demo`` wrote; :func:`results_pages.results_pages` turns it into pages.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

HERE = Path(__file__).resolve().parent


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
    return files
