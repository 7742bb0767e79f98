"""``run``, ``batch`` and ``reliability``: one scenario file, a sweep, a sweep under faults."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import scenarios
from sbw_eval.cli.common import add_json, console, listing, print_json, table
from sbw_eval.errors import ParameterError

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers

RELIABILITY_SWEEP = Path(scenarios.__file__).resolve().parent / "sweeps" / "reliability.toml"
"""The shipped sweep of ``reliability``."""

SEGMENT_SUMMARY = [
    "segment_id", "surface", "mu", "duration_s", "torque_gradient_nm_per_deg",
    "hysteresis_area_nm_deg", "hf_torque_rms_nm", "min_margin_5_35", "identifiable", "converged",
    "convergence_time_s", "final_estimated_stiffness_ratio", "settled_true_stiffness_ratio",
    "final_gamma",
]  # fmt: skip
"""Per-segment columns ``sbw-eval run`` prints (the JSON has them all)."""


class Axis(NamedTuple):
    """One of ``batch``'s axis overrides: how a value is read, its help, its registry."""

    parse: Callable[[str], Any]
    help: str
    kind: str | None = None
    """The registry whose names the help lists after ``help`` (:func:`listing`)."""


AXES = {
    "surfaces": Axis(str, "replace the surfaces axis: ", "surface"),
    "controllers": Axis(str, "replace the controllers axis: ", "controller"),
    "actuators": Axis(str, "replace the actuators axis: ", "actuator"),
    "speeds_kph": Axis(float, "replace the speeds axis [km/h], e.g. 50,80"),
    "seeds": Axis(int, "replace the seeds axis, e.g. 0,1,2"),
    "drivers": Axis(str, "replace the drivers axis: ", "driver"),
}
"""``batch``'s axis overrides in ``--help`` order; each replaces the sweep's axis."""


def register(sub: Subparsers) -> None:
    """Add ``run``, ``batch`` and ``reliability``."""
    _register_run(sub)
    _register_batch(sub)
    _register_reliability(sub)


# --------------------------------------------------------------------------- run
def _register_run(sub: Subparsers) -> None:
    p = sub.add_parser("run", help="run one scenario file and print its per-segment table")
    p.add_argument("scenario", help="scenario TOML file")
    add_json(p)
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from sbw_eval.batch.runner import json_safe, run_scenario
    from scenarios.schema import load_scenario
    from scenarios.sweep import run_id_of, surface_label

    scenario = load_scenario(args.scenario)
    label = surface_label(scenario)
    result = run_scenario(scenario, run_id_of(scenario, label), label)
    segments = result.segments
    if args.json:
        rows = json.loads(segments.to_json(orient="records"))
        print_json({"episode": json_safe(result.episode), "segments": rows})
    else:
        ep = result.episode
        console().print(
            f"{ep['run_id']}: {ep['env']}, {ep['controller']}, driver {ep['driver']}, "
            f"{ep['duration_s']:.2f} s of {ep['requested_duration_s']:.2f} s "
            f"(ended: {ep['end_reason']}), collided {ep['collided']}, "
            f"left road {ep['left_road']}, diverged {ep['diverged']}"
        )
        rows = json.loads(segments[SEGMENT_SUMMARY].to_json(orient="records"))
        console().print(table("Per-segment scores", rows, SEGMENT_SUMMARY))
    return 0


# --------------------------------------------------------------------------- batch
def _register_batch(sub: Subparsers) -> None:
    p = sub.add_parser("batch", help="run a sweep into a folder of tables and histories")
    p.add_argument("sweep", help="sweep TOML file")
    p.add_argument("--out", required=True, help="output folder (resumed if it exists)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (local engine)")
    p.add_argument("--engine", default="local", help=listing("engine"))
    p.add_argument("--max-attempts", type=int, default=2, help="attempts per run")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: local)")
    p.add_argument(
        "--allow-mixed-provenance", action="store_true",
        help="resume a folder begun with other code, libraries, CPU or BLAS (runs say which)",
    )  # fmt: skip
    for key, axis in AXES.items():  # comma-separated values
        listed = listing(axis.kind) if axis.kind is not None else ""
        p.add_argument("--" + key.replace("_", "-"), help=axis.help + listed)
    add_json(p)
    p.set_defaults(func=_cmd_batch)


def axis_overrides(args: argparse.Namespace) -> dict[str, list[Any]]:
    """The sweep axes given on the command line (``--surfaces dry,wet`` …), parsed."""
    out: dict[str, list[Any]] = {}
    for key, axis in AXES.items():
        text = getattr(args, key, None)
        if text is None:
            continue
        flag = "--" + key.replace("_", "-")
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise ParameterError(flag, "must list at least one value, comma-separated")
        try:
            out[key] = [axis.parse(t) for t in items]
        except ValueError:
            name = getattr(axis.parse, "__name__", "typed")
            raise ParameterError(flag, f"must be {name} values, got {text!r}") from None
    return out


def _cmd_batch(args: argparse.Namespace) -> int:
    from sbw_eval.batch.engine import run_batch
    from sbw_eval.batch.outcome import batch_outcome

    summary = run_batch(
        args.sweep, args.out, workers=args.workers, engine=args.engine,
        max_attempts=args.max_attempts, ray_address=args.ray_address, progress=not args.json,
        allow_mixed_provenance=args.allow_mixed_provenance,
        overrides=axis_overrides(args),
    )  # fmt: skip
    result: dict[str, Any] = {
        "out": str(summary.out_dir),
        "runs": summary.total,
        "ran": summary.ran,
        "skipped": summary.skipped,
        "failed": summary.failed,
    }
    line, status, counts = batch_outcome(summary)
    if args.json:
        print_json({**result, **(summary.provenance or {}), **counts, "exit_status": status})
    else:
        console().print(table("Batch", [result], list(result)))
        print(line, file=sys.stderr if status else sys.stdout)
    return status


# --------------------------------------------------------------------------- reliability
def _register_reliability(sub: Subparsers) -> None:
    p = sub.add_parser(
        "reliability", help="a batch uninterrupted, with a worker killed, and killed then resumed"
    )
    p.add_argument(
        "--sweep",
        default=str(RELIABILITY_SWEEP),
        help="sweep (default: the shipped reliability sweep)",
    )
    p.add_argument("--out", required=True, help="folder for the three batches")
    p.add_argument("--workers", type=int, default=2, help="worker processes (≥ 2)")
    p.add_argument(
        "--engine", default="local", help=f"{listing('engine')} (ray: its own local cluster)"
    )
    add_json(p)
    p.set_defaults(func=_cmd_reliability)


def _cmd_reliability(args: argparse.Namespace) -> int:
    from sbw_eval.studies.reliability import run_reliability

    result = run_reliability(args.sweep, args.out, workers=args.workers, engine=args.engine)
    if args.json:
        print_json(result)
    else:
        rows = [{"figure": k, "value": str(v)} for k, v in result.items()]
        console().print(table("Batch reliability (one run of each)", rows, ["figure", "value"]))
    return 0
