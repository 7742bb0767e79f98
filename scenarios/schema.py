"""Scenario files: the TOML schema, validated with pydantic on load.

A scenario describes one episode: the environment, the route and its
surfaces, the speed, the traffic, the driver, the feel controller, the
duration and the seed.  Unknown keys, wrong types, out-of-range values and
unknown surfaces, drivers or controllers are rejected with a
:class:`sbw_eval.errors.ConfigFileError` that names the file, the key and
what is allowed.

Example (``sbw/Road-v0`` with a wet patch)::

    name = "dry-wet-dry"
    env = "road"            # road | highway | sumo
    duration_s = 60.0
    seed = 0
    controller = "proposed" # proposed | proposed-no-update | rack-force | position-error
                            # | "package.module:Name" (a FeelController of your own)
    actuator = "direct"     # direct | geared | mr-damper (hand-wheel actuator, chapter 2)

    [speed]
    kph = 72.0              # or: profile = [[0.0, 45.0], [30.0, 49.0]]  (time s, km/h)

    [[segments]]            # road: consecutive lengths along the road
    length_m = 400.0
    surface = "dry"
    [[segments]]
    length_m = 400.0
    surface = "wet"
    mu = 0.45               # optional measured override of the surface's μ

    [driver]
    name = "model-based"
    params = { weave_amplitude_rad = 0.25, weave_frequency_hz = 0.5 }

Per environment, ``segments`` mean:

* ``road``: consecutive ``length_m`` pieces along the road (the last one
  extends to the end); ``sections`` optionally gives the geometry as
  ``{length_m, curvature_1pm}`` pieces (default: the ``RoadSpec`` road).
* ``highway``: friction patches ``{road = ["0", "1"], start_m, end_m,
  surface, lane?}``; ``default_surface`` elsewhere; ``[traffic] vehicles``.
* ``sumo``: one ``{surface, mu?}`` per edge of the route, in route order (or a
  single segment for the whole route); ``surface = "network"`` keeps the
  network's own lane friction (of the whole route, or of one edge), and so
  does leaving ``segments`` out; ``[network] net_file, route_file`` for a
  user's own network (paths relative to the scenario file);
  ``[traffic] vehicles``.

Driver: a name of :data:`drivers.catalogue.NAMES` (``learned`` is the
shipped learned driver) or ``policy:PATH`` (a policy bundle, checked when the
file is loaded: data only, :mod:`drivers.bundle`; SB3's pickled files and
``torch:PATH`` are refused, naming ``sbw-eval bundle import``); a relative
``PATH`` is relative to the scenario file.

Provenance: ``reproduces = "dissertation 7.2: …"`` names the case of the
dissertation a file reproduces, ``reproduces = "ours"`` marks one of this
project (optional for a user's file; every file of the catalogue has it).

Test pad (``road`` only): ``test_pad = true`` marks the road as a lane on an
open pad, where leaving the lane does not end the episode (the hands-off
return tests, whose window must be scored whole).

Sensor and actuator faults: ``faults = "aux_sensor"`` (a preset of
``scenarios/fault_presets.toml``) or an inline ``[faults]`` table
(:mod:`scenarios.faults`); default ``"nominal"``.

A surface may be the placeholder ``"{surface}"``: sweeps substitute it
(:mod:`scenarios.sweep`).

Wall-time limit: ``max_wall_s = 600.0`` (the default, in (0, 86400]) is the
longest a run may take on the clock; a run that takes longer stops between
two driver decisions and is recorded as failed with ``end_reason =
"timeout"`` (a batch also stops a worker that does not come back within the
limit plus a grace, ``docs/plugins.md``).  It does not change the results,
so it is not part of the run id.
"""

from __future__ import annotations

import itertools
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.bundle import check_policy_path
from drivers.catalogue import (
    NAMES,
    POLICY_PREFIX,
    TORCH_PREFIX,
    is_policy_name,
    make_driver,
    policy_path,
    with_base,
)
from sbw_eval.errors import ConfigFileError, SbwError
from sbw_eval.stack.actuators import ACTUATORS
from sbw_eval.stack.controllers import is_import_path
from sbw_eval.stack.controllers import resolve as resolve_controller
from sbw_eval.stack.kernel import CONTROLLERS
from sbw_eval.surfaces import NETWORK_SURFACE, SURFACES
from scenarios.faults import FaultSpec, resolve
from scenarios.strict import reject_loose_numbers

