"""Fig. 6.1 as a table: the maximum passive damping and the effective damping against γ.

For the artificial steering model linearised at a speed (6.4) on the Table 2
plant and sensor, each candidate γ of (6.6) gets: whether the model itself
is passive (5.33a, corrected 5.35), the largest damping ``B_m`` that keeps it
passive with its friction and stiffness (:func:`max_passive_damping`), the
effective damping (6.5) of that largest damping, and the effective damping
of the model's own ``B_m``.  The update (:mod:`sbw_eval.stack.update`)
chooses, among the passive candidates, the γ with the largest effective
damping of the maximum passive damping (``gamma_rule = "capacity"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sbw_eval.stack.passivity import (
    GAMMA_SET,
    MotionBounds,
    analyze,
    effective_damping,
    max_passive_damping,
    select_gamma,
)
from sbw_eval.stack.plant import HandWheelParams
from sbw_eval.stack.sensors import SensorParams
from sbw_eval.stack.steering_model import ArtificialSteeringModel, RenderingCoefficients
from sbw_eval.validation import in_range


@dataclass(frozen=True)
class GammaRow:
    """One candidate γ of the map.

    Attributes
    ----------
    gamma
        IIR coefficient [-].
    passive
        The linearised model is passive at this γ.
    max_passive_damping_nms_per_rad
        Largest ``B_m`` passive at this γ with the model's ``F_m, k_f, K_m``
        [N·m·s/rad] (negative: friction and stiffness alone are active).
    effective_damping
        (6.5) of that largest damping [N·m·s/rad] (0 where it is negative).
    model_effective_damping
        (6.5) of the model's own ``B_m`` [N·m·s/rad].
    selected
        The update's choice (:func:`select_gamma`, ``capacity`` rule).
    """

    gamma: float
    passive: bool
    max_passive_damping_nms_per_rad: float
    effective_damping: float
    model_effective_damping: float
    selected: bool

    def to_dict(self) -> dict[str, Any]:
        """The JSON contract of ``sbw-eval gamma-map --json`` (one list entry)."""
        return {
            "gamma": self.gamma,
            "passive": self.passive,
            "max_passive_damping_nms_per_rad": self.max_passive_damping_nms_per_rad,
            "effective_damping": self.effective_damping,
            "model_effective_damping": self.model_effective_damping,
            "selected": self.selected,
        }


def gamma_map(
    speed_kph: float,
    bounds: MotionBounds | None = None,
    plant: HandWheelParams | None = None,
    sensor: SensorParams | None = None,
    coeffs: RenderingCoefficients | None = None,
) -> list[GammaRow]:
    """The map of Fig. 6.1 for the shipped steering model at one speed.

    Parameters
    ----------
    speed_kph
        Speed the model is linearised at (6.4) [km/h], 0 … 250.  The update
        itself analyses the model at 10 km/h, where its damping and friction
        peak (6.2).
    bounds
        Motion bounds of ``E_F`` (:class:`MotionBounds` defaults).
    plant, sensor
        Hand-wheel plant and sensor (Table 2 defaults).
    coeffs
        Rendering coefficients to map instead of the linearised model.

    Returns
    -------
    list of GammaRow
        One row per γ of (6.6), ascending.
    """
    v = in_range("speed_kph", speed_kph, 0.0, 250.0)
    c = coeffs if coeffs is not None else ArtificialSteeringModel().linearize(v)
    s = sensor if sensor is not None else SensorParams()
    chosen = select_gamma(c, plant, s, bounds).gamma
    rows = []
    for g in GAMMA_SET:
        b_max = max_passive_damping(c, g, plant, s, bounds)
        rows.append(
            GammaRow(
                gamma=g,
                passive=analyze(c, g, plant, s, bounds).passive,
                max_passive_damping_nms_per_rad=b_max,
                effective_damping=effective_damping(max(b_max, 0.0), g, s.sample_time_s),
                model_effective_damping=effective_damping(c.b_m, g, s.sample_time_s),
                selected=g == chosen,
            )
        )
    return rows


def gamma_map_figure(rows: list[GammaRow], path: str | Path, speed_kph: float) -> Path:
    """Plot the maximum passive damping and the effective damping against γ (Fig. 6.1)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [r.gamma for r in rows]
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.plot(g, [r.max_passive_damping_nms_per_rad for r in rows], "o-", label="max passive $B_m$")
    ax2 = ax.twinx()
    ax2.plot(g, [r.effective_damping for r in rows], "s--", color="C1", label="effective (6.5)")
    for r in rows:
        if r.selected:
            ax.axvline(r.gamma, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("IIR coefficient γ [-]")
    ax.set_ylabel("max passive damping [N·m·s/rad]")
    ax2.set_ylabel("its effective damping [N·m·s/rad]")
    ax.set_title(f"Maximum passive damping against γ, {speed_kph:g} km/h (Fig. 6.1)")
    ax.grid(True, alpha=0.3)
    lines = ax.get_lines()[:1] + ax2.get_lines()[:1]
    ax.legend(lines, [str(x.get_label()) for x in lines], loc="lower center", fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


SENSITIVITY_ACCELS_RAD_S2 = (5.0, 10.0, 20.0, 50.0)
"""Acceleration bounds of ``E_F`` the sensitivity table tries [rad/s²] (10: the default)."""


def gamma_sensitivity(
    speed_kph: float = 80.0,
    accels_rad_s2: tuple[float, ...] = SENSITIVITY_ACCELS_RAD_S2,
    max_rate_rad_s: float | None = None,
) -> list[dict[str, Any]]:
    """The γ the update picks against the ``E_F`` acceleration bound (docs/gamma-bounds.md).

    Parameters
    ----------
    speed_kph
        Speed of the map (:func:`gamma_map`) [km/h].
    accels_rad_s2
        Acceleration bounds [rad/s²], each > 0.
    max_rate_rad_s
        Rate bound [rad/s]; :class:`MotionBounds`'s default when ``None``.

    Returns
    -------
    list of dict
        Per bound: ``max_accel_rad_s2``, ``max_rate_rad_s``, the selected
        ``gamma``, its ``max_passive_damping_nms_per_rad`` and
        ``effective_damping`` [N·m·s/rad], and ``e_f_rad_s`` (5.28) at it.
    """
    from sbw_eval.stack.passivity import filter_energy_term

    rate = MotionBounds().max_rate_rad_s if max_rate_rad_s is None else max_rate_rad_s
    out = []
    for acc in accels_rad_s2:
        bounds = MotionBounds(max_rate_rad_s=rate, max_accel_rad_s2=acc)
        rows = gamma_map(speed_kph, bounds)
        sel = next(r for r in rows if r.selected)
        out.append(
            {
                "speed_kph": float(speed_kph),
                "max_accel_rad_s2": float(acc),
                "max_rate_rad_s": float(rate),
                "gamma": sel.gamma,
                "max_passive_damping_nms_per_rad": sel.max_passive_damping_nms_per_rad,
                "effective_damping": sel.effective_damping,
                "e_f_rad_s": filter_energy_term(sel.gamma, 1e-3, bounds),
            }
        )
    return out


def weave_envelope(speeds_kph: tuple[float, ...], frequency_hz: float) -> list[dict[str, float]]:
    """Peak hand-wheel rate and acceleration of the studies' weave (0.3 g on dry).

    ``A ω`` and ``A ω²`` of the sinusoid ``A sin ωt`` with the amplitude of
    :func:`sbw_eval.studies.road_estimate.weave_amplitude_rad` [rad/s], [rad/s²].
    """
    import math

    from sbw_eval.studies.road_estimate import weave_amplitude_rad

    w = 2.0 * math.pi * in_range("frequency_hz", frequency_hz, 0.0, 10.0, low_open=True)
    rows = []
    for v in speeds_kph:
        amp = weave_amplitude_rad(in_range("speed_kph", v, 1.0, 250.0) / 3.6)
        rows.append(
            {
                "speed_kph": float(v),
                "frequency_hz": float(frequency_hz),
                "amplitude_rad": amp,
                "peak_rate_rad_s": amp * w,
                "peak_accel_rad_s2": amp * w * w,
            }
        )
    return rows
