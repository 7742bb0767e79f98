"""From a scenario to its environment: one adapter per environment.

:func:`make_env` is what ``sbw-eval run`` and every batch worker call (via
:func:`sbw_eval.batch.runner.make_env`).  Each adapter turns the validated
scenario (:class:`scenarios.schema.Scenario`, paths already made absolute
against the scenario file by :func:`scenarios.schema.load_scenario`) into the
environment's own arguments:

* :func:`road_env` — ``sbw/Road-v0``: segments are lengths along the road,
  ``sections`` its geometry, a speed profile or a constant speed;
* :func:`highway_env` — ``sbw/Highway-v0``: segments are friction patches on
  highway-env roads, ``default_surface`` elsewhere, ``[traffic] vehicles``;
* :func:`sumo_env` — ``sbw/Sumo-v0``: one surface per route edge (or one for
  the route); ``surface = "network"`` on a segment, or no segments at all,
  keeps the network's own lane friction; ``[network]`` names a user's
  network and routes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from sbw_eval.errors import ParameterError
from sbw_eval.stack.rack_loop import (
    UNSTABLE,
    RackLoopDesign,
    min_margin_over_speeds,
    schedule_rack_gains,
)
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.surfaces import NETWORK_SURFACE
from scenarios.schema import SURFACE_PLACEHOLDER, Scenario


def _common(scenario: Scenario) -> dict[str, Any]:
    """Arguments every environment takes: controller and faults, duration, decision rate.

    The rack gains are scheduled for a slow rack sensor at the scenario's lowest
    speed (:func:`sbw_eval.stack.rack_loop.schedule_rack_gains`; nominal sensors
    unchanged), and a rack loop the schedule leaves unstable holds the parameter
    update (:func:`hold_if_unstable`).
    """
    config = SbwConfig(
        controller=scenario.controller,
        actuator=scenario.actuator,
        faults=scenario.fault_spec.build(),
    )
    speeds = [scenario.speed.start_kph, *(v for _, v in scenario.speed.profile or ())]
    config = schedule_rack_gains(config, min(speeds) / 3.6)
    config = hold_if_unstable(config, min(speeds) / 3.6, max(speeds) / 3.6)
    return {
        "config": config,
        "duration_s": scenario.duration_s,
        "decision_hz": scenario.decision_hz,
    }


def hold_if_unstable(config: SbwConfig, speed_min_mps: float, speed_max_mps: float) -> SbwConfig:
    """``config`` with its parameter update held where its rack loop is unstable.

    The rack-loop analysis (:func:`sbw_eval.stack.rack_loop.min_margin_over_speeds`
    over the run's speed range) is made before the run.  Where it calls the loop
    unstable the rack may run away from the hand wheel; the road estimate of
    such a rack is not a road's, and the update would carry it into the feel as
    if the chapter-5 margins covered it.  The update is then held at its initial
    design for the whole run (:attr:`sbw_eval.stack.update.UpdateParams.hold`:
    ρ = 1 and the γ (6.6) picks for it, the nominal road's passive rendering);
    the run goes ahead and its segments carry ``loop_verdict = unstable``.

    The nominal 1 kHz rack sensor is judged alike: the analysis calls it
    unstable below about 34 km/h, and there the update does pump energy (the
    studies' weave at 30 km/h: 0.03 J above the tolerance with the update,
    0 J held; docs/rack-loop.md), so the vehicle tests that start below that
    speed (``vt2``–``vt6``) run with the nominal road's rendering.

    Parameters
    ----------
    config
        Whole-vehicle configuration (after the rack-gain schedule).
    speed_min_mps, speed_max_mps
        Speed range of the run [m/s].

    Returns
    -------
    SbwConfig
        ``config`` itself when the loop is stable or its controller does not
        use the update; else a copy with ``update.hold = True``.
    """
    if not config.feel_controller().uses_update or config.update.hold:
        return config
    lo = min(max(speed_min_mps, 0.0), 100.0)
    hi = min(max(speed_max_mps, lo), 100.0)
    res = min_margin_over_speeds(RackLoopDesign.from_config(config), lo, hi)
    if res.verdict != UNSTABLE:
        return config
    return replace(config, update=replace(config.update, hold=True))


def road_env(scenario: Scenario) -> Any:
    """``sbw/Road-v0`` of a scenario."""
    from envs.road_env import SbwRoadEnv
    from envs.road_geometry import RoadSpec

    segs = tuple(
        (s.length_m, s.surface) if s.mu is None else (s.length_m, s.surface, s.mu)
        for s in scenario.segments
    )
    kwargs: dict[str, Any] = {"segments": segs, "test_pad": scenario.test_pad}
    if scenario.sections is not None:
        kwargs["sections"] = tuple((s.length_m, s.curvature_1pm) for s in scenario.sections)
    road = RoadSpec(**kwargs)
    common = _common(scenario)
    if scenario.speed.profile is not None:
        return SbwRoadEnv(road=road, speed_profile_kph=tuple(scenario.speed.profile), **common)
    return SbwRoadEnv(road=road, speed_kph=scenario.speed.start_kph, **common)


def highway_env(scenario: Scenario) -> Any:
    """``sbw/Highway-v0`` of a scenario."""
    from envs.highway import FrictionPatch, SbwHighwayEnv

    patches = [
        FrictionPatch(
            road=s.road,
            surface=s.surface,
            start_m=s.start_m or 0.0,
            end_m=math.inf if s.end_m is None else s.end_m,
            lane=s.lane,
            mu_override=s.mu,
        )
        for s in scenario.segments
        if s.road is not None
    ]
    return SbwHighwayEnv(
        vehicles=scenario.traffic.vehicles, surfaces=patches,
        default_surface=scenario.default_surface, speed_kph=scenario.speed.start_kph,
        **_common(scenario),
    )  # fmt: skip


def sumo_env(scenario: Scenario) -> Any:
    """``sbw/Sumo-v0`` of a scenario (network friction kept where asked)."""
    from envs.sumo_env import SbwSumoEnv
    from envs.sumo_net import DEFAULT_ROUTE_FILE, read_route

    names = [s.surface for s in scenario.segments]
    entries: list[str | tuple[str, float]] = [
        s.surface if s.mu is None else (s.surface, s.mu) for s in scenario.segments
    ]  # a measured mu on a named surface, as the other envs take it
    surfaces: str | list[str | tuple[str, float]] | None
    if not names or all(n == NETWORK_SURFACE for n in names):
        surfaces = None  # the network's own lane friction everywhere
    elif len(entries) == 1 and isinstance(entries[0], str):
        surfaces = entries[0]
    elif len(entries) == 1:  # one (name, μ) for the whole route: one per edge
        net = scenario.network
        route_file = DEFAULT_ROUTE_FILE if net is None else net.route_file
        _, edges = read_route(route_file, None if net is None else net.route_id)
        surfaces = entries * len(edges)
    else:
        surfaces = entries
    net = scenario.network
    return SbwSumoEnv(
        net_file=None if net is None else net.net_file,
        route_file=None if net is None else net.route_file,  # required with a net_file
        route_id=None if net is None else net.route_id,
        surfaces=surfaces,
        vehicles=scenario.traffic.vehicles,
        speed_kph=scenario.speed.start_kph,
        **_common(scenario),
    )


ADAPTERS: dict[str, Callable[[Scenario], Any]] = {
    "road": road_env,
    "highway": highway_env,
    "sumo": sumo_env,
}
"""The adapter of each scenario environment."""


def make_env(scenario: Scenario) -> Any:
    """The environment of a scenario (surfaces, speed, traffic, controller, duration).

    Raises
    ------
    ParameterError
        A surface placeholder left in the scenario (a sweep fills it in).
    """
    for seg in scenario.segments:
        if seg.surface == SURFACE_PLACEHOLDER:
            raise ParameterError(
                "segments.surface",
                f"{SURFACE_PLACEHOLDER!r} is filled in by a sweep's surfaces axis",
            )
    return ADAPTERS[scenario.env](scenario)
