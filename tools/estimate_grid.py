"""The estimator-accuracy grid of docs/guide/whole-vehicle.md: every weave × speed × surface.

Usage::

    PYTHONPATH=. nice python tools/estimate_grid.py [--duration-s 30] [--json grid.json] \
        [--markdown table.md] [--no-highway] [--amplitude]

Runs ``sbw-eval estimate``'s study (:func:`sbw_eval.studies.road_estimate.run_estimate`,
batched through :func:`sbw_eval.stack.simulate.simulate_batch`: the same runs, one kernel
call per controller and surface) for every weave frequency of :data:`FREQUENCIES_HZ`,
speed of :data:`SPEEDS_KPH`, surface of :data:`SURFACES` and the three controllers
(240 runs of 30 s), then the highway (``sbw/Highway-v0`` in its traffic of 20 vehicles,
model-based driver, cruise set to 110 km/h) per controller, surface and driver: lane
keeping, and the weave of the catalogue's ``highway_surface`` (0.15 rad) at each of
:data:`HIGHWAY_WEAVES_HZ`.  Prints the Markdown tables (end-of-run relative error, and
whether it meets the target: 3 % proposed, 5 % baselines) and writes the JSON rows if
asked.  ``--amplitude`` adds the gentler weaves: :data:`AMPLITUDE_LAT_ACC_MPS2` ×
:data:`AMPLITUDE_SPEEDS_KPH` × :data:`AMPLITUDE_FREQUENCIES_HZ` ×
:data:`AMPLITUDE_SURFACES` × the three controllers (144 runs of 30 s).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from sbw_eval.stack.simulate import simulate_batch
from sbw_eval.studies.road_estimate import (
    ESTIMATE_CONTROLLERS,
    REFERENCE_LAT_ACC_MPS2,
    EstimateResult,
    _with_truth_window,
    relative_error,
    study_config,
    weave_inputs,
)
from sbw_eval.surfaces import surface_mu

FREQUENCIES_HZ = (0.15, 0.3, 0.5, 1.0)
"""Weave frequencies of the table [Hz]."""
SPEEDS_KPH = (20.0, 35.0, 50.0, 80.0, 120.0)
"""Speeds of the table [km/h]."""
SURFACES = ("dry", "wet", "snow", "gravel")
"""Surfaces of the table (gravel: its friction, without the rack noise)."""
TARGET = {"proposed": 0.03, "rack-force": 0.05, "position-error": 0.05}
"""Largest end-of-run |relative error| of the Done-when line, per controller [-]."""
HIGHWAY_SPEED_KPH = 110.0
"""Set speed of the highway runs' cruise control [km/h] (the ego slows behind traffic)."""
HIGHWAY_WEAVE_AMPLITUDE_RAD = 0.15
"""The model-based driver's weave on the highway [rad]: the catalogue's ``highway_surface``."""
HIGHWAY_WEAVES_HZ = (0.0, 0.3, 0.5, 1.0)
"""The model-based driver's weave frequencies on the highway [Hz]; 0 is lane keeping."""
AMPLITUDE_LAT_ACC_MPS2 = (REFERENCE_LAT_ACC_MPS2, 1.5, 0.9, 0.6)
"""Lateral accelerations the amplitude table's weaves are sized for [m/s²]."""
AMPLITUDE_SPEEDS_KPH = (35.0, 80.0, 110.0)
"""Speeds of the amplitude table [km/h]."""
AMPLITUDE_FREQUENCIES_HZ = (0.3, 1.0)
"""Weave frequencies of the amplitude table [Hz]."""
AMPLITUDE_SURFACES = ("dry", "snow")
"""Surfaces of the amplitude table."""


def _study_rows(
    surfaces: tuple[str, ...], cases: list[tuple[float, float, float]], duration_s: float
) -> list[dict[str, Any]]:
    """``estimate``'s result per controller × surface × case.

    A case is (weave [Hz], speed [km/h], lateral acceleration [m/s²]); one batched
    kernel call per controller and surface.
    """
    rows = []
    for controller in ESTIMATE_CONTROLLERS:
        cfg = study_config(controller)
        for surface in surfaces:
            mu = surface_mu(surface)
            runs = simulate_batch(
                [cfg] * len(cases), [weave_inputs(v, mu, duration_s, f, a) for f, v, a in cases]
            )
            for (f, v, a), df in zip(cases, runs, strict=True):
                rows.append(
                    EstimateResult(
                        surface, v, _with_truth_window(df, f), controller=controller,
                        rho_floor=cfg.update.rho_floor, weave_hz=f, weave_lat_acc_mps2=a,
                    ).to_dict()
                )  # fmt: skip
            print(f"# {controller} {surface}: done", file=sys.stderr, flush=True)
    return rows


