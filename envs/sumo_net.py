"""SUMO networks of ``sbw/Sumo-v0``: building, validating, and the route's lanes.

Three jobs, each for the environment of :mod:`envs.sumo_env`:

* **building** — a :class:`NetworkSpec` (straight and curved sections, one
  edge each, a surface per edge or per lane) is written as SUMO *plain*
  node/edge/route files (curves as the edge ``shape``, friction as the lane
  ``friction`` attribute, ``<lane index="0" friction="0.5"/>``) and turned
  into a ``.net.xml`` by ``netconvert`` (:func:`build_network`;
  ``tools/make_sumo_networks.py`` regenerates the shipped files in
  ``envs/networks/``);
* **validating** — a malformed network segfaults ``libsumo.start`` and with
  it the Python process, so every network is first loaded by the ``sumo``
  binary in a subprocess (:func:`validate_network`), and a failure becomes a
  :class:`~sbw_eval.errors.ConfigFileError` naming the file;
* **the route's lanes** — :class:`LanePath` follows one lane of the route
  through the network, edge lanes and the junction-internal lanes between
  them, as a resampled centre line with heading and curvature, and tells
  which SUMO lane lies at each arc length (to read its friction back from
  SUMO); :class:`LanePathSet` packs the route's paths side by side for the
  compiled lookups of a decision (:func:`front_axle_inputs` before the
  kernel runs, :func:`place_and_observe` after it).

Frames: SUMO's network coordinates are x east, y north, the ISO world frame
of :class:`envs.ego.SbwEgo`; headings here are counter-clockwise from +x.
Lane index 0 is the rightmost lane (SUMO's convention).

The shipped default network (``envs/networks/default.*``, 3 lanes of 3.5 m,
100 km/h limit, one way, nodes ``n0`` … ``n7``, route ``route``):

| edge | length [m] | geometry | friction (lane 0 / 1 / 2) |
|---|---|---|---|
| e0 | 600 | straight | dry 0.85 |
| e1 | 400 | left curve, R 400 m | dry 0.85 |
| e2 | 400 | straight | wet 0.5 |
| e3 | 400 | right curve, R 300 m | wet 0.5 |
| e4 | 400 | straight | wet 0.5 / dry 0.85 / dry 0.85 |
| e5 | 400 | left curve, R 500 m | snow 0.3 |
| e6 | 400 | straight | dry 0.85 |

Junction-internal lanes: ``netconvert`` gives them a friction interpolated
between the lanes they join (e.g. 0.68 between 0.85 and 0.5) — a value
nobody specified.  With ``junction_mu="entering"`` (the default) an
internal lane takes the friction of the normal lane it leads into, so the
surface changes in one step where the junction begins; ``"sumo"`` reads the
internal lane's own value (netconvert's interpolation, or whatever
``lane.setFriction`` put there).
"""

from __future__ import annotations

import bisect
import contextlib
import hashlib
import io
import math
import os
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.blend import VERTEX_DEVIATION_SHARE, blend_vertices
from envs.ego import (
    OBS_HIGH64,
    OBS_LOW64,
    exact_njit,
    front_axle_arc_m,
    observation_vector,
)
from envs.longitudinal import curve_lat_acc_mps2
from envs.projection import project_polyline
from sbw_eval.errors import ConfigFileError, ParameterError, SimulationError
from sbw_eval.stack.vehicle import S_PSI, S_X, S_Y
from sbw_eval.surfaces import surface_mu
from sbw_eval.validation import in_range, positive_int

NETWORK_DIR = Path(__file__).resolve().parent / "networks"
"""Folder of the shipped networks."""

DEFAULT_NET_FILE = NETWORK_DIR / "default.net.xml"
"""The shipped default network (built by ``tools/make_sumo_networks.py``)."""

DEFAULT_ROUTE_FILE = NETWORK_DIR / "default.rou.xml"
"""The route of the shipped default network (route id :data:`ROUTE_ID`)."""

ROUTE_ID = "route"
"""Id of the route written by :func:`write_plain_files`."""

PATH_STEP_M = 0.5
"""Resampling step of a lane path's centre line [m]."""

PROJECT_WINDOW_M = 10.0
"""Half-length of the stretch of a lane path searched around the last arc length [m]."""

CLAMP_ENDS = True
"""Edge handling of the lane paths' projection (:func:`envs.projection.project_polyline`):
beyond a path's end the car is projected on its last samples (``s`` outside
``[0, length]``), which :meth:`LanePathSet.locate` reads as "not along this path"."""

CURVATURE_WINDOW_M = 10.0
"""Length over which a lane path's curvature is averaged [m] (polyline kinks)."""

SHAPE_STEP_M = 5.0
"""Spacing of the shape points of a curved edge in the plain edge file [m]."""

JUNCTION_MU = ("entering", "sumo")
"""Accepted values of ``junction_mu`` (see the module docstring)."""

VALIDATE_TIMEOUT_S = 120.0
"""Time allowed to the ``sumo`` subprocess that checks a network [s]."""

LANE_FRICTION_RANGE = (0.0, 1.5)
"""Accepted lane ``friction`` of a network, ``(low, high]`` [-]: the range of a
scenario's ``mu`` (0 and below is no road, above 1.5 no tyre on a road)."""


