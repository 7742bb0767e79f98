"""Neuromuscular arm: turns a desired hand-wheel angle into torque against the feel.

``T = T_feel + K_arm (θ_des(t − τ) − θ) − B_arm θ̇``: the arm holds against
the torque it feels (the last motor torque, an internal model of the wheel's
feel), pulls towards the desired angle with a stiffness and a damping, and
sees the desired angle through a reflex delay ``τ`` (a whole number of
decisions).  Defaults are those of a relaxed two-handed grip (stiffness
3–10 N·m/rad and 0.1–0.3 s reflex delays are reported for steering arms,
e.g. Pick & Cole 2008, Vehicle System Dynamics 46).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from sbw_eval.validation import in_range, non_negative, positive


@dataclass(frozen=True, kw_only=True)
class ArmParams:
    """Arm impedance.

    Attributes
    ----------
    stiffness_nm_per_rad
        ``K_arm`` [N·m/rad], > 0.
    damping_nms_per_rad
        ``B_arm`` [N·m·s/rad], ≥ 0.
    reflex_delay_s
        ``τ`` [s], 0 … 0.5.
    feel_compensation
        Share of the felt torque the arm holds against [-], 0 … 1.
    feel_time_constant_s
        Low-pass time constant of the felt torque the arm holds against [s],
        0 … 2.  Drivers anticipate the slowly varying feel (the centring
        torque of a held curve), not its fast part: compensating the
        instantaneous torque one decision late cancels the rendered damping
        with a delay and makes fast transients oscillate.
    """

    stiffness_nm_per_rad: float = 6.0
    damping_nms_per_rad: float = 0.15
    reflex_delay_s: float = 0.1
    feel_compensation: float = 1.0
    feel_time_constant_s: float = 0.2

    def __post_init__(self) -> None:
        positive("stiffness_nm_per_rad", self.stiffness_nm_per_rad)
        non_negative("damping_nms_per_rad", self.damping_nms_per_rad)
        in_range("reflex_delay_s", self.reflex_delay_s, 0.0, 0.5)
        in_range("feel_compensation", self.feel_compensation, 0.0, 1.0)
        in_range("feel_time_constant_s", self.feel_time_constant_s, 0.0, 2.0)


class Arm:
    """Stateful arm: a delay line of desired angles plus the impedance law."""

    def __init__(self, params: ArmParams | None = None, decision_dt_s: float = 0.02) -> None:
        self.params = params if params is not None else ArmParams()
        self.dt_s = positive("decision_dt_s", decision_dt_s)
        self.delay_steps = round(self.params.reflex_delay_s / self.dt_s)
        self.feel_gain = self.dt_s / (self.params.feel_time_constant_s + self.dt_s)
        self.reset()

    def reset(self) -> None:
        """Forget the delayed commands."""
        self.line: deque[float] = deque([0.0] * self.delay_steps)
        self.felt_nm: float | None = None

    def torque_nm(
        self, desired_rad: float, angle_rad: float, rate_rad_s: float, felt_nm: float
    ) -> float:
        """Arm torque for a desired angle [N·m] (the desired angle enters the delay line)."""
        self.line.append(desired_rad)
        target = self.line.popleft()
        if self.felt_nm is None:
            self.felt_nm = felt_nm
        self.felt_nm += self.feel_gain * (felt_nm - self.felt_nm)
        p = self.params
        return (
            p.feel_compensation * self.felt_nm
            + p.stiffness_nm_per_rad * (target - angle_rad)
            - p.damping_nms_per_rad * rate_rad_s
        )
