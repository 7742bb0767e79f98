"""The rack-loop grid with the excitation gate off and on, and the update held by the verdict.

:mod:`sbw_eval.studies.rack_loop_grid` judges and runs each rack-sensor
configuration; here each point runs in three variants of the parameter update:

* ``before`` — the excitation gate off (threshold 0: the estimator and the
  update as they were before the gate);
* ``gate`` — the gate on (:class:`sbw_eval.stack.estimator.EstimatorParams`);
* ``gate+hold`` — the gate on, and the update held at ρ = 1 where the
  rack-loop analysis calls the configuration unstable before the run
  (:func:`scenarios.adapters.hold_if_unstable`, what every scenario run does).

``python -m sbw_eval.studies.gate_grid`` prints the issue's grid (250 Hz rack
sensor, 0.05/0.1/0.2 deg, 20–40 km/h, dry/wet, proposed) as a table.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import pandas as pd

from sbw_eval.stack.rack_loop import UNSTABLE, RackLoopDesign, analyze_rack_loop
from sbw_eval.stack.simulate import SbwConfig
from sbw_eval.studies.rack_loop_grid import GridPoint, run_grid

VARIANTS = ("before", "gate", "gate+hold")
"""The update variants of :class:`GatePoint`."""


@dataclass(frozen=True, kw_only=True)
class GatePoint(GridPoint):
    """A grid point run with one of :data:`VARIANTS` of the update."""

    variant: str = "gate"

    def config(self) -> SbwConfig:
        """The grid point's configuration with the variant's gate and hold."""
        config = super().config()
        if self.variant == "before":
            est = replace(config.estimator, excitation_threshold_rad=0.0)
            return replace(config, estimator=est)
        if self.variant == "gate+hold":
            res = analyze_rack_loop(RackLoopDesign.from_config(config), self.speed_kph / 3.6)
            if res.verdict == UNSTABLE:
                return replace(config, update=replace(config.update, hold=True))
        return config


def gate_grid(
    resolutions_deg: tuple[float, ...] = (0.05, 0.1, 0.2),
    speeds_kph: tuple[float, ...] = (20.0, 25.0, 30.0, 35.0, 40.0),
    surfaces: tuple[str, ...] = ("dry", "wet"),
    rate_hz: int = 250,
    scheduled: bool = False,
    duration_s: float = 8.0,
) -> pd.DataFrame:
    """Run the grid in every variant; one row per point and variant (``run_grid``'s columns)."""
    frames = []
    for variant in VARIANTS:
        points = [
            GatePoint(
                controller="proposed",
                rate_hz=rate_hz,
                resolution_deg=d,
                speed_kph=v,
                surface=s,
                scheduled=scheduled,
                variant=variant,
            )
            for d in resolutions_deg
            for v in speeds_kph
            for s in surfaces
        ]
        table = run_grid(list(points), duration_s=duration_s)
        table.insert(0, "variant", variant)
        frames.append(table)
    return pd.concat(frames, ignore_index=True)


def main() -> None:  # pragma: no cover - a printout for the docs
    """Print the issue's grid, as configured and scheduled."""
    cols = ["variant", "resolution_deg", "speed_kph", "surface", "loop_verdict",
            "max_tracking_error_deg", "generated_energy_j", "torque_gradient_nm_per_deg",
            "broke", "false_stable"]  # fmt: skip
    with pd.option_context("display.width", 200, "display.max_rows", 500):
        for scheduled in (False, True):
            t = gate_grid(scheduled=scheduled)
            print("scheduled" if scheduled else "as configured")
            print(t[cols].to_string(index=False))
            print(t.groupby("variant")[["broke", "false_stable"]].sum())


if __name__ == "__main__":  # pragma: no cover
    main()
