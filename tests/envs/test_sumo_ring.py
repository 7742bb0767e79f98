"""A user's own SUMO network drives: a 4-edge ring with a 53° polyline kink.

The ring is built here with ``netconvert`` from plain XML, as a user would:
four one-lane edges with rounded corners (radius 25 m), the east edge's lane
turning 53° at its first shape point, lane friction 0.85 / 0.3 / 0.5 / 0.85
written in the network.  Kinked vertices are blended (:mod:`envs.blend`),
curves too tight for the set speed are reported at load, the ego's speed
plan slows for them, and the model-based driver keeps the lane for 120 s.
"""

import math
import subprocess
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from drivers.base import to_action
from drivers.catalogue import make_driver
from envs import sumo_net
from envs.blend import VERTEX_DEVIATION_SHARE, blend_vertices
from envs.sumo_env import SbwSumoEnv
from envs.sumo_net import TightCurveWarning, sumo_binary
from scenarios.schema import Scenario

FRICTION = {"south": 0.85, "east": 0.3, "north": 0.5, "west": 0.85}
LANE_WIDTH_M = 3.5
KINK_RAD = math.atan2(4.0, 3.0)  # the east edge's first vertex: 53.13°


def _arc(cx, cy, a0_deg, a1_deg, radius=25.0, n=9):
    return [
        (cx + radius * math.cos(math.radians(a0_deg + (a1_deg - a0_deg) * k / n)),
         cy + radius * math.sin(math.radians(a0_deg + (a1_deg - a0_deg) * k / n)))
        for k in range(n + 1)
    ]  # fmt: skip


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    """``(net_file, route_file)`` of the ring (three laps in the route)."""
    folder = tmp_path_factory.mktemp("ring")
    shapes = {  # counter-clockwise: south → east (kinked) → north → west
        "south": [(25, 0), (200, 0)],
        "east": [(200, 0), (230, 0), (260, 40), (260, 155), *_arc(235, 155, 0, 90)[1:]],
        "north": [(235, 180), (25, 180)],
        "west": [*_arc(25, 155, 90, 180), (0, 25), *_arc(25, 25, 180, 270)[1:]],
    }
    ends = {"south": ("n0", "n1"), "east": ("n1", "n2"), "north": ("n2", "n3"),
            "west": ("n3", "n0")}  # fmt: skip
    nodes = {"n0": (25, 0), "n1": (200, 0), "n2": (235, 180), "n3": (25, 180)}
    node = '<node id="{}" x="{}" y="{}" type="priority"/>'
    (folder / "ring.nod.xml").write_text(
        "<nodes>" + "".join(node.format(n, x, y) for n, (x, y) in nodes.items()) + "</nodes>"
    )
    edges = "".join(
        f'<edge id="{e}" from="{ends[e][0]}" to="{ends[e][1]}" numLanes="1" speed="16.67" '
        f'width="{LANE_WIDTH_M}" shape="{" ".join(f"{x:.3f},{y:.3f}" for x, y in pts)}">'
        f'<lane index="0" friction="{FRICTION[e]}"/></edge>'
        for e, pts in shapes.items()
    )
    (folder / "ring.edg.xml").write_text(f"<edges>{edges}</edges>")
    lap = "south east north west"
    (folder / "ring.rou.xml").write_text(
        f'<routes><route id="laps" edges="{lap} {lap} {lap} south"/></routes>'
    )
    proc = subprocess.run(
        [sumo_binary("netconvert"), "--node-files", "ring.nod.xml", "--edge-files",
         "ring.edg.xml", "--output-file", "ring.net.xml", "--no-turnarounds", "true"],
        cwd=folder, capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return folder / "ring.net.xml", folder / "ring.rou.xml"


def _lane_shapes(net_file):
    """Every lane's centre line as written by netconvert (normal and junction-internal)."""
    root = ET.parse(net_file).getroot()
    return [
        np.array([[float(v) for v in p.split(",")] for p in lane.get("shape").split()])
        for lane in root.iter("lane")
    ]


def _distance_to_lanes(point, shapes):
    best = math.inf
    for pts in shapes:
        a, b = pts[:-1], pts[1:]
        ab = b - a
        t = np.clip(((point - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        best = min(best, float(np.min(np.hypot(*(a + t[:, None] * ab - point).T))))
    return best


def _make(ring, **kwargs):
    net, rou = ring
    kwargs.setdefault("surfaces", "network")
    return SbwSumoEnv(net_file=net, route_file=rou, vehicles=0, start_m=20.0, **kwargs)


def test_a_kinked_vertex_is_blended_into_a_monotone_turn_within_the_lane():
    d = np.array([math.cos(KINK_RAD), math.sin(KINK_RAD)])
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 0.0] + 100.0 * d])
    budget = VERTEX_DEVIATION_SHARE * LANE_WIDTH_M
    out, where = blend_vertices(pts, budget)
    assert len(out) > 3 and where[0] == 0 and where[-1] == len(out) - 1
    step = np.diff(out, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    assert np.all(np.diff(heading) >= -1e-9)  # turns one way only: no S-bend
    assert heading[0] == pytest.approx(0.0) and heading[-1] == pytest.approx(KINK_RAD)
    # never further from the polyline than the budget (distance to its two segments)
    dist = [min(abs(p[1]), abs(np.cross(d, p - pts[1]))) for p in out]
    assert max(dist) <= budget + 1e-6
    straight, _ = blend_vertices(np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 0.5]]), budget)
    assert len(straight) == 3  # a 0.6° vertex is kept as it is


