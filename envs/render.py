"""The one top-view renderer of the environments (``render_mode = "rgb_array"``).

Every env draws the same picture: lanes as grey bands with dashed borders,
other vehicles as cyan boxes, the ego as a red box and its track as an orange
line, in a square window centred on the ego (matplotlib Agg, no display).
Each env only gathers its lanes and vehicles; the drawing lives here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

FRONT_OVERHANG_M = 0.9
"""Front axle to front bumper [m] (SUMO positions a vehicle by its front bumper)."""

REAR_OVERHANG_M = 1.0
"""Rear axle to rear bumper [m]."""

EGO_WIDTH_M = 1.8
"""Ego width [m] (drawn, and the ego's vehicle type in SUMO)."""

Lane = tuple[np.ndarray, float, np.ndarray]
"""A lane to draw: centre line ``(n, 2)`` [m], width [m], bounding box ``(x0, y0, x1, y1)`` [m]."""

Box = tuple[float, float, float, float, float]
"""A vehicle to draw: front x [m], front y [m], heading [rad], length [m], width [m]."""


def lane(centre_xy_m: np.ndarray, width_m: float) -> Lane:
    """A lane to draw from its centre line ``(n, 2)`` [m] and width [m]."""
    pts = np.asarray(centre_xy_m, dtype=np.float64)
    box = np.concatenate((pts.min(axis=0) - width_m, pts.max(axis=0) + width_m))
    return pts, float(width_m), box


def ego_box(pose: tuple[float, float, float], cg_to_front_m: float, cg_to_rear_m: float) -> Box:
    """The ego's drawn box from its pose ``(x [m], y [m], yaw [rad])`` at the centre of gravity.

    Parameters
    ----------
    pose
        Centre-of-gravity position [m] and yaw [rad].
    cg_to_front_m, cg_to_rear_m
        Centre of gravity to the front and rear axle [m]; the overhangs
        :data:`FRONT_OVERHANG_M` and :data:`REAR_OVERHANG_M` are added.
    """
    x, y, psi = pose
    front = cg_to_front_m + FRONT_OVERHANG_M
    length = front + cg_to_rear_m + REAR_OVERHANG_M
    return (x + front * math.cos(psi), y + front * math.sin(psi), psi, length, EGO_WIDTH_M)


def top_view(
    lanes: Sequence[Lane],
    vehicles: Sequence[Box],
    ego: Box,
    track_xy_m: np.ndarray,
    size_px: int = 320,
    window_m: float = 120.0,
) -> np.ndarray:
    """Top view around the ego as an ``(size, size, 3)`` uint8 image (matplotlib Agg).

    Parameters
    ----------
    lanes
        ``(shape (n, 2) [m], width [m], bounding box (x0, y0, x1, y1) [m])``
        per lane; those outside the window are skipped.
    vehicles
        ``(front x [m], front y [m], heading [rad], length [m], width [m])``
        per other vehicle (positioned by the front bumper, as SUMO does).
    ego
        The ego in the same form (drawn red).
    track_xy_m
        ``(n, 2)`` centre-of-gravity positions of the ego so far [m].
    size_px
        Image side [px].
    window_m
        Side of the square shown, centred on the ego [m].
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    fig = Figure(figsize=(size_px / 80, size_px / 80), dpi=80)
    ax = fig.add_axes((0, 0, 1, 1))
    cx, cy = float(track_xy_m[-1, 0]), float(track_xy_m[-1, 1])
    half = window_m / 2
    px_per_m = size_px / window_m
    pt_per_m = px_per_m * 72.0 / 80.0  # line widths are in points
    for pts, width, box in lanes:
        if box[2] < cx - half or box[0] > cx + half or box[3] < cy - half or box[1] > cy + half:
            continue
        ax.plot(pts[:, 0], pts[:, 1], color="0.45", lw=width * pt_per_m, solid_capstyle="butt")
        if len(pts) >= 2:  # lane borders: the centre line shifted by ± width / 2
            tangent = np.gradient(pts, axis=0)
            normal = np.column_stack((-tangent[:, 1], tangent[:, 0]))
            normal /= np.maximum(np.hypot(normal[:, 0], normal[:, 1]), 1e-12)[:, None]
            for side in (-0.5, 0.5):
                border = pts + side * width * normal
                ax.plot(border[:, 0], border[:, 1], color="0.9", lw=0.5, ls=(0, (4, 6)))
    for shape, color in [(b, "tab:cyan") for b in vehicles] + [(ego, "tab:red")]:
        fx, fy, heading, length, width = shape
        c, s = math.cos(heading), math.sin(heading)
        corners = np.array(
            [[0.0, -width / 2], [0.0, width / 2], [-length, width / 2], [-length, -width / 2]]
        )
        xy = np.column_stack(
            (fx + corners[:, 0] * c - corners[:, 1] * s, fy + corners[:, 0] * s + corners[:, 1] * c)
        )
        ax.add_patch(Polygon(xy, closed=True, color=color, zorder=3))
    ax.plot(track_xy_m[:, 0], track_xy_m[:, 1], color="tab:orange", lw=1.0, zorder=4)
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.set_facecolor("#3c6e3c")
    ax.set_axis_off()
    fig.patch.set_facecolor("#3c6e3c")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
