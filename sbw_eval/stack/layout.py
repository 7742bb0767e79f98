"""The compiled kernel's memory layout, declared once.

The kernel (:mod:`sbw_eval.stack.kernel`) works on four float arrays: a
configuration row per scenario (``C_*``, :data:`CFG`), inputs per sample
(``I_*``, :data:`IN`), outputs per sample (``O_*``, :data:`OUT`) and the
state carried between calls (``K_*``, :data:`STATE`).  Each is declared here
as an ordered tuple of :class:`Column` (name, width, unit, meaning); the
offsets, the array sizes, the history column names (:data:`IN_NAMES`,
:data:`OUT_NAMES`) and their units are derived from the declaration, and it
is checked at import: names unique and with the array's prefix, widths
positive, the parts of a block within it.

The integer constants the numba code indexes with (``C_HW_J``, ``O_THETA``,
``K_RACK`` …) are plain module-level ints bound from the declaration below
it (numba reads a global int as a compile-time constant); the import-time
check :meth:`Layout.check_aliases` fails if one is missing, misspelt or
points elsewhere than its column.  Adding a column is one line in the
declaration and one alias.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sbw_eval.stack.actuators import N_ACT_PARAMS, N_ACT_STATE
from sbw_eval.stack.controllers import MAX_PARAMS, MAX_STATE, N_SIG
from sbw_eval.stack.estimator import N_PREFILTER
from sbw_eval.stack.faults import MAX_DELAY_SAMPLES
from sbw_eval.stack.lateral_load import MAX_TYRE_DAMPING_POINTS, N_DYNAMICS, N_DYNAMICS_STATE
from sbw_eval.stack.steering_model import N_DAMP, N_STIFF
from sbw_eval.stack.vehicle import N_OUT as N_VEH_OUT
from sbw_eval.stack.vehicle import N_PARAMS as N_VEH
from sbw_eval.stack.vehicle import N_STATE as N_VEH_STATE

BUF_LEN = MAX_DELAY_SAMPLES + 1
"""Length of each sensor's delay ring buffer [samples]: the current angle and 50 past."""


@dataclass(frozen=True)
class Column:
    """One column, or a block of adjacent columns, of a kernel array.

    Attributes
    ----------
    key
        The constant naming its first index, with the array's prefix (``"C_HW_J"``).
    width
        Number of entries [-], ≥ 1.
    unit
        Unit of the entries (``"-"``: none).
    doc
        What the entries hold.
    label
        The history/table column name (inputs and outputs; it carries the unit
        in its name), empty for configuration and state.
    parts
        Constants naming single entries of a block, in order (``K_EST_DAMPING`` …).
    """

    key: str
    width: int = 1
    unit: str = "-"
    doc: str = ""
    label: str = ""
    parts: tuple[str, ...] = ()


class Layout:
    """An array's ordered columns and the indices derived from them.

    Parameters
    ----------
    name
        What the array is (for messages and the docs).
    prefix
        Prefix of every key (``"C_"``).
    columns
        The columns in memory order.

    Raises
    ------
    ValueError
        A key or part repeated or without the prefix, a width below 1, more
        parts than entries, or a label repeated.
    """

    def __init__(self, name: str, prefix: str, columns: Sequence[Column]) -> None:
        self.name = name
        self.prefix = prefix
        self.columns = tuple(columns)
        index: dict[str, int] = {}
        offset = 0
        for col in self.columns:
            if col.width < 1:
                raise ValueError(f"{name}: {col.key} has width {col.width} (must be >= 1)")
            if len(col.parts) > col.width:
                raise ValueError(f"{name}: {col.key} names more parts than its {col.width}")
            for i, key in enumerate((col.key, *col.parts)):
                if not key.startswith(prefix) or key in index:
                    raise ValueError(f"{name}: {key} repeated or not prefixed {prefix!r}")
                index[key] = offset + max(i - 1, 0)
            offset += col.width
        labels = [c.label for c in self.columns if c.label]
        if len(set(labels)) != len(labels):
            raise ValueError(f"{name}: a table column name is repeated")
        self.index: Mapping[str, int] = index
        self.size = offset
        """Number of entries of the array (the widths summed)."""

    def __getitem__(self, key: str) -> int:
        return self.index[key]

    def __iter__(self) -> Iterator[Column]:
        return iter(self.columns)

    def labels(self) -> tuple[str, ...]:
        """Table column names in order (every column must have one)."""
        if any(not c.label or c.width != 1 for c in self.columns):
            raise ValueError(f"{self.name}: not every column is one labelled entry")
        return tuple(c.label for c in self.columns)

    def units(self) -> dict[str, str]:
        """Unit of each labelled column, by table column name."""
        return {c.label: c.unit for c in self.columns if c.label}

    def check_aliases(self, namespace: Mapping[str, Any]) -> None:
        """Every key bound in ``namespace`` to its index, and no stray prefixed int.

        Raises
        ------
        ImportError
            An alias missing or pointing elsewhere, or a prefixed int that is not a key.
        """
        for key, i in self.index.items():
            if namespace.get(key) != i or type(namespace.get(key)) is not int:
                raise ImportError(f"{self.name}: {key} must be bound to {i}")
        for key, value in namespace.items():
            if key.startswith(self.prefix) and type(value) is int and key not in self.index:
                raise ImportError(f"{self.name}: {key} is not a declared column")


