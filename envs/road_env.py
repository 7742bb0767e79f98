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
``margin_5_33a``, ``margin_5_35``, ``diverged`` and, from ``step``,
``off_lane`` (more than 1 m outside the lane), ``off_road`` (the same, except
on a test pad, which has no edge to leave) and ``end_reason``
(:data:`envs.ego.END_REASONS`; ``None`` until the episode ends).

## Rewards
``1 − (offset / half lane)²`` per step while on the road: a lane-keeping
score in [0, 1].

## Episode End
Terminated when the car leaves the road (``|offset| > lane/2 + 1 m``;
``end_reason = "left_road"``) or the hand wheel diverges (``"diverged"``);
truncated at ``duration_s`` (``"duration"``) or at the end of the road
(``"route_end"``).  On a test pad (``RoadSpec(test_pad=True)``) leaving the
lane ends nothing: ``off_lane`` reports it, and the car drives on over the
pad's open surface (the return tests of 7.2 and 7.3 let go of the wheel
and may leave any lane before their window ends).  A road shorter than the
wanted time can be lengthened by repeating its plan
(:meth:`envs.road_geometry.RoadSpec.repeated`), as ``drive`` does.

## Version History
* v0: first version.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from envs.disturbance import RackDisturbance
from envs.ego import SbwEgo, lane_keeping_reward, wrap_angle
from envs.options import parse_reset_options
from envs.render import ego_box, lane, top_view
from envs.road_geometry import Road, RoadSpec
from envs.template import SbwEnvBase, StepEnd
from sbw_eval.errors import ParameterError
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.validation import in_range

RESET_OPTIONS = ("speed_kph", "theta_init_rad")
"""Keys accepted in ``reset(options=...)``."""


