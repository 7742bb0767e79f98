"""``sbw/Sumo-v0``: the SBW vehicle driving in SUMO traffic through libsumo.

## Description
The agent is the driver: it applies torque to the hand wheel of a
steer-by-wire car on a SUMO network, among SUMO traffic.  Inside every step
the whole SBW stack — hand wheel, sensors, feel controller with parameter
update, rack with its position control, road estimator and the brush-tyre
truth vehicle — runs at 1 kHz in the compiled kernel
(:mod:`sbw_eval.stack.kernel`), with the driver torque held over the step,
exactly as in ``sbw/Road-v0``.  SUMO supplies the road and the traffic:

* **the road** — a network (by default the shipped ``envs/networks/default``:
  3 km, 3 lanes, straights and curves, friction per lane) and a route in it.
  Lane ``friction`` (written in the network, or set by ``surfaces`` through
  ``libsumo.lane.setFriction``) is read back from SUMO with
  ``lane.getFriction`` for the lane under the front axle: located on its
  lane of the route at the start of a step and extrapolated along that lane
  per 1 ms sample.  Junction-internal lanes carry the friction of the lane
  they lead into (``junction_mu="entering"``) or their own, interpolated by
  netconvert (``"sumo"``); see :mod:`envs.sumo_net`.  **Only the ego feels
  μ**: SUMO traffic ignores friction.
* **the traffic** — ``vehicles`` SUMO cars (Krauss car following, LC2013
  lane changing, speed factor ``normc(0.9, 0.1, 0.6, 1.2)`` of the speed
  limit) spread over the first 800 m of the route (the ego starts at
  ``start_m`` = 150 m), inserted from a generated route file one traffic
  step after the ego at free places (``departPos="random_free"``, random
  lane, safe speed) chosen by SUMO's random generator, whose ``--seed`` is
  drawn from the reset seed.  Vehicles and flows of the user's route file
  run as well.
* **the ego in SUMO** — a vehicle ``sbw_ego`` on the route, moved to the
  pose of our dynamics with ``vehicle.moveToXY`` (front bumper, SUMO angle
  ``90° − ψ``) before every traffic step, with SUMO's speed and lane-change
  control off.  SUMO maps it onto the nearest lane of the route (at that
  lane's centre: its lateral offset is ours only), so traffic follows it,
  changes lanes around it and collides with it lane by lane.

Traffic runs at its own step (``traffic_step_s``, default 0.1 s, a whole
number of driver decisions); the ego is integrated at 1 kHz in between.  Its
speed comes from an IDM cruise controller (:mod:`envs.longitudinal`)
following the leader SUMO reports (``vehicle.getLeader``) at the set speed
``speed_kph``.  Collisions are detected by SUMO (``--collision.action warn``,
gap < 0 counts, junctions checked, no teleports) and end the episode.

libsumo runs **one simulation per process**.  The first ``SbwSumoEnv`` that
starts in a process takes libsumo (the fast path, in-process); any further
env started while it runs drives its own ``sumo`` process through TraCI,
with a connection label of its own (``connection_label``; ``backend`` says
which an env uses).  So ``check_env`` through the spec, ``SyncVectorEnv``
and SB3's ``DummyVecEnv`` with several copies work in one process;
``close()`` ends an env's simulation (and frees libsumo for the next env).
Worker processes (``AsyncVectorEnv``, ``SubprocVecEnv``) each get libsumo.
Every network is loaded once by the ``sumo`` binary in a subprocess before
libsumo sees it (a malformed network segfaults libsumo).

## Action Space
``Box(-1, 1, (1,), float32)``: hand-wheel driver torque, scaled to N·m by
``max_torque_nm`` (default 8 N·m).  NaN, infinite or wrongly shaped actions
raise :class:`sbw_eval.errors.ParameterError`; the environment stays usable
after the next ``reset``.

## Observation Space
``Box(float32, (11,))`` — see :mod:`envs.observation` for the table (angle,
rate, speed, yaw rate, lateral offset, heading error, curvature now / 1 s /
2 s ahead, last motor torque, lateral acceleration).  Offset and heading
error are to the centre of the lane the car is in (the route lane nearest to
its centre of gravity), curvature is that lane's.

## Info
``mu`` (friction under the front axle, from SUMO), ``segment_id`` (index in
the route of the edge under the front axle), ``surface`` (the surface named
for that edge in ``surfaces``; the network's own friction by its μ,
``"net μ=0.30"``, or on the shipped network the name of
:data:`sbw_eval.surfaces.SURFACE_MU` whose μ that is, else ``"custom"``),
``s_m`` (arc length along the car's lane of the route), ``lateral_offset_m``,
``lane_id`` (SUMO lane under the front axle), ``edge_id``, ``lane_index``
(SUMO index of the car's lane, 0 = rightmost), ``speed_mps``, ``collided``,
``traffic_vehicles`` (SUMO vehicles besides the ego), ``sumo_time_s``, the
SBW entries of :meth:`envs.ego.SbwEgo.info` (``true_stiffness_ratio``,
``estimated_stiffness_ratio``, ``rho_d``, ``rho_f``, ``rho_k``, ``gamma``,
``margin_5_33a``, ``margin_5_35``, ``diverged``, …) and, from ``step``,
``off_road`` and ``end_reason`` (:data:`envs.ego.END_REASONS`; ``None``
until the episode ends).

## Rewards
``1 − (offset / half lane)²`` per step while on the road and not collided: a
lane-keeping score in [0, 1].

## Episode End
Terminated when the car collides (SUMO reports the ego among the colliding
vehicles; ``end_reason = "collided"``), leaves the road (its centre of
gravity more than 1 m outside every lane of the route; ``"left_road"``) or
the hand wheel diverges (``"diverged"``); truncated at ``duration_s``
(``"duration"``) or 5 m before the end of its lane of the route
(``"route_end"``: the route is the network's and is not lengthened).

## Version History
* v0: first version.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from envs.ego import SbwEgo, lane_keeping_reward
from envs.longitudinal import (
    CruiseParams,
    curve_brake_mps2,
    idm_acceleration,
)
from envs.observation import N_OBS
from envs.options import parse_reset_options
from envs.render import FRONT_OVERHANG_M, REAR_OVERHANG_M, ego_box, top_view
from envs.sumo_friction import RouteFriction, SurfacesArg
from envs.sumo_net import (
    DEFAULT_NET_FILE,
    DEFAULT_ROUTE_FILE,
    OBSERVED,
    POSE_NOT_FINITE,
    LanePath,
    check_junction_mu,
    existing_file,
    read_route,
    report_tight_curves,
    validate_network,
)
from envs.sumo_route import OFF_ROAD_MARGIN_M, SumoRoute
from envs.sumo_sim import (
    EGO_ID,
    LaneFrictionCache,
    SumoSimulation,
    TrafficView,
)
from envs.sumo_sim import libsumo as _libsumo
from envs.sumo_traffic import TrafficFile
from envs.template import SbwEnvBase, StepEnd
from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.validation import in_range, positive_int

__all__ = ["EGO_ID", "OFF_ROAD_MARGIN_M", "RESET_OPTIONS", "SbwSumoEnv", "_libsumo"]

RESET_OPTIONS = ("speed_kph", "theta_init_rad", "lane_index")
"""Keys accepted in ``reset(options=...)``."""

ROUTE_END_MARGIN_M = 5.0
"""Gap to the end of the lane path at which an episode is truncated [m]."""


class SbwSumoEnv(SbwEnvBase, gym.Env[np.ndarray, np.ndarray]):
    """The SBW vehicle in SUMO traffic (see the module docstring: the manual).

    Parameters
    ----------
    net_file, route_file
        SUMO network and the route file holding the ego's route (and any
        traffic of the user's own); ``None``: the shipped default network
        and its route (``route_file`` is needed with a ``net_file`` of one's own).
    route_id
        Id of the ego's route in ``route_file``; ``None`` takes the first.
    surfaces
        ``None`` or ``"network"`` keeps the network's friction; one surface
        name sets every lane of the route; one entry per route edge — a
        surface name, a μ, ``(name, measured μ)`` or ``"network"`` — sets
        each edge's lanes (``lane.setFriction`` at every reset).  Labels in
        ``info["surface"]``: the name, ``"μ=0.42"`` for a bare μ, the network's
        own friction by its μ (``"net μ=0.30"``; catalogue names on the shipped one).
    junction_mu
        ``"entering"`` or ``"sumo"``: friction of junction-internal lanes.
    vehicles
        SUMO traffic vehicles generated around the ego, 0 … 500.
    config, controller, actuator
        SBW vehicle and controller, with ``config.controller`` and
        ``config.actuator`` replaced if given (:class:`envs.ego.SbwEgo`).
    speed_kph, cruise
        Set speed [km/h], 10 … 200, and the cruise controller's IDM parameters.
    lane_index, start_m
        Lane the ego starts in (0 = rightmost; ``None``: the middle, right of
        middle for an even count) and its arc length along it [m].
    decision_hz, max_torque_nm, duration_s
        Driver decisions per second (must divide 1000), torque of action +1
        [N·m], time limit [s].
    traffic_step_s
        SUMO step length [s]: a whole number of decisions, ≤ 1 s.
    render_mode
        ``None`` or ``"rgb_array"``.
    default_surface
        With ``surfaces=None``: the surface of route edges whose lanes carry
        no ``friction`` (SUMO would give 1.0; :attr:`friction_source`).

    Raises
    ------
    ConfigFileError
        A network or route file is missing or SUMO cannot load it (checked
        in a subprocess), or the route is not in the route file.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        net_file: str | Path | None = None,
        route_file: str | Path | None = None,
        route_id: str | None = None,
        surfaces: SurfacesArg = None,
        junction_mu: str = "entering",
        vehicles: int = 30,
        config: SbwConfig | None = None,
        speed_kph: float = 80.0,
        lane_index: int | None = None,
        start_m: float = 150.0,
        decision_hz: int = 50,
        traffic_step_s: float = 0.1,
        max_torque_nm: float = 8.0,
        duration_s: float = 60.0,
        cruise: CruiseParams | None = None,
        render_mode: str | None = None,
        default_surface: str = "dry",
        controller: str | None = None,
        actuator: str | None = None,
    ) -> None:
        self.ego = SbwEgo(
            config, decision_hz, max_torque_nm, controller=controller, actuator=actuator
        )
        self.speed_kph = in_range("speed_kph", speed_kph, 10.0, 200.0)
        self.duration_s = in_range("duration_s", duration_s, 0.1, 24 * 3600.0)
        self.start_m = in_range("start_m", start_m, 0.0, 1e5)
        self.vehicles = positive_int("vehicles", vehicles, 0, 500)
        self.lane_index = _lane_index("lane_index", lane_index)
        self.junction_mu = check_junction_mu(junction_mu)
        self._steps_per_tick = _steps_per_tick(traffic_step_s, self.dt_s)
        self.traffic_step_s = self._steps_per_tick * self.dt_s
        self.cruise = cruise if cruise is not None else CruiseParams()
        self._init_api(render_mode)
        self.net_file, self.route_file = _network_files(net_file, route_file)
        self.route_id, self.route_edges = read_route(self.route_file, route_id)
        self.route_friction = RouteFriction(
            self.net_file, self.route_edges, surfaces, default_surface,
            shipped=self.net_file == DEFAULT_NET_FILE,
        )  # fmt: skip
        self.surfaces = self.route_friction.surfaces
        """μ per route edge set at every reset; ``None`` (or ``None`` entries): the network's."""
        self.friction_source = self.route_friction.source
        """Where the friction comes from: ``surfaces``, the ``network``, or its default surface."""
        self._axle_m = self.ego.cg_to_front_m  # centre of gravity to front axle [m]
        self._front_m = self._axle_m + FRONT_OVERHANG_M  # ... to front bumper [m]
        self._length_m = self._front_m + self.config.vehicle.cg_to_rear_m + REAR_OVERHANG_M
        self._traffic_file = TrafficFile(
            self.net_file, self.route_edges, self.vehicles, self.traffic_step_s, self._length_m
        )
        self.traffic_file = self._traffic_file.path
        validate_network(self.net_file, [self.route_file, self.traffic_file])
        self._sumo = SumoSimulation(
            self.net_file, (self.route_file, self.traffic_file), self.traffic_step_s, self._front_m
        )
        self._friction = LaneFrictionCache(self._sumo)  # lane friction read from SUMO this step
        self._route: SumoRoute | None = None  # the lane paths, at the first reset
        self._trail: list[tuple[float, float]] = []
        self.tight_curves: list[tuple[str, float, float]] | None = None
        """``(lane, radius [m], allowed speed [m/s])`` of the route's curves too tight for
        ``speed_kph`` (after the first reset; reported by a :class:`TightCurveWarning`)."""

    @property
    def backend(self) -> str | None:
        """``"libsumo"`` or ``"traci"`` while a simulation runs, else ``None``."""
        return self._sumo.backend

    @property
    def connection_label(self) -> str | None:
        """TraCI connection label of this env (``None`` on libsumo)."""
        return self._sumo.connection_label

    @property
    def lane_paths(self) -> tuple[LanePath, ...]:
        """The route's lanes, one path per lane of its first edge (after the first reset)."""
        return tuple(self._route.paths) if self._route is not None else ()

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: SUMO (re)started, seeded from ``seed``; the ego at ``start_m``."""
        super().reset(seed=seed)
        opts, speed, theta0 = parse_reset_options(options, RESET_OPTIONS, self.speed_kph)
        lane_opt = _lane_index("options.lane_index", opts.get("lane_index", self.lane_index))
        self._needs_reset = True
        self._traffic_file.ensure()  # the temp folder may have been cleaned up under us
        sim = self._sumo.start(int(self.np_random.integers(0, 2**31 - 1)))
        if self._route is None:  # the network is fixed: its lane paths once
            self._route = SumoRoute(
                sim, self.route_edges, self.junction_mu, self._friction,
                self.ego.samples_per_step, self._axle_m,
            )  # fmt: skip
        route = self._route
        k = (len(route.paths) - 1) // 2 if lane_opt is None else int(lane_opt)
        path = route.start_path(k, self.start_m, self._front_m)
        _apply_surfaces(sim, self.route_edges, self.surfaces)
        if self.tight_curves is None:
            self.tight_curves = report_tight_curves(
                self.net_file, route.paths, self.speed_kph, self._friction
            )
        speed_kph = speed if speed is not None else self.speed_kph
        self._set_speed_mps = self._speed_mps = speed_kph / 3.6
        x0, y0, psi0 = path.point_at(self.start_m)
        self._sumo.insert_ego(
            self.route_id, k, self.start_m + self._front_m, self._speed_mps, (x0, y0, psi0),
            f"{path.pieces[0]} (occupied by a vehicle of {self.route_file}?)",
        )  # fmt: skip
        self._friction.clear()
        route.start(x0, y0, psi0, self._speed_mps, self.start_m)
        self.ego.reset(
            speed_mps=self._speed_mps, mu=route.mu_now(), x_m=x0, y_m=y0, psi_rad=psi0,
            theta_init_rad=theta0, seed=seed,
        )  # fmt: skip
        self._traffic = self._sumo.read(self._speed_mps)
        self._trail = [(x0, y0)]
        self._needs_reset = False
        return self._observation(), self._info()

    def render(self) -> np.ndarray | None:
        """Top view around the ego: lanes, SUMO vehicles, the ego and its track (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        if not self._trail:
            raise ParameterError("reset", "call reset() before render()")
        ego = ego_box(self.ego.pose, self.ego.cg_to_front_m, self.config.vehicle.cg_to_rear_m)
        lanes = self._route.lanes_drawn if self._route is not None else []
        return top_view(lanes, self._sumo.vehicle_boxes(), ego, np.array(self._trail))

    def close(self) -> None:
        """End the SUMO simulation and free the process for another env."""
        self._sumo.close()
        self._needs_reset = True
        super().close()

    # ------------------------------------------------------------------ template hooks
    def _kernel_inputs(self) -> tuple[None, None, float]:
        """Cruise speed and SUMO's μ under the front axle per sample, into the kernel input."""
        v0, route = self._speed_mps, self._road()
        self._accel_mps2 = _cruise_mps2(
            v0, self._set_speed_mps, route.curve_speed(self._set_speed_mps, self.cruise),
            self._traffic, self.cruise,
        )  # fmt: skip
        route.kernel_inputs(self.ego, v0, self._accel_mps2)
        return None, None, 0.0

    def _after_decision(self, diverged: bool) -> StepEnd:
        """The car placed on the route and observed in one compiled call; a traffic step if due."""
        ego, route = self.ego, self._road()
        speed_end = self._speed_mps + self._accel_mps2 * self.dt_s  # speed_profile at the end
        self._speed_mps = v = speed_end if speed_end >= 0.0 or speed_end != speed_end else 0.0
        self._obs: np.ndarray | None = np.empty(N_OBS, dtype=np.float32)  # callers keep them
        done = route.place_and_observe(ego, v, self._obs)
        if done != OBSERVED:  # no curvature ahead (a NaN arc length), or the pose is lost
            self._obs = None
        self._lost = done == POSE_NOT_FINITE
        if self._lost:
            if not diverged:
                raise SimulationError(f"the ego's pose is not finite {ego.pose}")
            return StepEnd(diverged=True)
        x, y, psi = route.placed()
        self._trail.append((x, y))
        if ego.steps % self._steps_per_tick == 0:
            self._traffic = self._sumo.traffic_step(x, y, psi, self._speed_mps)
            self._friction.clear()  # SUMO may have changed a lane's friction
        return StepEnd(
            diverged=diverged, collided=self._traffic.collided, left_road=route.off_road,
            route_end=route.s_m >= route.lane_path.length_m - self._front_m - ROUTE_END_MARGIN_M,
            time_up=ego.steps * ego.dt_s >= self.duration_s - 1e-9,
        )  # fmt: skip

    def _reward(self, end: StepEnd) -> float:
        route, bad = self._road(), end.left_road or end.collided
        return 0.0 if self._lost else lane_keeping_reward(route.offset_m, route.half_width_m, bad)

    def _step_observation(self) -> np.ndarray:
        return self._obs if self._obs is not None else self._observation()

    # ------------------------------------------------------------------ helpers
    def _road(self) -> SumoRoute:
        assert self._route is not None, "reset() builds the route"
        return self._route

    def _observation(self) -> np.ndarray:
        route = self._road()
        return self.ego.observation(
            speed_mps=self._speed_mps, offset_m=route.offset_m,
            heading_error_rad=route.heading_err, curvatures_1pm=route.curvatures(self._speed_mps),
        )  # fmt: skip

    def _info(self) -> dict[str, Any]:
        info = self.ego.info()
        info.update(self._road().info(self.route_friction.label))
        info.update(
            speed_mps=self._speed_mps, collided=bool(self._traffic.collided),
            traffic_vehicles=self._traffic.vehicles, sumo_time_s=self._traffic.time_s,
        )  # fmt: skip
        return info


def _lane_index(field: str, value: Any) -> Any:
    """``value`` checked as a lane index, 0 … 100 (``None``: the middle lane)."""
    if value is not None:
        positive_int(field, value, 0, 100)
    return value


def _cruise_mps2(
    speed_mps: float, set_speed_mps: float, limit_mps: float, traffic: TrafficView,
    cruise: CruiseParams,
) -> float:  # fmt: skip
    """IDM acceleration behind SUMO's leader at the curve-limited set speed [m/s²].

    With a curve ahead (``limit_mps`` below the set speed) the ego brakes to
    its speed as planned (:func:`envs.longitudinal.curve_brake_mps2`).
    """
    acc = idm_acceleration(speed_mps, limit_mps, traffic.gap_m, traffic.leader_speed_mps, cruise)
    if limit_mps < set_speed_mps:
        acc = curve_brake_mps2(acc, speed_mps, limit_mps, cruise)
    return acc


def _steps_per_tick(traffic_step_s: float, dt_s: float) -> int:
    """Driver decisions per SUMO step; refuses a step that is not a whole number of them."""
    tick = in_range("traffic_step_s", traffic_step_s, 0.0, 1.0, low_open=True)
    steps = max(1, round(tick / dt_s))
    if abs(steps * dt_s - tick) > 1e-9:
        raise ParameterError("traffic_step_s", f"must be a whole number of decisions of {dt_s:g} s")
    return steps


def _network_files(net_file: str | Path | None, route_file: str | Path | None) -> tuple[Path, Path]:
    """The network and route file, checked: existing, and loaded by ``sumo`` in a subprocess."""
    if net_file is None:
        net = DEFAULT_NET_FILE
        route = existing_file(
            route_file if route_file is not None else DEFAULT_ROUTE_FILE, "SUMO route file"
        )
    else:
        net = existing_file(net_file, "SUMO network file")
        if route_file is None:
            raise ParameterError("route_file", "is needed with a net_file of your own")
        route = existing_file(route_file, "SUMO route file")
    validate_network(net, [route])
    return net, route


def _apply_surfaces(
    sim: Any, edges: Sequence[str], surfaces: Sequence[float | None] | None
) -> None:
    """``lane.setFriction`` on every lane of each route edge with a μ (``None``: the network's)."""
    if surfaces is None:
        return
    for edge, mu in zip(edges, surfaces, strict=True):
        if mu is None:  # keeps the network's own friction
            continue
        for j in range(int(sim.edge.getLaneNumber(edge))):
            sim.lane.setFriction(f"{edge}_{j}", mu)