def _one(key: str, unit: str = "-", doc: str = "", label: str = "") -> Column:
    return Column(key, 1, unit, doc, label)


# configuration row of a scenario -------------------------------------------------------
CFG = Layout(
    "configuration",
    "C_",
    (
        _one("C_MODE", doc="built-in controller (controllers.builtin.MODE), -1: a plug-in"),
        _one("C_HW_J", "kg·m²", "hand-wheel inertia J (2.2)"),
        _one("C_HW_B", "N·m·s/rad", "hand-wheel damping B (2.2)"),
        _one("C_HW_F", "N·m", "hand-wheel friction F (2.2)"),
        _one("C_HW_SUB", doc="hand-wheel plant sub-steps per sample"),
        _one("C_HW_DELTA", "rad", "hand-wheel sensor resolution Δ (after a switch)"),
        _one("C_T", "s", "sample time T"),
        _one("C_ARM_K", "N·m/rad", "driver arm stiffness towards the target angle"),
        _one("C_ARM_B", "N·m·s/rad", "driver arm damping"),
        _one("C_RK_M", "kg·m²", "rack inertia M_r (4.8)"),
        _one("C_RK_B", "N·m·s/rad", "rack damping b_r (4.8)"),
        _one("C_RK_F", "N·m", "rack friction F_r (4.8)"),
        _one("C_RK_SUB", doc="rack plant sub-steps per sample"),
        _one("C_RK_DELTA", "rad", "rack sensor resolution (after a switch)"),
        _one("C_RK_GAMMA", doc="rack sensor IIR coefficient"),
        _one("C_RK_LIMIT", "N·m", "rack motor torque limit"),
        _one("C_EST_INERTIA", "kg·m²", "estimator's initial M̂_r"),
        _one("C_EST_USE_INERTIA", doc="1 if the estimator estimates M_r"),
        _one("C_EST_DEADBAND", "rad/s", "sign dead band of the regression"),
        _one("C_EST_STICK_BAND", "rad/s", "floor of the stick band (4.12s)"),
        _one("C_EST_STICK_QUANTA", doc="stick band in quantum steps of the rack velocity (4.12s)"),
        _one("C_EST_ALIGN", doc="1 if Y's torque and θ_d get the velocity's lag (4.12l)"),
        _one("C_EST_SHARE_B", doc="rack's share of the damping sum b_r + b_t (4.12t)"),
        _one("C_EST_SHARE_F", doc="rack's share of the friction sum F_r + F_t (4.12t)"),
        _one("C_EST_MIN_SPEED", "m/s", "speed below which the estimator only predicts"),
        _one("C_EST_R", "N²·m²", "measurement variance (4.13)"),
        _one("C_A1", "m²", "K̄_r(v) coefficient a1"),
        _one("C_A2", "s²", "K̄_r(v) coefficient a2"),
        _one("C_A3", "kg·m²", "K̄_r(v) coefficient a3"),
        _one("C_UPD_FLOOR", doc="update's ρ floor (6.3)"),
        _one("C_UPD_B", "N·m·s/rad", "update's nominal damping (6.3)"),
        _one("C_UPD_F", "N·m", "update's nominal friction (6.3)"),
        _one("C_UPD_MIN_KPH", "km/h", "speed below which the update holds"),
        _one("C_BASE_BM", doc="low-speed rendering coefficients (b_m, f_m, k_f, k_m): b_m"),
        _one("C_BASE_FM", doc="f_m"),
        _one("C_BASE_KF", doc="k_f"),
        _one("C_BASE_KM", doc="k_m"),
        _one("C_CTRL_UPDATE", doc="1 if the controller uses the parameter update"),
        _one("C_RK_ADAPT", doc="1 if the rack control adapts k̂_r (4.10), 0 holds it at 0"),
        _one("C_DIVERGE", "rad", "hand-wheel angle beyond which a run diverged"),
        _one("C_UPD_EVERY", doc="samples between parameter updates"),
        Column(
            "C_SMC",
            10,
            doc="rack SMC gains (SmcParams.as_array)",
            parts=(
                "C_SMC_LAMBDA",
                "C_SMC_SWITCHING",
                "C_SMC_BOUNDARY",
                "C_SMC_RHO",
                "C_SMC_K_MAX",
                "C_SMC_EPS",
                "C_SMC_M",
                "C_SMC_B",
                "C_SMC_F",
                "C_SMC_RATIO",
            ),
        ),
        Column("C_Q", 4, doc="estimator's process variances"),
        Column("C_X0", 4, doc="estimator's initial state"),
        Column("C_P0", 4, doc="estimator's initial variances (the tyre's (4.12t) added)"),
        Column("C_VEH", N_VEH, doc="vehicle parameters (VehicleParams.as_array)"),
        _one("C_HW_PERIOD", "samples", "hand-wheel sensor update period (fault)"),
        _one("C_HW_BIAS", "rad", "hand-wheel sensor bias (fault)"),
        _one("C_HW_DELAY", "samples", "hand-wheel sensor delay (fault)"),
        _one("C_HW_STUCK", "samples", "sample the hand-wheel sensor sticks from, -1: never"),
        _one("C_RK_PERIOD", "samples", "rack sensor update period (fault)"),
        _one("C_RK_BIAS", "rad", "rack sensor bias (fault)"),
        _one("C_RK_DELAY", "samples", "rack sensor delay (fault)"),
        _one("C_RK_STUCK", "samples", "sample the rack sensor sticks from, -1: never"),
        _one("C_TM_LIMIT", "N·m", "hand-wheel motor saturation, -1: none"),
        _one("C_TM_RATE", "N·m/s", "hand-wheel motor slew limit, -1: none"),
        _one("C_RK_LOST", "samples", "sample the rack motor is lost from, -1: never"),
        _one("C_FIX_RHO_D", doc="fixed design on the nominal sensor: ρ_d"),
        _one("C_FIX_RHO_F", doc="ρ_f"),
        _one("C_FIX_RHO_K", doc="ρ_k"),
        _one("C_FIX_GAMMA", doc="γ of the fixed design, used if > 0 (fitted sensor differs)"),
        _one("C_FIX_REDUCED", doc="1 if the fixed design was reduced"),
        _one("C_EST_PF_POLE", doc="pole of the estimator's measurement pre-filter (0: off)"),
        Column("C_EST_LOWER", 4, doc="lower bounds of the filter's states (projection, (4.12t))"),
        _one("C_UPD_GAMMA_RULE", doc="γ criterion (sbw_eval.stack.update.GAMMA_RULES index)"),
        _one("C_HW_FROM", "samples", "hand-wheel sensor switch sample, -1: from the start"),
        _one("C_HW_DELTA0", "rad", "hand-wheel sensor resolution before the switch"),
        _one("C_RK_FROM", "samples", "rack sensor switch sample, -1: from the start"),
        _one("C_RK_DELTA0", "rad", "rack sensor resolution before the switch"),
        _one("C_BT_N", doc="length of the nominal tyre-damping table, 0: none"),
        Column("C_BT_V", MAX_TYRE_DAMPING_POINTS, "m/s", "tyre-damping table speeds"),
        Column("C_BT_B", MAX_TYRE_DAMPING_POINTS, "N·m·s/rad", "tyre-damping table values"),
        Column("C_CTRL_P", MAX_PARAMS, doc="the feel controller's parameters p"),
        Column("C_CTRL_X0", MAX_STATE, doc="initial values of the controller's state"),
        _one("C_TS_RES", "N·m", "column-torque sensor resolution"),
        _one("C_TS_PERIOD", "samples", "column-torque sensor update period"),
        _one("C_TS_USED", doc="1 if the controller reads the column-torque sensor"),
        _one("C_ACT_KIND", doc="hand-wheel actuator (sbw_eval.stack.actuators.ACTUATORS index)"),
        Column("C_ACT_P", N_ACT_PARAMS, doc="actuator parameters (as_array of its dataclass)"),
        _one("C_EXC_MIN", "rad", "least rack-steer excitation of the gate, 0: no gate"),
        _one("C_EXC_POLE", doc="pole of the excitation's exponential window"),
        _one("C_UPD_HOLD", doc="1 if the update is held at ρ = 1 for the whole run"),
        _one("C_UPD_TANK_FRACTION", doc="update's tank capacity / largest spring energy (U.5)"),
        _one("C_BAND_GAIN", "1/s", "band gate's 2π √2 f_max (U.7), 0: no gate"),
        _one("C_BAND_HOLD", "samples", "band gate's hold after the motion left the band (U.8)"),
        Column("C_LD", N_DYNAMICS, doc="load dynamics (LateralLoadModel.dynamics_array), 0: none"),
    ),
)