class SbwRoadEnv(SbwEnvBase, gym.Env[np.ndarray, np.ndarray]):
    """The SBW vehicle on its own road (see the module docstring: the manual).

    Parameters
    ----------
    road
        Road geometry and friction segments.
    config
        SBW vehicle and controller; the arm impedance is forced to zero (the
        agent supplies the whole driver torque).
    speed_kph
        Constant speed [km/h], 10 … 200 (unless ``speed_profile_kph``).
    speed_profile_kph
        ``(time_s, speed_kph)`` points of a piecewise-linear speed profile
        (times increasing from 0; held after the last point), or ``None``.
    decision_hz
        Driver decisions per second; must divide 1000.
    max_torque_nm
        Torque of action +1 [N·m].
    duration_s
        Time limit [s].
    render_mode
        ``None`` or ``"rgb_array"``.
    controller, actuator
        Replace ``config.controller`` and ``config.actuator``
        (:class:`envs.ego.SbwEgo`).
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
        speed_profile_kph: Sequence[tuple[float, float]] | None = None,
        controller: str | None = None,
        actuator: str | None = None,
    ) -> None:
        self.road_spec = road if road is not None else RoadSpec()
        self.speed_profile = _profile(speed_profile_kph)
        self.road = Road(self.road_spec)
        self.ego = SbwEgo(
            config, decision_hz, max_torque_nm, controller=controller, actuator=actuator
        )
        self.speed_kph = in_range("speed_kph", speed_kph, 10.0, 200.0)
        self.duration_s = in_range("duration_s", duration_s, 0.1, 24 * 3600.0)
        self._init_api(render_mode)
        self._trail: list[tuple[float, float]] = []

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at the beginning of the road, wheel at rest.

        With a seed, nothing of an earlier episode carries over: the episode
        is the one a new env of the same arguments gives, value for value
        (what lets a batch worker keep one env for its runs,
        :func:`sbw_eval.batch.runner.env_for`; tested there).  The hands'
        damping (:meth:`envs.ego.SbwEgo.set_hand_damping`) is a setting, not
        an episode state: it stays as set.
        """
        super().reset(seed=seed)
        opts, speed, theta0 = parse_reset_options(options, RESET_OPTIONS, self.speed_kph)
        speed_kph = float(speed if speed is not None else self.speed_kph)
        self._profile = None if "speed_kph" in opts else self.speed_profile
        self._speed_mps = speed_kph / 3.6 if self._profile is None else self._speed_at(0.0)
        self._disturbance = RackDisturbance(
            self.ego.sample_time_s, self.duration_s, 0 if seed is None else int(seed)
        )
        self.ego.reset(
            speed_mps=self._speed_mps, mu=float(self.road.mu_at(0.0)), theta_init_rad=theta0,
            seed=seed,
        )  # fmt: skip
        self._speeds = np.full(self.ego.samples_per_step, self._speed_mps)
        self._segments = np.zeros(self.ego.samples_per_step, dtype=np.int64)
        self._s_m = 0.0
        self._offset_m = 0.0
        self._heading_err = 0.0
        self._off_lane = False
        self._trail = [(0.0, 0.0)]
        self._needs_reset = False
        return self._observation(), self._info()

    # ------------------------------------------------------------------ template hooks
    def _kernel_inputs(self) -> tuple[np.ndarray | float, None, np.ndarray | float]:
        """Speed (constant or the profile's per sample); μ and the rack disturbance per sample."""
        ego = self.ego
        if self._profile is None:
            speed: float | np.ndarray = self._speed_mps
            speeds = self._speeds
        else:
            speed = speeds = self._speed_at(ego.time_s + ego.offsets_s)
        seg = self._segments
        # μ per sample straight into the kernel's input
        disturbed = self.road.front_axle_mu(
            self._s_m + ego.cg_to_front_m, speeds, ego.sample_time_s, seg, ego.mu_column
        )
        names = self.road.segment_surface
        if disturbed or self._disturbance.striking:
            dist = self._disturbance.torque_nm(ego.sample_index, [names[k] for k in seg])
        else:
            dist = self._disturbance.quiet(names[seg[-1]])
        return speed, None, dist

    def _after_decision(self, diverged: bool) -> StepEnd:
        ego = self.ego
        if self._profile is not None:
            self._speed_mps = float(self._speed_at(ego.time_s))
        x, y, psi = ego.pose
        self._s_m, self._offset_m, path_psi = self.road.project(x, y, self._s_m)
        self._heading_err = wrap_angle(psi - path_psi)
        self._trail.append((x, y))
        half = 0.5 * self.road_spec.lane_width_m
        self._off_lane = bool(abs(self._offset_m) > half + 1.0)
        return StepEnd(
            diverged=diverged,
            left_road=self._off_lane and not self.road_spec.test_pad,  # a pad has no edge
            route_end=self._s_m >= self.road.end_m,
            time_up=ego.time_s >= self.duration_s - 1e-9,
        )

    def _reward(self, end: StepEnd) -> float:
        half = 0.5 * self.road_spec.lane_width_m
        return lane_keeping_reward(self._offset_m, half, self._off_lane)

    def _step_info(self, end: StepEnd) -> dict[str, Any]:
        info = super()._step_info(end)
        info["off_lane"] = self._off_lane
        return info

    def render(self) -> np.ndarray | None:
        """Top view of the road, the car's track and its position (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        centre = lane(np.column_stack((self.road.x, self.road.y)), self.road_spec.lane_width_m)
        ego = ego_box(self.ego.pose, self.ego.cg_to_front_m, self.config.vehicle.cg_to_rear_m)
        return top_view([centre], [], ego, np.array(self._trail), window_m=80.0)

    # ------------------------------------------------------------------ helpers
    def _speed_at(self, t_s: Any) -> Any:
        assert self._profile is not None
        return np.interp(t_s, self._profile[0], self._profile[1])

    def _observation(self) -> np.ndarray:
        v = self._speed_mps
        curv = (
            float(self.road.curvature_at(self._s_m)),
            float(self.road.curvature_at(self._s_m + v)),
            float(self.road.curvature_at(self._s_m + 2 * v)),
        )
        return self.ego.observation(
            speed_mps=v, offset_m=self._offset_m, heading_error_rad=self._heading_err,
            curvatures_1pm=curv,
        )  # fmt: skip

    def _info(self) -> dict[str, Any]:
        seg = self.road.segment_index(self._s_m + self.ego.cg_to_front_m)
        info = self.ego.info()
        info["s_m"] = self._s_m
        info["lateral_offset_m"] = self._offset_m
        info["segment_id"] = seg
        info["surface"] = self.road.segment_surface[seg]
        info["mu"] = self.road.segment_mu_of(seg)
        return info


def _profile(points: Sequence[tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Validated ``(times [s], speeds [m/s])`` of a speed profile, or ``None``."""
    if points is None:
        return None
    pts = list(points)
    if not pts:
        raise ParameterError("speed_profile_kph", "must hold at least one (time_s, speed_kph)")
    times, speeds = [], []
    for k, pair in enumerate(pts):
        if len(pair) != 2:
            raise ParameterError(
                f"speed_profile_kph[{k}]", f"must be (time_s, speed_kph), got {pair}"
            )
        times.append(in_range(f"speed_profile_kph[{k}].time_s", pair[0], 0.0, 24 * 3600.0))
        speeds.append(in_range(f"speed_profile_kph[{k}].speed_kph", pair[1], 10.0, 200.0) / 3.6)
    if times[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(times)):
        raise ParameterError("speed_profile_kph", f"times must increase from 0, got {times}")
    return np.array(times), np.array(speeds)
