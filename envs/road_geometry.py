"""A road of its own: straight and curved sections, friction segments along it.

The centre line is built from sections ``(length_m, curvature_1pm)`` (constant
curvature each: a straight has 0, a left curve > 0) and sampled every
``STEP_M``.  Friction is given as consecutive segments ``(length_m, surface)``
that partition the route; a segment's index is its id.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace
from typing import overload

import numpy as np

from envs.ego import exact_njit, front_axle_arc_m
from envs.projection import project_polyline, tangents
from sbw_eval.errors import ParameterError
from sbw_eval.surfaces import surface, surface_mu
from sbw_eval.validation import in_range

STEP_M = 0.25
"""Sampling step of the centre line [m]."""

PROJECT_WINDOW_M = 20.0
"""Half-length of the stretch of the centre line searched around the last arc length [m]."""


@dataclass(frozen=True, kw_only=True)
class RoadSpec:
    """Geometry and friction of a road.

    Attributes
    ----------
    sections
        ``(length_m, curvature_1pm)`` pairs: length > 0, |curvature| ≤ 0.2.
    segments
        ``(length_m, surface)`` pairs partitioning the route into friction
        segments (or ``(length_m, surface, mu)`` to override the surface's
        μ with a measured value, 0 < μ ≤ 1.5); the last one extends to the
        end of the road.
    lane_width_m
        Lane width [m]; leaving ``±(lane_width/2 + 1 m)`` ends the episode
        (unless on a test pad).
    test_pad
        The road is a lane marked on an open test pad: leaving the lane is
        reported (``off_lane``) but ends nothing, so a hands-off return test
        keeps its whole window.
    """

    sections: tuple[tuple[float, float], ...] = (
        (300.0, 0.0), (400.0, 1 / 250), (200.0, 0.0), (300.0, -1 / 300), (400.0, 0.0),
    )  # fmt: skip
    segments: tuple[tuple[float, str] | tuple[float, str, float], ...] = ((1600.0, "dry"),)
    lane_width_m: float = 3.5
    test_pad: bool = False

    def __post_init__(self) -> None:
        if not self.sections:
            raise ParameterError("sections", "must hold at least one (length_m, curvature_1pm)")
        for k, (length, curv) in enumerate(self.sections):
            in_range(f"sections[{k}].length_m", length, 0.0, 1e5, low_open=True)
            in_range(f"sections[{k}].curvature_1pm", curv, -0.2, 0.2)
        if not self.segments:
            raise ParameterError("segments", "must hold at least one (length_m, surface)")
        for k, seg in enumerate(self.segments):
            if len(seg) not in (2, 3):
                raise ParameterError(
                    f"segments[{k}]", f"must be (length_m, surface[, mu]), got {seg}"
                )
            in_range(f"segments[{k}].length_m", seg[0], 0.0, 1e5, low_open=True)
            surface_mu(seg[1])
            if len(seg) == 3:
                in_range(f"segments[{k}].mu", seg[2], 0.0, 1.5, low_open=True)
        in_range("lane_width_m", self.lane_width_m, 2.0, 10.0)
        if not isinstance(self.test_pad, bool):
            raise ParameterError("test_pad", f"must be true or false, got {self.test_pad!r}")

    @property
    def length_m(self) -> float:
        """Route length [m]."""
        return float(sum(length for length, _ in self.sections))

    def repeated(self, min_length_m: float) -> RoadSpec:
        """The road with its sections repeated until it is at least ``min_length_m`` long.

        Parameters
        ----------
        min_length_m
            Least length of the result [m], >= 0.

        Returns
        -------
        RoadSpec
            The same plan laid end to end as often as needed (itself if long
            enough); the friction segments are kept, the last one extending
            over the added road as it extends to the end of any road.
        """
        need = in_range("min_length_m", min_length_m, 0.0, 1e7)
        laps = max(1, math.ceil(need / self.length_m - 1e-12))
        if laps == 1:
            return self
        return replace(self, sections=self.sections * laps)

    def segment_mu(self, k: int) -> float:
        """Friction of segment ``k``: its override, else its surface's μ."""
        seg = self.segments[k]
        return float(seg[2]) if len(seg) == 3 else surface_mu(seg[1])


