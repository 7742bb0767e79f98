"""Fitting the artificial steering model to objective targets, (3.5).

Targets are torques the driver should feel (the steering system's own load
excluded) at given angles of a **weave** test (sinusoidal steering, ISO
13674-1 style, at two frequencies) and a **transition** test (constant-rate
ramp, ISO 13674-2 style), per speed.  For each grid speed the coefficients
``a_i, b_i ≥ 0`` of (3.11) are found by non-negative least squares (3.5) with
:func:`scipy.optimize.nnls`.  The problem has more unknowns (51) than target
points, so a small ridge term picks one solution: each coefficient is
penalised by the torque its basis function gives at a reference extreme
(``REF_ANGLE_DEG`` for stiffness, ``REF_RATE_DPS`` for damping), weighted by
``ridge``.  This keeps the fit from buying a tiny residual with convex terms
that explode outside the tested range (a hands-off return reaches thousands
of deg/s, a weave tens).  The weight is recorded in the table's metadata.

The target file is TOML, validated with pydantic: unknown keys, missing
fields, wrong types or values out of range raise
:class:`sbw_eval.errors.ConfigFileError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.optimize import nnls

from sbw_eval.errors import ConfigFileError
from sbw_eval.stack.steering_model import (
    DATA_DIR,
    LOW_SPEED_KPH,
    N_DAMP,
    N_STIFF,
    SteeringModelTable,
    ZeroSpeedParams,
    basis,
    saturate,
)

DEFAULT_TARGETS_PATH = DATA_DIR / "steering_targets.toml"
"""The shipped target set (mid-size passenger car)."""
DEFAULT_RIDGE = 0.1
"""Default ridge weight of the fit [-].

