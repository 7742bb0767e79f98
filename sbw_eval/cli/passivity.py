"""``passivity``, ``gamma-map`` and ``thesis-cases``: the passivity analysis of chapters 5–7."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from sbw_eval.cli.common import (
    add_json,
    console,
    finite_result,
    listing,
    names,
    print_json,
    table,
)
from sbw_eval.validation import output_file

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers

CASE_COLUMNS = (
    "case", "verdict", "margin_5_33a", "margin_5_35", "final_angle_deg", "tail_peak_to_peak_deg",
    "max_abs_angle_deg", "energy_generated_j", "diverged", "limit_cycle", "energy_generated",
    "restarts",
)  # fmt: skip
"""The columns ``thesis-cases`` prints (the JSON has them all)."""


def register(sub: Subparsers) -> None:
    """Add ``passivity``, ``gamma-map`` and ``thesis-cases``."""
    _register_passivity(sub)
    _register_gamma_map(sub)
    _register_thesis_cases(sub)


def bounds_arguments(p: argparse.ArgumentParser) -> None:
    """The ``E_F`` motion-bound options, defaulting to :class:`MotionBounds`."""
    from sbw_eval.stack.passivity import MotionBounds

    d = MotionBounds()
    p.add_argument(
        "--max-rate", type=float, default=d.max_rate_rad_s, help="E_F bound on rate [rad/s]"
    )
    p.add_argument(
        "--max-accel", type=float, default=d.max_accel_rad_s2, help="E_F bound on accel [rad/s²]"
    )


# --------------------------------------------------------------------------- passivity
def _register_passivity(sub: Subparsers) -> None:
    p = sub.add_parser("passivity", help="margins of (5.33a), (5.34a/b), corrected (5.35)")
    p.add_argument("--B-m", type=float, required=True, help="rendered damping B_m [N·m·s/rad]")
    p.add_argument("--K-m", type=float, required=True, help="rendered stiffness K_m [N·m/rad]")
    p.add_argument("--F-m", type=float, required=True, help="rendered friction F_m [N·m]")
    p.add_argument("--k-f", type=float, required=True, help="friction sensitivity k_f [s/rad]")
    p.add_argument("--gamma", type=float, required=True, help="IIR coefficient γ in [0, 1)")
    p.add_argument("--B-s", type=float, default=0.011, help="plant damping B_s [N·m·s/rad]")
    p.add_argument("--F-s", type=float, default=0.25, help="plant friction F_s [N·m]")
    p.add_argument("--resolution-deg", type=float, default=0.1, help="angle sensor Δ_s [deg]")
    p.add_argument("--T-s", type=float, default=1e-3, help="sample time T [s]")
    bounds_arguments(p)
    p.add_argument("--rack-sensor-period-s", type=float, default=1e-3, help="rack sensor [s]")
    p.add_argument("--rack-resolution-deg", type=float, default=0.02, help="rack sensor [deg]")
    p.add_argument("--speed-kph", type=float, default=35.0, help="rack-loop speed [km/h]")
    p.add_argument(
        "--controller", default="proposed",
        help=f"loop verdict of this controller (its rack gains; whether the margins "
        f"cover its rendering): {listing('controller')}",
    )  # fmt: skip
    add_json(p)
    p.set_defaults(func=_cmd_passivity)


def _cmd_passivity(args: argparse.Namespace) -> int:
    from sbw_eval.stack.passivity import MotionBounds, analyze
    from sbw_eval.stack.plant import HandWheelParams
    from sbw_eval.stack.sensors import DEG, SensorParams
    from sbw_eval.stack.steering_model import RenderingCoefficients

    plant = HandWheelParams(damping_nms_per_rad=args.B_s, friction_nm=args.F_s)
    sensor = SensorParams(resolution_rad=args.resolution_deg * DEG, sample_time_s=args.T_s)
    bounds = MotionBounds(max_rate_rad_s=args.max_rate, max_accel_rad_s2=args.max_accel)
    coeffs = RenderingCoefficients(b_m=args.B_m, f_m=args.F_m, k_f=args.k_f, k_m=args.K_m)
    res = analyze(coeffs, args.gamma, plant, sensor, bounds)
    finite_result("passivity", res.to_dict())
    from sbw_eval.stack.rack_loop import cli_rack_loop

    loop = cli_rack_loop(
        args.rack_sensor_period_s, args.rack_resolution_deg, args.speed_kph, args.controller
    ).to_dict()
    if args.json:
        print_json({**res.to_dict(), **loop})
    else:
        cols = ["margin_5_33a", "margin_5_34a", "margin_5_34b", "margin_5_35", "e_f", "verdict"]
        console().print(table("Passivity of the rendering model (5.5)", [res.to_dict()], cols))
        title = f"Loop verdict at {args.speed_kph:g} km/h, {args.controller} (docs/rack-loop.md)"
        console().print(table(title, [loop], list(loop)))
    return 0


# --------------------------------------------------------------------------- gamma map
def _register_gamma_map(sub: Subparsers) -> None:
    p = sub.add_parser("gamma-map", help="maximum passive damping against γ (Fig. 6.1)")
    p.add_argument("--speed-kph", type=float, default=80.0, help="model speed [km/h], 0 … 250")
    bounds_arguments(p)
    p.add_argument("--figure", help="write a PNG of the map here")
    add_json(p, "list")
    p.set_defaults(func=_cmd_gamma_map)


def _cmd_gamma_map(args: argparse.Namespace) -> int:
    from sbw_eval.stack.passivity import MotionBounds
    from sbw_eval.studies.gamma_map import gamma_map, gamma_map_figure

    figure = output_file("--figure", args.figure)
    bounds = MotionBounds(max_rate_rad_s=args.max_rate, max_accel_rad_s2=args.max_accel)
    rows = gamma_map(args.speed_kph, bounds)
    if figure is not None:
        gamma_map_figure(rows, figure, args.speed_kph)
    dicts = [r.to_dict() for r in rows]
    if args.json:
        print_json(dicts)
    else:
        cols = ["gamma", "passive", "max_passive_damping_nms_per_rad", "effective_damping",
                "model_effective_damping", "selected"]  # fmt: skip
        title = (
            f"Maximum passive damping against γ at {args.speed_kph:g} km/h "
            f"(E_F bounds {args.max_rate:g} rad/s, {args.max_accel:g} rad/s²)"
        )
        console().print(table(title, dicts, cols))
    return 0


# --------------------------------------------------------------------------- thesis cases
def _register_thesis_cases(sub: Subparsers) -> None:
    p = sub.add_parser("thesis-cases", help="the five passivity cases of 7.1")
    p.add_argument("--duration-s", type=float, default=10.0, help="simulated time per case [s]")
    p.add_argument(
        "--excitation",
        choices=names("excitation"),
        default="hands-off",
        help="hands-off return, or the return then a ±0.5 N·m 2 Hz square wave from 5 s",
    )
    p.add_argument("--figure", help="write a PNG of the time histories here")
    add_json(p, "list")
    p.set_defaults(func=_cmd_thesis_cases)


def excitation_title(excitation: str) -> str:
    """The title of the thesis-cases table for ``excitation``."""
    how = (
        "hands-off from 0.66 rad"
        if excitation == "hands-off"
        else "released from 0.66 rad, ±0.5 N·m square wave at 2 Hz from 5 s"
    )
    return f"Passivity cases of 7.1 ({how})"


def _cmd_thesis_cases(args: argparse.Namespace) -> int:
    from reports.figures import plot_thesis_cases
    from sbw_eval.studies.thesis_cases import cases_histories, cases_rows, run_thesis_cases
    from sbw_eval.validation import in_range

    figure = output_file("--figure", args.figure)
    in_range("duration_s", args.duration_s, 2.0, 600.0)
    results = run_thesis_cases(duration_s=args.duration_s, excitation=args.excitation)
    rows = cases_rows(results)
    if figure is not None:
        plot_thesis_cases(cases_histories(results), figure)
    if args.json:
        print_json(rows)
    else:
        console().print(table(excitation_title(args.excitation), rows, CASE_COLUMNS))
    return 0
