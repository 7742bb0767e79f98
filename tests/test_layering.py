"""The layering of the packages, checked statically on every import statement.

Every ``import``/``from … import`` in the project's packages is read from the
source (module level and inside functions alike, and ``importlib.import_module``
with a literal name), so a lazy import cannot hide a dependency.  The rules:

* ``sbw_eval.stack`` (the SBW physics and the compiled loop) depends on nothing
  above it: no metrics, histories, studies, batch, CLI, envs, drivers,
  scenarios or reports;
* ``sbw_eval.metrics`` scores arrays and histories: no studies, batch, CLI,
  envs, drivers, scenarios or reports;
* ``envs`` are the Gymnasium environments: no drivers, reports, scenarios,
  studies, batch, CLI or metrics (the drive and bench helpers live in
  :mod:`sbw_eval.studies`);
* ``drivers`` act on observations: no reports, scenarios, batch, studies or CLI;
* ``scenarios`` (catalogue, schema, sweeps and the scenario → env adapters):
  no reports, batch, studies or CLI;
* ``reports`` read a batch folder's tables only: they import nothing but
  ``reports`` itself, the folder names of :mod:`sbw_eval.batch.layout`,
  the table schemas of :mod:`sbw_eval.tables`, :mod:`sbw_eval.errors` and
  :mod:`sbw_eval.validation`;
* within ``sbw_eval.stack`` no module imports, through any chain, a module
  that imports it (no import circle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("sbw_eval", "envs", "drivers", "scenarios", "reports")

ABOVE_STACK = (
    "sbw_eval.metrics", "sbw_eval.history", "sbw_eval.studies", "sbw_eval.batch", "sbw_eval.cli",
    "envs", "drivers", "scenarios", "reports",
)  # fmt: skip
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "sbw_eval.stack": ABOVE_STACK,
    "sbw_eval.metrics": (
        "sbw_eval.studies", "sbw_eval.batch", "sbw_eval.cli", "envs", "drivers", "scenarios",
        "reports",
    ),
    "envs": (
        "drivers", "reports", "scenarios", "sbw_eval.studies", "sbw_eval.batch", "sbw_eval.cli",
        "sbw_eval.metrics",
    ),
    "drivers": ("reports", "scenarios", "sbw_eval.batch", "sbw_eval.studies", "sbw_eval.cli"),
    "scenarios": ("reports", "sbw_eval.batch", "sbw_eval.studies", "sbw_eval.cli"),
}
REPORTS_MAY_IMPORT = (
    "reports", "sbw_eval.batch.layout", "sbw_eval.errors", "sbw_eval.tables", "sbw_eval.validation",
)  # fmt: skip


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def project_imports(root: Path, package: str) -> list[tuple[str, int, tuple[str, ...]]]:
    """``(file, line, modules it may import)`` of every project import in ``root/package``."""
    found = []
    for path in sorted((root / package).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = str(path.relative_to(root))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                # ``from pkg import sub`` may import the submodule ``pkg.sub``
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "import_module"
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                names = [node.args[0].value]
            mine = tuple(n for n in names if n.split(".")[0] in PROJECT)
            if mine:
                found.append((rel, node.lineno, mine))
    return found


def _breaks(layer: str, name: str) -> str | None:
    if layer == "reports":
        if name in ("sbw_eval", "sbw_eval.batch"):  # the package of an allowed module
            return None
        if any(_within(name, ok) for ok in REPORTS_MAY_IMPORT):
            return None
        return f"reports import {name} (reports read tables only)"
    for ban in FORBIDDEN[layer]:
        if _within(name, ban):
            return f"{layer} imports {name} (no {ban} there)"
    return None


def violations(root: Path) -> list[str]:
    """Every import statement of ``root``'s packages that breaks the layering rules."""
    out = []
    for layer in (*FORBIDDEN, "reports"):
        for rel, line, names in project_imports(root, layer.replace(".", "/")):
            why = next((w for n in names if (w := _breaks(layer, n)) is not None), None)
            if why is not None:
                out.append(f"{rel}:{line}: {why}")
    return out


def test_the_packages_keep_their_layering() -> None:
    assert violations(ROOT) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    return tmp_path


@pytest.mark.parametrize(
    ("rel", "source", "expect"),
    [
        ("envs/x.py", "def f():\n    from drivers.base import to_action\n", "envs imports drivers"),
        ("envs/x.py", "import reports.figures\n", "envs imports reports"),
        ("sbw_eval/metrics/x.py", "from sbw_eval.studies.motion import m\n", "no sbw_eval.studies"),
        ("sbw_eval/stack/x.py", "from sbw_eval import metrics\n", "no sbw_eval.metrics"),
        ("reports/x.py", "from sbw_eval.stack.passivity import analyze\n", "reports import"),
        ("reports/x.py", "import importlib\nimportlib.import_module('envs.road_env')\n", "envs"),
    ],
)
def test_the_check_finds_each_kind_of_violation(
    tmp_path: Path, rel: str, source: str, expect: str
) -> None:
    root = _tree(tmp_path, {rel: source})
    found = violations(root)
    assert len(found) == 1 and expect in found[0], found


def test_allowed_imports_pass_the_check(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "reports/x.py": "from sbw_eval.batch.layout import manifest_path\n"
            "from sbw_eval.errors import ConfigFileError\nfrom reports.figures import f\n",
            "envs/x.py": "from sbw_eval.stack.simulate import SbwConfig\n",
            "sbw_eval/metrics/x.py": "from sbw_eval.stack import kernel\n",
        },
    )
    assert violations(root) == []


def _module_name(rel: str) -> str:
    parts = Path(rel).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module → the project modules it imports, within ``root/package``.

    A package's own ``__init__``, run by importing one of its submodules, is not an arrow.
    """
    modules = {_module_name(str(p.relative_to(root))) for p in (root / package).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for rel, _line, names in project_imports(root, package):
        src = _module_name(rel)
        graph[src] |= {n for n in names if n in modules and n != src}
    return graph


def import_circle(graph: dict[str, set[str]]) -> list[str]:
    """One circle of ``graph`` as ``[a, b, …, a]``, or ``[]`` if it has none."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return []

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return []


def test_the_stack_imports_in_one_direction() -> None:
    # the controllers, the configuration, the kernel and the simulation: no circle
    assert import_circle(import_graph(ROOT, "sbw_eval/stack")) == []


def test_the_circle_check_finds_a_circle(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "sbw_eval/stack/__init__.py": "",
            "sbw_eval/stack/a.py": "from sbw_eval.stack.b import x\n",
            "sbw_eval/stack/b.py": "def f():\n    from sbw_eval.stack import a\n",
            "sbw_eval/stack/c.py": "from sbw_eval.stack import a\n",
        },
    )
    graph = import_graph(root, "sbw_eval/stack")
    assert import_circle(graph) == ["sbw_eval.stack.a", "sbw_eval.stack.b", "sbw_eval.stack.a"]
    graph["sbw_eval.stack.b"].clear()
    assert import_circle(graph) == []
