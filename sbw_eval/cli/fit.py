"""``fit``: the steering-model table refitted from a target file (NNLS)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

import numpy as np

from sbw_eval.cli.common import add_json, console, print_json, table
from sbw_eval.errors import ParameterError
from sbw_eval.validation import output_file

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers


def register(sub: Subparsers) -> None:
    """Add ``fit``."""
    from sbw_eval.stack.fitting import DEFAULT_RIDGE, DEFAULT_TARGETS_PATH

    p = sub.add_parser("fit", help="refit the steering-model table from a target file")
    p.add_argument("--targets", default=str(DEFAULT_TARGETS_PATH), help="target TOML file")
    p.add_argument("--table-out", default="steering_table.json", help="output table (JSON)")
    p.add_argument("--figure", default="steering_fit.png", help="output figure (PNG)")
    p.add_argument("--ridge", type=float, default=DEFAULT_RIDGE, help="ridge weight, >= 0")
    add_json(p)
    p.set_defaults(func=_cmd_fit)


def _cmd_fit(args: argparse.Namespace) -> int:
    from reports.figures import plot_fit
    from sbw_eval.stack.fitting import fit_file, fitted_vs_target, load_targets, write_table

    table_out = output_file("--table-out", args.table_out)
    figure = output_file("--figure", args.figure)
    if not np.isfinite(args.ridge) or args.ridge < 0:
        raise ParameterError("--ridge", f"must be finite and >= 0, got {args.ridge}")
    fitted = fit_file(args.targets, args.ridge)
    points = fitted_vs_target(fitted, load_targets(args.targets))
    assert table_out is not None and figure is not None
    write_table(fitted, table_out)
    plot_fit(points, figure)
    rms = fitted.meta["residual_rms_nm"]
    if args.json:
        print_json({"table": str(table_out), "figure": str(figure), "residual_rms_nm": rms})
    else:
        rows = [{"speed_kph": k, "residual_rms_nm": v} for k, v in rms.items()]
        console().print(
            table(f"NNLS fit of {args.targets}", rows, ["speed_kph", "residual_rms_nm"])
        )
        console().print(f"table → {table_out}\nfigure → {figure}")
    return 0
