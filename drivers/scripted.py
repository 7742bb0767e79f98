"""Scripted drivers: weave, transition ramp, hands-off release, torque step, lane change.

Angle-target drivers (weave, transition, lane change) track their target
through the neuromuscular arm (:mod:`drivers.arm`); the others apply a torque
directly.  All use the time since ``reset`` counted in decisions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.arm import Arm, ArmParams
from envs.observation import OBS_ANGLE, OBS_MOTOR_TORQUE, OBS_RATE
from sbw_eval.validation import finite, in_range, non_negative, positive


class _Timed:
    def __init__(self, decision_dt_s: float) -> None:
        self.dt_s = positive("decision_dt_s", decision_dt_s)
        self.k = 0

    def reset(self, seed: int | None = None) -> None:
        """Restart the clock."""
        self.k = 0

    def _tick(self) -> float:
        t = self.k * self.dt_s
        self.k += 1
        return t


class _AngleTracking(_Timed):
    def __init__(self, arm: ArmParams | None, decision_dt_s: float) -> None:
        super().__init__(decision_dt_s)
        self.arm = Arm(arm, decision_dt_s)

    def reset(self, seed: int | None = None) -> None:
        """Restart the clock and empty the arm's delay line."""
        super().reset(seed)
        self.arm.reset()

    def target_rad(self, t_s: float) -> float:
        """Angle target at time ``t_s`` since reset [rad]."""
        raise NotImplementedError

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Arm torque towards the target [N·m]."""
        t = self._tick()
        return self.arm.torque_nm(
            self.target_rad(t),
            float(obs[OBS_ANGLE]),
            float(obs[OBS_RATE]),
            float(obs[OBS_MOTOR_TORQUE]),
        )


class WeaveDriver(_AngleTracking):
    """Sinusoidal angle target ``A sin(2π f t)`` tracked through the arm (weave test)."""

    def __init__(self, amplitude_rad: float = 0.3, frequency_hz: float = 0.3,
                 arm: ArmParams | None = None, decision_dt_s: float = 0.02) -> None:  # fmt: skip
        super().__init__(arm, decision_dt_s)
        self.amplitude_rad = in_range("amplitude_rad", amplitude_rad, 0.0, 8.0)
        self.frequency_hz = in_range("frequency_hz", frequency_hz, 0.0, 5.0, low_open=True)

    def target_rad(self, t_s: float) -> float:
        """Angle target at time ``t_s`` since reset [rad]."""
        return self.amplitude_rad * float(np.sin(2 * np.pi * self.frequency_hz * t_s))


class TransitionDriver(_AngleTracking):
    """Constant-rate ramp of the angle target up to a final angle (transition test)."""

    def __init__(self, rate_rad_s: float = np.deg2rad(5.0), final_rad: float = np.deg2rad(60.0),
                 arm: ArmParams | None = None, decision_dt_s: float = 0.02) -> None:  # fmt: skip
        super().__init__(arm, decision_dt_s)
        self.rate_rad_s = in_range("rate_rad_s", rate_rad_s, 0.0, 20.0, low_open=True)
        self.final_rad = in_range("final_rad", final_rad, -8.0, 8.0)

    def target_rad(self, t_s: float) -> float:
        """Angle target at time ``t_s`` since reset [rad]."""
        return float(np.sign(self.final_rad) * min(abs(self.final_rad), self.rate_rad_s * t_s))


class LaneChangeDriver(_AngleTracking):
    """One full sine period of the angle target starting at ``start_s`` (a lane change)."""

    def __init__(self, amplitude_rad: float = 0.15, duration_s: float = 3.0, start_s: float = 1.0,
                 arm: ArmParams | None = None, decision_dt_s: float = 0.02) -> None:  # fmt: skip
        super().__init__(arm, decision_dt_s)
        self.amplitude_rad = in_range("amplitude_rad", amplitude_rad, -4.0, 4.0)
        self.duration_s = in_range("duration_s", duration_s, 0.0, 60.0, low_open=True)
        self.start_s = non_negative("start_s", start_s)

    def target_rad(self, t_s: float) -> float:
        """Angle target at time ``t_s`` since reset [rad]."""
        tau = t_s - self.start_s
        if tau < 0.0 or tau > self.duration_s:
            return 0.0
        return self.amplitude_rad * float(np.sin(2 * np.pi * tau / self.duration_s))


class HandsOffDriver(_AngleTracking):
    """Holds the wheel at an angle through the arm until ``release_s``, then lets go.

    The return test: after the release the driver applies no torque at all.
    """

    def __init__(self, hold_rad: float = 0.1, release_s: float = 1.0,
                 arm: ArmParams | None = None, decision_dt_s: float = 0.02) -> None:  # fmt: skip
        super().__init__(arm, decision_dt_s)
        self.hold_rad = in_range("hold_rad", hold_rad, -8.0, 8.0)
        self.release_s = non_negative("release_s", release_s)

    def target_rad(self, t_s: float) -> float:
        """The held angle [rad] (only used before the release)."""
        return self.hold_rad

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Arm torque towards the held angle before the release, 0 after [N·m]."""
        if self.k * self.dt_s < self.release_s:
            return super().act(obs, info)
        self.k += 1
        return 0.0


class TorqueStepDriver(_Timed):
    """Zero torque until ``step_s``, then a constant torque."""

    def __init__(
        self, torque_nm: float = 1.0, step_s: float = 1.0, decision_dt_s: float = 0.02
    ) -> None:
        super().__init__(decision_dt_s)
        self.torque_nm = finite("torque_nm", torque_nm)
        self.step_s = non_negative("step_s", step_s)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """The step torque after ``step_s``, 0 before [N·m]."""
        return self.torque_nm if self._tick() >= self.step_s else 0.0
