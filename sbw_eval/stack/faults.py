"""Sensor and actuator faults of the whole-vehicle 1 kHz loop (reliability studies).

The nominal loop senses both angles every sample with the nominal sensors
(5.1a, 5.2b, 5.3 and 4.11, 4.12) and applies the commanded motor torques
exactly.  A :class:`Faults` set degrades that, per scenario:

* :class:`SensorFault`, once for the hand-wheel angle sensor and once for
  the rack-position sensor: a coarser resolution, a slower sensor (updates
  every ``period_samples`` kernel samples, held in between), white noise, a
  constant bias, a transport delay, lost updates and a sensor stuck from a
  given time;
* :class:`ActuatorFault`: saturation and slew-rate limit of the hand-wheel
  motor, and loss of the rack motor.

Kernel semantics (:func:`sbw_eval.stack.kernel.run_sbw`), per sensor, at
absolute sample ``h`` (counted from :func:`~sbw_eval.stack.kernel.init_state`)
with sample time ``T``:

* an *update instant* is every ``h`` with ``h mod N = 0`` (``N`` =
  ``period_samples``).  There the measured angle is
  ``θ_sen = Δ · floor((θ((h−d)T) + b + n[h]) / Δ + 1/2)`` (5.1a) with the
  delay ``d``, bias ``b`` and the noise draw ``n[h]``; the velocity is the
  backward difference over the time since the last received update
  (``N T`` without dropouts) (5.2b) and its IIR filter (5.3) advances once
  per update, i.e. the whole chain runs at ``1/(N T)``.  Between update
  instants the angle, the filtered velocity (and the rack's acceleration
  estimate) are held.  Before ``h = d`` the delayed angle is the initial one
  (the wheel was held at rest).
* a *dropped* update (``dropout[h] = 1`` at an update instant) is not
  received: everything stays held, and the next received update
  differentiates over the whole gap.
* with ``from_s`` set, the resolution and period faults act from the sample
  ``round(from_s / T)`` on; before it the sensor is the nominal one (its
  resolution, an update every sample).  The hand-wheel update then uses
  the nominal sensor's γ tables before that sample and the degraded one's
  after it, so γ can change at the switch;
* from the sample ``round(stuck_at_s / T)`` on, the sensor reports its last
  output for ever: the angle freezes, and the velocity chain, fed a
  constant angle, decays to zero at the update rate.

Actuators: the hand-wheel motor torque is the feel controller's command
clipped to ``±torque_limit_nm``, then moved towards it by at most
``rate_limit_nm_per_s · T`` per sample.  From the sample
``round(rack_motor_lost_at_s / T)`` on the rack motor delivers no torque;
the rack moves under the tyre load against its friction and damping only.
The controllers are not told: the road estimator and the rack-force
baseline keep using the commanded rack torque.  The ``O_TMOT`` and
``O_RK_TM`` outputs are the delivered torques.

Noise and dropouts are random, the kernel is not: :meth:`Faults.sequences`
(or, decision by decision, :meth:`Faults.stream`) draws them up front from
``numpy.random.default_rng`` seeded by :attr:`Faults.seed` and fed to the
kernel as per-sample input columns.  Each of the four sequences has its own
spawned generator, so a sequence does not depend on the others' settings,
and drawing in chunks gives the same numbers as drawing all at once.

The passivity-based update (6.2–6.6) of the proposed controller is told
the hand-wheel sensor actually fitted: its γ tables and margins use the
degraded resolution ``Δ`` and period ``N T``
(:meth:`sbw_eval.stack.simulate.SbwConfig.update_sensor`).  The
fixed-parameter controllers keep their nominal design (ρ = 1 and the γ the
update picks for the nominal sensor); their reported margins are those of
that design on the fitted sensor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sbw_eval.errors import ParameterError
from sbw_eval.validation import in_range, positive, positive_int

MAX_DELAY_SAMPLES = 50
"""Longest sensor delay [samples] (the kernel's ring buffers hold this many past angles)."""
MAX_PERIOD_SAMPLES = 100
"""Slowest sensor: one update every this many kernel samples (10 Hz at 1 kHz) [samples]."""
N_SEQUENCES = 4
"""Per-sample random sequences: hand-wheel noise, hand-wheel dropout, rack noise, rack dropout."""
HW_NOISE, HW_DROPOUT, RK_NOISE, RK_DROPOUT = range(N_SEQUENCES)
"""Columns of :meth:`Faults.sequences`."""


def _optional_time(name: str, value: float | None) -> None:
    if value is not None:
        in_range(name, value, 0.0, 24 * 3600.0)


@dataclass(frozen=True, kw_only=True)
class SensorFault:
    """Degradation of one angle sensor (hand wheel or rack); defaults are no fault.

    Attributes
    ----------
    resolution_rad
        Quantization step ``Δ`` [rad], in (0, 0.2]; ``None`` keeps the
        nominal sensor's.
    period_samples
        The sensor updates every this many kernel samples [-], 1 … 100 (5
        at 1 kHz: a 200 Hz sensor); the finite-difference velocity then
        spans ``period_samples · T``.
    noise_std_rad
        Standard deviation of white noise added before quantization at
        each update [rad], in [0, 0.2].
    bias_rad
        Constant offset added before quantization [rad], in [-π/2, π/2].
    delay_samples
        Transport delay of the true angle [samples], 0 … 50.
    dropout_probability
        Probability that an update is lost (all outputs held) [-], in [0, 1].
    stuck_at_s
        Time from which the output freezes at its last value [s]; ``None``
        for never.
    from_s
        Time from which ``resolution_rad`` and ``period_samples`` apply [s]:
        the chain switches from the nominal sensor to the degraded one (a
        fallback to an auxiliary sensor); ``None``: from the start.  The
        other faults act from the start.  For the hand-wheel sensor the
        update switches its γ tables and margins at the same sample.
    """

    resolution_rad: float | None = None
    period_samples: int = 1
    noise_std_rad: float = 0.0
    bias_rad: float = 0.0
    delay_samples: int = 0
    dropout_probability: float = 0.0
    stuck_at_s: float | None = None
    from_s: float | None = None

    def __post_init__(self) -> None:
        if self.resolution_rad is not None:
            in_range("resolution_rad", self.resolution_rad, 0.0, 0.2, low_open=True)
        positive_int("period_samples", self.period_samples, 1, MAX_PERIOD_SAMPLES)
        in_range("noise_std_rad", self.noise_std_rad, 0.0, 0.2)
        in_range("bias_rad", self.bias_rad, -0.5 * np.pi, 0.5 * np.pi)
        positive_int("delay_samples", self.delay_samples, 0, MAX_DELAY_SAMPLES)
        in_range("dropout_probability", self.dropout_probability, 0.0, 1.0)
        _optional_time("stuck_at_s", self.stuck_at_s)
        _optional_time("from_s", self.from_s)

    @property
    def is_nominal(self) -> bool:
        """Whether no fault parameter is set."""
        return self == SensorFault()

    @property
    def switches(self) -> bool:
        """Whether the resolution or period fault starts after the run has begun."""
        degraded = self.resolution_rad is not None or self.period_samples != 1
        return degraded and self.from_s is not None and self.from_s > 0.0


@dataclass(frozen=True, kw_only=True)
class ActuatorFault:
    """Degradation of the two motors; defaults are no fault.

    Attributes
    ----------
    torque_limit_nm
        Saturation of the hand-wheel motor torque [N·m], > 0; ``None`` for
        none.
    rate_limit_nm_per_s
        Slew-rate limit of the hand-wheel motor torque [N·m/s], > 0;
        ``None`` for none.
    rack_motor_lost_at_s
        Time from which the rack motor delivers no torque [s]; ``None`` for
        never.
    """

    torque_limit_nm: float | None = None
    rate_limit_nm_per_s: float | None = None
    rack_motor_lost_at_s: float | None = None

    def __post_init__(self) -> None:
        if self.torque_limit_nm is not None:
            in_range("torque_limit_nm", self.torque_limit_nm, 0.0, 1e3, low_open=True)
        if self.rate_limit_nm_per_s is not None:
            in_range("rate_limit_nm_per_s", self.rate_limit_nm_per_s, 0.0, 1e9, low_open=True)
        _optional_time("rack_motor_lost_at_s", self.rack_motor_lost_at_s)

    @property
    def is_nominal(self) -> bool:
        """Whether no fault parameter is set."""
        return self == ActuatorFault()


class FaultStream:
    """The per-sample noise and dropout draws of one run, drawn chunk by chunk.

    Built by :meth:`Faults.stream`; consecutive :meth:`draw` calls continue
    the same sequences (``draw(a)`` then ``draw(b)`` equals ``draw(a + b)``).
    """

    def __init__(self, faults: Faults, generators: Sequence[np.random.Generator]) -> None:
        self.faults = faults
        self._rngs = list(generators)

    def draw(self, n_samples: int) -> np.ndarray:
        """The next ``n_samples`` draws.

        Returns
        -------
        numpy.ndarray
            ``(n_samples, 4)``: hand-wheel noise [rad], hand-wheel dropout
            flag (1 = update lost), rack noise [rad], rack dropout flag
            (columns :data:`HW_NOISE` … :data:`RK_DROPOUT`).  A sequence
            whose fault is off is zeros and consumes no draws.
        """
        n = positive_int("n_samples", n_samples, 0)
        out = np.zeros((n, N_SEQUENCES))
        sensors = (self.faults.hand_wheel_sensor, self.faults.rack_sensor)
        for i, sensor in enumerate(sensors):
            noise_rng, drop_rng = self._rngs[2 * i], self._rngs[2 * i + 1]
            if sensor.noise_std_rad > 0.0:
                out[:, 2 * i] = sensor.noise_std_rad * noise_rng.standard_normal(n)
            if sensor.dropout_probability > 0.0:
                out[:, 2 * i + 1] = drop_rng.random(n) < sensor.dropout_probability
        return out


@dataclass(frozen=True, kw_only=True)
class Faults:
    """All faults of one scenario; the default is the nominal vehicle.

    Attributes
    ----------
    hand_wheel_sensor
        Fault of the hand-wheel angle sensor.
    rack_sensor
        Fault of the rack-position sensor.
    actuators
        Faults of the hand-wheel and rack motors.
    seed
        Seed of the noise and dropout draws, 0 … 2⁶³−1.
    """

    hand_wheel_sensor: SensorFault = field(default_factory=SensorFault)
    rack_sensor: SensorFault = field(default_factory=SensorFault)
    actuators: ActuatorFault = field(default_factory=ActuatorFault)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("hand_wheel_sensor", "rack_sensor"):
            if not isinstance(getattr(self, name), SensorFault):
                raise ParameterError(name, "must be a SensorFault")
        if not isinstance(self.actuators, ActuatorFault):
            raise ParameterError("actuators", "must be an ActuatorFault")
        positive_int("seed", self.seed, 0, 2**63 - 1)

    @property
    def is_nominal(self) -> bool:
        """Whether no fault is set (the seed does not matter then)."""
        return (
            self.hand_wheel_sensor.is_nominal
            and self.rack_sensor.is_nominal
            and self.actuators.is_nominal
        )

    @property
    def is_random(self) -> bool:
        """Whether any sensor has noise or dropouts (the input columns are not all zero)."""
        return any(
            s.noise_std_rad > 0.0 or s.dropout_probability > 0.0
            for s in (self.hand_wheel_sensor, self.rack_sensor)
        )

    def stream(self, episode_seed: int | None = None) -> FaultStream:
        """Generators of the noise and dropout draws, for drawing chunk by chunk.

        Parameters
        ----------
        episode_seed
            Combined with :attr:`seed` (an environment's reset seed); ``None``
            uses :attr:`seed` alone.
        """
        if episode_seed is None:
            rng = np.random.default_rng(self.seed)
        else:
            positive_int("episode_seed", episode_seed, 0, 2**63 - 1)
            rng = np.random.default_rng([self.seed, episode_seed])
        return FaultStream(self, rng.spawn(N_SEQUENCES))

    def sequences(self, n_samples: int, episode_seed: int | None = None) -> np.ndarray:
        """All per-sample draws of a run of ``n_samples`` samples (see :meth:`FaultStream.draw`)."""
        return self.stream(episode_seed).draw(n_samples)


def sample_index(time_s: float | None, sample_time_s: float) -> float:
    """Sample from which a timed fault acts, ``round(t / T)``, or -1 for never."""
    positive("sample_time_s", sample_time_s)
    return -1.0 if time_s is None else float(round(time_s / sample_time_s))