class Road:
    """Centre line and friction of a :class:`RoadSpec`: a :class:`envs.road.RoadPath`."""

    def __init__(self, spec: RoadSpec) -> None:
        self.spec = spec
        n = int(np.ceil(spec.length_m / STEP_M)) + 1
        self.s = np.arange(n) * STEP_M
        bounds = np.cumsum([0.0] + [length for length, _ in spec.sections])
        idx = np.clip(np.searchsorted(bounds, self.s, side="right") - 1, 0, len(spec.sections) - 1)
        self.curvature = np.array([curv for _, curv in spec.sections])[idx]
        # heading and position by integrating the curvature (trapezoid in ψ, midpoint in x, y)
        psi = np.concatenate(
            ([0.0], np.cumsum(0.5 * (self.curvature[1:] + self.curvature[:-1]) * STEP_M))
        )
        mid = 0.5 * (psi[1:] + psi[:-1])
        self.x = np.concatenate(([0.0], np.cumsum(np.cos(mid) * STEP_M)))
        self.y = np.concatenate(([0.0], np.cumsum(np.sin(mid) * STEP_M)))
        self.psi = psi
        self._cos, self._sin = tangents(psi)
        seg_bounds = np.cumsum([0.0] + [seg[0] for seg in spec.segments])
        self.segment_start_m = seg_bounds[:-1]
        self.segment_mu = np.array([spec.segment_mu(k) for k in range(len(spec.segments))])
        self.segment_surface = tuple(seg[1] for seg in spec.segments)
        self.segment_disturbed = np.array(
            [surface(name).disturbance is not None for name in self.segment_surface]
        )
        """Whether a segment's surface disturbs the rack (gravel, curb)."""
        self.end_m = float(self.s[-1])
        self.length_m = self.end_m
        """Length of the centre line [m] (:class:`envs.road.RoadPath`)."""
        self._segment_start = self.segment_start_m.tolist()
        self._segment_mu = self.segment_mu.tolist()
        self._curvature = self.curvature.tolist()

    def segment_index(self, s_m: float) -> int:
        """:meth:`segment_at` of one arc length, as an ``int``."""
        k = bisect.bisect_right(self._segment_start, s_m) - 1
        return min(max(k, 0), len(self._segment_start) - 1)

    def segment_mu_of(self, k: int) -> float:
        """Friction of segment ``k`` [-]."""
        return self._segment_mu[k]

    def segment_at(self, s_m: np.ndarray | float) -> np.ndarray:
        """Friction segment id at arc length ``s`` (the last segment extends to the end)."""
        k = np.searchsorted(self.segment_start_m, s_m, side="right") - 1
        return np.minimum(np.maximum(k, 0), len(self.segment_mu) - 1)

    @overload
    def mu_at(self, s_m: float) -> float: ...
    @overload
    def mu_at(self, s_m: np.ndarray) -> np.ndarray: ...
    def mu_at(self, s_m: np.ndarray | float) -> np.ndarray | float:
        """Friction coefficient at arc length ``s`` [-] (:class:`envs.road.RoadPath`)."""
        return self.segment_mu[self.segment_at(s_m)]

    def curvature_at(self, s_m: float) -> float:
        """Centre-line curvature at arc length ``s`` [1/m] (0 beyond the end)."""
        if s_m < 0.0 or s_m > self.end_m:
            return 0.0
        return self._curvature[min(len(self._curvature) - 1, int(s_m / STEP_M))]

    def front_axle_mu(
        self,
        s_front0_m: float,
        speeds_mps: np.ndarray,
        sample_time_s: float,
        segments: np.ndarray,
        mu_out: np.ndarray,
    ) -> bool:
        """Segment and μ under the front axle at each sample of a decision.

        Parameters
        ----------
        s_front0_m
            Front axle's arc length at the decision's start [m].
        speeds_mps
            Speed per sample [m/s].
        sample_time_s
            Sample time [s].
        segments
            ``int64`` array written with the segment id per sample.
        mu_out
            Written with μ per sample (may be a strided view, e.g.
            :attr:`envs.ego.SbwEgo.mu_column`).

        Returns
        -------
        bool
            Whether any sample is on a surface that disturbs the rack.
        """
        return bool(
            _front_axle_mu(
                s_front0_m, speeds_mps, sample_time_s, self.segment_start_m, self.segment_mu,
                self.segment_disturbed, segments, mu_out,
            )
        )  # fmt: skip

    def project(self, x_m: float, y_m: float, s_hint_m: float) -> tuple[float, float, float]:
        """Arc length, lateral offset (left +) [m] and path heading [rad] of a point.

        Searches the centre line within ±:data:`PROJECT_WINDOW_M` of ``s_hint_m``
        (the vehicle moves less than that between two calls); the nearest
        centre-line sample is the first of equal distance
        (:func:`envs.projection.project_polyline`).  A hint that far beyond
        the road's ends raises (``clamp=False``): the road outlasts its episodes.
        """
        s_m, offset_m, psi_rad = project_polyline(
            x_m, y_m, s_hint_m, self.s, self.x, self.y, self.psi, self._cos, self._sin, STEP_M,
            PROJECT_WINDOW_M, False,
        )  # fmt: skip
        return s_m, offset_m, psi_rad


@exact_njit
def _front_axle_mu(
    s_front0_m: float,
    speeds_mps: np.ndarray,
    sample_time_s: float,
    segment_start_m: np.ndarray,
    segment_mu: np.ndarray,
    segment_disturbed: np.ndarray,
    segments: np.ndarray,
    mu_out: np.ndarray,
) -> bool:
    n = speeds_mps.shape[0]
    s_front = np.empty(n)
    front_axle_arc_m(s_front0_m, speeds_mps, sample_time_s, s_front)
    last = segment_mu.shape[0] - 1
    disturbed = False
    for k in range(n):
        j = np.searchsorted(segment_start_m, s_front[k], side="right") - 1
        j = min(max(j, 0), last)
        segments[k] = j
        mu_out[k] = segment_mu[j]
        disturbed = disturbed or segment_disturbed[j]
    return disturbed


ROAD_MARGIN_S = 10.0
"""Road beyond the episode's time at its speed [s] (:func:`road_for`)."""


def road_for(surface: str, speed_kph: float, duration_s: float) -> RoadSpec:
    """The default plan on one surface, repeated to cover ``duration_s`` at ``speed_kph``.

    With :data:`ROAD_MARGIN_S` to spare, so that an episode of ``duration_s``
    never reaches the road's end (the drive study and the trainer's episodes).
    """
    road = RoadSpec(segments=((RoadSpec().length_m, surface),))
    return road.repeated(speed_kph / 3.6 * (duration_s + ROAD_MARGIN_S))
