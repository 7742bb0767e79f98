"""``bench``: the speed figures (CPU time and real-time factors) in one run."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from sbw_eval.cli.common import add_json, console, print_json, table

if TYPE_CHECKING:
    from sbw_eval.cli.common import Subparsers


def register(sub: Subparsers) -> None:
    """Add ``bench``."""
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
    add_json(p)
    p.set_defaults(func=_cmd_bench)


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
        print_json(result)
    else:
        rows = [{"figure": k, "value": v} for k, v in result.items()]
        title = "Speed figures (one run; *_cpu_* are CPU times, *_rtf simulated s per wall s)"
        console().print(table(title, rows, ["figure", "value"]))
    return 0
