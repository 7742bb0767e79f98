"""Sweep files: scenarios × surfaces × speeds × controllers × drivers × seeds.

Example::

    name = "smoke"
    scenarios = ["../catalogue/road_weave.toml"]   # relative to this file
    surfaces = ["dry", "wet"]          # replaces the "{surface}" placeholder
    speeds_kph = [50.0, 80.0]          # replaces a constant speed.kph
    controllers = ["proposed", "rack-force"]   # or "package.module:Name"
    actuators = ["direct", "geared"]   # hand-wheel actuator (direct | geared | mr-damper)
    drivers = ["model-based"]          # replaces driver.name (params kept for the same name)
    seeds = [0, 1]
    faults = ["nominal", "aux_sensor"] # fault presets (scenarios/fault_presets.toml)
    duration_s = 10.0                  # optional: overrides every scenario's duration
    max_wall_s = 600.0                 # optional: every run's wall-time limit [s]

Every axis is optional (a missing axis keeps the scenario's own value); an
axis that is given must not be empty.  A scenario without the surface
placeholder keeps its own surfaces (it is not multiplied by the surface
axis), and a scenario with a speed profile keeps its profile; an axis that
no scenario of the sweep takes (``surfaces`` where none has the
placeholder, ``speeds_kph`` where every one has a profile) is an error
naming the scenarios, not a sweep that silently runs each once.

Each expanded run gets a ``run_id`` built from its readable parameters and
a hash of its fully resolved scenario: the same run always has the same id
(resuming a batch recognises it), and editing a scenario gives its runs new
ids.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from drivers.catalogue import with_base
from sbw_eval.errors import ConfigFileError
from scenarios.schema import (
    MAX_WALL_LIMIT_S,
    SURFACE_PLACEHOLDER,
    Scenario,
    _format_error,
    load_scenario,
    read_toml,
    scenario_from_dict,
)
from scenarios.strict import reject_loose_numbers


class SweepFile(BaseModel):
    """The sweep file's schema."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    _no_loose_numbers = field_validator("*", mode="before")(classmethod(reject_loose_numbers))

    name: Annotated[str, Field(min_length=1, max_length=100)]
    description: str = ""
    scenarios: Annotated[list[str], Field(min_length=1)]
    surfaces: Annotated[list[str], Field(min_length=1)] | None = None
    speeds_kph: (
        Annotated[list[Annotated[float, Field(ge=10.0, le=200.0)]], Field(min_length=1)] | None
    ) = None
    controllers: Annotated[list[str], Field(min_length=1)] | None = None
    actuators: Annotated[list[str], Field(min_length=1)] | None = None
    drivers: Annotated[list[str], Field(min_length=1)] | None = None
    seeds: (
        Annotated[list[Annotated[int, Field(ge=0, le=2**32 - 1)]], Field(min_length=1)] | None
    ) = None
    faults: Annotated[list[str], Field(min_length=1)] | None = None
    duration_s: Annotated[float, Field(gt=0.0, le=3600.0)] | None = None
    max_wall_s: Annotated[float, Field(gt=0.0, le=MAX_WALL_LIMIT_S)] | None = None


AXIS_KEYS = {"surface": "surfaces", "speed_kph": "speeds_kph"}
"""The axes a scenario may not take (its surfaces fixed, a speed profile), by file key."""


@dataclass(frozen=True)
class Run:
    """One expanded run of a sweep.

    Attributes
    ----------
    run_id
        Unique, stable id (readable parameters + a hash of the scenario).
    scenario
        The fully resolved scenario of the run.
    source
        Scenario file it came from.
    surface
        The substituted surface, or ``"mixed"`` for a fixed multi-surface route.
    """

    run_id: str
    scenario: Scenario
    source: str
    surface: str

    def row(self) -> dict[str, Any]:
        """The run's parameters as a flat dict (``sweep.json`` and the tables)."""
        s = self.scenario
        return {
            "run_id": self.run_id,
            "scenario": s.name,
            "source": self.source,
            "env": s.env,
            "surface": self.surface,
            "speed_kph": s.speed.start_kph,
            "controller": s.controller,
            "driver": s.driver.name,
            "seed": s.seed,
            "duration_s": s.duration_s,
            "faults": s.faults_label,
            "actuator": s.actuator,
        }


