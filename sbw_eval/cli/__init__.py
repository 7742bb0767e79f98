"""The ``sbw-eval`` command line: a thin layer over the studies and the stack.

Every sub-command validates its arguments before doing any work; on bad input
it prints ``error: <field>: <what is allowed>`` to stderr, exits with status 2
and writes no file.  ``--json`` prints a stable machine-readable object
(docs/reference/json.md) instead of tables.

The package: :mod:`~sbw_eval.cli.app` (the parser from its command modules,
and :func:`main`), :mod:`~sbw_eval.cli.common` (console, JSON, tables, the
registries the help texts list), and one module per command or small family
of commands, each registering its own arguments beside its handler.
"""

from __future__ import annotations

from sbw_eval.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