# inputs per sample ----------------------------------------------------------------------
IN = Layout(
    "inputs",
    "I_",
    (
        _one("I_DRIVER_TORQUE", "N·m", "driver torque on the hand wheel", "driver_torque_nm"),
        _one("I_TARGET_ANGLE", "rad", "angle the arm pulls towards", "target_angle_rad"),
        _one("I_SPEED", "m/s", "vehicle speed", "speed_mps"),
        _one("I_MU", "-", "friction under the front axle", "mu"),
        _one("I_RACK_DISTURBANCE", "N·m", "road disturbance on the rack", "rack_disturbance_nm"),
        _one("I_HW_NOISE", "rad", "hand-wheel sensor noise draw", "hand_wheel_noise_rad"),
        _one("I_HW_DROP", "-", "hand-wheel dropout flag (1: lost)", "hand_wheel_dropout"),
        _one("I_RK_NOISE", "rad", "rack sensor noise draw", "rack_noise_rad"),
        _one("I_RK_DROP", "-", "rack dropout flag (1: lost)", "rack_dropout"),
    ),
)

# outputs per sample ---------------------------------------------------------------------
OUT = Layout(
    "outputs",
    "O_",
    (
        _one("O_THETA", "rad", "hand-wheel angle", "theta_rad"),
        _one("O_OMEGA", "rad/s", "hand-wheel rate", "omega_rad_s"),
        _one("O_SEN", "rad", "sensed hand-wheel angle (5.1a)", "theta_sen_rad"),
        _one("O_IIR", "rad/s", "filtered hand-wheel rate (5.3)", "omega_iir_rad_s"),
        _one("O_TSW", "N·m", "mean driver torque over the sample", "driver_torque_nm"),
        _one("O_TMOT", "N·m", "hand-wheel motor torque delivered", "motor_torque_nm"),
        _one("O_TF", "N·m", "model part of the command", "feedforward_torque_nm"),
        _one("O_TADD", "N·m", "spring part of the command", "virtual_spring_torque_nm"),
        _one("O_RK", "rad", "rack steer (hand-wheel coordinates)", "rack_steer_rad"),
        _one("O_RK_OMEGA", "rad/s", "rack rate", "rack_omega_rad_s"),
        _one("O_RK_SEN", "rad", "sensed rack steer", "rack_steer_sen_rad"),
        _one("O_RK_TM", "N·m", "rack motor torque delivered", "rack_motor_torque_nm"),
        _one("O_RK_LOAD", "N·m", "rack load of the truth vehicle", "rack_load_nm"),
        _one("O_RK_DIST", "N·m", "rack disturbance", "rack_disturbance_nm"),
        _one("O_KHAT", "N·m/rad", "adaptive SMC stiffness k̂_r", "smc_stiffness_nm_per_rad"),
        _one("O_FYF", "N", "front lateral tyre force", "fy_front_n"),
        _one("O_MZF", "N·m", "front aligning moment", "mz_front_nm"),
        _one("O_ALPHA", "rad", "front slip angle", "alpha_front_rad"),
        _one("O_AY_", "m/s²", "lateral acceleration", "ay_mps2"),
        _one("O_YAW", "rad/s", "yaw rate", "yaw_rate_rad_s"),
        _one("O_SPEED", "m/s", "speed", "speed_mps"),
        _one("O_MU", "-", "friction coefficient", "mu"),
        _one("O_KBAR", "N·m/rad", "nominal lateral stiffness K̄_r(v)", "kbar_nm_per_rad"),
        _one("O_EST_B", "N·m·s/rad", "estimated damping b̂_r", "est_damping_nms_per_rad"),
        _one("O_EST_F", "N·m", "estimated friction F̂_r", "est_friction_nm"),
        _one("O_EST_K", "-", "estimated stiffness ratio Δ̂_k", "est_stiffness_ratio"),
        _one("O_RHO_D", "-", "update ratio ρ_d", "rho_d"),
        _one("O_RHO_F", "-", "update ratio ρ_f", "rho_f"),
        _one("O_RHO_K", "-", "update ratio ρ_k", "rho_k"),
        _one("O_GAMMA", "-", "hand-wheel IIR coefficient γ", "gamma"),
        _one("O_M33A", "-", "passivity margin (5.33a)", "margin_5_33a"),
        _one("O_M35", "-", "passivity margin (5.35)", "margin_5_35"),
        _one("O_REDUCED", "-", "1 if the update was reduced", "update_reduced"),
        _one("O_THETA0", "rad", "elastic equilibrium θ_0 (3.8)", "theta0_rad"),
        _one("O_EXC", "rad", "online rack-steer excitation", "est_excitation_rad"),
        _one("O_UPD_TANK", "J", "energy tank of the passive update (U.3)", "update_tank_j"),
        _one(
            "O_RK_DYN",
            "rad",
            "dynamic rack steer θ_d of the true rack steer (load dynamics)",
            "rack_steer_dynamic_rad",
        ),
    ),
)

