"""The traffic of ``sbw/Sumo-v0``: the generated route file of vehicle types and SUMO vehicles."""

from __future__ import annotations

import shutil
import tempfile
import weakref
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from envs.render import EGO_WIDTH_M
from sbw_eval.errors import ConfigFileError

EGO_TYPE = "sbw_ego_type"
"""SUMO vehicle type of the ego."""

TRAFFIC_TYPE = "sbw_traffic_type"
"""SUMO vehicle type of the generated traffic."""

EGO_MIN_GAP_M = 2.5
"""Ego ``minGap`` in SUMO [m] (``getLeader`` measures from it)."""

TRAFFIC_WINDOW_M = 800.0
"""Length of route from its start over which the traffic is spread [m]."""

TRAFFIC_SPEED_FACTOR = "normc(0.9,0.1,0.6,1.2)"
"""Speed factor distribution of the traffic (times the lane speed limit)."""


def _route_edge_lengths(net_file: Path, edges: Sequence[str]) -> dict[str, float]:
    """Length of the first lane of each route edge, from the network XML [m]."""
    wanted = set(edges)
    out: dict[str, float] = {}
    try:
        for _, elem in ET.iterparse(net_file, events=("end",)):
            if elem.tag == "edge":
                eid = elem.get("id", "")
                lane = elem.find("lane")
                if eid in wanted and lane is not None:
                    out[eid] = float(lane.get("length", "0"))
                elem.clear()
            elif elem.tag in ("junction", "connection", "tlLogic"):
                elem.clear()
    except (ET.ParseError, ValueError) as err:
        raise ConfigFileError(str(net_file), f"cannot read its edges: {err}") from None
    missing = [e for e in edges if e not in out]
    if missing:
        raise ConfigFileError(str(net_file), f"has no edge(s) {missing} of the route")
    return out


def write_traffic(
    path: Path, net_file: Path, route_edges: Sequence[str], vehicles: int, depart_s: float,
    ego_length_m: float,
) -> Path:  # fmt: skip
    """Write the generated route file: vehicle types and the traffic vehicles; its path.

    Parameters
    ----------
    path
        File to write.
    net_file
        The network (for the route edges' lengths).
    route_edges
        The ego's route; each traffic vehicle drives its rest from its start edge.
    vehicles
        Number of traffic vehicles.
    depart_s
        Their departure time (one traffic step after the ego) [s].
    ego_length_m
        Length of the ego's vehicle type [m].
    """
    lines = [
        "<routes>",
        f'    <vType id="{EGO_TYPE}" length="{ego_length_m:.3f}" width="{EGO_WIDTH_M}" '
        f'minGap="{EGO_MIN_GAP_M}" accel="3.0" decel="8.0" emergencyDecel="9.0" '
        'maxSpeed="70" speedFactor="1" speedDev="0" color="1,0,0"/>',
        f'    <vType id="{TRAFFIC_TYPE}" length="4.5" width="1.8" minGap="2.5" '
        f'speedFactor="{TRAFFIC_SPEED_FACTOR}"/>',
    ]
    if vehicles:
        lengths = _route_edge_lengths(net_file, route_edges)
        starts = traffic_start_edges(vehicles, [lengths[e] for e in route_edges])
        for i, k in enumerate(starts):
            lines.append(
                f'    <vehicle id="sbw_traffic_{i}" type="{TRAFFIC_TYPE}" '
                f'depart="{depart_s:.6g}" departLane="random" '
                'departPos="random_free" departSpeed="max">'
                f'<route edges="{" ".join(route_edges[k:])}"/></vehicle>'
            )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


class TrafficFile:
    """The generated route file of an env, in a temporary folder of its own.

    Written at construction (:func:`write_traffic`), written again by
    :meth:`ensure` if the folder was cleaned up under the env; the folder goes
    with the object.

    Parameters
    ----------
    net_file, route_edges, vehicles, depart_s, ego_length_m
        As :func:`write_traffic`.
    """

    def __init__(
        self, net_file: Path, route_edges: Sequence[str], vehicles: int, depart_s: float,
        ego_length_m: float,
    ) -> None:  # fmt: skip
        self.folder = Path(tempfile.mkdtemp(prefix="sbw-sumo-"))
        weakref.finalize(self, shutil.rmtree, self.folder, True)
        self.path = self.folder / "sbw_traffic.rou.xml"
        self._args = (net_file, tuple(route_edges), vehicles, depart_s, ego_length_m)
        self.ensure()

    def ensure(self) -> Path:
        """The file, written again if it is gone."""
        if not self.path.exists():
            self.folder.mkdir(parents=True, exist_ok=True)
            write_traffic(self.path, *self._args)
        return self.path


def traffic_start_edges(vehicles: int, lengths_m: Sequence[float]) -> list[int]:
    """Start edge of each traffic vehicle: spread over the first part of the route.

    Edges get vehicles in proportion to their length within
    :data:`TRAFFIC_WINDOW_M` of the route start (largest remainders).
    """
    begin = np.concatenate(([0.0], np.cumsum(lengths_m)[:-1]))
    share = np.clip(TRAFFIC_WINDOW_M - begin, 0.0, np.asarray(lengths_m))
    if share.sum() <= 0.0:
        share = np.asarray(lengths_m, dtype=float)
    quota = vehicles * share / share.sum()
    count = np.floor(quota).astype(int)
    for k in np.argsort(-(quota - count))[: vehicles - int(count.sum())]:
        count[k] += 1
    return [k for k, n in enumerate(count) for _ in range(n)]
