"""Run one scenario: build its environment and driver, drive the episode, score it.

:func:`run_scenario` is what ``sbw-eval run`` and every batch worker call.
It depends only on the scenario (seeded env and driver), so the same
scenario gives the same tables in any process, worker count or engine.  The
1 kHz kernel output of every decision is streamed to a
:class:`~sbw_eval.spool.SampleSpool` on disk (memory stays flat in the
episode's length), the per-decision values into one preallocated array, and
the episode is scored after it ends (:mod:`sbw_eval.metrics.segments`, a
column at a time).

A process (each of its threads) keeps the own-road env of its last run and
resets it for the next run built from the same scenario but its seed (:func:`env_for`,
:func:`reuse_key`): a batch worker's runs of a seed axis build their env once.
A run on the kept env gives the tables a fresh env gives, value for value
(``tests/sbw_eval/batch/test_env_reuse.py``).

Containment of a plug-in controller: what the run prints goes to standard
error (:func:`sbw_eval.stack.controllers.plugin.stdout_to_stderr`), and the
run's wall time is checked after every driver decision against the
scenario's ``max_wall_s``: a run that takes longer raises
:class:`~sbw_eval.errors.RunTimeout`, which the batch records as a failed
run with ``end_reason = "timeout"`` (:func:`failed_episode`).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from drivers.base import to_action
from drivers.catalogue import lets_go_of_the_wheel, make_driver
from drivers.scripted import HandsOffDriver, TransitionDriver
from sbw_eval.errors import ParameterError, RunTimeout
from sbw_eval.history import STEP_COLUMNS, EpisodeHistory, StepColumns
from sbw_eval.spool import SampleSpool
from sbw_eval.stack import kernel as K
from sbw_eval.stack.controllers.plugin import stdout_to_stderr
from sbw_eval.stack.rack_loop import rack_loop_verdict
from sbw_eval.tables import DECISIONS, EPISODES, TEXT_DTYPES
from scenarios.schema import ENV_IDS, Scenario

EPISODE_COLUMNS = EPISODES.names
"""Columns of the per-episode table (one row per run, failed runs included;
declared by :data:`sbw_eval.tables.EPISODES`).

``end_reason`` is why the episode ended, one of :data:`envs.ego.END_REASONS`
(``error`` for a failed run, ``timeout`` for one stopped at its wall-time
limit); ``requested_duration_s`` [s] the scenario's
``duration_s``, beside the simulated ``duration_s`` [s]."""


SPOOL_BLOCK_STEPS = 1000
"""Decisions per block the 1 kHz output is written to disk in (20 s at 50 Hz) [-]."""

_NUMBER_COLUMNS = ("time_s", "s_m", "lateral_offset_m", "mu", "true_stiffness_ratio", "speed_mps")
"""The float columns of the step table, in the order :func:`drive_episode` fills
them, kept in one preallocated array during the run (the text columns in lists)."""
_TEXT_COLUMNS = ("segment_id", "surface")
_FILLED = (DECISIONS.of("float64"), DECISIONS.of(*TEXT_DTYPES), len(STEP_COLUMNS))
if _FILLED != (_NUMBER_COLUMNS, _TEXT_COLUMNS, len(_NUMBER_COLUMNS + _TEXT_COLUMNS)):
    raise ImportError("drive_episode does not fill every column of sbw_eval.tables.DECISIONS")


@dataclass(frozen=True)
class RunResult:
    """What one run produced.

    Attributes
    ----------
    history
        The full time history.
    segment_rows
        Per-segment rows (:func:`sbw_eval.metrics.segments.score_segment_rows`);
        :attr:`segments` is their table.
    episode
        Per-episode row (:data:`EPISODE_COLUMNS`).
    wall_s
        Wall time of the run [s] (not part of the tables: it is not reproducible).
    drive_cpu_s
        CPU time of this process in the decision loop [s]: the driver's
        decisions and the env's steps (the simulation itself), with the
        record of each step (not part of the tables).
    """

    history: EpisodeHistory
    segment_rows: list[dict[str, Any]]
    episode: dict[str, Any]
    wall_s: float
    drive_cpu_s: float = 0.0

    @functools.cached_property
    def segments(self) -> pd.DataFrame:
        """Per-segment table (:data:`sbw_eval.metrics.segments.SEGMENT_COLUMNS`)."""
        from sbw_eval.metrics.segments import segments_frame

        return segments_frame(self.segment_rows)

    def segments_table(self) -> Any:
        """:attr:`segments` as the arrow table its ``to_parquet`` writes, without the frame."""
        from sbw_eval.metrics.segments import segments_table

        return segments_table(self.segment_rows)


def make_env(scenario: Scenario) -> Any:
    """The environment of a scenario (:func:`scenarios.adapters.make_env`, one adapter per env)."""
    from scenarios.adapters import make_env as adapt

    return adapt(scenario)


@dataclass(frozen=True)
class _KeptEnv:
    """The own-road env of the last run of this thread, kept for the next run of its kind."""

    key: str
    env: Any
    table: Any
    """The steering-model table it was built with (a changed table file makes a new one)."""
    hand_damping_nms_per_rad: float
    """The hands' damping it was built with (a hands-off run sets it to 0)."""


