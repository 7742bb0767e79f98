"""Train a learned driver and save it as a policy bundle (:mod:`drivers.bundle`).

Two algorithms:

* ``ppo`` (default) — Stable-Baselines3 PPO on ``sbw/Road-v0``.  Several
  environments run in subprocesses (``SubprocVecEnv``; one in-process env
  when ``--n-envs 1``), observations and rewards are normalised by
  ``VecNormalize``, a progress bar (rich; one plain line per rollout when
  the output is not a terminal) shows steps and the latest evaluation, and
  every ``--eval-every`` steps the deterministic policy drives the
  evaluation episode (60 s at 80 km/h on dry, the road's plan repeated) with
  the current statistics.  The best evaluated policy (longest time on the
  road, then smallest max |offset|) is the one saved: its network's weights
  and statistics are taken from memory (nothing is pickled on the way).  Each training
  episode starts at a speed drawn from ``--speed-kph`` ± ``--speed-spread-kph``
  on a road long enough for the whole ``--duration-s``, so the agent meets
  both curves of the default plan and a range of speeds.
* ``bc`` — behaviour cloning from the histories of a batch folder
  (``--from DIR``): a small MLP fitted by least squares (Adam, mini-batches)
  to the recorded driver torque from the recorded observation, saved with
  its observation statistics.

Either way the output folder must be new or empty (checked before any
training) and the result is a safe bundle (:mod:`drivers.bundle`: card,
weights, statistics; no pickle) written atomically (temporary folder renamed
into place), whose card holds the algorithm, env id and
kwargs, observation version, training command, seed, steps and the
evaluation measured at the end (dry, wet and snow).

Reproducibility: the same seed and settings give the same policy on the same
machine and library versions (PPO, torch, NumPy and each environment are
seeded; torch runs on the CPU with one intra-op thread while training).

Command line (also ``sbw-eval train``)::

    python -m drivers.train --out DIR [--timesteps N] [--seed S] [--n-envs K] ...
    sbw-eval train --algo bc --from BATCH_DIR --out DIR   (behaviour cloning: sbw-eval only)
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from drivers.bundle import (
    ObsNormaliser,
    check_out_folder,
    library_versions,
    load_policy,
    write_bundle,
)
from drivers.train_args import DEFAULT_TIMESTEPS, add_arguments
from envs.road_env import SbwRoadEnv
from envs.road_geometry import road_for
from sbw_eval.errors import ParameterError, SbwError
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range, positive_int

MAX_SEED = 2**32 - 1
"""Largest seed NumPy's legacy seeding (used by Stable-Baselines3) accepts."""


EVAL_SPEED_KPH = 80.0
EVAL_DURATION_S = 60.0
EVAL_SURFACES = ("dry", "wet", "snow")
"""The final evaluation: 60 s at 80 km/h on each (the first, dry, also during training)."""

LOG_STD_INIT = -1.0
"""Initial log standard deviation of PPO's action noise: σ = 0.37 (3 N·m), not 1 (8 N·m),
which throws the car off the road within about a second and leaves little to learn from."""