The weave and transition targets stop at a few hundred deg/s; a hands-off return
runs at thousands, where only the ridge decides how the rate terms grow.  At
1e-4 the fitted damping there overdamped the 80 km/h return (overshoot 16.1
deg against the text's 23.44); at 0.1 it overshoots 23.2 deg with 5.5 deg
remaining (text 6.07, −9 %), while the largest residual RMS over the weave and
transition targets of any grid speed grows from 0.017 to 0.022 N·m."""
REF_ANGLE_DEG = 90.0
"""Reference angle of the stiffness penalty [deg]."""
REF_RATE_DPS = 1000.0
"""Reference rate of the damping penalty [deg/s]."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Meta(_Strict):
    """Provenance block of a target file."""

    vehicle: str
    sources: list[str] = Field(min_length=1)
    notes: str = ""


class ZeroSpeed(_Strict):
    """Zero-speed model (3.7, 3.8) block."""

    k_tire_nm_per_deg: float = Field(ge=0, le=5)
    b0_nm_per_dps: float = Field(ge=0, le=1)
    f0_nm: float = Field(ge=0, le=10)
    theta_limit_deg: float = Field(gt=0, le=180)
    k0_per_s: float = Field(ge=0, le=1000)


class WeaveTarget(_Strict):
    """Target torques on the rising branch of a sinusoidal weave."""

    speed_kph: float = Field(ge=LOW_SPEED_KPH, le=250)
    frequency_hz: float = Field(gt=0, le=5)
    amplitude_deg: float = Field(gt=0, le=360)
    angle_deg: list[float] = Field(min_length=1)
    torque_nm: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> WeaveTarget:
        if len(self.angle_deg) != len(self.torque_nm):
            raise ValueError("angle_deg and torque_nm must have the same length")
        if any(abs(a) > self.amplitude_deg for a in self.angle_deg):
            raise ValueError("every angle_deg must lie within ±amplitude_deg")
        return self


class TransitionTarget(_Strict):
    """Target torques along a constant-rate steering ramp."""

    speed_kph: float = Field(ge=LOW_SPEED_KPH, le=250)
    rate_dps: float = Field(gt=0, le=1000)
    angle_deg: list[float] = Field(min_length=1)
    torque_nm: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> TransitionTarget:
        if len(self.angle_deg) != len(self.torque_nm):
            raise ValueError("angle_deg and torque_nm must have the same length")
        return self


class TargetFile(_Strict):
    """A whole target file."""

    meta: Meta
    f_sen_per_dps: float = Field(gt=0, le=100)
    zero_speed: ZeroSpeed
    weave: list[WeaveTarget] = Field(min_length=1)
    transition: list[TransitionTarget] = Field(default_factory=list)


def load_targets(path: str | Path = DEFAULT_TARGETS_PATH) -> TargetFile:
    """Read and validate a target file.

    Parameters
    ----------
    path
        TOML target file; the shipped one by default.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigFileError(str(p), "target file not found")
    try:
        raw = tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigFileError(str(p), f"is not a UTF-8 text (TOML) file ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigFileError(str(p), f"malformed TOML ({exc})") from None
    except RecursionError:  # tomllib recurses once per level of nesting
        raise ConfigFileError(
            str(p), "nested too deeply (a target file needs a few levels)"
        ) from None
    try:
        return TargetFile.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "<top level>"
        msg = (
            f"must be finite, got {err['input']}" if err["type"] == "finite_number" else err["msg"]
        )
        raise ConfigFileError(str(p), f"key '{key}': {msg}") from None


def target_points(targets: TargetFile) -> pd.DataFrame:
    """All target points as a table.

    Returns
    -------
    pandas.DataFrame
        Columns ``test`` (``weave@f Hz`` or ``transition``), ``speed_kph``,
        ``angle_deg``, ``rate_dps`` and ``torque_nm``.  For the weave the rate at
        an angle on the rising branch is ``2πf sqrt(A² − θ²)`` [deg/s].
    """
    rows: list[dict[str, Any]] = []
    for w in targets.weave:
        for ang, tq in zip(w.angle_deg, w.torque_nm, strict=True):
            rate = 2 * np.pi * w.frequency_hz * np.sqrt(max(w.amplitude_deg**2 - ang**2, 0.0))
            rows.append(
                {"test": f"weave@{w.frequency_hz:g}Hz", "speed_kph": w.speed_kph,
                 "angle_deg": ang, "rate_dps": rate, "torque_nm": tq}
            )  # fmt: skip
    for tr in targets.transition:
        for ang, tq in zip(tr.angle_deg, tr.torque_nm, strict=True):
            rows.append(
                {"test": "transition", "speed_kph": tr.speed_kph,
                 "angle_deg": ang, "rate_dps": tr.rate_dps, "torque_nm": tq}
            )  # fmt: skip
    return pd.DataFrame(rows)


def regressors(angle_deg: np.ndarray, rate_dps: np.ndarray, f_sen_per_dps: float) -> np.ndarray:
    """Regression matrix of (3.11) with ``θ_0 = 0``: one row per point, 51 columns.

    Columns ``0..19`` hold ``f_1(θ) … f_19(θ), θ`` (the ``a`` coefficients),
    columns ``20..50`` hold ``f_1(θ̇) … f_30(θ̇), sat(F_sen θ̇)`` (the ``b``).
    """
    ang = np.asarray(angle_deg, dtype=np.float64)
    rate = np.asarray(rate_dps, dtype=np.float64)
    x = np.zeros((ang.size, N_STIFF + N_DAMP))
    for r in range(ang.size):
        for i in range(1, N_STIFF):
            x[r, i - 1] = basis(i, ang[r])
        x[r, N_STIFF - 1] = ang[r]
        for i in range(1, N_DAMP):
            x[r, N_STIFF + i - 1] = basis(i, rate[r])
        x[r, N_STIFF + N_DAMP - 1] = saturate(f_sen_per_dps * rate[r])
    return x


def fit_table(
    targets: TargetFile, ridge: float = DEFAULT_RIDGE, source: str = "<targets>"
) -> SteeringModelTable:
    """Fit the coefficient table by NNLS (3.5), one grid speed at a time.

    Parameters
    ----------
    targets
        Validated target set.
    ridge
        Ridge weight (≥ 0) that makes the under-determined fit unique.
    source
        Name of the target file, recorded in the metadata.
    """
    if not np.isfinite(ridge) or ridge < 0:
        raise ConfigFileError(source, f"ridge must be finite and >= 0, got {ridge}")
    pts = target_points(targets)
    speeds = np.array(sorted(pts["speed_kph"].unique()), dtype=np.float64)
    a = np.zeros((speeds.size, N_STIFF))
    b = np.zeros((speeds.size, N_DAMP))
    residual_rms = []
    penalty = np.diag(
        regressors(np.array([REF_ANGLE_DEG]), np.array([REF_RATE_DPS]), targets.f_sen_per_dps)[0]
    )
    for k, v in enumerate(speeds):
        sel = pts[pts["speed_kph"] == v]
        x = regressors(
            sel["angle_deg"].to_numpy(), sel["rate_dps"].to_numpy(), targets.f_sen_per_dps
        )
        y = sel["torque_nm"].to_numpy()
        n_coef = x.shape[1]
        xa = np.vstack((x, np.sqrt(ridge) * penalty))
        ya = np.concatenate((y, np.zeros(n_coef)))
        coef, _ = nnls(xa, ya, maxiter=50 * n_coef)  # (3.5): min ||X c − T||², c ≥ 0
        a[k] = coef[:N_STIFF]
        b[k] = coef[N_STIFF:]
        residual_rms.append(float(np.sqrt(np.mean((x @ coef - y) ** 2))))
    z = targets.zero_speed
    return SteeringModelTable(
        speeds_kph=speeds,
        a=a,
        b=b,
        f_sen_per_dps=targets.f_sen_per_dps,
        zero_speed=ZeroSpeedParams(**z.model_dump()),
        meta={
            "targets": Path(source).name,
            "vehicle": targets.meta.vehicle,
            "ridge": ridge,
            "ridge_reference": {"angle_deg": REF_ANGLE_DEG, "rate_dps": REF_RATE_DPS},
            "residual_rms_nm": dict(zip([f"{s:g}" for s in speeds], residual_rms, strict=True)),
        },
    )


def fit_file(
    path: str | Path = DEFAULT_TARGETS_PATH, ridge: float = DEFAULT_RIDGE
) -> SteeringModelTable:
    """Load a target file and fit it; the file's SHA-256 goes into the metadata."""
    p = Path(path)
    targets = load_targets(p)
    table = fit_table(targets, ridge, str(p))
    table.meta["targets_sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
    return table


def fitted_vs_target(table: SteeringModelTable, targets: TargetFile) -> pd.DataFrame:
    """Target points with the fitted model's torque added (column ``fitted_nm``)."""
    pts = target_points(targets)
    fitted = np.empty(len(pts))
    for k, v in enumerate(pts["speed_kph"].to_numpy()):
        a, b = table.coefficients(float(v))
        x = regressors(
            np.array([pts["angle_deg"].iat[k]]),
            np.array([pts["rate_dps"].iat[k]]),
            table.f_sen_per_dps,
        )
        fitted[k] = float(x[0] @ np.concatenate((a, b)))
    out = pts.copy()
    out["fitted_nm"] = fitted
    return out


def write_table(table: SteeringModelTable, path: str | Path) -> Path:
    """Write a table as JSON atomically (temp file, then rename)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(table.to_json_dict(), indent=1, sort_keys=True) + "\n")
    tmp.replace(p)
    return p
