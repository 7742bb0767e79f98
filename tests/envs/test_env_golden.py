"""The environments' episodes are those of the reference recording, and bit for bit repeatable.

The per-decision glue (front-axle place, μ lookup, projection, observation
and info assembly) runs in compiled code (:mod:`tests.envs.golden` holds the
recorder).  Two checks, kept apart:

* **against the recording** (``data/env_golden.json``, made on another
  machine): every observation entry, reward and ``info`` value per column
  within the tolerance of :mod:`tests.recorded` — ``|got − want| ≤ 1e-12 ·
  (|want| + max |want| of the column)``, relative 1e-12 with an absolute
  floor of 1e-12 of the column's scale for values near 0; flags, integers
  and strings equal.  numba's target CPU and OpenBLAS's kernel move the last
  bits of some columns (docs/testing.md), never more;
* **on this machine**: the same episode twice in one session gives
  identical bytes.
"""

import json

import pytest

from tests.envs.golden import GOLDEN_FILE, record_highway, record_road, record_sumo
from tests.recorded import column_mismatch, rows_to_columns

GOLDEN = json.loads(GOLDEN_FILE.read_text())


def _same(name: str, got: dict) -> None:
    want = GOLDEN[name]
    got = json.loads(json.dumps(got))  # tuples as lists, as stored
    assert len(got["obs"]) == len(want["obs"]), name
    for key in ("terminated", "truncated"):
        assert got[key] == want[key], (name, key)
    problems = {}
    if (why := column_mismatch(got["reward"], want["reward"])) is not None:
        problems["reward"] = why
    for j in range(len(want["obs"][0])):
        column = [row[j] for row in got["obs"]], [row[j] for row in want["obs"]]
        if (why := column_mismatch(*column)) is not None:
            problems[f"obs[{j}]"] = why
    g, w = rows_to_columns(got["info"]), rows_to_columns(want["info"])
    assert sorted(g) == sorted(w), (name, "info keys")
    for key in w:
        if (why := column_mismatch(g[key], w[key])) is not None:
            problems[f"info {key}"] = why
    assert not problems, (name, problems)


def test_road_episodes_match_the_recording():
    got = record_road()
    _same("profile", got["profile"])
    _same("constant", got["constant"])


def test_highway_episode_matches_the_recording():
    _same("highway", record_highway()["highway"])


def test_sumo_episode_matches_the_recording():
    _same("sumo", record_sumo()["sumo"])


@pytest.mark.parametrize("record", [record_road, record_highway, record_sumo])
def test_an_episode_twice_in_one_session_gives_identical_bytes(record):
    assert json.dumps(record()) == json.dumps(record())
