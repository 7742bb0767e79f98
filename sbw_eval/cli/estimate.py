"""``estimate``: the road estimator in the whole vehicle on a constant-speed weave."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from sbw_eval.cli.common import add_json, console, listing, print_json, table
from sbw_eval.studies.road_estimate import (
    MAX_WEAVE_LAT_ACC_MPS2,
    MIN_WEAVE_LAT_ACC_MPS2,
    REFERENCE_LAT_ACC_MPS2,
)

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers

ESTIMATE_COLUMNS = [
    "controller", "surface", "speed_kph", "true_stiffness_ratio",
    "estimated_stiffness_ratio", "relative_error", "convergence_time_s", "rmse",
    "rho_d_final", "rho_f_final", "gamma_final", "rack_accel_hf_rms_rad_s2",
]  # fmt: skip
"""The columns ``estimate`` prints; a friction step (``--step-from``) adds :data:`STEP_COLUMNS`."""

STEP_COLUMNS = [
    "step_from", "stiffness_ratio_before_step", "reconvergence_time_s", "tracking_90_time_s",
]  # fmt: skip
"""The columns of the re-convergence after a friction step."""


def register(sub: Subparsers) -> None:
    """Add ``estimate``."""
    p = sub.add_parser("estimate", help="road estimator on a constant-speed weave")
    p.add_argument("--surface", required=True, help=listing("surface"))
    p.add_argument("--speed-kph", type=float, required=True, help="speed [km/h], 10 … 200")
    p.add_argument(
        "--controller",
        default="proposed",
        help=f"feel controller: {listing('controller')}",
    )
    p.add_argument("--duration-s", type=float, default=30.0, help="simulated time [s]")
    p.add_argument(
        "--step-from",
        help=f"start on this surface and step to --surface at half time: {listing('surface')}",
    )
    p.add_argument(
        "--weave-frequency-hz", type=float, default=0.3, help="weave frequency [Hz], 0.05 … 3"
    )
    p.add_argument(
        "--weave-lat-acc-mps2",
        type=float,
        default=REFERENCE_LAT_ACC_MPS2,
        help="lateral acceleration on dry the weave's amplitude is sized for [m/s²], "
        f"{MIN_WEAVE_LAT_ACC_MPS2:g} … {MAX_WEAVE_LAT_ACC_MPS2:g} (default 0.3 g)",
    )
    add_json(p)
    p.set_defaults(func=_cmd_estimate)


def _cmd_estimate(args: argparse.Namespace) -> int:
    from sbw_eval.studies.road_estimate import run_estimate

    result = run_estimate(
        args.surface, args.speed_kph, args.duration_s, args.step_from, args.controller,
        weave_hz=args.weave_frequency_hz, lat_acc_mps2=args.weave_lat_acc_mps2,
    ).to_dict()  # fmt: skip
    if args.json:
        print_json(result)
    else:
        cols = ESTIMATE_COLUMNS + (STEP_COLUMNS if "reconvergence_time_s" in result else [])
        console().print(
            table(
                f"Road estimate: {args.weave_frequency_hz:g} Hz weave sized for "
                f"{args.weave_lat_acc_mps2:.3g} m/s² on dry",
                [result],
                cols,
            )
        )
    return 0
