r"""Lateral load model of the rack, (4.3)–(4.8): ``K̄_r(v) = A_3 v² / (A_1 + A_2 v²)``.

The estimator's view of the road: a linear tyre (4.1) on a steady-state linear
bicycle model (4.2)–(4.4) gives the front-axle lateral force per unit road-wheel
angle; the aligning moment is that force times the trail (4.5), and it reaches
the rack through the tie rods and the steering arm (4.6), (4.7).

Everything is expressed in **rack-steer coordinates** (SPEC §2): the rack
position converted to an equivalent steering-wheel angle ``θ_r = G_r x_r``
[rad] and the rack load as a torque [N·m] about that angle.  The road-wheel
angle is ``δ_f = θ_r / N`` with the overall steering ratio ``N``, so by virtual
work the rack-steer load torque is ``M_al / N``; the steering-arm length
``l_arm`` (4.6) and the tie-rod angle ``φ`` (4.7) are absorbed in ``N`` (they
only fix how a rack displacement maps to a wheel angle).

The vehicle parameters are those of the truth vehicle,
:class:`sbw_eval.stack.vehicle.VehicleParams` (one place for the car).

Derivation (per-axle cornering stiffnesses ``C_f``, ``C_r``, wheelbase
``L = a + b``, ``a`` CG→front, ``b`` CG→rear).  In steady state the yaw moment
balance gives ``F_yf = m a_y b / L`` and the steer angle is
``δ_f = L a_y / v² + K_us a_y`` with the understeer gradient
``K_us = (m/L)(b/C_f − a/C_r)``.  Hence

.. math:: F_{yf,ss} = \frac{m\,b\,v^2}{L^2 + m\,v^2 (b/C_f - a/C_r)}\,\delta_f

which is (4.4) divided through by ``C_f C_r``.  (The OCR of (4.4) drops the
factor ``b`` in the numerator, without which the result is not a force, and
carries a factor 2 because the dissertation's stiffnesses are per tyre; here
they are per axle.)  With ``M_al = F_yf (t_m + t_p)`` (4.5) and the rack-steer
torque ``M_al / N`` at ``δ_f = θ_r / N``:

.. math:: \bar K_r(v) = \frac{A_3 v^2}{A_1 + A_2 v^2},\quad
          A_1 = L^2,\; A_2 = m (b/C_f - a/C_r),\; A_3 = \frac{m\,b\,(t_m + t_p)}{N^2}

with ``A_1`` [m²], ``A_2`` [s²] (per rad, dimensionless) and ``A_3`` [kg·m²],
so ``K̄_r`` is in [N·m/rad] of rack steer.  ``K̄_r(0) = 0`` and
``K̄_r → A_3/A_2`` as ``v → ∞``; the model requires an understeering vehicle
(``A_2 > 0``), otherwise it has a pole at the critical speed.

The linear model represents the **nominal road, dry asphalt, μ = 0.85**
(:data:`NOMINAL_FRICTION`); μ itself does not enter it (a linear tyre does not
saturate).  On a real (saturating) tyre the pneumatic trail collapses as the
tyre works harder, so a dry road read through the raw linear ``K̄_r`` gives a
stiffness ratio of 0.8–0.9 rather than 1 at 0.3 g (SPEC §3.5 traps).  As the
dissertation did for Fig. 4.2 (``A_1..A_3`` tuned to constant-steering runs on
dry), the model is meant to be calibrated: :meth:`LateralLoadModel.calibrated`
rescales ``A_3`` by a factor found elsewhere (against the truth model) so that
dry reads ≈ 1 where drivers are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError
from sbw_eval.stack.jit import njit
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.validation import finite_array, in_range, non_negative, positive

NOMINAL_FRICTION = 0.85
"""Friction coefficient of the nominal road the model represents (dry asphalt) [-].