# --------------------------------------------------------------------------- building
@dataclass(frozen=True, kw_only=True)
class NetworkSpec:
    """A one-way road of straight and curved edges with friction per lane.

    Attributes
    ----------
    sections
        ``(length_m, curvature_1pm)`` per edge, left curves > 0: length in
        (0, 10 km], ``|curvature| ≤ 0.05`` [m, 1/m].
    surfaces
        Per edge, one surface name of :data:`sbw_eval.surfaces.SURFACE_MU`
        for all its lanes, or a tuple of ``lanes`` names (index 0 = rightmost).
    lanes
        Lanes per edge, 1 … 6.
    lane_width_m
        Lane width [m], 2.5 … 5.
    speed_limit_mps
        Speed limit of every lane [m/s], (0, 70]; SUMO traffic drives at it
        times its speed factor.
    """

    sections: tuple[tuple[float, float], ...] = (
        (600.0, 0.0), (400.0, 1 / 400), (400.0, 0.0), (400.0, -1 / 300), (400.0, 0.0),
        (400.0, 1 / 500), (400.0, 0.0),
    )  # fmt: skip
    surfaces: tuple[str | tuple[str, ...], ...] = (
        "dry", "dry", "wet", "wet", ("wet", "dry", "dry"), "snow", "dry",
    )  # fmt: skip
    lanes: int = 3
    lane_width_m: float = 3.5
    speed_limit_mps: float = 100.0 / 3.6

    def __post_init__(self) -> None:
        if not self.sections:
            raise ParameterError("sections", "must hold at least one (length_m, curvature_1pm)")
        for k, (length, curv) in enumerate(self.sections):
            in_range(f"sections[{k}].length_m", length, 0.0, 1e4, low_open=True)
            in_range(f"sections[{k}].curvature_1pm", curv, -0.05, 0.05)
        positive_int("lanes", self.lanes, 1, 6)
        in_range("lane_width_m", self.lane_width_m, 2.5, 5.0)
        in_range("speed_limit_mps", self.speed_limit_mps, 0.0, 70.0, low_open=True)
        if len(self.surfaces) != len(self.sections):
            raise ParameterError(
                "surfaces",
                f"must name one surface per section ({len(self.sections)}), "
                f"got {len(self.surfaces)}",
            )
        for k, _ in enumerate(self.surfaces):
            self.lane_mu(k)

    @property
    def length_m(self) -> float:
        """Length of the road's centre line [m]."""
        return float(sum(length for length, _ in self.sections))

    @property
    def edge_ids(self) -> tuple[str, ...]:
        """Edge ids in route order (``e0``, ``e1``, …)."""
        return tuple(f"e{k}" for k in range(len(self.sections)))

    def lane_mu(self, edge: int) -> tuple[float, ...]:
        """Friction per lane of edge ``edge`` (index 0 = rightmost) [-]."""
        entry = self.surfaces[edge]
        names = (entry,) * self.lanes if isinstance(entry, str) else tuple(entry)
        if len(names) != self.lanes:
            raise ParameterError(
                f"surfaces[{edge}]", f"must name {self.lanes} lane surfaces, got {len(names)}"
            )
        out = []
        for j, name in enumerate(names):
            try:
                out.append(surface_mu(name))
            except ParameterError as err:
                raise ParameterError(f"surfaces[{edge}][{j}]", str(err)) from None
        return tuple(out)


def centre_line(spec: NetworkSpec) -> list[np.ndarray]:
    """Shape points of each edge's centre line, ``(n, 2)`` arrays [m].

    The road starts at the origin heading east; a section of curvature ``κ``
    is an arc of radius ``1/κ`` sampled every :data:`SHAPE_STEP_M` (a
    straight needs only its end points).  Consecutive edges share their end
    point (the node).
    """
    x, y, psi = 0.0, 0.0, 0.0
    shapes = []
    for length, curv in spec.sections:
        n = 2 if curv == 0.0 else max(2, int(np.ceil(length / SHAPE_STEP_M)) + 1)
        s = np.linspace(0.0, length, n)
        if curv == 0.0:
            px, py = x + s * np.cos(psi), y + s * np.sin(psi)
        else:
            px = x + (np.sin(psi + curv * s) - np.sin(psi)) / curv
            py = y - (np.cos(psi + curv * s) - np.cos(psi)) / curv
        shapes.append(np.column_stack((px, py)))
        x, y, psi = float(px[-1]), float(py[-1]), psi + curv * length
    return shapes


def _xy(points: np.ndarray) -> str:
    return " ".join(f"{px:.3f},{py:.3f}" for px, py in points)


def write_plain_files(
    spec: NetworkSpec, folder: str | Path, name: str = "default"
) -> tuple[Path, Path, Path]:
    """Write the plain node, edge and route files of a network.

    Parameters
    ----------
    spec
        The road.
    folder
        Output folder (created if missing).
    name
        File stem: ``NAME.nod.xml``, ``NAME.edg.xml``, ``NAME.rou.xml``.

    Returns
    -------
    tuple of Path
        The node, edge and route files.  The route file holds the route
        :data:`ROUTE_ID` over all edges and no vehicles.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    shapes = centre_line(spec)
    nodes = [shapes[0][0]] + [shape[-1] for shape in shapes]
    nod = ["<nodes>"]
    nod += [
        f'    <node id="n{k}" x="{px:.3f}" y="{py:.3f}" type="priority"/>'
        for k, (px, py) in enumerate(nodes)
    ]
    nod.append("</nodes>")
    edg = ["<edges>"]
    for k, (edge_id, shape) in enumerate(zip(spec.edge_ids, shapes, strict=True)):
        length, curv = spec.sections[k]
        edg.append(
            f"    <!-- {length:g} m, curvature {curv:.6g} 1/m, surfaces {spec.surfaces[k]!r} -->"
        )
        edg.append(
            f'    <edge id="{edge_id}" from="n{k}" to="n{k + 1}" numLanes="{spec.lanes}" '
            f'speed="{spec.speed_limit_mps:.4f}" width="{spec.lane_width_m:g}" '
            f'spreadType="center" shape="{_xy(shape)}">'
        )
        edg += [
            f'        <lane index="{j}" friction="{mu:g}"/>' for j, mu in enumerate(spec.lane_mu(k))
        ]
        edg.append("    </edge>")
    edg.append("</edges>")
    rou = [
        "<routes>",
        f'    <route id="{ROUTE_ID}" edges="{" ".join(spec.edge_ids)}"/>',
        "</routes>",
    ]
    paths = (out / f"{name}.nod.xml", out / f"{name}.edg.xml", out / f"{name}.rou.xml")
    for path, lines in zip(paths, (nod, edg, rou), strict=True):
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return paths


def sumo_binary(name: str = "sumo") -> str:
    """Path of a SUMO executable (``sumo``, ``netconvert``) of the ``eclipse-sumo`` wheel.

    Falls back to ``$SUMO_HOME/bin`` and then to the bare name (``PATH``).
    """
    try:
        import sumo  # the eclipse-sumo wheel

        home: str | None = sumo.SUMO_HOME
    except ImportError:  # pragma: no cover - the wheel is a dependency
        home = os.environ.get("SUMO_HOME")
    if home:
        path = Path(home) / "bin" / name
        if path.exists():
            return str(path)
    return name


def build_network(
    spec: NetworkSpec, folder: str | Path, name: str = "default"
) -> tuple[Path, Path]:
    """Write the plain files of ``spec`` and run ``netconvert`` on them.

    Returns
    -------
    tuple of Path
        The ``NAME.net.xml`` network and the ``NAME.rou.xml`` route file.

    Raises
    ------
    SimulationError
        ``netconvert`` failed (its error output is in the message).
    """
    nod, edg, rou = write_plain_files(spec, folder, name)
    net = Path(folder) / f"{name}.net.xml"
    cmd = [
        sumo_binary("netconvert"), "--node-files", nod.name, "--edge-files", edg.name,
        "--output-file", net.name, "--no-turnarounds", "true", "--offset.disable-normalization",
        "true", "--output.street-names", "false", "--no-warnings", "true",
    ]  # fmt: skip
    # relative names, run in the folder: the configuration netconvert writes into the
    # header of the network then holds no machine-specific paths
    proc = subprocess.run(
        cmd, capture_output=True, text=True, check=False, timeout=300, cwd=net.parent
    )
    if proc.returncode != 0:
        raise SimulationError(f"netconvert failed on {edg}: {proc.stderr.strip()[-2000:]}")
    return net, rou


# --------------------------------------------------------------------------- validation
def existing_file(path: str | Path, what: str) -> Path:
    """``path`` as a resolved :class:`Path`; raises if it is not a readable file.

    Raises
    ------
    ConfigFileError
        Missing, a folder, or unreadable (the message says which ``what``).
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ConfigFileError(str(path), f"{what} does not exist or is not a file")
    if not os.access(p, os.R_OK):
        raise ConfigFileError(str(path), f"{what} is not readable")
    return p.resolve()