def weave_rows(duration_s: float) -> list[dict[str, Any]]:
    """One row per controller × surface × frequency × speed, the 0.3 g weave."""
    cases = [(f, v, REFERENCE_LAT_ACC_MPS2) for f in FREQUENCIES_HZ for v in SPEEDS_KPH]
    return _study_rows(SURFACES, cases, duration_s)


def amplitude_rows(duration_s: float) -> list[dict[str, Any]]:
    """One row per controller × surface × speed × frequency × lateral acceleration."""
    cases = [
        (f, v, a)
        for v in AMPLITUDE_SPEEDS_KPH
        for f in AMPLITUDE_FREQUENCIES_HZ
        for a in AMPLITUDE_LAT_ACC_MPS2
    ]
    return _study_rows(AMPLITUDE_SURFACES, cases, duration_s)


def highway_rows(duration_s: float) -> list[dict[str, Any]]:
    """The highway per controller × surface × weave of :data:`HIGHWAY_WEAVES_HZ` (seed 0).

    The row's ``speed_kph`` is the cruise set speed; ``mean_speed_kph`` and
    ``end_speed_kph`` are what the ego drove (it follows the traffic ahead).
    """
    from drivers.base import to_action
    from drivers.catalogue import make_driver
    from envs.highway import SbwHighwayEnv

    rows = []
    for surface in SURFACES:
        for weave_hz in HIGHWAY_WEAVES_HZ:
            for controller in ESTIMATE_CONTROLLERS:
                env = SbwHighwayEnv(
                    surfaces=(), default_surface=surface, speed_kph=HIGHWAY_SPEED_KPH,
                    duration_s=duration_s, decision_hz=50, controller=controller,
                )  # fmt: skip
                params = (
                    {}
                    if weave_hz == 0.0
                    else {
                        "weave_amplitude_rad": HIGHWAY_WEAVE_AMPLITUDE_RAD,
                        "weave_frequency_hz": weave_hz,
                    }
                )
                agent = make_driver("model-based", 1.0 / 50, **params)
                speeds = []
                try:
                    obs, info = env.reset(seed=0)
                    agent.reset(0)
                    term = trunc = False
                    while not (term or trunc):
                        obs, _, term, trunc, info = env.step(
                            to_action(agent.act(obs, info), env.max_torque_nm)
                        )
                        speeds.append(float(info["speed_mps"]))
                finally:
                    env.close()
                truth = info["true_stiffness_ratio"]
                est = float(info["estimated_stiffness_ratio"])
                rows.append(
                    {
                        "controller": controller,
                        "surface": surface,
                        "weave_hz": weave_hz,
                        "weave_amplitude_rad": params.get("weave_amplitude_rad", 0.0),
                        "speed_kph": HIGHWAY_SPEED_KPH,
                        "mean_speed_kph": 3.6 * float(np.mean(speeds)),
                        "end_speed_kph": 3.6 * speeds[-1],
                        "duration_s": float(info["time_s"]),
                        "true_stiffness_ratio": truth,
                        "estimated_stiffness_ratio": est,
                        **relative_error(est, math.nan if truth is None else float(truth)),
                    }
                )
        print(f"# highway {surface}: done", file=sys.stderr, flush=True)
    return rows


def _cell(row: dict[str, Any], miss: str = " ✗") -> str:
    """The row's error [%], ``miss`` appended where it misses the target; n/a without one."""
    err = row["relative_error"]
    if err is None:
        return "n/a"
    mark = "" if abs(err) <= TARGET[row["controller"]] else miss
    return f"{100 * err:+.1f}{mark}"


def _matching(rows: list[dict[str, Any]], **keys: Any) -> list[dict[str, Any]]:
    """The rows whose entries equal every one of ``keys``."""
    return [r for r in rows if all(r[k] == v for k, v in keys.items())]


def _weave_tables(rows: list[dict[str, Any]]) -> list[str]:
    """One table per controller: rows surface × frequency, columns speed."""
    out = []
    for controller in ESTIMATE_CONTROLLERS:
        lim = 100 * TARGET[controller]
        out.append(f"### {controller} (target |error| ≤ {lim:.0f} %)\n")
        speeds = " | ".join(f"{v:g} km/h" for v in SPEEDS_KPH)
        out.append(f"| surface | weave [Hz] | {speeds} |")
        out.append("|---|---|" + "---|" * len(SPEEDS_KPH))
        for surface in SURFACES:
            for f in FREQUENCIES_HZ:
                cells = [
                    _cell(r)
                    for v in SPEEDS_KPH
                    for r in _matching(
                        rows, controller=controller, surface=surface, weave_hz=f, speed_kph=v
                    )
                ]
                out.append(f"| {surface} | {f:g} | " + " | ".join(cells) + " |")
        mine = _matching(rows, controller=controller)
        bad = sum(
            1
            for r in mine
            if r["relative_error"] is None or abs(r["relative_error"]) > TARGET[controller]
        )
        out.append(f"\n{len(mine) - bad} of {len(mine)} cells meet the target.\n")
    return out


