r"""Friction-limited nonlinear tyre: the brush model with parabolic pressure.

The truth vehicle (:mod:`sbw_eval.stack.vehicle`) needs a tyre whose lateral
force saturates at the friction limit and whose aligning moment collapses
before it (SPEC 3.6): this is what makes the wheel go light on ice.  The
linear tyre of (4.1) is the estimator's assumption, not the world's.

Model
-----
Brush model, pure side slip, isotropic bristle stiffness, parabolic contact
pressure and one friction coefficient for adhesion and sliding (Pacejka,
*Tyre and Vehicle Dynamics*, 3rd ed., 2012, ch. 3, §3.2.2).  With the slip
``σ = tan α``, the tyre parameter ``θ = C_α / (3 μ F_z)`` and
``x = θ |σ|``, ``λ = 1 - x``:

.. math::

    F_y &= -\operatorname{sgn}(\alpha)\, \mu F_z (1 - \lambda^3)
           \quad (|\alpha| < \alpha_{sl}),
    \qquad F_y = -\operatorname{sgn}(\alpha)\, \mu F_z \quad \text{otherwise}

    M_z &= \operatorname{sgn}(\alpha)\, \mu F_z\, a\, x \lambda^3
           \quad (|\alpha| < \alpha_{sl}), \qquad M_z = 0 \quad \text{otherwise}

    \tan\alpha_{sl} &= 3 \mu F_z / C_\alpha

with the contact half-length ``a = 3 t_0``, so that the pneumatic trail at
zero slip is ``t_0``.  The pneumatic trail ``t_p = -M_z / F_y`` falls from
``t_0`` at zero slip to 0 at full sliding:

.. math:: t_p = 3 t_0 \lambda^3 / (3 - 3x + x^2)

(the form used here has no division by zero: ``3 - 3x + x² ≥ 3/4``).

Sign convention
---------------
The slip angle ``α`` is the angle from the wheel heading to the velocity of
the contact centre, positive counter-clockwise seen from above (vehicle
frame: x forward, y left, z up).  A positive slip angle gives a negative
(rightward) force, ``F_y ≈ -C_α α`` in the linear range, and a positive
aligning moment ``M_z = -t_p F_y`` that turns the wheel towards its velocity.
The mechanical (caster) trail is not part of the tyre; the vehicle adds it.

Swapping the tyre
-----------------
The vehicle calls one function with the signature of :func:`tyre_forces_tan`::

    tyre(tan_alpha, fz_n, mu, c_alpha_n_per_rad, trail_m) -> (fy_n, mz_nm)

all floats, compiled with :func:`sbw_eval.stack.jit.njit`.  The slip is handed
over as ``tan α`` (the brush model depends on nothing else, and the vehicle gets
it from the contact velocities without an ``atan2``/``tan`` pair — the hot loop
runs it at 1 kHz).  Any function with that signature (for instance
:func:`linear_tyre_forces_tan`, or a Dugoff or Magic Formula tyre written the
same way) can be handed to :func:`sbw_eval.stack.vehicle.make_vehicle_kernels`;
``tan α = ±inf`` means the contact slides sideways at 90 deg.  A tyre must return finite
values for every finite input, including ``fz_n ≤ 0`` (a lifted wheel) and
``mu ≤ 0`` (no grip), for which the brush tyre returns zero.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from sbw_eval.stack.jit import njit
from sbw_eval.validation import finite_array, non_negative, positive

TyreFn = Callable[[float, float, float, float, float], tuple[float, float]]
"""Signature of a tyre: ``(tan_alpha, fz_n, mu, c_alpha_n_per_rad, trail_m) -> (fy_n, mz_nm)``."""


@njit
def wrap_angle(angle: float) -> float:
    """Wrap an angle into ``(-π, π]`` [rad]."""
    if -np.pi < angle <= np.pi:
        return angle
    out = np.arctan2(np.sin(angle), np.cos(angle))
    if out <= -np.pi:
        out = np.pi
    return out


@njit
def sliding_slip_angle(fz: float, mu: float, c_alpha: float) -> float:
    """Slip angle at which the whole contact patch slides.

    Parameters
    ----------
    fz
        Vertical load [N], > 0.
    mu
        Friction coefficient [-], > 0.
    c_alpha
        Cornering stiffness [N/rad], > 0.

    Returns
    -------
    float
        ``α_sl = atan(3 μ F_z / C_α)`` [rad] (brush model, parabolic pressure).
    """
    return np.arctan(3.0 * mu * fz / c_alpha)  # (brush α_sl)


@njit
def slip_tangent(alpha: float) -> float:
    """``tan α`` of a slip angle, ``±inf`` at and beyond ±90 deg (wrapped to (−π, π])."""
    a = wrap_angle(alpha)
    if abs(a) >= 0.5 * np.pi:
        return np.inf if a > 0.0 else -np.inf
    return np.tan(a)


@njit
def _brush_slip_fraction(alpha: float, fz: float, mu: float, c_alpha: float) -> float:
    """Return ``x = θ |tan α|`` clipped to [0, 1]; 1 means full sliding."""
    theta = c_alpha / (3.0 * mu * fz)  # brush tyre parameter θ
    # x ≥ 1 exactly when |α| ≥ α_sl = atan(3 μ F_z / C_α)
    return min(theta * abs(slip_tangent(alpha)), 1.0)


@njit
def brush_tyre_forces_tan(
    tan_alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """Lateral force and aligning moment of the brush tyre for a slip ``tan α``.

    Parameters
    ----------
    tan_alpha
        Tangent of the slip angle [-] (``±inf``: sliding sideways).
    fz, mu, c_alpha, trail0
        As :func:`brush_tyre_forces`.

    Returns
    -------
    tuple of float
        ``F_y`` [N] and ``M_z`` [N·m].
    """
    if fz <= 0.0 or mu <= 0.0 or c_alpha <= 0.0 or tan_alpha == 0.0:
        return 0.0, 0.0
    sgn = 1.0 if tan_alpha > 0.0 else -1.0
    # x = θ |tan α|; x ≥ 1 exactly when |α| ≥ α_sl = atan(3 μ F_z / C_α)
    x = min(c_alpha / (3.0 * mu * fz) * abs(tan_alpha), 1.0)
    lam = 1.0 - x
    lam3 = lam * lam * lam
    fy = -sgn * mu * fz * (1.0 - lam3)  # (brush F_y), Pacejka §3.2.2
    mz = sgn * mu * fz * (3.0 * trail0) * x * lam3  # (brush M_z), a = 3 t_0
    return fy, mz


@njit
def brush_tyre_forces(
    alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """Lateral force and aligning moment of the brush tyre.

    Parameters
    ----------
    alpha
        Slip angle [rad] (sign convention in the module docstring).
    fz
        Vertical load [N]; ``≤ 0`` means a lifted wheel (zero output).
    mu
        Tyre-road friction coefficient [-]; ``≤ 0`` gives zero output.
    c_alpha
        Cornering stiffness ``C_α`` [N/rad], > 0.
    trail0
        Pneumatic trail at zero slip ``t_0`` [m], ``≥ 0``; contact
        half-length ``a = 3 t_0``.

    Returns
    -------
    tuple of float
        ``F_y`` [N] and ``M_z`` [N·m].  ``|F_y| ≤ μ F_z`` always, with
        equality at and beyond ``α_sl``, where ``M_z = 0``.
    """
    return brush_tyre_forces_tan(slip_tangent(alpha), fz, mu, c_alpha, trail0)


@njit
def brush_pneumatic_trail(
    alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> float:
    """Pneumatic trail ``t_p = -M_z / F_y`` of the brush tyre [m].

    Parameters
    ----------
    alpha, fz, mu, c_alpha, trail0
        As in :func:`brush_tyre_forces` [rad, N, -, N/rad, m].

    Returns
    -------
    float
        ``3 t_0 λ³ / (3 - 3x + x²)`` [m]: ``t_0`` at zero slip, 0 at and
        beyond full sliding (and 0 for a lifted wheel or ``μ ≤ 0``).
    """
    if fz <= 0.0 or mu <= 0.0 or c_alpha <= 0.0:
        return 0.0
    x = _brush_slip_fraction(alpha, fz, mu, c_alpha)
    lam = 1.0 - x
    return 3.0 * trail0 * lam * lam * lam / (3.0 - 3.0 * x + x * x)  # (brush t_p)


@njit
def tyre_forces(
    alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """The tyre the truth vehicle uses by default: the brush tyre.

    This is the swap point: the vehicle calls a function with exactly this
    signature (see the module docstring).

    Parameters
    ----------
    alpha
        Slip angle [rad].
    fz
        Vertical load [N].
    mu
        Friction coefficient [-].
    c_alpha
        Cornering stiffness [N/rad].
    trail0
        Pneumatic trail at zero slip [m].

    Returns
    -------
    tuple of float
        Lateral force ``F_y`` [N] and aligning moment ``M_z`` [N·m].
    """
    return brush_tyre_forces(alpha, fz, mu, c_alpha, trail0)


@njit
def linear_tyre_forces(
    alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """Linear tyre of (4.1), no friction limit: ``F_y = -C_α α``, ``M_z = -t_0 F_y``.

    The estimator's assumption, offered with the same signature as
    :func:`tyre_forces` for comparisons.  ``fz`` and ``mu`` are ignored.

    Parameters
    ----------
    alpha, fz, mu, c_alpha, trail0
        As in :func:`tyre_forces` [rad, N, -, N/rad, m].

    Returns
    -------
    tuple of float
        ``F_y`` [N] and ``M_z`` [N·m].
    """
    fy = -c_alpha * wrap_angle(alpha)  # (4.1)
    return fy, -trail0 * fy


@njit
def tyre_forces_tan(
    tan_alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """The vehicle's swap point: the brush tyre for a slip given as ``tan α``.

    See the module docstring; the arguments are those of
    :func:`brush_tyre_forces_tan`.
    """
    return brush_tyre_forces_tan(tan_alpha, fz, mu, c_alpha, trail0)


@njit
def linear_tyre_forces_tan(
    tan_alpha: float, fz: float, mu: float, c_alpha: float, trail0: float
) -> tuple[float, float]:
    """:func:`linear_tyre_forces` for a slip given as ``tan α`` (exactly linear in α)."""
    return linear_tyre_forces(np.arctan(tan_alpha), fz, mu, c_alpha, trail0)


def brush_tyre_curve(
    alpha_rad: npt.ArrayLike,
    *,
    fz_n: float,
    mu: float,
    c_alpha_n_per_rad: float,
    trail_m: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Evaluate the brush tyre over an array of slip angles (validated).

    Parameters
    ----------
    alpha_rad
        Slip angles [rad], any shape.
    fz_n
        Vertical load [N], > 0.
    mu
        Friction coefficient [-], > 0.
    c_alpha_n_per_rad
        Cornering stiffness [N/rad], > 0.
    trail_m
        Pneumatic trail at zero slip [m], ``≥ 0``.

    Returns
    -------
    tuple of ndarray
        ``F_y`` [N] and ``M_z`` [N·m], same shape as ``alpha_rad``.

    Raises
    ------
    sbw_eval.errors.ParameterError
        Naming the offending argument.
    """
    alpha = finite_array("alpha_rad", alpha_rad)
    fz = positive("fz_n", fz_n)
    mu_v = positive("mu", mu)
    c = positive("c_alpha_n_per_rad", c_alpha_n_per_rad)
    t0 = non_negative("trail_m", trail_m)
    fy = np.empty(alpha.shape)
    mz = np.empty(alpha.shape)
    for i, a in enumerate(alpha.ravel()):
        fy.flat[i], mz.flat[i] = brush_tyre_forces(float(a), fz, mu_v, c, t0)
    return fy, mz