def test_loading_reports_each_curve_too_tight_for_the_speed_in_one_line(ring, monkeypatch):
    monkeypatch.setattr(sumo_net, "_TIGHT_REPORTED", set())  # as in a fresh process
    env = _make(ring, speed_kph=50.0, duration_s=5.0)
    again = _make(ring, speed_kph=50.0, duration_s=5.0)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # what a batch worker's filters may amount to
            env.reset(seed=0)
            env.reset(seed=1)  # reported once, at the first load
            env.close()
            again.reset(seed=0)  # the same network and speed in this process: not again
        lines = [str(w.message) for w in caught if issubclass(w.category, TightCurveWarning)]
        assert lines and all("\n" not in line for line in lines)
        assert len(lines) == len(env.tight_curves) == len(again.tight_curves)
        kink = next(line for line in lines if "lane east_0:" in line)
        _, radius, allowed = next(t for t in env.tight_curves if t[0] == "east_0")
        assert 5.0 < radius < 20.0 and allowed < 50.0 / 3.6
        assert f"radius {radius:.1f} m allows {3.6 * allowed:.0f} km/h" in kink
        path = env.lane_paths[0]
        assert path.blended_vertices
        # the heading along the path turns through the kink without a swing the wrong way
        k = (path.s > 195.0) & (path.s < 225.0)
        assert np.all(np.diff(path.psi[k]) > -1e-3)
    finally:
        env.close()
        again.close()


@pytest.mark.slow
@pytest.mark.parametrize("speed_kph", [30.0, 50.0])
def test_the_model_based_driver_drives_the_ring_for_120_s_in_its_lane(ring, speed_kph):
    env = _make(ring, speed_kph=speed_kph, duration_s=120.0)
    shapes = _lane_shapes(ring[0])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TightCurveWarning)
            obs, info = env.reset(seed=0)
        driver = make_driver("model-based", env.dt_s)
        driver.reset(0)
        infos, worst = [info], 0.0
        term = trunc = False
        while not (term or trunc):
            action = to_action(driver.act(obs, info), env.max_torque_nm)
            obs, _, term, trunc, info = env.step(action)
            infos.append(info)
            x, y, _ = env.ego.pose
            worst = max(worst, _distance_to_lanes(np.array([x, y]), shapes))
        assert not term and info["end_reason"] == "duration" and info["time_s"] == 120.0
        assert worst < 0.5 * LANE_WIDTH_M  # the centre of gravity never left the lane
        assert max(abs(i["lateral_offset_m"]) for i in infos) < 0.75
        # μ follows the edges under the front axle, the user's 0.3 labelled by its μ
        assert {i["edge_id"] for i in infos} == set(FRICTION)
        assert all(i["mu"] == FRICTION[i["edge_id"]] for i in infos)
        assert {i["surface"] for i in infos if i["edge_id"] == "east"} == {"net μ=0.30"}
        # the speed plan slowed for the kink to what the load report allows
        _, _, allowed = next(t for t in env.tight_curves if t[0] == "east_0")
        at_kink = [i["speed_mps"] for i in infos if i["edge_id"] == "east" and i["s_m"] % 861 < 215]
        assert min(at_kink) <= allowed + 0.5
    finally:
        env.close()


def test_surfaces_take_a_mu_or_a_named_surface_with_a_measured_mu(ring):
    edges = ["dry", 0.42, ("wet", 0.55), "network"] * 3 + ["dry"]
    env = _make(ring, surfaces=edges, speed_kph=30.0, duration_s=2.0)
    try:
        assert env.surfaces[:4] == (0.85, 0.42, 0.55, None)
        env.reset(seed=0)
        assert env.route_friction.label("east_0", 0.42) == "μ=0.42"
        assert env.route_friction.label("north_0", 0.55) == "wet"
        assert env.route_friction.label("west_0", 0.85) == "net μ=0.85"
    finally:
        env.close()
    with pytest.raises(Exception, match=r"surfaces\[1\]"):
        _make(ring, surfaces=["dry", 2.0] + ["dry"] * 11)


def _scenario(**segment):
    return {"name": "ring", "env": "sumo", "speed": {"kph": 30}, "duration_s": 10,
            "segments": [segment]}  # fmt: skip


def test_a_sumo_scenario_segment_accepts_mu_like_the_other_envs():
    assert Scenario.model_validate(_scenario(surface="snow", mu=0.25)).segments[0].mu == 0.25
    with pytest.raises(ValueError, match="surface 'network' keeps"):
        Scenario.model_validate(_scenario(surface="network", mu=0.25))


def test_a_scenarios_measured_mu_reaches_every_edge_of_the_sumo_route():
    from scenarios.adapters import make_env

    env = make_env(Scenario.model_validate(_scenario(surface="snow", mu=0.25)))
    try:
        assert env.surfaces == (0.25,) * len(env.route_edges)
        assert env.route_friction.label(f"{env.route_edges[0]}_0", 0.25) == "snow"
    finally:
        env.close()
