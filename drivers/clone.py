"""Behaviour cloning from a batch folder: fit a driver model to recorded driving.

``sbw-eval train --algo bc --from BATCH_DIR --out BUNDLE`` fits a small MLP
(observation → normalised hand-wheel torque) to the driving recorded in a
batch folder and saves it as a policy bundle (:mod:`drivers.bundle`,
``algorithm = "BC"``) that ``policy:BUNDLE`` plays.

Where the pairs come from: a batch folder stores, per run, the resolved
scenario (``sweep.json``) and a decimated 100 Hz kernel history
(``histories/<run_id>.parquet``), which lacks part of the observation
(heading error, path curvature ahead).  Every run is deterministic given its
scenario, so each finished run is replayed — its environment and driver
rebuilt from the resolved scenario and seed — and the observation and
driver action of every decision are taken from the replay.  The replay is
checked against the stored history (the lateral offset at every stored
sample); a run whose replay differs (a folder from another
version of the package, an edited file) is refused, naming the run.

The model: inputs standardised by the pairs' mean and standard deviation
(stored inside the TorchScript module, so ``policy.pt`` is self-contained),
two hidden layers of 64 ``tanh`` units, a ``tanh`` output in [-1, 1]; fitted
by mean-squared error with Adam (mini-batches of 256, seeded).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from drivers.base import to_action
from drivers.bundle import TORCH_NAME, library_versions, load_policy, write_bundle
from sbw_eval.errors import ParameterError
from sbw_eval.validation import in_range, positive_int

HIDDEN = 64
"""Width of the two hidden layers."""

REPLAY_TOLERANCE_M = 1e-3
"""Largest accepted difference of replayed and stored lateral offset [m]."""


def _runs(from_dir: Path) -> list[dict[str, Any]]:
    """The finished runs of a batch folder (sweep row with its resolved scenario)."""
    sweep = from_dir / "sweep.json"
    if not sweep.is_file():
        raise ParameterError("--from", f"{str(from_dir)!r} is not a batch folder (no sweep.json)")
    try:
        rows = json.loads(sweep.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError("--from", f"{str(sweep)!r} cannot be read ({exc})") from None
    found = [r for r in rows if (from_dir / "histories" / f"{r['run_id']}.parquet").is_file()]
    if not found:
        raise ParameterError(
            "--from", f"{str(from_dir)!r} holds no finished run (no histories/<run_id>.parquet)"
        )
    return found


def replay_run(row: dict[str, Any], history: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Observations and actions of one run, replayed from its resolved scenario.

    Parameters
    ----------
    row
        The run's entry of ``sweep.json`` (``run_id``, ``resolved``).
    history
        Its stored history table.

    Returns
    -------
    tuple of ndarray
        ``(n, 11)`` observations (float32) and ``(n,)`` normalised actions.

    Raises
    ------
    ParameterError
        If the replay does not reproduce the stored history (field ``--from``).
    """
    from drivers.catalogue import lets_go_of_the_wheel, make_driver
    from sbw_eval.batch.runner import make_env
    from scenarios.schema import scenario_from_dict

    scenario = scenario_from_dict(row["resolved"], f"sweep.json run {row['run_id']}")
    env = make_env(scenario)
    obs_rows: list[np.ndarray] = []
    actions: list[float] = []
    offsets: list[float] = []
    try:
        driver = make_driver(scenario.driver.name, env.dt_s, **scenario.driver.params)
        if lets_go_of_the_wheel(driver):
            env.ego.set_hand_damping(0.0)
        obs, info = env.reset(seed=scenario.seed)
        driver.reset(scenario.seed)
        max_steps = round(scenario.duration_s / env.dt_s) + 1
        term = trunc = False
        while not (term or trunc) and len(actions) < max_steps:
            action = to_action(driver.act(obs, info), env.max_torque_nm)
            obs_rows.append(np.asarray(obs, dtype=np.float32))
            actions.append(float(action[0]))
            obs, _, term, trunc, info = env.step(action)
            offsets.append(float(info["lateral_offset_m"]))
        dt = env.dt_s
    finally:
        env.close()
    _check_replay(row["run_id"], history, np.array(offsets), dt)
    return np.stack(obs_rows), np.array(actions)


def _check_replay(run_id: str, history: pd.DataFrame, offsets: np.ndarray, dt: float) -> None:
    """Refuse a replay whose lateral offset differs from the stored history's."""
    t = history["time_s"].to_numpy()
    step = np.minimum(np.floor(t / dt + 1e-9).astype(int), len(offsets) - 1)
    diff = np.abs(history["lateral_offset_m"].to_numpy() - offsets[step])
    worst = float(np.nanmax(diff)) if diff.size else 0.0
    if len(offsets) * dt < float(t[-1]) - 1e-6 or worst > REPLAY_TOLERANCE_M:
        raise ParameterError(
            "--from",
            f"run {run_id} does not replay its stored history (lateral offset differs by up to "
            f"{worst:.3g} m over {len(offsets)} decisions): the folder comes from another "
            "version of the package or was edited",
        )