Documentation of the operating point: it does not enter the linear formula
(4.8).  It is a property of the road, not of the vehicle, so it is not a
field of :class:`~sbw_eval.stack.vehicle.VehicleParams`.
"""


@njit
def lateral_stiffness(speed: float, a1: float, a2: float, a3: float) -> float:
    """Rack-steer stiffness of the lateral load model, (4.8).

    Parameters
    ----------
    speed
        Longitudinal speed ``v`` [m/s].
    a1, a2, a3
        Model constants ``A_1`` [m²], ``A_2`` [s²], ``A_3`` [kg·m²].

    Returns
    -------
    float
        ``K̄_r(v) = A_3 v² / (A_1 + A_2 v²)`` [N·m/rad].
    """
    v2 = speed * speed
    return a3 * v2 / (a1 + a2 * v2)  # (4.8)


N_DYNAMICS = 8
"""Parameters of the load dynamics (:meth:`LateralLoadModel.dynamics_array`):
``[m, I_z, a, b, C_f, C_r, σ, N]``; all zero for the steady-state model."""
N_DYNAMICS_STATE = 4
"""States of the load dynamics: ``[v_y, r, s_f, s_r]`` [m/s, rad/s, -, -]."""
DYNAMICS_MIN_SPEED_MPS = 1.0
"""Below this speed the load dynamics are held at their steady state [m/s]: the
single-track model's tyre springs are undamped at standstill, and the estimator
does not run below 10 km/h anyway."""


@njit
def _dynamics_rates(
    x: np.ndarray, delta: float, speed: float, d: np.ndarray
) -> tuple[float, float, float, float]:
    """``d/dt [v_y, r, s_f, s_r]`` of the linear single-track model with relaxation."""
    vy, r, sf, sr = x[0], x[1], x[2], x[3]
    inv_sigma = 1.0 / d[6]
    fyf = -d[4] * sf  # linear tyre (4.1) at the relaxed slip
    fyr = -d[5] * sr
    dvy = (fyf + fyr) / d[0] - speed * r  # m (v̇_y + v r) = F_yf + F_yr
    dr = (d[2] * fyf - d[3] * fyr) / d[1]  # I_z ṙ = a F_yf − b F_yr
    dsf = (vy + d[2] * r - speed * delta - speed * sf) * inv_sigma  # σ ṡ = v_wy − v s
    dsr = (vy - d[3] * r - speed * sr) * inv_sigma
    return dvy, dr, dsf, dsr


@njit
def dynamics_steady_state(x: np.ndarray, theta: float, speed: float, d: np.ndarray) -> None:
    """Set ``x`` to the steady state of the load dynamics at rack steer ``theta`` [rad]."""
    ell = d[2] + d[3]
    delta = theta / d[7]
    kus = d[0] / ell * (d[3] / d[4] - d[2] / d[5])
    r = speed * delta / (ell + kus * speed * speed)  # steady-state yaw rate
    ay = speed * r
    sf = -(d[0] * d[3] / ell * ay) / d[4]  # F_yf = m b a_y / L
    sr = -(d[0] * d[2] / ell * ay) / d[5]  # F_yr = m a a_y / L
    x[0] = speed * sr + d[3] * r
    x[1] = r
    x[2] = sf
    x[3] = sr


@njit
def dynamic_steer_step(
    x: np.ndarray, theta: float, speed: float, d: np.ndarray, dt: float
) -> float:
    """Advance the load dynamics over one sample and return the dynamic rack steer [rad].

    The rack-steer angle whose **steady-state** front-axle force equals the
    force the linear single-track model with tyre relaxation carries now
    (:class:`LateralLoadModel`, "Load dynamics"): ``θ_d = θ_r`` in steady
    state, lagging it at a weave as the truth vehicle's load does.

    Parameters
    ----------
    x
        State ``[v_y, r, s_f, s_r]`` (:data:`N_DYNAMICS_STATE`), advanced in place.
    theta
        Rack steer ``θ_r`` [rad] over the sample.
    speed
        Speed ``v`` [m/s].
    d
        :meth:`LateralLoadModel.dynamics_array`; ``d[0] = 0`` (no dynamics)
        returns ``theta`` unchanged.
    dt
        Sample time [s].

    Returns
    -------
    float
        ``θ_d`` [rad] at the start of the sample (the force acting over it, as
        the truth vehicle's outputs); ``theta`` below :data:`DYNAMICS_MIN_SPEED_MPS`,
        where the state is held at its steady state.
    """
    if d[0] <= 0.0:
        return theta
    if speed < DYNAMICS_MIN_SPEED_MPS:
        dynamics_steady_state(x, theta, speed, d)
        return theta
    ell = d[2] + d[3]
    a2 = d[0] * (d[3] / d[4] - d[2] / d[5])
    gain = d[0] * d[3] * speed * speed / (ell * ell + a2 * speed * speed)  # F_yf,ss / δ (4.4)
    theta_d = -d[4] * x[2] / gain * d[7]
    delta = theta / d[7]
    k1 = _dynamics_rates(x, delta, speed, d)  # Heun (RK2)
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    x[0] = x0 + dt * k1[0]
    x[1] = x1 + dt * k1[1]
    x[2] = x2 + dt * k1[2]
    x[3] = x3 + dt * k1[3]
    k2 = _dynamics_rates(x, delta, speed, d)
    x[0] = x0 + 0.5 * dt * (k1[0] + k2[0])
    x[1] = x1 + 0.5 * dt * (k1[1] + k2[1])
    x[2] = x2 + 0.5 * dt * (k1[2] + k2[2])
    x[3] = x3 + 0.5 * dt * (k1[3] + k2[3])
    return theta_d


@njit
def dynamic_steer_series(
    theta: np.ndarray, speed: np.ndarray, d: np.ndarray, dt: float
) -> np.ndarray:
    """:func:`dynamic_steer_step` over a record, from the steady state at its first sample."""
    n = theta.shape[0]
    out = np.empty(n)
    x = np.zeros(N_DYNAMICS_STATE)
    if n == 0:
        return out
    if d[0] > 0.0:
        dynamics_steady_state(x, theta[0], speed[0], d)
    for k in range(n):
        out[k] = dynamic_steer_step(x, theta[k], speed[k], d, dt)
    return out


MAX_TYRE_DAMPING_POINTS = 16
"""Longest speed table of the nominal tyre damping (kernel configuration columns)."""


@njit
def tyre_damping_at(speed: float, speeds: np.ndarray, values: np.ndarray, n: int) -> float:
    """Nominal tyre damping at ``speed`` [N·m·s/rad]: linear in the table, held beyond it.

    Parameters
    ----------
    speed
        Longitudinal speed [m/s].
    speeds, values
        Table of speeds [m/s] (ascending) and damping [N·m·s/rad]; the first
        ``n`` entries are used.
    n
        Table length; 0 gives 0 (no tyre damping in the model).
    """
    if n == 0:
        return 0.0
    if speed <= speeds[0]:
        return values[0]
    for j in range(1, n):
        if speed <= speeds[j]:
            w = (speed - speeds[j - 1]) / (speeds[j] - speeds[j - 1])
            return values[j - 1] + w * (values[j] - values[j - 1])
    return values[n - 1]


@dataclass(frozen=True, kw_only=True)
class LateralLoadModel:
    """Constants of ``K̄_r(v) = A_3 v² / (A_1 + A_2 v²)`` (4.8), rack-steer N·m/rad.

    Build it from vehicle parameters with :meth:`from_vehicle`; rescale it to
    calibration data with :meth:`calibrated`.

    Attributes
    ----------
    a1_m2
        ``A_1`` [m²], > 0.
    a2_s2
        ``A_2`` [s²] (per rad), > 0 (understeer).
    a3_kgm2
        ``A_3`` [kg·m²], > 0.
    calibration_factor
        Product of all factors applied to ``A_3`` by :meth:`calibrated` [-];
        1 for the raw bicycle model.  Informational.
    tyre_damping_speeds_mps, tyre_damping_nms_per_rad
        Optional table of the nominal **tyre damping** ``b̄_t(v)``: speeds
        [m/s] (strictly increasing, >= 0) and values [N·m·s/rad], at most
        :data:`MAX_TYRE_DAMPING_POINTS`; empty (the default) for none.  The
        steady-state model (4.8) has no rate term, but the tyre's load on the
        rack lags or leads the steer through the yaw and sideslip dynamics:
        during a weave it carries a component in phase with the rack rate,
        +1 N·m·s/rad at 35 km/h and −1.4 at 80 km/h on the default car.  The
        estimator subtracts ``b̄_t(v) θ̇̂_r`` from ``Y`` as a known term, like the
        inertia term, so that neither the rack's damping state nor ``Δ_k``
        has to absorb it.  Calibrated on dry runs like ``A_1..A_3``
        (:func:`sbw_eval.studies.calibration.calibrate_tyre_damping`).
    dynamics
        The vehicle whose linear single-track dynamics **with tyre relaxation**
        shape the load (see "Load dynamics" below), or ``None`` for the
        steady-state model (4.8) alone.

    Notes
    -----
    **Load dynamics.**  (4.8) is the steady state of the linear bicycle; at a
    weave the truth vehicle's load lags the steer through the yaw and
    sideslip modes and through the tyres' relaxation (a lag of ``σ/v``,
    :mod:`sbw_eval.stack.vehicle`), a lag that grows with the frequency and
    falls with speed.  With ``dynamics`` set, the stiffness column of the
    estimator is ``K̄_r(v) θ_d`` instead of ``K̄_r(v) θ_r``: ``θ_d`` is the rack
    steer whose steady-state front force equals the force of the linear
    single-track model with relaxation driven by ``θ_r`` now
    (:func:`dynamic_steer_step`; ``θ_d = θ_r`` in steady state).  The same
    dynamics shape the windowed truth's column (:mod:`sbw_eval.stack.truth`),
    so that ``Δ`` stays a road reading (≈ 1 on dry) at every weave frequency
    instead of carrying the vehicle's own frequency response.
    """

    a1_m2: float
    a2_s2: float
    a3_kgm2: float
    calibration_factor: float = 1.0
    tyre_damping_speeds_mps: tuple[float, ...] = ()
    tyre_damping_nms_per_rad: tuple[float, ...] = ()
    dynamics: VehicleParams | None = None

    def __post_init__(self) -> None:
        positive("a1_m2", self.a1_m2)
        positive("a2_s2", self.a2_s2)
        positive("a3_kgm2", self.a3_kgm2)
        positive("calibration_factor", self.calibration_factor)
        speeds = finite_array("tyre_damping_speeds_mps", np.asarray(self.tyre_damping_speeds_mps))
        values = finite_array("tyre_damping_nms_per_rad", np.asarray(self.tyre_damping_nms_per_rad))
        if speeds.shape != values.shape or speeds.ndim != 1:
            raise ParameterError(
                "tyre_damping_nms_per_rad",
                f"must have one value per speed ({speeds.size}), got {values.size}",
            )
        if speeds.size > MAX_TYRE_DAMPING_POINTS:
            raise ParameterError(
                "tyre_damping_speeds_mps", f"at most {MAX_TYRE_DAMPING_POINTS} points"
            )
        if speeds.size and (speeds[0] < 0.0 or np.any(np.diff(speeds) <= 0.0)):
            raise ParameterError("tyre_damping_speeds_mps", "must be >= 0 and strictly increasing")

    def dynamics_array(self) -> npt.NDArray[np.float64]:
        """``[m, I_z, a, b, C_f, C_r, σ, N]`` of the load dynamics (zeros: none), (N_DYNAMICS,)."""
        out = np.zeros(N_DYNAMICS)
        v = self.dynamics
        if v is None or v.relaxation_length_m <= 0.0:
            return out
        out[:] = (
            v.mass_kg, v.yaw_inertia_kgm2, v.cg_to_front_m, v.cg_to_rear_m,
            v.cornering_stiffness_front_n_per_rad, v.cornering_stiffness_rear_n_per_rad,
            v.relaxation_length_m, v.steering_ratio,
        )  # fmt: skip
        return out

    def tyre_damping_table(self) -> tuple[np.ndarray, np.ndarray]:
        """The tyre-damping table as arrays ``(speeds [m/s], values [N·m·s/rad])``."""
        return (
            np.asarray(self.tyre_damping_speeds_mps, dtype=np.float64),
            np.asarray(self.tyre_damping_nms_per_rad, dtype=np.float64),
        )

    def tyre_damping(self, speed_mps: float) -> float:
        """Nominal tyre damping ``b̄_t(v)`` [N·m·s/rad] (0 without a table)."""
        v = non_negative("speed_mps", speed_mps)
        speeds, values = self.tyre_damping_table()
        return float(tyre_damping_at(v, speeds, values, speeds.size))

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams | None = None) -> LateralLoadModel:
        """Derive ``A_1..A_3`` from the steady-state linear bicycle model (4.3)–(4.7).

        Parameters
        ----------
        vehicle
            Vehicle parameters (:class:`sbw_eval.stack.vehicle.VehicleParams`,
            the truth vehicle's); its defaults if omitted.  Uses ``mass_kg``,
            ``cg_to_front_m``, ``cg_to_rear_m``,
            ``cornering_stiffness_front_n_per_rad``,
            ``cornering_stiffness_rear_n_per_rad``, ``mechanical_trail_m``,
            ``pneumatic_trail_m`` and ``steering_ratio``.

        Returns
        -------
        LateralLoadModel
            ``A_1 = L²``, ``A_2 = m (b/C_f − a/C_r) = K_us L``,
            ``A_3 = m b (t_m + t_p) / N²``, with the vehicle's load dynamics.

        Raises
        ------
        ParameterError
            The trails sum to zero (``pneumatic_trail_m``), or the vehicle does
            not understeer, ``b/C_f − a/C_r <= 0``
            (``cornering_stiffness_rear_n_per_rad``): the model would have a
            pole at the critical speed.
        """
        p = VehicleParams() if vehicle is None else vehicle
        trail = p.mechanical_trail_m + p.pneumatic_trail_m  # (4.5)
        if trail <= 0.0:
            raise ParameterError(
                "pneumatic_trail_m", "mechanical_trail_m + pneumatic_trail_m must be > 0"
            )
        a1 = p.wheelbase_m**2  # (4.4)
        # A_2 = m (b/C_f − a/C_r) = K_us L with K_us = (m/L)(b/C_f − a/C_r)  (4.4)
        a2 = p.understeer_gradient_rad_s2_per_m() * p.wheelbase_m
        if a2 <= 0.0:
            raise ParameterError(
                "cornering_stiffness_rear_n_per_rad",
                "the vehicle must understeer: cg_to_rear_m/cornering_stiffness_front_n_per_rad"
                " - cg_to_front_m/cornering_stiffness_rear_n_per_rad must be > 0, got "
                f"{a2 / p.mass_kg:g} rad/N",
            )
        a3 = p.mass_kg * p.cg_to_rear_m * trail / p.steering_ratio**2  # (4.4)–(4.7)
        return cls(a1_m2=a1, a2_s2=a2, a3_kgm2=a3, dynamics=p)

    def calibrated(self, factor: float) -> LateralLoadModel:
        """Return a copy with ``A_3`` multiplied by ``factor``.

        Parameters
        ----------
        factor
            Calibration factor [-], in (0, 100]: the ratio of the stiffness the
            dry reference runs show to the one this model predicts (so that
            dry reads ``Δ_k ≈ 1`` afterwards).

        Returns
        -------
        LateralLoadModel
            The rescaled model; ``calibration_factor`` accumulates.
        """
        f = in_range("factor", factor, 0.0, 100.0, low_open=True)
        return LateralLoadModel(
            a1_m2=self.a1_m2,
            a2_s2=self.a2_s2,
            a3_kgm2=self.a3_kgm2 * f,
            calibration_factor=self.calibration_factor * f,
            tyre_damping_speeds_mps=self.tyre_damping_speeds_mps,
            tyre_damping_nms_per_rad=self.tyre_damping_nms_per_rad,
            dynamics=self.dynamics,
        )

    @property
    def high_speed_limit_nm_per_rad(self) -> float:
        """``lim_{v→∞} K̄_r(v) = A_3 / A_2`` [N·m/rad]."""
        return self.a3_kgm2 / self.a2_s2

    def as_array(self) -> npt.NDArray[np.float64]:
        """Return ``[A_1, A_2, A_3]`` for the compiled kernels."""
        return np.array([self.a1_m2, self.a2_s2, self.a3_kgm2])

    @overload
    def stiffness_nm_per_rad(self, speed_mps: float) -> float: ...

    @overload
    def stiffness_nm_per_rad(
        self, speed_mps: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]: ...

    def stiffness_nm_per_rad(
        self, speed_mps: float | npt.NDArray[np.float64]
    ) -> float | npt.NDArray[np.float64]:
        """Evaluate ``K̄_r(v)`` (4.8).

        Parameters
        ----------
        speed_mps
            Longitudinal speed ``v`` [m/s], finite and >= 0; scalar or array.

        Returns
        -------
        float or numpy.ndarray
            Rack-steer stiffness [N·m/rad], same shape as ``speed_mps``.

        Raises
        ------
        ParameterError
            ``speed_mps`` is non-finite or negative.
        """
        if np.ndim(speed_mps) == 0:
            v = non_negative("speed_mps", speed_mps)
            return float(lateral_stiffness(v, self.a1_m2, self.a2_s2, self.a3_kgm2))
        arr = finite_array("speed_mps", speed_mps)
        if np.any(arr < 0.0):
            bad = int(np.flatnonzero(arr < 0.0)[0])
            raise ParameterError("speed_mps", f"must be >= 0; entry {bad} is {arr.ravel()[bad]}")
        v2 = arr * arr
        return np.asarray(self.a3_kgm2 * v2 / (self.a1_m2 + self.a2_s2 * v2))  # (4.8)
