"""The return test of 7.2: hands-off releases, target model against rendered model.

At a constant speed (80 km/h in the text) the wheel is held at rest at an
angle and released, for every angle from 60 deg down to 5 deg in 5 deg steps.
Two controllers are compared (Fig. 7.7 and 7.8):

* **target**: the artificial steering model (3.11) evaluated on the true,
  continuous angle and rate — what the rendering tries to reproduce;
* **rendered**: feedforward impedance control (6.1) through the real sensor
  chain (quantized 1 kHz angle, FD + IIR velocity), γ chosen by the update
  algorithm's rule (6.5, 6.6) for the model linearised at 10 km/h.

Evaluation index (Fig. 7.6): the **overshoot** of a release is how far the
wheel swings past the centre [deg] (0 if it never crosses); the **remaining
angle** is the absolute angle at the end of the release window (4 s by
default; a wheel still creeping then moves by less than 0.01 deg more) [deg].  The study
reports the largest of each over all releases, as the text does.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.metrics.motion import overshoot_deg, remaining_angle_deg
from sbw_eval.stack.handwheel import HandWheelScenario, simulate_handwheel
from sbw_eval.stack.passivity import GammaChoice, MotionBounds, select_gamma
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    LOW_SPEED_KPH,
    ArtificialSteeringModel,
    SteeringModelTable,
    load_table,
)
from sbw_eval.validation import in_range

RELEASE_ANGLES_DEG = tuple(float(a) for a in range(60, 0, -5))
"""Release angles of 7.2 [deg]: 60, 55, …, 5."""


@dataclass(frozen=True)
class ReturnTestResult:
    """Per-release table and summary of one return test.

    Attributes
    ----------
    speed_kph
        Test speed [km/h].
    gamma
        The rendering's IIR coefficient, chosen by (6.5, 6.6).
    gamma_choice
        Details of that choice.
    releases
        One row per (model, release angle): ``model``, ``release_deg``,
        ``overshoot_deg``, ``remaining_angle_deg``.
    histories
        Long table of the time histories (``model``, ``release_deg``,
        ``time_s``, ``angle_deg``, ``motor_torque_nm``).
    """

    speed_kph: float
    gamma: float
    gamma_choice: GammaChoice
    releases: pd.DataFrame
    histories: pd.DataFrame

    def summary(self, model: str) -> dict[str, float]:
        """Largest overshoot and remaining angle of one model [deg]."""
        sel = self.releases[self.releases["model"] == model]
        return {
            "overshoot_deg": float(sel["overshoot_deg"].max()),
            "remaining_angle_deg": float(sel["remaining_angle_deg"].max()),
        }

    def to_dict(self) -> dict[str, Any]:
        """The JSON contract of ``sbw-eval return-test --json``."""
        target, rendered = self.summary("target"), self.summary("rendered")
        return _summary(self.speed_kph, self.gamma, target, rendered)


def _summary(
    speed_kph: float, gamma: float, target: dict[str, float], rendered: dict[str, float]
) -> dict[str, Any]:
    """Worst overshoot and remaining angle of target and rendering, and their ratios."""

    def ratio(key: str) -> float | None:
        return rendered[key] / target[key] if target[key] > 0 else None

    return {
        "speed_kph": speed_kph,
        "gamma": gamma,
        "target": target,
        "rendered": rendered,
        "overshoot_ratio": ratio("overshoot_deg"),
        "remaining_angle_ratio": ratio("remaining_angle_deg"),
    }


def run_return_test(
    speed_kph: float = 80.0,
    *,
    table: SteeringModelTable | None = None,
    release_angles_deg: tuple[float, ...] = RELEASE_ANGLES_DEG,
    duration_s: float = 4.0,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    bounds: MotionBounds | None = None,
) -> ReturnTestResult:
    """Run the return test of 7.2 for the target and the rendered model.

    Parameters
    ----------
    speed_kph
        Vehicle speed [km/h], ≥ 10 (the feel model above the low-speed blend).
    table
        Steering-model table; the shipped one by default.
    release_angles_deg
        Release angles [deg], each in (0, 180].
    duration_s
        Time after each release [s].
    plant, sensor
        Plant and sensor; the sensor's γ is replaced by the chosen one.
    bounds
        Motion bounds for the passivity analysis of the γ choice.
    """
    v = in_range("speed_kph", speed_kph, LOW_SPEED_KPH, 250.0)
    if not release_angles_deg:
        raise ParameterError("release_angles_deg", "must hold at least one angle")
    for ang in release_angles_deg:
        in_range("release_angles_deg", ang, 0.0, 180.0, low_open=True)
    tab = table if table is not None else load_table()
    p = plant if plant is not None else HandWheelParams()
    s0 = sensor if sensor is not None else SensorParams()
    model = ArtificialSteeringModel(tab)
    choice = select_gamma(model.linearize(LOW_SPEED_KPH), p, s0, bounds)
    s = SensorParams(
        resolution_rad=s0.resolution_rad, sample_time_s=s0.sample_time_s, iir_gamma=choice.gamma
    )
    rho = (choice.scale,) * 3
    scenarios = [
        HandWheelScenario(
            mode=mode,
            theta_init_rad=float(np.deg2rad(ang)),
            speed_kph=v,
            duration_s=duration_s,
            plant=p,
            sensor=s,
            rho=rho if mode == "rendered" else (1.0, 1.0, 1.0),
        )
        for mode in ("continuous", "rendered")
        for ang in release_angles_deg
    ]
    runs = simulate_handwheel(scenarios, tab)
    rows = []
    frames = []
    for sc, run in zip(scenarios, runs, strict=True):
        label = "target" if sc.mode == "continuous" else "rendered"
        theta = run.signals["theta_rad"]
        rel = float(np.rad2deg(sc.theta_init_rad))
        rows.append(
            {"model": label, "release_deg": rel,
             "overshoot_deg": overshoot_deg(theta, sc.theta_init_rad),
             "remaining_angle_deg": remaining_angle_deg(theta)}
        )  # fmt: skip
        frames.append(
            pd.DataFrame(
                {
                    "model": label,
                    "release_deg": rel,
                    "time_s": run.time_s,
                    "angle_deg": np.rad2deg(theta),
                    "motor_torque_nm": run.signals["motor_torque_nm"],
                }
            )
        )
    return ReturnTestResult(
        v, choice.gamma, choice, pd.DataFrame(rows), pd.concat(frames, ignore_index=True)
    )


CONVERGED_TOLERANCE_DEG = 1.0
"""A release has converged if the wheel comes to rest within the target model's friction
band (the largest remaining angle of the target over the same releases, where the plant's
Coulomb friction holds the model's restoring torque) plus this tolerance [deg] ..."""
CONVERGED_RATE_DPS = 2.0
"""... moving slower than this over the last 0.5 s [deg/s], without diverging."""


@functools.lru_cache(maxsize=16)
def target_return_test(
    speed_kph: float,
    release_angles_deg: tuple[float, ...] = RELEASE_ANGLES_DEG,
    duration_s: float = 4.0,
) -> ReturnTestResult:
    """:func:`run_return_test` with the shipped table, computed once per arguments.

    The vehicle return test and the flip test take their settling band from
    it, and a comparison of several controllers asks for the same one each
    time; the result is shared, so it must not be modified.
    """
    return run_return_test(speed_kph, release_angles_deg=release_angles_deg, duration_s=duration_s)


def settling_band_deg(
    speed_kph: float,
    release_angles_deg: tuple[float, ...] = RELEASE_ANGLES_DEG,
    duration_s: float = 4.0,
) -> float:
    """The target model's friction band plus :data:`CONVERGED_TOLERANCE_DEG` [deg].

    Where a wheel that renders the target may come to rest: the largest
    remaining angle of the target model over the releases (7.2), plus the
    tolerance.
    """
    target = target_return_test(speed_kph, tuple(release_angles_deg), duration_s)
    return target.summary("target")["remaining_angle_deg"] + CONVERGED_TOLERANCE_DEG


@dataclass(frozen=True)
class VehicleReturnResult:
    """Hands-off releases of one feel controller in the whole vehicle.

    Attributes
    ----------
    controller
        Controller name or import path.
    speed_kph
        Test speed [km/h].
    target
        The same test on the target model (:func:`run_return_test`).
    releases
        One row per release: ``release_deg``, ``overshoot_deg``,
        ``remaining_angle_deg``, ``final_rate_dps``, ``converged``,
        ``diverged``.
    histories
        Long table (``release_deg``, ``time_s``, ``angle_deg``,
        ``motor_torque_nm``).
    gamma
        IIR coefficient at the end of the last release.
    actuator
        Hand-wheel actuator.
    """

    controller: str
    speed_kph: float
    target: ReturnTestResult
    releases: pd.DataFrame
    histories: pd.DataFrame
    gamma: float
    actuator: str = "direct"

    @property
    def converged(self) -> bool:
        """Whether every release came back to centre and settled."""
        return bool(self.releases["converged"].all())

    def to_dict(self) -> dict[str, Any]:
        """``return-test --controller C --json``: today's keys, ``rendered`` being ``C``."""
        rendered = {
            "overshoot_deg": float(self.releases["overshoot_deg"].max()),
            "remaining_angle_deg": float(self.releases["remaining_angle_deg"].max()),
        }
        return {
            **_summary(self.speed_kph, self.gamma, self.target.summary("target"), rendered),
            "controller": self.controller,
            "actuator": self.actuator,
            "converged": self.converged,
            "converged_releases": int(self.releases["converged"].sum()),
            "releases": len(self.releases),
        }


def run_vehicle_return_test(
    controller: str = "proposed",
    speed_kph: float = 80.0,
    *,
    release_angles_deg: tuple[float, ...] = RELEASE_ANGLES_DEG,
    duration_s: float = 4.0,
    config: Any = None,
    actuator: str | None = None,
) -> VehicleReturnResult:
    """Hands-off return test of a feel controller in the whole SBW vehicle.

    The wheel is held at each release angle with the rack aligned and
    released with no hand on it (no driver torque, no arm) at constant speed
    on dry asphalt; the vehicle, rack, sensors and the controller run as in
    every other study (:func:`sbw_eval.stack.simulate.simulate_batch`).
    Overshoot and remaining angle are those of 7.2.  A release *converged* if
    the wheel comes to rest (slower than :data:`CONVERGED_RATE_DPS` over its
    last 0.5 s, not diverged) within the target model's friction band — the
    largest remaining angle of the target model over the same releases
    (:func:`run_return_test`: where the plant's Coulomb friction holds the
    model's restoring torque, 5.5 deg at 80 km/h) — plus
    :data:`CONVERGED_TOLERANCE_DEG`.  A wheel that keeps moving (a limit
    cycle, a spin) or stays parked away from centre has not converged.

    Parameters
    ----------
    controller
        Built-in name or import path ``package.module:Name``.
    speed_kph
        Vehicle speed [km/h], ≥ 10.
    release_angles_deg
        Release angles [deg], each in (0, 180].
    duration_s
        Time after each release [s], ≥ 1.
    config
        Base :class:`sbw_eval.stack.simulate.SbwConfig` (its controller and
        arm are replaced); the defaults when ``None``.
    actuator
        Hand-wheel actuator replacing the configuration's (``None``: keep it).
    """
    from dataclasses import replace

    from sbw_eval.stack.simulate import SbwConfig, SbwInputs, simulate_batch

    v = in_range("speed_kph", speed_kph, LOW_SPEED_KPH, 250.0)
    in_range("duration_s", duration_s, 1.0, 60.0)
    if not release_angles_deg:
        raise ParameterError("release_angles_deg", "must hold at least one angle")
    for ang in release_angles_deg:
        in_range("release_angles_deg", ang, 0.0, 180.0, low_open=True)
    base = config if config is not None else SbwConfig()
    cfg = replace(
        base, controller=controller, arm_stiffness_nm_per_rad=0.0, arm_damping_nms_per_rad=0.0
    )
    if actuator is not None:
        cfg = replace(cfg, actuator=actuator)
    inputs = [
        SbwInputs(duration_s=duration_s, speed_mps=v / 3.6, theta_init_rad=float(np.deg2rad(a)))
        for a in release_angles_deg
    ]
    runs = simulate_batch([cfg] * len(inputs), inputs)
    angles = tuple(float(a) for a in release_angles_deg)
    target = target_return_test(v, angles, duration_s)
    band = settling_band_deg(v, angles, duration_s)
    rows = []
    frames = []
    tail = max(1, round(0.5 / cfg.sensor.sample_time_s))
    for ang, df in zip(release_angles_deg, runs, strict=True):
        theta = df["theta_rad"].to_numpy()
        rate = float(np.rad2deg(np.max(np.abs(df["omega_rad_s"].to_numpy()[-tail:]))))
        remaining = remaining_angle_deg(theta)
        diverged = df.attrs["diverged_at_s"] is not None
        rows.append(
            {"release_deg": ang, "overshoot_deg": overshoot_deg(theta, np.deg2rad(ang)),
             "remaining_angle_deg": remaining, "final_rate_dps": rate,
             "converged": bool(not diverged and remaining <= band
                               and rate <= CONVERGED_RATE_DPS),
             "diverged": diverged}
        )  # fmt: skip
        frames.append(
            pd.DataFrame(
                {
                    "release_deg": ang,
                    "time_s": df["time_s"],
                    "angle_deg": df["angle_deg"],
                    "motor_torque_nm": df["motor_torque_nm"],
                }
            )
        )
    return VehicleReturnResult(
        controller, v, target, pd.DataFrame(rows), pd.concat(frames, ignore_index=True),
        float(runs[-1]["gamma"].iloc[-1]), cfg.actuator,
    )  # fmt: skip