_VALIDATED: set[str] = set()
"""Keys of the (file set, contents) combinations that already loaded cleanly."""


def _digest(paths: Sequence[Path]) -> str:
    h = hashlib.sha1(usedforsecurity=False)
    for p in paths:
        data = p.read_bytes()
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


def _load_in_subprocess(net_file: Path, route_files: Sequence[Path]) -> tuple[int, str]:
    cmd = [
        sumo_binary("sumo"), "--net-file", str(net_file), "--begin", "0", "--end", "0",
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    ]  # fmt: skip
    if route_files:
        cmd += ["--route-files", ",".join(str(p) for p in route_files)]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, check=False, timeout=VALIDATE_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return -1, f"sumo did not finish loading within {VALIDATE_TIMEOUT_S:g} s"
    return proc.returncode, (proc.stderr + proc.stdout).strip()


def _failure(rc: int, text: str) -> str:
    reason = " ".join(line for line in text.splitlines() if "rror" in line) or text
    if rc < 0 or rc >= 128:
        crash = (
            f"sumo crashed (signal {-rc if rc < 0 else rc - 128}) loading it: the file is "
            "malformed (libsumo would have crashed this process)"
        )
        return f"{crash}; {reason[-1000:]}" if reason else crash
    return f"SUMO cannot load it (exit {rc}): {reason[-1000:]}"


def lane_frictions(net_file: str | Path) -> dict[str, float | None]:
    """Friction of every lane of a network, checked (``None``: no ``friction`` attribute).

    Parameters
    ----------
    net_file
        The ``.net.xml`` file.

    Raises
    ------
    ConfigFileError
        The file is not XML, or a lane's friction is not a finite number in
        :data:`LANE_FRICTION_RANGE` (the message names the lane).
    """
    low, high = LANE_FRICTION_RANGE
    try:
        root = ET.parse(net_file).getroot()
    except (ET.ParseError, OSError) as err:
        raise ConfigFileError(str(net_file), f"is not a readable XML network: {err}") from None
    out: dict[str, float | None] = {}
    for lane in root.iter("lane"):
        lane_id = lane.get("id", "?")
        text = lane.get("friction")
        if text is None:
            out[lane_id] = None
            continue
        try:
            mu = float(text)
        except ValueError:
            mu = float("nan")
        if not (np.isfinite(mu) and low < mu <= high):
            raise ConfigFileError(
                str(net_file),
                f"lane {lane_id!r}: friction must be a finite number in ({low:g}, {high:g}], "
                f"got {text!r}",
            )
        out[lane_id] = mu
    return out


def validate_network(net_file: str | Path, route_files: Sequence[str | Path] = ()) -> None:
    """Load a network (and route files) with the ``sumo`` binary in a subprocess.

    A malformed network crashes SUMO (segmentation fault), which in-process
    ``libsumo`` would do to the caller; in a subprocess it only fails the
    check.  Every lane friction is then checked (:func:`lane_frictions`).
    Combinations that loaded once are remembered by content.

    Parameters
    ----------
    net_file
        The ``.net.xml`` file.
    route_files
        Route files to load with it.

    Raises
    ------
    ConfigFileError
        A file is missing, or SUMO cannot load it, or a lane friction is
        not finite or outside :data:`LANE_FRICTION_RANGE`; the path is the
        network when the network alone fails, else the route files.
    """
    net = existing_file(net_file, "SUMO network file")
    routes = [existing_file(r, "SUMO route file") for r in route_files]
    key = _digest([net, *routes])
    if key in _VALIDATED:
        return
    rc, text = _load_in_subprocess(net, routes)
    if rc != 0:
        net_rc, net_text = _load_in_subprocess(net, ()) if routes else (rc, text)
        if net_rc != 0:
            raise ConfigFileError(str(net_file), _failure(net_rc, net_text))
        names = ", ".join(str(r) for r in route_files)
        raise ConfigFileError(names, _failure(rc, text))
    lane_frictions(net)
    _VALIDATED.add(key)


