"""One SUMO simulation of ``sbw/Sumo-v0``: libsumo or a TraCI process, the ego in it.

libsumo runs **one simulation per process**.  The first
:class:`SumoSimulation` that starts in a process takes libsumo (in-process,
the fast path); any further one started while it runs drives its own
``sumo`` process through TraCI, with a connection label of its own.
:meth:`SumoSimulation.close` ends a simulation (and frees libsumo for the
next); a collected simulation that still holds libsumo frees it too.

What :class:`envs.sumo_env.SbwSumoEnv` asks of SUMO goes through here: the
ego placed at the pose of our dynamics (:meth:`SumoSimulation.move_ego`),
one traffic step and what the ego reads after it
(:meth:`SumoSimulation.traffic_step`), the lanes' friction
(:class:`LaneFrictionCache`) and the other vehicles to draw.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import sys
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from envs.sumo_net import libsumo_module, sumo_binary
from envs.sumo_traffic import EGO_MIN_GAP_M, EGO_TYPE
from sbw_eval.errors import SimulationError

EGO_ID = "sbw_ego"
"""SUMO id of the ego vehicle."""

LEADER_LOOKAHEAD_S = 5.0
"""Leader search distance of the cruise controller, in seconds of travel [s] (≥ 100 m)."""

SUMO_OPTIONS = (
    "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    "--collision.action", "warn", "--collision.mingap-factor", "0",
    "--collision.check-junctions", "true", "--time-to-teleport", "-1",
)  # fmt: skip
"""SUMO options of every run (collisions are reported, nothing is teleported)."""


class _Slot:
    """libsumo's one simulation of this process: which simulation runs it."""

    owner: weakref.ref[SumoSimulation] | None = None
    token: object | None = None


_SLOT = _Slot()


def _running() -> SumoSimulation | None:
    return _SLOT.owner() if _SLOT.owner is not None else None


def _close_orphan(token: object) -> None:
    """Finalizer of a collected simulation: end it if it still owns libsumo."""
    if _SLOT.token is token:
        _SLOT.owner = _SLOT.token = None
        libsumo_close()


def libsumo() -> Any:
    """The libsumo module (imported quietly: :func:`envs.sumo_net.libsumo_module`)."""
    return libsumo_module()


def traci() -> Any:
    """The TraCI client of the ``eclipse-sumo`` wheel."""
    import traci as client

    return client


def sumo_errors() -> tuple[type[BaseException], ...]:
    """What libsumo and TraCI raise for a failed command."""
    lib, client = libsumo(), traci()
    return (
        lib.TraCIException, lib.FatalTraCIError,
        client.exceptions.TraCIException, client.exceptions.FatalTraCIError,
    )  # fmt: skip


_LABELS = itertools.count()
"""Counter of TraCI connection labels of this process."""


def close_traci(label: str) -> None:
    """End a TraCI connection (and its ``sumo`` process) by label; quiet if gone."""
    try:
        traci().getConnection(label).close()
    except Exception:  # closing a dead connection must not raise
        pass


def libsumo_close() -> None:
    """End libsumo's simulation of this process; quiet if none runs."""
    lib = libsumo()
    try:
        if lib.simulation.isLoaded():
            lib.close()
    except Exception:  # closing a dead simulation must not raise
        pass


def finite(what: str, *values: float) -> None:
    """Raise before a non-finite value reaches SUMO (which accepts NaN silently).

    Raises
    ------
    SimulationError
        Naming ``what``.
    """
    if not all(math.isfinite(v) for v in values):
        raise SimulationError(f"{what} is not finite ({values}); not sent to SUMO")


@dataclass(slots=True)
class TrafficView:
    """What the ego reads from SUMO after a traffic step."""

    collided: bool = False
    gap_m: float | None = None
    """Bumper gap to the leader in the ego's lane [m] (``None``: no leader in range)."""
    leader_speed_mps: float | None = None
    vehicles: int = 0
    """SUMO vehicles besides the ego."""
    time_s: float = 0.0
    """SUMO's clock [s]."""