SCENARIO_NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.-]*")
"""Scenario names a sweep accepts: a letter or digit, then letters, digits, ``space _ . -``."""

RUN_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""Run ids (file names of the batch folder): a letter or digit, then letters, digits, ``_ . -``."""

MAX_RUN_ID_BYTES = 200
"""Longest run id [bytes]: ``<run_id>.segments.parquet`` must fit a 255-byte file name."""


def check_run_names(runs: list[Run], source: str) -> None:
    """Check scenario names and run ids (characters, length) before anything is written.

    Raises
    ------
    ConfigFileError
        A scenario name or run id with other characters, or a run id longer
        than :data:`MAX_RUN_ID_BYTES` (naming ``source`` and the scenario file).
    """
    for run in runs:
        name = run.scenario.name
        if not SCENARIO_NAME_PATTERN.fullmatch(name):
            raise ConfigFileError(
                source,
                f"{run.source}: name {name!r} must start with a letter or digit and hold only "
                "letters, digits, spaces and _ . -",
            )
        size = len(run.run_id.encode())
        if not RUN_ID_PATTERN.fullmatch(run.run_id):
            raise ConfigFileError(
                source, f"{run.source}: run id {run.run_id!r} has characters other than A-Z a-z "
                "0-9 _ . - (from the scenario name, driver or faults)",
            )  # fmt: skip
        if size > MAX_RUN_ID_BYTES:
            raise ConfigFileError(
                source,
                f"{run.source}: run id is {size} bytes, at most {MAX_RUN_ID_BYTES} allowed "
                f"(shorten the scenario name or the policy path): {run.run_id[:60]}…",
            )


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def run_id_of(scenario: Scenario, surface: str) -> str:
    """Readable, stable id of a resolved scenario."""
    dump = scenario.model_dump(mode="json")
    dump.pop("max_wall_s", None)  # a limit on the clock, not part of what the run computes
    if dump.get("actuator") == "direct":
        del dump["actuator"]  # the default: ids as before the actuator key existed
    digest = hashlib.sha1(json.dumps(dump, sort_keys=True).encode()).hexdigest()[:8]
    speed = f"{scenario.speed.start_kph:g}kph"
    parts: tuple[str, ...] = (
        scenario.name,
        surface,
        speed,
        scenario.controller,
        scenario.driver.name,
    )
    if scenario.faults_label != "nominal":
        parts = (*parts, scenario.faults_label)
    if scenario.actuator != "direct":
        parts = (*parts, scenario.actuator)
    return _slug("-".join(parts)) + f"-s{scenario.seed}-{digest}"


def _surfaces(scenario: Scenario) -> set[str]:
    return {seg.surface for seg in scenario.segments} | {scenario.default_surface}


def surface_label(scenario: Scenario) -> str:
    """The scenario's one surface, or ``"mixed"``."""
    names = {seg.surface for seg in scenario.segments}
    if scenario.env == "highway":
        names.add(scenario.default_surface)
    return names.pop() if len(names) == 1 else "mixed"


def substitute(scenario: Scenario, **changes: Any) -> Scenario:
    """A copy with a surface, speed, controller, driver, seed or duration replaced.

    Parameters
    ----------
    scenario
        The scenario.
    **changes
        ``surface``, ``speed_kph``, ``controller``, ``driver``, ``seed``,
        ``duration_s``, ``faults``, ``actuator``, ``max_wall_s`` (each optional).
    """
    data = scenario.model_dump(mode="python")
    if "surface" in changes:
        name = changes["surface"]
        for seg in data["segments"]:
            if seg["surface"] == SURFACE_PLACEHOLDER:
                seg["surface"] = name
        if data["default_surface"] == SURFACE_PLACEHOLDER:
            data["default_surface"] = name
    if "speed_kph" in changes and data["speed"]["profile"] is None:
        data["speed"]["kph"] = changes["speed_kph"]
    if "controller" in changes:
        data["controller"] = changes["controller"]
    if "driver" in changes and changes["driver"] != data["driver"]["name"]:
        data["driver"] = {"name": changes["driver"], "params": {}}
    for key in ("seed", "duration_s", "faults", "actuator", "max_wall_s"):
        if key in changes:
            data[key] = changes[key]
    return scenario_from_dict(data, f"<{scenario.name}>")


