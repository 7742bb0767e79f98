"""Feel comparison of 7.3 (Fig. 7.15).

The proposed controller against the two baselines on the same rough-road run,
with equal low-frequency feel.

All three drive the same scenario — a 0.3 Hz weave on gravel (band-limited
5–50 Hz rack torque) with a curb strike, or on a smooth road — and each
baseline's gain is tuned on that run so that its low-frequency on-centre
torque gradient matches the proposed controller's (secant iterations on the
gain, to within 2 %).  Low-frequency feel (gradient, hysteresis) is scored on
the motor torque low-passed at ``FEEL_CUTOFF_HZ`` (zero phase); the
high-frequency content is the 5–50 Hz RMS of the raw motor torque.  The
driver's arm tracks the same target angle in every run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal

from sbw_eval.errors import ParameterError
from sbw_eval.metrics.feel import (
    hf_torque_rms_nm,
    hysteresis,
    torque_at_zero_angle_nm,
    torque_gradient_nm_per_deg,
)
from sbw_eval.stack.feel import BaselineParams
from sbw_eval.stack.simulate import SbwConfig, SbwInputs, run_reference, simulate
from sbw_eval.stack.vehicle import curb_strike_torque, gravel_torque_sequence
from sbw_eval.studies.road_estimate import study_config, weave_amplitude_rad
from sbw_eval.surfaces import SURFACES
from sbw_eval.validation import in_range

SCENARIOS = ("gravel", "smooth")
"""Road of the comparison: ``gravel`` (with a curb strike) or ``smooth``."""
COMPARED = ("proposed", "rack-force", "position-error")
GRADIENT_WINDOW_DEG = 10.0
"""On-centre window of the torque gradient [deg]."""
GRAVEL_RMS_NM = SURFACES["gravel"].disturbance_nm
"""RMS of the gravel torque on the rack, rack-steer coordinates [N·m]."""
FEEL_CUTOFF_HZ = 2.0
"""Low-pass of the torque for the low-frequency feel metrics [Hz]."""
CURB_NM = SURFACES["curb"].disturbance_nm
"""Peak of the curb strike on the rack [N·m] (about five times the steady rack load of
the weave), a 30 ms half-sine at half time."""


def _inputs(speed_kph: float, duration_s: float, disturbance: np.ndarray | float) -> SbwInputs:
    v = speed_kph / 3.6
    t = np.arange(round(duration_s * 1000)) * 1e-3
    amp = 0.5 * weave_amplitude_rad(v)  # about 0.15 g: the on-centre range
    return SbwInputs(
        duration_s=duration_s, target_angle_rad=amp * np.sin(2 * np.pi * 0.3 * t), speed_mps=v,
        mu=0.85, rack_disturbance_nm=disturbance,
    )  # fmt: skip


def low_frequency(torque_nm: np.ndarray, sample_time_s: float = 1e-3) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass at ``FEEL_CUTOFF_HZ``."""
    sos = signal.butter(4, FEEL_CUTOFF_HZ, fs=1.0 / sample_time_s, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, np.asarray(torque_nm)))


Engine = Callable[[SbwConfig, SbwInputs], pd.DataFrame]
ENGINES: dict[str, Engine] = {"compiled": simulate, "reference": run_reference}
"""The compiled kernel or the Python/filterpy reference loop."""


def _run(cfg: SbwConfig, inputs: SbwInputs, engine: Engine = simulate) -> tuple[Any, np.ndarray]:
    """The run after the first truth window (3.4 s) and its low-frequency torque."""
    df = engine(cfg, inputs)
    late = df[df["time_s"] >= 3.4]
    return late, low_frequency(late["motor_torque_nm"].to_numpy())


def _gradient(cfg: SbwConfig, inputs: SbwInputs, engine: Engine = simulate) -> float:
    late, lf = _run(cfg, inputs, engine)
    return torque_gradient_nm_per_deg(
        late["theta_rad"], lf, late["omega_rad_s"], GRADIENT_WINDOW_DEG
    )


def _scored(cfg: SbwConfig, inputs: SbwInputs, engine: Engine = simulate) -> dict[str, float]:
    late, lf = _run(cfg, inputs, engine)
    return {
        "torque_gradient_nm_per_deg": torque_gradient_nm_per_deg(
            late["theta_rad"], lf, late["omega_rad_s"], GRADIENT_WINDOW_DEG
        ),
        # torque width of the loop at 0 deg: twice the mean |torque| at the angle's zero
        # crossings (robust where the low-passed torque crosses zero off the branches)
        "hysteresis_nm": 2.0 * torque_at_zero_angle_nm(late["theta_rad"], lf),
        # the loop's area per cycle (Fig. 2.3: torque ripple widens the loop)
        "hysteresis_area_nm_deg": hysteresis(late["theta_rad"], lf).loop_area_nm_deg,
        "hf_torque_rms_nm": hf_torque_rms_nm(late["motor_torque_nm"], 1e-3),
    }


