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

import math
import shutil
import tempfile
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.ego import SbwEgo, lane_keeping_reward
from envs.longitudinal import (
    CURVE_SETTLE_S,
    CruiseParams,
    curve_brake_mps2,
    curve_lat_acc_mps2,
    curve_speed_mps,
    idm_acceleration,
)
from envs.observation import N_OBS, observation_space
from envs.options import parse_reset_options
from envs.render import FRONT_OVERHANG_M, REAR_OVERHANG_M, ego_box, top_view
from envs.render import lane as lane_to_draw
from envs.sumo_friction import RouteFriction, SurfacesArg
from envs.sumo_net import (
    DEFAULT_NET_FILE,
    DEFAULT_ROUTE_FILE,
    JUNCTION_MU,
    N_PLACE,
    NO_CURVATURE,
    OBS_BOUNDS,
    PL_CURV_0,
    PL_CURV_1,
    PL_CURV_2,
    POSE_NOT_FINITE,
    LaneApi,
    LanePath,
    LanePathSet,
    existing_file,
    front_axle_inputs,
    lane_curvatures,
    place_and_observe,
    read_route,
    report_tight_curves,
    route_lane_paths,
    validate_network,
)
from envs.sumo_sim import (
    EGO_ID,
    LaneFrictionCache,
    SumoSimulation,
)
from envs.sumo_sim import libsumo as _libsumo
from envs.sumo_traffic import EGO_TYPE, write_traffic
from envs.template import SbwEnvBase, StepEnd
from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.validation import in_range, positive_int

__all__ = ["EGO_ID", "RESET_OPTIONS", "SbwSumoEnv", "_libsumo"]

RESET_OPTIONS = ("speed_kph", "theta_init_rad", "lane_index")
"""Keys accepted in ``reset(options=...)``."""

ROUTE_END_MARGIN_M = 5.0
"""Gap to the end of the lane path at which an episode is truncated [m]."""

OFF_ROAD_MARGIN_M = 1.0
"""Distance outside every lane at which the car has left the road [m]."""