def read_route(route_file: str | Path, route_id: str | None = None) -> tuple[str, tuple[str, ...]]:
    """Id and edges of a ``<route id=… edges=…/>`` of a route file.

    Parameters
    ----------
    route_file
        SUMO route file.
    route_id
        The route to take; ``None`` takes the first top-level route.

    Raises
    ------
    ConfigFileError
        Missing or not XML, no such route, or a route without edges.
    """
    path = existing_file(route_file, "SUMO route file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ConfigFileError(str(route_file), f"is not valid XML: {err}") from None
    routes = [r for r in root.findall("route") if r.get("id")]
    if route_id is not None:
        routes = [r for r in routes if r.get("id") == route_id]
    if not routes:
        which = f"id {route_id!r}" if route_id is not None else "an id"
        raise ConfigFileError(str(route_file), f"holds no top-level <route> with {which}")
    edges = tuple((routes[0].get("edges") or "").split())
    if not edges:
        raise ConfigFileError(str(route_file), f"route {routes[0].get('id')!r} has no edges")
    return str(routes[0].get("id")), edges


# --------------------------------------------------------------------------- lane paths
_LIBSUMO: list[Any] = []


PYARROW_NOTICE = ("Warning! pyarrow is installed with version", " Try to uninstall pyarrow")
"""Lines libsumo prints at import when the installed pyarrow is not the libarrow it was built with.

Silenced, for this reason: libsumo links libarrow only for SUMO's own Parquet
outputs (``--fcd-output`` and friends with a ``.parquet`` name), which this
project never asks SUMO for; the project's tables are written by pyarrow
itself.  (libsumo's own switch, ``LIBSUMO_AS_TRACI=quiet``, would also make
``import traci`` load libsumo, which the TraCI fallback must not.)"""


def libsumo_module() -> Any:
    """The libsumo module, imported once, without its pyarrow notice (:data:`PYARROW_NOTICE`).

    libsumo prints on stdout, which would corrupt the JSON the command line
    prints there: whatever else it prints goes to stderr.  Later calls return
    the module at once (the environments ask for it many times per step).
    """
    if not _LIBSUMO:
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            import libsumo
        for line in printed.getvalue().splitlines():
            if line and not line.startswith(PYARROW_NOTICE):
                print(line, file=sys.stderr)
        _LIBSUMO.append(libsumo)
    return _LIBSUMO[0]


@dataclass(frozen=True)
class LaneApi:
    """The few ``libsumo.lane`` queries a :class:`LanePath` needs (injectable for tests).

    Attributes
    ----------
    shape
        Lane id → list of ``(x, y)`` shape points [m].
    width
        Lane id → width [m].
    links
        Lane id → ``(next lane id, internal lane id or "")`` of its connections.
    """

    shape: Callable[[str], Sequence[tuple[float, float]]]
    width: Callable[[str], float]
    links: Callable[[str], Sequence[tuple[str, str]]]

    @classmethod
    def from_api(cls, sim: Any) -> LaneApi:
        """Queries of a running simulation: the ``libsumo`` module or a TraCI connection."""

        def links(lane_id: str) -> list[tuple[str, str]]:
            return [(str(lk[0]), str(lk[4])) for lk in sim.lane.getLinks(lane_id)]

        return cls(shape=sim.lane.getShape, width=sim.lane.getWidth, links=links)


def _edge_of(lane_id: str) -> str:
    return lane_id.rsplit("_", 1)[0]


def _lane_index(lane_id: str) -> int:
    return int(lane_id.rsplit("_", 1)[1])


class LanePath:
    """One lane followed along a route: centre line, heading, curvature, lanes per arc length.

    A :class:`envs.road.RoadPath`: projected with :func:`envs.projection.project_polyline`
    (ends clamped, :data:`CLAMP_ENDS`), μ read from SUMO per lane (:meth:`mu_at`).

    Parameters
    ----------
    pieces
        SUMO lane ids in driving order (normal and junction-internal lanes).
    route_index
        Per piece, the index in the route of the edge it belongs to (an
        internal piece: of the edge it leads into).
    mu_lanes
        Per piece, the lane whose friction applies there.
    api
        Lane shapes and widths.

    Attributes
    ----------
    s, x, y, psi, curvature
        Centre line resampled every :data:`PATH_STEP_M`: arc length [m],
        position [m], heading (counter-clockwise from +x, unwrapped) [rad]
        and curvature averaged over :data:`CURVATURE_WINDOW_M` (left +) [1/m].
    piece_start_m, piece_width_m
        Arc length at which each piece begins, and its width [m].
    length_m
        Length of the path [m].
    """

    def __init__(
        self,
        pieces: Sequence[str],
        route_index: Sequence[int],
        mu_lanes: Sequence[str],
        api: LaneApi,
    ) -> None:
        self.pieces = tuple(pieces)
        self.route_index = np.asarray(route_index, dtype=np.int64)
        self.mu_lanes = tuple(mu_lanes)
        self.start_lane_index = _lane_index(self.pieces[0])
        points: list[np.ndarray] = []
        starts = []
        total = 0.0
        for lane in self.pieces:
            pts = np.asarray(api.shape(lane), dtype=np.float64).reshape(-1, 2)
            if points:  # the step from the previous piece's end (0 where they meet)
                total += float(np.hypot(*(pts[0] - points[-1][-1])))
            starts.append(total)
            total += float(np.hypot(*np.diff(pts, axis=0).T).sum())
            points.append(pts)
        poly = np.vstack(points)
        arc = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))))
        keep = np.concatenate(([True], np.diff(arc) > 1e-9))
        poly, arc = poly[keep], arc[keep]
        # kinked shape points and joins blended (envs.blend); a piece starts at its
        # first shape point, which the blended line passes through
        widths = [float(api.width(lane)) for lane in self.pieces]
        blended, where = blend_vertices(poly, VERTEX_DEVIATION_SHARE * min(widths))
        self.blended_vertices = (len(blended) - len(poly)) > 0
        """Whether a kinked vertex or join of the lanes was blended."""
        if self.blended_vertices:
            first = np.cumsum([0] + [len(p) for p in points[:-1]])
            kept = (np.cumsum(keep) - 1)[first]
            poly = blended
            arc = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))))
            starts = [float(v) for v in arc[where[kept]]]
        if arc[-1] < 2 * PATH_STEP_M:
            raise SimulationError(f"lane path from {self.pieces[0]} is shorter than 1 m")
        self.piece_start_m = np.asarray(starts)
        self.piece_width_m = np.array(widths)
        n = int(arc[-1] / PATH_STEP_M) + 1
        self.s = np.arange(n) * PATH_STEP_M
        self.x = np.interp(self.s, arc, poly[:, 0])
        self.y = np.interp(self.s, arc, poly[:, 1])
        dx, dy = np.gradient(self.x), np.gradient(self.y)
        self.psi = np.unwrap(np.arctan2(dy, dx))
        raw = np.gradient(self.psi, PATH_STEP_M)
        w = max(1, round(CURVATURE_WINDOW_M / PATH_STEP_M))
        kernel = np.ones(w) / w
        padded = np.concatenate((np.full(w, raw[0]), raw, np.full(w, raw[-1])))
        self.curvature = np.convolve(padded, kernel, mode="same")[w:-w]
        self.length_m = float(self.s[-1])
        self._curv = self.curvature.tolist()
        # plain-float copies for the per-step scalar lookups (numpy scalars are slow)
        self._starts = [float(v) for v in self.piece_start_m]
        self._widths = [float(v) for v in self.piece_width_m]
        self._cos_a, self._sin_a = np.cos(self.psi), np.sin(self.psi)
        self.lane_indices = tuple(_lane_index(p) for p in self.pieces)
        """Lane index (within its edge) of every piece."""
        self.route_indices = tuple(int(i) for i in self.route_index)
        """:attr:`route_index` as plain ints."""
        self.lane_mu: Callable[[str], float] | None = None
        """Friction of a SUMO lane by id, as the simulation has it now (set by the env;
        :meth:`mu_at` reads it)."""

    # ------------------------------------------------------------------ lookups
    def piece_at(self, s_m: np.ndarray) -> np.ndarray:
        """Index of the piece at each arc length ``s`` (clamped to the path)."""
        idx = np.searchsorted(self.piece_start_m, s_m, side="right") - 1
        return np.minimum(np.maximum(idx, 0), len(self.pieces) - 1)

    def piece_index(self, s_m: float) -> int:
        """Index of the piece at one arc length ``s`` (clamped to the path)."""
        return min(max(bisect.bisect_right(self._starts, s_m) - 1, 0), len(self.pieces) - 1)

    def width_at(self, s_m: float) -> float:
        """Width of the lane at arc length ``s`` [m]."""
        return self._widths[self.piece_index(s_m)]

    def curvature_at(self, s_m: float) -> float:
        """Curvature at arc length ``s``, left + [1/m] (0 beyond the ends)."""
        if s_m < 0.0 or s_m > self.length_m:
            return 0.0
        return self._curv[min(len(self._curv) - 1, int(s_m / PATH_STEP_M))]

    def curvature_ahead(self, s_m: float, horizon_m: float) -> tuple[np.ndarray, np.ndarray]:
        """``(distance ahead ≥ 0 [m], curvature [1/m])`` of the samples in ``[s, s + horizon]``."""
        n = len(self.s)
        k0 = min(max(int(s_m / PATH_STEP_M), 0), n - 1)
        k1 = min(n, k0 + int(horizon_m / PATH_STEP_M) + 2)
        return np.maximum(self.s[k0:k1] - s_m, 0.0), self.curvature[k0:k1]

    def mu_at(self, s_m: float) -> float:
        """Friction at arc length ``s`` [-]: SUMO's for the lane whose μ applies there.

        Raises
        ------
        SimulationError
            No simulation to read from (:attr:`lane_mu` unset).
        """
        if self.lane_mu is None:
            raise SimulationError(f"lane path from {self.pieces[0]}: no simulation to read μ from")
        return self.lane_mu(self.mu_lanes[self.piece_index(s_m)])

    def point_at(self, s_m: float) -> tuple[float, float, float]:
        """``(x [m], y [m], heading [rad])`` of the centre line at ``s``."""
        k = int(np.clip(round(s_m / PATH_STEP_M), 0, len(self.s) - 1))
        c, sn = np.cos(self.psi[k]), np.sin(self.psi[k])
        ds = s_m - self.s[k]
        return float(self.x[k] + ds * c), float(self.y[k] + ds * sn), float(self.psi[k])

    def project(self, x_m: float, y_m: float, s_hint_m: float) -> tuple[float, float, float]:
        """Arc length, lateral offset (left +) [m] and heading [rad] of a point.

        Searches within ±:data:`PROJECT_WINDOW_M` of ``s_hint_m``.
        """
        s_m, offset_m, psi_rad = project_polyline(
            x_m, y_m, s_hint_m, self.s, self.x, self.y, self.psi, self._cos_a, self._sin_a,
            PATH_STEP_M, PROJECT_WINDOW_M, CLAMP_ENDS,
        )  # fmt: skip
        return s_m, offset_m, psi_rad

    def front_axle_pieces(
        self, s_front0_m: float, speeds_mps: np.ndarray, sample_time_s: float, pieces: np.ndarray
    ) -> tuple[int, int]:
        """Piece under the front axle at each sample of a decision (:meth:`piece_at`).

        The axle starts at ``s_front0_m`` and moves at ``speeds_mps``
        (:func:`envs.ego.front_axle_arc_m`); ``pieces`` (``int64``) is
        written; the first and last piece are returned.
        """
        first, last = front_pieces(
            s_front0_m, speeds_mps, sample_time_s, self.piece_start_m, pieces
        )
        return int(first), int(last)


