r"""Truth vehicle: dynamic single-track model with a friction-limited tyre (SPEC 3.6).

This is the world the estimator does not see.  It turns the front road-wheel
angle, the speed and the friction under the front axle into the tyre forces
and the rack load, in rack-steer coordinates (SPEC 2).

Model
-----
Dynamic single-track (bicycle) model, body frame x forward, y left, z up.
The longitudinal speed ``v_x`` is an input (held over a step), not a state;
the states are ``[x, y, ψ, v_y, r, s_f, s_r]`` (pose in the world frame, lateral
velocity and yaw rate at the centre of gravity, the relaxed slip tangents of the
front and rear axle, see "Tyre relaxation"):

.. math::

    \alpha_f &= \operatorname{atan2}(v_y + a r, v_x) - \delta,
    \qquad \alpha_r = \operatorname{atan2}(v_y - b r, v_x)

    m (\dot v_y + v_x r) &= F_{yf} \cos\delta + F_{yr}

    I_z \dot r &= a F_{yf} \cos\delta - b F_{yr}

    \dot x = v_x \cos\psi - v_y \sin\psi, \quad
    \dot y &= v_x \sin\psi + v_y \cos\psi, \quad \dot\psi = r

with axle forces ``F_y`` from the tyre (:func:`sbw_eval.stack.tyre.tyre_forces_tan`,
brush model by default) evaluated at the **relaxed** slip (below) and the static
axle loads ``F_zf = m g b / L``, ``F_zr = m g a / L`` (no load transfer: ``v_x``
is held).  Both axles see the friction ``μ`` of the segment under the front
axle.  Reverse driving is not modelled: a negative speed is treated as
standstill by the kernels and rejected by :func:`simulate_vehicle`.

Tyre relaxation
---------------
A tyre's force does not follow its slip at once: the carcass must deflect
first, over a rolling distance of the relaxation length ``σ`` (Pacejka 2012,
ch. 7, the stretched-string model).  Each axle carries a relaxed slip
``s = tan α'`` with (first order, the lateral deflection ``σ s``)

.. math:: \sigma \dot s = v_{wy} - v_{wx}\, s

with the contact velocity in the wheel frame, ``v_wx = v_x cos δ + u sin δ``,
``v_wy = u cos δ − v_x sin δ``, ``u = v_y + a r`` (front; ``v_wx = v_x``,
``v_wy = v_y − b r`` at the rear): at constant speed a lag of time constant
``σ / v_wx`` behind ``tan α = v_wy / v_wx``, which grows with the excitation
frequency and falls with speed.  Force **and** aligning moment are the
tyre's at ``s``.  Nothing divides by the speed: at standstill ``ṡ = v_wy/σ``
(zero with the kinematic states) and the relaxed slip holds.  The stiffest
rate ``v_wx/σ`` bounds the sub-step (``h ≤ σ/v``).  ``σ = 0`` evaluates the
tyre at the instantaneous slip (the relaxed states then follow it).  The
reported slip angles ``alpha_*`` are the geometric ones.

Low speed
---------
The dynamic model's lateral and yaw modes have rates ``(C_f + C_r)/(m v_x)``
and ``(a² C_f + b² C_r)/(I_z v_x)``, which grow without bound as ``v_x → 0``;
the slip angle itself is undefined at standstill.  The model therefore blends
into the kinematic single-track model below ``kinematic_speed_high_mps``:

* blend weight ``w = s²(3 - 2s)``, ``s = clip((v_x - v_lo)/(v_hi - v_lo), 0, 1)``
  (1 above ``v_hi``, 0 below ``v_lo``; defaults 1 and 2 m/s);
* ``[v_y, r]`` follow ``ẋ = w f_dyn + (1 - w)(x_kin - x)/τ_kin`` with the
  kinematic targets ``r_kin = v_x tan δ / L``, ``v_y,kin = b r_kin`` (no rear
  slip).  The dynamic part is integrated by Heun's method (RK2) on sub-steps
  no longer than ``1/(w λ_max)`` and ``max_substep_s``; the relaxation part
  exactly (exponential), so it is stable for every step length;
* the reported tyre forces blend the same way between the tyre evaluated at
  the state's slip angles and the tyre evaluated at the slip angle a linear
  tyre would need to carry the kinematic lateral acceleration
  ``a_y,kin = v_x r_kin`` (``α_kin = -F_y,kin / C_α``).  At standstill that
  acceleration, and with it the rack load, is zero.

No expression divides by ``v_x``; ``atan2(0, 0) = 0`` is finite and weighted
by ``w = 0`` there.  (Static steering torque at standstill — tyre scrub — is
modelled by the artificial steering model's zero-speed set (3.7), not here.)

Rack load
---------
The front axle's moment about the steering axes (positive counter-clockwise,
i.e. turning the wheels left) is ``M_sa = M_z - t_m F_yf = -(t_p + t_m) F_yf``
with the mechanical (caster) trail ``t_m``.  By virtual work through the
steering linkage, ``M_sa δ̇ = -T_load θ̇_r`` with the rack steer
``θ_r = N δ`` (SPEC 2: rack position converted to a hand-wheel-equivalent
angle; ``N = G_r · l_arm`` is the overall steering ratio, the steering arm
``l_arm`` cancels), so the rack load in rack-steer coordinates is

.. math:: T_{load} = -M_{sa} / N = (t_m F_{yf} - M_z) / N \quad [\mathrm{N\,m}]

It has the sign of the ``K_r θ_r`` term of the rack plant (SPEC 3.5): it
opposes a positive rack steer in a left turn and collapses with the
pneumatic trail as the front tyre saturates.

Road disturbances
-----------------
:func:`curb_strike_torque` (half-sine impulse) and :func:`gravel_torque_sequence`
(band-limited noise, generated up-front from an explicit generator) are rack
torques in the same coordinates, to be added to ``T_load``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy import signal

from sbw_eval.errors import ParameterError
from sbw_eval.stack.jit import njit, njit_borrowed
from sbw_eval.stack.tyre import TyreFn, tyre_forces_tan
from sbw_eval.validation import finite_array, in_range, non_negative, positive, positive_int

# state vector layout: pose, lateral velocity, yaw rate, the tyres' relaxed slips (tan α')
S_X, S_Y, S_PSI, S_VY, S_R, S_SLIP_F, S_SLIP_R = range(7)
N_STATE = 7
STATE_NAMES = (
    "x_m", "y_m", "psi_rad", "vy_mps", "yaw_rate_rad_s", "slip_front_tan", "slip_rear_tan",
)  # fmt: skip

# parameter array layout (VehicleParams.as_array)
(P_MASS, P_IZ, P_A, P_B, P_CF, P_CR, P_TRAIL_MECH, P_TRAIL_PNEU, P_RATIO,
 P_V_LOW, P_V_HIGH, P_TAU_KIN, P_MAX_SUB, P_G, P_SIGMA) = range(15)  # fmt: skip
N_PARAMS = 15

# output vector layout
(O_FY_FRONT, O_MZ_FRONT, O_RACK_LOAD, O_FY_REAR, O_ALPHA_FRONT, O_ALPHA_REAR,
 O_AY, O_BLEND) = range(8)  # fmt: skip
N_OUT = 8
OUT_NAMES = (
    "fy_front_n",
    "mz_front_nm",
    "rack_load_nm",
    "fy_rear_n",
    "alpha_front_rad",
    "alpha_rear_rad",
    "ay_mps2",
    "dynamic_weight",
)

MAX_SUBSTEPS = 10_000
"""Upper bound on the sub-steps of one :func:`vehicle_step` call [-]."""


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Truth-vehicle parameters: a representative mid-size (D-segment) car.

    The defaults are the prototype vehicle of SPEC 3.5 (m 1600 kg, C_f
    120 kN/rad, C_r 140 kN/rad, trails 0.02 m + 0.03 m, ratio 15) — a
    plausible, not a measured, car.  They sit in the ranges of textbook
    passenger-car data (Gillespie, *Fundamentals of Vehicle Dynamics*, 1992,
    ch. 6 and 8; Rajamani, *Vehicle Dynamics and Control*, 2nd ed., 2012,
    ch. 2–3; Pacejka 2012, ch. 1 and 3): 43 % of the weight on the front axle
    is untypically rear-biased for a front-engined car but keeps the quoted
    prototype; yaw inertia ``I_z ≈ 0.88 m a b`` (dynamic index < 1);
    cornering coefficients ``C_α/F_z`` of 13 /rad front and 21 /rad rear per
    axle at the static loads (0.23 and 0.36 /deg); a pneumatic trail of
    3 cm is a third of a ~9 cm contact half-length (brush model); a
    mechanical trail of 2 cm and an overall steering ratio of 15 are typical.
    The understeer gradient is ``K_us = 2.7e-3 rad/(m/s²)`` (characteristic
    speed ≈ 32 m/s).

    Attributes
    ----------
    mass_kg
        Vehicle mass ``m`` [kg].
    yaw_inertia_kgm2
        Yaw moment of inertia ``I_z`` [kg·m²].
    cg_to_front_m
        Distance CG to front axle ``a`` [m].
    cg_to_rear_m
        Distance CG to rear axle ``b`` [m].
    cornering_stiffness_front_n_per_rad
        Front axle cornering stiffness ``C_f`` (both tyres) [N/rad].
    cornering_stiffness_rear_n_per_rad
        Rear axle cornering stiffness ``C_r`` (both tyres) [N/rad].
    mechanical_trail_m
        Mechanical (caster) trail ``t_m`` [m], ``≥ 0``.
    pneumatic_trail_m
        Pneumatic trail at zero slip ``t_0`` [m], ``≥ 0``.
    steering_ratio
        Overall steering ratio ``N`` (hand-wheel-equivalent rack steer per
        road-wheel angle) [-], in [1, 100].
    kinematic_speed_low_mps
        Below this speed the model is purely kinematic [m/s], ``≥ 0``.
    kinematic_speed_high_mps
        Above this speed the model is purely dynamic [m/s], > the low speed.
    kinematic_time_constant_s
        Time constant ``τ_kin`` with which ``v_y, r`` follow the kinematic
        model at low speed [s], > 0.
    max_substep_s
        Longest integration sub-step [s], in (0, 0.1].
    gravity_mps2
        Gravitational acceleration ``g`` [m/s²].
    relaxation_length_m
        Tyre relaxation length ``σ`` [m], in [0, 2]; 0 makes the tyre
        respond to its slip instantly.  Default 0.4 m: the stretched-string
        relation ``σ = C_α / c_y`` (Pacejka 2012, ch. 7) with the default car's
        cornering stiffness per tyre (60 kN/rad front) and a lateral carcass
        stiffness of 150 kN/m, of the order of the contact-patch length as
        measured for passenger-car tyres (0.3–0.6 m at the rated load).
    """

    mass_kg: float = 1600.0
    yaw_inertia_kgm2: float = 2700.0
    cg_to_front_m: float = 1.2
    cg_to_rear_m: float = 1.6
    cornering_stiffness_front_n_per_rad: float = 120_000.0
    cornering_stiffness_rear_n_per_rad: float = 140_000.0
    mechanical_trail_m: float = 0.02
    pneumatic_trail_m: float = 0.03
    steering_ratio: float = 15.0
    kinematic_speed_low_mps: float = 1.0
    kinematic_speed_high_mps: float = 2.0
    kinematic_time_constant_s: float = 0.02
    max_substep_s: float = 1e-3
    gravity_mps2: float = 9.81
    relaxation_length_m: float = 0.4

    def __post_init__(self) -> None:
        positive("mass_kg", self.mass_kg)
        positive("yaw_inertia_kgm2", self.yaw_inertia_kgm2)
        positive("cg_to_front_m", self.cg_to_front_m)
        positive("cg_to_rear_m", self.cg_to_rear_m)
        positive("cornering_stiffness_front_n_per_rad", self.cornering_stiffness_front_n_per_rad)
        positive("cornering_stiffness_rear_n_per_rad", self.cornering_stiffness_rear_n_per_rad)
        non_negative("mechanical_trail_m", self.mechanical_trail_m)
        non_negative("pneumatic_trail_m", self.pneumatic_trail_m)
        in_range("steering_ratio", self.steering_ratio, 1.0, 100.0)
        low = non_negative("kinematic_speed_low_mps", self.kinematic_speed_low_mps)
        in_range("kinematic_speed_high_mps", self.kinematic_speed_high_mps, low, low_open=True)
        positive("kinematic_time_constant_s", self.kinematic_time_constant_s)
        in_range("max_substep_s", self.max_substep_s, 0.0, 0.1, low_open=True)
        positive("gravity_mps2", self.gravity_mps2)
        in_range("relaxation_length_m", self.relaxation_length_m, 0.0, 2.0)

    @property
    def wheelbase_m(self) -> float:
        """Wheelbase ``L = a + b`` [m]."""
        return self.cg_to_front_m + self.cg_to_rear_m

    def static_axle_loads_n(self) -> tuple[float, float]:
        """Static axle loads ``(m g b / L, m g a / L)`` [N]."""
        w = self.mass_kg * self.gravity_mps2
        return w * self.cg_to_rear_m / self.wheelbase_m, w * self.cg_to_front_m / self.wheelbase_m

    def understeer_gradient_rad_s2_per_m(self) -> float:
        """Linear understeer gradient ``K_us = (m/L)(b/C_f - a/C_r)`` [rad·s²/m]."""
        m, ell = self.mass_kg, self.wheelbase_m
        cf = self.cornering_stiffness_front_n_per_rad
        cr = self.cornering_stiffness_rear_n_per_rad
        return m / ell * (self.cg_to_rear_m / cf - self.cg_to_front_m / cr)

    def linear_yaw_rate_gain(self, speed_mps: float) -> float:
        """Steady-state yaw-rate gain of the linear model ``r/δ = v/(L + K_us v²)`` [1/s]."""
        v = non_negative("speed_mps", speed_mps)
        return v / (self.wheelbase_m + self.understeer_gradient_rad_s2_per_m() * v * v)

    def as_array(self) -> npt.NDArray[np.float64]:
        """Return the parameters in the ``P_*`` layout for the compiled kernels."""
        out = np.empty(N_PARAMS)
        out[P_MASS] = self.mass_kg
        out[P_IZ] = self.yaw_inertia_kgm2
        out[P_A] = self.cg_to_front_m
        out[P_B] = self.cg_to_rear_m
        out[P_CF] = self.cornering_stiffness_front_n_per_rad
        out[P_CR] = self.cornering_stiffness_rear_n_per_rad
        out[P_TRAIL_MECH] = self.mechanical_trail_m
        out[P_TRAIL_PNEU] = self.pneumatic_trail_m
        out[P_RATIO] = self.steering_ratio
        out[P_V_LOW] = self.kinematic_speed_low_mps
        out[P_V_HIGH] = self.kinematic_speed_high_mps
        out[P_TAU_KIN] = self.kinematic_time_constant_s
        out[P_MAX_SUB] = self.max_substep_s
        out[P_G] = self.gravity_mps2
        out[P_SIGMA] = self.relaxation_length_m
        return out