# state per scenario (carried between calls) ---------------------------------------------
STATE = Layout(
    "state",
    "K_",
    (
        _one("K_THETA", "rad", "hand-wheel angle"),
        _one("K_OMEGA", "rad/s", "hand-wheel rate"),
        _one("K_RACK", "rad", "rack steer"),
        _one("K_RACK_OMEGA", "rad/s", "rack rate"),
        _one("K_SEN_PREV", "rad", "held hand-wheel sensor angle"),
        _one("K_W_IIR", "rad/s", "filtered hand-wheel rate"),
        _one("K_RK_SEN_PREV", "rad", "held rack sensor angle"),
        _one("K_RK_IIR", "rad/s", "filtered rack rate"),
        _one("K_RK_ACCEL", "rad/s²", "rack acceleration (finite difference)"),
        _one("K_REF_RATE_PREV", "rad/s", "reference rate of the last sample"),
        _one("K_REF_ACCEL", "rad/s²", "low-passed reference acceleration"),
        _one("K_KHAT", "N·m/rad", "adaptive SMC stiffness k̂_r"),
        _one("K_TMR_PREV", "N·m", "rack motor command of the last sample"),
        _one("K_THETA0", "rad", "elastic equilibrium θ_0"),
        _one("K_RHO_D", doc="ρ_d (the update's result, 7 entries from here)"),
        _one("K_RHO_F", doc="ρ_f"),
        _one("K_RHO_K", doc="ρ_k"),
        _one("K_GAMMA", doc="γ"),
        _one("K_M33A", doc="margin (5.33a)"),
        _one("K_M35", doc="margin (5.35)"),
        _one("K_REDUCED", doc="1 if the update was reduced"),
        _one("K_SAMPLE", "samples", "absolute sample index of the next call"),
        _one("K_DIVERGED", "samples", "absolute sample of divergence, -1: none"),
        Column("K_VEH", N_VEH_STATE, doc="vehicle state (sbw_eval.stack.vehicle S_*)"),
        Column(
            "K_X",
            4,
            doc="estimator state M̂_r, b̂_r, F̂_r, Δ̂_k (4.12)",
            parts=("K_EST_INERTIA", "K_EST_DAMPING", "K_EST_FRICTION", "K_EST_STIFFNESS_RATIO"),
        ),
        Column("K_P", 16, doc="estimator covariance, row major"),
        Column("K_LAST", OUT.size, doc="last output row (held after divergence)"),
        _one("K_HW_AGE", "samples", "samples since the hand-wheel sensor's last update"),
        _one("K_RK_AGE", "samples", "samples since the rack sensor's last update"),
        _one("K_TMOT_PREV", "N·m", "limited hand-wheel command of the last sample (slew)"),
        Column("K_HW_BUF", BUF_LEN, "rad", "hand-wheel delay ring buffer (slot h % BUF_LEN)"),
        Column("K_RK_BUF", BUF_LEN, "rad", "rack delay ring buffer"),
        Column("K_PF", N_PREFILTER, doc="estimator's measurement pre-filter states"),
        Column("K_CTRL_X", MAX_STATE, doc="the feel controller's state x"),
        _one("K_LAST_SPEED", "km/h", "speed of the coefficients in K_WS_A/K_WS_B, -1: none"),
        _one("K_KBAR", "N·m/rad", "K̄_r at K_LAST_SPEED"),
        _one("K_B_TYRE", "N·m·s/rad", "b̄_t at K_LAST_SPEED"),
        _one("K_A_SUM", doc="sum of the stiffness basis coefficients"),
        _one("K_B_SUM", doc="sum of the damping basis coefficients"),
        _one("K_CALL_DIVERGED", "samples", "divergence sample within the last call, -1: none"),
        _one("K_TS_HELD", "N·m", "column-torque sensor's held torque"),
        _one("K_TSW_PREV", "N·m", "driver torque of the last sample"),
        Column("K_ACT", N_ACT_STATE, doc="actuator state (backlash gap, Bouc–Wen z)"),
        Column("K_WS_A", N_STIFF, doc="workspace: stiffness coefficients (3.6)"),
        Column("K_WS_B", N_DAMP, doc="workspace: damping and friction coefficients"),
        Column("K_WS_RHO_RAW", 3, doc="workspace: limited ratios (6.3)"),
        Column("K_WS_UPD", 7, doc="workspace: update_step's result"),
        Column("K_WS_PLANT_SENSOR", 4, doc="workspace: (B, F, Δ_s, N T) of the sensor in use"),
        Column("K_WS_H", 4, doc="workspace: the estimator's regression row"),
        Column("K_WS_KWORK", 24, doc="workspace: the Kalman step's (6, 4) scratch"),
        Column("K_WS_VOUT", N_VEH_OUT, doc="workspace: the vehicle's outputs"),
        Column("K_WS_SIG", N_SIG, doc="workspace: the controller's signals (SIG_*)"),
        _one("K_EXC_MEAN", "rad", "EW mean of the sensed rack steer (excitation gate)"),
        _one("K_EXC_VAR", "rad²", "EW variance of the sensed rack steer"),
        _one("K_UPD_TANK", "J", "energy tank of the passive update (U.3)"),
        _one("K_UPD_PEAK", "J", "largest rendered spring energy at an update (U.5)"),
        _one("K_BAND_LEFT", "samples", "samples the band gate still holds (U.8)"),
        Column("K_LD_EST", N_DYNAMICS_STATE, doc="estimator's load dynamics on the sensed rack"),
        Column("K_LD_TRUE", N_DYNAMICS_STATE, doc="the same dynamics on the true rack (truth)"),
        Column("K_ALIGN", 2, doc="estimator's lag alignment: rack torque [N·m], θ_d [rad] (4.12l)"),
    ),
)

