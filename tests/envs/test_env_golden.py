"""The environments' episodes are bit for bit those of the reference recording.

The per-decision glue (front-axle place, μ lookup, projection, observation
and info assembly) runs in compiled code; these episodes were recorded from
the plain NumPy version before (:mod:`tests.envs.golden`).
"""

import json

from tests.envs.golden import GOLDEN_FILE, record_highway, record_road, record_sumo

GOLDEN = json.loads(GOLDEN_FILE.read_text())


def _same(name: str, got: dict) -> None:
    want = GOLDEN[name]
    got = json.loads(json.dumps(got))  # tuples as lists, as stored
    assert len(got["obs"]) == len(want["obs"]), name
    for key in ("reward", "terminated", "truncated"):
        assert got[key] == want[key], (name, key)
    for k, (a, b) in enumerate(zip(got["obs"], want["obs"], strict=True)):
        assert a == b, (name, "obs", k)
    for k, (a, b) in enumerate(zip(got["info"], want["info"], strict=True)):
        assert a == b, (name, "info", k, {x: (a.get(x), b.get(x)) for x in b if a.get(x) != b[x]})


def test_road_episodes_are_unchanged():
    got = record_road()
    _same("profile", got["profile"])
    _same("constant", got["constant"])


def test_highway_episode_is_unchanged():
    _same("highway", record_highway()["highway"])


def test_sumo_episode_is_unchanged():
    _same("sumo", record_sumo()["sumo"])
