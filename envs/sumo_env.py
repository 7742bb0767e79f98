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

import contextlib
import itertools
import math
import os
import shutil
import sys
import tempfile
import warnings
import weakref
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.ego import EgoEnvMixin, SbwEgo, end_reason, lane_keeping_reward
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
    TightCurveWarning,
    existing_file,
    front_axle_inputs,
    lane_curvatures,
    libsumo_module,
    place_and_observe,
    read_route,
    route_lane_paths,
    sumo_binary,
    tight_curves,
    validate_network,
)
from envs.sumo_traffic import EGO_MIN_GAP_M, EGO_TYPE, write_traffic
from sbw_eval.errors import ParameterError, SimulationError
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.validation import in_range, positive_int

RESET_OPTIONS = ("speed_kph", "theta_init_rad", "lane_index")
"""Keys accepted in ``reset(options=...)``."""

EGO_ID = "sbw_ego"
"""SUMO id of the ego vehicle."""

ROUTE_END_MARGIN_M = 5.0
"""Gap to the end of the lane path at which an episode is truncated [m]."""

LEADER_LOOKAHEAD_S = 5.0
"""Leader search distance of the cruise controller, in seconds of travel [s] (≥ 100 m)."""

OFF_ROAD_MARGIN_M = 1.0
"""Distance outside every lane at which the car has left the road [m]."""

_SUMO_OPTIONS = (
    "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    "--collision.action", "warn", "--collision.mingap-factor", "0",
    "--collision.check-junctions", "true", "--time-to-teleport", "-1",
)  # fmt: skip
"""SUMO options of every run (collisions are reported, nothing is teleported)."""


# --------------------------------------------------------------------------- one per process
class _Slot:
    """libsumo's one simulation of this process: which env runs it."""

    owner: weakref.ref[SbwSumoEnv] | None = None
    token: object | None = None


_SLOT = _Slot()


def _running_env() -> SbwSumoEnv | None:
    return _SLOT.owner() if _SLOT.owner is not None else None


def _close_orphan(token: object) -> None:
    """Finalizer of a collected env: end its simulation if it still owns libsumo."""
    if _SLOT.token is token:
        _SLOT.owner = _SLOT.token = None
        _libsumo_close()


def _libsumo() -> Any:
    """The libsumo module (imported quietly: :func:`envs.sumo_net.libsumo_module`)."""
    return libsumo_module()


def _traci() -> Any:
    """The TraCI client of the ``eclipse-sumo`` wheel."""
    import traci

    return traci


def _sumo_errors() -> tuple[type[BaseException], ...]:
    """What libsumo and TraCI raise for a failed command."""
    libsumo, traci = _libsumo(), _traci()
    return (
        libsumo.TraCIException, libsumo.FatalTraCIError,
        traci.exceptions.TraCIException, traci.exceptions.FatalTraCIError,
    )  # fmt: skip


_LABELS = itertools.count()
"""Counter of TraCI connection labels of this process."""


def _close_traci(label: str) -> None:
    """End a TraCI connection (and its ``sumo`` process) by label; quiet if gone."""
    try:
        _traci().getConnection(label).close()
    except Exception:  # closing a dead connection must not raise
        pass


def _libsumo_close() -> None:
    libsumo = _libsumo()

    try:
        if libsumo.simulation.isLoaded():
            libsumo.close()
    except Exception:  # closing a dead simulation must not raise
        pass


def _finite(what: str, *values: float) -> None:
    """Raise before a non-finite value reaches SUMO (which accepts NaN silently)."""
    if not all(math.isfinite(v) for v in values):
        raise SimulationError(f"{what} is not finite ({values}); not sent to SUMO")


