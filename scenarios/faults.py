"""Fault sets in scenario files: inline tables or named presets.

A scenario's ``faults`` is either the name of a preset of
``scenarios/fault_presets.toml`` (``faults = "aux_sensor"``) or an inline
table with the same keys::

    [faults]
    seed = 3
    hand_wheel_sensor = { resolution_deg = 0.5, sample_rate_hz = 200 }
    rack_sensor = { noise_std_deg = 0.01 }
    actuators = { torque_limit_nm = 1.0 }

Sensor keys (angles in degrees at this edge, SI inside):
``resolution_deg``, ``sample_rate_hz`` (must divide the 1 kHz loop rate),
``noise_std_deg``, ``bias_deg``, ``delay_ms`` (whole milliseconds),
``dropout_probability``, ``stuck_at_s``, ``from_s`` (the resolution and
rate faults start then: a fallback to a degraded sensor).  Actuator keys:
``torque_limit_nm``, ``rate_limit_nm_per_s``, ``rack_motor_lost_at_s``.
The kernel semantics are those of :mod:`sbw_eval.stack.faults`.
"""

from __future__ import annotations

import math
import tomllib
from functools import cache
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sbw_eval.errors import ConfigFileError
from sbw_eval.stack.faults import ActuatorFault, Faults, SensorFault
from scenarios.strict import reject_loose_numbers

PRESETS_PATH = Path(__file__).with_name("fault_presets.toml")
"""The shipped fault presets."""

LOOP_RATE_HZ = 1000
"""Rate of the kernel loop [Hz] (the sensor rates must divide it)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    _no_loose_numbers = field_validator("*", mode="before")(classmethod(reject_loose_numbers))


class SensorFaultSpec(_Strict):
    """One sensor's faults (degrees and milliseconds at the file's edge)."""

    resolution_deg: Annotated[float, Field(gt=0.0, le=10.0)] | None = None
    sample_rate_hz: Annotated[int, Field(ge=10, le=LOOP_RATE_HZ)] = LOOP_RATE_HZ
    noise_std_deg: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0
    bias_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 0.0
    delay_ms: Annotated[int, Field(ge=0, le=50)] = 0
    dropout_probability: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    stuck_at_s: Annotated[float, Field(ge=0.0)] | None = None
    from_s: Annotated[float, Field(ge=0.0)] | None = None

    @field_validator("sample_rate_hz")
    @classmethod
    def _divides(cls, hz: int) -> int:
        if LOOP_RATE_HZ % hz:
            raise ValueError(f"must divide the {LOOP_RATE_HZ} Hz loop rate, got {hz}")
        return hz

    def build(self) -> SensorFault:
        """The kernel-side :class:`SensorFault`."""
        return SensorFault(
            resolution_rad=None
            if self.resolution_deg is None
            else math.radians(self.resolution_deg),
            period_samples=LOOP_RATE_HZ // self.sample_rate_hz,
            noise_std_rad=math.radians(self.noise_std_deg),
            bias_rad=math.radians(self.bias_deg),
            delay_samples=self.delay_ms,
            dropout_probability=self.dropout_probability,
            stuck_at_s=self.stuck_at_s,
            from_s=self.from_s,
        )


class ActuatorFaultSpec(_Strict):
    """Motor faults."""

    torque_limit_nm: Annotated[float, Field(gt=0.0, le=100.0)] | None = None
    rate_limit_nm_per_s: Annotated[float, Field(gt=0.0, le=1e5)] | None = None
    rack_motor_lost_at_s: Annotated[float, Field(ge=0.0)] | None = None

    def build(self) -> ActuatorFault:
        """The kernel-side :class:`ActuatorFault`."""
        return ActuatorFault(
            torque_limit_nm=self.torque_limit_nm,
            rate_limit_nm_per_s=self.rate_limit_nm_per_s,
            rack_motor_lost_at_s=self.rack_motor_lost_at_s,
        )


class FaultSpec(_Strict):
    """A fault set as written in a file."""

    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    hand_wheel_sensor: SensorFaultSpec = Field(default_factory=SensorFaultSpec)
    rack_sensor: SensorFaultSpec = Field(default_factory=SensorFaultSpec)
    actuators: ActuatorFaultSpec = Field(default_factory=ActuatorFaultSpec)

    def build(self, seed_offset: int = 0) -> Faults:
        """The kernel-side :class:`Faults` (noise seed = ``seed + seed_offset``)."""
        return Faults(
            hand_wheel_sensor=self.hand_wheel_sensor.build(),
            rack_sensor=self.rack_sensor.build(),
            actuators=self.actuators.build(),
            seed=(self.seed + seed_offset) % 2**32,
        )


@cache
def presets() -> dict[str, FaultSpec]:
    """The shipped presets by name (validated once)."""
    with PRESETS_PATH.open("rb") as fh:
        data = tomllib.load(fh)
    out = {}
    for name, table in data.items():
        try:
            out[name] = FaultSpec.model_validate(table)
        except ValidationError as err:
            raise ConfigFileError(str(PRESETS_PATH), f"[{name}]: {err}") from None
    return out


def resolve(value: str | dict[str, Any] | FaultSpec) -> FaultSpec:
    """A preset name or an inline table as a :class:`FaultSpec` (raises ``ValueError``)."""
    if isinstance(value, FaultSpec):
        return value
    if isinstance(value, str):
        table = presets()
        if value not in table:
            raise ValueError(f"unknown fault preset {value!r}; allowed {sorted(table)}")
        return table[value]
    return FaultSpec.model_validate(value)