class SpeedSpread(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """Start each episode at a speed drawn uniformly from ``[low_kph, high_kph]``.

    The draws come from a generator seeded by ``reset(seed=...)``, so a
    seeded run draws the same speeds.
    """

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray], low_kph: float, high_kph: float):
        super().__init__(env)
        self.low_kph = float(low_kph)
        self.high_kph = float(high_kph)
        self._rng = np.random.default_rng(0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset at a drawn speed (``options`` may still set one)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        opts = dict(options or {})
        if "speed_kph" not in opts:
            opts["speed_kph"] = float(self._rng.uniform(self.low_kph, self.high_kph))
        return self.env.reset(seed=seed, options=opts)


def make_train_env(
    surface: str, speed_kph: float, spread_kph: float, duration_s: float
) -> gym.Env[np.ndarray, np.ndarray]:
    """One training environment (module-level, so subprocesses can build it)."""
    low, high = max(10.0, speed_kph - spread_kph), min(200.0, speed_kph + spread_kph)
    env = SbwRoadEnv(
        road=road_for(surface, high, duration_s), speed_kph=speed_kph, duration_s=duration_s
    )
    return SpeedSpread(env, low, high) if high > low else env


def evaluate(
    act: Callable[[np.ndarray], np.ndarray],
    surface: str = "dry",
    speed_kph: float = EVAL_SPEED_KPH,
    duration_s: float = EVAL_DURATION_S,
    seed: int = 0,
) -> dict[str, Any]:
    """Drive one deterministic episode on ``sbw/Road-v0``; returns time, max |offset|, end.

    Parameters
    ----------
    act
        Raw observation → normalised action.
    surface, speed_kph, duration_s, seed
        The episode (the road's plan repeated to last it).
    """
    env = SbwRoadEnv(
        road=road_for(surface, speed_kph, duration_s), speed_kph=speed_kph, duration_s=duration_s
    )
    try:
        obs, info = env.reset(seed=seed)
        worst, term, trunc = 0.0, False, False
        while not (term or trunc):
            a = np.clip(np.asarray(act(obs), dtype=np.float32).reshape(1), -1.0, 1.0)
            obs, _, term, trunc, info = env.step(a)
            worst = max(worst, abs(float(info["lateral_offset_m"])))
        return {
            "surface": surface,
            "speed_kph": speed_kph,
            "requested_s": duration_s,
            "time_s": round(float(info["time_s"]), 3),
            "max_abs_offset_m": round(worst, 4),
            "end_reason": str(info["end_reason"]),
        }
    finally:
        env.close()


def _score(result: dict[str, Any]) -> tuple[float, float]:
    """Ordering of evaluations: longer on the road, then smaller max |offset|."""
    return (float(result["time_s"]), -float(result["max_abs_offset_m"]))


def _normaliser(venv: Any) -> ObsNormaliser:
    return ObsNormaliser(
        np.array(venv.obs_rms.mean, dtype=np.float64), np.array(venv.obs_rms.var, dtype=np.float64),
        float(venv.epsilon), float(venv.clip_obs),
    )  # fmt: skip


def _make_callback(total: int, eval_every: int, eval_s: float, progress: bool) -> Any:
    """The training callback: progress display, periodic evaluation, best snapshot."""
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainProgress(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.best: dict[str, Any] | None = None
            self.best_steps = 0
            self.best_policy: tuple[Any, ObsNormaliser] | None = None
            self.evaluations: list[dict[str, Any]] = []
            self._next_eval = eval_every
            self._bar: Any = None
            self._task: Any = None
            self._t0 = time.perf_counter()
            self._cpu0 = time.process_time()
            self._last = "no evaluation yet"

        def _on_training_start(self) -> None:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            console = Console(stderr=True)
            self._console = console
            if progress and console.is_terminal:
                self._bar = Progress(
                    TextColumn("[bold]train"), BarColumn(),
                    TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                    TextColumn("{task.fields[note]}"), console=console,
                )  # fmt: skip
                self._task = self._bar.add_task("train", total=total, note=self._last)
                self._bar.start()

        def _say(self, text: str) -> None:
            if not progress:
                return
            if self._bar is not None:
                self._bar.console.print(text)
            else:
                print(text, file=sys.stderr, flush=True)

        def _on_step(self) -> bool:
            if self._bar is not None:
                self._bar.update(self._task, completed=self.num_timesteps, note=self._last)
            if self.num_timesteps >= self._next_eval:
                self._next_eval += eval_every
                self._evaluate()
            return True

        def _on_rollout_end(self) -> None:
            if self._bar is None:
                wall = time.perf_counter() - self._t0
                buf = self.model.ep_info_buffer
                ep = np.mean([e["l"] for e in buf]) if buf else float("nan")
                self._say(
                    f"train {self.num_timesteps}/{total} steps, {wall:.0f} s wall, "
                    f"{self.num_timesteps / max(wall, 1e-9):.0f} steps/s, mean episode {ep:.0f} "
                    f"steps; {self._last}"
                )

        def _evaluate(self) -> None:
            norm = _normaliser(self.model.get_env())
            model = self.model

            def act(obs: np.ndarray) -> np.ndarray:
                return model.predict(norm(obs), deterministic=True)[0]

            result = evaluate(act, duration_s=eval_s)
            result["steps"] = int(self.num_timesteps)
            self.evaluations.append(result)
            self._last = (
                f"eval @ {self.num_timesteps}: {result['time_s']:.1f} s, "
                f"max |offset| {result['max_abs_offset_m']:.2f} m ({result['end_reason']})"
            )
            self._say(self._last)
            if self.best is None or _score(result) > _score(self.best):
                self.best = result
                self.best_steps = int(self.num_timesteps)
                from drivers.bundle_import import sb3_network

                # the weights and statistics copied out of memory: nothing pickled
                self.best_policy = (sb3_network(self.model, "the trained PPO"), norm)

        def _on_training_end(self) -> None:
            if self._bar is not None:
                self._bar.update(self._task, completed=self.num_timesteps, note=self._last)
                self._bar.stop()

    return TrainProgress()


def train_ppo(
    *,
    out: str | Path,
    total_timesteps: int = DEFAULT_TIMESTEPS,
    seed: int = 0,
    n_envs: int = 2,
    speed_kph: float = 80.0,
    speed_spread_kph: float = 20.0,
    surface: str = "dry",
    duration_s: float = 60.0,
    n_steps: int = 1024,
    batch_size: int = 256,
    n_epochs: int = 10,
    learning_rate: float = 3e-4,
    gamma: float = 0.99,
    eval_every: int = 32_768,
    eval_duration_s: float = EVAL_DURATION_S,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Train PPO with VecNormalize on ``sbw/Road-v0`` and save the best policy as a bundle.

    Parameters
    ----------
    out
        Bundle folder to write: new or empty (checked before training).
    total_timesteps
        Environment steps over all envs (50 per second of driving) [-];
        PPO rounds up to whole rollouts of ``n_envs · n_steps``.
    seed
        Seed of PPO, torch, NumPy and the environments, 0 … 2³² − 1.
    n_envs
        Environments, each in its own subprocess when more than one, 1 … 64.
    speed_kph
        Centre of the training speeds [km/h], 10 … 200.
    speed_spread_kph
        Half-width of the uniform speed draw per episode [km/h], 0 … 100.
    surface
        Surface of the training road.
    duration_s
        Training episode limit [s].
    n_steps
        Steps per env per rollout [-], ≥ 2.
    batch_size
        Minibatch [-]; must divide ``n_envs · n_steps``.
    n_epochs, learning_rate, gamma
        PPO's.
    eval_every
        Steps between evaluations (at 80 km/h on dry) [-].
    eval_duration_s
        Length of each evaluation episode [s] (60 s: the lane-keeping test).
    progress
        Show the progress bar / per-rollout lines on stderr.
    command
        Training command to record in the card (default: rebuilt from the
        arguments).

    Returns
    -------
    Path
        The bundle folder.

    Raises
    ------
    ParameterError
        For an out-of-range or mistyped argument or an ``out`` folder that is
        not empty (before any training).
    """
    run = _TrainRun.validated(
        out=out, total_timesteps=total_timesteps, seed=seed, n_envs=n_envs,
        speed_kph=speed_kph, speed_spread_kph=speed_spread_kph, surface=surface,
        duration_s=duration_s, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs,
        learning_rate=learning_rate, gamma=gamma, eval_every=eval_every,
        eval_duration_s=eval_duration_s,
    )  # fmt: skip

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = _vec_env(run, surface)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=run.discount)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t0, cpu0, children_cpu0 = time.perf_counter(), time.process_time(), _children_cpu_s()
    with tempfile.TemporaryDirectory(prefix=".sbw-train-") as snap:
        snapshot = Path(snap)
        callback = _make_callback(run.total, run.every, run.eval_s, progress)
        try:
            model = PPO(
                "MlpPolicy", venv, n_steps=run.rollout, batch_size=run.batch,
                n_epochs=run.epochs, learning_rate=run.lr, gamma=run.discount, seed=run.seed,
                device="cpu", verbose=0,
                policy_kwargs={"log_std_init": LOG_STD_INIT},
            )  # fmt: skip
            model.learn(total_timesteps=run.total, callback=callback, progress_bar=False)
            if not callback.evaluations or callback.evaluations[-1]["steps"] != model.num_timesteps:
                callback._evaluate()  # the final policy competes with the periodic ones
        finally:
            torch.set_num_threads(threads)
            venv.close()
        children_cpu = _children_cpu_s() - children_cpu0
        wall_s = time.perf_counter() - t0
        cpu_s = time.process_time() - cpu0 + children_cpu
        assert callback.best_policy is not None  # evaluated at least once above
        network, normaliser = callback.best_policy
        base = {"algorithm": "PPO", "normalisation": "vecnormalize", "env_id": "sbw/Road-v0"}
        staged = write_bundle(snapshot / "staged", base, network, normaliser)
        played = load_policy(staged)
        final = [evaluate(played.predict, s, duration_s=run.eval_s) for s in EVAL_SURFACES]
        card = _card(
            run, surface, command, int(model.num_timesteps), callback, final,
            wall_s=wall_s, cpu_s=cpu_s,
        )  # fmt: skip
        return write_bundle(run.target, card, network, normaliser)


def _vec_env(run: _TrainRun, surface: str) -> Any:
    """The training envs: one per worker, each in a spawned subprocess when more than one."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    env_kwargs = {
        "surface": surface, "speed_kph": run.speed, "spread_kph": run.spread,
        "duration_s": run.duration,
    }  # fmt: skip
    return make_vec_env(
        make_train_env, n_envs=run.envs, seed=run.seed, env_kwargs=env_kwargs,
        vec_env_cls=SubprocVecEnv if run.envs > 1 else DummyVecEnv,
        # spawned workers are this process's children: their CPU time is counted
        vec_env_kwargs={"start_method": "spawn"} if run.envs > 1 else None,
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class _TrainRun:
    """:func:`train_ppo`'s arguments, validated (names as the body uses them)."""

    total: int
    seed: int
    envs: int
    speed: float
    spread: float
    duration: float
    rollout: int
    batch: int
    epochs: int
    lr: float
    discount: float
    every: int
    eval_s: float
    target: Path

    @classmethod
    def validated(
        cls, *, out: str | Path, total_timesteps: int, seed: int, n_envs: int,
        speed_kph: float, speed_spread_kph: float, surface: str, duration_s: float,
        n_steps: int, batch_size: int, n_epochs: int, learning_rate: float, gamma: float,
        eval_every: int, eval_duration_s: float,
    ) -> _TrainRun:  # fmt: skip
        """Check every argument (ranges in :func:`train_ppo`) before any training."""
        total = positive_int("total_timesteps", total_timesteps)
        seed_ = positive_int("seed", seed, 0, MAX_SEED)
        envs = positive_int("n_envs", n_envs, 1, 64)
        speed = in_range("speed_kph", speed_kph, 10.0, 200.0)
        spread = in_range("speed_spread_kph", speed_spread_kph, 0.0, 100.0)
        surface_mu(surface)
        duration = in_range("duration_s", duration_s, 0.1, 24 * 3600.0)
        rollout = positive_int("n_steps", n_steps, 2)
        batch = positive_int("batch_size", batch_size, 2, rollout * envs)
        if (rollout * envs) % batch:
            raise ParameterError(
                "batch_size", f"must divide n_envs · n_steps = {rollout * envs}, got {batch}"
            )
        epochs = positive_int("n_epochs", n_epochs, 1, 1000)
        lr = in_range("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
        discount = in_range("gamma", gamma, 0.0, 1.0, low_open=True)
        every = positive_int("eval_every", eval_every, 1)
        eval_s = in_range("eval_duration_s", eval_duration_s, 0.1, 3600.0)
        target = check_out_folder(out)
        return cls(
            total=total, seed=seed_, envs=envs, speed=speed, spread=spread,
            duration=duration, rollout=rollout, batch=batch, epochs=epochs, lr=lr,
            discount=discount, every=every, eval_s=eval_s, target=target,
        )  # fmt: skip


def _card(
    run: _TrainRun,
    surface: str,
    command: str | None,
    timesteps: int,
    callback: Any,
    final: list[Any],
    *,
    wall_s: float,
    cpu_s: float,
) -> dict[str, Any]:
    """The bundle's card of a finished training run (what ran, how long, how it scored)."""
    total, seed_, envs, speed, spread = run.total, run.seed, run.envs, run.speed, run.spread
    duration, rollout, batch, epochs = run.duration, run.rollout, run.batch, run.epochs
    lr, discount, every, target = run.lr, run.discount, run.every, run.target
    return {
        "algorithm": "PPO",
        "env_id": "sbw/Road-v0",
        "env_kwargs": {
            "road": "default plan repeated, one surface", "surface": surface,
            "speed_kph": speed, "speed_spread_kph": spread, "duration_s": duration,
            "decision_hz": 50, "max_torque_nm": 8.0,
        },
        "max_torque_nm": 8.0,
        "normalisation": "vecnormalize",
        "training_command": command or _command(
            out=target, timesteps=total, seed=seed_, n_envs=envs, speed_kph=speed,
            speed_spread_kph=spread, surface=surface, duration_s=duration,
            n_steps=rollout, batch_size=batch, eval_every=every,
        ),
        "seed": seed_,
        "timesteps": timesteps,
        "selected_at_timesteps": callback.best_steps,
        "hyperparameters": {
            "n_envs": envs, "n_steps": rollout, "batch_size": batch, "n_epochs": epochs,
            "learning_rate": lr, "gamma": discount, "policy": "MlpPolicy",
            "log_std_init": LOG_STD_INIT,
            "vecnormalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0},
        },
        "training_wall_s": round(wall_s, 1),
        "training_cpu_s": round(cpu_s, 1),
        "evaluation": {"during_training": callback.evaluations, "final": final},
        "library_versions": library_versions(),
    }  # fmt: skip


def _children_cpu_s() -> float:
    """CPU time of finished child processes (the subprocess envs) [s]."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def _command(**kw: Any) -> str:
    parts = ["sbw-eval", "train"]
    for key, value in kw.items():
        parts += [f"--{key.replace('_', '-')}", str(value)]
    return shlex.join(parts)


def run(
    args: argparse.Namespace,
    argv: Sequence[str] | None = None,
    clone: Callable[..., Path] | None = None,
) -> int:
    """Run the parsed training command; prints a summary, returns the exit status.

    Parameters
    ----------
    args
        The parsed arguments (:func:`drivers.train_args.add_arguments`).
    argv
        The command line to record in the card (default ``sys.argv[1:]``).
    clone
        Behaviour cloning from a batch folder (``--algo bc``), called with
        ``from_dir, out, seed, epochs, command, progress``: the command line
        passes :func:`sbw_eval.studies.clone.train_bc`; without it ``--algo bc``
        is refused (it replays a batch, which drivers do not import).
    """
    command = shlex.join(["sbw-eval", "train", *(argv if argv is not None else sys.argv[1:])])
    start = time.perf_counter()
    try:
        if args.algo == "bc":
            if args.from_dir is None:
                raise ParameterError("--from", "--algo bc needs --from BATCH_DIR")
            if clone is None:
                raise ParameterError(
                    "--algo", "bc replays a batch folder: run `sbw-eval train --algo bc --from DIR`"
                )
            path = clone(
                from_dir=args.from_dir, out=args.out, seed=args.seed, epochs=args.epochs,
                command=command, progress=not args.quiet,
            )  # fmt: skip
        else:
            if args.from_dir is not None:
                raise ParameterError("--from", "only --algo bc reads a batch folder")
            path = train_ppo(
                out=args.out, total_timesteps=args.timesteps, seed=args.seed, n_envs=args.n_envs,
                speed_kph=args.speed_kph, speed_spread_kph=args.speed_spread_kph,
                surface=args.surface, duration_s=args.duration_s, n_steps=args.n_steps,
                batch_size=args.batch_size, eval_every=args.eval_every,
                progress=not args.quiet, command=command,
            )  # fmt: skip
    except SbwError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from drivers.bundle import read_card

    card = read_card(path)
    final = card.get("evaluation", {}).get("final", [])
    evals = "; ".join(
        f"{e['surface']}: {e['time_s']:.1f}/{e['requested_s']:.0f} s, "
        f"max |offset| {e['max_abs_offset_m']:.2f} m"
        for e in final
    )
    print(
        f"saved {card['algorithm']} bundle to {path} ({card.get('timesteps')} steps, seed "
        f"{card.get('seed')}, {time.perf_counter() - start:.0f} s wall"
        + (f", {card['training_cpu_s']:.0f} s CPU" if "training_cpu_s" in card else "")
        + (f"; evaluation at 80 km/h {evals}" if evals else "")
        + ")"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: train and save a bundle; returns the exit status.

    Bad input prints ``error: <field>: <allowed range>`` on stderr and
    returns 2, writing no bundle.
    """
    parser = argparse.ArgumentParser(
        prog="python -m drivers.train",
        description="Train a driver (PPO on sbw/Road-v0, or behaviour cloning from a batch "
        "folder) and save a policy bundle for make_driver('policy:DIR').",
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args, argv)


if __name__ == "__main__":
    raise SystemExit(main())
