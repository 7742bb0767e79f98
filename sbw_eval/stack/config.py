"""The configuration of one SBW vehicle and its feel controller, as a kernel row.

:class:`SbwConfig` holds everything that defines a vehicle and its controller
(plants, sensors, rack control, estimator, update, truth vehicle, faults,
actuator); :meth:`SbwConfig.config_row` writes it as the configuration row of
the compiled kernel, column by column of :data:`sbw_eval.stack.layout.CFG`.
It lives below the kernel and the simulation API (:mod:`sbw_eval.stack.simulate`
re-exports it), so the controllers, the kernel and the simulation import
each other in one direction only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.stack import controllers
from sbw_eval.stack import layout as L
from sbw_eval.stack.actuators import ACTUATORS, GearedMotorParams, MrDamperParams
from sbw_eval.stack.controllers.builtin import MODE
from sbw_eval.stack.estimator import EstimatorParams
from sbw_eval.stack.faults import Faults, sample_index
from sbw_eval.stack.feel import BaselineParams, VirtualSpringParams
from sbw_eval.stack.lateral_load import N_DYNAMICS, LateralLoadModel
from sbw_eval.stack.passivity import GAMMA_RULES, MotionBounds
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.rack import RackParams, SmcParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import (
    LOW_SPEED_KPH,
    ArtificialSteeringModel,
    RenderingCoefficients,
    SteeringModelTable,
    load_table,
)
from sbw_eval.stack.update import UpdateParams, gamma_tables, update_step
from sbw_eval.stack.vehicle import VehicleParams
from sbw_eval.validation import in_range, non_negative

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
    -0.0534, -0.1439, -0.1734, -0.1217, -0.0851, -0.0603, -0.0506, -0.0746, -0.1106, -0.1427,
    -0.1724,
)  # fmt: skip
"""Nominal tyre damping of the default car at :data:`TYRE_DAMPING_SPEEDS_KPH`
[N·m·s/rad] (:func:`sbw_eval.studies.calibration.calibrate_tyre_damping`)."""
DRY_CALIBRATED = LateralLoadModel(
    a1_m2=7.84,
    a2_s2=0.00800157,
    a3_kgm2=0.502772,
    tyre_damping_speeds_mps=tuple(v / 3.6 for v in TYRE_DAMPING_SPEEDS_KPH),
    tyre_damping_nms_per_rad=TYRE_DAMPING_NMS_PER_RAD,
    dynamics=VehicleParams(),
)
"""``K̄_r(v)`` of the default vehicle refitted to dry 0.3 g weaves (15–130 km/h,
0.1–0.3 Hz, tyre in its near-linear range, relative error) by
:func:`sbw_eval.studies.calibration.calibrate` (as Fig. 4.2 of the text), with the
vehicle's load dynamics (single track with tyre relaxation, ``dynamics``) so that
dry asphalt reads ≈ 1 at every weave frequency the tyre stays linear at; with the
residual tyre damping ``b̄_t(v)`` of
:func:`sbw_eval.studies.calibration.calibrate_tyre_damping` (15–130 km/h,
0.1–1.2 Hz pooled).  ``python -m sbw_eval.studies.calibration`` prints these."""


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
        One of :data:`sbw_eval.stack.controllers.builtin.BUILT_INS` or the import path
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

    def config_row(
        self, table: SteeringModelTable, controller: controllers.FeelController | None = None
    ) -> np.ndarray:
        """Return this configuration as a row of :func:`sbw_eval.stack.kernel.run_sbw`.

        ``controller`` is :meth:`feel_controller`, passed by a caller that has
        resolved it already (resolved here otherwise).
        """
        c = np.zeros(L.N_CFG)
        ctrl = self.feel_controller() if controller is None else controller
        c[L.C_MODE] = MODE.get(ctrl.name, -1)
        c[L.C_CTRL_UPDATE] = float(ctrl.uses_update)
        c[L.C_RK_ADAPT] = float(ctrl.adapts_rack_stiffness)
        p_ctrl = ctrl.parameter_vector(self)
        c[L.C_CTRL_P : L.C_CTRL_P + p_ctrl.size] = p_ctrl
        x_ctrl = ctrl.state_vector()
        c[L.C_CTRL_X0 : L.C_CTRL_X0 + x_ctrl.size] = x_ctrl
        c[L.C_TS_RES] = self.torque_sensor.resolution_nm
        c[L.C_TS_PERIOD] = self.torque_sensor.period_samples
        c[L.C_TS_USED] = float(ctrl.uses_torque_sensor)
        c[L.C_ACT_KIND] = ACTUATORS.index(self.actuator)
        p_act = np.zeros(0)
        if self.actuator == "geared":
            p_act = self.geared.as_array()
        elif self.actuator == "mr-damper":
            p_act = self.mr_damper.as_array()
        c[L.C_ACT_P : L.C_ACT_P + p_act.size] = p_act
        p, s, r = self.plant, self.sensor, self.rack
        c[L.C_HW_J], c[L.C_HW_B], c[L.C_HW_F] = p.as_array()
        c[L.C_HW_SUB] = p.substeps
        c[L.C_HW_DELTA] = self.update_sensor().resolution_rad
        c[L.C_T] = s.sample_time_s
        c[L.C_ARM_K] = self.arm_stiffness_nm_per_rad
        c[L.C_ARM_B] = self.arm_damping_nms_per_rad
        c[L.C_RK_M], c[L.C_RK_B], c[L.C_RK_F] = r.as_array()
        c[L.C_RK_SUB] = r.substeps
        rk_res = self.faults.rack_sensor.resolution_rad
        c[L.C_RK_DELTA] = r.resolution_rad if rk_res is None else rk_res
        c[L.C_RK_GAMMA] = r.iir_gamma
        c[L.C_RK_LIMIT] = r.torque_limit_nm
        lm = self.lateral_load()
        c[L.C_A1], c[L.C_A2], c[L.C_A3] = lm.a1_m2, lm.a2_s2, lm.a3_kgm2
        bt_speeds, bt_values = lm.tyre_damping_table()
        c[L.C_BT_N] = bt_speeds.size
        c[L.C_BT_V : L.C_BT_V + bt_speeds.size] = bt_speeds
        c[L.C_BT_B : L.C_BT_B + bt_values.size] = bt_values
        c[L.C_LD : L.C_LD + N_DYNAMICS] = lm.dynamics_array()
        e = self.estimator
        c[L.C_EST_INERTIA] = e.initial_inertia_kgm2
        c[L.C_EST_USE_INERTIA] = float(e.estimate_inertia)
        c[L.C_EST_DEADBAND] = e.sign_deadband_rad_s
        c[L.C_EST_STICK_BAND] = e.stick_band_rad_s
        c[L.C_EST_STICK_QUANTA] = e.stick_band_quanta
        c[L.C_EST_ALIGN] = float(e.align_lag)
        c[L.C_EST_SHARE_B], c[L.C_EST_SHARE_F] = e.rack_shares()
        c[L.C_EST_MIN_SPEED] = e.min_speed_mps
        c[L.C_EST_R] = e.measurement_variance_nm2
        c[L.C_Q : L.C_Q + 4] = e.process_variances()
        c[L.C_X0 : L.C_X0 + 4] = e.initial_state()
        c[L.C_P0 : L.C_P0 + 4] = np.diag(e.initial_covariance())
        u = self.update
        c[L.C_UPD_FLOOR] = u.rho_floor
        c[L.C_UPD_B] = u.nominal_damping_nms_per_rad
        c[L.C_UPD_F] = u.nominal_friction_nm
        c[L.C_UPD_MIN_KPH] = u.min_speed_kph
        c[L.C_UPD_EVERY] = max(1, round(u.period_s / s.sample_time_s))
        c[L.C_UPD_GAMMA_RULE] = GAMMA_RULES.index(u.gamma_rule)
        c[L.C_EST_PF_POLE] = e.prefilter_pole()
        c[L.C_EST_LOWER : L.C_EST_LOWER + 4] = e.lower_bounds()
        c[L.C_EXC_MIN] = e.excitation_threshold_rad
        c[L.C_EXC_POLE] = e.excitation_pole()
        c[L.C_BAND_GAIN] = e.band_gain()
        c[L.C_BAND_HOLD] = e.band_hold_samples()
        c[L.C_UPD_HOLD] = float(u.hold)
        c[L.C_UPD_TANK_FRACTION] = u.tank_fraction
        base = ArtificialSteeringModel(table).linearize(LOW_SPEED_KPH)
        c[L.C_BASE_BM : L.C_BASE_BM + 4] = (base.b_m, base.f_m, base.k_f, base.k_m)
        c[L.C_DIVERGE] = self.diverge_rad
        c[L.C_SMC : L.C_SMC + 10] = self.smc.as_array()
        c[L.C_VEH : L.C_HW_PERIOD] = self.vehicle.as_array()
        self._fault_columns(c, base, ctrl.uses_update)
        return c

    def _fault_columns(self, c: np.ndarray, base: RenderingCoefficients, uses_update: bool) -> None:
        """Write the fault columns ``C_HW_PERIOD`` … ``C_FIX_REDUCED`` of a config row."""
        t_s = self.sensor.sample_time_s
        hw, rk, act = self.faults.hand_wheel_sensor, self.faults.rack_sensor, self.faults.actuators
        for fault, first in ((hw, L.C_HW_PERIOD), (rk, L.C_RK_PERIOD)):
            c[first] = fault.period_samples
            c[first + 1] = fault.bias_rad
            c[first + 2] = fault.delay_samples
            c[first + 3] = sample_index(fault.stuck_at_s, t_s)
        c[L.C_TM_LIMIT] = -1.0 if act.torque_limit_nm is None else act.torque_limit_nm
        c[L.C_TM_RATE] = -1.0 if act.rate_limit_nm_per_s is None else act.rate_limit_nm_per_s
        c[L.C_RK_LOST] = sample_index(act.rack_motor_lost_at_s, t_s)
        # a sensor switch: the nominal resolution and period before it
        for fault, first, nominal in (
            (hw, L.C_HW_FROM, self.sensor.resolution_rad),
            (rk, L.C_RK_FROM, self.rack.resolution_rad),
        ):
            c[first] = sample_index(fault.from_s, t_s) if fault.switches else -1.0
            c[first + 1] = nominal
        c[L.C_FIX_GAMMA] = -1.0
        if not uses_update and self.update_sensor() is not self.sensor:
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
            c[L.C_FIX_RHO_D : L.C_FIX_RHO_K + 1] = design[0:3]
            c[L.C_FIX_GAMMA] = design[3]
            c[L.C_FIX_REDUCED] = design[6]
