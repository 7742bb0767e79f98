"""What every command of ``sbw-eval`` shares: the console, JSON output, tables, registries.

A command module registers its parser with :func:`add_json` and the help
listings of :func:`listing`; it prints through :func:`console`,
:func:`table` and :func:`print_json`.  Output files are checked with
:func:`sbw_eval.validation.output_file` before any work is done.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from rich.console import Console
from rich.table import Table

from sbw_eval.errors import ParameterError

if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]
    """What ``ArgumentParser.add_subparsers`` returns: each command module adds its parsers."""

Handler = Callable[[argparse.Namespace], int]
"""A command's handler: the parsed arguments in, the exit status out."""


def console() -> Console:
    """A console at least 200 columns wide, so the tables never fold."""
    out = Console()
    if out.width < 200:
        out = Console(width=200)
    return out


JSON_OUT: list[IO[str]] = []
"""The real standard output while a ``--json`` command runs with stdout sent to stderr."""


def json_stream() -> IO[str]:
    """Where a ``--json`` command writes its object: the real stdout (see :data:`JSON_OUT`)."""
    return JSON_OUT[-1] if JSON_OUT else sys.stdout


def print_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON (NaN refused) on the real standard output."""
    out = json_stream()
    out.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    out.flush()


def fmt(value: Any) -> str:
    """A table cell: floats with four significant digits, everything else as ``str``."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float | np.floating):
        return f"{value:.4g}"
    return str(value)


def table(title: str, rows: list[dict[str, Any]], columns: Sequence[str]) -> Table:
    """A rich table of ``rows`` showing ``columns``, right-justified."""
    t = Table(title=title)
    for c in columns:
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(*(fmt(r[c]) for c in columns))
    return t


def finite_result(what: str, values: dict[str, Any]) -> None:
    """Raise when a computed figure is not finite (the inputs are beyond the model's range)."""
    for key, v in values.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ParameterError(
                what, f"these inputs give {key} = {v}: outside the range the analysis can "
                "represent; use physically sized values",
            )  # fmt: skip


def add_json(parser: argparse.ArgumentParser, what: str = "object") -> None:
    """The ``--json`` flag: print a JSON ``what`` (object or list) instead of tables."""
    parser.add_argument("--json", action="store_true", help=f"print a JSON {what}")


# --------------------------------------------------------------------------- registries
def _controllers() -> tuple[str, ...]:
    from sbw_eval.stack.controllers.builtin import BUILT_INS

    return tuple(BUILT_INS)


def _surfaces() -> tuple[str, ...]:
    from sbw_eval.surfaces import SURFACES

    return tuple(SURFACES)


def _actuators() -> tuple[str, ...]:
    from sbw_eval.stack.actuators import ACTUATORS

    return tuple(ACTUATORS)


def _drivers() -> tuple[str, ...]:
    from drivers.catalogue import NAMES

    return tuple(NAMES)


def _envs() -> tuple[str, ...]:
    from sbw_eval.studies.drive import ENV_IDS

    return tuple(ENV_IDS)


def _engines() -> tuple[str, ...]:
    from sbw_eval.batch.engine import ENGINES

    return tuple(ENGINES)


def _excitations() -> tuple[str, ...]:
    from sbw_eval.studies.thesis_cases import EXCITATIONS

    return tuple(EXCITATIONS)


def _feel_roads() -> tuple[str, ...]:
    from sbw_eval.studies.compare_feel import SCENARIOS

    return tuple(SCENARIOS)


def _algorithms() -> tuple[str, ...]:
    from drivers.train_args import ALGORITHMS

    return tuple(ALGORITHMS)


REGISTRIES: dict[str, Callable[[], tuple[str, ...]]] = {
    "controller": _controllers,
    "surface": _surfaces,
    "actuator": _actuators,
    "driver": _drivers,
    "env": _envs,
    "engine": _engines,
    "excitation": _excitations,
    "feel-road": _feel_roads,
    "algorithm": _algorithms,
}
"""Every name list a command takes, read from the registry that defines it (imported lazily)."""

OPEN_FORMS = {"controller": "a plug-in package.module:Name", "driver": "policy:DIR"}
"""What a kind takes besides its registry's names."""


def names(kind: str) -> tuple[str, ...]:
    """The names the registry of ``kind`` holds, in its order."""
    return REGISTRIES[kind]()


def listing(kind: str) -> str:
    """The names of ``kind`` for a help text, comma-separated (never typed by hand)."""
    listed = ", ".join(names(kind))
    return f"{listed} or {OPEN_FORMS[kind]}" if kind in OPEN_FORMS else listed
