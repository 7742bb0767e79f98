"""Figures drawn from result tables (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from sbw_eval.batch.files import atomic_write

PNG_COLOURS = 128
"""Palette size of the saved figures (line plots need far fewer; a palette PNG is ~4× smaller)."""


def save_figure(fig: Figure, path: str | Path, dpi: int = 100) -> Path:
    """Save ``fig`` as a compressed palette PNG atomically (temp file, then rename), close it.

    The figure is rendered to RGBA, reduced to :data:`PNG_COLOURS` colours
    (median cut) and written with the PNG optimiser, so a report that embeds
    a dozen figures stays small.
    """
    import io

    from PIL import Image

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, bbox_inches="tight", format="png")
    plt.close(fig)
    buf.seek(0)
    with Image.open(buf) as img:
        small = img.convert("RGB").quantize(colors=PNG_COLOURS, method=Image.Quantize.MEDIANCUT)
        atomic_write(p, lambda tmp: small.save(tmp, format="PNG", optimize=True))
    return p


def plot_thesis_cases(histories: pd.DataFrame, path: str | Path) -> Path:
    """Angle and stored energy of the five cases of 7.1 (Fig. 7.1–7.5 style).

    Parameters
    ----------
    histories
        Long table with ``case``, ``time_s``, ``angle_deg``, ``stored_energy_j``.
    path
        Output PNG.
    """
    cases = list(dict.fromkeys(histories["case"]))
    fig, axes = plt.subplots(
        2, len(cases), figsize=(3.2 * len(cases), 5.0), squeeze=False, layout="constrained"
    )
    for j, case in enumerate(cases):
        d = histories[histories["case"] == case]
        axes[0, j].plot(d["time_s"], d["angle_deg"], lw=0.8)
        axes[0, j].set_title(f"case {case}")
        axes[0, j].set_xlabel("time [s]")
        axes[1, j].plot(d["time_s"], d["stored_energy_j"], lw=0.8, color="tab:red")
        axes[1, j].set_xlabel("time [s]")
        if abs(d["angle_deg"]).max() > 200:
            axes[0, j].set_yscale("symlog", linthresh=50)
            axes[1, j].set_yscale("log")
    axes[0, 0].set_ylabel("hand-wheel angle [deg]")
    axes[1, 0].set_ylabel("stored energy H [J]")
    fig.suptitle("Passivity cases of 7.1: hands-off return from 0.66 rad")
    return save_figure(fig, path)


def plot_return_test(histories: pd.DataFrame, path: str | Path) -> Path:
    """Return test of 7.2: target versus rendered model (Fig. 7.7/7.8 style).

    Parameters
    ----------
    histories
        Long table with ``model``, ``release_deg``, ``time_s``, ``angle_deg``.
    path
        Output PNG.
    """
    models = list(dict.fromkeys(histories["model"]))
    fig, axes = plt.subplots(
        1,
        len(models),
        figsize=(6.0 * len(models), 4.0),
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for j, model in enumerate(models):
        ax = axes[0, j]
        d = histories[histories["model"] == model]
        for rel, g in d.groupby("release_deg"):
            ax.plot(g["time_s"], g["angle_deg"], lw=0.8, label=f"{rel:g}")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"{model} model")
        ax.set_xlabel("time after release [s]")
        ax.set_xlim(0, min(1.5, float(d["time_s"].max())))
    axes[0, 0].set_ylabel("hand-wheel angle [deg]")
    axes[0, -1].legend(title="release [deg]", fontsize=7, ncol=2)
    return save_figure(fig, path)


def plot_fit(
    points: pd.DataFrame, path: str | Path, speeds_kph: tuple[float, ...] = (10, 40, 80, 140)
) -> Path:
    """Fitted versus target torque per test (the ``sbw-eval fit`` figure).

    Parameters
    ----------
    points
        Table of :func:`sbw_eval.stack.fitting.fitted_vs_target`: ``test``,
        ``speed_kph``, ``angle_deg``, ``torque_nm``, ``fitted_nm``.
    path
        Output PNG.
    speeds_kph
        Speeds to show (those present in the table are drawn).
    """
    tests = list(dict.fromkeys(points["test"]))
    fig, axes = plt.subplots(
        1, len(tests), figsize=(4.5 * len(tests), 4.0), squeeze=False, layout="constrained"
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    shown = [v for v in speeds_kph if np.any(np.isclose(points["speed_kph"], v))]
    for j, test in enumerate(tests):
        ax = axes[0, j]
        for k, v in enumerate(shown):
            d = points[(points["test"] == test) & np.isclose(points["speed_kph"], v)].sort_values(
                "angle_deg"
            )
            c = colors[k % len(colors)]
            ax.plot(d["angle_deg"], d["torque_nm"], "o", color=c, ms=4, label=f"target {v:g} km/h")
            ax.plot(d["angle_deg"], d["fitted_nm"], "-", color=c, lw=1.0)
        ax.set_title(test)
        ax.set_xlabel("hand-wheel angle [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("feel torque [N·m]")
    axes[0, -1].legend(fontsize=7)
    fig.suptitle("Artificial steering model: NNLS fit (lines) against targets (dots)")
    return save_figure(fig, path)
