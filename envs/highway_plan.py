"""The SBW ego's reference in a highway-env scene: lane plan, kinked joins, friction patches.

:class:`PlanReference` is the road of :class:`envs.highway.SteerByWire`:
the ego's start lane followed along its route (:class:`_LanePlan`), the
reference blended across kinked joins (:class:`Blend`, the cosine blend of
:mod:`envs.blend`), and the friction patches on highway-env roads
(:class:`FrictionPatch`, :class:`LaneFriction`).  highway-env's frame: y
down, headings clockwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.vehicle.kinematics import Vehicle

from envs.blend import cosine_blend
from envs.ego import wrap_angle
from envs.projection import project_polyline, tangents
from sbw_eval.errors import ParameterError
from sbw_eval.surfaces import SURFACE_MU, surface_mu
from sbw_eval.validation import in_range

LaneIndex = tuple[str, str, int]

YIELD_HORIZON_M = 40.0
"""Distance to a ring entry from which the cruise control looks for ring traffic [m]."""

YIELD_TIME_GAP_S = 2.0
"""Ring vehicles reaching the entry less than this after the ego make it wait [s]."""

BLEND_MIN_M = 20.0
BLEND_TIME_S = 2.0
"""A kinked lane join is blended over ``max(BLEND_MIN_M, BLEND_TIME_S · v)`` [m, s]."""

KINK_OFFSET_M = 0.05
KINK_HEADING_RAD = 0.02
"""A join whose offset or heading jumps by more than these is blended [m, rad]."""

REVERSAL_RAD = 2.6
"""A next lane turning back by more than this (≈150°) ends the plan: the oncoming lane."""


@dataclass(frozen=True, kw_only=True)
class FrictionPatch:
    """A surface on part of a highway-env road.

    Attributes
    ----------
    road
        ``(from, to)`` node names of the road in the wrapped env's network.
    surface
        Surface name of :data:`sbw_eval.surfaces.SURFACE_MU`.
    start_m, end_m
        Longitudinal range along the lane [m], ``start_m < end_m``.
    lane
        Lane id, or ``None`` for every lane of the road.
    mu_override
        Friction in place of the surface's μ (a measured value), 0 < μ ≤ 1.5,
        or ``None``.
    """

    road: tuple[str, str]
    surface: str
    start_m: float = 0.0
    end_m: float = float("inf")
    lane: int | None = None
    mu_override: float | None = None

    def __post_init__(self) -> None:
        if len(self.road) != 2 or not all(isinstance(n, str) for n in self.road):
            raise ParameterError(
                "road", f"must be a (from, to) pair of node names, got {self.road}"
            )
        surface_mu(self.surface)
        in_range("start_m", self.start_m, 0.0)
        if not self.end_m > self.start_m:
            raise ParameterError("end_m", f"must exceed start_m={self.start_m}, got {self.end_m}")
        if self.lane is not None and (not isinstance(self.lane, int) or self.lane < 0):
            raise ParameterError("lane", f"must be None or a lane id ≥ 0, got {self.lane!r}")
        if self.mu_override is not None:
            in_range("mu_override", self.mu_override, 0.0, 1.5, low_open=True)

    @property
    def mu(self) -> float:
        """Friction coefficient of the patch."""
        return SURFACE_MU[self.surface] if self.mu_override is None else float(self.mu_override)


class LaneFriction:
    """μ by lane and longitudinal position: the patches, a default elsewhere.

    Parameters
    ----------
    patches
        Friction patches (later patches win where they overlap).
    default_surface
        Surface everywhere else.
    """

    def __init__(self, patches: Sequence[FrictionPatch] = (), default_surface: str = "dry") -> None:
        surface_mu(default_surface)
        self.default_surface = default_surface
        self.patches = tuple(patches)
        self._by_road: dict[tuple[str, str], list[tuple[int, FrictionPatch]]] = {}
        for k, p in enumerate(self.patches):
            if not isinstance(p, FrictionPatch):
                raise ParameterError("friction", f"entries must be FrictionPatch, got {p!r}")
            self._by_road.setdefault(p.road, []).append((k + 1, p))

    def has_edge(self, road: tuple[str, str], s0_m: float, s1_m: float) -> bool:
        """Whether a patch of ``road`` starts or ends in ``[s0_m, s1_m]``."""
        return any(
            s0_m <= p.start_m <= s1_m or s0_m <= p.end_m <= s1_m
            for _, p in self._by_road.get(road, ())
        )

    def check_network(self, network: Any) -> None:
        """Every patch must name a road of ``network`` and one of its lanes.

        Raises
        ------
        ParameterError
            A patch on a road or lane the wrapped env does not have.
        """
        roads = {(a, b): len(lanes) for a, tos in network.graph.items() for b, lanes in tos.items()}
        for k, p in enumerate(self.patches):
            if p.road not in roads:
                raise ParameterError(
                    f"surfaces[{k}].road",
                    f"{p.road} is not a road of this env; roads {sorted(roads)}",
                )
            if p.lane is not None and p.lane >= roads[p.road]:
                raise ParameterError(
                    f"surfaces[{k}].lane",
                    f"road {p.road} has lanes 0…{roads[p.road] - 1}, got {p.lane}",
                )

    def lookup(self, lane_index: LaneIndex, s_m: float) -> tuple[float, str, int]:
        """``(μ, surface, patch number)`` at ``s_m`` on a lane; patch 0 is the default."""
        found: tuple[float, str, int] = (SURFACE_MU[self.default_surface], self.default_surface, 0)
        for k, p in self._by_road.get((lane_index[0], lane_index[1]), ()):
            if (p.lane is None or p.lane == lane_index[2]) and p.start_m <= s_m < p.end_m:
                found = (p.mu, p.surface, k)
        return found


class Blend:
    """A blended reference across a kinked lane join: a sampled polyline with headings.

    Use :meth:`make`; :meth:`locate` projects the car on it with the one
    polyline projection (:func:`envs.projection.project_polyline`, ends
    clamped: past its end the car is back on a lane) and
    :meth:`curvature_ahead` reads its curvature ahead of the car.  Frame:
    highway-env's (y down).

    Parameters
    ----------
    k
        Plan index of the lane the blend leads into.
    pts
        The blended curve, ``(n, 2)`` [m], resampled every :data:`STEP_M`.
    """

    CURVE_STEP_M = 0.5
    """Step of the blend parameter ``u`` between the curve's vertices [m]."""
    STEP_M = 0.25
    """Sampling step of the curve for the projection [m] (the error between samples,
    ``κ d²/2``, under 0.7 mm at the 47° roundabout joins)."""
    WINDOW_M = 6.0
    """Half-length of the stretch searched around the car's last place on it [m]."""

    def __init__(self, k: int, pts: np.ndarray) -> None:
        self.k = k
        d = np.diff(pts, axis=0)
        seg_len = np.hypot(d[:, 0], d[:, 1])
        keep = seg_len > 1e-9
        d, seg_len = d[keep], seg_len[keep]
        pts = np.vstack((pts[:1], pts[1:][keep]))
        heading = np.arctan2(d[:, 1], d[:, 0])  # per segment, highway-env frame (y down)
        turn = np.array([wrap_angle(float(t)) for t in np.diff(heading)])
        # ISO curvature (left +) at the inner vertices; the ends repeat their neighbours
        kappa = -turn / (0.5 * (seg_len[1:] + seg_len[:-1]))
        self.kappa = np.concatenate(([kappa[0]], kappa, [kappa[-1]]))
        arc = np.concatenate(([0.0], np.cumsum(seg_len)))
        self.arc = arc
        """Arc length of the blend's vertices [m] (where :attr:`kappa` is given)."""
        # the same polyline sampled every STEP_M, the tangent interpolated between
        # the segments' midpoints, for the shared projection
        self.s = np.arange(int(arc[-1] / self.STEP_M) + 1) * self.STEP_M
        self.x = np.interp(self.s, arc, pts[:, 0])
        self.y = np.interp(self.s, arc, pts[:, 1])
        self.heading = np.interp(self.s, 0.5 * (arc[1:] + arc[:-1]), np.unwrap(heading))
        self.cos, self.sin = tangents(self.heading)
        self.u = 0.0
        """Arc length of the car on the blend [m]."""

    @classmethod
    def make(
        cls, k: int, lane: AbstractLane, s_m: float, nxt: AbstractLane, s_next: float,
        length_m: float,
    ) -> Blend:  # fmt: skip
        """The blend from ``lane`` (car at ``s_m``) into ``nxt`` (car at ``s_next``)."""
        u = np.arange(0.0, length_m + cls.CURVE_STEP_M, cls.CURVE_STEP_M)
        h_e = float(lane.heading_at(lane.length))
        end = np.asarray(lane.position(lane.length, 0.0), dtype=float)
        over = max(s_m - float(lane.length), 0.0)
        old = end + np.outer(over + u, [np.cos(h_e), np.sin(h_e)])
        new = np.array([nxt.position(max(s_next, 0.0) + x, 0.0) for x in u], dtype=float)
        return cls(k, cosine_blend(old, new, u, length_m))

    def locate(self, position: np.ndarray) -> tuple[float, float] | None:
        """``(lateral, heading)`` of the car to the blend (lane convention), ``None`` past it."""
        u, lat, heading = project_polyline(
            float(position[0]), float(position[1]), self.u, self.s, self.x, self.y,
            self.heading, self.cos, self.sin, self.STEP_M, self.WINDOW_M, True,
        )  # fmt: skip
        self.u = max(float(u), 0.0)
        if self.u >= float(self.arc[-1]) - 1e-6:
            return None
        return float(lat), float(heading)

    def curvature_ahead(self, ds_m: float) -> float | None:
        """ISO curvature ``ds_m`` ahead of the car on the blend, ``None`` past it [1/m]."""
        u = self.u + ds_m
        if u >= float(self.arc[-1]):
            return None
        return float(np.interp(u, self.arc, self.kappa))