_HERE = threading.local()
"""This thread's kept env (attribute ``kept``, a :class:`_KeptEnv` or absent,
:func:`env_for`): two threads of a process never share one."""


def _kept() -> _KeptEnv | None:
    kept: _KeptEnv | None = getattr(_HERE, "kept", None)
    return kept


def kept_env() -> Any | None:
    """The env this thread keeps for its next run (``None``: none)."""
    kept = _kept()
    return None if kept is None else kept.env


def reuse_key(scenario: Scenario) -> str | None:
    """What an env kept for reuse must have been built from (``None``: never reused).

    Only the own road's env (``sbw/Road-v0``) with built-in controller and
    actuator is reused: its ``reset`` with a seed restores every state of an
    episode (:class:`envs.road_env.SbwRoadEnv`, tested: a run on a reused
    env gives the same history and segment table, value for value, as on a
    fresh one).  A plug-in, whose code may keep state of its own, and the
    highway-env and SUMO envs, whose simulations keep theirs, get a fresh env
    every run.  The key is the whole resolved scenario but its seed (given
    to ``reset``) and wall-time limit: runs that differ in anything else
    (surface, speed, controller, driver, faults, duration, road) build
    their own env.
    """
    if scenario.env != "road" or ":" in scenario.controller or ":" in scenario.actuator:
        return None
    return scenario.model_dump_json(exclude={"seed", "max_wall_s"})


def env_for(scenario: Scenario) -> tuple[Any, bool]:
    """The env of a run and whether it is kept for the next one (:func:`reuse_key`).

    The env kept from this thread's last run when it was built from the
    same scenario (but the seed) and the same steering-model table, with the
    hands' damping it was built with; else a new one (:func:`make_env`),
    kept in place of the last one when its kind is reusable.  The caller
    resets it with the scenario's seed, and lets it go
    (:func:`release_env`) when its episode fails.
    """
    key = reuse_key(scenario)
    kept = _kept()
    if key is not None and kept is not None and kept.key == key:
        ego = kept.env.ego
        if ego.config.steering_table() is kept.table:
            if ego.hand_damping_nms_per_rad != kept.hand_damping_nms_per_rad:
                ego.set_hand_damping(kept.hand_damping_nms_per_rad)
            return kept.env, True
    release_env()
    env = make_env(scenario)
    if key is None:
        return env, False
    ego = env.ego
    _HERE.kept = _KeptEnv(key, env, ego.config.steering_table(), ego.hand_damping_nms_per_rad)
    return env, True


def release_env() -> None:
    """Close and forget the kept env (after a failed episode, or to free it)."""
    kept = _kept()
    if kept is not None:
        _HERE.kept = None
        kept.env.close()


def _meta(scenario: Scenario, run_id: str, driver: Any) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "run_id": run_id,
        "scenario": scenario.name,
        "env": scenario.env,
        "controller": scenario.controller,
        "actuator": scenario.actuator,
        "driver": scenario.driver.name,
        "seed": scenario.seed,
        "faults": scenario.faults_label,
    }
    if isinstance(driver, HandsOffDriver):
        meta["release_s"] = driver.release_s
    if isinstance(driver, TransitionDriver):
        meta["ramp"] = True
    record = getattr(driver, "policy_record", None)
    if record is not None:  # a learned policy: where it came from, its normalisation
        meta["policy_normalisation"] = str(record.get("normalisation"))
        meta["policy_notes"] = "; ".join(record.get("notes", []))
    return meta


