"""``report`` and ``compare``: a batch folder's report, two batch folders paired."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from sbw_eval.cli.common import add_json, console, json_stream, print_json

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers


def register(sub: Subparsers) -> None:
    """Add ``report`` and ``compare``."""
    _register_report(sub)
    _register_compare(sub)


# --------------------------------------------------------------------------- report
def _register_report(sub: Subparsers) -> None:
    p = sub.add_parser("report", help="write report.md and report.html for a batch folder")
    p.add_argument("dir", help="batch output folder")
    p.add_argument(
        "--reference",
        help="controller (declared name) the scorecard pairs the others against "
        "(default: proposed where the batch ran it, else the first by name)",
    )
    add_json(p)
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from reports.report import write_report

    md, html = write_report(args.dir, reference=args.reference)
    if args.json:
        print_json({"report_md": str(md), "report_html": str(html)})
    else:
        console().print(f"wrote {md} and {html}")
    return 0


# --------------------------------------------------------------------------- compare
def _register_compare(sub: Subparsers) -> None:
    p = sub.add_parser(
        "compare", help="two batch folders paired run by run: differences, or a tolerance check"
    )
    p.add_argument("a", help="batch folder A (the baseline)")
    p.add_argument("b", help="batch folder B (differences are B − A)")
    p.add_argument("--out", help="folder for compare.md and compare.html (default: B)")
    p.add_argument(
        "--tolerance",
        type=float,
        help="relative tolerance: exit 0 if every shared value agrees within it, 1 otherwise",
    )
    p.add_argument(
        "--reference", help="a controller of both: each other's change against it as well"
    )
    add_json(p)
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    from reports.compare import compare_batches, comparison_json, write_comparison

    result = compare_batches(args.a, args.b, tolerance=args.tolerance, reference=args.reference)
    md, html = write_comparison(result, args.out if args.out is not None else args.b)
    if args.json:
        out = json_stream()
        out.write(comparison_json(result) + "\n")
        out.flush()
    else:
        console().print(
            f"{result.matched_runs} runs paired; {len(result.only_in_a)} only in A, "
            f"{len(result.only_in_b)} only in B; wrote {md} and {html}"
        )
    if result.within_tolerance is False:
        shown = "; ".join(result.differences[:3])
        print(
            f"differ: {result.n_differences} shared values outside a relative "
            f"{args.tolerance:g}, first: {shown}",
            file=sys.stderr,
        )
        return 1
    return 0