def _highway_table(highway: list[dict[str, Any]]) -> list[str]:
    """The highway: rows surface × driver, columns controller."""
    lo = min(r["end_speed_kph"] for r in highway)
    hi = max(r["mean_speed_kph"] for r in highway)
    out = [
        f"### highway, model-based driver, cruise set to {HIGHWAY_SPEED_KPH:g} km/h, in traffic\n",
        f"The ego follows the traffic ahead: it drove {lo:.0f}–{hi:.0f} km/h (end speed – "
        f"mean speed).  Weave: {HIGHWAY_WEAVE_AMPLITUDE_RAD:g} rad on the lane keeping "
        "(the catalogue's `highway_surface`); n/a: not identifiable at the end of the run.\n",
        "| surface | driver | " + " | ".join(ESTIMATE_CONTROLLERS) + " |",
        "|---|---|" + "---|" * len(ESTIMATE_CONTROLLERS),
    ]
    for surface in SURFACES:
        for weave_hz in HIGHWAY_WEAVES_HZ:
            cells = [
                _cell(r)
                for c in ESTIMATE_CONTROLLERS
                for r in _matching(highway, controller=c, surface=surface, weave_hz=weave_hz)
            ]
            driver = "lane keeping" if weave_hz == 0.0 else f"weave {weave_hz:g} Hz"
            out.append(f"| {surface} | {driver} | " + " | ".join(cells) + " |")
    scored = [r for r in highway if r["relative_error"] is not None]
    good = sum(1 for r in scored if abs(r["relative_error"]) <= TARGET[r["controller"]])
    out.append(
        f"\n{good} of the {len(scored)} runs with a truth meet the target; "
        f"{len(highway) - len(scored)} are not identifiable.\n"
    )
    return out


def _amplitude_table(rows: list[dict[str, Any]]) -> list[str]:
    """Gentler weaves: rows surface × speed × frequency, columns lateral acceleration."""
    heads = " | ".join(f"{a:.3g} m/s²" for a in AMPLITUDE_LAT_ACC_MPS2)
    out = [
        "### the weave's amplitude (proposed / rack-force / position-error)\n",
        f"| surface | speed | weave | {heads} |",
        "|---|---|---|" + "---|" * len(AMPLITUDE_LAT_ACC_MPS2),
    ]
    for surface in AMPLITUDE_SURFACES:
        for v in AMPLITUDE_SPEEDS_KPH:
            for f in AMPLITUDE_FREQUENCIES_HZ:
                here = _matching(rows, surface=surface, speed_kph=v, weave_hz=f)
                cells = [
                    " / ".join(
                        _cell(r, miss="✗")
                        for c in ESTIMATE_CONTROLLERS
                        for r in _matching(here, controller=c, weave_lat_acc_mps2=a)
                    )
                    for a in AMPLITUDE_LAT_ACC_MPS2
                ]
                out.append(f"| {surface} | {v:g} km/h | {f:g} Hz | " + " | ".join(cells) + " |")
    counts = []
    for a in AMPLITUDE_LAT_ACC_MPS2:
        mine = _matching(rows, weave_lat_acc_mps2=a)
        good = sum(
            1
            for r in mine
            if r["relative_error"] is not None
            and abs(r["relative_error"]) <= TARGET[r["controller"]]
        )
        counts.append(f"{good} of {len(mine)} at {a:.3g} m/s²")
    out.append("\nWithin target: " + ", ".join(counts) + ".\n")
    return out


def markdown(
    rows: list[dict[str, Any]],
    highway: list[dict[str, Any]],
    amplitude: list[dict[str, Any]] | None = None,
) -> str:
    """The weave tables, then the highway's and the amplitude's where there are rows."""
    out = _weave_tables(rows) + (_highway_table(highway) if highway else [])
    out += _amplitude_table(amplitude) if amplitude else []
    out.append("\nCells: end-of-run relative error [%]; ✗ misses the target.")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=30.0)
    parser.add_argument("--json", help="write the rows here")
    parser.add_argument("--markdown", help="write the tables here")
    parser.add_argument("--no-highway", action="store_true")
    parser.add_argument("--amplitude", action="store_true", help="add the gentler weaves")
    args = parser.parse_args(argv)
    rows = weave_rows(args.duration_s)
    highway = [] if args.no_highway else highway_rows(args.duration_s)
    amplitude = amplitude_rows(args.duration_s) if args.amplitude else []
    text = markdown(rows, highway, amplitude)
    sys.stdout.write(text)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as fh:
            fh.write(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(
                {"weave": rows, "highway": highway, "amplitude": amplitude},
                fh, indent=1, allow_nan=False,
            )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