class SbwSumoEnv(EgoEnvMixin, gym.Env[np.ndarray, np.ndarray]):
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
        ``None`` or ``"network"`` keeps the friction written in the network;
        one surface name sets every lane of the route to it; a sequence with
        one entry per route edge — a surface name, a μ, or ``(name, μ)`` (a
        measured μ on a named surface) — sets each edge's lanes
        (``lane.setFriction`` at every reset), ``"network"`` in it keeping
        that edge's own friction.  ``info["surface"]`` is the name (``"μ=0.42"``
        for a bare μ); the network's own friction is labelled by its μ
        (``"net μ=0.30"``), except on the shipped network, whose lanes carry
        catalogue surfaces.
    junction_mu
        ``"entering"`` or ``"sumo"``: friction of junction-internal lanes
        (module docstring).
    vehicles
        SUMO traffic vehicles generated around the ego, 0 … 500.
    config
        SBW vehicle and controller; its arm fields are replaced as
        :class:`envs.ego.SbwEgo` does (the agent supplies the driver torque).
    speed_kph
        Set speed of the cruise controller [km/h], 10 … 200.
    lane_index
        Lane the ego starts in (0 = rightmost); ``None`` takes the middle
        (right of middle for an even count).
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
        no ``friction`` in the network (SUMO would give them 1.0);
        :attr:`friction_source` says where the friction came from.
    controller, actuator
        Replace ``config.controller`` and ``config.actuator``
        (:class:`envs.ego.SbwEgo`).

    Raises
    ------
    ConfigFileError
        A network or route file is missing or SUMO cannot load it (checked
        in a subprocess), or the route is not in the route file.
    SimulationError
        Another ``SbwSumoEnv`` of this process is running a simulation.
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
        tick = in_range("traffic_step_s", traffic_step_s, 0.0, 1.0, low_open=True)
        self._steps_per_tick = max(1, round(tick / self.dt_s))
        if abs(self._steps_per_tick * self.dt_s - tick) > 1e-9:
            raise ParameterError(
                "traffic_step_s", f"must be a whole number of decisions of {self.dt_s:g} s"
            )
        self.traffic_step_s = self._steps_per_tick * self.dt_s
        self.cruise = cruise if cruise is not None else CruiseParams()
        if render_mode not in (None, "rgb_array"):
            raise ParameterError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        # ---- files: the network, the ego's route, the generated traffic
        if net_file is None:
            self.net_file = DEFAULT_NET_FILE
            self.route_file = existing_file(
                route_file if route_file is not None else DEFAULT_ROUTE_FILE, "SUMO route file"
            )
        else:
            self.net_file = existing_file(net_file, "SUMO network file")
            if route_file is None:
                raise ParameterError("route_file", "is needed with a net_file of your own")
            self.route_file = existing_file(route_file, "SUMO route file")
        validate_network(self.net_file, [self.route_file])
        self.route_id, self.route_edges = read_route(self.route_file, route_id)
        self.route_friction = RouteFriction(
            self.net_file, self.route_edges, surfaces, default_surface,
            shipped=self.net_file == DEFAULT_NET_FILE,
        )  # fmt: skip
        self.surfaces = self.route_friction.surfaces
        """μ per route edge set at every reset; ``None`` (or ``None`` entries): the network's."""
        self.friction_source = self.route_friction.source
        """Where the friction comes from: ``surfaces``, the ``network``, or its default surface."""
        self._axle_m = self.ego.cg_to_front_m
        """Centre of gravity to front axle [m]."""
        self._front_m = self._axle_m + FRONT_OVERHANG_M
        """Centre of gravity to front bumper [m]."""
        self._length_m = self._front_m + self.config.vehicle.cg_to_rear_m + REAR_OVERHANG_M
        self._tmp = Path(tempfile.mkdtemp(prefix="sbw-sumo-"))
        weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self.traffic_file = self._write_traffic()
        validate_network(self.net_file, [self.route_file, self.traffic_file])
        # ---- spaces and state
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space()
        self._paths: list[LanePath] = []
        self._friction: dict[str, float] = {}  # lane friction read from SUMO this step
        self._pieces = np.zeros(self.ego.samples_per_step, dtype=np.int64)
        self._place = np.zeros(N_PLACE)  # where the car is (envs.sumo_net.place_car)
        self._lanes_drawn: list[tuple[np.ndarray, float, np.ndarray]] = []
        self._running = False
        self._api: Any = None
        self.backend: str | None = None
        """``"libsumo"`` or ``"traci"`` while a simulation runs, else ``None``."""
        self.connection_label: str | None = None
        """TraCI connection label of this env (``None`` on libsumo)."""
        self._token = object()
        weakref.finalize(self, _close_orphan, self._token)
        self._needs_reset = True
        self._trail: list[tuple[float, float]] = []
        self.tight_curves: list[tuple[str, float, float]] | None = None
        """``(lane, radius [m], allowed speed [m/s])`` of the route's curves too tight for
        ``speed_kph`` (after the first reset; each reported by a :class:`TightCurveWarning`)."""

    # ------------------------------------------------------------------ set-up
    def _write_traffic(self) -> Path:
        """The generated route file (:func:`envs.sumo_traffic.write_traffic`)."""
        return write_traffic(
            self._tmp / "sbw_traffic.rou.xml", self.net_file, self.route_edges, self.vehicles,
            self.traffic_step_s, self._length_m,
        )  # fmt: skip

    def _sumo_args(self, seed: int) -> list[str]:
        return [
            sumo_binary("sumo"), "--net-file", str(self.net_file), "--route-files",
            f"{self.route_file},{self.traffic_file}", "--step-length",
            f"{self.traffic_step_s:.6g}", "--seed", str(seed), "--begin", "0", *_SUMO_OPTIONS,
        ]  # fmt: skip

    def _start_sumo(self, seed: int) -> None:
        """Start (or reload) this env's simulation: libsumo if free, else its own TraCI."""
        args = self._sumo_args(seed)
        if not self.traffic_file.exists():  # the temp folder was cleaned up under us
            self._tmp.mkdir(parents=True, exist_ok=True)
            self.traffic_file = self._write_traffic()
        try:
            if self._running:
                self._api.load(args[1:])  # this env's own simulation: reload it
                return
            libsumo = _libsumo()
            if _running_env() is None and not libsumo.simulation.isLoaded():
                libsumo.start(args)
                self._api, self.backend, self.connection_label = libsumo, "libsumo", None
                _SLOT.owner, _SLOT.token = weakref.ref(self), self._token
            else:  # libsumo is taken in this process: a sumo process of our own
                traci = _traci()
                label = f"sbw-{os.getpid()}-{next(_LABELS)}"
                with contextlib.redirect_stdout(sys.stderr):  # "Retrying in 1 seconds"
                    traci.start(args, label=label, doSwitch=False)
                self._api, self.backend, self.connection_label = (
                    traci.getConnection(label), "traci", label,
                )  # fmt: skip
                weakref.finalize(self, _close_traci, label)
        except _sumo_errors() as err:
            self._running = False
            if _SLOT.token is self._token:
                _SLOT.owner = _SLOT.token = None
            raise SimulationError(f"SUMO could not start on {self.net_file}: {err}") from None
        self._running = True

    def _sim(self) -> Any:
        """The SUMO API of this env's simulation (libsumo or its TraCI connection)."""
        return self._api if self._api is not None else _libsumo()

    def _build_paths(self) -> None:
        """Lane paths of the route and the lanes to draw (once: the network is fixed)."""
        libsumo = self._sim()

        counts = [int(libsumo.edge.getLaneNumber(e)) for e in self.route_edges]
        self._paths = route_lane_paths(
            self.route_edges, counts, LaneApi.from_api(libsumo), self.junction_mu
        )

        self._path_set = LanePathSet(self._paths)
        self._lanes_drawn = []
        for lane in libsumo.lane.getIDList():
            pts = np.asarray(libsumo.lane.getShape(lane), dtype=np.float64).reshape(-1, 2)
            self._lanes_drawn.append(lane_to_draw(pts, float(libsumo.lane.getWidth(lane))))

    def _report_tight_curves(self) -> None:
        """Warn once (at the first load), one line per lane, of curves too tight for the speed."""
        self.tight_curves = tight_curves(self._paths, self.speed_kph / 3.6, self._lane_friction)
        for lane, radius, allowed in self.tight_curves:
            warnings.warn(
                f"{self.net_file.name}: lane {lane}: radius {radius:.1f} m allows "
                f"{3.6 * allowed:.0f} km/h (set speed {self.speed_kph:g} km/h); "
                "the ego slows there",
                TightCurveWarning,
                stacklevel=3,
            )

    def _apply_surfaces(self) -> None:
        libsumo = self._sim()

        if self.surfaces is None:
            return
        for edge, mu in zip(self.route_edges, self.surfaces, strict=True):
            if mu is None:  # keeps the network's own friction
                continue
            for j in range(int(libsumo.edge.getLaneNumber(edge))):
                libsumo.lane.setFriction(f"{edge}_{j}", mu)

    @property
    def lane_paths(self) -> tuple[LanePath, ...]:
        """The route's lanes, one path per lane of its first edge (after the first reset)."""
        return tuple(self._paths)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: SUMO (re)started, seeded from ``seed``; the ego at ``start_m``."""
        libsumo = self._sim()

        super().reset(seed=seed)
        opts, speed, theta0 = parse_reset_options(options, RESET_OPTIONS, self.speed_kph)
        speed_kph = float(speed if speed is not None else self.speed_kph)
        lane_opt = opts.get("lane_index", self.lane_index)
        if lane_opt is not None:
            positive_int("options.lane_index", lane_opt, 0, 100)
        self._needs_reset = True
        self._start_sumo(int(self.np_random.integers(0, 2**31 - 1)))
        libsumo = self._sim()  # the simulation this env now runs (libsumo or TraCI)
        if not self._paths:
            self._build_paths()
        lanes = len(self._paths)
        k = (lanes - 1) // 2 if lane_opt is None else int(lane_opt)
        if k >= lanes:
            raise ParameterError(
                "lane_index", f"must be in [0, {lanes - 1}] (lanes of {self.route_edges[0]})"
            )
        path = self._paths[k]
        first_end = float(path.piece_start_m[1]) if len(path.pieces) > 1 else path.length_m
        if self.start_m + self._front_m > first_end - 1.0:
            raise ParameterError(
                "start_m",
                f"must leave the ego's front on the first route edge ({first_end:.1f} m long), "
                f"got {self.start_m:g}",
            )
        self._apply_surfaces()
        if self.tight_curves is None:
            self._report_tight_curves()
        self._set_speed_mps = speed_kph / 3.6
        self._speed_mps = self._set_speed_mps
        x0, y0, psi0 = path.point_at(self.start_m)
        libsumo.vehicle.add(
            EGO_ID, self.route_id, typeID=EGO_TYPE, depart="now", departLane=str(k),
            departPos=f"{self.start_m + self._front_m:.3f}", departSpeed=f"{self._speed_mps:.4f}",
        )  # fmt: skip
        libsumo.simulationStep()  # the ego is inserted
        if EGO_ID not in libsumo.simulation.getDepartedIDList():
            raise SimulationError(
                f"SUMO could not insert the ego at {self.start_m + self._front_m:.1f} m on "
                f"{path.pieces[0]} (occupied by a vehicle of {self.route_file}?)"
            )
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)  # our dynamics move it: no SUMO speed control
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)  # ... and no SUMO lane changes
        self._move_ego(x0, y0, psi0)
        libsumo.simulationStep()  # the traffic is inserted around it; the ego holds its place
        self._hints = np.full(len(self._paths), self.start_m)
        self._found = np.zeros((len(self._paths), 3))
        self._friction.clear()
        self._locate(x0, y0, psi0)
        self.ego.reset(
            speed_mps=self._speed_mps, mu=self._mu_now(), x_m=x0, y_m=y0, psi_rad=psi0,
            theta_init_rad=theta0, seed=seed,
        )  # fmt: skip
        self._read_traffic()
        self._trail = [(x0, y0)]
        self._needs_reset = False
        return self._observation(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one driver decision (``samples_per_step`` samples at 1 kHz)."""
        if self._needs_reset:
            raise ParameterError("reset", "call reset() before step() (and after an episode ended)")
        ego = self.ego
        torque = ego.torque_from_action(action)
        v0 = self._speed_mps
        limit = self._curve_speed()
        acc = idm_acceleration(v0, limit, self._gap_m, self._leader_speed_mps, self.cruise)
        if limit < self._set_speed_mps:  # a curve ahead: brake to its speed as planned
            acc = curve_brake_mps2(acc, v0, limit, self.cruise)
        self._friction.clear()  # read from SUMO at most once per lane and step
        front = self._front_path
        piece = self._front_piece
        if not front_axle_inputs(
            v0, acc, ego.offsets_s, self._s_front, ego.sample_time_s, front.piece_start_m, piece,
            self._lane_friction(front.mu_lanes[piece]), ego.speed_column, ego.mu_column,
            self._pieces,
        ):  # fmt: skip
            self._mu_along(front)  # the axle reaches another piece in this decision
        is_diverged = ego.advance(torque, None, None)
        speed_end = v0 + acc * self.dt_s  # speed_profile at the decision's end
        self._speed_mps = v = speed_end if speed_end >= 0.0 or speed_end != speed_end else 0.0
        obs = np.empty(N_OBS, dtype=np.float32)  # a new array per step: callers keep them
        paths = self._path_set
        done = place_and_observe(
            ego.vehicle_state, ego.last, v, self._axle_m, self._hints, self._found,
            paths.sizes, paths.length_m, paths.geometry, paths.piece_table, self._place,
            OBS_BOUNDS, obs,
        )  # fmt: skip
        if done == POSE_NOT_FINITE:
            x, y, psi = ego.pose
            if not is_diverged:
                raise SimulationError(f"the ego's pose is not finite ({x}, {y}, {psi})")
            self._needs_reset = True
            info = self._info()
            info["off_road"] = False
            info["end_reason"] = "diverged"
            return self._observation(), 0.0, True, False, info
        x, y, psi = self._placed()
        self._trail.append((x, y))
        if ego.steps % self._steps_per_tick == 0:
            self._traffic_step(x, y, psi)
        off_road = self._off_road
        collided = self._collided
        route_end = self._s_m >= self._lane_path.length_m - self._front_m - ROUTE_END_MARGIN_M
        time_up = ego.steps * ego.dt_s >= self.duration_s - 1e-9
        if is_diverged or collided or off_road or route_end or time_up:
            reason = end_reason(
                diverged=is_diverged, collided=collided, left_road=off_road,
                route_end=route_end, time_up=time_up,
            )  # fmt: skip
            terminated = reason in ("diverged", "collided", "left_road")
            truncated = not terminated
            self._needs_reset = True
        else:
            reason, terminated, truncated = None, False, False
        reward = lane_keeping_reward(self._offset_m, self._half_width_m, off_road or collided)
        info = self._info()
        info["off_road"] = off_road
        info["end_reason"] = reason
        if done == NO_CURVATURE:  # no curvature ahead: the lookup refuses the NaN arc length
            obs = self._observation()
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """Top view around the ego: lanes, SUMO vehicles, the ego and its track (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            return None
        if not self._trail:
            raise ParameterError("reset", "call reset() before render()")
        libsumo = self._sim()

        boxes = []
        if self._running:
            for vid in libsumo.vehicle.getIDList():
                if vid == EGO_ID:
                    continue
                bx, by = libsumo.vehicle.getPosition(vid)
                heading = math.radians(90.0 - libsumo.vehicle.getAngle(vid))
                boxes.append(
                    (bx, by, heading, libsumo.vehicle.getLength(vid), libsumo.vehicle.getWidth(vid))
                )
        ego = ego_box(self.ego.pose, self.ego.cg_to_front_m, self.config.vehicle.cg_to_rear_m)
        return top_view(self._lanes_drawn, boxes, ego, np.array(self._trail))

    def close(self) -> None:
        """End the SUMO simulation and free the process for another env."""
        if self._running:
            self._running = False
            if self.backend == "traci" and self.connection_label is not None:
                _close_traci(self.connection_label)
            elif _SLOT.token is self._token:
                _SLOT.owner = _SLOT.token = None
                _libsumo_close()
            self._api = self.backend = self.connection_label = None
        self._needs_reset = True
        super().close()

    # ------------------------------------------------------------------ helpers
    def _move_ego(self, x_m: float, y_m: float, psi_rad: float) -> None:
        """Place the ego in SUMO at our pose (front bumper, SUMO angle)."""
        libsumo = self._sim()

        bx = x_m + self._front_m * math.cos(psi_rad)
        by = y_m + self._front_m * math.sin(psi_rad)
        angle = (90.0 - math.degrees(psi_rad)) % 360.0
        _finite("the ego's SUMO position", bx, by, angle)
        try:
            libsumo.vehicle.moveToXY(EGO_ID, "", -1, bx, by, angle=angle, keepRoute=1)
        except _sumo_errors() as err:
            raise SimulationError(
                f"SUMO cannot place the ego at ({bx:.2f}, {by:.2f}): {err}"
            ) from None

    def _traffic_step(self, x_m: float, y_m: float, psi_rad: float) -> None:
        """One SUMO step with the ego at our pose, then what the ego needs from it."""
        libsumo = self._sim()

        self._move_ego(x_m, y_m, psi_rad)
        libsumo.simulationStep()
        self._friction.clear()  # SUMO may have changed a lane's friction
        self._read_traffic()

    def _read_traffic(self) -> None:
        """Collision flag, leader gap and speed, vehicle count after a SUMO step."""
        libsumo = self._sim()

        self._collided = EGO_ID in libsumo.simulation.getCollidingVehiclesIDList()
        _finite("the leader search distance", self._speed_mps)
        lookahead = max(100.0, LEADER_LOOKAHEAD_S * self._speed_mps)
        leader = libsumo.vehicle.getLeader(EGO_ID, lookahead)
        if leader and leader[0] and leader[1] >= -EGO_MIN_GAP_M:
            self._gap_m: float | None = float(leader[1]) + EGO_MIN_GAP_M
            self._leader_speed_mps: float | None = float(libsumo.vehicle.getSpeed(leader[0]))
        else:
            self._gap_m = self._leader_speed_mps = None
        self._traffic_count = int(libsumo.vehicle.getIDCount()) - 1
        self._sumo_time_s = float(libsumo.simulation.getTime())

    def _locate(self, x_m: float, y_m: float, psi_rad: float) -> None:
        """Lane, arc length, offset and heading error of the car; its front axle's place.

        The centre of gravity is projected onto every lane path of the route;
        the car is in the lane whose centre is nearest.  The front axle, a
        distance ``a`` ahead, sits at ``s + a cos e_ψ`` with offset
        ``e_y + a sin e_ψ`` on each path (curvature over ``a`` neglected) and is
        on the lane whose centre is nearest to it (:meth:`LanePathSet.place`).
        """
        self._path_set.place(
            x_m, y_m, psi_rad, self._axle_m, self._speed_mps, self._hints,
            self._found, self._place,
        )  # fmt: skip
        self._placed()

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

        Every path sample within the braking distance from the set speed is
        looked at, so a short junction corner is not missed; the lateral
        acceleration allowed is :func:`curve_lat_acc_mps2` of each lane's friction.
        """
        if not math.isfinite(self._s_m):
            return self._set_speed_mps
        b = self.cruise.comfort_decel_mps2
        path = self._lane_path
        horizon = self._set_speed_mps**2 / (2.0 * b) + CURVE_SETTLE_S * self._set_speed_mps
        ahead, curvature = path.curvature_ahead(self._s_m, horizon)
        pieces = path.piece_at(self._s_m + ahead)
        mu = {int(p): self._lane_friction(path.mu_lanes[p]) for p in set(pieces.tolist())}
        lat = curve_lat_acc_mps2(np.array([mu[p] for p in pieces.tolist()]))
        return curve_speed_mps(self._set_speed_mps, ahead, curvature, b, lat, CURVE_SETTLE_S)

    def _lane_friction(self, lane_id: str) -> float:
        """Friction of a lane as SUMO has it now (read once per step)."""
        mu = self._friction.get(lane_id)
        if mu is None:
            mu = self._friction[lane_id] = float(self._sim().lane.getFriction(lane_id))
        return mu

    def _mu_along(self, path: LanePath) -> None:
        """Friction read from SUMO under the front axle at each sample, into the kernel input.

        :attr:`_pieces` holds the piece of ``path`` under the axle at each
        sample (:func:`envs.sumo_net.front_axle_inputs`).
        """
        pieces = self._pieces.tolist()
        values = {i: self._lane_friction(path.mu_lanes[i]) for i in set(pieces)}
        self.ego.mu_column[:] = [values[i] for i in pieces]

    def _mu_now(self) -> float:
        return self._lane_friction(self._front_path.mu_lanes[self._front_piece])

    def _observation(self) -> np.ndarray:
        path = self._lane_path
        v = self._speed_mps
        place = self._place
        paths = self._path_set
        if lane_curvatures(
            paths.geometry, paths.sizes, paths.length_m, self._lane, self._s_m, v, place
        ):
            curv = (place[PL_CURV_0], place[PL_CURV_1], place[PL_CURV_2])
        else:  # a NaN arc length, which LanePath.curvature_at refuses
            curv = (
                path.curvature_at(self._s_m),
                path.curvature_at(self._s_m + v),
                path.curvature_at(self._s_m + 2 * v),
            )
        return self.ego.observation(
            speed_mps=v, offset_m=self._offset_m, heading_error_rad=self._heading_err,
            curvatures_1pm=curv,
        )  # fmt: skip

    def _info(self) -> dict[str, Any]:
        front = self._front_path
        piece = self._front_piece
        seg = front.route_indices[piece]
        mu = self._lane_friction(front.mu_lanes[piece])  # _mu_now
        surface = self.route_friction.label(front.mu_lanes[piece], mu)
        info = self.ego.info()
        info["s_m"] = self._s_m
        info["lateral_offset_m"] = self._offset_m
        info["segment_id"] = seg
        info["surface"] = surface
        info["mu"] = mu
        info["lane_id"] = front.pieces[piece]
        info["edge_id"] = self.route_edges[seg]
        info["lane_index"] = self._lane_path.lane_indices[self._lane_piece]
        info["speed_mps"] = self._speed_mps
        info["collided"] = bool(self._collided)
        info["traffic_vehicles"] = self._traffic_count
        info["sumo_time_s"] = self._sumo_time_s
        return info