@njit
def dynamic_weight(speed: float, v_low: float, v_high: float) -> float:
    """Blend weight of the dynamic model, smoothstep from ``v_low`` to ``v_high`` [-]."""
    if speed <= v_low:
        return 0.0
    if speed >= v_high:
        return 1.0
    s = (speed - v_low) / (v_high - v_low)
    return s * s * (3.0 - 2.0 * s)


StepFn = Callable[
    [npt.NDArray[np.float64], float, float, float, float, npt.NDArray[np.float64]],
    tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
]
RunFn = Callable[
    [
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        float,
        npt.NDArray[np.float64],
    ],
    tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
]


def make_vehicle_kernels(tyre: TyreFn) -> tuple[StepFn, RunFn, Callable[..., None]]:
    """Build the compiled vehicle kernels around a tyre.

    Parameters
    ----------
    tyre
        A compiled tyre with the signature of
        :func:`sbw_eval.stack.tyre.tyre_forces_tan`.

    Returns
    -------
    tuple
        ``(vehicle_step, run_vehicle, vehicle_step_into)`` compiled with
        :func:`sbw_eval.stack.jit.njit` (``vehicle_step_into`` and its helpers,
        the 1 kHz kernel's, with :func:`sbw_eval.stack.jit.njit_borrowed`:
        they allocate nothing); see the module-level
        :func:`vehicle_step` and :func:`run_vehicle` (built from the brush
        tyre) for their documentation.
    """
    axle_forces = _make_axle_forces(tyre)
    vehicle_step_into = _make_step_into(tyre, axle_forces)
    vehicle_step, run_vehicle = _make_wrappers(vehicle_step_into)
    return vehicle_step, run_vehicle, vehicle_step_into


