"""The parser of ``sbw-eval``, built from its command modules, and the entry point.

:data:`COMMAND_MODULES` lists the modules in ``--help`` order; each has a
``register(sub)`` that adds its command(s) with their arguments and handler
(``set_defaults(func=...)``).  :func:`main` maps the project's errors and
signals to exit statuses, the same for every command.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

from sbw_eval.cli import (
    batch_runs,
    bench,
    demo,
    driving,
    estimate,
    feel,
    fit,
    passivity,
    reporting,
    vehicle_tests,
)
from sbw_eval.cli.common import JSON_OUT, Handler
from sbw_eval.errors import Interrupted, SbwError

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers


class CommandModule(Protocol):
    """A command module: ``register`` adds its command(s), arguments and handler."""

    def register(self, sub: Subparsers) -> None:
        """Add this module's parser(s) to ``sub``, each with ``set_defaults(func=handler)``."""


COMMAND_MODULES: tuple[CommandModule, ...] = (
    passivity,  # passivity, gamma-map, thesis-cases
    vehicle_tests,  # return-test, flip-test
    fit,  # fit
    estimate,  # estimate
    feel,  # compare-feel
    driving,  # drive, train, bundle
    batch_runs,  # run, batch, reliability
    reporting,  # report, compare
    bench,  # bench
    demo,  # demo
)
"""Every command module, in ``--help`` order (a new command: a module here)."""

DESCRIPTION = "The ``sbw-eval`` command line: a thin layer over the studies and the stack."
"""The parser's description."""


def build_parser() -> argparse.ArgumentParser:
    """The ``sbw-eval`` argument parser."""
    parser = argparse.ArgumentParser(prog="sbw-eval", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM received by a command (handled like Ctrl-C, with its own exit status)."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sbw-eval`` console script.

    Bad input prints ``error: <field or file>: <what is allowed>`` and returns
    2; SIGINT (Ctrl-C) and SIGTERM print one line and return 130 and 143 (a
    batch says how many runs are done and that rerunning resumes it).
    """
    args = build_parser().parse_args(argv)
    handler: Handler = args.func
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main else None
    try:
        if not getattr(args, "json", False):
            return handler(args)
        # --json: whatever else prints (a plug-in controller) goes to stderr, the JSON to stdout
        from sbw_eval.stack.controllers.plugin import stdout_to_stderr

        with stdout_to_stderr() as real_stdout:
            JSON_OUT.append(real_stdout)
            try:
                return handler(args)
            finally:
                JSON_OUT.pop()
    except Interrupted as exc:
        print(f"interrupted: {exc.message}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt as exc:
        name, code = ("SIGTERM", 143) if isinstance(exc, _Terminated) else ("SIGINT", 130)
        print(f"interrupted: {name}: {args.command} stopped before it finished", file=sys.stderr)
        return code
    except SbwError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the system refused a file the checks could not foresee
        where = exc.filename if exc.filename is not None else args.command
        print(f"error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
