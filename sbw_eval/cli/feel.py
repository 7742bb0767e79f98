"""``compare-feel``: feel controllers on a rough road, tuned to an equal low-frequency feel."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from sbw_eval.cli.common import add_json, console, listing, print_json, table

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers

FEEL_COLUMNS = [
    "controller", "torque_gradient_nm_per_deg", "hysteresis_nm", "hf_torque_rms_nm", "gain",
]  # fmt: skip
"""The columns ``compare-feel`` prints."""


def register(sub: Subparsers) -> None:
    """Add ``compare-feel``."""
    from sbw_eval.studies.compare_feel import COMPARED

    p = sub.add_parser(
        "compare-feel", help="proposed vs baselines on a rough road, equal low-frequency feel"
    )
    p.add_argument(
        "--scenario", default="gravel",
        help=f"road: {listing('feel-road')} (gravel with a curb strike)",
    )  # fmt: skip
    p.add_argument("--speed-kph", type=float, default=40.0, help="speed [km/h], 20 … 150")
    p.add_argument(
        "--controllers",
        default=",".join(COMPARED),
        help=f"comma-separated controllers: {listing('controller')}",
    )
    p.add_argument("--actuator", default="direct", help=listing("actuator"))
    add_json(p)
    p.set_defaults(func=_cmd_compare_feel)


def _cmd_compare_feel(args: argparse.Namespace) -> int:
    from sbw_eval.studies.compare_feel import run_compare_feel

    names = tuple(n.strip() for n in args.controllers.split(",") if n.strip())
    result = run_compare_feel(
        args.scenario, args.speed_kph, controllers=names, actuator=args.actuator
    )
    if args.json:
        print_json(result)
    else:
        rows = [{"controller": k, **v} for k, v in result.items()]
        title = f"Feel on the {args.scenario} road at {args.speed_kph:g} km/h, equal gradient"
        console().print(table(title, rows, FEEL_COLUMNS))
    return 0