@exact_njit
def front_pieces(
    s_front0_m: float,
    speeds_mps: np.ndarray,
    sample_time_s: float,
    piece_start_m: np.ndarray,
    pieces: np.ndarray,
) -> tuple[int, int]:
    """:meth:`LanePath.front_axle_pieces` on a path's piece starts: ``(first, last)``."""
    n = speeds_mps.shape[0]
    s_front = np.empty(n)
    front_axle_arc_m(s_front0_m, speeds_mps, sample_time_s, s_front)
    last = piece_start_m.shape[0] - 1
    for k in range(n):
        j = np.searchsorted(piece_start_m, s_front[k], side="right") - 1
        pieces[k] = min(max(j, 0), last)
    return pieces[0], pieces[n - 1]


G_S, G_X, G_Y, G_PSI, G_COS, G_SIN, G_CURV = range(7)
"""Rows of :attr:`LanePathSet.geometry`: arc length, position, heading, its cosine and
sine, curvature (:class:`LanePath`)."""
N_GEOMETRY = 7

PT_START, PT_WIDTH = range(2)
"""Rows of :attr:`LanePathSet.piece_table`: arc length at which a piece begins, its width."""
N_PIECE_TABLE = 2

(
    PL_X, PL_Y, PL_PSI, PL_LANE, PL_FRONT_LANE, PL_S, PL_OFFSET, PL_HEADING_ERR, PL_S_FRONT,
    PL_OUTSIDE, PL_LANE_PIECE, PL_FRONT_PIECE, PL_HALF_WIDTH, PL_CURV_0, PL_CURV_1, PL_CURV_2,
) = range(16)  # fmt: skip
"""Entries of a placement (:meth:`LanePathSet.place`)."""
N_PLACE = 16


