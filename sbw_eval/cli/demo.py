"""``demo``: the main job (:mod:`sbw_eval.studies.demo`), its tables printed."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from sbw_eval.cli.common import console, table
from sbw_eval.cli.passivity import CASE_COLUMNS, excitation_title
from sbw_eval.cli.vehicle_tests import print_return

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers
    from sbw_eval.studies.demo import DemoStudies

ESTIMATE_COLUMNS = [
    "surface", "speed_kph", "true_stiffness_ratio", "estimated_stiffness_ratio",
    "convergence_time_s", "rmse",
]  # fmt: skip
FEEL_COLUMNS = ["controller", "torque_gradient_nm_per_deg", "hysteresis_nm", "hf_torque_rms_nm"]
RETURN_COLUMNS = [
    "controller", "actuator", "converged", "converged_releases", "overshoot_deg",
    "remaining_angle_deg",
]  # fmt: skip
FLIP_COLUMNS = [
    "controller", "angle_at_release_deg", "overshoot_deg", "settling_time_s", "peak_torque_nm",
    "converged",
]  # fmt: skip
HYSTERESIS_COLUMNS = [
    "actuator", "hysteresis_nm", "hysteresis_area_nm_deg", "torque_gradient_nm_per_deg",
]  # fmt: skip


def register(sub: Subparsers) -> None:
    """Add ``demo``."""
    from sbw_eval.studies.demo import DEFAULT_SWEEP

    p = sub.add_parser(
        "demo",
        help="the main job: thesis cases, return test, road estimate, feel comparison, "
        "and the default sweep with its report",
    )
    p.add_argument("--out", default="demo_out", help="output folder")
    p.add_argument("--speed-kph", type=float, default=80.0, help="return-test speed [km/h]")
    p.add_argument(
        "--sweep",
        default=str(DEFAULT_SWEEP),
        help="sweep run into OUT/batch with its report (default: the shipped default sweep; "
        "'none' skips it)",
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes of the sweep")
    p.set_defaults(func=_cmd_demo)


def show_studies(studies: DemoStudies) -> None:
    """Print the demo's tables, one per study."""
    out = console()
    out.print(table(excitation_title("hands-off"), studies.thesis_cases, CASE_COLUMNS))
    print_return(studies.return_test)
    title = "Road estimate: 0.3 Hz weave sized for 0.3 g on dry"
    out.print(table(title, studies.estimates, ESTIMATE_COLUMNS))
    feel_rows = [{"controller": k, **v} for k, v in studies.feel.items()]
    title = "Feel on gravel with a curb strike, equal gradient"
    out.print(table(title, feel_rows, FEEL_COLUMNS))
    comparison = studies.comparison
    title = f"Hands-off return test at {comparison['return_speed_kph']:g} km/h, every controller"
    out.print(table(title, comparison["return_test"], RETURN_COLUMNS))
    flip_kph = comparison["flip_speed_kph"]
    title = f"Flip test at {flip_kph:g} km/h (1 N·m for 1.5 s, then hands off)"
    out.print(table(title, comparison["flip_test"], FLIP_COLUMNS))
    title = "Torque hysteresis of the proposed controller, direct drive and geared motor"
    out.print(table(title, comparison["hysteresis"], HYSTERESIS_COLUMNS))


def _cmd_demo(args: argparse.Namespace) -> int:
    from reports.figures import plot_return_test, plot_thesis_cases
    from reports.report import write_report
    from sbw_eval.studies.demo import DemoHooks, DemoOptions, run_demo

    options = DemoOptions(
        out=args.out, speed_kph=args.speed_kph, workers=args.workers,
        sweep=None if args.sweep == "none" else args.sweep,
    )  # fmt: skip
    out = console()
    hooks = DemoHooks(
        show=show_studies, say=out.print, plot_thesis_cases=plot_thesis_cases,
        plot_return_test=plot_return_test, write_report=write_report,
    )  # fmt: skip
    run_demo(options, hooks)
    return 0
