"""No function of the packages over 120 lines but the kernel's per-sample loop (issue 24).

A long function holds more than one concept; the limit keeps each readable
on its own.  The one exception is the 1 kHz loop, whose body numba compiles
as one function (``docs/design/layout.md``).  Lines are counted from the
``def`` to the function's last line, docstring and comments included, for
every function and method, nested ones too.
"""

import ast
from pathlib import Path

import pytest

from tests.support import REPO_ROOT

PACKAGES = ("sbw_eval", "envs", "drivers", "scenarios", "reports")
"""The project's packages (the tests are not held to it)."""

MAX_LINES = 120
"""The longest a function may be [lines]."""

EXEMPT = {"sbw_eval/stack/kernel.py:run_scenario"}
"""The per-sample loop."""


def long_functions(root: Path, max_lines: int = MAX_LINES) -> dict[str, int]:
    """``"path:name"`` → length for every function under ``root``'s packages over ``max_lines``."""
    found: dict[str, int] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines = (node.end_lineno or node.lineno) - node.lineno + 1
                    if lines > max_lines:
                        found[f"{path.relative_to(root).as_posix()}:{node.name}"] = lines
    return found


def test_no_function_is_over_the_limit_but_the_per_sample_loop() -> None:
    found = long_functions(REPO_ROOT)
    over = {name: lines for name, lines in found.items() if name not in EXEMPT}
    assert not over, f"functions over {MAX_LINES} lines: {over}"
    assert set(found) <= EXEMPT


@pytest.mark.parametrize("extra", [0, 1])
def test_the_check_counts_from_def_to_the_last_line(tmp_path: Path, extra: int) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES - 1 + extra))
    (tmp_path / "sbw_eval").mkdir()
    (tmp_path / "sbw_eval" / "m.py").write_text(f"def f():\n{body}\n", encoding="utf-8")
    found = long_functions(tmp_path)
    assert found == ({"sbw_eval/m.py:f": MAX_LINES + 1} if extra else {})