def _make_axle_forces(tyre: TyreFn) -> Callable[..., tuple[float, float, float, float, float]]:
    """The compiled axle forces of :func:`make_vehicle_kernels` around a tyre."""

    @njit_borrowed
    def axle_forces(
        vy: float, r: float, sf: float, sr: float, tan_delta: float, speed: float, mu: float,
        p: np.ndarray, fz_f: float, fz_r: float, inv_speed: float, relaxed: bool,
    ) -> tuple[float, float, float, float, float]:  # fmt: skip
        """Return ``F_yf, M_zf, F_yr, tan α_f, tan α_r`` at a lateral velocity and yaw rate.

        The tyre works at the relaxed slips ``sf, sr`` (tan α') when ``relaxed``,
        at the instantaneous slip otherwise (``σ = 0``); ``tan α_f, tan α_r`` are
        the instantaneous (geometric) ones, :func:`_slip_tangents`.  ``speed``
        must be > 0; ``fz_f``, ``fz_r`` are the static axle loads [N] and
        ``inv_speed`` is ``1/v`` [s/m].
        """
        tan_f, tan_r = _slip_tangents(vy, r, tan_delta, speed, p, inv_speed)
        if relaxed:
            fyf, mzf = tyre(sf, fz_f, mu, p[P_CF], p[P_TRAIL_PNEU])
            fyr, _ = tyre(sr, fz_r, mu, p[P_CR], p[P_TRAIL_PNEU])
        else:
            fyf, mzf = tyre(tan_f, fz_f, mu, p[P_CF], p[P_TRAIL_PNEU])
            fyr, _ = tyre(tan_r, fz_r, mu, p[P_CR], p[P_TRAIL_PNEU])
        return fyf, mzf, fyr, tan_f, tan_r

    return axle_forces


