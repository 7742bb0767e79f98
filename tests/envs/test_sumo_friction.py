"""Lane friction of SUMO networks: checked at load, a default surface where none is written."""

import re

import pytest

from envs.sumo_env import SbwSumoEnv
from envs.sumo_net import (
    DEFAULT_NET_FILE,
    DEFAULT_ROUTE_FILE,
    LANE_FRICTION_RANGE,
    lane_frictions,
)
from sbw_eval.errors import ConfigFileError
from sbw_eval.surfaces import surface_mu


def test_the_shipped_network_has_a_valid_friction_on_every_lane():
    mus = lane_frictions(DEFAULT_NET_FILE)
    low, high = LANE_FRICTION_RANGE
    assert mus and all(mu is not None and low < mu <= high for mu in mus.values())


@pytest.mark.parametrize("value", ["nan", "-1", "0", "100", "1.6", "wet"])
def test_a_bad_lane_friction_is_refused_naming_the_lane(tmp_path, value):
    net = tmp_path / "bad.net.xml"
    text = DEFAULT_NET_FILE.read_text()
    net.write_text(text.replace('friction="0.50"', f'friction="{value}"', 1))
    with pytest.raises(ConfigFileError, match=r"lane '[^']+': friction must be a finite") as err:
        lane_frictions(net)
    assert "bad.net.xml" in str(err.value)


def test_a_network_without_friction_takes_the_default_surface_and_says_so(tmp_path):
    net = tmp_path / "bare.net.xml"
    net.write_text(re.sub(r' friction="[^"]*"', "", DEFAULT_NET_FILE.read_text()))
    assert set(lane_frictions(net).values()) == {None}
    env = SbwSumoEnv(net_file=net, route_file=DEFAULT_ROUTE_FILE, default_surface="wet")
    try:
        assert env.surfaces == (surface_mu("wet"),) * len(env.route_edges)
        assert env.friction_source.startswith("default surface 'wet'")
    finally:
        env.close()


def test_a_network_with_friction_keeps_it():
    env = SbwSumoEnv()
    try:
        assert env.surfaces is None and env.friction_source == "network"
    finally:
        env.close()
