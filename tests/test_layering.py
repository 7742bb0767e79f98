"""The layering of the packages, checked statically on every import statement.

Every ``import``/``from … import`` in the project's packages is read from the
source (module level and inside functions alike, and ``importlib.import_module``
with a literal name), so a lazy import cannot hide a dependency.  Each import
is an arrow between two *units*: a sub-package or top-level module of
``sbw_eval`` (``sbw_eval.stack``, ``sbw_eval.errors``, …) or one of the other
packages (``envs``, ``drivers``, ``scenarios``, ``reports``).  :data:`ALLOWED`
lists every arrow the layering permits; any other fails, and so does a unit
it does not list.  Read bottom up:

* ``sbw_eval.errors`` (nothing), ``validation``, ``surfaces``, ``spool`` and
  ``tables`` (the table schemas; the errors only): the shared leaves;
* ``sbw_eval.stack`` (the SBW physics and the compiled loop): the errors and
  the validation only;
* ``sbw_eval.history`` (the episode time history) and ``sbw_eval.metrics``
  (scores arrays and histories, and the passivity tables a batch stores): the
  stack and the leaves;
* ``envs`` (the Gymnasium environments): the stack and the leaves; ``drivers``
  act on observations: the envs too; ``scenarios`` (catalogue, schema, sweeps,
  the scenario → env adapters): the drivers too;
* ``sbw_eval.batch`` (the engine): everything above but studies, CLI and reports;
* ``reports`` read a batch folder's tables only: they import nothing but
  ``reports`` itself and the modules of :data:`REPORTS_MAY_IMPORT`;
* ``sbw_eval.studies``: the batch and everything below it; ``sbw_eval.cli``:
  everything;
* within ``sbw_eval.stack`` and within ``sbw_eval.batch`` no module imports,
  through any chain, a module that imports it (no import circle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("sbw_eval", "envs", "drivers", "scenarios", "reports")

_LEAVES = (
    "sbw_eval.errors", "sbw_eval.validation", "sbw_eval.surfaces", "sbw_eval.spool",
    "sbw_eval.tables",
)  # fmt: skip
_PHYSICS = (*_LEAVES, "sbw_eval.stack")
_SCORES = (*_PHYSICS, "sbw_eval.history", "sbw_eval.metrics")
_WORLD = (*_PHYSICS, "envs", "drivers", "scenarios")
ALLOWED: dict[str, frozenset[str]] = {
    unit: frozenset(targets)
    for unit, targets in {
        "sbw_eval": ("sbw_eval.errors",),  # the package's __init__
        "sbw_eval.errors": (),
        "sbw_eval.validation": ("sbw_eval.errors",),
        "sbw_eval.surfaces": ("sbw_eval.errors",),
        "sbw_eval.spool": ("sbw_eval.errors",),
        "sbw_eval.tables": ("sbw_eval.errors",),
        "sbw_eval.stack": ("sbw_eval.errors", "sbw_eval.validation"),
        "sbw_eval.history": (*_PHYSICS,),
        "sbw_eval.metrics": (*_PHYSICS, "sbw_eval.history"),
        "envs": (*_PHYSICS,),
        "drivers": (*_PHYSICS, "envs"),
        "scenarios": (*_PHYSICS, "envs", "drivers"),
        "sbw_eval.batch": (*_SCORES, *_WORLD),
        "reports": ("sbw_eval.batch", "sbw_eval.errors", "sbw_eval.tables", "sbw_eval.validation"),
        "sbw_eval.studies": (*_SCORES, *_WORLD, "sbw_eval.batch"),
        "sbw_eval.cli": (*_SCORES, *_WORLD, "sbw_eval.batch", "sbw_eval.studies", "reports"),
    }.items()
}  # fmt: skip
"""Unit → the units it may import (its own modules always)."""

REPORTS_MAY_IMPORT = (
    "reports", "sbw_eval.batch.layout", "sbw_eval.batch.files", "sbw_eval.errors",
    "sbw_eval.tables", "sbw_eval.validation",
)  # fmt: skip
"""The only modules :mod:`reports` imports: the folder names, the atomic writes, the table
schemas, the errors and the validation."""


def unit_of(module: str) -> str:
    """The unit of a project module: ``sbw_eval.<sub>`` for ``sbw_eval``, else its package."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "sbw_eval" else parts[0]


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


def _breaks(src: str, name: str) -> str | None:
    """Why ``src`` importing ``name`` breaks the layering (``None``: it does not)."""
    here, there = unit_of(src), unit_of(name)
    if here not in ALLOWED:
        return f"{src} is in no unit of the layering (add {here} to ALLOWED)"
    if here == "reports":
        if name in ("sbw_eval", "sbw_eval.batch"):  # the package of an allowed module
            return None
        if not any(_within(name, ok) for ok in REPORTS_MAY_IMPORT):
            return f"reports import {name} (reports read tables only)"
    if name == "sbw_eval" or there == here or there in ALLOWED[here]:  # (the package: its init)
        return None
    return f"{here} imports {name} (no arrow {here} → {there})"


def violations(root: Path) -> list[str]:
    """Every import statement of ``root``'s packages that breaks the layering rules."""
    out = []
    for package in PROJECT:
        for rel, line, names in project_imports(root, package):
            src = _module_name(rel)
            why = next((w for n in names if (w := _breaks(src, n)) is not None), None)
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
        ("sbw_eval/metrics/x.py", "from sbw_eval.studies.motion import m\n", "→ sbw_eval.studies"),
        ("sbw_eval/stack/x.py", "from sbw_eval import metrics\n", "→ sbw_eval.metrics"),
        ("sbw_eval/batch/x.py", "from sbw_eval.studies import gamma_map\n", "no arrow"),
        ("sbw_eval/newpkg/x.py", "from sbw_eval.errors import SbwError\n", "add sbw_eval.newpkg"),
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
            "sbw_eval/batch/x.py": "from sbw_eval.metrics.passivity_gamma import f\n",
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


@pytest.mark.parametrize("package", ["sbw_eval/stack", "sbw_eval/batch"])
def test_a_package_imports_in_one_direction(package: str) -> None:
    # the stack: controllers, configuration, kernel, simulation; the batch: the engine's parts
    assert import_circle(import_graph(ROOT, package)) == []


def test_the_allowed_arrows_have_no_circle() -> None:
    assert import_circle({u: set(t) for u, t in ALLOWED.items()}) == []
    assert all(t in ALLOWED for targets in ALLOWED.values() for t in targets)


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