# configuration: the integer indices (numba reads them as compile-time constants)
C_MODE = CFG["C_MODE"]
C_HW_J = CFG["C_HW_J"]
C_HW_B = CFG["C_HW_B"]
C_HW_F = CFG["C_HW_F"]
C_HW_SUB = CFG["C_HW_SUB"]
C_HW_DELTA = CFG["C_HW_DELTA"]
C_T = CFG["C_T"]
C_ARM_K = CFG["C_ARM_K"]
C_ARM_B = CFG["C_ARM_B"]
C_RK_M = CFG["C_RK_M"]
C_RK_B = CFG["C_RK_B"]
C_RK_F = CFG["C_RK_F"]
C_RK_SUB = CFG["C_RK_SUB"]
C_RK_DELTA = CFG["C_RK_DELTA"]
C_RK_GAMMA = CFG["C_RK_GAMMA"]
C_RK_LIMIT = CFG["C_RK_LIMIT"]
C_EST_INERTIA = CFG["C_EST_INERTIA"]
C_EST_USE_INERTIA = CFG["C_EST_USE_INERTIA"]
C_EST_DEADBAND = CFG["C_EST_DEADBAND"]
C_EST_STICK_BAND = CFG["C_EST_STICK_BAND"]
C_EST_STICK_QUANTA = CFG["C_EST_STICK_QUANTA"]
C_EST_ALIGN = CFG["C_EST_ALIGN"]
C_EST_SHARE_B = CFG["C_EST_SHARE_B"]
C_EST_SHARE_F = CFG["C_EST_SHARE_F"]
C_EST_MIN_SPEED = CFG["C_EST_MIN_SPEED"]
C_EST_R = CFG["C_EST_R"]
C_A1 = CFG["C_A1"]
C_A2 = CFG["C_A2"]
C_A3 = CFG["C_A3"]
C_UPD_FLOOR = CFG["C_UPD_FLOOR"]
C_UPD_B = CFG["C_UPD_B"]
C_UPD_F = CFG["C_UPD_F"]
C_UPD_MIN_KPH = CFG["C_UPD_MIN_KPH"]
C_BASE_BM = CFG["C_BASE_BM"]
C_BASE_FM = CFG["C_BASE_FM"]
C_BASE_KF = CFG["C_BASE_KF"]
C_BASE_KM = CFG["C_BASE_KM"]
C_CTRL_UPDATE = CFG["C_CTRL_UPDATE"]
C_RK_ADAPT = CFG["C_RK_ADAPT"]
C_DIVERGE = CFG["C_DIVERGE"]
C_UPD_EVERY = CFG["C_UPD_EVERY"]
C_SMC = CFG["C_SMC"]
C_SMC_LAMBDA = CFG["C_SMC_LAMBDA"]
C_SMC_SWITCHING = CFG["C_SMC_SWITCHING"]
C_SMC_BOUNDARY = CFG["C_SMC_BOUNDARY"]
C_SMC_RHO = CFG["C_SMC_RHO"]
C_SMC_K_MAX = CFG["C_SMC_K_MAX"]
C_SMC_EPS = CFG["C_SMC_EPS"]
C_SMC_M = CFG["C_SMC_M"]
C_SMC_B = CFG["C_SMC_B"]
C_SMC_F = CFG["C_SMC_F"]
C_SMC_RATIO = CFG["C_SMC_RATIO"]
C_Q = CFG["C_Q"]
C_X0 = CFG["C_X0"]
C_P0 = CFG["C_P0"]
C_VEH = CFG["C_VEH"]
C_HW_PERIOD = CFG["C_HW_PERIOD"]
C_HW_BIAS = CFG["C_HW_BIAS"]
C_HW_DELAY = CFG["C_HW_DELAY"]
C_HW_STUCK = CFG["C_HW_STUCK"]
C_RK_PERIOD = CFG["C_RK_PERIOD"]
C_RK_BIAS = CFG["C_RK_BIAS"]
C_RK_DELAY = CFG["C_RK_DELAY"]
C_RK_STUCK = CFG["C_RK_STUCK"]
C_TM_LIMIT = CFG["C_TM_LIMIT"]
C_TM_RATE = CFG["C_TM_RATE"]
C_RK_LOST = CFG["C_RK_LOST"]
C_FIX_RHO_D = CFG["C_FIX_RHO_D"]
C_FIX_RHO_F = CFG["C_FIX_RHO_F"]
C_FIX_RHO_K = CFG["C_FIX_RHO_K"]
C_FIX_GAMMA = CFG["C_FIX_GAMMA"]
C_FIX_REDUCED = CFG["C_FIX_REDUCED"]
C_EST_PF_POLE = CFG["C_EST_PF_POLE"]
C_EST_LOWER = CFG["C_EST_LOWER"]
C_UPD_GAMMA_RULE = CFG["C_UPD_GAMMA_RULE"]
C_HW_FROM = CFG["C_HW_FROM"]
C_HW_DELTA0 = CFG["C_HW_DELTA0"]
C_RK_FROM = CFG["C_RK_FROM"]
C_RK_DELTA0 = CFG["C_RK_DELTA0"]
C_BT_N = CFG["C_BT_N"]
C_BT_V = CFG["C_BT_V"]
C_BT_B = CFG["C_BT_B"]
C_CTRL_P = CFG["C_CTRL_P"]
C_CTRL_X0 = CFG["C_CTRL_X0"]
C_TS_RES = CFG["C_TS_RES"]
C_TS_PERIOD = CFG["C_TS_PERIOD"]
C_TS_USED = CFG["C_TS_USED"]
C_ACT_KIND = CFG["C_ACT_KIND"]
C_ACT_P = CFG["C_ACT_P"]
C_EXC_MIN = CFG["C_EXC_MIN"]
C_EXC_POLE = CFG["C_EXC_POLE"]
C_UPD_HOLD = CFG["C_UPD_HOLD"]
C_UPD_TANK_FRACTION = CFG["C_UPD_TANK_FRACTION"]
C_BAND_GAIN = CFG["C_BAND_GAIN"]
C_BAND_HOLD = CFG["C_BAND_HOLD"]
C_LD = CFG["C_LD"]

