"""Artificial steering model, chapter 3: (3.2)–(3.11).

The model gives the torque the driver should feel, excluding the steering
system's own load, as a sum of predefined basis functions (3.3) of the angle
(stiffness, 3.2) and of the angular rate (damping and friction, 3.4), with
coefficients tabulated over speed and interpolated linearly (3.6).  At zero
speed a separate model with a moving elastic equilibrium applies (3.7, 3.8);
between 0 and 10 km/h the two are blended (3.8–3.10).

Units: the basis functions take their argument in **degrees** (deg, deg/s),
as in the dissertation; the public functions here take SI (rad, rad/s) and
convert.  Coefficients are in N·m per unit basis value.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.stack.jit import njit
from sbw_eval.validation import in_range, non_negative, positive

RAD2DEG = 180.0 / np.pi
"""Degrees per radian [deg/rad]."""
N_STIFF = 20
"""Number of stiffness coefficients ``a_1 … a_20`` (3.11)."""
N_DAMP = 31
"""Number of damping coefficients ``b_1 … b_31`` (3.4); ``b_31`` is friction."""
LOW_SPEED_KPH = 10.0
"""Upper end of the low-speed blend [km/h] (3.8–3.10)."""


def exact_dot(u: Iterable[float], v: Iterable[float]) -> float:
    """Σ u_i v_i rounded once, to the float nearest the exact sum.

    The margins of chapter 5 are taken from (6.4)'s sums; ``numpy.dot`` goes
    through BLAS, whose kernel (chosen per CPU, or by ``OPENBLAS_CORETYPE``)
    orders, blocks and fuses the products differently, so the last bit of a
    margin depended on the machine.  The sum is formed in exact rational
    arithmetic and rounded once: the same float on every machine, whatever
    the order.  For short vectors only (tens of terms).
    """
    pairs = list(zip(u, v, strict=True))
    return float(sum((Fraction(float(x)) * Fraction(float(y)) for x, y in pairs), Fraction(0)))


DATA_DIR = Path(__file__).resolve().parent.parent / "data"
DEFAULT_TABLE_PATH = DATA_DIR / "steering_table.json"
"""The shipped coefficient table, produced by ``sbw-eval fit``."""


@njit
def basis(i: int, x: float) -> float:
    """Predefined function ``f_i`` (3.3).

    Parameters
    ----------
    i
        Index, 1 … 30.  ``f_20(x) = x``; ``i < 20`` concave, ``i > 20`` convex.
    x
        Argument [deg or deg/s].

    Returns
    -------
    float
        ``((|x| + 1)^((i+20)/40) - 1) · sgn(x)``.
    """
    p = (i + 20) / 40.0
    return ((abs(x) + 1.0) ** p - 1.0) * np.sign(x)  # (3.3)


def basis_slope_at_zero(i: int) -> float:
    """Derivative of ``f_i`` at the origin, ``(i+20)/40`` [1/deg]."""
    return (i + 20) / 40.0


@njit
def saturate(x: float) -> float:
    """``sat(x)``: ``x`` clipped to [-1, 1]."""
    return min(1.0, max(-1.0, x))


@njit
def interp_coefficients(
    speed_kph: float, grid_kph: np.ndarray, table: np.ndarray, out: np.ndarray
) -> None:
    """Interpolate a coefficient table linearly in speed, (3.6).

    Parameters
    ----------
    speed_kph
        Vehicle speed [km/h], ≥ 0.  Above the last grid speed the last row holds.
    grid_kph
        Increasing grid speeds [km/h], starting at 0 (the zero-speed set).
    table
        Coefficients, one row per grid speed.
    out
        Output row, written in place.
    """
    n = grid_kph.shape[0]
    if speed_kph >= grid_kph[n - 1]:
        out[:] = table[n - 1]
        return
    k = 0
    while k < n - 2 and speed_kph >= grid_kph[k + 1]:
        k += 1
    w = (speed_kph - grid_kph[k]) / (grid_kph[k + 1] - grid_kph[k])  # (3.6)
    for j in range(table.shape[1]):
        out[j] = (1.0 - w) * table[k, j] + w * table[k + 1, j]


@njit
def coefficient_sum(coeffs: np.ndarray, n_terms: int) -> float:
    """``Σ_{i=1..n_terms} c_i``: the constant of :func:`_basis_sum`, summed in order."""
    total_c = 0.0
    for i in range(n_terms):
        total_c += coeffs[i]
    return total_c


@njit
def _basis_sum(coeffs: np.ndarray, n_terms: int, x: float) -> float:
    """``Σ_{i=1..n_terms} c_i f_i(x)`` for ``n_terms ≤ 30``."""
    if x == 0.0:
        return 0.0
    return _basis_sum_given(coeffs, n_terms, x, coefficient_sum(coeffs, n_terms))


@njit
def _basis_sum_given(coeffs: np.ndarray, n_terms: int, x: float, total_c: float) -> float:
    """``Σ_{i=1..n_terms} c_i f_i(x)`` with ``total_c = Σ c_i`` computed once per speed.

    With ``u = (|x|+1)^(1/40)`` every term is ``u^(i+20) − 1`` (3.3), so the sum
    is ``u^21 P(u) − Σ c_i`` with the polynomial ``P(u) = Σ c_{j+1} u^j``,
    evaluated by Horner's rule in two interleaved chains (even and odd powers
    in ``u²``) to halve the dependency latency of the hot loop.  The constant
    ``Σ c_i`` changes only with the coefficients (the speed): the 1 kHz loops
    pass it in (:func:`coefficient_sum`) instead of re-summing every sample.
    """
    if x == 0.0:
        return 0.0
    ax = abs(x) + 1.0
    u = np.exp(np.log(ax) / 40.0)
    u2 = u * u
    # the coefficient of u^j in P is c_{j+1} = coeffs[j]
    even = 0.0
    odd = 0.0
    j = n_terms - 1
    if j % 2 == 0:  # highest power even: start the even chain alone
        even = coeffs[j]
        j -= 1
    while j >= 1:  # j odd here: one odd and one even coefficient per turn
        odd = odd * u2 + coeffs[j]
        even = even * u2 + coeffs[j - 1]
        j -= 2
    poly = even + u * odd  # even chain: powers 0, 2, 4, …; odd chain: 1, 3, 5, … (in u²)
    u21 = math.sqrt(ax) * u  # u^20 · u
    return (u21 * poly - total_c) * np.sign(x)


@njit
def stiffness_torque(theta: float, theta0: float, a: np.ndarray) -> float:
    """Stiffness torque (3.2)/(3.11) [N·m] at angle ``theta`` [rad].

    ``Σ_{i=1..19} a_i f_i(θ) + a_20 (θ - θ_0)`` with angles in degrees inside.
    """
    x = theta * RAD2DEG
    linear = a[N_STIFF - 1] * (x - theta0 * RAD2DEG)  # (3.11) moving equilibrium
    return linear + _basis_sum(a, N_STIFF - 1, x)  # (3.2)


@njit
def damping_torque(rate: float, b: np.ndarray) -> float:
    """Damping torque ``Σ_{i=1..30} b_i f_i(θ̇)`` (3.4) [N·m] at rate [rad/s]."""
    return _basis_sum(b, N_DAMP - 1, rate * RAD2DEG)  # (3.4)


@njit
def stiffness_torque_sum(theta: float, theta0: float, a: np.ndarray, a_sum: float) -> float:
    """:func:`stiffness_torque` with ``a_sum = coefficient_sum(a, N_STIFF - 1)`` given."""
    x = theta * RAD2DEG
    linear = a[N_STIFF - 1] * (x - theta0 * RAD2DEG)  # (3.11) moving equilibrium
    return linear + _basis_sum_given(a, N_STIFF - 1, x, a_sum)  # (3.2)


@njit
def damping_torque_sum(rate: float, b: np.ndarray, b_sum: float) -> float:
    """:func:`damping_torque` with ``b_sum = coefficient_sum(b, N_DAMP - 1)`` given."""
    return _basis_sum_given(b, N_DAMP - 1, rate * RAD2DEG, b_sum)  # (3.4)


@njit
def friction_torque(rate: float, b: np.ndarray, f_sen_per_dps: float) -> float:
    """Friction term ``b_31 sat(F_sen θ̇)`` (3.4) [N·m] at rate [rad/s]."""
    return b[N_DAMP - 1] * saturate(f_sen_per_dps * rate * RAD2DEG)  # (3.4) last term


@njit
def equilibrium_rate(theta: float, theta0: float, limit: float, k0: float) -> float:
    """Rate of the elastic equilibrium point ``θ̇_0`` [rad/s], (3.8).

    Parameters
    ----------
    theta, theta0
        Hand-wheel angle and elastic equilibrium [rad].
    limit
        Elastic limit ``θ_limit`` [rad], > 0.
    k0
        Drag rate ``k_0`` [1/s].

    Notes
    -----
    Within the elastic limit the equilibrium is frozen (3.8a); beyond it,
    it is dragged so that ``|θ - θ_0|`` relaxes back to ``θ_limit`` (3.8b):
    ``θ̇_0 = k_0 (θ - θ_0 - θ_limit · sgn(θ - θ_0))``.  The OCR of (3.8b)
    reads ``|θ_limit - θ_0| sat(·)``; we read the limit as a distance from
    the equilibrium, which the text's description (θ_limit stays 35 deg
    while θ_0 grows from 7 to 19 deg) requires.
    """
    d = theta - theta0
    if abs(d) < limit:
        return 0.0  # (3.8a)
    return k0 * (d - limit * np.sign(d))  # (3.8b)


@njit
def equilibrium_scale(speed_kph: float) -> float:
    """Fade of the elastic equilibrium with speed, (3.10): ``max(0, 1 - v/10)``."""
    if speed_kph >= LOW_SPEED_KPH:
        return 0.0
    return max(0.0, 1.0 - speed_kph / LOW_SPEED_KPH)


@dataclass(frozen=True, kw_only=True)
class ZeroSpeedParams:
    """Zero-speed model (3.7, 3.8) parameters.

    Attributes
    ----------
    k_tire_nm_per_deg
        Tyre stiffness at standstill ``k_tire`` [N·m/deg].
    b0_nm_per_dps
        Damping ``b_0`` [N·m/(deg/s)].
    f0_nm
        Friction ``F_0`` [N·m].
    theta_limit_deg
        Elastic limit ``θ_limit`` [deg], > 0 (text: 35 deg).
    k0_per_s
        Drag rate of the elastic equilibrium ``k_0`` [1/s].
    """

    k_tire_nm_per_deg: float
    b0_nm_per_dps: float
    f0_nm: float
    theta_limit_deg: float = 35.0
    k0_per_s: float = 5.0

    def __post_init__(self) -> None:
        non_negative("k_tire_nm_per_deg", self.k_tire_nm_per_deg)
        non_negative("b0_nm_per_dps", self.b0_nm_per_dps)
        non_negative("f0_nm", self.f0_nm)
        in_range("theta_limit_deg", self.theta_limit_deg, 0.0, 180.0, low_open=True)
        non_negative("k0_per_s", self.k0_per_s)


def _readonly(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, kw_only=True)
class SteeringModelTable:
    """Coefficient table of the artificial steering model.

    Attributes
    ----------
    speeds_kph
        Grid speeds [km/h] of the fitted sets, increasing, first ≥ 10.
    a
        Stiffness coefficients, shape ``(len(speeds_kph), 20)`` [N·m], ≥ 0.
    b
        Damping coefficients, shape ``(len(speeds_kph), 31)`` [N·m], ≥ 0.
    f_sen_per_dps
        Friction sensitivity ``F_sen`` [1/(deg/s)], > 0.
    zero_speed
        The zero-speed model.
    meta
        Provenance (target file, its hash, fit settings), free-form.
    """

    speeds_kph: np.ndarray
    a: np.ndarray
    b: np.ndarray
    f_sen_per_dps: float
    zero_speed: ZeroSpeedParams
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        speeds = np.asarray(self.speeds_kph, dtype=np.float64)
        a = np.asarray(self.a, dtype=np.float64)
        b = np.asarray(self.b, dtype=np.float64)
        if speeds.ndim != 1 or speeds.size < 1:
            raise ParameterError("speeds_kph", "must be a non-empty 1-D list of speeds")
        if not np.all(np.isfinite(speeds)) or speeds[0] < LOW_SPEED_KPH:
            raise ParameterError("speeds_kph", f"must be finite and start at >= {LOW_SPEED_KPH}")
        if np.any(np.diff(speeds) <= 0):
            raise ParameterError("speeds_kph", "must be strictly increasing")
        for name, arr, width in (("a", a, N_STIFF), ("b", b, N_DAMP)):
            if arr.shape != (speeds.size, width):
                raise ParameterError(
                    name, f"must have shape ({speeds.size}, {width}), got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ParameterError(name, "coefficients must be finite and >= 0")
        positive("f_sen_per_dps", self.f_sen_per_dps)
        object.__setattr__(self, "speeds_kph", _readonly(speeds))
        object.__setattr__(self, "a", _readonly(a))
        object.__setattr__(self, "b", _readonly(b))

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the full grid with the zero-speed set prepended, (3.8), (3.9).

        Returns
        -------
        grid_kph, a_full, b_full
            Speeds starting at 0 [km/h] and the coefficient rows.  At 0 km/h,
            ``a_20 = k_tire``, ``b_20 = b_0``, ``b_31 = F_0`` and all other
            coefficients are zero.
        """
        z = self.zero_speed
        a0 = np.zeros(N_STIFF)
        a0[N_STIFF - 1] = z.k_tire_nm_per_deg  # (3.9)
        b0 = np.zeros(N_DAMP)
        b0[19] = z.b0_nm_per_dps  # (3.8) b_20(0) = b_0
        b0[N_DAMP - 1] = z.f0_nm  # (3.8) b_31(0) = F_0
        grid = np.concatenate(([0.0], self.speeds_kph))
        return grid, np.vstack((a0, self.a)), np.vstack((b0, self.b))

    def coefficients(self, speed_kph: float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated ``(a, b)`` at ``speed_kph`` [km/h], (3.6)."""
        v = in_range("speed_kph", speed_kph, 0.0)
        grid, a_full, b_full = self.grid()
        a = np.empty(N_STIFF)
        b = np.empty(N_DAMP)
        interp_coefficients(v, grid, a_full, a)
        interp_coefficients(v, grid, b_full, b)
        return a, b

    def to_json_dict(self) -> dict[str, Any]:
        """Plain-data form written by ``sbw-eval fit``."""
        z = self.zero_speed
        return {
            "speeds_kph": self.speeds_kph.tolist(),
            "a": self.a.tolist(),
            "b": self.b.tolist(),
            "f_sen_per_dps": self.f_sen_per_dps,
            "zero_speed": {
                "k_tire_nm_per_deg": z.k_tire_nm_per_deg,
                "b0_nm_per_dps": z.b0_nm_per_dps,
                "f0_nm": z.f0_nm,
                "theta_limit_deg": z.theta_limit_deg,
                "k0_per_s": z.k0_per_s,
            },
            "meta": self.meta,
        }


_TABLE_KEYS = {"speeds_kph", "a", "b", "f_sen_per_dps", "zero_speed", "meta"}
_ZERO_KEYS = {"k_tire_nm_per_deg", "b0_nm_per_dps", "f0_nm", "theta_limit_deg", "k0_per_s"}


def table_from_dict(data: dict[str, Any], source: str = "<dict>") -> SteeringModelTable:
    """Build a table from its plain-data form, rejecting unknown or missing keys."""
    if not isinstance(data, dict):
        raise ConfigFileError(source, "top level must be an object")
    unknown = set(data) - _TABLE_KEYS
    missing = (_TABLE_KEYS - {"meta"}) - set(data)
    if unknown:
        raise ConfigFileError(
            source, f"unknown key(s) {sorted(unknown)}; allowed {sorted(_TABLE_KEYS)}"
        )
    if missing:
        raise ConfigFileError(source, f"missing key(s) {sorted(missing)}")
    zs = data["zero_speed"]
    if not isinstance(zs, dict) or set(zs) - _ZERO_KEYS:
        raise ConfigFileError(source, f"zero_speed: allowed keys {sorted(_ZERO_KEYS)}")
    try:
        return SteeringModelTable(
            speeds_kph=np.asarray(data["speeds_kph"], dtype=np.float64),
            a=np.asarray(data["a"], dtype=np.float64),
            b=np.asarray(data["b"], dtype=np.float64),
            f_sen_per_dps=data["f_sen_per_dps"],
            zero_speed=ZeroSpeedParams(**zs),
            meta=dict(data.get("meta", {})),
        )
    except ParameterError as exc:
        raise ConfigFileError(source, str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigFileError(source, f"bad value ({exc})") from None


def load_table(path: str | Path = DEFAULT_TABLE_PATH) -> SteeringModelTable:
    """Load a coefficient table written by ``sbw-eval fit``.

    Parameters
    ----------
    path
        JSON file; defaults to the shipped table.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigFileError(str(p), "table file not found")
    try:
        st = p.stat()
    except OSError as exc:
        raise ConfigFileError(str(p), f"cannot be read ({exc.strerror})") from None
    return _load_table(str(p), st.st_mtime_ns, st.st_size, st.st_ino)


@functools.lru_cache(maxsize=8)
def _load_table(path: str, mtime_ns: int, size: int, inode: int) -> SteeringModelTable:
    """:func:`load_table` of a file in the state its ``stat`` gives (read again once it changes).

    Every env of a batch worker loads the same table run after run (about
    0.6 ms of CPU each); the key is the file's modification time, size and
    inode, so an edited or replaced file is read anew.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise ConfigFileError(path, f"cannot be read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ConfigFileError(path, f"not valid JSON ({exc})") from None
    return table_from_dict(data, path)


@dataclass(frozen=True)
class RenderingCoefficients:
    """Linear rendering model (5.5) coefficients.

    Attributes
    ----------
    b_m
        Damping ``B_m`` [N·m·s/rad].
    f_m
        Friction ``F_m`` [N·m].
    k_f
        Friction sensitivity ``k_f`` [s/rad].
    k_m
        Stiffness ``K_m`` [N·m/rad].
    """

    b_m: float
    f_m: float
    k_f: float
    k_m: float


class ArtificialSteeringModel:
    """The artificial steering model (3.11) for users: a thin shell over a table.

    Parameters
    ----------
    table
        Coefficient table; defaults to the shipped one.
    """

    def __init__(self, table: SteeringModelTable | None = None) -> None:
        self.table = table if table is not None else load_table()

    def torque_nm(
        self, theta_rad: float, rate_rad_s: float, speed_kph: float, theta0_rad: float = 0.0
    ) -> float:
        """Model torque (3.11) [N·m] for one state.

        Parameters
        ----------
        theta_rad, rate_rad_s
            Hand-wheel angle [rad] and rate [rad/s].
        speed_kph
            Vehicle speed [km/h], ≥ 0.
        theta0_rad
            Elastic equilibrium of the zero-speed model [rad]; it is faded by
            (3.10) with speed.
        """
        a, b = self.table.coefficients(speed_kph)
        th0 = theta0_rad * equilibrium_scale(float(speed_kph))
        return float(
            stiffness_torque(theta_rad, th0, a)
            + damping_torque(rate_rad_s, b)
            + friction_torque(rate_rad_s, b, self.table.f_sen_per_dps)
        )

    def linearize(self, speed_kph: float = LOW_SPEED_KPH) -> RenderingCoefficients:
        """Coefficients of the rendering model at the origin, (6.4) with ρ = 1.

        Parameters
        ----------
        speed_kph
            Speed of the linearisation [km/h]; the dissertation uses 10 km/h,
            where damping and friction are largest.

        Notes
        -----
        ``K_m = Σ a_i f_i'(0) + a_20``, ``B_m = Σ_{i≤30} b_i f_i'(0)`` (both
        converted from per-degree to per-radian), ``F_m = b_31`` and
        ``k_f = F_sen`` [per rad/s], so ``F_m k_f`` is the friction slope of
        (5.24).
        """
        a, b = self.table.coefficients(speed_kph)
        slopes_a = [basis_slope_at_zero(i) for i in range(1, N_STIFF)] + [1.0]
        slopes_b = [basis_slope_at_zero(i) for i in range(1, N_DAMP)]
        k_m = exact_dot(a.tolist(), slopes_a) * RAD2DEG  # (6.4)
        b_m = exact_dot(b[: N_DAMP - 1].tolist(), slopes_b) * RAD2DEG  # (6.4)
        return RenderingCoefficients(
            b_m=b_m, f_m=float(b[N_DAMP - 1]), k_f=self.table.f_sen_per_dps * RAD2DEG, k_m=k_m
        )