SURFACE_PLACEHOLDER = "{surface}"
"""Surface name that a sweep replaces by each surface of its axis."""

DEFAULT_MAX_WALL_S = 600.0
"""Default wall-time limit of a run [s] (``max_wall_s``)."""
MAX_WALL_LIMIT_S = 86400.0
"""Largest ``max_wall_s`` a scenario or sweep may give [s]."""

ENVS = ("road", "highway", "sumo")
"""Scenario environments: ``sbw/Road-v0``, ``sbw/Highway-v0``, ``sbw/Sumo-v0``."""

ENV_IDS = {"road": "sbw/Road-v0", "highway": "sbw/Highway-v0", "sumo": "sbw/Sumo-v0"}
"""Registered id of each scenario environment."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)

    _no_loose_numbers = field_validator("*", mode="before")(classmethod(reject_loose_numbers))


def _check_surface(name: str) -> str:
    if name not in (SURFACE_PLACEHOLDER, NETWORK_SURFACE) and name not in SURFACES:
        raise ValueError(
            f"unknown surface {name!r}; allowed {sorted(SURFACES)}, {SURFACE_PLACEHOLDER!r} or "
            f"{NETWORK_SURFACE!r} (sumo: the network's own friction)"
        )
    return name


class Segment(_Strict):
    """One road segment with its surface (meaning per env: module docstring)."""

    surface: str
    mu: Annotated[float, Field(gt=0.0, le=1.5)] | None = None
    length_m: Annotated[float, Field(gt=0.0, le=1e5)] | None = None
    road: tuple[str, str] | None = None
    start_m: Annotated[float, Field(ge=0.0)] | None = None
    end_m: Annotated[float, Field(gt=0.0)] | None = None
    lane: Annotated[int, Field(ge=0)] | None = None

    _surface = field_validator("surface")(_check_surface)


class Section(_Strict):
    """A piece of road geometry (``road`` env)."""

    length_m: Annotated[float, Field(gt=0.0, le=1e5)]
    curvature_1pm: Annotated[float, Field(ge=-0.2, le=0.2)]


class Speed(_Strict):
    """Constant speed or a piecewise-linear profile."""

    kph: Annotated[float, Field(ge=10.0, le=200.0)] | None = None
    profile: (
        list[
            tuple[
                Annotated[float, Field(ge=0.0, le=86400.0)],
                Annotated[float, Field(ge=10.0, le=200.0)],
            ]
        ]
        | None
    ) = None

    @model_validator(mode="after")
    def _one(self) -> Speed:
        if (self.kph is None) == (self.profile is None):
            raise ValueError("give exactly one of 'kph' and 'profile'")
        if self.profile is not None:
            times = [t for t, _ in self.profile]
            if not times or times[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(times)):
                raise ValueError(f"profile times must increase from 0, got {times}")
        return self

    @property
    def start_kph(self) -> float:
        """Speed at t = 0 [km/h]."""
        return float(self.kph) if self.kph is not None else float(self.profile[0][1])  # type: ignore[index]


class Traffic(_Strict):
    """Other vehicles (``highway`` and ``sumo``)."""

    vehicles: Annotated[int, Field(ge=0, le=200)] = 20


class Driver(_Strict):
    """The driver agent and its constructor parameters."""

    name: str = "model-based"
    params: dict[str, float | int | bool] = Field(default_factory=dict)

    @field_validator("name")
    @classmethod
    def _known(cls, name: str) -> str:
        if name not in NAMES and not is_policy_name(name):
            raise ValueError(
                f"unknown driver {name!r}; allowed {sorted(NAMES)}, '{POLICY_PREFIX}PATH' or "
                f"'{TORCH_PREFIX}PATH'"
            )
        path = policy_path(name)
        if path is not None and not (path.exists() or Path(f"{path}.zip").is_file()):
            raise ValueError(f"policy file not found: {str(path)!r}")
        if path is not None:
            try:  # bundles are data: a pickle-bearing or malformed one is refused before a run
                check_policy_path(path, torchscript=name.startswith(TORCH_PREFIX))
            except SbwError as err:
                raise ValueError(str(err)) from None
        return name

    @model_validator(mode="after")
    def _params(self) -> Driver:
        if is_policy_name(self.name):
            if self.params:
                raise ValueError("a policy driver takes no params")
            return self
        try:  # the driver's own validation, before anything runs
            make_driver(self.name, 0.02, **self.params)
        except SbwError as err:
            raise ValueError(str(err)) from None
        return self


class Network(_Strict):
    """A user's SUMO network and routes (``sumo``), paths relative to the file."""

    net_file: str
    route_file: str
    route_id: str | None = None


