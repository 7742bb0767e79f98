"""The SBW ego vehicle embedded in any highway-env environment.

## Description
:class:`SteerByWire` (also ``envs.SteerByWire``) wraps a highway-env
environment with lanes (``highway-v0``, ``highway-fast-v0``, ``merge-v0``,
``roundabout-v0``, ``racetrack-v0``, ``intersection-v0``, ``two-way-v0``,
``exit-v0``, ``u-turn-v0``, ``lane-keeping-v0`` or a user's own) and
replaces its controlled vehicle by the steer-by-wire car of this project.  The
wrapped env keeps its road network, its IDM/MOBIL traffic, its rewards,
collision handling and rendering; the ego's pose comes from our vehicle
dynamics (brush tyres, rack, the whole SBW stack at 1 kHz in the compiled
kernel), never from highway-env's kinematic model.  ``sbw/Highway-v0``
(:class:`SbwHighwayEnv`) is the wrapper over ``highway-v0`` with 20 other
vehicles and friction patches.

How it is coupled:

* At ``reset`` the wrapped env builds its scene; the wrapper then swaps its
  ego for an :class:`SbwVehicle` at the same pose and speed (same slot of
  ``road.vehicles`` and ``controlled_vehicles``, ``route`` kept for
  roundabout) and starts the SBW state there.
* A step is one driver decision (default 50 Hz): the kernel advances the SBW
  car by 20 samples with the driver torque held; the ego's pose in the
  traffic scene is updated after every decision.  Traffic runs at its own
  rate (``traffic_hz``, default 15 Hz, the wrapped env's
  ``simulation_frequency``): whenever a traffic tick is due the wrapper runs
  one frame of the wrapped env's own simulation (``road.act``,
  ``road.step``, collisions) and evaluates its reward and termination.  The
  wrapped env's observation is not computed (ours replaces it), which is
  also why the embedded car is cheaper than stock highway-env.
* Speed: drivers only steer; an IDM cruise controller
  (:mod:`envs.longitudinal`) follows the leader in the ego's lane, slows
  for the curves ahead (:data:`envs.longitudinal.CURVE_LAT_ACC_MPS2`) and, at the end of a
  lane that joins a ring (roundabout entries), waits for ring traffic that
  would reach the join within :data:`envs.highway_plan.YIELD_TIME_GAP_S` of the ego.
* Reference: the ego's plan of lanes along its route.  Where two lanes of
  the plan meet with a jump in offset or heading (roundabout entries and
  exits meet the ring at up to 47°), the reference is blended from the old
  lane's end tangent into the new lane over ``max(20 m, 2 s · v)``, so
  offset, heading error and the curvature preview stay continuous.
  ``s_m`` is the distance along the plan and stays continuous where a lane
  does not start at the end of the previous one (``lane-keeping-v0``).
  A plan ends where the only next lane turns back (``two-way-v0``'s
  oncoming lane).
* Envs the wrapper cannot serve are refused at construction with a
  one-line :class:`~sbw_eval.errors.ParameterError` naming why
  (:func:`refusal_reason`): goal-conditioned parking (``parking-*``),
  ``random-road-v0`` (a parking task) and multi-agent envs
  (``intersection-multi-agent-*``).
* Configuration: the wrapped env's ``config`` is its own.  The wrapper
  reads ``simulation_frequency`` (one traffic tick per frame) and
  ``duration`` (its default time limit) at every reset, also after
  ``reset(options={"config": ...})``, and sets no key; a ``traffic_hz``
  that contradicts the config is refused at construction.
* Friction: a side table of :class:`FrictionPatch` (road ``(from, to)``,
  optional lane id, a longitudinal range → surface) gives μ (and the rack
  disturbance of gravel and curbs, :mod:`envs.disturbance`) under the front
  axle per 1 ms sample; the default surface applies elsewhere.  Only the ego
  feels μ: highway-env's traffic ignores it.

Frames: highway-env's y axis points down (right of a car driving along +x);
the SBW stack is ISO (y left, ψ counter-clockwise).  The wrapper mirrors y and
ψ at its edge; the observation is left-positive like every env of this
package.

## Action Space
``Box(-1, 1, (1,), float32)``: driver torque scaled by ``max_torque_nm``.

## Observation Space
The 11-value ``float32`` Box of :mod:`envs.observation`; lateral offset,
heading error and curvature preview are taken to the centre of the ego's
reference lane (its start lane, followed along the planned route).

## Info
The wrapped env's own ``info`` at the most recent traffic tick (``speed``,
``action`` — the neutral action —, ``rewards`` and whatever else its
``_info`` gives; :attr:`SteerByWire.passed_through_info_keys`), and over it
the SBW entries as ``sbw/Road-v0`` (``mu``, ``segment_id``, ``surface``,
``s_m``, ``lateral_offset_m``, stiffness ratios, ρ's, γ, margins,
``diverged``) plus ``crashed`` (highway-env's name) and ``collided``,
``off_road``, ``lane_index``, ``speed_mps``, ``traffic_reward`` and
``traffic_vehicles``.

## Rewards
The wrapped env's reward at the most recent traffic tick (its definitions
assume its own ego: e.g. racetrack's action penalty sees the neutral action).

## Episode End
Terminated on a collision (``crashed``; ``end_reason = "collided"``), on
leaving the road (more than 1 m outside the closest lane; ``"left_road"``),
when the hand wheel diverges (``"diverged"``) or when the wrapped env ends
its scenario itself (``"route_end"``); truncated at ``duration_s`` (by
default the wrapped env's ``duration``) or the wrapped env's own time limit
(``"duration"``), or at the
end of the route (``"route_end"``: highway-env's road is its own, e.g. 10 km
of ``highway-v0``, and is not lengthened).  ``end_reason`` is in the last
step's ``info`` (:data:`envs.ego.END_REASONS`; ``None`` before).

## Version History
* v0: first version.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from highway_env.vehicle.kinematics import Vehicle

from envs.disturbance import RackDisturbance
from envs.ego import SbwEgo, front_axle_arc_m, wrap_angle
from envs.highway_plan import (
    FrictionPatch,
    LaneFriction,
    LaneIndex,
    PlanReference,
    _LanePlan,
)
from envs.longitudinal import CruiseParams, curve_speed_mps, idm_acceleration, speed_profile
from envs.observation import observation_space
from envs.options import parse_reset_options
from envs.template import SbwEnvBase, StepEnd
from sbw_eval.errors import ParameterError
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.validation import in_range, positive_int

RESET_OPTIONS = ("speed_kph", "theta_init_rad", "config")
"""Keys accepted in ``reset(options=...)`` (``config`` goes to the wrapped env, as its own)."""


DEFAULT_DURATION_S = 60.0
"""Time limit of a wrapped env without a ``duration`` (merge, two-way, lane-keeping) [s]."""

PARKING_ENVS = ("parking",)
"""Class-name parts of highway-env envs without lanes to follow (refused at construction)."""


class SbwVehicle(Vehicle):
    """highway-env's view of the SBW ego: pose written by the wrapper.

    ``act`` ignores its input and ``step`` does not integrate: the pose,
    heading, speed and lateral speed come from the SBW vehicle dynamics after
    every driver decision (:meth:`set_state`).  ``step`` only applies a
    collision impact (as :meth:`Vehicle.step` marks ``crashed``) and updates
    the lane.  ``target_speed``, ``target_speeds``, ``speed_index`` and
    ``target_lane_index`` are what highway-env's traffic models and rewards
    read from an ego (``two-way-v0``'s reward reads the last two).
    """

    def __init__(
        self,
        road: Any,
        position: Any,
        heading: float = 0.0,
        speed: float = 0.0,
        predition_type: str = "constant_steering",
    ) -> None:
        super().__init__(road, position, heading, speed, predition_type)
        self.target_speed = float(speed)
        self.target_speeds = np.array([float(speed)])
        self.speed_index = 0
        self.lateral_speed = 0.0
        self.route: list[LaneIndex] | None = None

    def index_to_speed(self, index: int) -> float:
        """Speed of entry ``index`` of :attr:`target_speeds` [m/s] (highway-env's finite MDP)."""
        return float(self.target_speeds[index])

    def speed_to_index(self, speed: float) -> int:
        """Index of the entry of :attr:`target_speeds` nearest to ``speed`` [m/s]."""
        return int(np.argmin(np.abs(np.asarray(self.target_speeds, dtype=float) - speed)))

    @property
    def target_lane_index(self) -> LaneIndex:
        """The lane the car is in (what highway-env's rewards read from an ego)."""
        return self.lane_index

    def act(self, action: Any = None) -> None:
        """Ignored: the SBW car is driven through the wrapper."""

    def step(self, dt: float) -> None:
        """No integration (the SBW kernel moves the car); impacts mark a crash."""
        if getattr(self, "impact", None) is not None:
            self.crashed = True
            self.impact = None
        self.on_state_update()

    def set_state(
        self, x_m: float, y_m: float, heading_rad: float, speed_mps: float,
        lateral_speed_mps: float, road_wheel_angle_rad: float,
    ) -> None:  # fmt: skip
        """Write the pose in highway-env's frame (y down, heading clockwise)."""
        self.position = np.array([x_m, y_m])
        self.heading = heading_rad
        self.speed = speed_mps
        self.lateral_speed = lateral_speed_mps
        self.action["steering"] = road_wheel_angle_rad

    def follow(self, ego: SbwEgo, speed_mps: float) -> None:
        """Take the SBW ego's pose (ISO, mirrored into highway-env's frame) and speed."""
        x, y, psi = ego.pose
        self.set_state(
            x, -y, -psi, speed_mps, ego.lateral_speed_mps, -ego.road_wheel_angle_rad
        )  # fmt: skip

    @property
    def velocity(self) -> np.ndarray:
        """Velocity with the lateral (sideslip) part, highway-env frame [m/s]."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        # highway-env's y points down: the ISO left of the car is (sin h, -cos h)
        return np.array(
            [self.speed * c + self.lateral_speed * s, self.speed * s - self.lateral_speed * c]
        )

    def __deepcopy__(self, memo: dict[int, Any]) -> Vehicle:
        """A plain :class:`Vehicle` snapshot (for highway-env's predictions and history)."""
        v = Vehicle(self.road, np.array(self.position), self.heading, self.speed)
        v.crashed = self.crashed
        v.lane_index, v.lane = self.lane_index, self.lane
        v.action = copy.deepcopy(self.action, memo)
        return v

    @classmethod
    def create_from(cls, vehicle: Vehicle) -> Vehicle:
        """History snapshots are plain vehicles (see :meth:`__deepcopy__`)."""
        return Vehicle.create_from(vehicle)


class SteerByWire(
    SbwEnvBase, gym.Wrapper[np.ndarray, np.ndarray, Any, Any], gym.utils.RecordConstructorArgs
):
    """Embed the SBW ego vehicle in a highway-env environment (see the module docstring).

    Its constructor arguments are recorded (``RecordConstructorArgs``: ``env.spec``
    re-creates it); the wrapped env's configuration is honoured, none of it set.

    Parameters
    ----------
    env
        A highway-env environment (e.g. ``gym.make("highway-v0")``), not yet
        reset.  Refused (:func:`refusal_reason`): multi-agent,
        goal-conditioned and parking envs.
    surfaces
        Friction patches, or a mapping ``(from, to) → surface`` for whole roads.
    default_surface
        Surface outside the patches.
    config
        SBW vehicle and controller.
    speed_kph
        Set speed of the cruise controller and start speed [km/h]; ``None``
        keeps the wrapped env's ego speed (and its ``target_speed``).
    decision_hz
        Driver decisions per second; must divide 1000.
    traffic_hz
        Traffic ticks per second: one frame of the wrapped env's simulation
        each.  ``None`` takes its ``simulation_frequency``; a value must
        equal it (set the env's config to change it: the wrapper does not).
    max_torque_nm
        Torque of action +1 [N·m].
    duration_s
        The wrapper's own time limit [s]; ``None`` takes the wrapped env's
        ``duration`` (:data:`DEFAULT_DURATION_S` if it has none).  The
        wrapped env's own limit applies as well.
    cruise
        IDM parameters of the cruise controller.
    controller, actuator
        Replace ``config.controller`` and ``config.actuator``
        (:class:`envs.ego.SbwEgo`).

    Raises
    ------
    ParameterError
        An env the wrapper cannot serve (one line naming why), or a
        ``traffic_hz`` the wrapped env's configuration contradicts.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        surfaces: Sequence[FrictionPatch] | Mapping[tuple[str, str], str] = (),
        default_surface: str = "dry",
        config: SbwConfig | None = None,
        speed_kph: float | None = None,
        decision_hz: int = 50,
        traffic_hz: int | None = None,
        max_torque_nm: float = 8.0,
        duration_s: float | None = None,
        cruise: CruiseParams | None = None,
        controller: str | None = None,
        actuator: str | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, surfaces=surfaces, default_surface=default_surface, config=config,
            speed_kph=speed_kph, decision_hz=decision_hz, traffic_hz=traffic_hz,
            max_torque_nm=max_torque_nm, duration_s=duration_s, cruise=cruise,
            controller=controller, actuator=actuator,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        inner = env.unwrapped
        if not hasattr(inner, "road") or not hasattr(inner, "configure"):
            raise ParameterError("env", f"must be a highway-env environment, got {inner!r}")
        _refuse(env)
        if isinstance(surfaces, Mapping):
            patches = [FrictionPatch(road=tuple(k), surface=v) for k, v in surfaces.items()]  # type: ignore[arg-type]
        else:
            patches = list(surfaces)
        self.friction = LaneFriction(patches, default_surface)
        self.ego = SbwEgo(
            config, decision_hz, max_torque_nm, controller=controller, actuator=actuator
        )
        self._s_front = np.empty(self.ego.samples_per_step)  # front axle per sample, reused
        self.speed_kph = None if speed_kph is None else in_range("speed_kph", speed_kph, 5.0, 200.0)
        self._traffic_hz_arg = None if traffic_hz is None else positive_int(
            "traffic_hz", traffic_hz, 1, 1000
        )  # fmt: skip
        self._duration_arg = None if duration_s is None else in_range(
            "duration_s", duration_s, 0.1, 24 * 3600.0
        )  # fmt: skip
        self._read_inner_config()
        self.cruise = cruise if cruise is not None else CruiseParams()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space()
        self._needs_reset = True
        self._inner_info: dict[str, Any] = {}
        self._passed_through: tuple[str, ...] = ()

    def _read_inner_config(self) -> None:
        """Traffic rate and time limits from the wrapped env's config (:func:`inner_timing`)."""
        cfg: dict[str, Any] = self.env.unwrapped.config  # type: ignore[attr-defined]
        self.traffic_hz, self.env_duration_s, self.duration_s = inner_timing(
            cfg, self._traffic_hz_arg, self._duration_arg
        )

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the wrapped env, swap its ego for the SBW car, start the SBW state."""
        opts, speed_kph, theta0 = parse_reset_options(
            options, RESET_OPTIONS, self.speed_kph, (5.0, 200.0)
        )
        inner_options = {"config": opts["config"]} if "config" in opts else None
        self.env.reset(seed=seed, options=inner_options)
        _refuse(self.env)  # a new config may have made it multi-agent
        self._read_inner_config()
        inner: Any = self.env.unwrapped
        self.friction.check_network(inner.road.network)
        old = inner.controlled_vehicles[0]
        self.car = car = swap_in_sbw_vehicle(inner, speed_kph)
        self._speed_mps = speed = float(car.speed)
        self._accel_mps2 = 0.0
        plan_seed = 0 if seed is None else int(seed)
        self.ref = ref = PlanReference(
            inner.road.network, old.lane_index, car.route, plan_seed, self.friction, car.position
        )
        mu, _, _ = ref.friction_at(ref.s_m + self.ego.cg_to_front_m)
        self.ego.reset(
            speed_mps=speed, mu=mu, x_m=float(car.position[0]), y_m=-float(car.position[1]),
            psi_rad=-float(car.heading), theta_init_rad=theta0, seed=seed,
        )  # fmt: skip
        self._disturbance = RackDisturbance(self.ego.sample_time_s, self.duration_s, plan_seed)
        self._sync_car()
        self._next_tick_s = 1.0 / self.traffic_hz
        self._traffic_reward = 0.0
        self._traffic_terminated = self._traffic_truncated = False
        self._update_cruise()
        self._needs_reset = False
        ref.track(car.position, self._speed_mps)
        self._inner_info = wrapped_info(inner)
        return self._observation(), self._info(off_road=False)

    def render(self) -> Any:
        """The wrapped env's rendering (``rgb_array``), with the SBW car in it."""
        return self.env.render()

    @property
    def plan(self) -> _LanePlan:
        """The ego's plan of lanes (after ``reset``)."""
        return self.ref.plan

    @property
    def _plan_k(self) -> int:
        return self.ref.k

    @property
    def passed_through_info_keys(self) -> tuple[str, ...]:
        """Keys of ``info`` that are the wrapped env's own (and not also the wrapper's)."""
        return self._passed_through

    # ------------------------------------------------------------------ template hooks
    def _kernel_inputs(self) -> tuple[np.ndarray, np.ndarray | float, np.ndarray | float]:
        """Cruise speed per sample; μ and the rack disturbance under the front axle per sample."""
        self._speeds = speeds = speed_profile(self._speed_mps, self._accel_mps2, self.ego.offsets_s)
        s_front, ref = self._s_front, self.ref
        front_axle_arc_m(ref.s_m + self.ego.cg_to_front_m, speeds, self.ego.sample_time_s, s_front)
        ref.update_lane(self.car.position)
        mu, surfaces = ref.front_axle_mu(s_front)
        return speeds, mu, self._disturbance.torque_nm(self.ego.sample_index, surfaces)

    def _after_decision(self, diverged: bool) -> StepEnd:
        """The car moved in the scene and tracked on its plan; traffic ticks run when due."""
        t_s = self.ego.sample_time_s
        self._speed_mps = max(0.0, float(self._speeds[-1] + self._accel_mps2 * t_s))
        self._sync_car()
        self.ref.track(self.car.position, self._speed_mps)
        inner: Any = self.env.unwrapped
        while self.ego.time_s >= self._next_tick_s - 1e-9:
            self._next_tick_s += 1.0 / self.traffic_hz
            inner.time += 1.0 / self.traffic_hz
            # one frame of the wrapped env's own simulation (AbstractEnv._simulate's
            # loop body, at its simulation_frequency; the ego ignores the action)
            inner.road.act()
            inner.road.step(1.0 / self.traffic_hz)
            inner.steps += 1
            neutral = neutral_action(inner)
            self._traffic_reward = float(inner._reward(neutral))
            self._traffic_terminated = bool(inner._is_terminated())
            self._traffic_truncated = bool(inner._is_truncated())
            self._inner_info = wrapped_info(inner, neutral)
            self._update_cruise()
            if self.car.crashed:
                break
        crashed = bool(self.car.crashed)
        return StepEnd(
            diverged=diverged, collided=crashed, left_road=self.ref.off_road(self.car),
            # the wrapped env's own end (e.g. a goal reached) is its scenario's end
            route_end=self.ref.route_ended or (self._traffic_terminated and not crashed),
            time_up=self.ego.time_s >= self.duration_s - 1e-9 or self._traffic_truncated,
            scenario_done=self._traffic_terminated,
        )  # fmt: skip

    def _reward(self, end: StepEnd) -> float:
        return self._traffic_reward

    def _step_info(self, end: StepEnd) -> dict[str, Any]:
        return self._info(off_road=end.left_road)

    # ------------------------------------------------------------------ coupling
    def _sync_car(self) -> None:
        self.car.follow(self.ego, self._speed_mps)

    def _neutral_action(self) -> Any:
        return neutral_action(self.env.unwrapped)

    def _update_cruise(self) -> None:
        road: Any = self.env.unwrapped.road  # type: ignore[attr-defined]
        self._accel_mps2 = cruise_acceleration(
            self.car, road, self.ref, self._speed_mps, self.cruise
        )

    def _observation(self) -> np.ndarray:
        v = self._speed_mps
        ref = self.ref
        heading_err = -wrap_angle(float(self.car.heading) - ref.heading_ref)
        return self.ego.observation(
            speed_mps=v, offset_m=-ref.lat_ref, heading_error_rad=heading_err,
            curvatures_1pm=(ref.curvature(0.0), ref.curvature(v), ref.curvature(2 * v)),
        )  # fmt: skip

    def _info(self, off_road: bool) -> dict[str, Any]:
        ref = self.ref
        mu, surface, patch = ref.friction_at(ref.s_m + self.ego.cg_to_front_m)
        where = ref.plan.locate(ref.k, ref.s_m + self.ego.cg_to_front_m)
        road = ref.plan.lanes[where[0]] if where is not None else ref.plan.lanes[-1]
        own, crashed = self.ego.info(), bool(self.car.crashed)
        own.update(
            s_m=ref.distance_m + ref.s_m, lateral_offset_m=-ref.lat_ref,
            segment_id=f"{road[0]}-{road[1]}/{patch}", surface=surface, mu=mu, crashed=crashed,
            collided=crashed, off_road=off_road, lane_index=tuple(self.car.lane_index),
            speed_mps=self._speed_mps, traffic_reward=self._traffic_reward,
            traffic_vehicles=len(self.env.unwrapped.road.vehicles) - 1,  # type: ignore[attr-defined]
        )  # fmt: skip
        # the wrapped env's keys (a copy: callers keep each info); ours win where both have one
        self._passed_through = tuple(k for k in self._inner_info if k not in own)
        info = copy.deepcopy(self._inner_info)
        info.update(own)
        return info


def inner_timing(
    cfg: Mapping[str, Any], traffic_hz: int | None, duration_s: float | None
) -> tuple[int, float | None, float]:
    """``(traffic rate [Hz], the env's own time limit [s] or None, the wrapper's [s])``.

    From the wrapped env's configuration, which it keeps: one traffic tick
    per frame of its ``simulation_frequency``; the wrapper's limit is
    ``duration_s`` if given, else the env's ``duration``, else
    :data:`DEFAULT_DURATION_S`.

    Raises
    ------
    ParameterError
        ``traffic_hz`` given and not the env's ``simulation_frequency``, or
        a ``simulation_frequency`` outside 1 … 1000 Hz.
    """
    hz = positive_int("config.simulation_frequency", cfg.get("simulation_frequency", 15), 1, 1000)
    if traffic_hz is not None and traffic_hz != hz:
        raise ParameterError(
            "traffic_hz",
            f"{traffic_hz} contradicts the wrapped env's simulation_frequency={hz} "
            "(one traffic tick is one frame of its simulation): leave traffic_hz out or set "
            f"config={{'simulation_frequency': {traffic_hz}}} on the env",
        )
    own = cfg.get("duration")
    env_duration = None if own is None else float(own)
    if duration_s is not None:
        return hz, env_duration, duration_s
    return hz, env_duration, DEFAULT_DURATION_S if own is None else float(own)


def swap_in_sbw_vehicle(inner: Any, speed_kph: float | None) -> SbwVehicle:
    """Replace a reset highway-env env's ego by an :class:`SbwVehicle` at its pose and speed.

    Same slot of ``road.vehicles`` and ``controlled_vehicles``, ``route``,
    colour, ``target_speeds`` and ``speed_index`` kept; ``speed_kph``
    (``None``: the ego's own speed and ``target_speed``) sets speed and set speed.
    """
    old = inner.controlled_vehicles[0]
    speed = float(old.speed) if speed_kph is None else speed_kph / 3.6
    set_speed = float(getattr(old, "target_speed", speed)) if speed_kph is None else speed
    car = SbwVehicle(inner.road, np.array(old.position, dtype=float), float(old.heading), speed)
    car.target_speed = max(set_speed, 0.5)
    speeds = getattr(old, "target_speeds", None)
    if speeds is not None and np.size(speeds) > 1:
        car.target_speeds = np.asarray(speeds, dtype=float)
    else:  # two entries, so that rewards dividing by size − 1 stay finite
        car.target_speeds = np.array([0.0, car.target_speed])
    car.speed_index = int(getattr(old, "speed_index", 0))
    car.route = list(old.route) if getattr(old, "route", None) else None
    car.color = getattr(old, "color", None)
    slot = next(i for i, v in enumerate(inner.road.vehicles) if v is old)
    inner.road.vehicles[slot] = car
    inner.controlled_vehicles[0] = car
    viewer = getattr(inner, "viewer", None)
    if viewer is not None:
        viewer.observer_vehicle = car
    return car


def neutral_action(inner: Any) -> Any:
    """The action a highway-env env's rewards see from the SBW ego (IDLE, or zeros)."""
    indexes = getattr(inner.action_type, "actions_indexes", None)
    if indexes is not None and "IDLE" in indexes:
        return indexes["IDLE"]
    return np.zeros(inner.action_space.shape, dtype=np.float32)


def wrapped_info(inner: Any, action: Any = None) -> dict[str, Any]:
    """The wrapped env's own ``info`` now (``speed``, ``action``, ``rewards``, ...).

    Its observation is not computed (ours replaces it): ``_info`` gets
    ``None`` for it; the action is the neutral one the ego ignores.
    """
    return dict(inner._info(None, neutral_action(inner) if action is None else action))


def cruise_acceleration(
    car: Vehicle, road: Any, ref: PlanReference, speed_mps: float, cruise: CruiseParams
) -> float:
    """IDM acceleration of the ego [m/s²]: its leader, the curves ahead, a ring entry's yield.

    The leader in the ego's lane; the set speed limited by the curves at the
    car and 1, 2, 3 s ahead (:func:`envs.longitudinal.curve_speed_mps`); at
    a ring entry, waiting as behind a stopped car (:meth:`PlanReference.yield_gap`).
    """
    front, _ = road.neighbour_vehicles(car, car.lane_index)
    gap = lead_speed = None
    if front is not None:
        gap = float(car.lane_distance_to(front)) - 0.5 * (car.LENGTH + front.LENGTH)
        lead_speed = float(front.speed)
    waiting = ref.yield_gap(car, road, speed_mps)
    if waiting is not None and (gap is None or waiting < gap):
        gap, lead_speed = waiting, 0.0  # wait at the entry as behind a stopped car
    v = max(speed_mps, 1.0)
    ahead = np.array([0.0, v, 2.0 * v, 3.0 * v])
    curvature = np.array([ref.curvature(float(ds)) for ds in ahead])
    limit = curve_speed_mps(float(car.target_speed), ahead, curvature, cruise.comfort_decel_mps2)
    return idm_acceleration(speed_mps, limit, gap, lead_speed, cruise)


def refusal_reason(env: gym.Env[Any, Any]) -> str | None:
    """Why the wrapper cannot serve a highway-env env (one line), ``None`` if it can.

    Refused: envs without lanes to follow whose task is a goal on an open lot
    (``parking-*``: goal-conditioned, a ``Dict`` observation with
    ``desired_goal``); ``random-road-v0`` (a parking task too: the ego starts
    at rest in a parking spot and is rewarded for parking in a goal spot);
    multi-agent envs (``intersection-multi-agent-*``: several controlled
    vehicles, the wrapper drives one).  Read from the env's class and its
    configuration, so a registered env and a user's subclass are treated alike.
    """
    inner: Any = env.unwrapped
    spec = getattr(inner, "spec", None) or getattr(env, "spec", None)
    name = getattr(spec, "id", None) or type(inner).__name__
    cfg = getattr(inner, "config", {}) or {}
    action = str((cfg.get("action") or {}).get("type", ""))
    observation = str((cfg.get("observation") or {}).get("type", ""))
    controlled = cfg.get("controlled_vehicles") or 1
    if action.startswith("MultiAgent") or observation.startswith("MultiAgent") or controlled > 1:
        return (
            f"{name} is multi-agent ({controlled} controlled vehicles, {action or 'its'} action): "
            "the SBW wrapper drives exactly one ego"
        )
    if hasattr(inner, "compute_reward") or "Goal" in observation:
        return (
            f"{name} is goal-conditioned ({observation} observation, a goal on an open parking "
            "lot): it has no lanes to follow, the SBW wrapper needs an ego that drives along lanes"
        )
    if any(p in type(inner).__name__.lower() for p in PARKING_ENVS) or "parking_seed" in cfg:
        return (
            f"{name} is a parking task (the ego starts at rest in a parking spot and is rewarded "
            "for parking in a goal spot): it has no lanes to follow"
        )
    return None


def _refuse(env: gym.Env[Any, Any]) -> None:
    """Raise naming why, for an env :func:`refusal_reason` refuses.

    Raises
    ------
    ParameterError
        ``env``, with the one-line reason.
    """
    reason = refusal_reason(env)
    if reason is not None:
        raise ParameterError("env", reason)


HIGHWAY_CONFIG: dict[str, Any] = {
    "lanes_count": 3,
    "vehicles_count": 20,
    "vehicles_density": 1.0,
    "offroad_terminal": False,
}
"""highway-env configuration of ``sbw/Highway-v0`` (on top of ``highway-v0``'s)."""

DEFAULT_HIGHWAY_PATCHES = (
    FrictionPatch(road=("0", "1"), surface="wet", start_m=600.0, end_m=1200.0),
)
"""``sbw/Highway-v0``'s default friction layout: dry, a wet stretch, dry again."""


SBW_HIGHWAY_ID = "sbw/Highway-v0"
"""Registered id of :class:`SbwHighwayEnv`."""


class SbwHighwayEnv(SteerByWire):
    """``sbw/Highway-v0``: the SBW car in highway-env's highway traffic.

    Parameters
    ----------
    vehicles
        Number of other vehicles, 0 … 200.
    lanes
        Number of lanes, 1 … 6.
    surfaces
        Friction patches on road ``("0", "1")`` (the highway); default: wet
        from 600 m to 1200 m after the start of the road.
    default_surface
        Surface outside the patches.
    render_mode
        ``None`` or ``"rgb_array"``.
    **kwargs
        Passed to :class:`SteerByWire` (``speed_kph`` defaults to 80 km/h;
        ``controller=`` and ``actuator=`` choose the feel controller and the
        hand-wheel actuator).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        vehicles: int = 20,
        lanes: int = 3,
        surfaces: Sequence[FrictionPatch] | Mapping[tuple[str, str], str] = DEFAULT_HIGHWAY_PATCHES,
        default_surface: str = "dry",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ParameterError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self._own_kwargs = {
            "vehicles": vehicles, "lanes": lanes, "surfaces": surfaces,
            "default_surface": default_surface, "render_mode": render_mode, **kwargs,
        }  # fmt: skip
        cfg = dict(HIGHWAY_CONFIG)
        cfg["vehicles_count"] = positive_int("vehicles", vehicles, 0, 200)
        cfg["lanes_count"] = positive_int("lanes", lanes, 1, 6)
        # this env builds its highway-env env, so it sets its rates and time limit there
        hz = positive_int("traffic_hz", kwargs.pop("traffic_hz", 15), 1, 1000)
        cfg["simulation_frequency"] = cfg["policy_frequency"] = hz
        cfg["duration"] = in_range("duration_s", kwargs.pop("duration_s", 60.0), 0.1, 24 * 3600.0)
        kwargs.setdefault("speed_kph", 80.0)
        inner = gym.make("highway-v0", config=cfg, render_mode=render_mode)
        super().__init__(inner, surfaces=surfaces, default_surface=default_surface, **kwargs)

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override]
        """``sbw/Highway-v0``'s spec with this env's arguments (re-creates it, not a wrapper)."""
        made = self.env.unwrapped.spec  # what gym.make set on the env it returned
        if made is not None and made.id == SBW_HIGHWAY_ID:
            return made
        return dataclasses.replace(gym.spec(SBW_HIGHWAY_ID), kwargs=dict(self._own_kwargs))
