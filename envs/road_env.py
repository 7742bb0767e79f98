"""``sbw/Road-v0``: the SBW vehicle on a road of its own, no traffic.

## Description
The agent is the driver: it applies torque to the hand wheel of a
steer-by-wire car that drives at constant speed along a road of straight and
curved sections with friction segments.  Inside every step the whole SBW
stack — hand wheel, sensors, feel controller with parameter update, rack with
its position control, road estimator and the brush-tyre truth vehicle — runs
at 1 kHz in the compiled kernel (:mod:`sbw_eval.stack.kernel`), with the
driver torque held over the step.

## Action Space
``Box(-1, 1, (1,), float32)``: hand-wheel driver torque, scaled to N·m by
``max_torque_nm`` (default 8 N·m).  NaN, infinite or wrongly shaped actions
raise :class:`sbw_eval.errors.ParameterError`; the environment stays usable
after the next ``reset``.

## Observation Space
``Box(float32, (11,))`` — see :mod:`envs.observation` for the table (angle,
rate, speed, yaw rate, lateral offset, heading error, curvature now / 1 s /
2 s ahead, last motor torque, lateral acceleration).

## Info
``mu``, ``segment_id``, ``surface``, ``s_m`` (arc length), ``lateral_offset_m``,
``true_stiffness_ratio`` (windowed ground truth, ``None`` until identifiable),
``estimated_stiffness_ratio``, ``rho_d``, ``rho_f``, ``rho_k``, ``gamma``,
``margin_5_33a``, ``margin_5_35``, ``diverged``.

## Rewards
``1 − (offset / half lane)²`` per step while on the road: a lane-keeping
score in [0, 1].

## Episode End
Terminated when the car leaves the road (``|offset| > lane/2 + 1 m``) or the
hand wheel diverges; truncated at ``duration_s`` or the end of the road.

## Version History
* v0: first version.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.observation import (
    N_OBS,
    OBS_ANGLE,
    OBS_CURV_0,
    OBS_CURV_1,
    OBS_CURV_2,
    OBS_HEADING,
    OBS_LAT_ACC,
    OBS_MOTOR_TORQUE,
    OBS_OFFSET,
    OBS_RATE,
    OBS_SPEED,
    OBS_YAW_RATE,
    clip_observation,
    observation_space,
)
from envs.road_geometry import Road, RoadSpec
from sbw_eval.errors import ParameterError
from sbw_eval.stack import kernel as K
from sbw_eval.stack.simulate import SbwConfig, model_arrays
from sbw_eval.stack.truth import (
    DEFAULT_MIN_EXCITATION_RAD,
    DEFAULT_SIGN_DEADBAND_RAD_S,
    DEFAULT_WINDOW_S,
    MAX_CONDITION,
    deadband_sign,
)
from sbw_eval.stack.update import gamma_tables
from sbw_eval.stack.vehicle import S_PSI, S_X, S_Y
from sbw_eval.validation import in_range, positive_int

RESET_OPTIONS = ("speed_kph", "theta_init_rad")
"""Keys accepted in ``reset(options=...)``."""


class _RunningTruth:
    """Windowed least-squares truth of the stiffness ratio, updated step by step.

    Same regression as :func:`sbw_eval.stack.truth.windowed_stiffness_ratio`
    (``[ω, sgn ω, K̄ θ]`` against the noise-free rack load over a trailing
    window), kept as running normal-equation sums over a ring buffer of the
    steps' contributions (the window is a whole number of steps).
    """

    def __init__(
        self, window_steps: int, min_excitation_rad: float = DEFAULT_MIN_EXCITATION_RAD
    ) -> None:
        self.window_steps = window_steps
        self.min_excitation = min_excitation_rad
        self.parts: deque[tuple[np.ndarray, np.ndarray, float, int]] = deque()
        self.a = np.zeros((3, 3))
        self.c = np.zeros(3)
        self.theta2 = 0.0
        self.count = 0

    def add(self, load: np.ndarray, theta: np.ndarray, omega: np.ndarray, kbar: np.ndarray) -> None:
        h = np.column_stack(
            (omega, deadband_sign(omega, DEFAULT_SIGN_DEADBAND_RAD_S), kbar * theta)
        )
        part = (h.T @ h, h.T @ load, float(theta @ theta), load.shape[0])
        self.parts.append(part)
        self.a += part[0]
        self.c += part[1]
        self.theta2 += part[2]
        self.count += part[3]
        if len(self.parts) > self.window_steps:
            a0, c0, t0, n0 = self.parts.popleft()
            self.a -= a0
            self.c -= c0
            self.theta2 -= t0
            self.count -= n0

    def value(self) -> float | None:
        if len(self.parts) < self.window_steps:
            return None
        if np.sqrt(max(self.theta2, 0.0) / self.count) < self.min_excitation:
            return None
        d = np.sqrt(np.maximum(np.diag(self.a), 1e-300))
        scaled = self.a / np.outer(d, d)
        if np.linalg.cond(scaled) > MAX_CONDITION:
            return None
        return float(np.linalg.solve(self.a, self.c)[2])


class SbwRoadEnv(gym.Env[np.ndarray, np.ndarray]):
    """The SBW vehicle on its own road (see the module docstring: the manual).

    Parameters
    ----------
    road
        Road geometry and friction segments.
    config
        SBW vehicle and controller; the arm impedance is forced to zero (the
        agent supplies the whole driver torque).
    speed_kph
        Constant speed [km/h], 10 … 200.
    decision_hz
        Driver decisions per second; must divide 1000.
    max_torque_nm
        Torque of action +1 [N·m].
    duration_s
        Time limit [s].
    render_mode
        ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        road: RoadSpec | None = None,
        config: SbwConfig | None = None,
        speed_kph: float = 80.0,
        decision_hz: int = 50,
        max_torque_nm: float = 8.0,
        duration_s: float = 60.0,
        render_mode: str | None = None,
    ) -> None:
        self.road_spec = road if road is not None else RoadSpec()
        self.road = Road(self.road_spec)
        base = config if config is not None else SbwConfig()
        self.config = replace(base, arm_stiffness_nm_per_rad=0.0, arm_damping_nms_per_rad=0.0)
        self.speed_kph = in_range("speed_kph", speed_kph, 10.0, 200.0)
        hz = positive_int("decision_hz", decision_hz, 1, 1000)
        t_s = self.config.sensor.sample_time_s
        self.samples_per_step = round(1.0 / (hz * t_s))
        if abs(self.samples_per_step * hz * t_s - 1.0) > 1e-9:
            raise ParameterError("decision_hz", f"must divide {round(1 / t_s)} samples per second")
        self.dt_s = self.samples_per_step * t_s
        self.max_torque_nm = in_range("max_torque_nm", max_torque_nm, 0.0, 50.0, low_open=True)
        self.duration_s = in_range("duration_s", duration_s, 0.1, 24 * 3600.0)
        if render_mode not in (None, "rgb_array"):
            raise ParameterError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space()
        table = self.config.steering_table()
        self._tables = model_arrays(table)
        self._row = self.config.config_row(table)[None, :]
        self._gammas, ef, effd = gamma_tables(self.config.sensor, self.config.bounds)
        self._ef, self._effd = ef[None, :], effd[None, :]
        self._state = np.zeros((1, K.N_KSTATE))
        self._inputs = np.zeros((1, self.samples_per_step, K.N_IN))
        self._out = np.zeros((1, self.samples_per_step, K.N_OUT))
        self._needs_reset = True
        self._trail: list[tuple[float, float]] = []

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at the beginning of the road, wheel at rest."""
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - set(RESET_OPTIONS)
        if unknown:
            raise ParameterError(
                "options", f"unknown key(s) {sorted(unknown)}; allowed {list(RESET_OPTIONS)}"
            )
        speed_kph = in_range(
            "options.speed_kph", opts.get("speed_kph", self.speed_kph), 10.0, 200.0
        )
        theta0 = in_range("options.theta_init_rad", opts.get("theta_init_rad", 0.0), -1.0, 1.0)
        self._speed_mps = speed_kph / 3.6
        self._inputs[0, :, K.I_SPEED] = self._speed_mps
        K.init_state(
            self._row, np.array([theta0]), np.array([self._speed_mps]), self._gammas,
            self._ef, self._effd, self._state,
        )  # fmt: skip
        self._steps = 0
        self._time_s = 0.0
        self._s_m = 0.0
        self._last = np.zeros(K.N_OUT)
        self._last[K.O_THETA] = theta0
        self._last[K.O_SPEED] = self._speed_mps
        self._last[K.O_MU] = float(self.road.mu_at(0.0))
        st = self._state[0]
        self._last[K.O_EST_K] = st[K.K_X + 3]
        for o_col, k_col in (
            (K.O_RHO_D, K.K_RHO_D),
            (K.O_RHO_F, K.K_RHO_F),
            (K.O_RHO_K, K.K_RHO_K),
            (K.O_GAMMA, K.K_GAMMA),
            (K.O_M33A, K.K_M33A),
            (K.O_M35, K.K_M35),
        ):
            self._last[o_col] = st[k_col]  # fmt: skip
        self._truth = _RunningTruth(max(1, round(DEFAULT_WINDOW_S / self.dt_s)))
        self._offset_m = 0.0
        self._heading_err = 0.0
        self._trail = [(0.0, 0.0)]
        self._needs_reset = False
        return self._observation(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one driver decision (``samples_per_step`` samples at 1 kHz)."""
        if self._needs_reset:
            raise ParameterError("reset", "call reset() before step() (and after an episode ended)")
        torque = self._torque(action)
        n = self.samples_per_step
        t_s = self.config.sensor.sample_time_s
        a_front = self.config.vehicle.cg_to_front_m
        s_front = self._s_m + a_front + self._speed_mps * t_s * np.arange(n)
        inp = self._inputs[0]
        inp[:, K.I_DRIVER_TORQUE] = torque
        inp[:, K.I_MU] = self.road.mu_at(s_front)
        grid, a_tab, b_tab, scalars = self._tables
        diverged = K.run_sbw(
            self._row, self._inputs, self._state, grid, a_tab, b_tab, scalars, self._gammas,
            self._ef, self._effd, self._out,
        )  # fmt: skip
        out = self._out[0]
        self._last = out[-1].copy()
        self._truth.add(out[:, K.O_RK_LOAD], out[:, K.O_RK], out[:, K.O_RK_OMEGA], out[:, K.O_KBAR])
        self._steps += 1
        self._time_s = self._steps * self.dt_s
        st = self._state[0]
        x, y, psi = st[K.K_VEH + S_X], st[K.K_VEH + S_Y], st[K.K_VEH + S_PSI]
        self._s_m, self._offset_m, path_psi = self.road.project(x, y, self._s_m)
        self._heading_err = float((psi - path_psi + np.pi) % (2 * np.pi) - np.pi)
        self._trail.append((x, y))
        half = 0.5 * self.road_spec.lane_width_m
        is_diverged = bool(diverged[0] >= 0 or st[K.K_DIVERGED] >= 0)
        off_road = bool(abs(self._offset_m) > half + 1.0)
        terminated = bool(off_road or is_diverged)
        truncated = bool(
            (not terminated)
            and (self._time_s >= self.duration_s - 1e-9 or self._s_m >= float(self.road.s[-1]))
        )
        reward = 0.0 if off_road else float(1.0 - min(1.0, (self._offset_m / half) ** 2))
        if terminated or truncated:
            self._needs_reset = True
        info = self._info()
        info["off_road"] = off_road
        return self._observation(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """Top view of the road, the car's track and its position (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        from reports.figures import rgb_top_view

        return rgb_top_view(
            self.road.x, self.road.y, np.array(self._trail), self.road_spec.lane_width_m
        )

    # ------------------------------------------------------------------ helpers
    def _torque(self, action: Any) -> float:
        try:
            arr = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParameterError(
                "action", f"must be a float array of shape (1,), got {action!r}"
            ) from None
        if arr.shape not in ((1,), ()):
            raise ParameterError("action", f"must have shape (1,), got {arr.shape}")
        value = float(arr.reshape(-1)[0])
        if not np.isfinite(value):
            raise ParameterError("action", f"must be finite, got {value}")
        return float(np.clip(value, -1.0, 1.0)) * self.max_torque_nm

    def _observation(self) -> np.ndarray:
        o = self._last
        v = self._speed_mps
        obs = np.zeros(N_OBS)
        obs[OBS_ANGLE] = o[K.O_THETA]
        obs[OBS_RATE] = o[K.O_OMEGA]
        obs[OBS_SPEED] = v
        obs[OBS_YAW_RATE] = o[K.O_YAW]
        obs[OBS_OFFSET] = self._offset_m
        obs[OBS_HEADING] = self._heading_err
        obs[OBS_CURV_0] = self.road.curvature_at(self._s_m)
        obs[OBS_CURV_1] = self.road.curvature_at(self._s_m + v)
        obs[OBS_CURV_2] = self.road.curvature_at(self._s_m + 2 * v)
        obs[OBS_MOTOR_TORQUE] = o[K.O_TMOT]
        obs[OBS_LAT_ACC] = o[K.O_AY_]
        return clip_observation(obs)

    def _info(self) -> dict[str, Any]:
        o = self._last
        seg = int(self.road.segment_at(self._s_m + self.config.vehicle.cg_to_front_m))
        return {
            "time_s": self._time_s,
            "s_m": self._s_m,
            "lateral_offset_m": self._offset_m,
            "segment_id": seg,
            "surface": self.road.segment_surface[seg],
            "mu": float(self.road.segment_mu[seg]),
            "true_stiffness_ratio": self._truth.value(),
            "estimated_stiffness_ratio": float(o[K.O_EST_K]),
            "rho_d": float(o[K.O_RHO_D]),
            "rho_f": float(o[K.O_RHO_F]),
            "rho_k": float(o[K.O_RHO_K]),
            "gamma": float(o[K.O_GAMMA]),
            "margin_5_33a": float(o[K.O_M33A]),
            "margin_5_35": float(o[K.O_M35]),
            "driver_torque_nm": float(o[K.O_TSW]),
            "diverged": bool(self._state[0, K.K_DIVERGED] >= 0),
        }