def collect(from_dir: str | Path, progress: bool = False) -> tuple[np.ndarray, np.ndarray, list]:
    """All (observation, action) pairs of a batch folder and the run ids they came from."""
    folder = Path(from_dir)
    xs, ys, ids = [], [], []
    runs = _runs(folder)
    for k, row in enumerate(runs):
        hist = pd.read_parquet(folder / "histories" / f"{row['run_id']}.parquet")
        x, y = replay_run(row, hist)
        xs.append(x)
        ys.append(y)
        ids.append(row["run_id"])
        if progress:
            print(f"bc: replayed {k + 1}/{len(runs)} {row['run_id']} ({len(y)} decisions)",
                  file=sys.stderr, flush=True)  # fmt: skip
    return np.concatenate(xs), np.concatenate(ys), ids


def _module(mean: np.ndarray, std: np.ndarray, seed: int) -> Any:
    import torch

    torch.manual_seed(seed)

    class Clone(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(std, dtype=torch.float32))
            self.net = torch.nn.Sequential(
                torch.nn.Linear(mean.size, HIDDEN), torch.nn.Tanh(),
                torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.Tanh(),
                torch.nn.Linear(HIDDEN, 1), torch.nn.Tanh(),
            )  # fmt: skip

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            z = torch.clamp((x - self.mean) / self.std, -10.0, 10.0)  # type: ignore[operator]
            return self.net(z)

    return Clone()


def train_bc(
    *,
    from_dir: str | Path,
    out: str | Path,
    seed: int = 0,
    epochs: int = 200,
    learning_rate: float = 1e-3,
    eval_duration_s: float = 60.0,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Fit a behaviour-cloning driver to a batch folder and save it as a bundle.

    Parameters
    ----------
    from_dir
        Batch folder (``sbw-eval batch``) whose finished runs to clone.
    out
        Bundle folder to write.
    seed
        Seed of the initial weights and the mini-batch order.
    epochs
        Passes over the pairs [-], 1 … 100000.
    learning_rate
        Adam step size, in (0, 1].
    eval_duration_s
        Length of each evaluation episode (80 km/h, dry, wet, snow) [s].
    progress
        Print progress on stderr.
    command
        Training command to record in the card.

    Returns
    -------
    Path
        The bundle folder.
    """
    seed_ = positive_int("seed", seed, 0, 2**32 - 1)
    n_epochs = positive_int("epochs", epochs, 1, 100_000)
    lr = in_range("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
    eval_s = in_range("eval_duration_s", eval_duration_s, 0.1, 3600.0)
    target = Path(out)
    if target.exists() and not target.is_dir():
        raise ParameterError("out", f"{str(out)!r} is a file; a bundle is a folder")
    import torch

    t0, cpu0 = time.perf_counter(), time.process_time()
    x, y, ids = collect(from_dir, progress)
    mean = x.mean(axis=0).astype(np.float64)
    std = np.maximum(x.std(axis=0), 1e-6).astype(np.float64)
    module = _module(mean, std, seed_)
    xt = torch.from_numpy(x)
    yt = torch.from_numpy(y.astype(np.float32)).reshape(-1, 1)
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed_)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    loss_value = math.nan
    try:
        for epoch in range(n_epochs):
            order = torch.randperm(len(xt), generator=gen)
            total = 0.0
            for start in range(0, len(xt), 256):
                idx = order[start : start + 256]
                loss = torch.mean((module(xt[idx]) - yt[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            loss_value = total / len(xt)
            if progress and (epoch + 1) % max(1, n_epochs // 10) == 0:
                print(f"bc: epoch {epoch + 1}/{n_epochs}, mse {loss_value:.3g}",
                      file=sys.stderr, flush=True)  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    module.eval()
    from drivers.train import EVAL_SURFACES, evaluate

    with tempfile.TemporaryDirectory(prefix=".sbw-bc-") as tmp:
        pt = Path(tmp) / TORCH_NAME
        torch.jit.save(torch.jit.script(module), str(pt))
        files = {TORCH_NAME: pt}
        base = {"algorithm": "BC", "normalisation": "in-model", "env_id": "sbw/Road-v0"}
        staged = write_bundle(Path(tmp) / "staged", base, files)
        played = load_policy(staged)
        final = [evaluate(played.predict, s, duration_s=eval_s) for s in EVAL_SURFACES]
        card = {
            **base,
            "env_kwargs": {"from": str(Path(from_dir).resolve()), "runs": ids},
            "max_torque_nm": 8.0,
            "training_command": command or f"sbw-eval train --algo bc --from {from_dir}",
            "seed": seed_,
            "timesteps": len(y),
            "hyperparameters": {
                "hidden": [HIDDEN, HIDDEN],
                "activation": "tanh",
                "epochs": n_epochs,
                "learning_rate": lr,
                "batch_size": 256,
                "loss": "mse",
            },
            "training_mse": loss_value,
            "training_wall_s": round(time.perf_counter() - t0, 1),
            "training_cpu_s": round(time.process_time() - cpu0, 1),
            "evaluation": {"final": final},
            "library_versions": library_versions(),
        }
        return write_bundle(target, card, files)