class LanePathSet:
    """The lane paths of a route packed side by side, located in one compiled call.

    Parameters
    ----------
    paths
        The lane paths (:func:`route_lane_paths`).
    """

    def __init__(self, paths: Sequence[LanePath]) -> None:
        self.paths = tuple(paths)
        n = max(len(p.s) for p in self.paths)
        m = max(len(p.piece_start_m) for p in self.paths)
        self.n_samples = np.array([len(p.s) for p in self.paths], dtype=np.int64)
        self.n_pieces = np.array([len(p.piece_start_m) for p in self.paths], dtype=np.int64)
        self.length_m = np.array([p.length_m for p in self.paths])
        self.geometry = np.zeros((N_GEOMETRY, len(self.paths), n))
        """Centre lines side by side, ``(N_GEOMETRY, paths, samples)``, rows ``G_*``."""
        self.piece_table = np.zeros((N_PIECE_TABLE, len(self.paths), m))
        """Pieces side by side, ``(N_PIECE_TABLE, paths, pieces)``, rows ``PT_*``."""
        for i, p in enumerate(self.paths):
            k = len(p.s)
            for row, values in (
                (G_S, p.s), (G_X, p.x), (G_Y, p.y), (G_PSI, p.psi), (G_COS, p._cos_a),
                (G_SIN, p._sin_a), (G_CURV, p.curvature),
            ):  # fmt: skip
                self.geometry[row, i, :k] = values
            self.piece_table[PT_START, i, : len(p.piece_start_m)] = p.piece_start_m
            self.piece_table[PT_WIDTH, i, : len(p.piece_start_m)] = p.piece_width_m
        # views of the packed rows, one (paths, samples) array per quantity
        self.s, self.x, self.y = self.geometry[G_S], self.geometry[G_X], self.geometry[G_Y]
        self.psi, self.cos, self.sin = (
            self.geometry[G_PSI], self.geometry[G_COS], self.geometry[G_SIN],
        )  # fmt: skip
        self.curvature = self.geometry[G_CURV]
        self.piece_start_m = self.piece_table[PT_START]
        self.piece_width_m = self.piece_table[PT_WIDTH]
        self.sizes = np.stack((self.n_samples, self.n_pieces), axis=1)
        """``(paths, 2)``: samples and pieces of each path."""

    def locate(
        self,
        x_m: float,
        y_m: float,
        psi_rad: float,
        front_m: float,
        hints_m: np.ndarray,
        found: np.ndarray,
    ) -> tuple[int, int, float]:
        """Project the car onto every path; the lane of its centre and of its front axle.

        Parameters
        ----------
        x_m, y_m, psi_rad
            Centre of gravity and heading [m, m, rad].
        front_m
            Centre of gravity to front axle [m].
        hints_m
            Arc length per path near which to search; replaced by the new ones.
        found
            ``(paths, 3)``: written with arc length, offset and heading per
            path (:meth:`LanePath.project`).

        Returns
        -------
        tuple
            ``(lane, front lane, outside)``: the path whose centre is nearest
            to the car, the one nearest to its front axle (``s + a cos e_ψ``,
            offset ``e_y + a sin e_ψ``), both among the paths the car is
            along (within 1 m of their ends; else the nearest of all), and how
            far the car is outside the widest-reaching lane [m] (``inf`` when
            along none).
        """
        best, best_front, outside = _locate_paths(
            x_m, y_m, psi_rad, front_m, hints_m, found, self.n_samples, self.n_pieces,
            self.length_m, self.s, self.x, self.y, self.psi, self.cos, self.sin,
            self.piece_start_m, self.piece_width_m,
        )  # fmt: skip
        return int(best), int(best_front), float(outside)

    def place(
        self,
        x_m: float,
        y_m: float,
        psi_rad: float,
        front_m: float,
        speed_mps: float,
        hints_m: np.ndarray,
        found: np.ndarray,
        out: np.ndarray,
    ) -> bool:
        """Where the car is: :meth:`locate` and what follows from it, in one compiled call.

        Parameters
        ----------
        x_m, y_m, psi_rad, front_m, hints_m, found
            As in :meth:`locate`.
        speed_mps
            Speed of the car [m/s], for the curvature ahead.
        out
            :data:`N_PLACE` entries, written: the pose ``PL_X``, ``PL_Y``,
            ``PL_PSI`` (as given); ``PL_LANE`` and ``PL_FRONT_LANE``
            (the lanes of :meth:`locate`); arc length ``PL_S``, offset
            ``PL_OFFSET`` and heading error ``PL_HEADING_ERR`` (wrapped into
            [-π, π)) on the car's lane [m, m, rad]; ``PL_S_FRONT``, the front
            axle's arc length on its lane, ``s + a cos e_ψ`` [m];
            ``PL_OUTSIDE`` (as :meth:`locate`) [m]; ``PL_LANE_PIECE`` and
            ``PL_FRONT_PIECE``, the pieces under the centre of gravity and
            the front axle (:meth:`LanePath.piece_index`); ``PL_HALF_WIDTH``,
            half the width of the car's lane there [m]; ``PL_CURV_0`` …
            ``PL_CURV_2``, its curvature at the car, 1 s and 2 s ahead
            (:func:`lane_curvatures`) [1/m].

        Returns
        -------
        bool
            ``False`` when the curvature could not be looked up (a NaN
            speed); everything else is written.
        """
        done = place_car(
            x_m, y_m, psi_rad, front_m, speed_mps, hints_m, found, self.sizes, self.length_m,
            self.geometry, self.piece_table, out,
        )  # fmt: skip
        return bool(done)


@exact_njit
def _locate_paths(
    x_m: float,
    y_m: float,
    psi_rad: float,
    front_m: float,
    hints_m: np.ndarray,
    found: np.ndarray,
    n_samples: np.ndarray,
    n_pieces: np.ndarray,
    length_m: np.ndarray,
    s: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    psis: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    piece_start_m: np.ndarray,
    piece_width_m: np.ndarray,
) -> tuple[int, int, float]:
    best = best_front = -1
    best_off = best_front_off = outside = np.inf
    for i in range(hints_m.shape[0]):
        n = n_samples[i]
        si, off, hdg = project_polyline(
            x_m, y_m, hints_m[i], s[i, :n], xs[i, :n], ys[i, :n], psis[i, :n], cos[i, :n],
            sin[i, :n], PATH_STEP_M, PROJECT_WINDOW_M, CLAMP_ENDS,
        )  # fmt: skip
        hints_m[i] = si
        found[i, 0], found[i, 1], found[i, 2] = si, off, hdg
        if -1.0 <= si <= length_m[i] + 1.0:
            last = n_pieces[i] - 1
            k = min(
                max(int(np.searchsorted(piece_start_m[i, : last + 1], si, side="right")) - 1, 0),
                last,
            )
            reach = abs(off) - 0.5 * piece_width_m[i, k]
            if reach < outside:  # min(outside, reach)
                outside = reach
            off_front = abs(off + front_m * math.sin(psi_rad - hdg))
            if abs(off) < best_off:
                best, best_off = i, abs(off)
            if off_front < best_front_off:
                best_front, best_front_off = i, off_front
    if best < 0:  # beyond the ends of every lane path: the nearest (as numpy.argmin)
        best = 0
        for i in range(hints_m.shape[0]):
            dist = abs(found[i, 1])
            if dist != dist:
                best = i
                break
            if dist < abs(found[best, 1]):
                best = i
        best_front = best
    return best, best_front, outside


@exact_njit
def _wrap_angle(angle_rad: float) -> float:
    """:func:`envs.ego.wrap_angle`, compiled (the same floored modulo) [rad]."""
    return (angle_rad + np.pi) % (2 * np.pi) - np.pi


@exact_njit
def _piece_of(piece_start_m: np.ndarray, s_m: float) -> int:
    """:meth:`LanePath.piece_index` on a path's piece starts."""
    j = int(np.searchsorted(piece_start_m, s_m, side="right")) - 1
    return min(max(j, 0), piece_start_m.shape[0] - 1)


@exact_njit
def _curvature_of(curvature: np.ndarray, length_m: float, s_m: float) -> float:
    """:meth:`LanePath.curvature_at` on a path's curvature samples (``s`` not NaN)."""
    if s_m < 0.0 or s_m > length_m:
        return 0.0
    return curvature[min(curvature.shape[0] - 1, int(s_m / PATH_STEP_M))]


@exact_njit
def lane_curvatures(
    geometry: np.ndarray,
    sizes: np.ndarray,
    length_m: np.ndarray,
    lane: int,
    s_m: float,
    speed_mps: float,
    out: np.ndarray,
) -> bool:
    """Curvature of lane path ``lane`` at ``s``, 1 s and 2 s ahead at ``speed_mps`` [1/m].

    Written into ``out[PL_CURV_0:PL_CURV_2 + 1]`` (:meth:`LanePath.curvature_at`
    at ``s``, ``s + v``, ``s + 2 v``); ``False``, and nothing written, when one
    of those arc lengths is NaN (which :meth:`LanePath.curvature_at` refuses).
    """
    s1 = s_m + speed_mps
    s2 = s_m + 2 * speed_mps
    if s_m != s_m or s1 != s1 or s2 != s2:
        return False
    curv = geometry[G_CURV, lane, : sizes[lane, 0]]
    out[PL_CURV_0] = _curvature_of(curv, length_m[lane], s_m)
    out[PL_CURV_1] = _curvature_of(curv, length_m[lane], s1)
    out[PL_CURV_2] = _curvature_of(curv, length_m[lane], s2)
    return True


