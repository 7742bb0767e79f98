"""The one polyline projection of the environments: a point onto a sampled centre line.

Every road of this package is a centre line sampled at a fixed arc-length
step with the heading at each sample (:class:`envs.road_geometry.Road`, every
SUMO :class:`envs.sumo_net.LanePath`, the blended reference of a kinked
highway-env join, :class:`envs.highway_plan.Blend`).  :func:`project_polyline`
finds the sample nearest to a point within a window around the last arc
length and projects the point onto that sample's tangent:

``s = s_k + (e_x cos ψ_k + e_y sin ψ_k)``, ``e = −e_x sin ψ_k + e_y cos ψ_k``
(left +), with ``(e_x, e_y)`` the point minus sample ``k``.

What happens at the ends of the polyline is the caller's choice
(``clamp``), since the right answer differs:

* ``clamp=False`` — a window that holds no sample (the hint further than
  the half window beyond an end) raises ``ValueError``: the own road is
  longer than any episode on it, so a car there is a bug;
* ``clamp=True`` — the window is moved onto the nearest two samples: a SUMO
  lane path or a blend ends where the next one begins, and the car is
  projected onto the nearer end's tangent (``s`` beyond the end, as an
  extrapolation), which callers use to tell that it has left that path.

Compiled without fast-math (:func:`envs.ego.exact_njit`): the very numbers
the former per-env versions gave.
"""

from __future__ import annotations

import numpy as np

from envs.ego import exact_njit


@exact_njit
def nearest_sample(x_m: float, y_m: float, xs: np.ndarray, ys: np.ndarray, k0: int, k1: int) -> int:
    """Index of the polyline sample in ``[k0, k1)`` nearest to ``(x_m, y_m)``.

    The first minimum of the squared distance, or the first NaN, as
    ``numpy.argmin`` picks it.
    """
    k = k0
    best = np.inf
    for i in range(k0, k1):
        dx = x_m - xs[i]
        dy = y_m - ys[i]
        d2 = dx * dx + dy * dy
        if d2 != d2:
            return i
        if i == k0 or d2 < best:
            best = d2
            k = i
    return k


@exact_njit
def sample_window(
    s_hint_m: float, n: int, step_m: float, half_window_m: float, clamp: bool
) -> tuple[int, int]:
    """Samples ``[k0, k1)`` within ``±half_window_m`` of ``s_hint_m`` on ``n`` samples.

    Raises
    ------
    ValueError
        The hint is not finite; or, with ``clamp=False``, no sample lies in
        the window (with ``clamp=True`` it holds at least the last two).
    """
    if not np.isfinite(s_hint_m):
        raise ValueError("the arc-length hint is not finite")
    k0 = max(0, int((s_hint_m - half_window_m) / step_m))
    k1 = min(n, int((s_hint_m + half_window_m) / step_m) + 2)
    if clamp:
        k0 = min(k0, n - 2)
        k1 = max(k1, k0 + 2)
    elif k1 <= k0:
        raise ValueError("no polyline sample within the projection window of the hint")
    return k0, k1


@exact_njit
def project_polyline(
    x_m: float,
    y_m: float,
    s_hint_m: float,
    s: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    psis: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    step_m: float,
    half_window_m: float,
    clamp: bool,
) -> tuple[float, float, float]:
    """Arc length [m], lateral offset (left +) [m] and heading [rad] of a point on a polyline.

    Parameters
    ----------
    x_m, y_m
        The point [m].
    s_hint_m
        Arc length near which to search (the last one) [m].
    s, xs, ys, psis, cos, sin
        The samples: arc length ``s_k = k · step_m``, position, heading and
        its cosine and sine.
    step_m
        Sampling step of the polyline [m].
    half_window_m
        Half-length of the stretch searched around the hint [m].
    clamp
        What to do beyond the ends (module docstring): ``True`` projects on
        the nearest end's samples, ``False`` raises.

    Raises
    ------
    ValueError
        :func:`sample_window`'s.
    """
    k0, k1 = sample_window(s_hint_m, s.shape[0], step_m, half_window_m, clamp)
    k = nearest_sample(x_m, y_m, xs, ys, k0, k1)
    c, sn = cos[k], sin[k]
    ex, ey = x_m - xs[k], y_m - ys[k]
    along = ex * c + ey * sn
    return s[k] + along, -ex * sn + ey * c, psis[k]


@exact_njit
def cos_sin(psi: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> None:
    """``cos`` and ``sin`` of every heading, written in place (libm's, one by one)."""
    for k in range(psi.shape[0]):
        cos[k] = np.cos(psi[k])
        sin[k] = np.sin(psi[k])


def tangents(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cos ψ, sin ψ)`` of the headings of a polyline, for :func:`project_polyline`."""
    cos, sin = np.empty_like(psi), np.empty_like(psi)
    cos_sin(np.ascontiguousarray(psi, dtype=np.float64), cos, sin)
    return cos, sin
