"""Friction of a SUMO route: which μ each edge gets, and the label ``info["surface"]`` shows.

:class:`RouteFriction` reads ``surfaces`` of :class:`envs.sumo_env.SbwSumoEnv`
(a surface for the whole route, or per route edge a name, a μ or a named
surface with a measured μ, ``"network"`` keeping an edge's own), fills in
a default surface where a network writes no friction, and labels the μ read
back from SUMO.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from envs.sumo_net import LANE_FRICTION_RANGE, lane_frictions
from sbw_eval.errors import ParameterError
from sbw_eval.surfaces import NETWORK_SURFACE, SURFACE_MU, surface_mu
from sbw_eval.validation import in_range

SurfacesArg = str | Sequence[str | float | tuple[str, float]] | None
"""``surfaces`` of :class:`SbwSumoEnv`: a name for the whole route, or one entry per edge."""


def _surface_entry(entry: str | float | tuple[str, float]) -> tuple[float, str]:
    """``(μ, label)`` of one ``surfaces`` entry: a name, a μ, or ``(name, measured μ)``.

    Raises
    ------
    ParameterError
        An unknown name, or a μ outside :data:`envs.sumo_net.LANE_FRICTION_RANGE`.
    """
    low, high = LANE_FRICTION_RANGE
    if isinstance(entry, str):
        return surface_mu(entry), entry
    if isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], str):
        surface_mu(entry[0])
        return in_range("mu", entry[1], low, high, low_open=True), entry[0]
    if isinstance(entry, bool) or not isinstance(entry, (int, float)):
        raise ParameterError("surface", f"must be a surface name, a μ or (name, μ), got {entry!r}")
    mu = in_range("mu", float(entry), low, high, low_open=True)
    return mu, f"μ={mu:.2f}"


def surface_name(mu: float) -> str:
    """Name of the surface of :data:`SURFACE_MU` with friction ``mu``, else ``"custom"``."""
    for name, value in SURFACE_MU.items():
        if abs(value - mu) < 1e-6:
            return name
    return "custom"


class RouteFriction:
    """μ per route edge from ``surfaces``, and the label of each μ read back.

    Parameters
    ----------
    net_file
        The network.
    route_edges
        Edge ids of the ego's route.
    surfaces
        See :class:`envs.sumo_env.SbwSumoEnv`.
    default_surface
        With ``surfaces=None``: the surface of route edges whose lanes carry
        no ``friction`` in the network.
    shipped
        Whether the network is the shipped one (its lanes carry catalogue
        surfaces, labelled by name).

    Attributes
    ----------
    surfaces
        μ per route edge (``None`` entries: the network's own), or ``None``.
    source
        Where the friction comes from.
    """

    def __init__(
        self, net_file: Path, route_edges: Sequence[str], surfaces: SurfacesArg,
        default_surface: str, *, shipped: bool = False,
    ) -> None:  # fmt: skip
        self.net_file, self.route_edges, self.shipped = net_file, tuple(route_edges), shipped
        self._edge_labels: dict[str, str] = {}  # info["surface"] of edges set here
        self._labels: dict[tuple[str, float], str] = {}  # labels of (lane, μ) seen
        self.surfaces: tuple[float | None, ...] | None = self._check_surfaces(surfaces)
        kept = [] if self.surfaces is None else [
            e for e, mu in zip(self.route_edges, self.surfaces, strict=True) if mu is None
        ]  # fmt: skip
        if self.surfaces is None:
            self.source = "network"
        elif kept:
            self.source = f"surfaces; the network's own friction on edges {kept}"
        else:
            self.source = "surfaces"
        if self.surfaces is None:
            self._default_friction(default_surface)

    def _default_friction(self, default_surface: str) -> None:
        """Give route edges whose lanes carry no friction the default surface (and say so)."""
        mu = surface_mu(default_surface)
        lanes = lane_frictions(self.net_file)
        per_edge: list[float | None] = []
        for edge in self.route_edges:
            values = [v for lane, v in lanes.items() if lane.rsplit("_", 1)[0] == edge]
            per_edge.append(mu if values and all(v is None for v in values) else None)
        if any(v is not None for v in per_edge):
            self.surfaces = tuple(per_edge)
            for edge, v in zip(self.route_edges, per_edge, strict=True):
                if v is not None:
                    self._edge_labels[edge] = default_surface
            bare = [e for e, v in zip(self.route_edges, per_edge, strict=True) if v is not None]
            self.source = (
                f"default surface {default_surface!r} (mu {mu:g}) on route edges without "
                f"lane friction in the network: {bare}"
            )

    def _check_surfaces(self, surfaces: SurfacesArg) -> tuple[float | None, ...] | None:
        """μ per route edge; ``None`` where the network's own lane friction stays.

        Fills :attr:`_edge_labels` with the ``info["surface"]`` label of each
        edge whose friction is set here.
        """
        if surfaces is None or surfaces == NETWORK_SURFACE:
            return None
        if isinstance(surfaces, str):
            mu = surface_mu(surfaces)
            self._edge_labels = dict.fromkeys(self.route_edges, surfaces)
            return (mu,) * len(self.route_edges)
        entries = list(surfaces)
        if len(entries) != len(self.route_edges):
            raise ParameterError(
                "surfaces",
                f"must name one surface per route edge ({len(self.route_edges)}: "
                f"{list(self.route_edges)}), got {len(entries)}",
            )
        out: list[float | None] = []
        for k, (edge, entry) in enumerate(zip(self.route_edges, entries, strict=True)):
            if entry == NETWORK_SURFACE:
                out.append(None)  # this edge keeps the network's friction
                continue
            try:
                mu, label = _surface_entry(entry)
            except ParameterError as err:
                raise ParameterError(f"surfaces[{k}]", err.message) from None
            out.append(mu)
            self._edge_labels[edge] = label
        return tuple(out)

    def label(self, lane_id: str, mu: float) -> str:
        """``info["surface"]`` of friction ``mu`` read on a lane.

        An edge set by ``surfaces`` (or the default surface): its surface name.
        The network's own friction: on the shipped network (written from the
        catalogue of :data:`SURFACE_MU`) the surface of that μ; on a user's
        network its μ, ``"net μ=0.30"`` (a catalogue name would claim a
        surface the network does not say it has).
        """
        key = (lane_id, mu)
        label = self._labels.get(key)
        if label is None:
            label = self._edge_labels.get(lane_id.rsplit("_", 1)[0])
            if label is None:
                if self.shipped:
                    label = surface_name(mu)
                else:
                    label = f"net μ={mu:.2f}"
            self._labels[key] = label
        return label