@exact_njit
def place_car(
    x_m: float,
    y_m: float,
    psi_rad: float,
    front_m: float,
    speed_mps: float,
    hints_m: np.ndarray,
    found: np.ndarray,
    sizes: np.ndarray,
    length_m: np.ndarray,
    geometry: np.ndarray,
    piece_table: np.ndarray,
    out: np.ndarray,
) -> bool:
    """:meth:`LanePathSet.place` on the packed arrays; ``out`` has :data:`N_PLACE` entries."""
    best, best_front, outside = _locate_paths(
        x_m, y_m, psi_rad, front_m, hints_m, found, sizes[:, 0], sizes[:, 1], length_m,
        geometry[G_S], geometry[G_X], geometry[G_Y], geometry[G_PSI], geometry[G_COS],
        geometry[G_SIN], piece_table[PT_START], piece_table[PT_WIDTH],
    )  # fmt: skip
    out[PL_X], out[PL_Y], out[PL_PSI] = x_m, y_m, psi_rad
    s_m, offset_m = found[best, 0], found[best, 1]
    s_f, hdg_f = found[best_front, 0], found[best_front, 2]
    s_front = s_f + front_m * math.cos(psi_rad - hdg_f)
    lane_piece = _piece_of(piece_table[PT_START, best, : sizes[best, 1]], s_m)
    out[PL_LANE], out[PL_FRONT_LANE] = best, best_front
    out[PL_S], out[PL_OFFSET] = s_m, offset_m
    out[PL_HEADING_ERR] = _wrap_angle(psi_rad - found[best, 2])
    out[PL_S_FRONT], out[PL_OUTSIDE] = s_front, outside
    out[PL_LANE_PIECE] = lane_piece
    front_starts = piece_table[PT_START, best_front, : sizes[best_front, 1]]
    out[PL_FRONT_PIECE] = _piece_of(front_starts, s_front)
    out[PL_HALF_WIDTH] = 0.5 * piece_table[PT_WIDTH, best, lane_piece]
    return lane_curvatures(geometry, sizes, length_m, best, s_m, speed_mps, out)


# --------------------------------------------------------------------------- a decision
OBSERVED, POSE_NOT_FINITE, NO_CURVATURE = range(3)
"""Outcomes of :func:`place_and_observe`."""

OBS_BOUNDS = np.stack((OBS_LOW64, OBS_HIGH64))
"""The observation's bounds as ``float64``, ``(low, high)`` (:mod:`envs.observation`)."""


@exact_njit
def front_axle_inputs(
    speed_mps: float,
    accel_mps2: float,
    offsets_s: np.ndarray,
    s_front0_m: float,
    sample_time_s: float,
    piece_start_m: np.ndarray,
    piece: int,
    mu: float,
    speed_column: np.ndarray,
    mu_column: np.ndarray,
    pieces: np.ndarray,
) -> bool:
    """Speed and front-axle piece per sample of a decision; the friction where it is known.

    The speed is :func:`envs.longitudinal.speed_profile` (``max(v + a t, 0)``,
    NaN kept), written into ``speed_column`` [m/s]; the piece of a path under
    the front axle (:func:`front_pieces`, from ``s_front0_m``) into
    ``pieces``.  When every sample is on ``piece``, whose friction is ``mu``,
    ``mu_column`` is filled with it and ``True`` returned; else nothing is
    written there.
    """
    for k in range(offsets_s.shape[0]):
        v = speed_mps + accel_mps2 * offsets_s[k]
        speed_column[k] = v if (v > 0.0 or v != v) else 0.0
    first, last = front_pieces(s_front0_m, speed_column, sample_time_s, piece_start_m, pieces)
    if first != piece or last != piece:
        return False
    mu_column[:] = mu
    return True


@exact_njit
def place_and_observe(
    vehicle_state: np.ndarray,
    last: np.ndarray,
    speed_mps: float,
    front_m: float,
    hints_m: np.ndarray,
    found: np.ndarray,
    sizes: np.ndarray,
    length_m: np.ndarray,
    geometry: np.ndarray,
    piece_table: np.ndarray,
    place: np.ndarray,
    bounds: np.ndarray,
    obs: np.ndarray,
) -> int:
    """The car placed on the route (:func:`place_car`) and its observation, after a decision.

    ``vehicle_state`` is :attr:`envs.ego.SbwEgo.vehicle_state`, ``last`` the
    kernel's last output row, ``bounds`` :data:`OBS_BOUNDS` and ``obs`` the
    ``float32`` observation, written (:func:`envs.ego.observation_vector`,
    with the lane's offset, heading error and curvatures of ``place``).
    Returns :data:`OBSERVED`; :data:`POSE_NOT_FINITE` (nothing done) when the
    pose is not finite; :data:`NO_CURVATURE` when the car is placed but its
    curvature ahead could not be looked up (``obs`` not written).
    """
    x, y, psi = vehicle_state[S_X], vehicle_state[S_Y], vehicle_state[S_PSI]
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi)):
        return POSE_NOT_FINITE
    if not place_car(
        x, y, psi, front_m, speed_mps, hints_m, found, sizes, length_m, geometry, piece_table,
        place,
    ):  # fmt: skip
        return NO_CURVATURE
    observation_vector(
        last, speed_mps, place[PL_OFFSET], place[PL_HEADING_ERR], place[PL_CURV_0],
        place[PL_CURV_1], place[PL_CURV_2], bounds[0], bounds[1], obs,
    )  # fmt: skip
    return OBSERVED