def _with_gain(cfg: SbwConfig, controller: str, gain: float) -> SbwConfig:
    if controller == "rack-force":
        b = replace(cfg.baselines, rack_force_gain=gain)
    else:
        b = replace(cfg.baselines, position_gain_nm_per_rad=gain)
    return replace(cfg, controller=controller, baselines=b)


def tune_baseline(
    controller: str,
    target_gradient: float,
    inputs: SbwInputs,
    engine: Engine = simulate,
    actuator: str = "direct",
) -> tuple[SbwConfig, float]:
    """Tune a baseline's gain to a target on-centre gradient (safeguarded secant method).

    Each secant step is limited to a factor of 2 of the last gain and the gains to
    ``[g_default/16, 16 g_default]``: where the gradient hardly depends on the gain
    (the rack-force feel's gradient is mostly its damping and friction), a bare
    secant step can leap to a gain that makes the loop diverge.  The best gain
    tried is returned if none meets the 2 % tolerance within 8 steps.

    Returns
    -------
    tuple
        The tuned configuration and its gradient [N·m/deg].
    """
    base = replace(study_config(), actuator=actuator)
    g_default = (
        BaselineParams().rack_force_gain
        if controller == "rack-force"
        else BaselineParams().position_gain_nm_per_rad
    )
    lo, hi = g_default / 16.0, 16.0 * g_default

    def miss(gain: float) -> float:
        return _gradient(_with_gain(base, controller, gain), inputs, engine) - target_gradient

    g0, g1 = g_default, 2.0 * g_default
    f0, f1 = miss(g0), miss(g1)
    tried = [(abs(f0), g0, f0), (abs(f1), g1, f1)]
    for _ in range(8):
        if abs(f1) <= 0.02 * abs(target_gradient) or f1 == f0:
            break
        step = g1 - f1 * (g1 - g0) / (f1 - f0)
        g0, g1 = g1, min(hi, max(lo, min(2.0 * g1, max(0.5 * g1, step))))
        f0, f1 = f1, miss(g1)
        tried.append((abs(f1), g1, f1))
    _, gain, f = min(tried)
    return _with_gain(base, controller, gain), f + target_gradient


def run_compare_feel(
    scenario: str = "gravel",
    speed_kph: float = 40.0,
    duration_s: float = 20.0,
    seed: int = 7,
    engine: str = "compiled",
    controllers: tuple[str, ...] = COMPARED,
    actuator: str = "direct",
) -> dict[str, Any]:
    """Compare feel controllers; returns the ``compare-feel --json`` object.

    ``rack-force`` and ``position-error`` are tuned to the proposed
    controller's low-frequency gradient (:func:`tune_baseline`); any other
    controller (a plug-in by import path included) runs with its own
    parameters (``gain`` is ``None``).  Keyed by controller, in the order
    given.

    Parameters
    ----------
    scenario
        ``gravel`` (band-limited rack torque and a curb strike) or ``smooth``.
    speed_kph
        Constant speed [km/h], 20 … 150.
    duration_s
        Simulated time per run [s], ≥ 8.
    seed
        Seed of the gravel sequence.
    engine
        ``compiled`` (the kernel) or ``reference`` (the Python/filterpy loop).
    controllers
        Controllers to score (built-in names or ``package.module:Name``).
    actuator
        Hand-wheel actuator of every run (:data:`sbw_eval.stack.actuators.ACTUATORS`);
        the baselines are tuned to the proposed controller on the same actuator.
    """
    if not controllers:
        raise ParameterError("controllers", "must name at least one controller")
    if scenario not in SCENARIOS:
        raise ParameterError("scenario", f"must be one of {list(SCENARIOS)}, got {scenario!r}")
    if engine not in ENGINES:
        raise ParameterError("engine", f"must be one of {sorted(ENGINES)}, got {engine!r}")
    run = ENGINES[engine]
    v = in_range("speed_kph", speed_kph, 20.0, 150.0)
    d = in_range("duration_s", duration_s, 8.0, 600.0)
    n = round(d * 1000)
    if scenario == "gravel":
        t = np.arange(n) * 1e-3
        dist = gravel_torque_sequence(n, rms_nm=GRAVEL_RMS_NM, rng=np.random.default_rng(seed))
        dist = dist + np.array([curb_strike_torque(x, 0.5 * d, CURB_NM, 0.03) for x in t])
    else:
        dist = np.zeros(n)
    road = _inputs(v, d, dist)
    base = replace(study_config(), actuator=actuator)
    scored = _scored(base, road, run)
    target = scored["torque_gradient_nm_per_deg"]
    proposed: dict[str, float | None] = {**scored, "gain": None}
    out: dict[str, Any] = {}
    for name in controllers:
        if name == "proposed":
            out[name] = proposed
        elif name in COMPARED[1:]:
            cfg, _ = tune_baseline(name, target, road, run, actuator)
            gain = (
                cfg.baselines.rack_force_gain
                if name == "rack-force"
                else cfg.baselines.position_gain_nm_per_rad
            )
            out[name] = {**_scored(cfg, road, run), "gain": gain}
        else:
            out[name] = {
                **_scored(replace(base, controller=name), road, run),  # the actuator kept
                "gain": None,
            }
    return out