class SbwSumoEnv(SbwEnvBase, gym.Env[np.ndarray, np.ndarray]):
    """The SBW vehicle in SUMO traffic (see the module docstring: the manual).

    Parameters
    ----------
    net_file
        SUMO network; ``None`` for the shipped default network.
    route_file
        Route file holding the ego's route (and, if wanted, traffic of the
        user's own); ``None`` for the default network's route.  Needed with
        a ``net_file`` of one's own.
    route_id
        Id of the ego's route in ``route_file``; ``None`` takes the first.
    surfaces
        ``None`` or ``"network"`` keeps the network's friction; one surface
        name sets every lane of the route to it; a sequence with one entry
        per route edge — a surface name, a μ, or ``(name, μ)`` (a measured μ
        on a named surface), ``"network"`` keeping that edge's own — sets
        each edge's lanes (``lane.setFriction`` at every reset).
        ``info["surface"]``: the name (``"μ=0.42"`` for a bare μ); the
        network's own friction by its μ (``"net μ=0.30"``), except on the
        shipped network, whose lanes carry catalogue surfaces.
    junction_mu
        ``"entering"`` or ``"sumo"``: friction of junction-internal lanes.
    vehicles
        SUMO traffic vehicles generated around the ego, 0 … 500.
    config
        SBW vehicle and controller (arm fields replaced: :class:`envs.ego.SbwEgo`).
    speed_kph
        Set speed of the cruise controller [km/h], 10 … 200.
    lane_index
        Lane the ego starts in (0 = rightmost); ``None``: the middle (right
        of middle for an even count).
    start_m
        Arc length of the ego's start along its lane of the route [m].
    decision_hz
        Driver decisions per second; must divide 1000.
    traffic_step_s
        SUMO step length [s]: a whole number of decisions, ≤ 1 s.
    max_torque_nm
        Torque of action +1 [N·m].
    duration_s
        Time limit [s].
    cruise
        IDM parameters of the cruise controller.
    render_mode
        ``None`` or ``"rgb_array"``.
    default_surface
        With ``surfaces=None``: the surface of route edges whose lanes carry
        no ``friction`` (SUMO would give 1.0); :attr:`friction_source` says
        where the friction came from.
    controller, actuator
        Replace ``config.controller`` and ``config.actuator``.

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
        if lane_index is not None:
            positive_int("lane_index", lane_index, 0, 100)
        self.lane_index = lane_index
        if junction_mu not in JUNCTION_MU:
            raise ParameterError(
                "junction_mu", f"must be one of {list(JUNCTION_MU)}, got {junction_mu!r}"
            )
        self.junction_mu = junction_mu
        self._steps_per_tick = _steps_per_tick(traffic_step_s, self.dt_s)
        self.traffic_step_s = self._steps_per_tick * self.dt_s
        self.cruise = cruise if cruise is not None else CruiseParams()
        if render_mode not in (None, "rgb_array"):
            raise ParameterError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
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
        self._tmp = Path(tempfile.mkdtemp(prefix="sbw-sumo-"))
        weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self.traffic_file = self._write_traffic()
        validate_network(self.net_file, [self.route_file, self.traffic_file])
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space()
        self._sumo = SumoSimulation(
            self.net_file, (self.route_file, self.traffic_file), self.traffic_step_s, self._front_m
        )
        self._friction = LaneFrictionCache(self._sumo)  # lane friction read from SUMO this step
        self._paths: list[LanePath] = []
        self._pieces = np.zeros(self.ego.samples_per_step, dtype=np.int64)
        self._place = np.zeros(N_PLACE)  # where the car is (envs.sumo_net.place_car)
        self._lanes_drawn: list[tuple[np.ndarray, float, np.ndarray]] = []
        self._needs_reset = True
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
        return tuple(self._paths)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: SUMO (re)started, seeded from ``seed``; the ego at ``start_m``."""
        super().reset(seed=seed)
        opts, speed, theta0 = parse_reset_options(options, RESET_OPTIONS, self.speed_kph)
        lane_opt = opts.get("lane_index", self.lane_index)
        if lane_opt is not None:
            positive_int("options.lane_index", lane_opt, 0, 100)
        self._needs_reset = True
        if not self.traffic_file.exists():  # the temp folder was cleaned up under us
            self._tmp.mkdir(parents=True, exist_ok=True)
            self.traffic_file = self._write_traffic()
        sim = self._sumo.start(int(self.np_random.integers(0, 2**31 - 1)))
        if not self._paths:
            self._build_paths(sim)
        k = (len(self._paths) - 1) // 2 if lane_opt is None else int(lane_opt)
        path = self._start_path(k)
        _apply_surfaces(sim, self.route_edges, self.surfaces)
        if self.tight_curves is None:
            self.tight_curves = report_tight_curves(
                self.net_file, self._paths, self.speed_kph, self._friction
            )
        speed_kph = speed if speed is not None else self.speed_kph
        self._set_speed_mps = self._speed_mps = speed_kph / 3.6
        x0, y0, psi0 = path.point_at(self.start_m)
        sim.vehicle.add(
            EGO_ID, self.route_id, typeID=EGO_TYPE, depart="now", departLane=str(k),
            departPos=f"{self.start_m + self._front_m:.3f}", departSpeed=f"{self._speed_mps:.4f}",
        )  # fmt: skip
        sim.simulationStep()  # the ego is inserted
        if EGO_ID not in sim.simulation.getDepartedIDList():
            raise SimulationError(
                f"SUMO could not insert the ego at {self.start_m + self._front_m:.1f} m on "
                f"{path.pieces[0]} (occupied by a vehicle of {self.route_file}?)"
            )
        sim.vehicle.setSpeedMode(EGO_ID, 0)  # our dynamics move it: no SUMO speed control
        sim.vehicle.setLaneChangeMode(EGO_ID, 0)  # ... and no SUMO lane changes
        self._move_ego(x0, y0, psi0)
        sim.simulationStep()  # the traffic is inserted around it; the ego holds its place
        self._hints = np.full(len(self._paths), self.start_m)
        self._found = np.zeros((len(self._paths), 3))
        self._friction.clear()
        self._path_set.place(
            x0, y0, psi0, self._axle_m, self._speed_mps, self._hints, self._found, self._place
        )
        self._placed()
        self.ego.reset(
            speed_mps=self._speed_mps, mu=self._front_path.mu_at(self._s_front), x_m=x0, y_m=y0,
            psi_rad=psi0, theta_init_rad=theta0, seed=seed,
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
        return top_view(self._lanes_drawn, self._sumo.vehicle_boxes(), ego, np.array(self._trail))

    def close(self) -> None:
        """End the SUMO simulation and free the process for another env."""
        self._sumo.close()
        self._needs_reset = True
        super().close()

    # ------------------------------------------------------------------ template hooks
    def _kernel_inputs(self) -> tuple[None, None, float]:
        """Cruise speed and SUMO's μ under the front axle per sample, into the kernel input."""
        ego, v0 = self.ego, self._speed_mps
        limit = self._curve_speed()
        acc = idm_acceleration(
            v0, limit, self._traffic.gap_m, self._traffic.leader_speed_mps, self.cruise
        )
        if limit < self._set_speed_mps:  # a curve ahead: brake to its speed as planned
            acc = curve_brake_mps2(acc, v0, limit, self.cruise)
        self._accel_mps2 = acc
        self._friction.clear()  # read from SUMO at most once per lane and step
        front, piece = self._front_path, self._front_piece
        if not front_axle_inputs(
            v0, acc, ego.offsets_s, self._s_front, ego.sample_time_s, front.piece_start_m, piece,
            self._friction(front.mu_lanes[piece]), ego.speed_column, ego.mu_column, self._pieces,
        ):  # the axle reaches another piece in this decision: μ sample by sample
            mu = {i: front.mu_lanes[i] for i in set(self._pieces.tolist())}
            ego.mu_column[:] = [self._friction(mu[i]) for i in self._pieces.tolist()]
        return None, None, 0.0

    def _after_decision(self, diverged: bool) -> StepEnd:
        """The car placed on the route and observed in one compiled call; a traffic step if due."""
        ego = self.ego
        speed_end = self._speed_mps + self._accel_mps2 * self.dt_s  # speed_profile at the end
        self._speed_mps = v = speed_end if speed_end >= 0.0 or speed_end != speed_end else 0.0
        self._obs: np.ndarray | None = np.empty(N_OBS, dtype=np.float32)  # callers keep them
        paths = self._path_set
        done = place_and_observe(
            ego.vehicle_state, ego.last, v, self._axle_m, self._hints, self._found,
            paths.sizes, paths.length_m, paths.geometry, paths.piece_table, self._place,
            OBS_BOUNDS, self._obs,
        )  # fmt: skip
        self._lost = done == POSE_NOT_FINITE
        if self._lost:
            if not diverged:
                raise SimulationError(f"the ego's pose is not finite {ego.pose}")
            self._obs = None
            return StepEnd(diverged=True)
        if done == NO_CURVATURE:  # no curvature ahead: the lookup refuses the NaN arc length
            self._obs = None
        x, y, psi = self._placed()
        self._trail.append((x, y))
        if ego.steps % self._steps_per_tick == 0:
            self._traffic = self._sumo.traffic_step(x, y, psi, self._speed_mps)
            self._friction.clear()  # SUMO may have changed a lane's friction
        return StepEnd(
            diverged=diverged, collided=self._traffic.collided, left_road=self._off_road,
            route_end=self._s_m >= self._lane_path.length_m - self._front_m - ROUTE_END_MARGIN_M,
            time_up=ego.steps * ego.dt_s >= self.duration_s - 1e-9,
        )  # fmt: skip

    def _reward(self, end: StepEnd) -> float:
        if self._lost:
            return 0.0
        failed = end.left_road or end.collided
        return lane_keeping_reward(self._offset_m, self._half_width_m, failed)

    def _step_info(self, end: StepEnd) -> dict[str, Any]:
        info = self._info()
        info["off_road"] = end.left_road
        return info

    def _step_observation(self) -> np.ndarray:
        return self._obs if self._obs is not None else self._observation()

    # ------------------------------------------------------------------ helpers
    def _write_traffic(self) -> Path:
        """The generated route file (:func:`envs.sumo_traffic.write_traffic`)."""
        return write_traffic(
            self._tmp / "sbw_traffic.rou.xml", self.net_file, self.route_edges, self.vehicles,
            self.traffic_step_s, self._length_m,
        )  # fmt: skip

    def _build_paths(self, sim: Any) -> None:
        """Lane paths of the route and the lanes to draw (once: the network is fixed)."""
        counts = [int(sim.edge.getLaneNumber(e)) for e in self.route_edges]
        self._paths = route_lane_paths(
            self.route_edges, counts, LaneApi.from_api(sim), self.junction_mu
        )
        for path in self._paths:
            path.lane_mu = self._friction
        self._path_set = LanePathSet(self._paths)
        self._lanes_drawn = [
            lane_to_draw(
                np.asarray(sim.lane.getShape(lane), dtype=np.float64).reshape(-1, 2),
                float(sim.lane.getWidth(lane)),
            )
            for lane in sim.lane.getIDList()
        ]

    def _start_path(self, k: int) -> LanePath:
        """Lane path ``k``, if the ego's front at ``start_m`` is on its first edge."""
        if k >= len(self._paths):
            raise ParameterError(
                "lane_index",
                f"must be in [0, {len(self._paths) - 1}] (lanes of {self.route_edges[0]})",
            )
        path = self._paths[k]
        first_end = float(path.piece_start_m[1]) if len(path.pieces) > 1 else path.length_m
        if self.start_m + self._front_m > first_end - 1.0:
            raise ParameterError(
                "start_m",
                f"must leave the ego's front on the first route edge ({first_end:.1f} m long), "
                f"got {self.start_m:g}",
            )
        return path

    def _move_ego(self, x_m: float, y_m: float, psi_rad: float) -> None:
        """Place the ego in SUMO at our pose (:meth:`envs.sumo_sim.SumoSimulation.move_ego`)."""
        self._sumo.move_ego(x_m, y_m, psi_rad)

    def _placed(self) -> tuple[float, float, float]:
        """Take the car's place on the route from :attr:`_place` (``PL_*``); its pose."""
        (
            x, y, psi, lane, front, self._s_m, self._offset_m, self._heading_err, self._s_front,
            outside, lane_piece, front_piece, self._half_width_m, _, _, _,
        ) = self._place.tolist()  # fmt: skip
        self._lane, self._lane_piece = int(lane), int(lane_piece)
        self._front_piece = int(front_piece)
        self._lane_path = self._paths[self._lane]
        self._front_path = self._paths[int(front)]
        self._off_road = outside > OFF_ROAD_MARGIN_M
        return x, y, psi

    def _curve_speed(self) -> float:
        """Set speed limited by the curves of the car's lane ahead (:func:`curve_speed_mps`) [m/s].

        Every path sample within the braking distance from the set speed counts (a short
        junction corner is not missed), at :func:`curve_lat_acc_mps2` of each lane's μ.
        """
        if not math.isfinite(self._s_m):
            return self._set_speed_mps
        b, v_set, path = self.cruise.comfort_decel_mps2, self._set_speed_mps, self._lane_path
        ahead, curvature = path.curvature_ahead(
            self._s_m, v_set**2 / (2.0 * b) + CURVE_SETTLE_S * v_set
        )
        pieces = path.piece_at(self._s_m + ahead).tolist()
        mu = {p: self._friction(path.mu_lanes[p]) for p in set(pieces)}
        lat = curve_lat_acc_mps2(np.array([mu[p] for p in pieces]))
        return curve_speed_mps(v_set, ahead, curvature, b, lat, CURVE_SETTLE_S)

    def _observation(self) -> np.ndarray:
        path, v, place, paths = self._lane_path, self._speed_mps, self._place, self._path_set
        if lane_curvatures(
            paths.geometry, paths.sizes, paths.length_m, self._lane, self._s_m, v, place
        ):
            curv = (place[PL_CURV_0], place[PL_CURV_1], place[PL_CURV_2])
        else:  # a NaN arc length, which LanePath.curvature_at refuses
            s = self._s_m
            curv = (path.curvature_at(s), path.curvature_at(s + v), path.curvature_at(s + 2 * v))
        return self.ego.observation(
            speed_mps=v, offset_m=self._offset_m, heading_error_rad=self._heading_err,
            curvatures_1pm=curv,
        )  # fmt: skip

    def _info(self) -> dict[str, Any]:
        front, piece = self._front_path, self._front_piece
        seg = front.route_indices[piece]
        mu = self._friction(front.mu_lanes[piece])
        info = self.ego.info()
        info.update(
            s_m=self._s_m, lateral_offset_m=self._offset_m, segment_id=seg,
            surface=self.route_friction.label(front.mu_lanes[piece], mu), mu=mu,
            lane_id=front.pieces[piece], edge_id=self.route_edges[seg],
            lane_index=self._lane_path.lane_indices[self._lane_piece],
            speed_mps=self._speed_mps, collided=bool(self._traffic.collided),
            traffic_vehicles=self._traffic.vehicles, sumo_time_s=self._traffic.time_s,
        )  # fmt: skip
        return info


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
