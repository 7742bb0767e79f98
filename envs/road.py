"""The road interface of the environments: what an env asks of the road under its car.

The three environments drive the SBW car on three kinds of road — the own
road of ``sbw/Road-v0`` (:class:`envs.road_geometry.Road`), one lane of a
SUMO route (:class:`envs.sumo_net.LanePath`) and the ego's plan of lanes in a
highway-env scene (:class:`envs.highway_plan.PlanReference`) — and ask the
same three things of each, along its *station* (arc length along the path):

* where the car is: :meth:`RoadPath.project` of a point (the centre of
  gravity; the front axle follows ``a`` ahead of it) to station, lateral
  offset and path heading; the own road and SUMO's lanes do it with the one
  polyline projection :func:`envs.projection.project_polyline`;
* the curvature ahead (:meth:`RoadPath.curvature_at`), for the observation's
  preview and the cruise controller's curve speed;
* the friction under a station (:meth:`RoadPath.mu_at`), which the env
  writes per 1 ms sample under the front axle into the kernel's ``I_MU``
  input (:attr:`envs.ego.SbwEgo.mu_column`).

The decision around it — the Gymnasium ``step``, the kernel run, the end of
an episode — is the template :class:`envs.template.SbwEnvBase`.

Frames: ISO (x forward, y left, heading counter-clockwise), lateral offset
left +.  The highway plan works in highway-env's frame (y down) inside and
converts at this interface.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class RoadPath(Protocol):
    """A path the SBW car follows, by station (arc length) [m]."""

    @property
    def length_m(self) -> float:
        """Length of the path known so far [m] (``inf`` for one extended on demand)."""
        ...

    def project(self, x_m: float, y_m: float, s_hint_m: float) -> tuple[float, float, float]:
        """``(station [m], lateral offset, left + [m], path heading [rad])`` of a point.

        ``s_hint_m`` is the last station (the search starts there).
        """
        ...

    def curvature_at(self, s_m: float) -> float:
        """Path curvature at a station, left + [1/m] (0 beyond the path)."""
        ...

    def mu_at(self, s_m: float) -> float:
        """Tyre-road friction at a station [-]."""
        ...