def _check_wall_time(scenario: Scenario, started_s: float, simulated_s: float) -> None:
    """Raise :class:`RunTimeout` once the run has taken longer than ``max_wall_s``."""
    took = time.perf_counter() - started_s
    if took > scenario.max_wall_s:
        raise RunTimeout(
            "max_wall_s",
            f"the run took longer than {scenario.max_wall_s:g} s of wall time (stopped after "
            f"{took:.3g} s at {simulated_s:.3g} of {scenario.duration_s:g} s simulated); raise "
            "max_wall_s in the scenario or sweep, or speed up the controller",
        )


def _step_columns(
    numbers: np.ndarray, segment_ids: list[str], surfaces: list[str]
) -> StepColumns | pd.DataFrame:
    """The step table of a run as its columns (:class:`~sbw_eval.history.StepColumns`).

    ``numbers`` holds the float columns :data:`_NUMBER_COLUMNS` as rows
    (units as :data:`sbw_eval.tables.DECISIONS` declares).  Where a text
    value is not a ``str`` (an env's label of another type), the frame
    itself, which converts it as it always did.
    """
    filled = {c: numbers[i] for i, c in enumerate(_NUMBER_COLUMNS)}
    text = {"segment_id": segment_ids, "surface": surfaces}
    try:
        return StepColumns(filled, text)
    except ParameterError:
        return pd.DataFrame({c: text[c] if c in text else filled[c] for c in STEP_COLUMNS})


def drive_episode(
    scenario: Scenario, run_id: str, started_s: float | None = None
) -> tuple[EpisodeHistory, dict[str, Any]]:
    """Drive one episode of a scenario; returns its history and the env's end state.

    ``started_s`` (:func:`time.perf_counter`, default: now) is when the run
    began: its wall time is checked against ``scenario.max_wall_s`` after
    every decision.  The env is :func:`env_for`'s (kept from the last run of
    its kind, or new), reset with the scenario's seed.  The end state's
    ``drive_cpu_s`` is the CPU time [s] of the decision loop: the driver's
    decisions, the env's steps and the record of each (not a table column).

    Raises
    ------
    RunTimeout
        The run took longer than ``scenario.max_wall_s``.
    """
    started = time.perf_counter() if started_s is None else started_s
    env, kept = env_for(scenario)
    ended = False
    try:
        rack_loop = rack_loop_verdict(env.ego.config, scenario.speed.start_kph / 3.6, scenario.name)
        driver = make_driver(scenario.driver.name, env.dt_s, **scenario.driver.params)
        if lets_go_of_the_wheel(driver):
            env.ego.set_hand_damping(0.0)  # a driver who lets go has no hands on the wheel
        obs, info = env.reset(seed=scenario.seed)
        driver.reset(scenario.seed)
        n = env.ego.samples_per_step
        max_steps = round(scenario.duration_s / env.dt_s) + 1
        spool = SampleSpool(K.N_OUT, block_rows=n * SPOOL_BLOCK_STEPS)
        numbers = np.empty((len(_NUMBER_COLUMNS), max_steps))  # filled a decision at a time
        segment_ids: list[str] = []
        surfaces: list[str] = []
        k = 0
        term = trunc = False
        worst = 0.0
        loop_cpu_s = time.process_time()
        while not (term or trunc) and k < max_steps:
            obs, _, term, trunc, info = env.step(
                to_action(driver.act(obs, info), env.max_torque_nm)
            )
            spool.append(env.ego.out)
            truth = info["true_stiffness_ratio"]
            numbers[:, k] = (
                info["time_s"],
                info["s_m"],
                info["lateral_offset_m"],
                info["mu"],
                np.nan if truth is None else truth,
                obs[2],
            )
            segment_ids.append(str(info["segment_id"]))
            surfaces.append(info["surface"])
            worst = max(worst, abs(info["lateral_offset_m"]))
            k += 1
            _check_wall_time(scenario, started, float(info["time_s"]))
        drive_cpu_s = time.process_time() - loop_cpu_s
        steps = _step_columns(numbers[:, :k], segment_ids, surfaces)
        history = EpisodeHistory(
            meta=_meta(scenario, run_id, driver),
            samples=spool,
            steps=steps,
            samples_per_step=n,
            sample_time_s=env.ego.sample_time_s,
            hand_wheel_inertia_kgm2=env.ego.config.plant.inertia_kgm2,
            extra={"resolution_rad": env.ego.config.sensor.resolution_rad, "rack_loop": rack_loop},
        )
        diverged_at = env.ego.diverged_at_sample
        policy = getattr(driver, "policy_record", None)
        reason = info.get("end_reason") if (term or trunc) else None
        end = {
            "end_reason": "duration" if reason is None else str(reason),
            "requested_duration_s": float(scenario.duration_s),
            "duration_s": float(info["time_s"]),
            "collided": bool(info.get("collided", False)),
            "left_road": bool(info.get("off_road", False)),
            "diverged": bool(info["diverged"]),
            "diverged_at_s": math.nan
            if diverged_at is None
            else float(diverged_at * env.ego.sample_time_s),
            "max_abs_lateral_offset_m": float(worst),
            # in the run record and `run --json`, not a table column: where μ came from
            "friction_source": str(
                getattr(getattr(env, "unwrapped", env), "friction_source", "scenario segments")
            ),
            # a learned policy's source and normalisation (a bare zip says it has none)
            **({"policy": policy} if policy is not None else {}),
            "drive_cpu_s": drive_cpu_s,  # not in the episode row: RunResult.drive_cpu_s
        }
        ended = True
        return history, end
    finally:
        if not kept:
            env.close()
        elif not ended:  # an episode that raised may leave its env in any state
            release_env()