class _LanePlan:
    """The ego's reference lane followed along its route, and the lanes after it."""

    def __init__(self, network: Any, start: LaneIndex, route: list[LaneIndex] | None, seed: int):
        self.network = network
        self.lanes: list[LaneIndex] = [start]
        self.route = list(route) if route else None
        self.rng = np.random.RandomState(seed)
        self.ended = False

    def lane(self, k: int) -> AbstractLane | None:
        """The k-th lane of the plan (extended on demand), ``None`` after the route end."""
        while len(self.lanes) <= k and not self.ended:
            last = self.lanes[-1]
            if last[1] not in self.network.graph:
                self.ended = True
                break
            last_lane = self.network.get_lane(last)
            end = last_lane.position(last_lane.length, 0)
            try:
                nxt = self.network.next_lane(
                    last, route=self.route, position=end, np_random=self.rng
                )
            except (KeyError, ValueError):
                self.ended = True
                break
            turn = wrap_angle(
                float(self.network.get_lane(nxt).heading_at(0.0))
                - float(last_lane.heading_at(last_lane.length))
            )
            if abs(turn) > REVERSAL_RAD:  # two-way's road end: the oncoming lane back
                self.ended = True
                break
            self.lanes.append(nxt)
        return self.network.get_lane(self.lanes[k]) if k < len(self.lanes) else None

    def choose_lane(self, k: int, position: np.ndarray) -> AbstractLane:
        """Re-pick the lane id of plan step ``k`` as the one closest to ``position``.

        The plan fixes the roads ahead; which lane of a road the car enters
        is only known when it gets there (roundabout entries, merges).
        """
        _from, _to, _ = self.lanes[k]
        lanes = self.network.graph[_from][_to]
        best = min(range(len(lanes)), key=lambda i: abs(lanes[i].local_coordinates(position)[1]))
        self.lanes[k] = (_from, _to, best)
        return lanes[best]

    def locate(self, k: int, s_m: float) -> tuple[int, float] | None:
        """Walk ``s_m`` (on plan lane ``k``) forward/backward into the plan's lanes."""
        lane = self.lane(k)
        while lane is not None and s_m >= lane.length:
            nxt = self.lane(k + 1)
            if nxt is None:
                return None
            s_m -= lane.length
            k, lane = k + 1, nxt
        return (k, s_m) if lane is not None else None