class Scenario(_Strict):
    """One episode (see the module docstring for the file format)."""

    name: Annotated[str, Field(min_length=1, max_length=100)]
    description: str = ""
    env: Literal["road", "highway", "sumo"]
    duration_s: Annotated[float, Field(gt=0.0, le=3600.0)]
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    controller: str = "proposed"
    actuator: str = "direct"
    speed: Speed
    segments: list[Segment] = Field(default_factory=list)
    sections: list[Section] | None = None
    default_surface: str = "dry"
    traffic: Traffic = Field(default_factory=Traffic)
    driver: Driver = Field(default_factory=Driver)
    network: Network | None = None
    decision_hz: Annotated[int, Field(ge=1, le=1000)] = 50
    faults: str | FaultSpec = "nominal"
    reproduces: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    test_pad: bool = False
    max_wall_s: Annotated[float, Field(gt=0.0, le=MAX_WALL_LIMIT_S)] = DEFAULT_MAX_WALL_S

    @field_validator("reproduces")
    @classmethod
    def _reproduces(cls, text: str | None) -> str | None:
        if text is not None and text != "ours" and not text.startswith("dissertation "):
            raise ValueError(
                f"must be 'ours' or start with 'dissertation ' and name the case, got {text!r}"
            )
        return text

    @field_validator("faults", mode="before")
    @classmethod
    def _faults(cls, value: Any) -> str | FaultSpec:
        if isinstance(value, str):
            resolve(value)  # an unknown preset raises naming the allowed ones
            return value
        return resolve(value)

    @property
    def fault_spec(self) -> FaultSpec:
        """The resolved fault set."""
        return resolve(self.faults)

    @property
    def faults_label(self) -> str:
        """The preset name, or ``"custom"`` for an inline table."""
        return self.faults if isinstance(self.faults, str) else "custom"

    _default_surface = field_validator("default_surface")(_check_surface)

    @field_validator("decision_hz")
    @classmethod
    def _divides(cls, hz: int) -> int:
        if 1000 % hz:
            raise ValueError(
                f"must divide the 1000 Hz loop rate (e.g. 10, 20, 25, 50, 100), got {hz}"
            )
        return hz

    @field_validator("actuator")
    @classmethod
    def _actuator(cls, name: str) -> str:
        if name not in ACTUATORS:
            raise ValueError(f"unknown actuator {name!r}; allowed {list(ACTUATORS)}")
        return name

    @field_validator("controller")
    @classmethod
    def _controller(cls, name: str) -> str:
        if name in CONTROLLERS:
            return name
        if not is_import_path(name):
            raise ValueError(
                f"unknown controller {name!r}; allowed {list(CONTROLLERS)} or an importable "
                "'package.module:Name' (run from the directory that holds the package)"
            )
        try:
            resolve_controller(name)  # the plug-in's own failure, named (not "unknown")
        except SbwError as err:
            raise ValueError(str(err).removeprefix("controller: ")) from None
        return name

    @model_validator(mode="after")
    def _per_env(self) -> Scenario:
        if not self.segments and self.env != "sumo":
            raise ValueError(
                f"segments: at least one is required on env {self.env!r} (only 'sumo' may leave "
                "them out to keep the network's friction)"
            )
        for k, seg in enumerate(self.segments):
            if seg.surface == NETWORK_SURFACE and self.env != "sumo":
                raise ValueError(
                    f"segments[{k}]: surface 'network' is only for env 'sumo' (the road and "
                    "highway-env have no friction of their own)"
                )
            if self.env == "road":
                if seg.length_m is None:
                    raise ValueError(f"segments[{k}]: 'length_m' is required on env 'road'")
                _only(seg, k, {"surface", "mu", "length_m"}, "road")
            elif self.env == "highway":
                if seg.road is None:
                    raise ValueError(
                        f"segments[{k}]: 'road' (from, to) is required on env 'highway'"
                    )
                _only(seg, k, {"surface", "mu", "road", "start_m", "end_m", "lane"}, "highway")
                start, end = (
                    seg.start_m or 0.0,
                    seg.end_m if seg.end_m is not None else float("inf"),
                )
                if end <= start:
                    raise ValueError(f"segments[{k}]: end_m must exceed start_m")
            else:
                _only(seg, k, {"surface", "mu"}, "sumo")
                if seg.mu is not None and seg.surface == NETWORK_SURFACE:
                    raise ValueError(
                        f"segments[{k}]: 'mu' sets an edge's friction; surface 'network' keeps "
                        "the network's own (leave one of them out)"
                    )
        if self.env == "highway":
            seen = set()
            for k, seg in enumerate(self.segments):
                end = seg.end_m if seg.end_m is not None else float("inf")
                key = (seg.road, seg.lane, seg.start_m or 0.0, end)
                if key in seen:
                    raise ValueError(f"segments[{k}]: duplicate segment {key}")
                seen.add(key)
        if self.duration_s < 1.0 / self.decision_hz:
            raise ValueError(
                f"duration_s: must be at least one decision step (1/decision_hz = "
                f"{1.0 / self.decision_hz:g} s), got {self.duration_s:g}"
            )
        if self.sections is not None and self.env != "road":
            raise ValueError("'sections' is only for env 'road'")
        if self.test_pad and self.env != "road":
            raise ValueError("'test_pad' is only for env 'road'")
        if self.network is not None and self.env != "sumo":
            raise ValueError("'network' is only for env 'sumo'")
        if self.env == "road" and self.speed.profile is None and self.speed.kph is None:
            raise ValueError("speed is required")
        if self.env != "road" and self.speed.profile is not None:
            raise ValueError(
                "a speed 'profile' is only for env 'road' (traffic envs use a set speed)"
            )
        return self