def run_scenario(scenario: Scenario, run_id: str, surface: str = "") -> RunResult:
    """Drive and score one scenario.

    Parameters
    ----------
    scenario
        A fully resolved scenario (no surface placeholder).
    run_id
        Id written into every row.
    surface
        Surface label of the run in the episode table.
    """
    from sbw_eval.metrics.segments import score_segment_rows

    start = time.perf_counter()
    with stdout_to_stderr():  # a plug-in's prints never reach a --json output
        history, end = drive_episode(scenario, run_id, start)
    drive_cpu_s = end.pop("drive_cpu_s")
    rows = score_segment_rows(history)
    episode = {
        "run_id": run_id,
        "scenario": scenario.name,
        "env": ENV_IDS[scenario.env],
        "controller": scenario.controller,
        "actuator": scenario.actuator,
        "driver": scenario.driver.name,
        "surface": surface or ",".join(sorted({s.surface for s in scenario.segments})),
        "speed_kph": scenario.speed.start_kph,
        "faults": scenario.faults_label,
        "seed": scenario.seed,
        "status": "ok",
        "error": "",
        **end,
        "n_segments": len(rows),
    }
    return RunResult(history, rows, episode, time.perf_counter() - start, drive_cpu_s)


def json_safe(row: dict[str, Any]) -> dict[str, Any]:
    """A row with non-finite floats as ``None`` (strict JSON has no NaN)."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


TIMEOUT_ERROR_PREFIX = f"{RunTimeout.__name__}: "
"""How the error text of a run stopped at its wall-time limit begins (the engines write
``Type: message``)."""


def failed_episode(row: dict[str, Any], error: str) -> dict[str, Any]:
    """The episode row of a run that failed (its parameters, the error, NaN results).

    ``end_reason`` is ``timeout`` when the error is a :class:`RunTimeout`
    (its text begins with :data:`TIMEOUT_ERROR_PREFIX`), ``error`` otherwise.
    """
    return {
        "run_id": row["run_id"],
        "scenario": row["scenario"],
        "env": ENV_IDS.get(row["env"], row["env"]),
        "controller": row["controller"],
        "actuator": row.get("actuator", "direct"),
        "driver": row["driver"],
        "surface": row["surface"],
        "speed_kph": row["speed_kph"],
        "faults": row["faults"],
        "seed": row["seed"],
        "status": "failed",
        "error": error,
        "end_reason": "timeout" if error.startswith(TIMEOUT_ERROR_PREFIX) else "error",
        "requested_duration_s": float(row.get("duration_s", math.nan)),
        "duration_s": math.nan,
        "collided": False,
        "left_road": False,
        "diverged": False,
        "diverged_at_s": math.nan,
        "max_abs_lateral_offset_m": math.nan,
        "n_segments": 0,
    }


HARD_STOP_GRACE_S = 10.0
"""How much longer than its ``max_wall_s`` the local batch engine waits for a run before it
kills the worker (a step that never returns cannot be stopped between decisions) [s]."""


def hard_limit_s(scenario: Scenario) -> float:
    """Wall time after which the batch engine stops a run's worker [s]."""
    return float(scenario.max_wall_s) + HARD_STOP_GRACE_S


def timeout_error(limit_s: float) -> str:
    """The error text of a run whose worker the batch stopped after ``limit_s`` [s]."""
    return (
        f"{TIMEOUT_ERROR_PREFIX}max_wall_s: the run did not come back within {limit_s:g} s of "
        f"wall time (its worker was stopped); raise max_wall_s or fix the controller"
    )
