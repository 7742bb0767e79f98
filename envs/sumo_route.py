"""The ego's road in ``sbw/Sumo-v0``: the route's lane paths and where the car is on them.

:class:`SumoRoute` is what :class:`envs.sumo_env.SbwSumoEnv` drives on: one
:class:`envs.sumo_net.LanePath` (an :class:`envs.road.RoadPath`) per lane of
the route's first edge, packed into a :class:`envs.sumo_net.LanePathSet`
and located in one compiled call per decision.  It keeps the car's place
(its lane, arc length, offset, heading error, the front axle's lane and
piece) and writes the kernel's speed and μ inputs per sample, with μ read
back from SUMO for the lane under the front axle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from envs.ego import SbwEgo
from envs.longitudinal import CURVE_SETTLE_S, CruiseParams, curve_lat_acc_mps2, curve_speed_mps
from envs.render import lane as lane_to_draw
from envs.sumo_net import (
    N_PLACE,
    OBS_BOUNDS,
    PL_CURV_0,
    PL_CURV_1,
    PL_CURV_2,
    LaneApi,
    LanePath,
    LanePathSet,
    front_axle_inputs,
    lane_curvatures,
    place_and_observe,
    route_lane_paths,
)
from envs.sumo_sim import LaneFrictionCache
from sbw_eval.errors import ParameterError

OFF_ROAD_MARGIN_M = 1.0
"""Distance outside every lane at which the car has left the road [m]."""


class SumoRoute:
    """The route's lane paths in a running simulation, the car's place on them.

    Parameters
    ----------
    sim
        The SUMO API (libsumo or a TraCI connection) of a loaded simulation.
    route_edges
        Edge ids of the ego's route.
    junction_mu
        Whose friction a junction-internal lane carries (:data:`envs.sumo_net.JUNCTION_MU`).
    friction
        Lane friction as SUMO has it (what :meth:`envs.sumo_net.LanePath.mu_at` reads).
    samples_per_step
        1 kHz samples per driver decision.
    axle_m
        Centre of gravity to front axle [m].
    """

    def __init__(
        self, sim: Any, route_edges: tuple[str, ...], junction_mu: str,
        friction: LaneFrictionCache, samples_per_step: int, axle_m: float,
    ) -> None:  # fmt: skip
        counts = [int(sim.edge.getLaneNumber(e)) for e in route_edges]
        self.paths = route_lane_paths(route_edges, counts, LaneApi.from_api(sim), junction_mu)
        for path in self.paths:
            path.lane_mu = friction
        self.path_set = LanePathSet(self.paths)
        self.lanes_drawn = [
            lane_to_draw(
                np.asarray(sim.lane.getShape(lane), dtype=np.float64).reshape(-1, 2),
                float(sim.lane.getWidth(lane)),
            )
            for lane in sim.lane.getIDList()
        ]
        """``(centre line, width, ...)`` of every lane of the network, to draw."""
        self.route_edges = route_edges
        self.friction = friction
        self.axle_m = axle_m
        self.pieces = np.zeros(samples_per_step, dtype=np.int64)
        self.place = np.zeros(N_PLACE)  # where the car is (envs.sumo_net.place_car)
        self.hints = np.zeros(len(self.paths))
        self.found = np.zeros((len(self.paths), 3))

    def start_path(self, k: int, start_m: float, front_m: float) -> LanePath:
        """Lane path ``k``, if the ego's front bumper at ``start_m`` is on its first edge.

        Raises
        ------
        ParameterError
            ``lane_index`` out of range, or ``start_m`` past the first edge.
        """
        if k >= len(self.paths):
            raise ParameterError(
                "lane_index",
                f"must be in [0, {len(self.paths) - 1}] (lanes of {self.route_edges[0]})",
            )
        path = self.paths[k]
        first_end = float(path.piece_start_m[1]) if len(path.pieces) > 1 else path.length_m
        if start_m + front_m > first_end - 1.0:
            raise ParameterError(
                "start_m",
                f"must leave the ego's front on the first route edge ({first_end:.1f} m long), "
                f"got {start_m:g}",
            )
        return path

    def start(self, x_m: float, y_m: float, psi_rad: float, speed_mps: float, s_m: float) -> None:
        """Place the car at an episode's start, searching every path near ``s_m``.

        The centre of gravity is projected onto every lane path; the car is
        in the lane whose centre is nearest, its front axle (``a`` ahead, at
        ``s + a cos e_ψ``) on the lane nearest to it (:meth:`LanePathSet.place`).
        """
        self.hints[:] = s_m
        self.found[:] = 0.0
        self.path_set.place(
            x_m, y_m, psi_rad, self.axle_m, speed_mps, self.hints, self.found, self.place
        )
        self.placed()

    def placed(self) -> tuple[float, float, float]:
        """Take the car's place from :attr:`place` (``PL_*``); its pose ``(x, y, ψ)``."""
        (
            x, y, psi, lane, front, self.s_m, self.offset_m, self.heading_err, self.s_front,
            outside, lane_piece, front_piece, self.half_width_m, _, _, _,
        ) = self.place.tolist()  # fmt: skip
        self.lane, self.lane_piece = int(lane), int(lane_piece)
        self.front_piece = int(front_piece)
        self.lane_path = self.paths[self.lane]
        self.front_path = self.paths[int(front)]
        self.off_road = outside > OFF_ROAD_MARGIN_M
        return x, y, psi

    def place_and_observe(self, ego: SbwEgo, speed_mps: float, obs: np.ndarray) -> int:
        """Placed and observed after a decision (:func:`envs.sumo_net.place_and_observe`)."""
        paths = self.path_set
        return int(
            place_and_observe(
                ego.vehicle_state, ego.last, speed_mps, self.axle_m, self.hints, self.found,
                paths.sizes, paths.length_m, paths.geometry, paths.piece_table, self.place,
                OBS_BOUNDS, obs,
            )
        )  # fmt: skip

    def kernel_inputs(self, ego: SbwEgo, speed_mps: float, accel_mps2: float) -> None:
        """Speed and μ under the front axle per sample of the next decision, into the kernel input.

        The friction cache is cleared first: SUMO's μ is read at most once per
        lane and decision.
        """
        self.friction.clear()
        front, piece = self.front_path, self.front_piece
        if not front_axle_inputs(
            speed_mps,
            accel_mps2,
            ego.offsets_s,
            self.s_front,
            ego.sample_time_s,
            front.piece_start_m,
            piece,
            self.friction(front.mu_lanes[piece]),
            ego.speed_column,
            ego.mu_column,
            self.pieces,
        ):  # the axle reaches another piece in this decision: μ sample by sample
            pieces = self.pieces.tolist()
            values = {i: self.friction(front.mu_lanes[i]) for i in set(pieces)}
            ego.mu_column[:] = [values[i] for i in pieces]

    def mu_now(self) -> float:
        """μ under the front axle now [-]."""
        return self.friction(self.front_path.mu_lanes[self.front_piece])

    def info(self, label: Callable[[str, float], str]) -> dict[str, Any]:
        """The road's ``info`` entries (``surface``: ``label(lane, μ)``).

        ``s_m``, ``lateral_offset_m``, ``segment_id`` (route index of the edge
        under the front axle), ``surface``, ``mu``, ``lane_id``, ``edge_id``
        and ``lane_index`` (SUMO index of the car's lane).
        """
        front, piece = self.front_path, self.front_piece
        seg = front.route_indices[piece]
        mu = self.mu_now()
        return {
            "s_m": self.s_m, "lateral_offset_m": self.offset_m, "segment_id": seg,
            "surface": label(front.mu_lanes[piece], mu), "mu": mu,
            "lane_id": front.pieces[piece], "edge_id": self.route_edges[seg],
            "lane_index": self.lane_path.lane_indices[self.lane_piece],
        }  # fmt: skip

    def curve_speed(self, set_speed_mps: float, cruise: CruiseParams) -> float:
        """Set speed limited by the curves of the car's lane ahead (:func:`curve_speed_mps`) [m/s].

        Every path sample within the braking distance from the set speed
        counts, so a short junction corner is not missed; the lateral
        acceleration allowed is :func:`curve_lat_acc_mps2` of each lane's friction.
        """
        if not math.isfinite(self.s_m):
            return set_speed_mps
        b = cruise.comfort_decel_mps2
        path = self.lane_path
        horizon = set_speed_mps**2 / (2.0 * b) + CURVE_SETTLE_S * set_speed_mps
        ahead, curvature = path.curvature_ahead(self.s_m, horizon)
        pieces = path.piece_at(self.s_m + ahead)
        mu = {int(p): self.friction(path.mu_lanes[p]) for p in set(pieces.tolist())}
        lat = curve_lat_acc_mps2(np.array([mu[p] for p in pieces.tolist()]))
        return curve_speed_mps(set_speed_mps, ahead, curvature, b, lat, CURVE_SETTLE_S)

    def curvatures(self, speed_mps: float) -> tuple[float, float, float]:
        """Curvature of the car's lane at the car, 1 s and 2 s ahead [1/m]."""
        paths, place, v, s = self.path_set, self.place, speed_mps, self.s_m
        if lane_curvatures(paths.geometry, paths.sizes, paths.length_m, self.lane, s, v, place):
            return place[PL_CURV_0], place[PL_CURV_1], place[PL_CURV_2]
        path = self.lane_path  # a NaN arc length, which LanePath.curvature_at refuses
        return path.curvature_at(s), path.curvature_at(s + v), path.curvature_at(s + 2 * v)
