"""``return-test`` and ``flip-test``: the hand-wheel released, on the model or in the vehicle."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from sbw_eval.cli.common import add_json, console, listing, print_json, table
from sbw_eval.errors import ParameterError
from sbw_eval.validation import output_file

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers


def register(sub: Subparsers) -> None:
    """Add ``return-test`` and ``flip-test``."""
    _register_return_test(sub)
    _register_flip_test(sub)


# --------------------------------------------------------------------------- return test
def _register_return_test(sub: Subparsers) -> None:
    p = sub.add_parser("return-test", help="return test of 7.2, target vs rendered")
    p.add_argument("--speed-kph", type=float, default=80.0, help="vehicle speed [km/h], >= 10")
    p.add_argument("--table", help="steering-model table (JSON from `sbw-eval fit`)")
    p.add_argument("--figure", help="write a PNG of the releases here")
    p.add_argument(
        "--controller",
        help="hands-off releases of this feel controller in the whole vehicle "
        f"({listing('controller')}) instead of target vs rendered; adds 'converged'",
    )
    p.add_argument("--actuator", help=f"with --controller: {listing('actuator')}")
    add_json(p)
    p.set_defaults(func=_cmd_return_test)


def print_return(result: Any) -> None:
    """Print a :class:`ReturnTestResult` as the target, the rendered model and their ratio."""
    d = result.to_dict()
    rows = [{"model": m, **d[m]} for m in ("target", "rendered")]
    rows.append(
        {"model": "rendered / target", "overshoot_deg": d["overshoot_ratio"],
         "remaining_angle_deg": d["remaining_angle_ratio"]}
    )  # fmt: skip
    title = f"Return test at {d['speed_kph']:g} km/h (releases 60 → 5 deg), γ = {d['gamma']:.2f}"
    console().print(table(title, rows, ["model", "overshoot_deg", "remaining_angle_deg"]))


def _cmd_return_test(args: argparse.Namespace) -> int:
    from reports.figures import plot_return_test
    from sbw_eval.stack.steering_model import load_table
    from sbw_eval.studies.return_test import run_return_test

    if args.controller is not None:
        return _vehicle_return_test(args)
    if args.actuator is not None:
        raise ParameterError("--actuator", "needs --controller (the whole-vehicle test)")
    figure = output_file("--figure", args.figure)
    steering_table = load_table(args.table) if args.table else None
    result = run_return_test(args.speed_kph, table=steering_table)
    if figure is not None:
        plot_return_test(result.histories, figure)
    if args.json:
        print_json(result.to_dict())
    else:
        print_return(result)
    return 0


def _vehicle_return_test(args: argparse.Namespace) -> int:
    from sbw_eval.studies.return_test import run_vehicle_return_test

    if args.figure is not None or args.table is not None:
        raise ParameterError("--controller", "runs the whole vehicle: no --figure or --table")
    result = run_vehicle_return_test(args.controller, args.speed_kph, actuator=args.actuator)
    if args.json:
        print_json(result.to_dict())
    else:
        rows = json.loads(result.releases.to_json(orient="records"))
        cols = ["release_deg", "overshoot_deg", "remaining_angle_deg", "final_rate_dps",
                "converged"]  # fmt: skip
        title = (
            f"Hands-off return of {args.controller} in the vehicle at {args.speed_kph:g} km/h: "
            f"converged {result.converged}"
        )
        console().print(table(title, rows, cols))
    return 0


# --------------------------------------------------------------------------- flip test
def _register_flip_test(sub: Subparsers) -> None:
    p = sub.add_parser("flip-test", help="torque step then hands off (Fig. 1.2)")
    p.add_argument("--speed-kph", type=float, default=70.0, help="vehicle speed [km/h]")
    p.add_argument("--controller", default="proposed", help=listing("controller"))
    p.add_argument("--torque-nm", type=float, default=1.0, help="driver torque of the step [N·m]")
    add_json(p)
    p.set_defaults(func=_cmd_flip_test)


def _cmd_flip_test(args: argparse.Namespace) -> int:
    from sbw_eval.studies.flip_test import run_flip_test

    result = run_flip_test(args.controller, args.speed_kph, torque_nm=args.torque_nm)
    if args.json:
        print_json(result)
    else:
        rows = [{"figure": k, "value": v} for k, v in result.items()]
        title = f"Flip test of {args.controller} at {args.speed_kph:g} km/h"
        console().print(table(title, rows, ["figure", "value"]))
    return 0
