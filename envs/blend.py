"""The cosine blend of two references: kinked lane joins and polyline vertices.

One blend weight for every env of this package, over a blend length ``L``:
``w(u) = ½ (1 + cos(π u / L))``, ``u ∈ [0, L]``, from 1 to 0 with zero slope
at both ends, so whatever is blended with it leaves the old reference and
joins the new one smoothly.  Two uses:

* a **join** (highway-env lanes that meet with a jump in offset or heading,
  :class:`envs.highway.SteerByWire`): the *positions* are blended,
  ``P(u) = w P_old(u) + (1 − w) P_new(u)`` (:func:`cosine_blend`), from
  where the car is at the join, ``P_old`` the old lane extended along its
  end tangent, ``P_new`` the new lane.  The two nearly coincide there
  (offset jumps of centimetres to a metre), so ``P`` bends once.
* a **vertex** (a SUMO lane polyline that turns at a shape point or where
  two lanes join at an angle, :func:`blend_vertices`): the *heading* is
  blended, ``ψ(u) = w ψ_in + (1 − w) ψ_out``, and integrated, starting on
  the incoming segment and ending on the outgoing one (the curve is
  symmetric about the vertex's bisector).  Blending the positions of two
  straight lines that cross at a large angle would S-bend (measured at a
  53° vertex: the heading swings 8° the wrong way first), blending the
  heading turns monotonically with the largest curvature
  ``π |Δψ| / (2 L)``.
"""

from __future__ import annotations

import numpy as np

VERTEX_KINK_RAD = 0.1
"""A polyline vertex turning by more than this (≈ 5.7°) is blended [rad].

Finer turns are what a sampled curve has (the shipped network's 300 m
curves turn by 0.017 rad every 5 m): the lane path's curvature window
already smooths them."""

VERTEX_DEVIATION_SHARE = 0.3
"""Largest distance of a vertex blend from the polyline, as a share of the lane width [-].

A 3.5 m lane leaves a car of 1.8 m 0.85 m to either side: the blend takes
1.05 m of a lane's width at most, its tightest radius grows with it."""

VERTEX_STEP_M = 0.25
"""Spacing of the points that replace a blended vertex [m]."""


def cosine_blend(old: np.ndarray, new: np.ndarray, u: np.ndarray, length_m: float) -> np.ndarray:
    """Positions blended: ``w(u) old + (1 − w(u)) new`` (:func:`cosine_weight`), ``(n, 2)``.

    Parameters
    ----------
    old, new
        The two lines at the blend parameter ``u``, ``(n, 2)`` [m].
    u
        Distance along the blend, ``(n,)`` [m].
    length_m
        Blend length ``L`` [m].
    """
    w = cosine_weight(u, length_m)
    return w[:, None] * old + (1.0 - w[:, None]) * new


def cosine_weight(u: np.ndarray, length_m: float) -> np.ndarray:
    """``w(u) = ½(1 + cos(π min(u/L, 1)))`` [-] (1 at the start of the blend, 0 from its end)."""
    return 0.5 * (1.0 + np.cos(np.pi * np.minimum(u / length_m, 1.0)))


def _vertex_blend(
    vertex: np.ndarray, d_in: np.ndarray, d_out: np.ndarray, length_m: float
) -> np.ndarray:
    """Points of the heading blend at ``vertex``: from the incoming segment to the outgoing one."""
    n = max(4, int(np.ceil(length_m / VERTEX_STEP_M)))
    u = np.linspace(0.0, length_m, n + 1)
    psi_in = float(np.arctan2(d_in[1], d_in[0]))
    turn = float(np.arctan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out))
    psi = psi_in + (1.0 - cosine_weight(u, length_m)) * turn
    step = (
        np.diff(u)[:, None]
        * 0.5
        * (
            np.column_stack((np.cos(psi[1:]), np.sin(psi[1:])))
            + np.column_stack((np.cos(psi[:-1]), np.sin(psi[:-1])))
        )
    )  # trapezoidal rule
    path = np.vstack((np.zeros(2), np.cumsum(step, axis=0)))
    # symmetric about the bisector: it starts a before the vertex and ends a after it
    a = float(np.hypot(*path[-1])) / float(np.hypot(*(d_in + d_out)))
    return vertex - a * d_in + path


def _deviation_per_metre(d_in: np.ndarray, d_out: np.ndarray) -> tuple[float, float]:
    """Distance from the two segments and tangent length of a unit-length vertex blend [m per m]."""
    pts = _vertex_blend(np.zeros(2), d_in, d_out, 1.0)
    # distance to the incoming half-line (behind the vertex) and the outgoing one (ahead)
    t_in = np.minimum(pts @ d_in, 0.0)
    t_out = np.maximum(pts @ d_out, 0.0)
    dist_in = np.hypot(*(pts - t_in[:, None] * d_in).T)
    dist_out = np.hypot(*(pts - t_out[:, None] * d_out).T)
    return float(np.max(np.minimum(dist_in, dist_out))), float(-(pts[0] @ d_in))


def blend_vertices(
    points: np.ndarray,
    max_deviation_m: float,
    min_turn_rad: float = VERTEX_KINK_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """A polyline with its kinked vertices replaced by vertex blends.

    The blend at a vertex is as long as the deviation budget allows, and
    uses at most half of each of its two segments (neighbouring blends do
    not overlap).

    Parameters
    ----------
    points
        Polyline ``(n, 2)`` without repeated points [m].
    max_deviation_m
        Largest distance of a blend from the polyline [m] (e.g.
        :data:`VERTEX_DEVIATION_SHARE` of the lane width).
    min_turn_rad
        Vertices turning by less are kept as they are [rad].

    Returns
    -------
    points, vertex_index
        The new polyline, and where each input point is in it (a blended
        vertex: the point of its blend nearest to it).
    """
    if len(points) < 3:
        return points, np.arange(len(points))
    seg = np.diff(points, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    unit = seg / seg_len[:, None]
    out: list[np.ndarray] = [points[:1]]
    index = [0]
    count = 1
    for i in range(1, len(points) - 1):
        d_in, d_out = unit[i - 1], unit[i]
        turn = abs(float(np.arctan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out)))
        if min_turn_rad < turn < np.pi - 1e-3:  # (a turn back is no kink to round)
            deviation, tangent = _deviation_per_metre(d_in, d_out)
            # each blend takes at most half of each of its segments
            length = min(
                max_deviation_m / max(deviation, 1e-9),
                0.5 * float(min(seg_len[i - 1], seg_len[i])) / max(tangent, 1e-9),
            )
            pts = _vertex_blend(points[i], d_in, d_out, length)
            out.append(pts)
            index.append(count + len(pts) // 2)  # the point nearest the vertex
            count += len(pts)
        else:
            out.append(points[i : i + 1])
            index.append(count)
            count += 1
    out.append(points[-1:])
    index.append(count)
    return np.vstack(out), np.asarray(index)
