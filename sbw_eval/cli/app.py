"""The ``sbw-eval`` command line: a thin layer over the studies and the stack.

Every sub-command validates its arguments before doing any work; on bad input
it prints ``error: <field>: <what is allowed>`` to stderr, exits with status 2
and writes no file.  ``--json`` prints a stable machine-readable object
(documented in the README) instead of tables.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

import scenarios
from sbw_eval.errors import Interrupted, ParameterError, SbwError

Handler = Callable[[argparse.Namespace], int]


def _console() -> Console:
    """A console at least 200 columns wide, so the tables never fold."""
    console = Console()
    if console.width < 200:
        console = Console(width=200)
    return console


_JSON_OUT: list[Any] = []
"""The real standard output while a ``--json`` command runs with stdout sent to stderr."""


def _print_json(obj: Any) -> None:
    out = _JSON_OUT[-1] if _JSON_OUT else sys.stdout
    out.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    out.flush()


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float | np.floating):
        return f"{value:.4g}"
    return str(value)


def _table(title: str, rows: list[dict[str, Any]], columns: Sequence[str]) -> Table:
    t = Table(title=title)
    for c in columns:
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(*(_fmt(r[c]) for c in columns))
    return t


def _output_path(field: str, value: str | None) -> Path | None:
    """Check, before any work is done, that an output file can be written there.

    The folder must exist and take a new file (tried with a temporary file
    that is removed at once); an existing file must be a writable file.
    """
    if value is None:
        return None
    p = Path(value)
    if p.exists() and p.is_dir():
        raise ParameterError(field, f"{value} is a folder; give a file name")
    parent = p.parent
    for above in (parent, *parent.parents):
        if above.exists():
            if not above.is_dir():
                raise ParameterError(field, f"{value} is under {above}, which is a file")
            break
    if not parent.is_dir():
        raise ParameterError(field, f"folder {parent} does not exist")
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(field, f"{value} exists and is not writable")
    try:
        fd, probe = tempfile.mkstemp(prefix=".sbw-eval-probe-", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ParameterError(
            field, f"cannot write into folder {parent} ({err.strerror or err})"
        ) from None
    return p


def _finite_result(what: str, values: dict[str, Any]) -> None:
    """Raise when a computed figure is not finite (the inputs are beyond the model's range)."""
    for key, v in values.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ParameterError(
                what, f"these inputs give {key} = {v}: outside the range the analysis can "
                "represent; use physically sized values",
            )  # fmt: skip


# --------------------------------------------------------------------------- passivity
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
    _finite_result("passivity", res.to_dict())
    from sbw_eval.stack.rack_loop import cli_rack_loop

    loop = cli_rack_loop(
        args.rack_sensor_period_s, args.rack_resolution_deg, args.speed_kph, args.controller
    ).to_dict()
    if args.json:
        _print_json({**res.to_dict(), **loop})
    else:
        cols = ["margin_5_33a", "margin_5_34a", "margin_5_34b", "margin_5_35", "e_f", "verdict"]
        _console().print(_table("Passivity of the rendering model (5.5)", [res.to_dict()], cols))
        title = f"Rack loop at {args.speed_kph:g} km/h, {args.controller} (docs/rack-loop.md)"
        _console().print(_table(title, [loop], list(loop)))
    return 0


# --------------------------------------------------------------------------- thesis cases
_CASE_COLUMNS = (
    "case", "verdict", "margin_5_33a", "margin_5_35", "final_angle_deg", "tail_peak_to_peak_deg",
    "max_abs_angle_deg", "energy_generated_j", "diverged", "limit_cycle", "energy_generated",
    "restarts",
)  # fmt: skip


def _thesis_cases(
    duration_s: float, excitation: str = "hands-off"
) -> tuple[list[dict[str, Any]], Any]:
    from sbw_eval.studies.thesis_cases import cases_histories, cases_table, run_thesis_cases
    from sbw_eval.validation import in_range

    in_range("duration_s", duration_s, 2.0, 600.0)
    results = run_thesis_cases(duration_s=duration_s, excitation=excitation)
    table = cases_table(results)
    rows: list[dict[str, Any]] = [
        {str(k): (None if isinstance(v, float) and np.isnan(v) else v) for k, v in r.items()}
        for r in table.to_dict(orient="records")
    ]
    return rows, cases_histories(results)


def _cmd_thesis_cases(args: argparse.Namespace) -> int:
    from reports.figures import plot_thesis_cases

    figure = _output_path("--figure", args.figure)
    rows, histories = _thesis_cases(args.duration_s, args.excitation)
    if figure is not None:
        plot_thesis_cases(histories, figure)
    if args.json:
        _print_json(rows)
    else:
        how = (
            "hands-off from 0.66 rad"
            if args.excitation == "hands-off"
            else "released from 0.66 rad, ±0.5 N·m square wave at 2 Hz from 5 s"
        )
        _console().print(_table(f"Passivity cases of 7.1 ({how})", rows, _CASE_COLUMNS))
    return 0


# --------------------------------------------------------------------------- return test
def _return_test(speed_kph: float, table_path: str | None) -> Any:
    from sbw_eval.stack.steering_model import load_table
    from sbw_eval.studies.return_test import run_return_test

    table = load_table(table_path) if table_path else None
    return run_return_test(speed_kph, table=table)


def _print_return(result: Any) -> None:
    d = result.to_dict()
    rows = [{"model": m, **d[m]} for m in ("target", "rendered")]
    rows.append(
        {"model": "rendered / target", "overshoot_deg": d["overshoot_ratio"],
         "remaining_angle_deg": d["remaining_angle_ratio"]}
    )  # fmt: skip
    title = f"Return test at {d['speed_kph']:g} km/h (releases 60 → 5 deg), γ = {d['gamma']:.2f}"
    _console().print(_table(title, rows, ["model", "overshoot_deg", "remaining_angle_deg"]))


def _cmd_return_test(args: argparse.Namespace) -> int:
    from reports.figures import plot_return_test

    if args.controller is not None:
        return _vehicle_return_test(args)
    if args.actuator is not None:
        raise ParameterError("--actuator", "needs --controller (the whole-vehicle test)")
    figure = _output_path("--figure", args.figure)
    result = _return_test(args.speed_kph, args.table)
    if figure is not None:
        plot_return_test(result.histories, figure)
    if args.json:
        _print_json(result.to_dict())
    else:
        _print_return(result)
    return 0


def _vehicle_return_test(args: argparse.Namespace) -> int:
    from sbw_eval.studies.return_test import run_vehicle_return_test

    if args.figure is not None or args.table is not None:
        raise ParameterError("--controller", "runs the whole vehicle: no --figure or --table")
    result = run_vehicle_return_test(args.controller, args.speed_kph, actuator=args.actuator)
    if args.json:
        _print_json(result.to_dict())
    else:
        rows = json.loads(result.releases.to_json(orient="records"))
        cols = ["release_deg", "overshoot_deg", "remaining_angle_deg", "final_rate_dps",
                "converged"]  # fmt: skip
        title = (
            f"Hands-off return of {args.controller} in the vehicle at {args.speed_kph:g} km/h: "
            f"converged {result.converged}"
        )
        _console().print(_table(title, rows, cols))
    return 0


def _cmd_flip_test(args: argparse.Namespace) -> int:
    from sbw_eval.studies.flip_test import run_flip_test

    result = run_flip_test(args.controller, args.speed_kph, torque_nm=args.torque_nm)
    if args.json:
        _print_json(result)
    else:
        rows = [{"figure": k, "value": v} for k, v in result.items()]
        title = f"Flip test of {args.controller} at {args.speed_kph:g} km/h"
        _console().print(_table(title, rows, ["figure", "value"]))
    return 0


# --------------------------------------------------------------------------- fit
def _cmd_fit(args: argparse.Namespace) -> int:
    from reports.figures import plot_fit
    from sbw_eval.stack.fitting import fit_file, fitted_vs_target, load_targets, write_table

    table_out = _output_path("--table-out", args.table_out)
    figure = _output_path("--figure", args.figure)
    if not np.isfinite(args.ridge) or args.ridge < 0:
        raise ParameterError("--ridge", f"must be finite and >= 0, got {args.ridge}")
    table = fit_file(args.targets, args.ridge)
    points = fitted_vs_target(table, load_targets(args.targets))
    assert table_out is not None and figure is not None
    write_table(table, table_out)
    plot_fit(points, figure)
    rms = table.meta["residual_rms_nm"]
    if args.json:
        _print_json({"table": str(table_out), "figure": str(figure), "residual_rms_nm": rms})
    else:
        rows = [{"speed_kph": k, "residual_rms_nm": v} for k, v in rms.items()]
        _console().print(
            _table(f"NNLS fit of {args.targets}", rows, ["speed_kph", "residual_rms_nm"])
        )
        _console().print(f"table → {table_out}\nfigure → {figure}")
    return 0


# --------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    from reports.figures import plot_return_test, plot_thesis_cases
    from sbw_eval.validation import in_range

    speed = in_range("--speed-kph", args.speed_kph, 10.0, 250.0)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ParameterError("--out", f"{out} exists and is not a folder")
    if out.is_dir():  # the studies' files can be written there
        _output_path("--out", str(out / "thesis_cases.json"))
    if args.sweep != "none":  # the sweep and its folder are checked before the studies run
        from sbw_eval.batch.engine import check_output_folder
        from sbw_eval.validation import positive_int
        from scenarios.sweep import load_sweep

        positive_int("--workers", args.workers, 1, 64)
        check_output_folder(out / "batch", load_sweep(args.sweep)[1])
        from sbw_eval.batch.provenance import check_resume

        check_resume(out / "batch", allow_mixed=False)  # another code version: refused now
    from sbw_eval.studies.compare_feel import run_compare_feel
    from sbw_eval.studies.controller_comparison import CONTROLLERS, run_controller_comparison
    from sbw_eval.studies.gamma_map import gamma_sensitivity
    from sbw_eval.studies.road_estimate import run_estimate

    console = _console()
    rows, histories = _thesis_cases(10.0)
    result = _return_test(speed, None)
    estimates = [
        run_estimate(surface, v).to_dict() for surface in ("dry", "wet") for v in (35.0, 80.0)
    ]
    feel = run_compare_feel("gravel", controllers=CONTROLLERS)
    comparison = run_controller_comparison()
    out.mkdir(parents=True, exist_ok=True)
    console.print(_table("Passivity cases of 7.1 (hands-off from 0.66 rad)", rows, _CASE_COLUMNS))
    _print_return(result)
    est_cols = ["surface", "speed_kph", "true_stiffness_ratio", "estimated_stiffness_ratio",
                "convergence_time_s", "rmse"]  # fmt: skip
    console.print(_table("Road estimate: 0.3 Hz weave sized for 0.3 g on dry", estimates, est_cols))
    feel_rows = [{"controller": k, **v} for k, v in feel.items()]
    feel_cols = ["controller", "torque_gradient_nm_per_deg", "hysteresis_nm", "hf_torque_rms_nm"]
    console.print(_table("Feel on gravel with a curb strike, equal gradient", feel_rows, feel_cols))
    console.print(
        _table(
            f"Hands-off return test at {comparison['return_speed_kph']:g} km/h, every controller",
            comparison["return_test"],
            ["controller", "actuator", "converged", "converged_releases", "overshoot_deg",
             "remaining_angle_deg"],
        )
    )  # fmt: skip
    console.print(
        _table(
            f"Flip test at {comparison['flip_speed_kph']:g} km/h (1 N·m for 1.5 s, then hands off)",
            comparison["flip_test"],
            ["controller", "angle_at_release_deg", "overshoot_deg", "settling_time_s",
             "peak_torque_nm", "converged"],
        )
    )  # fmt: skip
    console.print(
        _table(
            "Torque hysteresis of the proposed controller, direct drive and geared motor",
            comparison["hysteresis"],
            ["actuator", "hysteresis_nm", "hysteresis_area_nm_deg", "torque_gradient_nm_per_deg"],
        )
    )
    files = [
        plot_thesis_cases(histories, out / "thesis_cases.png"),
        plot_return_test(result.histories, out / "return_test.png"),
    ]
    for name, obj in (
        ("thesis_cases.json", rows),
        ("return_test.json", result.to_dict()),
        ("estimate.json", estimates),
        ("compare_feel.json", feel),
        ("controllers.json", comparison),
        ("gamma_sensitivity.json", gamma_sensitivity()),  # docs/gamma-bounds.md
    ):
        tmp = out / (name + ".tmp")
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
        tmp.replace(out / name)
        files.append(out / name)
    result.releases.to_csv(out / "return_test_releases.csv", index=False)
    files.append(out / "return_test_releases.csv")
    console.print("written: " + ", ".join(str(f) for f in files))
    if args.sweep != "none":
        from reports.report import write_report
        from sbw_eval.batch.engine import run_batch

        summary = run_batch(args.sweep, out / "batch", workers=args.workers, progress=True)
        md, html = write_report(out / "batch")
        console.print(
            f"sweep {args.sweep}: {summary.total} runs ({summary.ran} ran, {summary.skipped} "
            f"resumed, {summary.failed} failed); report: {md}, {html}"
        )
    return 0


# --------------------------------------------------------------------------- road side
def _cmd_estimate(args: argparse.Namespace) -> int:
    from sbw_eval.studies.road_estimate import run_estimate

    result = run_estimate(
        args.surface, args.speed_kph, args.duration_s, args.step_from, args.controller,
        weave_hz=args.weave_frequency_hz,
    ).to_dict()  # fmt: skip
    if args.json:
        _print_json(result)
    else:
        cols = [
            "controller", "surface", "speed_kph", "true_stiffness_ratio",
            "estimated_stiffness_ratio", "relative_error", "convergence_time_s", "rmse",
            "rho_d_final", "rho_f_final", "gamma_final", "rack_accel_hf_rms_rad_s2",
        ]  # fmt: skip
        if "reconvergence_time_s" in result:
            cols += ["step_from", "stiffness_ratio_before_step", "reconvergence_time_s",
                     "tracking_90_time_s"]  # fmt: skip
        _console().print(
            _table(
                f"Road estimate: {args.weave_frequency_hz:g} Hz weave sized for 0.3 g on dry",
                [result],
                cols,
            )
        )
    return 0


def _cmd_gamma_map(args: argparse.Namespace) -> int:
    from sbw_eval.stack.passivity import MotionBounds
    from sbw_eval.studies.gamma_map import gamma_map, gamma_map_figure

    figure = _output_path("--figure", args.figure)
    bounds = MotionBounds(max_rate_rad_s=args.max_rate, max_accel_rad_s2=args.max_accel)
    rows = gamma_map(args.speed_kph, bounds)
    if figure is not None:
        gamma_map_figure(rows, figure, args.speed_kph)
    dicts = [r.to_dict() for r in rows]
    if args.json:
        _print_json(dicts)
    else:
        cols = ["gamma", "passive", "max_passive_damping_nms_per_rad", "effective_damping",
                "model_effective_damping", "selected"]  # fmt: skip
        title = (
            f"Maximum passive damping against γ at {args.speed_kph:g} km/h "
            f"(E_F bounds {args.max_rate:g} rad/s, {args.max_accel:g} rad/s²)"
        )
        _console().print(_table(title, dicts, cols))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from sbw_eval.studies.bench import run_bench
    from sbw_eval.validation import positive_int

    result = run_bench(batch=positive_int("--batch", args.batch, 1, 4096))
    if not args.kernel_only:
        from sbw_eval.studies.env_bench import env_bench, env_cpu_bench

        result.update(env_cpu_bench(sumo=not args.no_sumo))
        result.update(env_bench(sumo=not args.no_sumo))
        if not args.no_batch:
            from sbw_eval.studies.bench import batch_bench

            result.update(batch_bench())
            from sbw_eval.studies.batch_overhead import overhead_bench

            result.update(overhead_bench())
    if args.json:
        _print_json(result)
    else:
        rows = [{"figure": k, "value": v} for k, v in result.items()]
        title = "Speed figures (one run; *_cpu_* are CPU times, *_rtf simulated s per wall s)"
        _console().print(_table(title, rows, ["figure", "value"]))
    return 0


def _cmd_compare_feel(args: argparse.Namespace) -> int:
    from sbw_eval.studies.compare_feel import run_compare_feel

    names = tuple(n.strip() for n in args.controllers.split(",") if n.strip())
    result = run_compare_feel(
        args.scenario, args.speed_kph, controllers=names, actuator=args.actuator
    )
    if args.json:
        _print_json(result)
    else:
        rows = [{"controller": k, **v} for k, v in result.items()]
        cols = [
            "controller",
            "torque_gradient_nm_per_deg",
            "hysteresis_nm",
            "hf_torque_rms_nm",
            "gain",
        ]
        title = f"Feel on the {args.scenario} road at {args.speed_kph:g} km/h, equal gradient"
        _console().print(_table(title, rows, cols))
    return 0


DEFAULT_SWEEP = Path(scenarios.__file__).resolve().parent / "sweeps" / "default.toml"
"""The shipped sweep of the main job."""

SEGMENT_SUMMARY = [
    "segment_id",
    "surface",
    "mu",
    "duration_s",
    "torque_gradient_nm_per_deg",
    "hysteresis_area_nm_deg",
    "hf_torque_rms_nm",
    "min_margin_5_35",
    "identifiable",
    "converged",
    "convergence_time_s",
    "final_estimated_stiffness_ratio",
    "settled_true_stiffness_ratio",
    "final_gamma",
]
"""Per-segment columns ``sbw-eval run`` prints (the JSON has them all)."""


def _cmd_run(args: argparse.Namespace) -> int:
    from sbw_eval.batch.runner import json_safe, run_scenario
    from scenarios.schema import load_scenario
    from scenarios.sweep import run_id_of, surface_label

    scenario = load_scenario(args.scenario)
    label = surface_label(scenario)
    result = run_scenario(scenario, run_id_of(scenario, label), label)
    table = result.segments
    if args.json:
        segments = json.loads(table.to_json(orient="records"))
        _print_json({"episode": json_safe(result.episode), "segments": segments})
    else:
        ep = result.episode
        _console().print(
            f"{ep['run_id']}: {ep['env']}, {ep['controller']}, driver {ep['driver']}, "
            f"{ep['duration_s']:.2f} s of {ep['requested_duration_s']:.2f} s "
            f"(ended: {ep['end_reason']}), collided {ep['collided']}, "
            f"left road {ep['left_road']}, diverged {ep['diverged']}"
        )
        rows = json.loads(table[SEGMENT_SUMMARY].to_json(orient="records"))
        _console().print(_table("Per-segment scores", rows, SEGMENT_SUMMARY))
    return 0


def _axis_overrides(args: argparse.Namespace) -> dict[str, list[Any]]:
    """The sweep axes given on the command line (``--surfaces dry,wet`` …), parsed."""
    out: dict[str, list[Any]] = {}
    kinds: dict[str, Callable[[str], Any]] = {
        "surfaces": str, "speeds_kph": float, "controllers": str, "actuators": str,
        "drivers": str, "seeds": int,
    }  # fmt: skip
    for key, kind in kinds.items():
        text = getattr(args, key, None)
        if text is None:
            continue
        flag = "--" + key.replace("_", "-")
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise ParameterError(flag, "must list at least one value, comma-separated")
        try:
            out[key] = [kind(t) for t in items]
        except ValueError:
            raise ParameterError(flag, f"must be {kind.__name__} values, got {text!r}") from None
    return out


def _cmd_batch(args: argparse.Namespace) -> int:
    from sbw_eval.batch.engine import run_batch

    summary = run_batch(
        args.sweep, args.out, workers=args.workers, engine=args.engine,
        max_attempts=args.max_attempts, ray_address=args.ray_address, progress=not args.json,
        allow_mixed_provenance=args.allow_mixed_provenance,
        overrides=_axis_overrides(args),
    )  # fmt: skip
    result: dict[str, Any] = {
        "out": str(summary.out_dir),
        "runs": summary.total,
        "ran": summary.ran,
        "skipped": summary.skipped,
        "failed": summary.failed,
    }
    from sbw_eval.batch.outcome import batch_outcome

    line, status, counts = batch_outcome(summary)
    if args.json:
        _print_json({**result, **(summary.provenance or {}), **counts, "exit_status": status})
    else:
        _console().print(_table("Batch", [result], list(result)))
        print(line, file=sys.stderr if status else sys.stdout)
    return status


def _cmd_report(args: argparse.Namespace) -> int:
    from reports.report import write_report

    md, html = write_report(args.dir, reference=args.reference)
    if args.json:
        _print_json({"report_md": str(md), "report_html": str(html)})
    else:
        _console().print(f"wrote {md} and {html}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from reports.compare import compare_batches, comparison_json, write_comparison

    result = compare_batches(args.a, args.b, tolerance=args.tolerance, reference=args.reference)
    md, html = write_comparison(result, args.out if args.out is not None else args.b)
    if args.json:
        out = _JSON_OUT[-1] if _JSON_OUT else sys.stdout
        out.write(comparison_json(result) + "\n")
        out.flush()
    else:
        _console().print(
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


def _cmd_reliability(args: argparse.Namespace) -> int:
    from sbw_eval.studies.reliability import run_reliability

    result = run_reliability(args.sweep, args.out, workers=args.workers, engine=args.engine)
    if args.json:
        _print_json(result)
    else:
        rows = [{"figure": k, "value": str(v)} for k, v in result.items()]
        _console().print(_table("Batch reliability (one run of each)", rows, ["figure", "value"]))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from drivers.train import run
    from sbw_eval.studies.clone import train_bc

    argv = sys.argv[2:] if len(sys.argv) > 2 and sys.argv[1] == "train" else None
    return run(args, argv, clone=train_bc)


def _cmd_drive(args: argparse.Namespace) -> int:
    from sbw_eval.studies.drive import drive
    from sbw_eval.validation import positive_int

    positive_int("--seed", args.seed, 0, 2**32 - 1)
    result = drive(
        args.env, args.driver, args.surface, args.speed_kph, args.duration_s, args.seed,
        controller=args.controller, actuator=args.actuator,
    )  # fmt: skip
    if args.json:
        _print_json(result)
    else:
        cols = [
            "env",
            "driver",
            "requested_duration_s",
            "duration_s",
            "end_reason",
            "collided",
            "left_road",
            "diverged",
            "max_abs_lateral_offset_m",
        ]
        _console().print(_table("Episode", [result], cols))
        seg_cols = [
            "segment_id",
            "surface",
            "mu",
            "true_stiffness_ratio",
            "estimated_stiffness_ratio",
        ]
        _console().print(_table("Segments", result["segments"], seg_cols))
        for note in result.get("policy", {}).get("notes", []):
            _console().print(f"note: {note}")
    return 0


def _cmd_bundle(args: argparse.Namespace) -> int:
    import shlex

    from drivers.bundle_import import import_bundle

    argv = sys.argv[1:] if len(sys.argv) > 1 and sys.argv[1] == "bundle" else None
    command = shlex.join(["sbw-eval", *argv]) if argv else None
    result = import_bundle(args.src, args.out, trust_pickle=args.trust_pickle, command=command)
    if args.json:
        _print_json(result)
    else:
        net = result["network"]
        print(
            f"wrote bundle {result['out']} ({result['algorithm']}, normalisation "
            f"{result['normalisation']}, hidden {net['hidden_sizes']} {net['activation']}) from "
            f"{result['kind']} {result['source']}; max |action difference| on "
            f"{result['probes']} probes {result['max_abs_action_diff']:.3g}"
        )
    return 0


# --------------------------------------------------------------------------- parser
def _choices(kind: str) -> str:
    """The names a registry holds, comma-separated, for a help text (never typed by hand)."""
    if kind == "controller":
        from sbw_eval.stack.controllers.builtin import BUILT_INS

        return ", ".join(BUILT_INS) + " or a plug-in package.module:Name"
    if kind == "surface":
        from sbw_eval.surfaces import SURFACES

        return ", ".join(SURFACES)
    if kind == "actuator":
        from sbw_eval.stack.actuators import ACTUATORS

        return ", ".join(ACTUATORS)
    if kind == "driver":
        from drivers.catalogue import NAMES

        return ", ".join(NAMES) + " or policy:DIR"
    raise ValueError(kind)


def _axis_arguments(p: argparse.ArgumentParser) -> None:
    """``batch``'s axis overrides: each replaces the sweep's axis (comma-separated)."""
    p.add_argument("--surfaces", help=f"replace the surfaces axis: {_choices('surface')}")
    p.add_argument("--controllers", help=f"replace the controllers axis: {_choices('controller')}")
    p.add_argument("--actuators", help=f"replace the actuators axis: {_choices('actuator')}")
    p.add_argument("--speeds-kph", help="replace the speeds axis [km/h], e.g. 50,80")
    p.add_argument("--seeds", help="replace the seeds axis, e.g. 0,1,2")
    p.add_argument("--drivers", help=f"replace the drivers axis: {_choices('driver')}")


def _bounds_arguments(p: argparse.ArgumentParser) -> None:
    """The ``E_F`` motion-bound options, defaulting to :class:`MotionBounds`."""
    from sbw_eval.stack.passivity import MotionBounds

    d = MotionBounds()
    p.add_argument(
        "--max-rate", type=float, default=d.max_rate_rad_s, help="E_F bound on rate [rad/s]"
    )
    p.add_argument(
        "--max-accel", type=float, default=d.max_accel_rad_s2, help="E_F bound on accel [rad/s²]"
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``sbw-eval`` argument parser."""
    from sbw_eval.stack.fitting import DEFAULT_RIDGE, DEFAULT_TARGETS_PATH

    parser = argparse.ArgumentParser(prog="sbw-eval", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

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
    _bounds_arguments(p)
    p.add_argument("--rack-sensor-period-s", type=float, default=1e-3, help="rack sensor [s]")
    p.add_argument("--rack-resolution-deg", type=float, default=0.02, help="rack sensor [deg]")
    p.add_argument("--speed-kph", type=float, default=35.0, help="rack-loop speed [km/h]")
    p.add_argument("--controller", default="proposed", help="rack loop of this controller")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_passivity)

    p = sub.add_parser("gamma-map", help="maximum passive damping against γ (Fig. 6.1)")
    p.add_argument("--speed-kph", type=float, default=80.0, help="model speed [km/h], 0 … 250")
    _bounds_arguments(p)
    p.add_argument("--figure", help="write a PNG of the map here")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=_cmd_gamma_map)

    p = sub.add_parser("thesis-cases", help="the five passivity cases of 7.1")
    p.add_argument("--duration-s", type=float, default=10.0, help="simulated time per case [s]")
    p.add_argument(
        "--excitation",
        choices=("hands-off", "reversal"),
        default="hands-off",
        help="hands-off return, or the return then a ±0.5 N·m 2 Hz square wave from 5 s",
    )
    p.add_argument("--figure", help="write a PNG of the time histories here")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=_cmd_thesis_cases)

    p = sub.add_parser("return-test", help="return test of 7.2, target vs rendered")
    p.add_argument("--speed-kph", type=float, default=80.0, help="vehicle speed [km/h], >= 10")
    p.add_argument("--table", help="steering-model table (JSON from `sbw-eval fit`)")
    p.add_argument("--figure", help="write a PNG of the releases here")
    p.add_argument(
        "--controller",
        help="hands-off releases of this feel controller in the whole vehicle "
        f"({_choices('controller')}) instead of target vs rendered; adds 'converged'",
    )
    p.add_argument("--actuator", help=f"with --controller: {_choices('actuator')}")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_return_test)

    p = sub.add_parser("flip-test", help="torque step then hands off (Fig. 1.2)")
    p.add_argument("--speed-kph", type=float, default=70.0, help="vehicle speed [km/h]")
    p.add_argument("--controller", default="proposed", help=_choices("controller"))
    p.add_argument("--torque-nm", type=float, default=1.0, help="driver torque of the step [N·m]")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_flip_test)

    p = sub.add_parser("fit", help="refit the steering-model table from a target file")
    p.add_argument("--targets", default=str(DEFAULT_TARGETS_PATH), help="target TOML file")
    p.add_argument("--table-out", default="steering_table.json", help="output table (JSON)")
    p.add_argument("--figure", default="steering_fit.png", help="output figure (PNG)")
    p.add_argument("--ridge", type=float, default=DEFAULT_RIDGE, help="ridge weight, >= 0")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_fit)

    p = sub.add_parser("estimate", help="road estimator on a constant-speed weave")
    p.add_argument("--surface", required=True, help=_choices("surface"))
    p.add_argument("--speed-kph", type=float, required=True, help="speed [km/h], 10 … 200")
    p.add_argument(
        "--controller",
        default="proposed",
        help=f"feel controller: {_choices('controller')}",
    )
    p.add_argument("--duration-s", type=float, default=30.0, help="simulated time [s]")
    p.add_argument("--step-from", help="start on this surface and step to --surface at half time")
    p.add_argument(
        "--weave-frequency-hz", type=float, default=0.3, help="weave frequency [Hz], 0.05 … 3"
    )
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_estimate)

    p = sub.add_parser(
        "compare-feel", help="proposed vs baselines on a rough road, equal low-frequency feel"
    )
    p.add_argument("--scenario", default="gravel", help="gravel (with a curb strike) or smooth")
    p.add_argument("--speed-kph", type=float, default=40.0, help="speed [km/h], 20 … 150")
    p.add_argument(
        "--controllers",
        default="proposed,rack-force,position-error",
        help=f"comma-separated controllers: {_choices('controller')}",
    )
    p.add_argument("--actuator", default="direct", help=_choices("actuator"))
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_compare_feel)

    p = sub.add_parser("drive", help="drive one episode of an environment with a named driver")
    p.add_argument(
        "--env", default="sbw/Road-v0", help="sbw/Road-v0, sbw/Highway-v0 or sbw/Sumo-v0"
    )
    p.add_argument(
        "--driver",
        default="model-based",
        help=f"{_choices('driver')} (learned: the shipped PPO bundle; policy:DIR a "
        "policy bundle; SB3's pickled files: convert them with `sbw-eval bundle import`)",
    )
    p.add_argument("--surface", default="dry", help=_choices("surface"))
    p.add_argument("--controller", default="proposed", help=_choices("controller"))
    p.add_argument("--actuator", default="direct", help=_choices("actuator"))
    p.add_argument("--speed-kph", type=float, default=80.0, help="speed [km/h]")
    p.add_argument("--duration-s", type=float, default=30.0, help="time limit [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of reset and driver")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_drive)

    p = sub.add_parser(
        "train",
        help="train a driver (PPO on sbw/Road-v0, or --algo bc --from BATCH_DIR) into a bundle",
    )
    from drivers.train_args import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("bundle", help="policy bundles (data, never pickles): import a model")
    bundle_sub = p.add_subparsers(dest="bundle_command", required=True)
    q = bundle_sub.add_parser(
        "import",
        help="convert a trusted SB3 folder/zip, format-1 bundle or TorchScript Sequential into "
        "a safe bundle (reads pickles: only with --trust-pickle)",
    )
    q.add_argument("src", help="SB3 folder (model zip + VecNormalize .pkl), zip, bundle or .pt")
    q.add_argument("--out", required=True, help="bundle folder to write (new or empty)")
    q.add_argument(
        "--trust-pickle", action="store_true", help="I trust SRC: unpickling it may run its code"
    )
    q.add_argument("--json", action="store_true", help="print a JSON object")
    q.set_defaults(func=_cmd_bundle)

    p = sub.add_parser("run", help="run one scenario file and print its per-segment table")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("batch", help="run a sweep into a folder of tables and histories")
    p.add_argument("sweep", help="sweep TOML file")
    p.add_argument("--out", required=True, help="output folder (resumed if it exists)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (local engine)")
    p.add_argument("--engine", default="local", help="local or ray")
    p.add_argument("--max-attempts", type=int, default=2, help="attempts per run")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    p.add_argument(
        "--allow-mixed-provenance", action="store_true",
        help="resume a folder begun with other code, libraries, CPU or BLAS (runs say which)",
    )  # fmt: skip
    _axis_arguments(p)
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser(
        "reliability", help="a batch uninterrupted, with a worker killed, and killed then resumed"
    )
    p.add_argument(
        "--sweep",
        default=str(DEFAULT_SWEEP.with_name("reliability.toml")),
        help="sweep (default: the shipped reliability sweep)",
    )
    p.add_argument("--out", required=True, help="folder for the three batches")
    p.add_argument("--workers", type=int, default=2, help="worker processes (≥ 2)")
    p.add_argument("--engine", default="local", help="local or ray (its own local cluster)")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_reliability)

    p = sub.add_parser("report", help="write report.md and report.html for a batch folder")
    p.add_argument("dir", help="batch output folder")
    p.add_argument(
        "--reference",
        help="controller (declared name) the scorecard pairs the others against "
        "(default: proposed where the batch ran it, else the first by name)",
    )
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_report)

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
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "bench",
        help="speed: CPU time and real-time factors of the kernel, the envs and the batch",
    )
    p.add_argument("--batch", type=int, default=256, help="scenarios in the batched run")
    p.add_argument("--kernel-only", action="store_true", help="skip the environment figures")
    p.add_argument("--no-sumo", action="store_true", help="skip the SUMO figures")
    p.add_argument(
        "--no-batch",
        action="store_true",
        help="skip the batch figures (two smoke sweeps, two memory runs: about a minute)",
    )
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.set_defaults(func=_cmd_bench)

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
            _JSON_OUT.append(real_stdout)
            try:
                return handler(args)
            finally:
                _JSON_OUT.pop()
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


if __name__ == "__main__":
    raise SystemExit(main())