# inputs: the integer indices (numba reads them as compile-time constants)
I_DRIVER_TORQUE = IN["I_DRIVER_TORQUE"]
I_TARGET_ANGLE = IN["I_TARGET_ANGLE"]
I_SPEED = IN["I_SPEED"]
I_MU = IN["I_MU"]
I_RACK_DISTURBANCE = IN["I_RACK_DISTURBANCE"]
I_HW_NOISE = IN["I_HW_NOISE"]
I_HW_DROP = IN["I_HW_DROP"]
I_RK_NOISE = IN["I_RK_NOISE"]
I_RK_DROP = IN["I_RK_DROP"]

# outputs: the integer indices (numba reads them as compile-time constants)
O_THETA = OUT["O_THETA"]
O_OMEGA = OUT["O_OMEGA"]
O_SEN = OUT["O_SEN"]
O_IIR = OUT["O_IIR"]
O_TSW = OUT["O_TSW"]
O_TMOT = OUT["O_TMOT"]
O_TF = OUT["O_TF"]
O_TADD = OUT["O_TADD"]
O_RK = OUT["O_RK"]
O_RK_OMEGA = OUT["O_RK_OMEGA"]
O_RK_SEN = OUT["O_RK_SEN"]
O_RK_TM = OUT["O_RK_TM"]
O_RK_LOAD = OUT["O_RK_LOAD"]
O_RK_DIST = OUT["O_RK_DIST"]
O_KHAT = OUT["O_KHAT"]
O_FYF = OUT["O_FYF"]
O_MZF = OUT["O_MZF"]
O_ALPHA = OUT["O_ALPHA"]
O_AY_ = OUT["O_AY_"]
O_YAW = OUT["O_YAW"]
O_SPEED = OUT["O_SPEED"]
O_MU = OUT["O_MU"]
O_KBAR = OUT["O_KBAR"]
O_EST_B = OUT["O_EST_B"]
O_EST_F = OUT["O_EST_F"]
O_EST_K = OUT["O_EST_K"]
O_RHO_D = OUT["O_RHO_D"]
O_RHO_F = OUT["O_RHO_F"]
O_RHO_K = OUT["O_RHO_K"]
O_GAMMA = OUT["O_GAMMA"]
O_M33A = OUT["O_M33A"]
O_M35 = OUT["O_M35"]
O_REDUCED = OUT["O_REDUCED"]
O_THETA0 = OUT["O_THETA0"]
O_EXC = OUT["O_EXC"]
O_UPD_TANK = OUT["O_UPD_TANK"]
O_RK_DYN = OUT["O_RK_DYN"]

