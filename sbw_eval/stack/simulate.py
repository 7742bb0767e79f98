"""One closed-loop simulation API for the whole SBW vehicle, compiled or reference.

:func:`simulate` runs one scenario — hand wheel, feel controller, rack, tyres,
road — at 1 kHz for a given driver input, friction along the path and speed,
and returns a time-history table (pandas) with every signal an engineer would
plot.  :func:`simulate_batch` runs many scenarios in one call of the compiled
kernel (:func:`sbw_eval.stack.kernel.run_sbw`).  :func:`run_reference` runs
the same scenario through a Python loop with the filterpy estimator and the
reference passivity analysis: it is the reference the kernel is tested
against.

Controllers (:mod:`sbw_eval.stack.controllers`): ``proposed`` (6.9 with the
update), ``proposed-no-update`` (ρ = 1), ``rack-force`` and ``position-error``
(the baselines of 7.3), ``torque-feedback-smc`` and ``admittance`` (chapter 1),
or a user's plug-in by import path.  Hand-wheel actuators
(:mod:`sbw_eval.stack.actuators`): ``direct``, ``geared``, ``mr-damper``.

Sensor and actuator faults (:mod:`sbw_eval.stack.faults`) are part of the
configuration (:attr:`SbwConfig.faults`); their noise and dropout draws are
made here, before the run, from the faults' seed.  :func:`run_reference`
runs the nominal sensors and motors only and rejects any fault.

The ground-truth stiffness ratio (SPEC 3.5) is added after the run from the
noise-free rack load (:func:`sbw_eval.stack.truth.windowed_stiffness_ratio`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.stack import controllers
from sbw_eval.stack import kernel as K
from sbw_eval.stack.actuators import (
    ACTUATORS,
    N_ACT_PARAMS,
    N_ACT_STATE,
    GearedMotorParams,
    MrDamperParams,
)
from sbw_eval.stack.estimator import EstimatorParams, RoadEstimator
from sbw_eval.stack.faults import Faults, sample_index
from sbw_eval.stack.feel import BaselineParams, VirtualSpringParams
from sbw_eval.stack.lateral_load import LateralLoadModel, lateral_stiffness
from sbw_eval.stack.passivity import GAMMA_RULES, MotionBounds
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.rack import RackParams, SmcParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    LOW_SPEED_KPH,
    N_DAMP,
    N_STIFF,
    ArtificialSteeringModel,
    RenderingCoefficients,
    SteeringModelTable,
    equilibrium_rate,
    equilibrium_scale,
    load_table,
)
from sbw_eval.stack.truth import windowed_stiffness_ratio
from sbw_eval.stack.update import (
    UpdateParams,
    gamma_tables,
    limited_ratios,
    reference_update,
    update_step,
)
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.validation import finite_array, in_range, non_negative

LOG = logging.getLogger("sbw_eval")
"""The project's logger; the update's reductions are reported on it."""
MU_MAX = 1.5
"""Largest accepted friction coefficient [-] (racing tyres on a dry track)."""
DEFAULT_RACK = RackParams(substeps=2, iir_gamma=0.85, resolution_rad=np.deg2rad(0.02))
"""Rack of the whole-vehicle loop (2 sub-steps: its fastest mode, the SMC's
damping on M_r, has a time constant of 2.5 ms): a motor-encoder position sensor through the
ball screw resolves about 0.02 deg of rack steer; with 0.1 deg the velocity
quantum (1.7 rad/s) swamps the rack rates of an 80 km/h weave and the
estimate reads 10–15 % low."""
DEFAULT_SMC = SmcParams(
    switching_gain_nm=10.0, boundary_layer_rad_s=0.5, friction_velocity_rad_s=0.3
)
"""Rack position control: a 10 N·m switching gain (five times the rack
friction) keeps tracking within 1 deg when the tyre saturates on ice; with
2 N·m the rack lagged by 13 deg there.  The friction compensation's smoothed
sign ``sat(θ̇̂/ε)`` is sized for the rack sensor: with 0.02 deg and γ = 0.85
the filtered velocity's quantization noise is about 0.03 rad/s (one standard
deviation), and ε = 0.3 rad/s (ten of them) keeps the ±F̂_r term from
flipping on that noise; at ε = 0.05 rad/s it did (README, "Why the estimate
used to read low")."""
DEFAULT_SPRING = VirtualSpringParams(dead_zone_rad=np.deg2rad(1.0))
"""Virtual spring: a 1 deg dead zone hides the tracking error of normal driving."""


TYRE_DAMPING_SPEEDS_KPH = (15.0, 20.0, 28.0, 35.0, 42.0, 50.0, 65.0, 80.0, 95.0, 110.0, 130.0)
"""Speeds of the default car's tyre-damping table [km/h] (it changes sign near 60 km/h)."""
TYRE_DAMPING_NMS_PER_RAD = (
    0.597, 0.8009, 0.9925, 1.0451, 0.9203, 0.6547, -0.2476, -1.4192, -2.6746, -3.7804, -5.1096,
)  # fmt: skip
"""Nominal tyre damping of the default car at :data:`TYRE_DAMPING_SPEEDS_KPH`
[N·m·s/rad] (:func:`sbw_eval.studies.calibration.calibrate_tyre_damping`)."""
DRY_CALIBRATED = LateralLoadModel(
    a1_m2=7.84,
    a2_s2=0.0095048,
    a3_kgm2=0.512511,
    tyre_damping_speeds_mps=tuple(v / 3.6 for v in TYRE_DAMPING_SPEEDS_KPH),
    tyre_damping_nms_per_rad=TYRE_DAMPING_NMS_PER_RAD,
)
"""``K̄_r(v)`` of the default vehicle refitted to dry 0.3 g weaves (20–110 km/h) by
:func:`sbw_eval.studies.calibration.calibrate` (as Fig. 4.2 of the text): 10–20 %
below the linear bicycle model, so that dry asphalt reads ≈ 1; with the nominal
tyre damping ``b̄_t(v)`` of :func:`sbw_eval.studies.calibration.calibrate_tyre_damping`
(15–130 km/h)."""


def default_load_model(vehicle: VehicleParams) -> LateralLoadModel:
    """The estimator's ``K̄_r(v)`` for a vehicle.

    The dry calibration :data:`DRY_CALIBRATED` for the default vehicle, else the
    linear bicycle model of ``vehicle`` (calibrate it with
    :func:`sbw_eval.studies.calibration.calibrate`).
    """
    if vehicle == VehicleParams():
        return DRY_CALIBRATED
    return LateralLoadModel.from_vehicle(vehicle)


@dataclass(frozen=True, kw_only=True)
class SbwConfig:
    """Everything that defines one SBW vehicle and its feel controller.

    Attributes
    ----------
    controller
        One of :data:`sbw_eval.stack.kernel.CONTROLLERS` or the import path
        ``"package.module:Name"`` of a :class:`sbw_eval.stack.controllers.FeelController`.
    plant, sensor
        Hand-wheel plant and angle sensor (``sensor.iir_gamma`` is replaced by
        the update's choice).
    rack, smc
        Rack plant/sensor and its position control.
    estimator
        Road estimator design (Table 1).
    load_model
        ``K̄_r(v)``; built from ``vehicle`` when ``None``.
    update
        Parameter-update settings.
    spring
        Virtual spring with dead zone.
    baselines
        Gains of the baseline controllers.
    vehicle
        Truth vehicle.
    bounds
        Motion bounds for ``E_F``.
    arm_stiffness_nm_per_rad, arm_damping_nms_per_rad
        Driver arm impedance towards the target angle (0 = torque input only).
    diverge_rad
        Hand-wheel angle beyond which a run counts as diverged [rad].
    table
        Steering-model table; the shipped one when ``None``.
    faults
        Sensor and actuator faults (:mod:`sbw_eval.stack.faults`); nominal
        by default.
    actuator
        Hand-wheel actuator, one of :data:`sbw_eval.stack.actuators.ACTUATORS`.
    geared, mr_damper
        Parameters of the ``geared`` and ``mr-damper`` actuators.
    torque_sensor
        Column-torque sensor (``SIG_TORQUE_SEN`` of the controllers; read by
        ``torque-feedback-smc`` and ``admittance`` only).
    """

    controller: str = "proposed"
    plant: HandWheelParams = field(default_factory=lambda: HandWheelParams(substeps=10))
    sensor: SensorParams = field(default_factory=SensorParams)
    rack: RackParams = field(default_factory=lambda: DEFAULT_RACK)
    smc: SmcParams = field(default_factory=lambda: DEFAULT_SMC)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    load_model: LateralLoadModel | None = None
    update: UpdateParams = field(default_factory=UpdateParams)
    spring: VirtualSpringParams = field(default_factory=lambda: DEFAULT_SPRING)
    baselines: BaselineParams = field(default_factory=BaselineParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    bounds: MotionBounds = field(default_factory=MotionBounds)
    arm_stiffness_nm_per_rad: float = 0.0
    arm_damping_nms_per_rad: float = 0.0
    diverge_rad: float = 3.0 * np.pi
    table: SteeringModelTable | None = None
    faults: Faults = field(default_factory=Faults)
    torque_sensor: controllers.TorqueSensorParams = field(
        default_factory=controllers.TorqueSensorParams
    )
    actuator: str = "direct"
    geared: GearedMotorParams = field(default_factory=GearedMotorParams)
    mr_damper: MrDamperParams = field(default_factory=MrDamperParams)

    def __post_init__(self) -> None:
        if not isinstance(self.faults, Faults):
            raise ParameterError("faults", f"must be a Faults, got {type(self.faults).__name__}")
        controllers.resolve(self.controller)  # a built-in or an importable plug-in
        if self.actuator not in ACTUATORS:
            raise ParameterError(
                "actuator", f"must be one of {list(ACTUATORS)}, got {self.actuator!r}"
            )
        non_negative("arm_stiffness_nm_per_rad", self.arm_stiffness_nm_per_rad)
        non_negative("arm_damping_nms_per_rad", self.arm_damping_nms_per_rad)
        in_range("diverge_rad", self.diverge_rad, 0.0, 100.0, low_open=True)
        if abs(self.rack.sample_time_s - self.sensor.sample_time_s) > 1e-15:
            raise ParameterError("rack.sample_time_s", "must equal sensor.sample_time_s")

    def feel_controller(self) -> controllers.FeelController:
        """The feel controller named by :attr:`controller`."""
        return controllers.resolve(self.controller)

    def steering_table(self) -> SteeringModelTable:
        """The steering-model table in use."""
        return self.table if self.table is not None else load_table()

    def lateral_load(self) -> LateralLoadModel:
        """The estimator's ``K̄_r(v)``."""
        return self.load_model if self.load_model is not None else default_load_model(self.vehicle)

    def update_sensor(self) -> SensorParams:
        """The hand-wheel sensor as fitted, for the passivity-based update.

        :attr:`sensor` with the fault's resolution ``Δ`` and the sampling
        period ``N T`` of a slower sensor (``N`` = ``period_samples``); the
        γ tables (:func:`sbw_eval.stack.update.gamma_tables`) and the update's
        margins are computed for it.  :attr:`sensor` itself when the fault
        changes neither.
        """
        f = self.faults.hand_wheel_sensor
        s = self.sensor
        resolution = s.resolution_rad if f.resolution_rad is None else f.resolution_rad
        if resolution == s.resolution_rad and f.period_samples == 1:
            return s
        return replace(
            s, resolution_rad=resolution, sample_time_s=s.sample_time_s * f.period_samples
        )

    def initial_update_sensor(self) -> SensorParams:
        """The hand-wheel sensor fitted at the first sample: nominal before a sensor switch.

        :meth:`update_sensor` when the fault acts from the start; :attr:`sensor`
        when it starts later (``SensorFault.from_s``).
        """
        if self.faults.hand_wheel_sensor.switches:
            return self.sensor
        return self.update_sensor()

    def update_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """γ candidates and the update's ``E_F`` and effective-damping tables.

        Each table holds the sensor fitted before a hand-wheel sensor switch
        and the one after it side by side (``2 × len(γ)``; the same table
        twice without a switch), as :func:`sbw_eval.stack.kernel.run_sbw`
        takes them.
        """
        after, before = self.update_sensor(), self.initial_update_sensor()
        g, ef1, effd1 = gamma_tables(after, self.bounds)
        if before == after:  # no switch: the same table twice, computed once
            ef0, effd0 = ef1, effd1
        else:
            _, ef0, effd0 = gamma_tables(before, self.bounds)
        return g, np.concatenate([ef0, ef1]), np.concatenate([effd0, effd1])

    def config_row(self, table: SteeringModelTable) -> np.ndarray:
        """Return this configuration as a row of :func:`sbw_eval.stack.kernel.run_sbw`."""
        c = np.zeros(K.N_CFG)
        ctrl = self.feel_controller()
        c[K.C_MODE] = K.CONTROLLERS.index(ctrl.name) if ctrl.name in K.CONTROLLERS else -1
        c[K.C_CTRL_UPDATE] = float(ctrl.uses_update)
        c[K.C_RK_ADAPT] = float(ctrl.adapts_rack_stiffness)
        p_ctrl = ctrl.parameter_vector(self)
        c[K.C_CTRL_P : K.C_CTRL_P + p_ctrl.size] = p_ctrl
        x_ctrl = ctrl.state_vector()
        c[K.C_CTRL_X0 : K.C_CTRL_X0 + x_ctrl.size] = x_ctrl
        c[K.C_TS_RES] = self.torque_sensor.resolution_nm
        c[K.C_TS_PERIOD] = self.torque_sensor.period_samples
        c[K.C_TS_USED] = float(ctrl.uses_torque_sensor)
        c[K.C_ACT_KIND] = ACTUATORS.index(self.actuator)
        p_act = np.zeros(0)
        if self.actuator == "geared":
            p_act = self.geared.as_array()
        elif self.actuator == "mr-damper":
            p_act = self.mr_damper.as_array()
        c[K.C_ACT_P : K.C_ACT_P + p_act.size] = p_act
        p, s, r = self.plant, self.sensor, self.rack
        c[K.C_HW_J], c[K.C_HW_B], c[K.C_HW_F] = p.as_array()
        c[K.C_HW_SUB] = p.substeps
        c[K.C_HW_DELTA] = self.update_sensor().resolution_rad
        c[K.C_T] = s.sample_time_s
        c[K.C_ARM_K] = self.arm_stiffness_nm_per_rad
        c[K.C_ARM_B] = self.arm_damping_nms_per_rad
        c[K.C_RK_M], c[K.C_RK_B], c[K.C_RK_F] = r.as_array()
        c[K.C_RK_SUB] = r.substeps
        rk_res = self.faults.rack_sensor.resolution_rad
        c[K.C_RK_DELTA] = r.resolution_rad if rk_res is None else rk_res
        c[K.C_RK_GAMMA] = r.iir_gamma
        c[K.C_RK_LIMIT] = r.torque_limit_nm
        lm = self.lateral_load()
        c[K.C_A1], c[K.C_A2], c[K.C_A3] = lm.a1_m2, lm.a2_s2, lm.a3_kgm2
        bt_speeds, bt_values = lm.tyre_damping_table()
        c[K.C_BT_N] = bt_speeds.size
        c[K.C_BT_V : K.C_BT_V + bt_speeds.size] = bt_speeds
        c[K.C_BT_B : K.C_BT_B + bt_values.size] = bt_values
        e = self.estimator
        c[K.C_EST_INERTIA] = e.initial_inertia_kgm2
        c[K.C_EST_USE_INERTIA] = float(e.estimate_inertia)
        c[K.C_EST_DEADBAND] = e.sign_deadband_rad_s
        c[K.C_EST_MIN_SPEED] = e.min_speed_mps
        c[K.C_EST_R] = e.measurement_variance_nm2
        c[K.C_Q : K.C_Q + 4] = e.process_variances()
        c[K.C_X0 : K.C_X0 + 4] = e.initial_state()
        c[K.C_P0 : K.C_P0 + 4] = np.diag(e.initial_covariance())
        u = self.update
        c[K.C_UPD_FLOOR] = u.rho_floor
        c[K.C_UPD_B] = u.nominal_damping_nms_per_rad
        c[K.C_UPD_F] = u.nominal_friction_nm
        c[K.C_UPD_MIN_KPH] = u.min_speed_kph
        c[K.C_UPD_EVERY] = max(1, round(u.period_s / s.sample_time_s))
        c[K.C_UPD_GAMMA_RULE] = GAMMA_RULES.index(u.gamma_rule)
        c[K.C_EST_PF_POLE] = e.prefilter_pole()
        c[K.C_EST_LOWER : K.C_EST_LOWER + 4] = e.lower_bounds()
        c[K.C_EXC_MIN] = e.excitation_threshold_rad
        c[K.C_EXC_POLE] = e.excitation_pole()
        c[K.C_UPD_HOLD] = float(u.hold)
        base = ArtificialSteeringModel(table).linearize(LOW_SPEED_KPH)
        c[K.C_BASE_BM : K.C_BASE_BM + 4] = (base.b_m, base.f_m, base.k_f, base.k_m)
        c[K.C_DIVERGE] = self.diverge_rad
        c[K.C_SMC : K.C_SMC + 10] = self.smc.as_array()
        c[K.C_VEH : K.C_HW_PERIOD] = self.vehicle.as_array()
        self._fault_columns(c, base)
        return c

    def _fault_columns(self, c: np.ndarray, base: RenderingCoefficients) -> None:
        """Write the fault columns ``C_HW_PERIOD`` … ``C_FIX_REDUCED`` of a config row."""
        t_s = self.sensor.sample_time_s
        hw, rk, act = self.faults.hand_wheel_sensor, self.faults.rack_sensor, self.faults.actuators
        for fault, first in ((hw, K.C_HW_PERIOD), (rk, K.C_RK_PERIOD)):
            c[first] = fault.period_samples
            c[first + 1] = fault.bias_rad
            c[first + 2] = fault.delay_samples
            c[first + 3] = sample_index(fault.stuck_at_s, t_s)
        c[K.C_TM_LIMIT] = -1.0 if act.torque_limit_nm is None else act.torque_limit_nm
        c[K.C_TM_RATE] = -1.0 if act.rate_limit_nm_per_s is None else act.rate_limit_nm_per_s
        c[K.C_RK_LOST] = sample_index(act.rack_motor_lost_at_s, t_s)
        # a sensor switch: the nominal resolution and period before it
        for fault, first, nominal in (
            (hw, K.C_HW_FROM, self.sensor.resolution_rad),
            (rk, K.C_RK_FROM, self.rack.resolution_rad),
        ):
            c[first] = sample_index(fault.from_s, t_s) if fault.switches else -1.0
            c[first + 1] = nominal
        c[K.C_FIX_GAMMA] = -1.0
        if not self.feel_controller().uses_update and self.update_sensor() is not self.sensor:
            # a fixed design is made for the nominal sensor: the update at ρ = 1 there
            g, ef, effd = gamma_tables(self.sensor, self.bounds)
            design = np.zeros(7)
            p = self.plant
            plant_sensor = np.array(
                [p.damping_nms_per_rad, p.friction_nm, self.sensor.resolution_rad, t_s]
            )
            base_arr = np.array([base.b_m, base.f_m, base.k_f, base.k_m])
            rule = GAMMA_RULES.index(self.update.gamma_rule)
            update_step(np.ones(3), base_arr, plant_sensor, g, ef, effd, design, rule)
            c[K.C_FIX_RHO_D : K.C_FIX_RHO_K + 1] = design[0:3]
            c[K.C_FIX_GAMMA] = design[3]
            c[K.C_FIX_REDUCED] = design[6]


@dataclass(frozen=True, kw_only=True)
class SbwInputs:
    """Per-sample inputs of one run (constants are broadcast).

    Attributes
    ----------
    duration_s
        Simulated time [s].
    driver_torque_nm
        Driver torque on the hand wheel [N·m].
    target_angle_rad
        Angle the driver's arm impedance pulls towards [rad].
    speed_mps
        Vehicle speed [m/s], ≥ 0.
    mu
        Friction under the front axle [-], in (0, ``MU_MAX``].
    rack_disturbance_nm
        Road disturbance torque on the rack (curb, gravel) [N·m].
    theta_init_rad
        Initial hand-wheel angle [rad].
    """

    duration_s: float
    driver_torque_nm: float | np.ndarray = 0.0
    target_angle_rad: float | np.ndarray = 0.0
    speed_mps: float | np.ndarray = 20.0
    mu: float | np.ndarray = 0.85
    rack_disturbance_nm: float | np.ndarray = 0.0
    theta_init_rad: float = 0.0

    def array(
        self, sample_time_s: float, faults: Faults | None = None, episode_seed: int | None = None
    ) -> np.ndarray:
        """Validated ``(m, N_IN)`` input array; errors name the field.

        The fault columns (``K.FAULT_INPUTS``) hold the noise and dropout
        draws of ``faults`` (:meth:`sbw_eval.stack.faults.Faults.sequences`
        with ``episode_seed``), zeros without.
        """
        in_range("duration_s", self.duration_s, 0.0, 24 * 3600.0, low_open=True)
        in_range("theta_init_rad", self.theta_init_rad, -10.0, 10.0)
        m = round(self.duration_s / sample_time_s)
        if m < 1:
            raise ParameterError("duration_s", "must hold at least one sample")
        cols = []
        for name in K.IN_NAMES[: K.N_DRIVER_IN]:
            arr = finite_array(name, getattr(self, name))
            if arr.ndim == 0:
                arr = np.full(m, float(arr))
            if arr.shape != (m,):
                raise ParameterError(
                    name, f"must be a constant or have {m} samples, got shape {arr.shape}"
                )
            cols.append(arr)
        draws = np.zeros((m, len(K.FAULT_INPUTS)))
        if faults is not None and faults.is_random:
            draws = faults.sequences(m, episode_seed)
        out = np.column_stack([*cols, draws])
        if np.any(out[:, K.I_SPEED] < 0):
            raise ParameterError("speed_mps", "must be >= 0")
        mu = out[:, K.I_MU]
        if np.any(mu <= 0) or np.any(mu > MU_MAX):
            raise ParameterError("mu", f"must be in (0, {MU_MAX}]")
        return out


def model_arrays(
    table: SteeringModelTable,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Kernel arrays of a table: grid, ``a`` and ``b`` rows, ``[F_sen, θ_limit, k_0]``."""
    grid, a_full, b_full = table.grid()
    scalars = np.array(
        [
            table.f_sen_per_dps,
            np.deg2rad(table.zero_speed.theta_limit_deg),
            table.zero_speed.k0_per_s,
        ]
    )
    return grid, a_full, b_full, scalars


def _frame(
    out: np.ndarray, inp: np.ndarray, t_s: float, diverged_at: int, cfg: SbwConfig
) -> pd.DataFrame:
    """Time-history table of one run, with the ground truth and the applied command."""
    m = out.shape[0]
    df = pd.DataFrame(out, columns=list(K.OUT_NAMES))
    df.insert(0, "time_s", np.arange(m) * t_s)
    df["target_angle_rad"] = inp[:, K.I_TARGET_ANGLE]
    df["angle_deg"] = np.rad2deg(df["theta_rad"])
    df["true_stiffness_ratio"] = windowed_stiffness_ratio(
        df["time_s"].to_numpy(),
        df["rack_load_nm"].to_numpy(),
        df["rack_steer_rad"].to_numpy(),
        df["rack_omega_rad_s"].to_numpy(),
        df["kbar_nm_per_rad"].to_numpy(),
    )  # fmt: skip  (window and excitation: the truth module's defaults)
    reduced = int((df["update_reduced"] > 0.5).sum())
    if reduced:
        LOG.warning(
            "%s: no passive γ for the updated model at %d samples; rendered coefficients "
            "were scaled down there (column update_reduced)",
            cfg.controller,
            reduced,
        )
    df["diverged"] = False
    if diverged_at >= 0:
        df.loc[diverged_at:, "diverged"] = True
    df.attrs["controller"] = cfg.controller
    df.attrs["diverged_at_s"] = None if diverged_at < 0 else float(diverged_at * t_s)
    return df


def simulate_batch(configs: list[SbwConfig], inputs: list[SbwInputs]) -> list[pd.DataFrame]:
    """Run many scenarios in one call of the compiled kernel.

    Parameters
    ----------
    configs, inputs
        One configuration and one input set per scenario; every scenario must
        have the same number of samples, sample time and steering table.

    Returns
    -------
    list of pandas.DataFrame
        One time history per scenario (see :func:`simulate`).
    """
    if not configs or len(configs) != len(inputs):
        raise ParameterError("configs", "must be non-empty and match inputs one to one")
    t_s = configs[0].sensor.sample_time_s
    if any(abs(c.sensor.sample_time_s - t_s) > 1e-15 for c in configs):
        raise ParameterError(
            "sensor.sample_time_s", "must be the same for every scenario of a batch"
        )
    table = configs[0].steering_table()
    if any(c.table is not configs[0].table for c in configs):
        raise ParameterError("table", "must be the same for every scenario of a batch")
    arrays = [i.array(t_s, c.faults) for c, i in zip(configs, inputs, strict=True)]
    m = arrays[0].shape[0]
    if any(a.shape[0] != m for a in arrays):
        raise ParameterError("duration_s", "must be the same for every scenario of a batch")
    grid, a_full, b_full, scalars = model_arrays(table)
    cfg = np.vstack([c.config_row(table) for c in configs])
    tables = [c.update_tables() for c in configs]
    gammas = tables[0][0]
    ef = np.vstack([t[1] for t in tables])
    effd = np.vstack([t[2] for t in tables])
    inp = np.ascontiguousarray(np.stack(arrays))
    theta0 = np.array([i.theta_init_rad for i in inputs])
    state = np.zeros((len(configs), K.N_KSTATE))
    K.init_state(cfg, theta0, inp[:, 0, K.I_SPEED].copy(), gammas, ef, effd, state)
    out = np.zeros((len(configs), m, K.N_OUT))
    per_row = [K.kernel_for(c.feel_controller()) for c in configs]
    kernels = {id(k): k for k in per_row}
    if len(kernels) == 1:
        # one scenario of a plug-in: the serial kernel (a plug-in's kernels compile on first
        # use, and one scenario gains nothing from threads)
        run = (
            per_row[0].run_serial
            if len(configs) == 1 and per_row[0] is not K.BUILT_IN_KERNEL
            else per_row[0].run
        )
        diverged = run(cfg, inp, state, grid, a_full, b_full, scalars, gammas, ef, effd, out)
    else:  # several kernels: one call each over its own rows (rows are independent)
        diverged = np.full(len(configs), -1.0)
        for key, kernel in kernels.items():
            rows = np.array([i for i, k in enumerate(per_row) if id(k) == key])
            sub_state = np.ascontiguousarray(state[rows])
            sub_out = np.zeros((rows.size, m, K.N_OUT))
            d = kernel.run(
                np.ascontiguousarray(cfg[rows]), np.ascontiguousarray(inp[rows]), sub_state,
                grid, a_full, b_full, scalars, gammas, np.ascontiguousarray(ef[rows]),
                np.ascontiguousarray(effd[rows]), sub_out,
            )  # fmt: skip
            diverged[rows] = d
            out[rows] = sub_out
    return [
        _frame(out[i], arrays[i], t_s, int(diverged[i]), configs[i]) for i in range(len(configs))
    ]


def simulate(config: SbwConfig, inputs: SbwInputs) -> pd.DataFrame:
    """Simulate one SBW vehicle at 1 kHz with the compiled kernel.

    Parameters
    ----------
    config
        Vehicle, controller and their parameters.
    inputs
        Driver input, speed, friction along the path and disturbances.

    Returns
    -------
    pandas.DataFrame
        One row per 1 ms sample: time, hand-wheel angle/rate (true and
        sensed), driver, motor, feedforward and virtual-spring torques, rack
        steer (true and sensed), rack motor torque, rack load, tyre force,
        aligning moment, slip angle, lateral acceleration, yaw rate, speed, μ,
        ``K̄_r``, estimates, ρ's, γ, passivity margins, the ground-truth
        stiffness ratio and a ``diverged`` flag.  ``attrs["diverged_at_s"]``
        holds the time of divergence or ``None``.
    """
    return simulate_batch([config], [inputs])[0]


def run_reference(config: SbwConfig, inputs: SbwInputs) -> pd.DataFrame:
    """The same run through a Python loop: filterpy estimator, reference update.

    Uses the same per-sample functions as the kernel for the plants, sensors,
    feel and rack commands and the vehicle; the estimator is
    :class:`sbw_eval.stack.estimator.RoadEstimator` (filterpy) and the update
    is :func:`sbw_eval.stack.update.reference_update` (``select_gamma``).
    Slow by design: it is the reference the kernel is tested against.

    Raises
    ------
    ParameterError
        ``config.faults`` is not nominal: the reference loop runs the nominal
        sensors and motors only (the faults are tested on the kernel alone).
    """
    if not config.faults.is_nominal:
        raise ParameterError("faults", "the reference loop runs the nominal sensors only")
    table = config.steering_table()
    t_s = config.sensor.sample_time_s
    inp = inputs.array(t_s)
    m = inp.shape[0]
    c = config.config_row(table)
    grid, a_full, b_full, scalars = model_arrays(table)
    f_sen, limit, k0 = scalars
    est = RoadEstimator(config.estimator, config.lateral_load())
    base = ArtificialSteeringModel(table).linearize(LOW_SPEED_KPH)
    lm = config.lateral_load()

    def update(
        rho_raw: tuple[float, float, float],
    ) -> tuple[np.ndarray, float, float, float, float]:
        rho_t, g, m33a, m35, red = reference_update(
            rho_raw, base, config.plant, config.sensor, config.bounds, config.update.gamma_rule
        )
        return np.array(rho_t), g, m33a, m35, float(red)

    rho, gamma, m33a, m35, reduced = update((1.0, 1.0, 1.0))
    ctrl = config.feel_controller()
    kernel = K.kernel_for(ctrl)
    # the kernel's own state row: initial values, the controller's state and the workspace
    # of the shared steps (the delay buffers stay unused: no faults here)
    gammas, ef, effd = config.update_tables()
    st2 = np.zeros((1, K.N_KSTATE))
    K.init_state(
        c[None, :], np.array([inputs.theta_init_rad]), inp[:1, K.I_SPEED].copy(), gammas,
        ef[None, :], effd[None, :], st2,
    )  # fmt: skip
    st = st2[0]
    a, b = st[K.K_WS_A : K.K_WS_A + N_STIFF], st[K.K_WS_B : K.K_WS_B + N_DAMP]
    sig, xc = st[K.K_WS_SIG : K.K_WS_SIG + K.N_SIG], st[K.K_CTRL_X : K.K_CTRL_X + K.MAX_STATE]
    p_ctrl, gains = c[K.C_CTRL_P : K.C_CTRL_P + K.MAX_PARAMS], c[K.C_SMC : K.C_SMC + 10]
    veh_p = c[K.C_VEH : K.C_VEH + K.N_VEH]
    act_p = c[K.C_ACT_P : K.C_ACT_P + N_ACT_PARAMS]
    act_x = st[K.K_ACT : K.K_ACT + N_ACT_STATE]
    theta, omega = st[K.K_THETA], 0.0
    rack, rack_omega = st[K.K_RACK], 0.0
    sen_prev, rk_sen_prev = st[K.K_SEN_PREV], st[K.K_RK_SEN_PREV]
    w_iir = rk_iir = rk_accel = ref_rate_prev = ref_accel = 0.0
    hw_age = rk_age = 0
    k_hat = st[K.K_KHAT]
    t_mr_prev = t_hap_prev = theta0 = 0.0
    veh = np.zeros(5)
    vout = np.zeros(8)
    out = np.zeros((m, K.N_OUT))
    diverged_at = -1
    u = config.update
    update_every = int(c[K.C_UPD_EVERY])
    delta, rk_delta = c[K.C_HW_DELTA], c[K.C_RK_DELTA]
    raw = np.ones(3)
    rho_arr = np.array(rho, dtype=float)
    ts_res, ts_period = c[K.C_TS_RES], max(1, int(c[K.C_TS_PERIOD]))
    ts_held = tsw_prev = 0.0
    for k in range(m):
        row = inp[k]
        speed = float(row[K.I_SPEED])
        v_kph = 3.6 * speed
        mu = float(row[K.I_MU])
        sen, w_iir, hw_age, rk_sen, rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel = (
            K.sense_step(
                theta, rack, k, tuple(row[list(K.FAULT_INPUTS)]), st, 1, 0, 0.0, -1.0, delta,
                1.0 / delta, 1, 0, 0.0, -1.0,
                rk_delta, 1.0 / rk_delta, t_s, 1.0 / t_s, gamma, c[K.C_RK_GAMMA], sen_prev,
                w_iir, hw_age, rk_sen_prev, rk_iir, rk_age, rk_accel, ref_rate_prev, ref_accel,
            )
        )  # fmt: skip
        sen_prev, rk_sen_prev = sen, rk_sen
        kbar = float(lateral_stiffness(speed, lm.a1_m2, lm.a2_s2, lm.a3_kgm2))
        e = est.update(t_mr_prev, rk_sen, rk_iir, rk_accel, speed)
        excited = e.excitation_rad >= config.estimator.excitation_threshold_rad
        if (
            ctrl.uses_update and not u.hold and excited and v_kph >= u.min_speed_kph
            and k % update_every == 0
        ):  # fmt: skip  (held without excitation, and for a loop judged unstable)
            limited_ratios(
                e.damping_nms_per_rad,
                e.friction_nm,
                e.stiffness_ratio,
                u.nominal_damping_nms_per_rad,
                u.nominal_friction_nm,
                u.rho_floor,
                raw,
            )  # fmt: skip  (6.3)
            rho, gamma, m33a, m35, reduced = update((raw[0], raw[1], raw[2]))
            rho_arr[:] = rho
        K.model_at_speed(v_kph, speed, grid, a_full, b_full, c, st, a, b)  # every sample here
        K.signal_constants(sig, f_sen, t_s, st[K.K_A_SUM], st[K.K_B_SUM])
        if ctrl.uses_torque_sensor:
            ts_held = K.torque_sensor_step(k, ts_period, ts_res, 1.0 / ts_res, tsw_prev, ts_held)
        theta0 += t_s * equilibrium_rate(sen, theta0, limit, k0)
        theta0_felt = theta0 * equilibrium_scale(v_kph) if theta0 != 0.0 else 0.0
        t_cmd, t_f, t_add, t_mr, k_hat = kernel.command(
            int(c[K.C_MODE]), ctrl.adapts_rack_stiffness, c[K.C_RK_LIMIT], t_s, sig, a, b,
            rho_arr, p_ctrl, xc, gains, sen, w_iir, theta0_felt, rk_sen, rk_iir, rk_accel,
            t_mr_prev, ref_accel, k_hat, speed, ts_held,
        )  # fmt: skip
        t_hap, t_mr_out, t_hap_prev = K.actuate_step(
            int(c[K.C_ACT_KIND]), act_p, act_x, c[K.C_TM_LIMIT], c[K.C_TM_RATE] * t_s,
            c[K.C_RK_LOST], k, t_cmd, t_hap_prev, t_mr, theta, omega, t_s,
        )  # fmt: skip
        before = (theta, omega, rack, rack_omega)
        theta, omega, rack, rack_omega, t_sw = K.advance_step(
            c,
            t_s,
            veh_p,
            veh,
            vout,
            row[K.I_DRIVER_TORQUE],
            row[K.I_TARGET_ANGLE],
            row[K.I_RACK_DISTURBANCE],
            theta,
            omega,
            rack,
            rack_omega,
            t_hap,
            t_mr_out,
            speed,
            mu,
        )
        values: dict[int, Any] = {
            K.O_THETA: before[0], K.O_OMEGA: before[1], K.O_SEN: sen, K.O_IIR: w_iir,
            K.O_TMOT: t_hap, K.O_TF: t_f, K.O_TADD: t_add, K.O_RK: before[2],
            K.O_RK_OMEGA: before[3], K.O_RK_SEN: rk_sen, K.O_RK_TM: t_mr_out,
            K.O_RK_LOAD: vout[K.O_RACK_LOAD], K.O_RK_DIST: row[K.I_RACK_DISTURBANCE],
            K.O_KHAT: k_hat, K.O_FYF: vout[K.O_FY_FRONT], K.O_MZF: vout[K.O_MZ_FRONT],
            K.O_ALPHA: vout[K.VO_ALPHA], K.O_AY_: vout[K.O_AY], K.O_YAW: veh[K.S_R],
            K.O_SPEED: speed, K.O_MU: mu, K.O_KBAR: kbar, K.O_EST_B: e.damping_nms_per_rad,
            K.O_EST_F: e.friction_nm, K.O_EST_K: e.stiffness_ratio, K.O_RHO_D: rho_arr[0],
            K.O_RHO_F: rho_arr[1], K.O_RHO_K: rho_arr[2], K.O_GAMMA: gamma, K.O_M33A: m33a,
            K.O_M35: m35, K.O_REDUCED: reduced, K.O_THETA0: theta0, K.O_TSW: t_sw,
            K.O_EXC: e.excitation_rad,
        }  # fmt: skip
        for j, v in values.items():
            out[k, j] = v
        t_mr_prev = t_mr
        tsw_prev = t_sw
        if not (np.isfinite(theta) and np.isfinite(rack)) or abs(theta) > config.diverge_rad:
            diverged_at = k
            out[k + 1 :] = out[k]
            break
    return _frame(out, inp, t_s, diverged_at, config)