@njit_borrowed
def _slip_tangents(
    vy: float, r: float, tan_delta: float, speed: float, p: np.ndarray, inv_speed: float
) -> tuple[float, float]:
    """The instantaneous ``tan α_f, tan α_r`` at a lateral velocity and yaw rate.

    ``tan α_f = tan(atan2(v_y + a r, v) − δ)`` is evaluated as
    ``(u − v tan δ)/(v + u tan δ)`` with ``u = v_y + a r``: no ``atan2``/``tan``
    pair in the hot loop.
    """
    u_f = vy + p[P_A] * r
    den = speed + u_f * tan_delta
    num = u_f - speed * tan_delta
    if den > 0.0:
        tan_f = num / den
    else:  # contact velocity at or beyond 90 deg to the wheel
        tan_f = np.inf if num >= 0.0 else -np.inf
    return tan_f, (vy - p[P_B] * r) * inv_speed


@njit_borrowed
def _derivative(
    psi: float, vy: float, r: float, sf: float, sr: float, cos_delta: float,
    sin_delta: float, speed: float, w: float, fyf: float, fyr: float, p: np.ndarray,
    inv_mass: float, inv_iz: float, inv_sigma: float,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """Time derivative of ``(x, y, ψ, v_y, r, s_f, s_r)`` for given axle forces.

    The rigid-body dynamics are weighted by ``w``; the relaxation
    ``σ ṡ = v_wy − v_wx s`` is not (it divides by nothing), and is 0 without
    relaxation (``inv_sigma = 0``).
    """
    dx = speed * math.cos(psi) - vy * math.sin(psi)
    dy = speed * math.sin(psi) + vy * math.cos(psi)
    dvy = 0.0
    dr = 0.0
    if w > 0.0:
        cd = cos_delta
        dvy = w * ((fyf * cd + fyr) * inv_mass - speed * r)  # m(v̇y + vx r) = ΣFy
        dr = w * (p[P_A] * fyf * cd - p[P_B] * fyr) * inv_iz  # Iz ṙ = a Fyf - b Fyr
    u_f = vy + p[P_A] * r
    vwx_f = max(speed * cos_delta + u_f * sin_delta, 0.0)  # contact velocity, wheel frame
    vwy_f = u_f * cos_delta - speed * sin_delta
    dsf = (vwy_f - vwx_f * sf) * inv_sigma  # σ ṡ = v_wy − v_wx s (relaxation)
    dsr = ((vy - p[P_B] * r) - speed * sr) * inv_sigma
    return dx, dy, r, dvy, dr, dsf, dsr


def _make_step_into(
    tyre: TyreFn, axle_forces: Callable[..., tuple[float, float, float, float, float]]
) -> Callable[..., None]:
    """The compiled in-place vehicle step of :func:`make_vehicle_kernels` around a tyre."""

    @njit_borrowed
    def vehicle_step_into(
        state_array: np.ndarray,
        delta_rad: float,
        speed_mps: float,
        mu: float,
        dt: float,
        params_array: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """:func:`vehicle_step` in place: ``state_array`` is advanced, ``out`` written."""
        p = params_array
        delta = delta_rad
        speed = max(speed_mps, 0.0)
        ell = p[P_A] + p[P_B]
        w = dynamic_weight(speed, p[P_V_LOW], p[P_V_HIGH])
        # stiffest dynamic mode (tyre slope <= C_alpha): λ = max(ΣC/(m v), Σl²C/(Iz v))
        lam_v = max(
            (p[P_CF] + p[P_CR]) / p[P_MASS],
            (p[P_A] * p[P_A] * p[P_CF] + p[P_B] * p[P_B] * p[P_CR]) / p[P_IZ],
        )
        h_max = p[P_MAX_SUB]
        if w > 0.0 and w * lam_v * h_max > speed:  # h <= v / (w λ v) = 1/(w λ)
            h_max = speed / (w * lam_v)
        sigma = p[P_SIGMA]
        relaxed = sigma > 0.0
        inv_sigma = 1.0 / sigma if relaxed else 0.0
        if relaxed and speed * h_max > sigma:  # relaxation rate v/σ: h <= σ/v
            h_max = sigma / speed
        n_sub = min(max(1, math.ceil(dt / h_max - 1e-9)), MAX_SUBSTEPS)
        h = dt / n_sub
        r_kin = speed * math.tan(delta) / ell  # kinematic single track
        vy_kin = p[P_B] * r_kin
        decay = 1.0 if w >= 1.0 else math.exp(-(1.0 - w) * h / p[P_TAU_KIN])
        px, py, psi, vy, r = (
            state_array[S_X], state_array[S_Y], state_array[S_PSI], state_array[S_VY],
            state_array[S_R],
        )  # fmt: skip
        sf, sr = state_array[S_SLIP_F], state_array[S_SLIP_R]
        tan_delta = math.tan(delta)
        cos_delta = math.cos(delta)
        sin_delta = math.sin(delta)
        weight = p[P_MASS] * p[P_G]
        fz_f = weight * p[P_B] / ell  # static axle loads
        fz_r = weight * p[P_A] / ell
        inv_speed = 1.0 / speed if speed > 0.0 else 0.0
        inv_mass = 1.0 / p[P_MASS]
        inv_iz = 1.0 / p[P_IZ]
        # forces at the start of the step: the outputs, and the first Heun stage
        fyf = mzf = fyr = alpha_f = alpha_r = 0.0
        if w > 0.0:
            fyf, mzf, fyr, tan_f, tan_r = axle_forces(
                vy, r, sf, sr, tan_delta, speed, mu, p, fz_f, fz_r, inv_speed, relaxed
            )
            alpha_f = math.atan(tan_f)  # the geometric slip angles
            alpha_r = math.atan(tan_r)
        f1, r1 = fyf, fyr
        for k in range(n_sub):
            if k > 0 and w > 0.0:
                f1, _, r1, _, _ = axle_forces(
                    vy, r, sf, sr, tan_delta, speed, mu, p, fz_f, fz_r, inv_speed, relaxed
                )
            # Heun
            a1, a2, a3, a4, a5, a6, a7 = _derivative(
                psi, vy, r, sf, sr, cos_delta, sin_delta, speed, w, f1, r1, p, inv_mass,
                inv_iz, inv_sigma,
            )  # fmt: skip
            f2 = r2 = 0.0
            if w > 0.0:
                f2, _, r2, _, _ = axle_forces(
                    vy + h * a4, r + h * a5, sf + h * a6, sr + h * a7, tan_delta, speed, mu,
                    p, fz_f, fz_r, inv_speed, relaxed,
                )  # fmt: skip
            b1, b2, b3, b4, b5, b6, b7 = _derivative(
                psi + h * a3, vy + h * a4, r + h * a5, sf + h * a6, sr + h * a7, cos_delta,
                sin_delta, speed, w, f2, r2, p, inv_mass, inv_iz, inv_sigma,
            )  # fmt: skip
            px += 0.5 * h * (a1 + b1)
            py += 0.5 * h * (a2 + b2)
            psi += 0.5 * h * (a3 + b3)
            vy += 0.5 * h * (a4 + b4)
            r += 0.5 * h * (a5 + b5)
            sf += 0.5 * h * (a6 + b6)
            sr += 0.5 * h * (a7 + b7)
            vy = vy_kin + (vy - vy_kin) * decay  # exact relaxation to kinematic
            r = r_kin + (r - r_kin) * decay
        if not relaxed and speed > 0.0:  # no relaxation: the states follow the slip
            sf, sr = _slip_tangents(vy, r, tan_delta, speed, p, inv_speed)
        x = state_array
        x[S_X], x[S_Y], x[S_PSI], x[S_VY], x[S_R] = px, py, psi, vy, r
        x[S_SLIP_F], x[S_SLIP_R] = sf, sr
        # kinematic forces: linear-tyre slip carrying a_y,kin = v r_kin (only while blending)
        fyf_k = mzf_k = fyr_k = alpha_fk = alpha_rk = 0.0
        if w < 1.0:
            ay_kin = speed * r_kin
            alpha_fk = -(p[P_MASS] * p[P_B] / ell * ay_kin / cos_delta) / p[P_CF]
            alpha_rk = -(p[P_MASS] * p[P_A] / ell * ay_kin) / p[P_CR]
            fyf_k, mzf_k = tyre(math.tan(alpha_fk), fz_f, mu, p[P_CF], p[P_TRAIL_PNEU])
            fyr_k, _ = tyre(math.tan(alpha_rk), fz_r, mu, p[P_CR], p[P_TRAIL_PNEU])
        fyf = w * fyf + (1.0 - w) * fyf_k
        mzf = w * mzf + (1.0 - w) * mzf_k
        fyr = w * fyr + (1.0 - w) * fyr_k
        out[O_FY_FRONT] = fyf
        out[O_MZ_FRONT] = mzf
        out[O_RACK_LOAD] = (p[P_TRAIL_MECH] * fyf - mzf) / p[P_RATIO]  # T = -M_sa / N
        out[O_FY_REAR] = fyr
        out[O_ALPHA_FRONT] = w * alpha_f + (1.0 - w) * alpha_fk
        out[O_ALPHA_REAR] = w * alpha_r + (1.0 - w) * alpha_rk
        out[O_AY] = (fyf * math.cos(delta) + fyr) / p[P_MASS]
        out[O_BLEND] = w

    return vehicle_step_into


def _make_wrappers(
    vehicle_step_into: Callable[..., None],
) -> tuple[StepFn, RunFn]:
    """The allocating step and the whole-run loop around an in-place step."""

    @njit
    def vehicle_step(
        state_array: np.ndarray,
        delta_rad: float,
        speed_mps: float,
        mu: float,
        dt: float,
        params_array: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        x = state_array.copy()
        out = np.zeros(N_OUT)
        vehicle_step_into(x, delta_rad, speed_mps, mu, dt, params_array, out)
        return x, out

    @njit
    def run_vehicle(
        state0: np.ndarray,
        delta: np.ndarray,
        speed: np.ndarray,
        mu: np.ndarray,
        dt: float,
        params_array: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        p = params_array
        n = delta.shape[0]
        states = np.empty((n, N_STATE))
        outputs = np.empty((n, N_OUT))
        x = state0.copy()
        for k in range(n):
            x, out = vehicle_step(x, delta[k], speed[k], mu[k], dt, p)
            states[k] = x
            outputs[k] = out
        return states, outputs

    return vehicle_step, run_vehicle


_brush_step, _brush_run, _brush_step_into = make_vehicle_kernels(tyre_forces_tan)

vehicle_step_into = _brush_step_into
"""In-place :func:`vehicle_step` (no allocation) — compiled; the whole-vehicle kernel uses it."""

vehicle_step: StepFn = _brush_step
"""Advance the truth vehicle (brush tyre) by one step — compiled.

Parameters
----------
state_array
    ``[x, y, ψ, v_y, r, s_f, s_r]`` [m, m, rad, m/s, rad/s, -, -] (``S_*`` layout) at the
    start of the step; not modified.
delta_rad
    Front road-wheel angle ``δ`` [rad], held over the step, ``|δ| < π/2``.
speed_mps
    Longitudinal speed ``v_x`` [m/s], held over the step; negative values
    are treated as 0.
mu
    Friction coefficient under the front axle [-] (both axles use it).
dt
    Step length [s]; sub-stepped internally (at most ``max_substep_s`` and
    ``1/(w λ_max)``; ``MAX_SUBSTEPS`` sub-steps).
params_array
    :meth:`VehicleParams.as_array`.

Returns
-------
tuple of ndarray
    The state at the end of the step, and the outputs at the state at the
    **start** of the step (the forces that act over it, which is what a
    sampled controller sees and what the rack feels during the step)
    (``O_*`` layout, names in ``OUT_NAMES``): front lateral force [N], front
    aligning moment [N·m], rack load in rack-steer coordinates [N·m], rear
    lateral force [N], front and rear slip angle [rad], lateral acceleration
    [m/s²], dynamic-model weight ``w`` [-].
"""

run_vehicle: RunFn = _brush_run
"""Run :func:`vehicle_step` over arrays — compiled.

Parameters
----------
state0
    Initial state ``[x, y, ψ, v_y, r, s_f, s_r]``.
delta, speed, mu
    Per-step road-wheel angle [rad], speed [m/s], friction [-], length ``n``.
dt
    Step length [s].
params_array
    :meth:`VehicleParams.as_array`.

Returns
-------
tuple of ndarray
    States ``(n, N_STATE)`` at the end of each step and outputs ``(n, N_OUT)``
    at its start.
"""


def simulate_vehicle(
    delta_rad: npt.ArrayLike,
    speed_mps: npt.ArrayLike,
    mu: npt.ArrayLike,
    *,
    dt_s: float = 1e-3,
    params: VehicleParams | None = None,
    initial_state: npt.ArrayLike | None = None,
    tyre: TyreFn | None = None,
) -> pd.DataFrame:
    """Run the truth vehicle over a road-wheel-angle history (validated).

    Parameters
    ----------
    delta_rad
        Front road-wheel angle per step [rad], 1-D, ``|δ| < 1.5``.
    speed_mps
        Speed per step [m/s], ``≥ 0``; a scalar is broadcast.
    mu
        Friction under the front axle per step [-], > 0; a scalar is broadcast.
    dt_s
        Step length [s], in (0, 1].
    params
        Vehicle parameters; defaults to :class:`VehicleParams`.
    initial_state
        ``[x, y, ψ, v_y, r, s_f, s_r]`` at t = 0; zeros by default.
    tyre
        A compiled tyre with the signature of
        :func:`sbw_eval.stack.tyre.tyre_forces_tan` (slip as tan α); the brush tyre by default.

    Returns
    -------
    pandas.DataFrame
        One row per step: ``time_s`` (end of the step), ``delta_rad``,
        ``speed_mps``, ``mu``, the states (``STATE_NAMES``) and the outputs
        (``OUT_NAMES``).

    Raises
    ------
    sbw_eval.errors.ParameterError
        Naming the offending argument.
    """
    delta = finite_array("delta_rad", delta_rad, ndim=1)
    n = positive_int("delta_rad length", delta.shape[0])
    if np.any(np.abs(delta) >= 1.5):
        raise ParameterError("delta_rad", "must stay within (-1.5, 1.5) rad")
    speed = _broadcast("speed_mps", speed_mps, n)
    if np.any(speed < 0.0):
        raise ParameterError("speed_mps", "must be >= 0 (reverse is not modelled)")
    mu_arr = _broadcast("mu", mu, n)
    if np.any(mu_arr <= 0.0):
        raise ParameterError("mu", "must be > 0 everywhere")
    dt = in_range("dt_s", dt_s, 0.0, 1.0, low_open=True)
    prm = params if params is not None else VehicleParams()
    if initial_state is None:
        x0 = np.zeros(N_STATE)
    else:
        x0 = finite_array("initial_state", initial_state, ndim=1)
        if x0.shape[0] != N_STATE:
            raise ParameterError("initial_state", f"must have {N_STATE} entries {STATE_NAMES}")
    runner = run_vehicle if tyre is None else make_vehicle_kernels(tyre)[1]
    states, outputs = runner(x0, delta, speed, mu_arr, dt, prm.as_array())
    table = {
        "time_s": dt * np.arange(1, n + 1),
        "delta_rad": delta,
        "speed_mps": speed,
        "mu": mu_arr,
    }
    table.update({name: states[:, i] for i, name in enumerate(STATE_NAMES)})
    table.update({name: outputs[:, i] for i, name in enumerate(OUT_NAMES)})
    return pd.DataFrame(table)


def _broadcast(field: str, values: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    """Return ``values`` as a length-``n`` float array (a scalar is repeated)."""
    arr = finite_array(field, values)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(field, f"must be a scalar or have shape ({n},), got {arr.shape}")
    return arr


# ---------------------------------------------------------------------------
# Road disturbances on the rack (rack-steer coordinates, N·m)


@njit
def curb_strike_torque(t: float, t0: float, amplitude_nm: float, duration_s: float) -> float:
    """Rack torque of a curb strike: a half-sine impulse.

    Parameters
    ----------
    t
        Time [s].
    t0
        Start of the strike [s].
    amplitude_nm
        Peak torque in rack-steer coordinates [N·m]; the sign sets the
        direction.
    duration_s
        Length of the impulse [s], > 0 (a non-positive duration gives 0).

    Returns
    -------
    float
        ``A sin(π (t - t0)/d)`` for ``t0 ≤ t ≤ t0 + d``, else 0 [N·m].
        Its impulse is ``2 A d / π`` [N·m·s].
    """
    if duration_s <= 0.0 or t < t0 or t > t0 + duration_s:
        return 0.0
    return amplitude_nm * math.sin(math.pi * (t - t0) / duration_s)  # half-sine pulse


def gravel_torque_sequence(
    n_samples: int,
    *,
    rms_nm: float,
    rng: np.random.Generator | int,
    sample_time_s: float = 1e-3,
    band_hz: tuple[float, float] = (5.0, 50.0),
    order: int = 4,
) -> npt.NDArray[np.float64]:
    """Band-limited random rack torque of a gravel road, generated up-front.

    White Gaussian noise from ``rng`` is band-pass filtered by a Butterworth
    filter (``scipy.signal.butter``, second-order sections, run forward after
    a discarded warm-up of one second so the filter's start transient is
    gone) and scaled so the sequence's RMS equals ``rms_nm`` exactly.  No
    global random state is used: the same seed gives the same sequence.

    Parameters
    ----------
    n_samples
        Number of samples [-], ≥ 1.
    rms_nm
        RMS of the sequence in rack-steer coordinates [N·m], ``≥ 0``.
    rng
        A ``numpy.random.Generator`` (advanced by the call) or an integer
        seed for ``numpy.random.default_rng``.
    sample_time_s
        Sample period [s], in (0, 0.1].
    band_hz
        Pass band ``(low, high)`` [Hz], ``0 < low < high < 1/(2 T)``.
    order
        Butterworth order [-], 1 … 10.

    Returns
    -------
    ndarray
        The torque sequence [N·m], shape ``(n_samples,)``.
    """
    n = positive_int("n_samples", n_samples)
    rms = non_negative("rms_nm", rms_nm)
    ts = in_range("sample_time_s", sample_time_s, 0.0, 0.1, low_open=True)
    order_i = positive_int("order", order, 1, 10)
    nyquist = 0.5 / ts
    if len(band_hz) != 2:
        raise ParameterError("band_hz", "must be a pair (low, high)")
    low = in_range("band_hz", band_hz[0], 0.0, nyquist, low_open=True, high_open=True)
    high = in_range("band_hz", band_hz[1], low, nyquist, low_open=True, high_open=True)
    if isinstance(rng, np.random.Generator):
        gen = rng
    elif isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        gen = np.random.default_rng(int(rng))
    else:
        raise ParameterError("rng", f"must be a numpy.random.Generator or an int, got {rng!r}")
    warm = round(1.0 / ts)
    white = gen.standard_normal(n + warm)
    sos = signal.butter(order_i, [low, high], btype="bandpass", fs=1.0 / ts, output="sos")
    band = np.asarray(signal.sosfilt(sos, white)[warm:], dtype=np.float64)
    current = float(np.sqrt(np.mean(band * band)))
    if current == 0.0:
        return np.zeros(n)
    return band * (rms / current)
