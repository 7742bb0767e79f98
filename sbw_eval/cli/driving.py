"""``drive``, ``train`` and ``bundle``: the drivers, driven, trained and imported."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from sbw_eval.cli.common import add_json, console, listing, print_json, table

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers

EPISODE_COLUMNS = [
    "env", "driver", "requested_duration_s", "duration_s", "end_reason", "collided",
    "left_road", "diverged", "max_abs_lateral_offset_m",
]  # fmt: skip
"""The episode figures ``drive`` prints."""

SEGMENT_COLUMNS = [
    "segment_id", "surface", "mu", "true_stiffness_ratio", "estimated_stiffness_ratio",
]  # fmt: skip
"""The per-segment figures ``drive`` prints."""


def register(sub: Subparsers) -> None:
    """Add ``drive``, ``train`` and ``bundle``."""
    _register_drive(sub)
    _register_train(sub)
    _register_bundle(sub)


# --------------------------------------------------------------------------- drive
def _register_drive(sub: Subparsers) -> None:
    p = sub.add_parser("drive", help="drive one episode of an environment with a named driver")
    p.add_argument("--env", default="sbw/Road-v0", help=listing("env"))
    p.add_argument(
        "--driver",
        default="model-based",
        help=f"{listing('driver')} (learned: the shipped PPO bundle; policy:DIR a "
        "policy bundle; SB3's pickled files: convert them with `sbw-eval bundle import`)",
    )
    p.add_argument("--surface", default="dry", help=listing("surface"))
    p.add_argument("--controller", default="proposed", help=listing("controller"))
    p.add_argument("--actuator", default="direct", help=listing("actuator"))
    p.add_argument("--speed-kph", type=float, default=80.0, help="speed [km/h]")
    p.add_argument("--duration-s", type=float, default=30.0, help="time limit [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of reset and driver")
    add_json(p)
    p.set_defaults(func=_cmd_drive)


def _cmd_drive(args: argparse.Namespace) -> int:
    from sbw_eval.studies.drive import drive
    from sbw_eval.validation import positive_int

    positive_int("--seed", args.seed, 0, 2**32 - 1)
    result = drive(
        args.env, args.driver, args.surface, args.speed_kph, args.duration_s, args.seed,
        controller=args.controller, actuator=args.actuator,
    )  # fmt: skip
    if args.json:
        print_json(result)
    else:
        console().print(table("Episode", [result], EPISODE_COLUMNS))
        console().print(table("Segments", result["segments"], SEGMENT_COLUMNS))
        for note in result.get("policy", {}).get("notes", []):
            console().print(f"note: {note}")
    return 0


# --------------------------------------------------------------------------- train
def _register_train(sub: Subparsers) -> None:
    from drivers.train_args import add_arguments

    p = sub.add_parser(
        "train",
        help="train a driver (PPO on sbw/Road-v0, or --algo bc --from BATCH_DIR) into a bundle",
    )
    add_arguments(p)  # shared with ``python -m drivers.train``
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from drivers.train import run
    from sbw_eval.studies.clone import train_bc

    argv = sys.argv[2:] if len(sys.argv) > 2 and sys.argv[1] == "train" else None
    return run(args, argv, clone=train_bc)


# --------------------------------------------------------------------------- bundle
def _register_bundle(sub: Subparsers) -> None:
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
    add_json(q)
    q.set_defaults(func=_cmd_bundle)


def _cmd_bundle(args: argparse.Namespace) -> int:
    import shlex

    from drivers.bundle_import import import_bundle

    argv = sys.argv[1:] if len(sys.argv) > 1 and sys.argv[1] == "bundle" else None
    command = shlex.join(["sbw-eval", *argv]) if argv else None
    result = import_bundle(args.src, args.out, trust_pickle=args.trust_pickle, command=command)
    if args.json:
        print_json(result)
    else:
        net = result["network"]
        print(
            f"wrote bundle {result['out']} ({result['algorithm']}, normalisation "
            f"{result['normalisation']}, hidden {net['hidden_sizes']} {net['activation']}) from "
            f"{result['kind']} {result['source']}; max |action difference| on "
            f"{result['probes']} probes {result['max_abs_action_diff']:.3g}"
        )
    return 0