class SumoSimulation:
    """libsumo's simulation of this process if free, else a ``sumo`` process over TraCI.

    Parameters
    ----------
    net_file
        The network (validated).
    route_files
        The route files loaded with it.
    step_s
        SUMO step length [s].
    front_m
        Centre of gravity to front bumper of the ego [m] (SUMO places vehicles
        by their front bumper).
    """

    def __init__(
        self, net_file: Path, route_files: Sequence[Path], step_s: float, front_m: float
    ) -> None:
        self.net_file = net_file
        self.route_files = tuple(route_files)
        self.step_s = step_s
        self.front_m = front_m
        self.running = False
        self.api: Any = None
        self.backend: str | None = None
        """``"libsumo"`` or ``"traci"`` while running, else ``None``."""
        self.connection_label: str | None = None
        """TraCI connection label (``None`` on libsumo)."""
        self._token = object()
        weakref.finalize(self, _close_orphan, self._token)

    def args(self, seed: int) -> list[str]:
        """The ``sumo`` command line of a run seeded with ``seed``."""
        return [
            sumo_binary("sumo"), "--net-file", str(self.net_file), "--route-files",
            ",".join(str(f) for f in self.route_files), "--step-length", f"{self.step_s:.6g}",
            "--seed", str(seed), "--begin", "0", *SUMO_OPTIONS,
        ]  # fmt: skip

    def start(self, seed: int) -> Any:
        """Start (or reload) the simulation; the SUMO API it runs on.

        Raises
        ------
        SimulationError
            SUMO could not start.
        """
        args = self.args(seed)
        try:
            if self.running:
                self.api.load(args[1:])  # this simulation: reload it
                return self.api
            lib = libsumo()
            if _running() is None and not lib.simulation.isLoaded():
                lib.start(args)
                self.api, self.backend, self.connection_label = lib, "libsumo", None
                _SLOT.owner, _SLOT.token = weakref.ref(self), self._token
            else:  # libsumo is taken in this process: a sumo process of our own
                client = traci()
                label = f"sbw-{os.getpid()}-{next(_LABELS)}"
                with contextlib.redirect_stdout(sys.stderr):  # "Retrying in 1 seconds"
                    client.start(args, label=label, doSwitch=False)
                self.api, self.backend, self.connection_label = (
                    client.getConnection(label), "traci", label,
                )  # fmt: skip
                weakref.finalize(self, close_traci, label)
        except sumo_errors() as err:
            self.running = False
            if _SLOT.token is self._token:
                _SLOT.owner = _SLOT.token = None
            raise SimulationError(f"SUMO could not start on {self.net_file}: {err}") from None
        self.running = True
        return self.api

    @property
    def sim(self) -> Any:
        """The SUMO API (libsumo or the TraCI connection; libsumo before the first start)."""
        return self.api if self.api is not None else libsumo()

    def close(self) -> None:
        """End the simulation and free the process for another."""
        if self.running:
            self.running = False
            if self.backend == "traci" and self.connection_label is not None:
                close_traci(self.connection_label)
            elif _SLOT.token is self._token:
                _SLOT.owner = _SLOT.token = None
                libsumo_close()
            self.api = self.backend = self.connection_label = None

    def move_ego(self, x_m: float, y_m: float, psi_rad: float) -> None:
        """Place the ego in SUMO at our pose (front bumper, SUMO angle ``90° − ψ``).

        Raises
        ------
        SimulationError
            The pose is not finite, or SUMO refuses it.
        """
        bx = x_m + self.front_m * math.cos(psi_rad)
        by = y_m + self.front_m * math.sin(psi_rad)
        angle = (90.0 - math.degrees(psi_rad)) % 360.0
        finite("the ego's SUMO position", bx, by, angle)
        try:
            self.sim.vehicle.moveToXY(EGO_ID, "", -1, bx, by, angle=angle, keepRoute=1)
        except sumo_errors() as err:
            raise SimulationError(
                f"SUMO cannot place the ego at ({bx:.2f}, {by:.2f}): {err}"
            ) from None

    def insert_ego(
        self, route_id: str, lane: int, depart_m: float, speed_mps: float,
        pose: tuple[float, float, float], where: str,
    ) -> None:  # fmt: skip
        """Insert the ego on its route, SUMO's control of it off, at our pose; traffic around it.

        Two SUMO steps: the ego is inserted at ``depart_m`` (front bumper) in
        lane ``lane`` of the route's first edge; then the traffic is, one step
        later, around the ego held at ``pose`` ``(x, y, ψ)``.

        Raises
        ------
        SimulationError
            SUMO could not insert the ego (``where`` names the place).
        """
        sim = self.sim
        sim.vehicle.add(
            EGO_ID, route_id, typeID=EGO_TYPE, depart="now", departLane=str(lane),
            departPos=f"{depart_m:.3f}", departSpeed=f"{speed_mps:.4f}",
        )  # fmt: skip
        sim.simulationStep()  # the ego is inserted
        if EGO_ID not in sim.simulation.getDepartedIDList():
            raise SimulationError(f"SUMO could not insert the ego at {depart_m:.1f} m on {where}")
        sim.vehicle.setSpeedMode(EGO_ID, 0)  # our dynamics move it: no SUMO speed control
        sim.vehicle.setLaneChangeMode(EGO_ID, 0)  # ... and no SUMO lane changes
        self.move_ego(*pose)
        sim.simulationStep()  # the traffic is inserted around it; the ego holds its place

    def read(self, speed_mps: float) -> TrafficView:
        """Collision flag, leader gap and speed, vehicle count and clock, now."""
        sim = self.sim
        view = TrafficView(collided=EGO_ID in sim.simulation.getCollidingVehiclesIDList())
        finite("the leader search distance", speed_mps)
        lookahead = max(100.0, LEADER_LOOKAHEAD_S * speed_mps)
        leader = sim.vehicle.getLeader(EGO_ID, lookahead)
        if leader and leader[0] and leader[1] >= -EGO_MIN_GAP_M:
            view.gap_m = float(leader[1]) + EGO_MIN_GAP_M
            view.leader_speed_mps = float(sim.vehicle.getSpeed(leader[0]))
        view.vehicles = int(sim.vehicle.getIDCount()) - 1
        view.time_s = float(sim.simulation.getTime())
        return view

    def traffic_step(self, x_m: float, y_m: float, psi_rad: float, speed_mps: float) -> TrafficView:
        """One SUMO step with the ego at our pose, then :meth:`read`."""
        self.move_ego(x_m, y_m, psi_rad)
        self.sim.simulationStep()
        return self.read(speed_mps)

    def vehicle_boxes(self) -> list[tuple[float, float, float, float, float]]:
        """``(x, y, heading, length, width)`` of every vehicle but the ego [m, rad]."""
        boxes = []
        if self.running:
            sim = self.sim
            for vid in sim.vehicle.getIDList():
                if vid == EGO_ID:
                    continue
                bx, by = sim.vehicle.getPosition(vid)
                heading = math.radians(90.0 - sim.vehicle.getAngle(vid))
                boxes.append(
                    (bx, by, heading, sim.vehicle.getLength(vid), sim.vehicle.getWidth(vid))
                )
        return boxes


class LaneFrictionCache:
    """Lane friction as SUMO has it now, read at most once per lane between :meth:`clear`s.

    Parameters
    ----------
    simulation
        The simulation read.
    """

    def __init__(self, simulation: SumoSimulation) -> None:
        self.simulation = simulation
        self._mu: dict[str, float] = {}

    def clear(self) -> None:
        """Forget what was read (a new step, or SUMO may have changed a lane)."""
        self._mu.clear()

    def __call__(self, lane_id: str) -> float:
        """Friction of ``lane_id`` [-]."""
        mu = self._mu.get(lane_id)
        if mu is None:
            mu = self._mu[lane_id] = float(self.simulation.sim.lane.getFriction(lane_id))
        return mu
