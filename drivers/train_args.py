"""Options of the training command, kept apart so ``sbw-eval``'s parser stays cheap to build."""

from __future__ import annotations

import argparse

from sbw_eval.surfaces import SURFACE_MU

DEFAULT_TIMESTEPS = 262_144
"""Documented default budget [steps]: 128 rollouts of 2 × 1024 steps (README: measured time)."""

ALGORITHMS = ("ppo", "bc")
"""Training algorithms: ``ppo`` on ``sbw/Road-v0``, ``bc`` (behaviour cloning of a batch folder)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The training options (shared by ``python -m drivers.train`` and ``sbw-eval train``)."""
    parser.add_argument("--out", required=True, help="bundle folder to write")
    parser.add_argument("--algo", default="ppo", choices=ALGORITHMS, help=", ".join(ALGORITHMS))
    parser.add_argument(
        "--from", dest="from_dir", default=None, help="bc: batch folder whose histories to clone"
    )
    parser.add_argument(
        "--timesteps", type=int, default=DEFAULT_TIMESTEPS,
        help=f"ppo: environment steps (default {DEFAULT_TIMESTEPS})",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of training and environments")
    parser.add_argument("--n-envs", type=int, default=2, help="ppo: environments (subprocesses)")
    parser.add_argument("--speed-kph", type=float, default=80.0, help="ppo: speed [km/h]")
    parser.add_argument(
        "--speed-spread-kph", type=float, default=20.0,
        help="ppo: episode speeds drawn from speed ± spread [km/h]",
    )  # fmt: skip
    parser.add_argument(
        "--surface", default="dry", help=f"ppo: surface of the road: {', '.join(SURFACE_MU)}"
    )
    parser.add_argument("--duration-s", type=float, default=60.0, help="ppo: episode limit [s]")
    parser.add_argument("--n-steps", type=int, default=1024, help="ppo: steps per env per rollout")
    parser.add_argument("--batch-size", type=int, default=256, help="ppo: minibatch")
    parser.add_argument(
        "--eval-every", type=int, default=32_768, help="ppo: steps between evaluations"
    )
    parser.add_argument("--epochs", type=int, default=200, help="bc: passes over the data")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