OVERRIDABLE_AXES = ("surfaces", "speeds_kph", "controllers", "actuators", "drivers", "seeds")
"""Sweep axes the command line may replace (``batch --surfaces dry,wet`` …)."""


def load_sweep(
    path: str | Path, overrides: dict[str, list[Any]] | None = None
) -> tuple[SweepFile, list[Run]]:
    """Load, validate and expand a sweep file (nothing is run or written).

    Parameters
    ----------
    path
        The sweep TOML file.
    overrides
        Axes (keys of :data:`OVERRIDABLE_AXES`) that replace the file's own,
        validated like the file's.

    Raises
    ------
    ConfigFileError
        A malformed or invalid sweep or scenario file (naming the file and
        the key), a missing scenario file, an unknown surface, controller or
        driver on an axis, an axis no scenario takes, or an empty expansion.
    """
    p = Path(path)
    data = read_toml(p)
    for key, given in (overrides or {}).items():
        if key not in OVERRIDABLE_AXES:
            raise ConfigFileError(str(p), f"{key}: not an axis the command line replaces")
        data[key] = list(given)
    try:
        sweep = SweepFile.model_validate(data)
    except ValidationError as err:
        raise ConfigFileError(str(p), _format_error(err)) from None
    base = p.resolve().parent
    runs: list[Run] = []
    axes = {
        "surface": sweep.surfaces,
        "speed_kph": sweep.speeds_kph,
        "controller": sweep.controllers,
        "actuator": sweep.actuators,
        # a policy path on the axis is relative to the sweep file
        "driver": None if sweep.drivers is None else [with_base(d, base) for d in sweep.drivers],
        "seed": sweep.seeds,
        "faults": sweep.faults,
    }
    refused: dict[str, list[str]] = {key: [] for key in AXIS_KEYS}  # who cannot take an axis
    for entry in sweep.scenarios:
        file = (base / entry).resolve()
        if not file.is_file():
            raise ConfigFileError(str(p), f"scenarios: no such file {entry!r} ({file})")
        scenario = load_scenario(file)
        has_placeholder = SURFACE_PLACEHOLDER in _surfaces(scenario)
        values: dict[str, list[Any]] = {}
        for key, axis in axes.items():
            if axis is None:
                continue
            if (key == "surface" and not has_placeholder) or (
                key == "speed_kph" and scenario.speed.profile is not None
            ):
                refused[key].append(entry)  # its own surfaces, its speed profile: kept
                continue
            values[key] = list(axis)
        if has_placeholder and "surface" not in values:
            raise ConfigFileError(
                str(p),
                f"surfaces: scenario {entry!r} uses {SURFACE_PLACEHOLDER!r}; give a surfaces axis",
            )
        keys = list(values)
        for combo in itertools.product(*(values[k] for k in keys)):
            changes = dict(zip(keys, combo, strict=True))
            if sweep.duration_s is not None:
                changes["duration_s"] = sweep.duration_s
            if sweep.max_wall_s is not None:
                changes["max_wall_s"] = sweep.max_wall_s
            try:
                resolved = substitute(scenario, **changes)
            except ConfigFileError as err:
                raise ConfigFileError(str(p), f"{entry}: {err.message}") from None
            surface = changes.get("surface") or surface_label(resolved)
            runs.append(Run(run_id_of(resolved, surface), resolved, str(file), surface))
    for key, field in AXIS_KEYS.items():
        if refused[key] and len(refused[key]) == len(sweep.scenarios):
            why = (
                f"has no {SURFACE_PLACEHOLDER!r} surface"
                if key == "surface"
                else "has a speed profile"
            )
            raise ConfigFileError(
                str(p),
                f"{field}: no scenario of the sweep takes this axis ({', '.join(refused[key])} "
                f"{why}); remove the axis or change the scenario",
            )
    check_run_names(runs, str(p))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ConfigFileError(str(p), f"duplicate runs {dup[:3]} (the same scenario listed twice?)")
    return sweep, runs