# state: the integer indices (numba reads them as compile-time constants)
K_THETA = STATE["K_THETA"]
K_OMEGA = STATE["K_OMEGA"]
K_RACK = STATE["K_RACK"]
K_RACK_OMEGA = STATE["K_RACK_OMEGA"]
K_SEN_PREV = STATE["K_SEN_PREV"]
K_W_IIR = STATE["K_W_IIR"]
K_RK_SEN_PREV = STATE["K_RK_SEN_PREV"]
K_RK_IIR = STATE["K_RK_IIR"]
K_RK_ACCEL = STATE["K_RK_ACCEL"]
K_REF_RATE_PREV = STATE["K_REF_RATE_PREV"]
K_REF_ACCEL = STATE["K_REF_ACCEL"]
K_KHAT = STATE["K_KHAT"]
K_TMR_PREV = STATE["K_TMR_PREV"]
K_THETA0 = STATE["K_THETA0"]
K_RHO_D = STATE["K_RHO_D"]
K_RHO_F = STATE["K_RHO_F"]
K_RHO_K = STATE["K_RHO_K"]
K_GAMMA = STATE["K_GAMMA"]
K_M33A = STATE["K_M33A"]
K_M35 = STATE["K_M35"]
K_REDUCED = STATE["K_REDUCED"]
K_SAMPLE = STATE["K_SAMPLE"]
K_DIVERGED = STATE["K_DIVERGED"]
K_VEH = STATE["K_VEH"]
K_X = STATE["K_X"]
K_EST_INERTIA = STATE["K_EST_INERTIA"]
K_EST_DAMPING = STATE["K_EST_DAMPING"]
K_EST_FRICTION = STATE["K_EST_FRICTION"]
K_EST_STIFFNESS_RATIO = STATE["K_EST_STIFFNESS_RATIO"]
K_P = STATE["K_P"]
K_LAST = STATE["K_LAST"]
K_HW_AGE = STATE["K_HW_AGE"]
K_RK_AGE = STATE["K_RK_AGE"]
K_TMOT_PREV = STATE["K_TMOT_PREV"]
K_HW_BUF = STATE["K_HW_BUF"]
K_RK_BUF = STATE["K_RK_BUF"]
K_PF = STATE["K_PF"]
K_CTRL_X = STATE["K_CTRL_X"]
K_LAST_SPEED = STATE["K_LAST_SPEED"]
K_KBAR = STATE["K_KBAR"]
K_B_TYRE = STATE["K_B_TYRE"]
K_A_SUM = STATE["K_A_SUM"]
K_B_SUM = STATE["K_B_SUM"]
K_CALL_DIVERGED = STATE["K_CALL_DIVERGED"]
K_TS_HELD = STATE["K_TS_HELD"]
K_TSW_PREV = STATE["K_TSW_PREV"]
K_ACT = STATE["K_ACT"]
K_WS_A = STATE["K_WS_A"]
K_WS_B = STATE["K_WS_B"]
K_WS_RHO_RAW = STATE["K_WS_RHO_RAW"]
K_WS_UPD = STATE["K_WS_UPD"]
K_WS_PLANT_SENSOR = STATE["K_WS_PLANT_SENSOR"]
K_WS_H = STATE["K_WS_H"]
K_WS_KWORK = STATE["K_WS_KWORK"]
K_WS_VOUT = STATE["K_WS_VOUT"]
K_WS_SIG = STATE["K_WS_SIG"]
K_EXC_MEAN = STATE["K_EXC_MEAN"]
K_EXC_VAR = STATE["K_EXC_VAR"]
K_UPD_TANK = STATE["K_UPD_TANK"]
K_UPD_PEAK = STATE["K_UPD_PEAK"]
K_BAND_LEFT = STATE["K_BAND_LEFT"]
K_LD_EST = STATE["K_LD_EST"]
K_LD_TRUE = STATE["K_LD_TRUE"]
K_ALIGN = STATE["K_ALIGN"]
N_CFG = CFG.size
N_IN = IN.size
N_OUT = OUT.size
N_KSTATE = STATE.size
N_DRIVER_IN = I_HW_NOISE
"""The first ``N_DRIVER_IN`` inputs are the scenario's; the rest are fault draws."""
FAULT_INPUTS = (I_HW_NOISE, I_HW_DROP, I_RK_NOISE, I_RK_DROP)
"""Input columns of :meth:`sbw_eval.stack.faults.FaultStream.draw`, in its column order:
noise added to the sensed angle at an update [rad] and dropout flag (1: update lost)."""
IN_NAMES = IN.labels()
"""History names of the inputs, in column order."""
OUT_NAMES = OUT.labels()
"""History column names of the outputs, in column order (``sbw_eval.stack.simulate``)."""
OUT_UNITS = OUT.units()
"""Unit of each output by history column name."""

for _layout in (CFG, IN, OUT, STATE):
    _layout.check_aliases(globals())
if N_DRIVER_IN + len(FAULT_INPUTS) != N_IN or FAULT_INPUTS != tuple(range(N_DRIVER_IN, N_IN)):
    raise ImportError("inputs: the fault draws must be the last columns")
