"""Train a learned driver: Stable-Baselines3 PPO on ``sbw/Road-v0``.

The agent is the driver of :class:`envs.road_env.SbwRoadEnv` on a road of one
surface at constant speed; the reward is the environment's lane-keeping
score.  The trained model is saved as a zip that
:meth:`drivers.learned.Sb3Driver.load` (and ``make_driver("policy:PATH")``)
reads back.

Reproducibility: the same seed and settings give the same saved policy on
the same machine and library versions.  PPO is seeded explicitly (Python,
NumPy, torch and the environment), runs on the CPU, and torch is limited to
one intra-op thread while training (``torch.set_num_threads(1)``, restored
afterwards): multi-threaded reductions may add in a different order from run
to run, and for a network this small one thread is also the fastest.

Command line::

    python -m drivers.train --out PATH --timesteps N --seed S [--speed-kph V] [--surface S]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

from envs.road_env import SbwRoadEnv
from envs.road_geometry import RoadSpec
from sbw_eval.errors import ParameterError, SbwError
from sbw_eval.surfaces import SURFACE_MU, surface_mu
from sbw_eval.validation import in_range, positive_int

MAX_SEED = 2**32 - 1
"""Largest seed NumPy's legacy seeding (used by Stable-Baselines3) accepts."""


def _zip_path(out_path: str | Path) -> Path:
    """``out_path`` with ``.zip`` appended unless it already ends in ``.zip``."""
    p = Path(out_path)
    if p.name in ("", ".", ".."):
        raise ParameterError("out_path", f"must name a file, got {str(out_path)!r}")
    if p.is_dir():
        raise ParameterError("out_path", f"{str(out_path)!r} is a folder; give a file name")
    return p if p.suffix == ".zip" else p.with_name(p.name + ".zip")


def train_ppo(
    *,
    out_path: str | Path,
    total_timesteps: int,
    seed: int,
    speed_kph: float = 80.0,
    surface: str = "dry",
    duration_s: float = 20.0,
    n_steps: int = 1024,
    batch_size: int = 64,
    n_epochs: int = 10,
    learning_rate: float = 3e-4,
    gamma: float = 0.99,
    verbose: int = 0,
) -> Path:
    """Train PPO (``MlpPolicy``, CPU) on the SBW road and save the model atomically.

    Parameters
    ----------
    out_path
        Where to save the model; ``.zip`` is appended unless the name ends in
        it.  Missing parent folders are created.  The model is written to a
        temporary file in the same folder and moved into place, so a reader
        never sees a half-written file.
    total_timesteps
        Environment steps (driver decisions, 50 per second of driving) to
        train for [-]; PPO rounds up to a whole number of ``n_steps``
        rollouts.
    seed
        Seed of PPO, torch, NumPy and the environment, 0 … 2³² − 1.
    speed_kph
        Constant speed [km/h], 10 … 200.
    surface
        Surface of the whole road (``dry``, ``wet``, ``snow``, ``ice``).
    duration_s
        Episode time limit [s].
    n_steps
        Steps per rollout before each policy update [-], ≥ 2.
    batch_size
        Minibatch size [-]; must divide ``n_steps``.
    n_epochs
        Passes over each rollout [-].
    learning_rate
        Adam step size [-], in (0, 1].
    gamma
        Discount factor [-], in (0, 1].
    verbose
        Stable-Baselines3 verbosity (0 silent, 1 progress, 2 debug).

    Returns
    -------
    Path
        The saved model's path.

    Raises
    ------
    ParameterError
        For an out-of-range or mistyped argument (before any training).
    """
    total = positive_int("total_timesteps", total_timesteps)
    seed_ = positive_int("seed", seed, 0, MAX_SEED)
    speed = in_range("speed_kph", speed_kph, 10.0, 200.0)
    surface_mu(surface)
    duration = in_range("duration_s", duration_s, 0.1, 24 * 3600.0)
    rollout = positive_int("n_steps", n_steps, 2)
    batch = positive_int("batch_size", batch_size, 2, rollout)
    if rollout % batch:
        raise ParameterError("batch_size", f"must divide n_steps = {rollout}, got {batch}")
    epochs = positive_int("n_epochs", n_epochs, 1, 1000)
    lr = in_range("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
    discount = in_range("gamma", gamma, 0.0, 1.0, low_open=True)
    verbosity = positive_int("verbose", verbose, 0, 2)
    target = _zip_path(out_path)

    road = RoadSpec(segments=((RoadSpec().length_m, surface),))
    env = SbwRoadEnv(road=road, speed_kph=speed, duration_s=duration)

    import torch
    from stable_baselines3 import PPO

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = PPO(
            "MlpPolicy",
            env,
            n_steps=rollout,
            batch_size=batch,
            n_epochs=epochs,
            learning_rate=lr,
            gamma=discount,
            seed=seed_,
            device="cpu",
            verbose=verbosity,
        )
        model.learn(total_timesteps=total, progress_bar=False)
    finally:
        torch.set_num_threads(threads)
        env.close()

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    try:
        model.save(tmp)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: train PPO and print a one-line summary; returns the exit status.

    Bad input prints ``error: <field>: <allowed range>`` on stderr and
    returns 2, writing no file.
    """
    parser = argparse.ArgumentParser(
        prog="python -m drivers.train",
        description="Train a PPO driver on sbw/Road-v0 and save it for make_driver('policy:PATH').",
    )
    parser.add_argument(
        "--out", required=True, help="model file to write (.zip appended if absent)"
    )
    parser.add_argument("--timesteps", type=int, required=True, help="environment steps to train")
    parser.add_argument("--seed", type=int, required=True, help="seed of PPO and the environment")
    parser.add_argument("--speed-kph", type=float, default=80.0, help="speed [km/h], 10 … 200")
    parser.add_argument(
        "--surface", default="dry", help=f"surface of the road: {', '.join(SURFACE_MU)}"
    )
    parser.add_argument("--duration-s", type=float, default=20.0, help="episode time limit [s]")
    parser.add_argument("--n-steps", type=int, default=1024, help="steps per PPO rollout")
    parser.add_argument(
        "--batch-size", type=int, default=64, help="PPO minibatch (divides n-steps)"
    )
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        path = train_ppo(
            out_path=args.out,
            total_timesteps=args.timesteps,
            seed=args.seed,
            speed_kph=args.speed_kph,
            surface=args.surface,
            duration_s=args.duration_s,
            n_steps=args.n_steps,
            batch_size=args.batch_size,
        )
    except SbwError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    wall_s = time.perf_counter() - start
    done = -(-args.timesteps // args.n_steps) * args.n_steps  # whole rollouts, one env
    print(
        f"saved PPO driver to {path} ({done} timesteps, seed {args.seed}, "
        f"{args.speed_kph:g} km/h on {args.surface}, {wall_s:.1f} s, "
        f"{done / wall_s:.0f} timesteps/s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
