"""The (observation, action) pairs of a batch folder, replayed, and behaviour cloning from them.

``sbw-eval train --algo bc --from BATCH_DIR --out BUNDLE`` calls
:func:`train_bc`: :func:`collect` the pairs, then fit them
(:func:`drivers.clone.fit_bc`).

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
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from drivers.base import to_action
from drivers.catalogue import lets_go_of_the_wheel, make_driver
from drivers.clone import bc_options, fit_bc
from sbw_eval.batch.engine import read_record, verify_run_files
from sbw_eval.errors import ParameterError
from scenarios.adapters import make_env
from scenarios.schema import scenario_from_dict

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
    found = []
    for r in rows:  # an ok run record, as the batch wrote it; its files must match it
        run_id = str(r["run_id"])
        rec = read_record(from_dir, run_id)
        if rec is None or rec["episode"]["status"] != "ok":
            continue  # failed, or not run yet
        problem = verify_run_files(from_dir, run_id, rec)
        if problem is not None:  # e.g. a history edited or cut short
            raise ParameterError("--from", f"run {run_id} is damaged: {problem}")
        found.append(r)
    if not found:
        raise ParameterError(
            "--from",
            f"{str(from_dir)!r} holds no finished run (an ok run record whose history and "
            "segment files match it)",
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
    out, seed, epochs, learning_rate, eval_duration_s, progress, command
        As :func:`drivers.clone.fit_bc`; checked before any run is replayed.

    Returns
    -------
    Path
        The bundle folder.
    """
    bc_options(out=out, seed=seed, epochs=epochs, learning_rate=learning_rate,
               eval_duration_s=eval_duration_s)  # fmt: skip
    x, y, ids = collect(from_dir, progress)
    return fit_bc(
        x, y, out=out, source={"from": str(Path(from_dir).resolve()), "runs": ids}, seed=seed,
        epochs=epochs, learning_rate=learning_rate, eval_duration_s=eval_duration_s,
        progress=progress, command=command or f"sbw-eval train --algo bc --from {from_dir}",
    )  # fmt: skip