def _continuous_s(lane: AbstractLane, position: np.ndarray, s_prev_m: float) -> tuple[float, float]:
    """Lane coordinates with the arc length kept continuous on circular lanes.

    highway-env's ``CircularLane.local_coordinates`` wraps the angle, so near
    the end of a long arc it can return an ``s`` a whole circumference early
    (racetrack's ``d → e``); the multiple of ``2π r`` nearest the previous
    ``s`` is added back.
    """
    s_m, lat = lane.local_coordinates(position)
    radius = getattr(lane, "radius", None)
    if radius:
        circumference = 2.0 * np.pi * float(radius)
        s_m += round((s_prev_m - s_m) / circumference) * circumference
    return float(s_m), float(lat)


class PlanReference:
    """The ego's reference in a highway-env scene: its plan of lanes, the car projected on it.

    A :class:`envs.road.RoadPath` by station (distance along the plan).
    What :class:`envs.highway.SteerByWire` reads of the road: where the car
    is on its plan (:meth:`track`: arc length, offset and heading to the
    reference, blended across kinked joins), the curvature ahead
    (:meth:`curvature`), μ under a point of the plan (:meth:`friction_at`)
    and whether the car has left the road (:meth:`off_road`).  Frames and
    signs are highway-env's (y down); the wrapper mirrors them.

    Parameters
    ----------
    network
        highway-env road network.
    start
        The ego's lane at the start.
    route
        Its route (roundabout), or ``None``.
    seed
        Seed of the plan's choices where a road branches.
    friction
        Friction patches.
    position
        The car's position [m].
    """

    def __init__(
        self, network: Any, start: LaneIndex, route: list[LaneIndex] | None, seed: int,
        friction: LaneFriction, position: np.ndarray,
    ) -> None:  # fmt: skip
        self.friction = friction
        self.plan = _LanePlan(network, start, route, seed)
        self.k = 0
        """Index in the plan of the lane the car is on."""
        self.lane_id = int(start[2])
        s_m, _ = self.plan.lane(0).local_coordinates(position)  # type: ignore[union-attr]
        self.s_m = float(s_m)
        """Arc length on the plan's current lane [m]."""
        self.distance_m = 0.0
        """Distance along the plan to the start of the current lane [m]."""
        self.blend: Blend | None = None
        self.route_ended = False
        self.lat = self.lane_heading = self.lat_ref = self.heading_ref = 0.0
        self._speed_mps = 0.0

    # ------------------------------------------------------------------ envs.road.RoadPath
    length_m = math.inf
    """The plan is extended lane by lane on demand (:class:`envs.road.RoadPath`)."""

    def project(self, x_m: float, y_m: float, s_hint_m: float) -> tuple[float, float, float]:
        """:class:`envs.road.RoadPath`: the car at ISO ``(x, y)`` tracked along the plan.

        ``(station, lateral offset left +, reference heading counter-clockwise)``
        [m, m, rad]; the plan keeps its own hint (the lane the car is on), so
        ``s_hint_m`` is not needed; the blend length follows the last
        :meth:`track`'s speed.
        """
        self.track(np.array([x_m, -y_m]), self._speed_mps)
        return self.distance_m + self.s_m, -self.lat_ref, -self.heading_ref

    def curvature_at(self, s_m: float) -> float:
        """:class:`envs.road.RoadPath`: ISO curvature at station ``s_m`` (ahead of the car)."""
        return self.curvature(s_m - (self.distance_m + self.s_m))

    def mu_at(self, s_m: float) -> float:
        """:class:`envs.road.RoadPath`: μ at station ``s_m`` in the lane the car is in [-]."""
        return self.friction_at(s_m - self.distance_m)[0]

    # ------------------------------------------------------------------ tracking
    def update_lane(self, position: np.ndarray) -> None:
        """Lane of the plan's current road the car is in now (lane changes move it)."""
        self.lane_id = self._lane_id_at(position)

    def _lane_id_at(self, pos: np.ndarray) -> int:
        _from, _to, _ = self.plan.lanes[self.k]
        lanes = self.plan.network.graph[_from][_to]
        if len(lanes) == 1:
            return 0
        return min(range(len(lanes)), key=lambda i: abs(lanes[i].local_coordinates(pos)[1]))

    def friction_at(self, s_m: float) -> tuple[float, str, int]:
        """μ, surface and patch at ``s_m`` along the plan, in the lane the car is in."""
        where = self.plan.locate(self.k, s_m)
        if where is None:  # past the route end: the default surface
            return self.friction.lookup(("", "", 0), 0.0)
        lane = self.plan.lanes[where[0]]
        if where[0] == self.k:
            lane = (lane[0], lane[1], self.lane_id)
        return self.friction.lookup(lane, where[1])

    def front_axle_mu(self, s_front_m: np.ndarray) -> tuple[float | np.ndarray, list[str]]:
        """μ (one value, or per sample) and surface per sample under the front axle.

        ``s_front_m`` is the axle's arc length on the plan at each sample of a
        decision (:func:`envs.ego.front_axle_arc_m`); one lookup when the
        whole decision is on one patch.
        """
        mu_first, surf_first, patch_first = self.friction_at(float(s_front_m[0]))
        _, surf_last, patch_last = self.friction_at(float(s_front_m[-1]))
        if (
            patch_first == patch_last
            and surf_first == surf_last
            and not self.edge_inside(float(s_front_m[0]), float(s_front_m[-1]))
        ):  # one patch over the whole decision
            return mu_first, [surf_first] * len(s_front_m)
        where = [self.friction_at(float(s)) for s in s_front_m]
        return np.array([w[0] for w in where]), [w[1] for w in where]

    def edge_inside(self, s0_m: float, s1_m: float) -> bool:
        """Whether a patch starts or ends on the plan's current road between two positions."""
        road = self.plan.lanes[self.k][:2]
        return self.friction.has_edge((road[0], road[1]), s0_m, s1_m)

    def track(self, pos: np.ndarray, speed_mps: float) -> None:
        """Locate the car (at ``pos``) on its plan: lane, arc length, offset, heading error."""
        self._speed_mps = speed_mps
        lane = self.plan.lane(self.k)
        assert lane is not None
        s_m, lat = _continuous_s(lane, pos, self.s_m)
        self.route_ended = False
        while s_m >= lane.length:
            nxt = self.plan.lane(self.k + 1)
            if nxt is None:
                self.route_ended = True
                break
            nxt = self.plan.choose_lane(self.k + 1, pos)
            s_next, lat_next = nxt.local_coordinates(pos)
            # highway-env's lanes do not always join end to start (roundabout
            # entries and exits, racetrack joins): the blended reference
            # (_start_blend) bridges the gap and the kink
            self.k += 1
            # the distance along the plan stays continuous where the next lane
            # does not start at the end of this one (lane-keeping's a → b)
            self.distance_m += float(s_m) - float(s_next)
            self._start_blend(lane, s_m, lat, nxt, s_next, lat_next, speed_mps)
            lane, s_m, lat = nxt, s_next, lat_next
        self.s_m, self.lat = float(s_m), float(lat)
        self.lane_heading = float(lane.heading_at(s_m))
        self.lat_ref, self.heading_ref = self._blended(self.lat, self.lane_heading, pos)

    def _start_blend(
        self, lane: AbstractLane, s_m: float, lat: float, nxt: AbstractLane, s_next: float,
        lat_next: float, speed_mps: float,
    ) -> None:  # fmt: skip
        """Start a blended reference if the join from ``lane`` to ``nxt`` is kinked.

        The reference over the blend length ``L`` is the curve
        ``P(u) = w(u) P_old(u) + (1 − w(u)) P_new(u)``, ``w = ½(1 + cos(π u/L))``:
        the old lane extended along its end tangent blended into the new lane
        (highway-env's roundabout entries meet the ring at 47°).  Offset,
        heading and curvature are read from that curve, so they stay
        continuous and consistent with each other.
        """
        end_heading = float(lane.heading_at(lane.length))
        d_hdg = wrap_angle(float(nxt.heading_at(s_next)) - end_heading)
        if abs(float(lat_next) - float(lat)) <= KINK_OFFSET_M and abs(d_hdg) <= KINK_HEADING_RAD:
            return  # a smooth join (a blend under way goes on to its end)
        self.blend = Blend.make(
            self.k, lane, float(s_m), nxt, float(s_next),
            max(BLEND_MIN_M, BLEND_TIME_S * speed_mps),
        )  # fmt: skip

    def _blended(self, lat: float, heading: float, pos: np.ndarray) -> tuple[float, float]:
        """Offset and heading of the car to the reference, highway-env frame [m, rad]."""
        b = self.blend
        if b is None:
            return lat, heading
        found = b.locate(pos)  # across later joins too, until its end
        if found is None:  # past the blend: the new lane itself
            self.blend = None
            return lat, heading
        return found

    def yield_gap(self, car: Vehicle, road: Any, speed_mps: float) -> float | None:
        """Gap to the entry [m] if the ego must wait there for ring traffic, else ``None``.

        At the end of a lane that joins a ring (a road of circular lanes that
        other ring lanes also feed), vehicles on those ring lanes within
        :data:`YIELD_HORIZON_M` of the join, or just past it, have priority:
        if one reaches the join less than :data:`YIELD_TIME_GAP_S` after the
        ego would, the ego waits at the join.
        """
        plan, k = self.plan, self.k
        lane = plan.lane(k)
        nxt = plan.lane(k + 1)
        if lane is None or nxt is None or isinstance(lane, CircularLane):
            return None
        if not isinstance(nxt, CircularLane):
            return None
        to_go = float(lane.length) - self.s_m
        front = 0.5 * float(car.LENGTH)
        if not (front < to_go <= YIELD_HORIZON_M):
            return None  # far away, or already in the join: go on
        _from, node, _ = plan.lanes[k]
        _, after, _ = plan.lanes[k + 1]
        feeders = {a for a, tos in plan.network.graph.items() if node in tos and a != _from}
        ego_t = to_go / max(speed_mps, 1.0)
        for v in road.vehicles:
            if v is car or v.lane_index is None:
                continue
            a, b, _ = v.lane_index
            s_v = float(v.lane.local_coordinates(v.position)[0])
            if a in feeders and b == node:
                d_v = float(v.lane.length) - s_v
            elif (a, b) == (node, after) and s_v < float(v.LENGTH):
                d_v = 0.0  # in the join now
            else:
                continue
            if 0.0 <= d_v <= YIELD_HORIZON_M and d_v / max(float(v.speed), 1.0) < (
                ego_t + YIELD_TIME_GAP_S
            ):
                return max(to_go - front, 0.1)
        return None

    def off_road(self, car: Vehicle) -> bool:
        """Whether the car has left the road: on neither highway-env's lane nor the plan's.

        highway-env's ``on_lane`` reads the arc length of a circular lane from the
        polar angle, which wraps at ±π (racetrack's ``d → e`` arc); the plan's
        arc length (:func:`_continuous_s`) does not, so a car near such a lane's
        end is on the road if it is within the plan lane's width.
        """
        margin = 1.0
        if bool(car.lane.on_lane(car.position, margin=margin)):
            return False
        lane = self.plan.lane(self.k)
        if lane is None:
            return True
        half = 0.5 * float(lane.width_at(self.s_m)) + margin
        ahead = float(car.LENGTH)
        # while a kinked join is blended the car may be between the two lanes
        lat = min(abs(self.lat), abs(self.lat_ref))
        return not (lat <= half and -ahead <= self.s_m <= lane.length + ahead)

    def curvature(self, ds_m: float) -> float:
        """Plan curvature ``ds_m`` ahead, ISO (left +) [1/m]."""
        where = self.plan.locate(self.k, self.s_m + ds_m)
        if where is None:
            return 0.0
        lane = self.plan.lane(where[0])
        assert lane is not None
        if self.blend is not None:
            kappa = self.blend.curvature_ahead(ds_m)
            if kappa is not None:
                return kappa
        return self._lane_curvature(lane, where[1])

    @staticmethod
    def _lane_curvature(lane: AbstractLane, s_m: float) -> float:
        """Curvature of a highway-env lane at ``s_m``, ISO (left +) [1/m]."""
        if isinstance(lane, StraightLane) and not isinstance(lane, SineLane):
            return 0.0
        if isinstance(lane, CircularLane):  # heading grows by direction / radius per metre
            return -float(lane.direction) / float(lane.radius)
        h = 0.5
        s = min(max(s_m, h), max(lane.length - h, h))
        dpsi = wrap_angle(float(lane.heading_at(s + h)) - float(lane.heading_at(s - h)))
        return -dpsi / (2 * h)