def _only(seg: Segment, k: int, allowed: set[str], env: str) -> None:
    given = {name for name, value in seg.model_dump().items() if value is not None}
    extra = given - allowed
    if extra:
        raise ValueError(
            f"segments[{k}]: {sorted(extra)} not allowed on env {env!r}; allowed {sorted(allowed)}"
        )


def _format_error(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(file)"
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises :class:`ConfigFileError`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigFileError(str(p), "no such file")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigFileError(str(p), f"is not a UTF-8 text (TOML) file ({err.reason})") from None
    except OSError as err:
        raise ConfigFileError(str(p), f"cannot be read ({err.strerror or err})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigFileError(str(p), f"malformed TOML: {err}") from None
    except RecursionError:  # tomllib recurses once per level of nesting
        raise ConfigFileError(
            str(p),
            "nested too deeply (tables or arrays inside each other hundreds of levels "
            "deep); a scenario or sweep needs a few levels",
        ) from None


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario mapping; errors name ``source`` and the keys."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigFileError(source, _format_error(err)) from None


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file.

    Paths in the file — a user's network, a ``policy:`` or ``torch:`` driver —
    are relative to the file and become absolute.
    """
    p = Path(path)
    data = read_toml(p)
    driver = data.get("driver")
    if isinstance(driver, dict) and isinstance(driver.get("name"), str):
        data = {**data, "driver": {**driver, "name": with_base(driver["name"], p.resolve().parent)}}
    scenario = scenario_from_dict(data, str(p))
    if scenario.network is not None:
        net = scenario.network
        base = p.resolve().parent
        resolved = Network(
            net_file=str((base / net.net_file).resolve()),
            route_file=str((base / net.route_file).resolve()),
            route_id=net.route_id,
        )
        for f in (resolved.net_file, resolved.route_file):
            if not Path(f).is_file():
                raise ConfigFileError(str(p), f"network: no such file {f}")
        scenario = scenario.model_copy(update={"network": resolved})
    return scenario


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as TOML text (round-trips through :func:`scenario_from_dict`)."""
    return _toml(scenario.model_dump(mode="json", exclude_none=True))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if not isinstance(v, float) or v == v else "nan"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def _toml(data: dict[str, Any]) -> str:
    lines: list[str] = []
    tables: list[tuple[str, dict[str, Any]]] = []
    arrays: list[tuple[str, list[dict[str, Any]]]] = []
    for key, value in data.items():
        if isinstance(value, dict) and key != "params":
            tables.append((key, value))
        elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
            arrays.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for key, table in tables:
        lines.append(f"\n[{key}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
    for key, items in arrays:
        for item in items:
            lines.append(f"\n[[{key}]]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in item.items())
    return "\n".join(lines) + "\n"