def compile_lane_helpers() -> None:
    """Compile (or load from numba's cache) the per-step helpers of the lane paths.

    Those of :class:`LanePath` and :class:`LanePathSet` and the per-decision
    glue of ``sbw/Sumo-v0`` (:func:`front_axle_inputs`,
    :func:`place_and_observe`), called with the argument types the
    environment uses.  A batch calls it once before its workers start, so
    they load the compiled code instead of compiling it at the same time.
    """
    from sbw_eval.stack import kernel as K

    s = np.arange(4) * PATH_STEP_M
    zeros = np.zeros(4)
    project_polyline(
        0.1, 0.1, 0.0, s, s, zeros, zeros, zeros + 1.0, zeros, PATH_STEP_M, PROJECT_WINDOW_M,
        CLAMP_ENDS,
    )  # fmt: skip
    packed = np.stack((s, s))
    _locate_paths(
        0.1, 0.1, 0.0, 1.2, np.zeros(2), np.zeros((2, 3)), np.array([4, 4]), np.array([1, 1]),
        np.array([1.5, 1.5]), packed, packed, packed * 0.0, packed * 0.0, packed * 0.0 + 1.0,
        packed * 0.0, np.zeros((2, 1)), np.ones((2, 1)),
    )  # fmt: skip
    pieces = np.zeros(2, dtype=np.int64)
    front_pieces(0.0, np.ones(2), 1e-3, np.zeros(1), pieces)
    inputs = np.zeros((1, 2, K.N_IN))  # the kernel's input columns are strided views
    front_axle_inputs(
        1.0, 0.0, np.zeros(2), 0.0, 1e-3, np.zeros(1), 0, 0.85, inputs[0, :, K.I_SPEED],
        inputs[0, :, K.I_MU], pieces,
    )  # fmt: skip
    geometry = np.zeros((N_GEOMETRY, 2, 4))
    geometry[G_S], geometry[G_X], geometry[G_COS] = packed, packed, 1.0
    table = np.zeros((N_PIECE_TABLE, 2, 1))
    table[PT_WIDTH] = 1.0
    sizes, length = np.array([[4, 1], [4, 1]]), np.array([1.5, 1.5])
    place = np.zeros(N_PLACE)
    place_car(
        0.1, 0.1, 0.0, 1.2, 1.0, np.zeros(2), np.zeros((2, 3)), sizes, length, geometry, table,
        place,
    )  # fmt: skip
    lane_curvatures(geometry, sizes, length, 0, 0.1, 1.0, place)
    state = np.zeros((1, K.N_KSTATE))
    place_and_observe(
        state[0, K.K_VEH : K.K_VEH + K.N_VEH_STATE], np.zeros(K.N_OUT), 1.0, 1.2, np.zeros(2),
        np.zeros((2, 3)), sizes, length, geometry, table, place, OBS_BOUNDS,
        np.zeros(len(OBS_LOW64), dtype=np.float32),
    )  # fmt: skip


class TightCurveWarning(UserWarning):
    """A lane of the route curves more tightly than the set speed allows (the ego slows there)."""


def tight_curves(
    paths: Sequence[LanePath], speed_mps: float, lane_mu: Callable[[str], float]
) -> list[tuple[str, float, float]]:
    """Lanes of the paths whose curvature allows less than ``speed_mps``, route order.

    The allowed speed is ``√(a_lat r)`` with ``a_lat`` of
    :func:`envs.longitudinal.curve_lat_acc_mps2` on the lane's friction.

    Returns
    -------
    list of (lane id, radius [m], allowed speed [m/s])
        The smallest radius of each such lane (from the path curvature over
        :data:`CURVATURE_WINDOW_M`).
    """
    found: dict[str, tuple[float, float]] = {}
    for path in paths:
        kappa = np.abs(path.curvature)
        pieces = path.piece_at(path.s)
        lat = np.asarray(curve_lat_acc_mps2(np.array([lane_mu(m) for m in path.mu_lanes])))
        bad = np.nonzero(lat[pieces] < speed_mps**2 * kappa)[0]
        for k in bad.tolist():
            lane = path.pieces[int(pieces[k])]
            radius = 1.0 / float(kappa[k])
            allowed = math.sqrt(float(lat[pieces[k]]) * radius)
            if allowed < found.get(lane, (math.inf, math.inf))[1]:
                found[lane] = (radius, allowed)
    return [(lane, r, v) for lane, (r, v) in found.items()]


_TIGHT_REPORTED: set[tuple[str, str, float]] = set()
"""``(network, lane, set speed)`` reported by :func:`report_tight_curves` in this process."""


def report_tight_curves(
    net_file: Path, paths: Sequence[LanePath], speed_kph: float, lane_mu: Callable[[str], float]
) -> list[tuple[str, float, float]]:
    """:func:`tight_curves` at ``speed_kph``, each warned once per process (one line per lane).

    A :class:`TightCurveWarning` per lane, once per ``(network, lane, set
    speed)`` in a process however many envs load the network (a batch
    worker builds one env per run).  The warnings registry alone does not
    keep it to one: every change of the warning filters clears what it has
    seen, and each run's scoring leaves a ``catch_warnings`` block
    (:mod:`sbw_eval.metrics.segments`), so every run's env warned again.

    Returns
    -------
    list of (lane id, radius [m], allowed speed [m/s])
        All of them, reported now or before.
    """
    found = tight_curves(paths, speed_kph / 3.6, lane_mu)
    for lane, radius, allowed in found:
        key = (str(Path(net_file).resolve()), lane, float(speed_kph))
        if key in _TIGHT_REPORTED:
            continue
        _TIGHT_REPORTED.add(key)
        warnings.warn(
            f"{Path(net_file).name}: lane {lane}: radius {radius:.1f} m allows "
            f"{3.6 * allowed:.0f} km/h (set speed {speed_kph:g} km/h); the ego slows there",
            TightCurveWarning,
            stacklevel=4,
        )
    return found


def check_junction_mu(junction_mu: str) -> str:
    """``junction_mu`` if it is one of :data:`JUNCTION_MU`.

    Raises
    ------
    ParameterError
        Naming the accepted values.
    """
    if junction_mu not in JUNCTION_MU:
        raise ParameterError(
            "junction_mu", f"must be one of {list(JUNCTION_MU)}, got {junction_mu!r}"
        )
    return junction_mu


def route_lane_paths(
    route_edges: Sequence[str],
    lane_counts: Sequence[int],
    api: LaneApi,
    junction_mu: str = "entering",
) -> list[LanePath]:
    """A :class:`LanePath` from every lane of the route's first edge.

    Each path follows the connection to the next route edge that keeps the
    lane index (or the nearest index), through its junction-internal lanes.
    A lane without a connection to the next route edge ends its path there.

    Parameters
    ----------
    route_edges
        Edge ids of the route.
    lane_counts
        Lanes of each route edge.
    api
        Lane queries of the network.
    junction_mu
        One of :data:`JUNCTION_MU`: whose friction an internal lane carries.
    """
    check_junction_mu(junction_mu)
    paths = []
    for start in range(lane_counts[0]):
        lane = f"{route_edges[0]}_{start}"
        pieces, index, mu_lanes = [lane], [0], [lane]
        for k in range(1, len(route_edges)):
            options = [
                (nxt, via) for nxt, via in api.links(lane) if _edge_of(nxt) == route_edges[k]
            ]
            if not options:
                break
            nxt, via = min(options, key=lambda o: abs(_lane_index(o[0]) - _lane_index(lane)))
            while via:
                pieces.append(via)
                index.append(k)
                mu_lanes.append(nxt if junction_mu == "entering" else via)
                follow = [v for n, v in api.links(via) if n == nxt]
                via = follow[0] if follow else ""
            pieces.append(nxt)
            index.append(k)
            mu_lanes.append(nxt)
            lane = nxt
        paths.append(LanePath(pieces, index, mu_lanes, api))
    return paths
