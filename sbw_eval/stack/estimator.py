r"""Road-condition estimator of the rack system, (4.9)–(4.14).

The rack, in rack-steer coordinates (``θ_r = G_r x_r`` [rad], torque [N·m],
SPEC §2), obeys (4.8) with the lateral load ``Δ_k K̄_r(v) θ_r`` of
:mod:`sbw_eval.stack.lateral_load`.  Written as a linear regression (4.9),
(4.12)

.. math:: Y[h] = H[h]\,X,\qquad
          H[h] = [\hat{\ddot\theta}_r,\ \hat{\dot\theta}_r,\
                  \operatorname{sgn}(\hat{\dot\theta}_r),\ \bar K_r(v)\,\theta_{r,sen}],\qquad
          X = [M_r,\ b_r,\ F_r,\ \Delta_k]^T

with a random-walk process model (4.13), a Kalman filter (4.14) tracks
``X``; the stiffness ratio ``Δ_k = K_r / K̄_r`` (4.10) is the road reading
(1 on the nominal dry road, below 1 on a slippery one).

Decisions (SPEC §3.5 is binding where the seed is garbled):

* **Y** is the rack torque in rack-steer coordinates [N·m], i.e. ``G_r T_m,r``
  of (4.12) already multiplied out.  A caller holding the rack motor's torque
  multiplies it by ``G_r`` (motor → rack steer) before passing it.
* **Table 1 units.**  Table 1 calls ``R_m, R_b, R_f, R_k`` "the square root
  of covariance": they are the **standard deviations** of the per-sample random
  walk (in kg·m², N·m/(rad/s), N·m and [-]), and ``R_1 = diag(R_m², R_b², R_f²,
  R_k²)`` is the process-noise covariance.  ``R_2 = 1`` is used as the
  measurement-noise **variance** [N²·m²] (its unit in Table 1 is N·m², and it
  enters (4.14) directly).  The values are applied **unscaled** in rack-steer
  N·m (SPEC prototype), per sample of ``T = 1 ms``
  (:data:`TABLE1_SAMPLE_TIME_S`); at another sample time the walk variances
  are scaled by ``T / 1 ms`` so that the drift per second is unchanged.
* **Inertia.**  The state always has four entries ``[M_r, b_r, F_r, Δ_k]``.
  The acceleration column is too noisy to identify ``M_r`` (text after 4.12),
  so by default (``estimate_inertia=False``) the first column of ``H`` is zero,
  ``M̂_r`` stays at ``initial_inertia_kgm2`` and the known inertia term
  ``M_r θ̈_r`` is subtracted from ``Y`` instead (removes the ``−M_r ω²/K̄_r``
  bias of ``Δ̂_k``, SPEC trap; set ``initial_inertia_kgm2 = 0`` to drop
  inertia entirely as the dissertation did).  Pass the smoothest acceleration
  available (the rack controller's reference acceleration in closed loop).
  ``estimate_inertia=True`` restores the full regression.
* **Velocity.**  The damping and sign columns use the **IIR-filtered** rack
  velocity (5.3): the bare finite difference (4.12) is quantized to
  ``Δ_r/T`` (0.1 deg per ms = 1.75 rad/s), below which ``sgn(FD) = FD/quantum``
  and ``b_r`` and ``F_r`` cannot be separated (SPEC trap).  The sign has a
  small dead band (``sign_deadband_rad_s``) so that the exponentially decaying
  filter output of a rack at rest does not read as sliding.
* **Order of (4.14).**  The gain uses ``P[h-1]`` and ``R_1`` is added after the
  measurement update, i.e. one filterpy ``update()`` followed by one
  ``predict()`` with ``F = I``, ``Q = R_1``.  The covariance update is filterpy's
  Joseph form ``P = (I − K H) P (I − K H)^T + K R_2 K^T`` (algebraically equal to
  (4.14), better conditioned); :func:`kalman_step` does the same arithmetic.
* **Speed gate.**  The road is estimated at ``v >= 10 km/h`` only (chapter 4):
  below ``min_speed_mps`` the measurement update is skipped and only the random
  walk runs (the estimate holds).
* **Measurement pre-filter.**  ``Y`` and every column of ``H`` pass through the
  same low-pass filter (two cascaded first-order sections at
  ``prefilter_hz``, :func:`prefilter_into`) before the Kalman update.  A
  regression ``Y = H X`` with constant ``X`` holds for the filtered signals
  exactly (the filter is linear and time invariant), while the rack's
  50–500 Hz motion under the quantized sliding-mode control — which the
  lagged, quantized regressors cannot explain and which otherwise biases
  ``Δ̂_k`` low as an errors-in-variables problem (SPEC 3.9) — is removed from
  both sides.  The weave and road content (< 2 Hz) passes.  ``prefilter_hz =
  0`` restores the unfiltered regression.
* **b̂ and F̂ are nearly constant and physical.**  Table 1's walks ``R_b``,
  ``R_f`` are so small that ``b_r`` and ``F_r`` are constants to the filter:
  their initial variance alone decides how far data can move them.  With
  wide priors (1e-2, 0.25) they leave nominal within seconds and absorb the
  tyre's own velocity-like load — its relaxation lag, +1.1 N·m·s/rad at
  35 km/h and −1.4 at 80 km/h on the default car — so ``b̂`` went negative
  and ``ρ_d`` sat at its floor on dry asphalt (SPEC 3.9); ``F̂`` took up the
  tyre's saturation.  The default ``P[0]`` holds them at the rack's
  calibrated hardware values (1e-6: a standard deviation of 0.001 N·m·s/rad
  and 0.001 N·m), so the road is carried by ``Δ_k`` alone, as Table 1's
  walks intend, and the rendered damping and friction stay nominal.  The
  tyre's velocity-like load is then no state's to absorb: its nominal part
  ``b̄_t(v) θ̇̂_r`` is subtracted from ``Y`` as a known term
  (:class:`~sbw_eval.stack.lateral_load.LateralLoadModel`), and what the
  road changes of it is the tyre states' (next item; without them it
  stayed in the residual, over whole cycles orthogonal to ``K̄_r θ`` but not to
  the lagged ``θ_d``).  Every update is followed by a
  projection of ``M̂_r``, ``b̂_r``, ``F̂_r``, ``Δ̂_k`` onto their physical
  ranges (``≥ 0``, ``≥ min_damping_nms_per_rad``, ``≥ min_friction_nm``,
  ``≥ min_stiffness_ratio``, 0 by default: a sliding tyre offers no
  stiffness, it does not pull the rack on): the
  estimate-projection form of a constrained Kalman filter (Simon 2010,
  *IET Control Theory Appl.* 4(8)); the covariance is left as the
  unconstrained filter has it.
* **The tyre's part of the damping and sign columns (4.12t).**  The tyre's
  load has a part in phase with ``θ̇_r`` and a part in phase with
  ``sgn θ̇_r`` beyond the known ``b̄_t(v) θ̇̂_r``: the relaxation's lag and
  the saturation of a tyre near its grip (the truth's free fit puts
  ``b_t`` −3.4 N·m·s/rad and ``F_t`` +1.05 N·m there on snow at 120 km/h and
  a 0.5 Hz weave, ``F_t`` −1.2 to −4.3 N·m at 20 km/h).  Held out of the
  regression, that load is not orthogonal to the lagged ``θ_d`` and ``Δ̂_k``
  takes it (+14 % in that cell).  Two nuisance states ``b_t``, ``F_t`` share
  the damping and sign columns with ``b_r``, ``F_r``, with prior variances
  ``tyre_load_variance`` and no walk.  Two states on one column are one sum
  to the data, so the filter runs on the sums ``b_r + b_t``, ``F_r + F_t``
  (``P[0]`` the sum of the priors) and splits them by the priors:
  ``b̂_r = b_0 + w (ŝ − b_0)``, ``w = P_r/(P_r + P_t)`` (:func:`rack_part`;
  exact for the linear filter, and Table 1's walk moves ``w`` by 0.02 % (computed) over
  10 min).  With the rack's ``P[0]`` of 1e-6 against the tyre's 1 and 0.25,
  ``b̂_r`` and ``F̂_r`` stay at the rack's values (SPEC 3.9: the rendered
  ``ρ_d``, ``ρ_f`` follow them) and the tyre's parts take what the road
  puts in those columns.  The projection bounds the rack's shares.
* **Stick band.**  A sample whose filtered rack velocity is below
  ``stick_band_rad_s`` is left out: its ``H`` and ``Y`` are zero before the
  pre-filter (:func:`regression`, (4.12s)).  The measurement equation (4.12)
  holds with a known friction ``F̂_r sgn(θ̇̂_r)`` only while the rack slides;
  the truth rack sticks at each turning point of a weave (9 % of the time at
  1 Hz and 80 km/h on dry, 15–18 % at 120 km/h on wet and snow) with a
  friction anywhere in ``[−F_r, F_r]``, and the filtered velocity keeps the
  old sign for about one IIR lag after the reversal.  Both errors fall where
  the stiffness column peaks: at a 1 Hz weave at 80 km/h on dry they read
  ``Δ̂_k`` 9.5 % low (the sign's lag 5.7 %, the stuck rack 3.8 %, least
  squares of the logged signals over the last 10 s), where the load alone
  accounts for +1.2 %.  A zero row keeps the pre-filtered regression exact.
  The band is the larger of ``stick_band_rad_s`` and ``stick_band_quanta``
  quantum steps of the filtered velocity, ``(1 − γ_r) Δ_r / T_r`` of the rack
  sensor in use (:func:`stick_band_of`; 0.052 rad/s for the whole vehicle's
  0.02 deg at 1 ms): after the rack sticks, the filtered velocity decays
  through that range with the old sign, from one step to the 0.01 floor in
  ``T_r ln(step/floor)/ln(1/γ_r)`` = 10 ms (computed).  Splitting the
  estimate's error at a 1 Hz weave at 120 km/h (the estimator's own rows
  logged, each error term's least-squares bias on ``Δ̂_k``): with the 0.01
  floor alone, the rows where the truth rack is stuck but the filter still
  reads motion cost −2.8 % on dry and −2.9 % of 0.58 on snow.
* **Lag alignment (4.12l).**  The damping and sign columns are built on the
  IIR velocity, which lags the rack by the filter's group delay
  ``τ = T_r γ_r / (1 − γ_r)``; ``Y``'s torque and the stiffness column's
  ``θ_d`` pass a first-order lag of the same delay (:func:`align_step`,
  :func:`align_pole`) before the regression, so every column carries one
  delay and the static regression (4.12) holds on the delayed signals
  (``align_lag``; the kernel, :class:`RoadEstimator` with a ``sensor`` and
  both offline engines alike).
* **Load dynamics.**  With a load model that carries the vehicle's dynamics
  (:class:`~sbw_eval.stack.lateral_load.LateralLoadModel` ``dynamics``; the
  default car's calibration does) the stiffness column is ``K̄_r(v) θ_d`` with
  the dynamic rack steer ``θ_d`` of the linear single-track model with tyre
  relaxation driven by ``θ_r,sen``
  (:func:`~sbw_eval.stack.lateral_load.dynamic_steer_step`, started in its
  steady state at the first sample): the tyre's lag of ``σ/v`` and the
  yaw/sideslip response are in the model, so ``Δ̂_k`` reads the road, not the
  weave's frequency.
* **No update without information.**  An online excitation measure gates the
  filter: ``θ_exc,online``, the exponentially weighted RMS of ``θ_r,sen``
  about its exponentially weighted mean over ``excitation_time_constant_s``
  (:func:`excitation_step`).  It is the causal counterpart of the segment's
  ``θ_exc`` of :mod:`sbw_eval.metrics.identifiability` (the RMS of the
  stiffness column left after a constant, damping and sign: for a rack
  weaving about its centre the projections on ``θ̇`` and ``sgn θ̇`` vanish, so
  what is left is the RMS about the mean).  Taken over a window of 0.5 s it
  is local and reads lower than the segment's figure (0.50–0.83 of the RMS
  of a 0.3 Hz weave over a cycle, 0.22–0.56 of a 0.15 Hz one, 0.87–1.03 at
  1 Hz): the gate closes before the segment rule would call a stretch
  unidentifiable, never after (a 0.15 Hz weave keeps it open from a rack
  amplitude of 0.064 rad; the studies' weaves are 0.2–1.4 rad).  The threshold is the
  segment's, ``excitation_threshold_rad`` = 0.01 rad
  (:data:`sbw_eval.stack.truth.DEFAULT_MIN_EXCITATION_RAD`).  At or above the
  speed gate and below the threshold neither the measurement update nor the
  random walk (4.13) runs: the estimate **and its covariance** hold.  Without
  the gate a straight road left ``P`` to grow by ``R_1`` per sample and the
  next poorly excited samples (a hands-on straight: the rack's stiction band,
  the sensor's rounding) moved ``Δ̂_k`` with a gain that nothing in them
  justified.  The kernel's parameter update holds its ρ's and γ on the same
  gate (:mod:`sbw_eval.stack.update`).  Below the speed gate nothing changes
  (the walk alone runs, as before).

Two implementations: :class:`RoadEstimator`, the reference on
``filterpy.kalman.KalmanFilter`` (time-varying ``H`` set each step), and the
compiled :func:`kalman_step` / :func:`kalman_batch`, which reproduce it to
round-off.  :func:`estimate_offline` runs a logged drive.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Literal, TypeVar

import numpy as np
import numpy.typing as npt
import pandas as pd

from sbw_eval.errors import ConfigFileError, ParameterError
from sbw_eval.stack.jit import njit
from sbw_eval.stack.lateral_load import (
    N_DYNAMICS_STATE,
    LateralLoadModel,
    dynamic_steer_series,
    dynamic_steer_step,
    dynamics_steady_state,
    lateral_stiffness,
    tyre_damping_at,
)
from sbw_eval.stack.sensors import SensorParams, fd_velocity, iir_lowpass
from sbw_eval.validation import finite, in_range, non_negative, positive

TABLE1_SAMPLE_TIME_S = 1e-3
"""Sample time the Table 1 random-walk deviations refer to [s]."""

N_STATE = 4
"""Length of the state ``X = [M_r, b_r, F_r, Δ_k]``."""

I_INERTIA, I_DAMPING, I_FRICTION, I_RATIO = 0, 1, 2, 3
"""Indices of ``M_r``, ``b_r``, ``F_r`` and ``Δ_k`` in the state."""

INPUT_COLUMNS = ("time_s", "rack_torque_nm", "rack_angle_rad", "speed_mps")
"""Columns :func:`estimate_offline` needs, in [s], [N·m], [rad] (rack steer), [m/s]."""

FloatArray = npt.NDArray[np.float64]
SumT = TypeVar("SumT", float, FloatArray)
"""A float or an array of floats (:func:`rack_part`)."""

EXCITATION_THRESHOLD_RAD = 0.01
"""Default least online excitation of the gate [rad]: the identifiability threshold
(:data:`sbw_eval.stack.truth.DEFAULT_MIN_EXCITATION_RAD`, which imports this module)."""
TYRE_LOAD_VARIANCE = (1.0, 0.25)
"""Default prior variances of the tyre's load in phase with ``θ̇_r`` and with ``sgn θ̇_r``
(4.12t) [(N·m·s/rad)², N·m²]: standard deviations of 1 N·m·s/rad and 0.5 N·m, the
order of what the truth's free fit puts there (``b_t`` −4.2 … +0.2 N·m·s/rad, ``F_t``
−4.3 … +1.1 N·m in the 29 proposed cells of the weave grid that the stick band alone
missed).  Measured over the 240-run grid, cells within target:
192 without the nuisance states, 212 with (1, 0.25), 211 with (4, 1)."""
STICK_BAND_RAD_S = 0.01
"""Default floor of the stick band (4.12s) [rad/s]: a rack slower than this is at rest (the
truth's fit leaves such samples out too, :mod:`sbw_eval.stack.truth`)."""
STICK_BAND_QUANTA = 1.0
"""Default stick band in quantum steps of the filtered rack velocity (4.12s) [-].

One step of the sensed rack angle by its resolution ``Δ_r`` moves the IIR velocity by
``(1 − γ_r) Δ_r / T_r`` (``T_r`` the sensor's update period): 0.052 rad/s for the
whole-vehicle sensor (0.02 deg, 1 ms, ``γ_r`` = 0.85).  Below one step the velocity is the
tail of the last step's decay, which a rack that has just stuck shows for
``T_r ln(step/floor)/ln(1/γ_r)`` = 10 ms (computed, from one step to the 0.01 rad/s floor; the
sensed angle stops changing, the filter output decays geometrically): such a sample cannot
tell a slow slide from a stuck rack, whose friction is anywhere in ``[−F_r, F_r]``.  Measured
over the 240-run weave grid (docs/guide/whole-vehicle.md, truth on the moving samples, before
its pre-filter and the lag alignment), cells within target: 218 with the 0.01 rad/s floor
alone; 229, 230, 230, 230 at fixed bands of 0.03, 0.05, 0.08, 0.1 rad/s (estimator and truth
alike); at 0.08 and 0.1 rad/s snow at 20 km/h and 0.15 Hz reads +3.4 and +4.2 % (too little
of the slow weave is left)."""
BAND_LIMIT_HZ = 2.0
"""Default ``f_max`` of the band gate (U.7) [Hz]: above the 0.1-1.2 Hz weaves the load model
is used on (a 1.2 Hz weave reads at most 1.3 Hz on the measure), below the 3-5 Hz that a
hands-off snap-back reads."""


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    """Kalman filter design of the road estimator (Table 1 defaults).

    Attributes
    ----------
    inertia_walk_std_kgm2
        ``R_m``: per-sample random-walk standard deviation of ``M_r`` [kg·m²].
    damping_walk_std_nms_per_rad
        ``R_b``: same for ``b_r`` [N·m·s/rad].
    friction_walk_std_nm
        ``R_f``: same for ``F_r`` [N·m].
    stiffness_ratio_walk_std
        ``R_k``: same for ``Δ_k`` [-].
    measurement_variance_nm2
        ``R_2``: variance of the regression error ``Δ_e`` [N²·m²], > 0.
    initial_inertia_kgm2
        Initial ``M̂_r`` [kg·m²]; with ``estimate_inertia=False`` the held
        nominal inertia whose term is subtracted from ``Y``.
    initial_damping_nms_per_rad
        Initial ``b̂_r`` [N·m·s/rad].
    initial_friction_nm
        Initial ``F̂_r`` [N·m].
    initial_stiffness_ratio
        Initial ``Δ̂_k`` [-]; 1 = nominal dry road.
    initial_variance
        Diagonal of ``P[0]`` in the units of the state squared, each > 0.
    estimate_inertia
        Whether the acceleration column enters ``H`` (``M_r`` estimated).
    sign_deadband_rad_s
        ``|θ̇̂_r|`` at or below which the sign column is 0 [rad/s], >= 0.
    stick_band_rad_s
        Floor of the stick band: ``|θ̇̂_r|`` below which a sample is left out
        of the regression (its ``H`` and ``Y`` are 0 before the pre-filter)
        [rad/s], >= 0.  There the rack may be stuck, with a friction torque
        anywhere in ``[−F_r, F_r]`` that the sample cannot tell from the
        load, and the filtered velocity's sign lags the rack's (4.12s).
        Default :data:`STICK_BAND_RAD_S`.
    stick_band_quanta
        The stick band in quantum steps of the filtered rack velocity,
        ``(1 − γ_r) Δ_r / T_r`` of the rack sensor in use [-], >= 0; the band
        is the larger of this and the floor (:meth:`stick_band`); 0 leaves
        the floor alone.  Default :data:`STICK_BAND_QUANTA`.
    align_lag
        Whether ``Y``'s rack torque and the stiffness column's angle are
        delayed by the rack velocity's IIR lag before the regression
        (:func:`align_step`, (4.12l)), so that every column carries the same
        delay.  Default on.
    min_speed_mps
        Speed below which the measurement update is skipped [m/s]; 10 km/h.
    sample_time_s
        Sample time ``T`` of the filter [s], in (0, 1]; scales the walk
        variances relative to :data:`TABLE1_SAMPLE_TIME_S`.
    prefilter_hz
        Corner frequency of the measurement pre-filter applied alike to ``Y``
        and ``H`` [Hz], in [0, 100]; 0 switches it off.  Default 5 Hz: a
        decade above the road's content, 25× attenuation at 50 Hz.
    min_damping_nms_per_rad
        Lower bound of ``b̂_r`` [N·m·s/rad], >= 0 (projection after each update).
    min_friction_nm
        Lower bound of ``F̂_r`` [N·m], >= 0 (projection after each update).
    min_stiffness_ratio
        Lower bound of ``Δ̂_k`` [-], >= 0 (projection after each update): a
        saturated tyre offers no lateral stiffness, it does not pull the rack
        further; below that bound the reading is outside the physical range.
    excitation_threshold_rad
        Least online excitation (:func:`excitation_step`) at which the filter
        updates [rad], >= 0; 0 switches the gate off.  Default
        :data:`EXCITATION_THRESHOLD_RAD` (0.01 rad), the identifiability
        threshold of a segment.
    excitation_time_constant_s
        Time constant of the excitation measure's exponential window [s], > 0.
        Default 0.5 s: a weave's turning points stay above the threshold
        (a 0.15 Hz, 0.2 rad rack weave reads 0.031 rad at its slowest), and
        the gate closes 4.5 s after a 1.4 rad weave stops at the centre.
    tyre_load_variance
        Prior variances of the two nuisance states of the regression (4.12t):
        the tyre's load in phase with ``θ̇̂_r``, ``b_t`` [(N·m·s/rad)²], and
        with ``sgn θ̇̂_r``, ``F_t`` [N·m²]; each >= 0, ``(0, 0)`` is the filter
        without them.  Default :data:`TYRE_LOAD_VARIANCE`.
    band_limit_hz
        ``f_max``: fastest motion the load model (4.12) is taken to hold for
        [Hz], >= 0; 0 switches the band gate off.  The filter also holds while
        the pre-filtered rack rate exceeds what a sinusoid of the window's RMS
        excitation reaches at ``f_max`` (U.7), and for one excitation window
        after (U.8) (:func:`band_step`; docs/rack-loop.md, "The load model's
        band").  Default :data:`BAND_LIMIT_HZ`.
    """

    inertia_walk_std_kgm2: float = 2.7e-7
    damping_walk_std_nms_per_rad: float = 1.9e-8
    friction_walk_std_nm: float = 3.5e-9
    stiffness_ratio_walk_std: float = 5.2e-5
    measurement_variance_nm2: float = 1.0
    initial_inertia_kgm2: float = 0.05
    initial_damping_nms_per_rad: float = 0.3
    initial_friction_nm: float = 2.0
    initial_stiffness_ratio: float = 1.0
    initial_variance: tuple[float, float, float, float] = (1e-4, 1e-6, 1e-6, 0.04)
    estimate_inertia: bool = False
    sign_deadband_rad_s: float = 1e-3
    stick_band_rad_s: float = STICK_BAND_RAD_S
    stick_band_quanta: float = STICK_BAND_QUANTA
    align_lag: bool = True
    min_speed_mps: float = 10.0 / 3.6
    sample_time_s: float = TABLE1_SAMPLE_TIME_S
    prefilter_hz: float = 5.0
    min_damping_nms_per_rad: float = 0.0
    min_friction_nm: float = 0.0
    min_stiffness_ratio: float = 0.0
    excitation_threshold_rad: float = EXCITATION_THRESHOLD_RAD
    excitation_time_constant_s: float = 0.5
    band_limit_hz: float = BAND_LIMIT_HZ
    tyre_load_variance: tuple[float, float] = TYRE_LOAD_VARIANCE

    def __post_init__(self) -> None:
        non_negative("inertia_walk_std_kgm2", self.inertia_walk_std_kgm2)
        non_negative("damping_walk_std_nms_per_rad", self.damping_walk_std_nms_per_rad)
        non_negative("friction_walk_std_nm", self.friction_walk_std_nm)
        non_negative("stiffness_ratio_walk_std", self.stiffness_ratio_walk_std)
        positive("measurement_variance_nm2", self.measurement_variance_nm2)
        non_negative("initial_inertia_kgm2", self.initial_inertia_kgm2)
        finite("initial_damping_nms_per_rad", self.initial_damping_nms_per_rad)
        finite("initial_friction_nm", self.initial_friction_nm)
        finite("initial_stiffness_ratio", self.initial_stiffness_ratio)
        if not isinstance(self.initial_variance, tuple) or len(self.initial_variance) != N_STATE:
            raise ParameterError(
                "initial_variance",
                f"must be a tuple of {N_STATE} floats, got {self.initial_variance!r}",
            )
        for k, value in enumerate(self.initial_variance):
            positive(f"initial_variance[{k}]", value)
        if not isinstance(self.estimate_inertia, bool):
            raise ParameterError(
                "estimate_inertia", f"must be True or False, got {self.estimate_inertia!r}"
            )
        non_negative("sign_deadband_rad_s", self.sign_deadband_rad_s)
        non_negative("stick_band_rad_s", self.stick_band_rad_s)
        non_negative("stick_band_quanta", self.stick_band_quanta)
        if not isinstance(self.align_lag, bool):
            raise ParameterError("align_lag", f"must be True or False, got {self.align_lag!r}")
        non_negative("min_speed_mps", self.min_speed_mps)
        in_range("sample_time_s", self.sample_time_s, 0.0, 1.0, low_open=True)
        in_range("prefilter_hz", self.prefilter_hz, 0.0, 100.0)
        non_negative("min_damping_nms_per_rad", self.min_damping_nms_per_rad)
        non_negative("min_friction_nm", self.min_friction_nm)
        in_range("min_stiffness_ratio", self.min_stiffness_ratio, 0.0, 1.0)
        non_negative("excitation_threshold_rad", self.excitation_threshold_rad)
        positive("excitation_time_constant_s", self.excitation_time_constant_s)
        in_range("band_limit_hz", self.band_limit_hz, 0.0, 100.0)
        if not isinstance(self.tyre_load_variance, tuple) or len(self.tyre_load_variance) != 2:
            raise ParameterError(
                "tyre_load_variance",
                f"must be a tuple of 2 floats (b_t, F_t), got {self.tyre_load_variance!r}",
            )
        for k, value in enumerate(self.tyre_load_variance):
            non_negative(f"tyre_load_variance[{k}]", value)

    def stick_band(
        self, *, iir_gamma: float, resolution_rad: float, update_period_s: float
    ) -> float:
        """The stick band (4.12s) for a rack sensor [rad/s].

        Parameters
        ----------
        iir_gamma
            IIR coefficient ``γ_r`` of the rack velocity [-], in [0, 1).
        resolution_rad
            Resolution ``Δ_r`` of the sensed rack angle [rad], >= 0.
        update_period_s
            Time between the sensor's updates ``T_r`` [s], > 0.

        Returns
        -------
        float
            ``max(stick_band_rad_s, stick_band_quanta (1 − γ_r) Δ_r / T_r)``
            (:func:`stick_band_of`).
        """
        in_range("iir_gamma", iir_gamma, 0.0, 1.0, high_open=True)
        non_negative("resolution_rad", resolution_rad)
        positive("update_period_s", update_period_s)
        return float(
            stick_band_of(
                self.stick_band_rad_s, self.stick_band_quanta, iir_gamma, resolution_rad,
                update_period_s,
            )
        )  # fmt: skip

    def align_pole(self, *, iir_gamma: float, update_period_s: float) -> float:
        """Pole of the lag alignment (4.12l) for a rack sensor [-]; 0 with ``align_lag`` off.

        Parameters
        ----------
        iir_gamma
            IIR coefficient ``γ_r`` of the rack velocity [-], in [0, 1).
        update_period_s
            Time between the sensor's updates ``T_r`` [s], > 0.
        """
        in_range("iir_gamma", iir_gamma, 0.0, 1.0, high_open=True)
        positive("update_period_s", update_period_s)
        if not self.align_lag:
            return 0.0
        return float(align_pole(iir_gamma, update_period_s, self.sample_time_s))

    def rack_sensor_terms(self, sensor: SensorParams) -> tuple[float, float]:
        """The stick band [rad/s] (4.12s) and the lag-alignment pole [-] (4.12l) of a rack sensor.

        :meth:`stick_band` and :meth:`align_pole` for the sensor's IIR ``γ``,
        resolution and update period (its ``sample_time_s``); the kernel's
        ``rack_sensor_terms`` computes the same from its configuration.
        """
        g, period = sensor.iir_gamma, sensor.sample_time_s
        return (
            self.stick_band(
                iir_gamma=g, resolution_rad=sensor.resolution_rad, update_period_s=period
            ),
            self.align_pole(iir_gamma=g, update_period_s=period),
        )

    def excitation_pole(self) -> float:
        """Pole ``exp(−T/τ)`` of the excitation measure's exponential window [-]."""
        return float(np.exp(-self.sample_time_s / self.excitation_time_constant_s))

    def band_gain(self) -> float:
        """``2π √2 f_max`` of the band gate (U.7) [rad/s per rad]; 0 when off."""
        return float(2.0 * np.pi * np.sqrt(2.0) * self.band_limit_hz)

    def band_hold_samples(self) -> int:
        """Samples the band gate holds after the motion left the band (U.8): one window."""
        return max(1, round(self.excitation_time_constant_s / self.sample_time_s))

    def prefilter_pole(self) -> float:
        """Pole ``p = exp(−2π f_c T)`` of each pre-filter section [-]; 0 when off."""
        return prefilter_pole_of(self.prefilter_hz, self.sample_time_s)

    def rack_shares(self) -> FloatArray:
        """``w = P_r / (P_r + P_t)`` of the damping and the friction sums (4.12t) [-].

        The share of a change of the filter's sum ``b_r + b_t`` (``F_r + F_t``)
        that belongs to the rack; 1 without the nuisance states.
        """
        p_rack = np.array(self.initial_variance[1:3], dtype=np.float64)
        return p_rack / (p_rack + np.array(self.tyre_load_variance, dtype=np.float64))

    def lower_bounds(self) -> FloatArray:
        """Lower bounds of the filter's states ``[M_r, b_r + b_t, F_r + F_t, Δ_k]``.

        The physical bounds of ``M̂_r``, ``b̂_r``, ``F̂_r``, ``Δ̂_k``; those of the
        rack's damping and friction taken through their share of the sums
        (:meth:`rack_shares`, (4.12t)): ``b̂_r = b_0 + w (s − b_0) >= b_min`` is
        ``s >= b_0 + (b_min − b_0)/w``.  The tyre's parts are free.
        """
        w = self.rack_shares()
        b0, f0 = self.initial_damping_nms_per_rad, self.initial_friction_nm
        return np.array(
            [
                0.0,
                b0 + (self.min_damping_nms_per_rad - b0) / w[0],
                f0 + (self.min_friction_nm - f0) / w[1],
                self.min_stiffness_ratio,
            ]
        )

    def split_sums(
        self, damping_sum: FloatArray | float, friction_sum: FloatArray | float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The rack's and the tyre's parts of the filter's sums (4.12t).

        Returns ``b̂_r``, ``F̂_r``, ``b̂_t``, ``F̂_t`` [N·m·s/rad, N·m].
        """
        w = self.rack_shares()
        s_b = np.asarray(damping_sum, dtype=np.float64)
        s_f = np.asarray(friction_sum, dtype=np.float64)
        b_r = rack_part(s_b, self.initial_damping_nms_per_rad, float(w[0]))
        f_r = rack_part(s_f, self.initial_friction_nm, float(w[1]))
        return b_r, f_r, s_b - b_r, s_f - f_r

    def process_variances(self) -> FloatArray:
        """Diagonal of ``R_1`` per filter sample [state units squared]."""
        std = np.array(
            [
                self.inertia_walk_std_kgm2,
                self.damping_walk_std_nms_per_rad,
                self.friction_walk_std_nm,
                self.stiffness_ratio_walk_std,
            ]
        )
        return std**2 * (self.sample_time_s / TABLE1_SAMPLE_TIME_S)  # R_1 = diag(R_m², …)

    def initial_state(self) -> FloatArray:
        """``X̂[0] = [M_r, b_r, F_r, Δ_k]`` [kg·m², N·m·s/rad, N·m, -]."""
        return np.array(
            [
                self.initial_inertia_kgm2,
                self.initial_damping_nms_per_rad,
                self.initial_friction_nm,
                self.initial_stiffness_ratio,
            ]
        )

    def initial_covariance(self) -> FloatArray:
        """``P[0]`` of the filter's states: ``diag(initial_variance)`` plus the tyre's (4.12t)."""
        tyre = np.array([0.0, *self.tyre_load_variance, 0.0])
        return np.diag(np.array(self.initial_variance, dtype=np.float64) + tyre)


def prefilter_pole_of(corner_hz: float, sample_time_s: float) -> float:
    """Pole ``p = exp(−2π f_c T)`` of a pre-filter section [-]; 0 for a corner of 0 (off).

    The estimator's (:meth:`EstimatorParams.prefilter_pole`) and the truth's rows'
    (:func:`sbw_eval.stack.truth.truth_rows`) pre-filter alike.
    """
    if corner_hz == 0.0:
        return 0.0
    return float(np.exp(-2.0 * np.pi * corner_hz * sample_time_s))


def rack_part(total: SumT, initial: float, share: float) -> SumT:
    """The rack's part of a filter sum (4.12t): ``x_0 + w (s − x_0)`` [the sum's unit].

    A plain expression: the kernel inlines it on floats (:func:`rack_part_jit`),
    :meth:`EstimatorParams.split_sums` runs it on arrays.
    """
    return initial + share * (total - initial)  # (4.12t)


rack_part_jit = njit(rack_part)
""":func:`rack_part` compiled for the 1 kHz loop."""


@dataclass(frozen=True, kw_only=True)
class RoadEstimate:
    """One sample of the estimator's output.

    Attributes
    ----------
    inertia_kgm2
        ``M̂_r`` [kg·m²] (held when inertia is not estimated).
    damping_nms_per_rad
        ``b̂_r``, the rack's share of the damping sum (4.12t) [N·m·s/rad].
    friction_nm
        ``F̂_r``, the rack's share of the friction sum (4.12t) [N·m].
    stiffness_ratio
        ``Δ̂_k`` [-] (4.10).
    stiffness_ratio_std
        ``sqrt(P_kk)``, the filter's standard deviation of ``Δ̂_k`` [-].
    lateral_stiffness_nm_per_rad
        Nominal ``K̄_r(v)`` at this sample [N·m/rad].
    innovation_nm
        ``Y − H X̂[h-1]`` [N·m]; 0 when the update was skipped.
    updated
        Whether the measurement update ran (speed at or above the gate,
        excited and in the load model's band).
    excitation_rad
        The online excitation measure of the gate (:func:`excitation_step`) [rad].
    in_band
        Whether the band gate (U.7), (U.8) let this sample through
        (:func:`band_step`).
    tyre_damping_nms_per_rad, tyre_friction_nm
        ``b̂_t`` [N·m·s/rad] and ``F̂_t`` [N·m], the tyre's load in phase with
        ``θ̇̂_r`` and with ``sgn θ̇̂_r`` beyond the known ``b̄_t(v)`` (4.12t).
    """

    inertia_kgm2: float
    damping_nms_per_rad: float
    friction_nm: float
    stiffness_ratio: float
    stiffness_ratio_std: float
    lateral_stiffness_nm_per_rad: float
    innovation_nm: float
    updated: bool
    excitation_rad: float = float("nan")
    in_band: bool = True
    tyre_damping_nms_per_rad: float = 0.0
    tyre_friction_nm: float = 0.0

    @property
    def stiffness_nm_per_rad(self) -> float:
        """Estimated lateral stiffness ``Δ̂_k K̄_r(v)`` [N·m/rad]."""
        return self.stiffness_ratio * self.lateral_stiffness_nm_per_rad


@njit
def excitation_step(
    mean: float, var: float, theta: float, pole: float
) -> tuple[float, float, float]:
    """One sample of the online excitation: exponentially weighted RMS about the mean.

    Parameters
    ----------
    mean, var
        Exponentially weighted mean [rad] and variance about it [rad²] so far.
    theta
        Sensed rack steer of this sample [rad].
    pole
        ``p = exp(−T/τ)`` of the window (:meth:`EstimatorParams.excitation_pole`).

    Returns
    -------
    tuple of float
        The new mean [rad], variance [rad²] and the excitation ``sqrt(var)`` [rad].

    Notes
    -----
    The incremental form of the exponentially weighted variance, ``d = θ − mean``,
    ``mean += (1 − p) d``, ``var = p (var + (1 − p) d²)``: algebraically the
    weighted mean square less the squared mean, without their cancellation (a
    rack held still reads exactly 0).
    """
    d = theta - mean
    mean = mean + (1.0 - pole) * d
    var = pole * (var + (1.0 - pole) * d * d)
    return mean, var, np.sqrt(var)


@njit
def band_step(
    hold_left: float, omega_pf: float, excitation: float, gain: float, n_hold: int
) -> float:
    """One sample of the band gate: the samples it still holds, (U.7), (U.8) [-].

    The load model (4.12) is calibrated on weaves below ``f_max``: ``K̄_r θ_d`` (the
    linear single-track response with tyre relaxation, or ``θ`` itself without the
    load dynamics) with the known tyre term ``b̄_t(v) ω`` holds for a tyre near its
    linear range and a motion the calibration saw.  A motion is in its band while
    the pre-filtered rate is no faster than a sinusoid of the window's RMS
    excitation ``σ`` (:func:`excitation_step`) at ``f_max``:
    ``|ω̄_r| ≤ 2π f_max √2 σ`` (U.7).  Outside it (a hands-off snap-back: 3-5 Hz on this measure) the
    regression error is not the white ``Δ_e`` of (4.12), so the filter holds ``X̂``
    and ``P`` as it does without excitation, and for ``n_hold`` samples after (one
    excitation window: the window, the pre-filter and the vehicle still carry the
    transient) (U.8).  The filter updates only where the result is 0.

    Parameters
    ----------
    hold_left
        Samples still held before this one [-], >= 0.
    omega_pf
        Pre-filtered rack rate, the regressor ``H[1]`` after
        :func:`prefilter_into` [rad/s].
    excitation
        ``σ`` of this sample [rad].
    gain
        :meth:`EstimatorParams.band_gain`; 0 switches the gate off.
    n_hold
        :meth:`EstimatorParams.band_hold_samples`.
    """
    if gain > 0.0 and abs(omega_pf) > gain * excitation:  # (U.7)
        return float(n_hold)
    return max(0.0, hold_left - 1.0)  # (U.8)


@njit
def band_series(
    omega_pf: FloatArray, excitation: FloatArray, gain: float, n_hold: int
) -> npt.NDArray[np.bool_]:
    """:func:`band_step` over a record, from an open gate: ``True`` where it holds."""
    n = omega_pf.shape[0]
    out = np.empty(n, dtype=np.bool_)
    left = 0.0
    for k in range(n):
        left = band_step(left, omega_pf[k], excitation[k], gain, n_hold)
        out[k] = left > 0.0
    return out


@njit
def excitation_series(theta: FloatArray, pole: float) -> FloatArray:
    """:func:`excitation_step` over a record, from rest at its first sample [rad]."""
    n = theta.shape[0]
    out = np.empty(n)
    if n == 0:
        return out
    mean, var = theta[0], 0.0
    for k in range(n):
        mean, var, out[k] = excitation_step(mean, var, theta[k], pole)
    return out


@njit
def regression(
    rack_torque: float,
    theta_sen: float,
    omega: float,
    accel: float,
    kbar: float,
    inertia_hold: float,
    use_inertia: bool,
    deadband: float,
    known_damping: float = 0.0,
    stick_band: float = 0.0,
) -> tuple[FloatArray, float]:
    """Regressor row and measurement of one sample, (4.12).

    Parameters
    ----------
    rack_torque
        Rack torque in rack steer ``G_r T_m,r`` [N·m].
    theta_sen
        Sensed rack steer ``θ_r,sen`` [rad].
    omega
        IIR-filtered rack-steer velocity ``θ̇̂_r`` [rad/s].
    accel
        Rack-steer acceleration ``θ̈̂_r`` [rad/s²].
    kbar
        Nominal lateral stiffness ``K̄_r(v)`` [N·m/rad].
    inertia_hold
        Nominal ``M_r`` [kg·m²] subtracted when ``use_inertia`` is False.
    use_inertia
        Whether the acceleration column is used.
    deadband
        Sign dead band [rad/s].
    known_damping
        Nominal tyre damping ``b̄_t(v)`` [N·m·s/rad] whose term ``b̄_t θ̇̂_r`` is
        subtracted from ``Y`` (:class:`LateralLoadModel`); 0 for none.
    stick_band
        ``|θ̇̂_r|`` below which the sample is left out [rad/s]: ``H`` and ``Y``
        are then 0 (4.12s); 0 keeps every sample.

    Returns
    -------
    tuple
        ``H`` (4 floats) and ``Y`` [N·m].

    Notes
    -----
    The sample left out near a velocity reversal (4.12s): the rack's
    friction is ``F_r sgn(θ̇_r)`` only while it slides; stuck, it takes any
    value in ``[−F_r, F_r]`` that balances the other torques, so ``Y``
    holds no information on the load there, and for about one IIR lag
    ``γT/(1−γ)`` after a reversal ``sgn(θ̇̂_r)`` still has the old sign.
    Both errors fall at the turning points of the weave, where the
    stiffness column peaks, and read ``Δ̂_k`` low (−9 % at a 1 Hz weave at
    80 km/h).  A zero row keeps the pre-filtered regression exact: the
    pre-filter is linear, so a residual that is 0 on every kept sample stays
    0 after it.
    """
    h = np.empty(4)
    y = regression_into(
        h, rack_torque, theta_sen, omega, accel, kbar, inertia_hold, use_inertia, deadband,
        known_damping, stick_band,
    )  # fmt: skip
    return h, y


@njit
def stick_band_of(
    floor_rad_s: float, quanta: float, iir_gamma: float, resolution_rad: float,
    update_period_s: float,
) -> float:  # fmt: skip
    """The stick band (4.12s) for a rack sensor [rad/s].

    Parameters
    ----------
    floor_rad_s
        Smallest band [rad/s] (``stick_band_rad_s``).
    quanta
        Band in quantum steps of the filtered velocity [-] (``stick_band_quanta``).
    iir_gamma
        IIR coefficient ``γ_r`` of the rack velocity [-].
    resolution_rad
        Resolution ``Δ_r`` of the sensed rack angle [rad].
    update_period_s
        Time between the sensor's updates ``T_r`` [s], > 0.

    Returns
    -------
    float
        ``max(floor, quanta (1 − γ_r) Δ_r / T_r)`` [rad/s].

    Notes
    -----
    One step of the sensed angle by ``Δ_r`` enters the finite difference as
    ``Δ_r / T_r`` and the IIR velocity ``ω̂ ← γ_r ω̂ + (1 − γ_r) FD`` as
    ``(1 − γ_r) Δ_r / T_r``; a filtered velocity below that is the decay of
    the last step, which a rack that has just stuck shows as well as one
    that slides slowly (4.12s).
    """
    return max(
        floor_rad_s, quanta * (1.0 - iir_gamma) * resolution_rad / update_period_s
    )  # (4.12s)


@njit
def align_pole(iir_gamma: float, update_period_s: float, sample_time_s: float) -> float:
    """Per-sample pole of the lag alignment (4.12l) for a rack sensor [-].

    Parameters
    ----------
    iir_gamma
        IIR coefficient ``γ_r`` of the rack velocity [-], in [0, 1).
    update_period_s
        Time between the rack sensor's updates ``T_r`` [s], > 0.
    sample_time_s
        The estimator's sample time ``T`` [s], > 0.

    Returns
    -------
    float
        ``a = τ / (τ + T)`` with the IIR's group delay ``τ = T_r γ_r / (1 − γ_r)``:
        a first-order low pass at every sample whose delay ``a T / (1 − a)`` is
        ``τ``; ``γ_r`` itself for a sensor updated at every sample.
    """
    tau = update_period_s * iir_gamma / (1.0 - iir_gamma)
    return tau / (tau + sample_time_s)


@njit
def align_step(
    state: FloatArray, rack_torque: float, theta: float, pole: float
) -> tuple[float, float]:
    """Delay the rack torque and the stiffness column's angle as the velocity is (4.12l).

    Parameters
    ----------
    state
        ``(2,)`` low-pass outputs (torque [N·m], angle [rad]), advanced in place.
    rack_torque
        Rack torque ``G_r T_m,r`` [N·m].
    theta
        The stiffness column's rack steer ``θ_d`` [rad].
    pole
        :func:`align_pole`; 0 passes both through.

    Returns
    -------
    tuple of float
        The aligned torque [N·m] and angle [rad].

    Notes
    -----
    The damping and sign columns use the IIR velocity, which lags the rack by
    the filter's group delay ``τ``; the torque and the angle do not.  On a
    weave of angular frequency ``ω`` the lag reads a damping ``b`` as
    ``b (ω − τ θ̈)`` and puts ``b τ ω²`` into the stiffness column, ``Δ̂_k``
    low by ``b τ ω² / K̄_r``: −3.9 % on snow at 20 km/h and 1 Hz (−0.6 % aligned).  The same
    first-order lag on ``Y``'s torque and on ``θ_d`` (the velocity's and the
    acceleration's terms of ``Y`` are lagged already) gives every column one
    delay, and a static regression on equally delayed signals is exact.
    """
    state[0] = pole * state[0] + (1.0 - pole) * rack_torque
    state[1] = pole * state[1] + (1.0 - pole) * theta
    return state[0], state[1]


@njit
def regression_into(
    h: FloatArray,
    rack_torque: float,
    theta_sen: float,
    omega: float,
    accel: float,
    kbar: float,
    inertia_hold: float,
    use_inertia: bool,
    deadband: float,
    known_damping: float,
    stick_band: float,
) -> float:
    """:func:`regression` writing ``H`` into ``h`` (4,) and returning ``Y`` [N·m]."""
    if abs(omega) < stick_band:  # (4.12s) stuck or reversing: no information on the load
        for j in range(4):
            h[j] = 0.0
        return 0.0
    sgn = 0.0
    if omega > deadband:
        sgn = 1.0
    elif omega < -deadband:
        sgn = -1.0
    h[1] = omega  # (4.12)
    h[2] = sgn  # (4.12)
    h[3] = kbar * theta_sen  # (4.12)
    y = rack_torque - known_damping * omega  # the nominal tyre damping's term is known
    if use_inertia:
        h[0] = accel  # (4.12)
        return y  # (4.12)
    h[0] = 0.0
    return y - inertia_hold * accel  # (4.12) known inertia term moved to Y


N_PREFILTER = 2 * (N_STATE + 1)
"""Pre-filter state: two sections for ``Y`` and each of the ``N_STATE`` columns of ``H``."""


@njit
def prefilter_into(h: FloatArray, y: float, state: FloatArray, pole: float) -> float:
    """Low-pass ``H`` (in place) and ``Y`` alike: one sample of the measurement pre-filter.

    Parameters
    ----------
    h
        Regressor row (``N_STATE``,), replaced by its filtered value.
    y
        Measurement [N·m].
    state
        ``(N_PREFILTER,)`` section outputs, advanced in place: entries
        ``0 … N_STATE`` are the first section (``H`` columns, then ``Y``),
        the next ``N_STATE + 1`` the second.
    pole
        Section pole ``p`` [-] (:meth:`EstimatorParams.prefilter_pole`); 0
        passes the signals through unchanged.

    Returns
    -------
    float
        Filtered measurement [N·m].

    Notes
    -----
    Each section is ``z[h] = p z[h−1] + (1 − p) u[h]``; two in cascade give a
    critically damped second-order low pass with unit gain at DC.  Because
    ``Y`` and ``H`` see the same linear filter, ``Y = H X`` for constant ``X``
    implies ``Y_f = H_f X`` (see the module notes).
    """
    if pole == 0.0:
        return y
    n = h.shape[0]
    g = 1.0 - pole
    for j in range(n + 1):
        u = y if j == n else h[j]
        z1 = pole * state[j] + g * u
        state[j] = z1
        z2 = pole * state[n + 1 + j] + g * z1
        state[n + 1 + j] = z2
        if j == n:
            y = z2
        else:
            h[j] = z2
    return y


@njit
def project_into(x: FloatArray, lower: FloatArray) -> None:
    """Project the state onto its physical range: ``x = max(x, lower)`` entry by entry."""
    for i in range(x.shape[0]):
        if x[i] < lower[i]:
            x[i] = lower[i]


@njit
def kalman_step(
    x: FloatArray, P: FloatArray, h_row: FloatArray, y: float, q_diag: FloatArray, r: float
) -> tuple[FloatArray, FloatArray]:
    """One Kalman update of (4.14) followed by the random-walk prediction (4.13).

    Parameters
    ----------
    x
        State ``X̂[h-1]`` (n,).
    P
        Covariance ``P[h-1]`` (n, n).
    h_row
        Regressor ``H[h]`` (n,).
    y
        Measurement ``Y[h]``.
    q_diag
        Diagonal of the process covariance ``R_1`` (n,).
    r
        Measurement variance ``R_2``, > 0.

    Returns
    -------
    tuple of numpy.ndarray
        New state ``X̂[h]`` and covariance ``P[h]`` (fresh arrays; the inputs
        are not modified).

    Notes
    -----
    Same arithmetic as filterpy's ``update()`` (Joseph form) then
    ``predict()`` with ``F = I``: ``K = P H^T / (H P H^T + R_2)``,
    ``X̂ += K (Y − H X̂)``, ``P = (I − K H) P (I − K H)^T + K R_2 K^T + R_1``.
    """
    n = x.shape[0]
    pht = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * h_row[j]
        pht[i] = acc
    s = r
    resid = y
    for i in range(n):
        s += h_row[i] * pht[i]
        resid -= h_row[i] * x[i]
    si = 1.0 / s
    gain = pht * si  # (4.14) K[h]
    x_new = x + gain * resid  # (4.14) X̂[h]
    ikh = np.eye(n)
    for i in range(n):
        for j in range(n):
            ikh[i, j] -= gain[i] * h_row[j]
    tmp = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += ikh[i, k] * P[k, j]
            tmp[i, j] = acc
    P_new = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += tmp[i, k] * ikh[j, k]
            P_new[i, j] = acc + gain[i] * r * gain[j]  # (4.14) P[h], Joseph form
    for i in range(n):
        P_new[i, i] += q_diag[i]  # (4.13) random walk: P += R_1
    return x_new, P_new


@njit
def kalman_batch(
    x0: FloatArray,
    P0: FloatArray,
    h_rows: FloatArray,
    ys: FloatArray,
    active: npt.NDArray[np.bool_],
    q_diag: FloatArray,
    r: float,
    lower: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Run :func:`kalman_step` over many samples, each update projected onto ``lower``.

    Parameters
    ----------
    x0, P0
        Initial state (n,) and covariance (n, n).
    h_rows
        Regressors (m, n).
    ys
        Measurements (m,).
    active
        Per sample, whether the measurement update runs (m,); where False
        only the random walk ``P += R_1`` is applied.
    q_diag, r
        ``diag(R_1)`` (n,) and ``R_2``.
    lower
        Lower bounds of the state (n,) (:meth:`EstimatorParams.lower_bounds`;
        ``-inf`` for none), applied after each measurement update.

    Returns
    -------
    tuple of numpy.ndarray
        State after each sample (m, n), diagonal of ``P`` after each sample
        (m, n), the final state (n,) and the final covariance (n, n).
    """
    return kalman_batch_gated(
        x0, P0, h_rows, ys, active, np.zeros(ys.shape[0], dtype=np.bool_), q_diag, r, lower
    )


@njit
def kalman_batch_gated(
    x0: FloatArray,
    P0: FloatArray,
    h_rows: FloatArray,
    ys: FloatArray,
    active: npt.NDArray[np.bool_],
    held: npt.NDArray[np.bool_],
    q_diag: FloatArray,
    r: float,
    lower: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`kalman_batch` with the excitation gate: where ``held`` (m,) state and ``P`` hold."""
    m = ys.shape[0]
    n = x0.shape[0]
    xs = np.empty((m, n))
    pdiag = np.empty((m, n))
    x = x0.copy()
    P = P0.copy()
    for k in range(m):
        if held[k]:
            pass  # no update without information: the estimate and P hold
        elif active[k]:
            x, P = kalman_step(x, P, h_rows[k], ys[k], q_diag, r)
            project_into(x, lower)
        else:
            P = P.copy()
            for i in range(n):
                P[i, i] += q_diag[i]  # (4.13)
        for i in range(n):
            xs[k, i] = x[i]
            pdiag[k, i] = P[i, i]
    return xs, pdiag, x, P


@njit
def regression_rows(
    rack_torque: FloatArray,
    theta_sen: FloatArray,
    omega: FloatArray,
    accel: FloatArray,
    speed: FloatArray,
    a1: float,
    a2: float,
    a3: float,
    inertia_hold: float,
    use_inertia: bool,
    deadband: float,
    stick_band: float,
    min_speed: float,
    tyre_speeds: FloatArray,
    tyre_damping: FloatArray,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_], FloatArray]:
    """Build ``H``, ``Y`` and the speed gate for many samples, (4.8), (4.12).

    Parameters
    ----------
    rack_torque, theta_sen, omega, accel, speed
        Per-sample signals (m,) in [N·m], [rad], [rad/s], [rad/s²], [m/s].
    a1, a2, a3
        Lateral load model constants ``A_1..A_3``.
    inertia_hold, use_inertia, deadband, stick_band
        As in :func:`regression`.
    min_speed
        Speed gate [m/s].
    tyre_speeds, tyre_damping
        Nominal tyre-damping table (:meth:`LateralLoadModel.tyre_damping_table`).

    Returns
    -------
    tuple of numpy.ndarray
        ``H`` (m, 4), ``Y`` (m,), the gate ``v >= min_speed`` (m,) and
        ``K̄_r(v)`` (m,) [N·m/rad].
    """
    m = rack_torque.shape[0]
    hs = np.empty((m, 4))
    ys = np.empty(m)
    active = np.empty(m, dtype=np.bool_)
    kbar = np.empty(m)
    for k in range(m):
        kbar[k] = lateral_stiffness(speed[k], a1, a2, a3)
        bt = tyre_damping_at(speed[k], tyre_speeds, tyre_damping, tyre_speeds.shape[0])
        h, y = regression(
            rack_torque[k],
            theta_sen[k],
            omega[k],
            accel[k],
            kbar[k],
            inertia_hold,
            use_inertia,
            deadband,
            bt,
            stick_band,
        )
        hs[k] = h
        ys[k] = y
        active[k] = speed[k] >= min_speed
    return hs, ys, active, kbar


@njit
def align_series(
    rack_torque: FloatArray, theta: FloatArray, pole: float
) -> tuple[FloatArray, FloatArray]:
    """:func:`align_step` over many samples, started on the first (4.12l)."""
    m = rack_torque.shape[0]
    torque_a = np.empty(m)
    theta_a = np.empty(m)
    if m == 0:
        return torque_a, theta_a
    state = np.array([rack_torque[0], theta[0]])
    for k in range(m):
        torque_a[k], theta_a[k] = align_step(state, rack_torque[k], theta[k], pole)
    return torque_a, theta_a


@njit
def prefilter_rows(hs: FloatArray, ys: FloatArray, pole: float) -> tuple[FloatArray, FloatArray]:
    """:func:`prefilter_into` over many samples from rest: filtered copies of ``H``, ``Y``."""
    m = ys.shape[0]
    hf = hs.copy()
    yf = np.empty(m)
    state = np.zeros(N_PREFILTER)
    for k in range(m):
        yf[k] = prefilter_into(hf[k], ys[k], state, pole)
    return hf, yf


class RoadEstimator:
    """Reference road-condition estimator on ``filterpy.kalman.KalmanFilter``.

    Parameters
    ----------
    params
        Filter design; :class:`EstimatorParams` defaults (Table 1) if omitted.
    load_model
        Nominal lateral load model ``K̄_r(v)``; the (uncalibrated) model of
        the default :class:`sbw_eval.stack.vehicle.VehicleParams` if omitted.
    sensor
        The rack angle sensor whose IIR velocity :meth:`update` is given;
        its ``sample_time_s`` is the time between its updates.

    Notes
    -----
    Each :meth:`update` pre-filters the sample's regressor and measurement
    (:func:`prefilter_into`, at every sample), sets ``kf.H`` to it, then calls
    ``kf.update(Y)``, projects the state onto its physical range
    (:func:`project_into`) and calls ``kf.predict()`` (``F = I``,
    ``Q = R_1``), which is (4.14) in the dissertation's order.  With a
    ``sensor`` (the rack angle's: resolution, update period, IIR ``γ``) the
    stick band is :meth:`EstimatorParams.stick_band` and the lag alignment
    (4.12l) runs; without one the band is ``params.stick_band_rad_s`` and
    the signals are used as given.
    """

    def __init__(
        self,
        params: EstimatorParams | None = None,
        load_model: LateralLoadModel | None = None,
        *,
        sensor: SensorParams | None = None,
    ) -> None:
        self.params = EstimatorParams() if params is None else params
        self.load_model = LateralLoadModel.from_vehicle() if load_model is None else load_model
        self.sensor = sensor
        from filterpy.kalman import KalmanFilter  # only the reference loop needs filterpy

        self.kf = KalmanFilter(dim_x=N_STATE, dim_z=1)
        self.reset()

    def reset(self) -> None:
        """Return the filter to ``X̂[0]``, ``P[0]``."""
        p = self.params
        self.kf.x = p.initial_state().reshape(N_STATE, 1)
        self.kf.P = p.initial_covariance()
        self.kf.F = np.eye(N_STATE)
        self.kf.Q = np.diag(p.process_variances())
        self.kf.R = np.array([[p.measurement_variance_nm2]])
        self.kf.H = np.zeros((1, N_STATE))
        self._prefilter = np.zeros(N_PREFILTER)
        self._pole = p.prefilter_pole()
        self._lower = p.lower_bounds()
        self._tyre = self.load_model.tyre_damping_table()
        self._exc: tuple[float, float] | None = None  # the gate starts at rest at sample 0
        self._dyn = self.load_model.dynamics_array()
        self._dyn_state = np.zeros(N_DYNAMICS_STATE)
        self._exc_pole = p.excitation_pole()
        self._band_left = 0.0  # samples the band gate still holds (U.8)
        sen = self.sensor
        self._stick, self._align_pole = (
            (p.stick_band_rad_s, 0.0) if sen is None else p.rack_sensor_terms(sen)
        )
        self._align: FloatArray | None = None  # (4.12l) starts on the first sample

    @property
    def state(self) -> FloatArray:
        """Current filter state ``[M̂_r, b̂_r + b̂_t, F̂_r + F̂_t, Δ̂_k]`` (copy; (4.12t)).

        The rack's and the tyre's parts: :meth:`EstimatorParams.split_sums`.
        """
        return np.asarray(self.kf.x, dtype=np.float64).ravel().copy()

    @property
    def covariance(self) -> FloatArray:
        """Current ``P`` (copy)."""
        return np.asarray(self.kf.P, dtype=np.float64).copy()

    @property
    def stiffness_ratio(self) -> float:
        """Current ``Δ̂_k`` [-]."""
        return float(self.kf.x[I_RATIO, 0])

    def update(
        self,
        rack_torque_nm: float,
        theta_r_sen_rad: float,
        omega_r_rad_s: float,
        accel_r_rad_s2: float,
        speed_mps: float,
    ) -> RoadEstimate:
        """Process one sample.

        Parameters
        ----------
        rack_torque_nm
            Rack torque in rack steer, ``Y = G_r T_m,r`` [N·m].
        theta_r_sen_rad
            Sensed rack steer ``θ_r,sen`` [rad] (4.11).
        omega_r_rad_s
            IIR-filtered rack-steer velocity [rad/s] (4.12), (5.3).
        accel_r_rad_s2
            Rack-steer acceleration [rad/s²]: the inertia column, or the
            subtracted inertia term.
        speed_mps
            Vehicle speed ``v`` [m/s], >= 0.

        Returns
        -------
        RoadEstimate
            The estimate after this sample.

        Raises
        ------
        ParameterError
            An input is non-finite, or the speed is negative.
        """
        torque = finite("rack_torque_nm", rack_torque_nm)
        theta = finite("theta_r_sen_rad", theta_r_sen_rad)
        omega = finite("omega_r_rad_s", omega_r_rad_s)
        accel = finite("accel_r_rad_s2", accel_r_rad_s2)
        speed = non_negative("speed_mps", speed_mps)
        p = self.params
        m = self.load_model
        kbar = float(lateral_stiffness(speed, m.a1_m2, m.a2_s2, m.a3_kgm2))
        innovation = 0.0
        if self._exc is None:  # the gate and the load dynamics start at rest here
            self._exc = (theta, 0.0)
            if self._dyn[0] > 0.0:
                dynamics_steady_state(self._dyn_state, theta, speed, self._dyn)
        theta_d = dynamic_steer_step(
            self._dyn_state, theta, speed, self._dyn, p.sample_time_s
        )  # load dynamics
        mean, var, excitation = excitation_step(self._exc[0], self._exc[1], theta, self._exc_pole)
        self._exc = (mean, var)
        fast = speed >= p.min_speed_mps
        if self._align is None:
            self._align = np.array([torque, theta_d])
        torque_a, theta_a = align_step(self._align, torque, theta_d, self._align_pole)  # (4.12l)
        h, y = regression(
            torque_a,
            theta_a,
            omega,
            accel,
            kbar,
            p.initial_inertia_kgm2,
            p.estimate_inertia,
            p.sign_deadband_rad_s,
            tyre_damping_at(speed, self._tyre[0], self._tyre[1], self._tyre[0].shape[0]),
            self._stick,
        )
        y = prefilter_into(h, y, self._prefilter, self._pole)  # runs at every sample
        self._band_left = band_step(
            self._band_left, h[I_DAMPING], excitation, p.band_gain(), p.band_hold_samples()
        )  # (U.7), (U.8)
        in_band = self._band_left == 0.0
        excited = excitation >= p.excitation_threshold_rad and in_band
        updated = fast and excited
        if updated:
            self.kf.H = h.reshape(1, N_STATE)
            self.kf.update(y)  # (4.14)
            innovation = float(self.kf.y[0, 0])
            x_now = self.kf.x[:, 0]
            project_into(x_now, self._lower)  # physical range of M_r, b_r, F_r, Δ_k
            self.kf.x = x_now.reshape(N_STATE, 1)
        if excited or not fast:
            self.kf.predict()  # (4.13); estimate and P held without excitation
        x = self.kf.x[:, 0]
        b_r, f_r, b_t, f_t = p.split_sums(x[I_DAMPING], x[I_FRICTION])  # (4.12t)
        return RoadEstimate(
            inertia_kgm2=float(x[I_INERTIA]),
            damping_nms_per_rad=float(b_r),
            friction_nm=float(f_r),
            tyre_damping_nms_per_rad=float(b_t),
            tyre_friction_nm=float(f_t),
            stiffness_ratio=float(x[I_RATIO]),
            stiffness_ratio_std=float(np.sqrt(self.kf.P[I_RATIO, I_RATIO])),
            lateral_stiffness_nm_per_rad=kbar,
            innovation_nm=innovation,
            updated=bool(updated),
            excitation_rad=float(excitation),
            in_band=bool(in_band),
        )


@njit
def rack_signals(
    time: FloatArray, angle: FloatArray, gamma: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Velocity and acceleration of a sensed rack-steer angle, (4.12), (5.3).

    Parameters
    ----------
    time
        Sample instants [s], strictly increasing (m,).
    angle
        Sensed rack steer ``θ_r,sen`` [rad] (m,).
    gamma
        IIR coefficient ``γ`` [-].

    Returns
    -------
    tuple of numpy.ndarray
        Finite-difference velocity [rad/s] (4.12), its IIR-filtered version
        [rad/s] (5.3), and the acceleration [rad/s²]: the backward difference
        of the filtered velocity, IIR-filtered again.  All start from rest
        (0 at the first sample).
    """
    m = time.shape[0]
    w_fd = np.zeros(m)
    w_iir = np.zeros(m)
    acc = np.zeros(m)
    for k in range(1, m):
        dt = time[k] - time[k - 1]
        w_fd[k] = fd_velocity(angle[k], angle[k - 1], dt)  # (4.12)
        w_iir[k] = iir_lowpass(w_iir[k - 1], w_fd[k], gamma)  # (5.3)
        raw = fd_velocity(w_iir[k], w_iir[k - 1], dt)  # (4.12) second difference
        acc[k] = iir_lowpass(acc[k - 1], raw, gamma)  # (5.3)
    return w_fd, w_iir, acc


def _read_input(data: pd.DataFrame | str | os.PathLike[str]) -> tuple[pd.DataFrame, str | None]:
    """Return the input frame and the file it came from (``None`` for a frame)."""
    if isinstance(data, pd.DataFrame):
        return data, None
    if not isinstance(data, str | os.PathLike):
        raise ParameterError("df", f"must be a pandas DataFrame or a CSV path, got {type(data)}")
    path = os.fspath(data)
    if not os.path.isfile(path):
        raise ConfigFileError(path, "CSV file not found")
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ConfigFileError(path, f"malformed CSV ({exc})") from None
    return frame, path


def _validated_columns(frame: pd.DataFrame) -> dict[str, FloatArray]:
    """Check the input columns and return them as float arrays.

    Raises
    ------
    ParameterError
        Naming the column: missing, not numeric, non-finite, too short,
        time not strictly increasing, or negative speed.
    """
    for col in INPUT_COLUMNS:
        if col not in frame.columns:
            raise ParameterError(col, f"missing column; required: {', '.join(INPUT_COLUMNS)}")
    if len(frame) < 2:
        raise ParameterError(INPUT_COLUMNS[0], f"need at least 2 samples, got {len(frame)}")
    cols: dict[str, FloatArray] = {}
    for col in INPUT_COLUMNS:
        try:
            arr = pd.to_numeric(frame[col], errors="raise").to_numpy(dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ParameterError(col, f"must be numeric ({exc})") from None
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ParameterError(
                col, f"must be finite everywhere; row {int(bad[0])} is {arr[bad[0]]}"
            )
        cols[col] = arr
    steps = np.diff(cols["time_s"])
    if np.any(steps <= 0.0):
        row = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise ParameterError("time_s", f"must be strictly increasing; row {row} does not advance")
    if np.any(cols["speed_mps"] < 0.0):
        row = int(np.flatnonzero(cols["speed_mps"] < 0.0)[0])
        raise ParameterError("speed_mps", f"must be >= 0; row {row} is {cols['speed_mps'][row]}")
    return cols


def estimate_offline(
    df: pd.DataFrame | str | os.PathLike[str],
    *,
    params: EstimatorParams | None = None,
    load_model: LateralLoadModel | None = None,
    sensor: SensorParams | None = None,
    engine: Literal["filterpy", "numba"] = "filterpy",
) -> pd.DataFrame:
    """Run the road estimator over a logged drive.

    Parameters
    ----------
    df
        A DataFrame, or the path of a CSV file, with the columns
        :data:`INPUT_COLUMNS`: ``time_s`` [s] (strictly increasing),
        ``rack_torque_nm`` (rack steer, ``G_r T_m,r``) [N·m], ``rack_angle_rad``
        (sensed rack steer) [rad], ``speed_mps`` [m/s] (>= 0).  Everything is
        validated before any work.
    params
        Filter design; its ``sample_time_s`` is replaced by the median sample
        step of the log (it scales the Table 1 walk variances).
    load_model
        Nominal lateral load model; the default vehicle if omitted.
    sensor
        Supplies the IIR coefficient ``γ`` and, with the log's sample step,
        the stick band's quantum (:meth:`EstimatorParams.stick_band`, its
        resolution the logged angle's); :class:`SensorParams` defaults.
    engine
        ``"filterpy"``: the reference :class:`RoadEstimator`;
        ``"numba"``: the compiled :func:`kalman_batch` (same numbers to
        round-off, much faster on long logs).

    Returns
    -------
    pandas.DataFrame
        One row per sample: ``time_s``, ``speed_mps``, ``rack_angle_rad``,
        ``omega_iir_rad_s``, ``accel_rad_s2``, ``lateral_stiffness_nm_per_rad``,
        ``inertia_kgm2``, ``damping_nms_per_rad``, ``friction_nm`` (the rack's),
        ``tyre_damping_nms_per_rad``, ``tyre_friction_nm`` (the tyre's, (4.12t)),
        ``stiffness_ratio``, ``stiffness_ratio_std``, ``stiffness_nm_per_rad``
        (``Δ̂_k K̄_r``), ``innovation_nm``, ``updated`` and ``excitation_rad``
        (the gate's measure, :func:`excitation_step`).

    Raises
    ------
    ParameterError
        A bad DataFrame (naming the column) or argument.
    ConfigFileError
        A missing or malformed CSV file, or bad content in it (naming the
        column).
    """
    if engine not in ("filterpy", "numba"):
        raise ParameterError("engine", f"must be 'filterpy' or 'numba', got {engine!r}")
    frame, path = _read_input(df)
    try:
        cols = _validated_columns(frame)
    except ParameterError as exc:
        if path is None:
            raise
        raise ConfigFileError(path, f"column '{exc.field}': {exc}") from None
    t = cols["time_s"]
    dt = float(np.median(np.diff(t)))
    base = EstimatorParams() if params is None else params
    p = replace(base, sample_time_s=in_range("time_s", dt, 0.0, 1.0, low_open=True))
    model = LateralLoadModel.from_vehicle() if load_model is None else load_model
    sens = SensorParams() if sensor is None else sensor
    sens = replace(sens, sample_time_s=dt)  # the log's step: the sensor's update period
    angle = cols["rack_angle_rad"]
    torque = cols["rack_torque_nm"]
    speed = cols["speed_mps"]
    _, omega, accel = rack_signals(t, angle, sens.iir_gamma)
    excitation = excitation_series(angle, p.excitation_pole())
    signals = (torque, angle, omega, accel, speed)
    if engine == "filterpy":
        states, ratio_std, kbar, innov, updated = _offline_filterpy(p, model, sens, *signals)
    else:
        states, ratio_std, kbar, innov, updated = _offline_numba(
            p, model, sens, excitation, *signals
        )
    b_r, f_r, b_t, f_t = p.split_sums(states[:, I_DAMPING], states[:, I_FRICTION])  # (4.12t)
    return pd.DataFrame(
        {
            "time_s": t,
            "speed_mps": speed,
            "rack_angle_rad": angle,
            "omega_iir_rad_s": omega,
            "accel_rad_s2": accel,
            "lateral_stiffness_nm_per_rad": kbar,
            "inertia_kgm2": states[:, I_INERTIA],
            "damping_nms_per_rad": b_r,
            "friction_nm": f_r,
            "tyre_damping_nms_per_rad": b_t,
            "tyre_friction_nm": f_t,
            "stiffness_ratio": states[:, I_RATIO],
            "stiffness_ratio_std": ratio_std,
            "stiffness_nm_per_rad": states[:, I_RATIO] * kbar,
            "innovation_nm": innov,
            "updated": np.asarray(updated, dtype=bool),
            "excitation_rad": excitation,
        }
    )


def _offline_filterpy(
    p: EstimatorParams,
    model: LateralLoadModel,
    sensor: SensorParams,
    torque: np.ndarray,
    angle: np.ndarray,
    omega: np.ndarray,
    accel: np.ndarray,
    speed: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`estimate_offline` through the reference :class:`RoadEstimator`, sample by sample.

    Returns the states, the ratio's standard deviation, ``K̄_r``, the
    innovation and the updated flag per sample.
    """
    m = torque.shape[0]
    est = RoadEstimator(p, model, sensor=sensor)
    states = np.empty((m, N_STATE))
    ratio_std = np.empty(m)
    kbar = np.empty(m)
    innov = np.zeros(m)
    updated = np.zeros(m, dtype=bool)
    for k in range(m):
        e = est.update(torque[k], angle[k], omega[k], accel[k], speed[k])
        states[k] = est.state  # the filter's states: the damping and friction sums (4.12t)
        ratio_std[k] = e.stiffness_ratio_std
        kbar[k] = e.lateral_stiffness_nm_per_rad
        innov[k] = e.innovation_nm
        updated[k] = e.updated
    return states, ratio_std, kbar, innov, updated


def _offline_numba(
    p: EstimatorParams,
    model: LateralLoadModel,
    sensor: SensorParams,
    excitation: np.ndarray,
    torque: np.ndarray,
    angle: np.ndarray,
    omega: np.ndarray,
    accel: np.ndarray,
    speed: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`estimate_offline` through the compiled rows and :func:`kalman_batch_gated`.

    Returns what :func:`_offline_filterpy` does, equal to round-off.
    """
    theta_d = dynamic_steer_series(angle, speed, model.dynamics_array(), p.sample_time_s)
    band, pole = p.rack_sensor_terms(sensor)
    torque_a, theta_a = align_series(torque, theta_d, pole)  # (4.12l)
    hs, ys, updated, kbar = regression_rows(
        torque_a,
        theta_a,
        omega,
        accel,
        speed,
        model.a1_m2,
        model.a2_s2,
        model.a3_kgm2,
        p.initial_inertia_kgm2,
        p.estimate_inertia,
        p.sign_deadband_rad_s,
        band,
        p.min_speed_mps,
        *model.tyre_damping_table(),
    )
    hs, ys = prefilter_rows(hs, ys, p.prefilter_pole())
    x0 = p.initial_state()
    out_of_band = band_series(
        np.ascontiguousarray(hs[:, I_DAMPING]), excitation, p.band_gain(), p.band_hold_samples()
    )  # (U.7), (U.8)
    held = (speed >= p.min_speed_mps) & ((excitation < p.excitation_threshold_rad) | out_of_band)
    updated = updated & ~held
    states, pdiag, _, _ = kalman_batch_gated(
        x0,
        p.initial_covariance(),
        hs,
        ys,
        updated,
        held,
        p.process_variances(),
        p.measurement_variance_nm2,
        p.lower_bounds(),
    )
    prior = np.vstack([x0, states[:-1]])
    innov = np.where(updated, ys - np.einsum("ij,ij->i", hs, prior), 0.0)
    ratio_std = np.sqrt(pdiag[:, I_RATIO])
    return states, ratio_std, kbar, innov, updated


@njit
def kalman_step_inplace(
    x: FloatArray,
    P: FloatArray,
    h_row: FloatArray,
    y: float,
    q_diag: FloatArray,
    r: float,
    work: FloatArray,
) -> None:
    """:func:`kalman_step` without allocations: ``x`` and ``P`` are updated in place.

    Parameters
    ----------
    x, P, h_row, y, q_diag, r
        As :func:`kalman_step`.
    work
        Scratch array of shape ``(n + 2, n)`` (row ``n`` is used).

    Notes
    -----
    For the optimal gain of a single measurement the Joseph form
    ``(I − K H) P (I − K H)^T + K R_2 K^T`` equals ``P − S K K^T`` exactly
    (``K^T H = 1 − R_2/S``), so the symmetric rank-one downdate is used: the
    same covariance as filterpy's Joseph form up to rounding, for the hot loop.
    """
    n = x.shape[0]
    gain = work[n]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * h_row[j]
        gain[i] = acc  # P H
    s = r
    resid = y
    for i in range(n):
        s += h_row[i] * gain[i]
        resid -= h_row[i] * x[i]
    si = 1.0 / s
    for i in range(n):
        gain[i] *= si  # K (4.14)
        x[i] += gain[i] * resid  # (4.14)
    for i in range(n):
        for j in range(i, n):
            v = P[i, j] - s * gain[i] * gain[j]  # (4.14) P − S K K^T
            P[i, j] = v
            P[j, i] = v
        P[i, i] += q_diag[i]  # (4.13)


@njit
def kalman_step_decoupled(
    x: FloatArray, P: FloatArray, h_row: FloatArray, y: float, q_diag: FloatArray, r: float
) -> None:
    """:func:`kalman_step_inplace` for the default filter: zero inertia column.

    With ``H[0] = 0`` and diagonal ``P0`` and ``Q``, ``M_r`` never couples to
    the other states, so the update is the 3-state one on ``(b_r, F_r, Δ_k)``
    — written out with scalars for the 1 kHz loop — plus the random walk of
    ``P[0, 0]``.  A test checks it against :func:`kalman_step` on 4 states.
    """
    h1, h2, h3 = h_row[1], h_row[2], h_row[3]
    p11, p12, p13 = P[1, 1], P[1, 2], P[1, 3]
    p22, p23, p33 = P[2, 2], P[2, 3], P[3, 3]
    g1 = p11 * h1 + p12 * h2 + p13 * h3  # P H
    g2 = p12 * h1 + p22 * h2 + p23 * h3
    g3 = p13 * h1 + p23 * h2 + p33 * h3
    s = r + h1 * g1 + h2 * g2 + h3 * g3
    resid = y - h1 * x[1] - h2 * x[2] - h3 * x[3]
    si = 1.0 / s
    k1, k2, k3 = g1 * si, g2 * si, g3 * si  # K (4.14)
    x[1] += k1 * resid  # (4.14)
    x[2] += k2 * resid
    x[3] += k3 * resid
    # (4.14) P − S K K^T (= the Joseph form for the optimal gain), then (4.13) + R_1
    P[1, 1] = p11 - s * k1 * k1 + q_diag[1]
    P[2, 2] = p22 - s * k2 * k2 + q_diag[2]
    P[3, 3] = p33 - s * k3 * k3 + q_diag[3]
    v12 = p12 - s * k1 * k2
    v13 = p13 - s * k1 * k3
    v23 = p23 - s * k2 * k3
    P[1, 2] = v12
    P[2, 1] = v12
    P[1, 3] = v13
    P[3, 1] = v13
    P[2, 3] = v23
    P[3, 2] = v23
    P[0, 0] += q_diag[0]  # (4.13) M_r: random walk only
