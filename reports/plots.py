"""Figures of the batch report (chapter 7 style), drawn from its tables.

Every function takes pandas tables in the batch formats (see
:mod:`reports.report`), draws on a :class:`matplotlib.figure.Figure` (Agg,
no pyplot state), saves a PNG with :func:`reports.figures.save_figure` and
returns the path together with notes on what could not be drawn.  A panel
whose data are all NaN is kept, with the note written on it, rather than
dropped or allowed to fail: every figure has something on it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from reports.figures import save_figure

CONTROLLER_COLORS: dict[str, str] = {
    "proposed": "tab:blue",
    "proposed-no-update": "tab:cyan",
    "rack-force": "tab:red",
    "position-error": "tab:green",
}
"""Fixed colour per known controller (others take the next free colour)."""
SURFACE_COLORS: dict[str, str] = {
    "dry": "tab:brown",
    "wet": "tab:blue",
    "snow": "tab:gray",
    "ice": "tab:cyan",
    "gravel": "tab:olive",
}
"""Fixed colour per known surface (others take the next free colour)."""
_CYCLE = (
    "tab:orange", "tab:purple", "tab:pink", "tab:olive", "tab:gray",
    "tab:brown", "tab:cyan", "tab:green", "tab:red", "tab:blue",
)  # fmt: skip

HISTORY_PANELS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("hand-wheel angle\n[deg]", (("theta_deg", "θ"),)),
    ("torque [N·m]", (("driver_torque_nm", "driver T_sw"), ("motor_torque_nm", "motor T_mot"))),
    ("friction μ [-]", (("mu", "μ"),)),
    (
        "stiffness ratio [-]",
        (
            ("true_stiffness_ratio", "true (3.33 s window)"),
            ("estimated_stiffness_ratio", "estimated"),
        ),
    ),
    ("ρ [-]", (("rho_d", "ρ_d"), ("rho_f", "ρ_f"), ("rho_k", "ρ_k"))),
    ("IIR γ [-]", (("gamma", "γ"),)),
)
"""Rows of the time-history figure: y label and ``(column, legend)`` pairs."""

FEEL_METRICS: dict[str, str] = {
    "torque_gradient_nm_per_deg": "torque gradient [N·m/deg]",
    "hysteresis_area_nm_deg": "hysteresis area [N·m·deg]",
    "hf_torque_rms_nm": "HF torque RMS [N·m]",
}
"""Metrics of the controller comparison and their axis labels."""


def palette(names: Iterable[str], known: dict[str, str]) -> dict[str, str]:
    """A colour per name: the fixed one where known, else the next free colour.

    Parameters
    ----------
    names
        Names in display order (duplicates are ignored).
    known
        Fixed colours (:data:`CONTROLLER_COLORS`, :data:`SURFACE_COLORS`).
    """
    out: dict[str, str] = {}
    free = [c for c in _CYCLE if c not in known.values()] + list(_CYCLE)
    for name in dict.fromkeys(names):
        if name in known:
            out[name] = known[name]
        else:
            out[name] = free[len([n for n in out if n not in known]) % len(free)]
    return out


def note_on(ax: Axes, text: str) -> None:
    """Write ``text`` in the middle of an empty panel and hide its ticks."""
    ax.text(
        0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=8,
        color="0.3", wrap=True,
        bbox={"boxstyle": "round", "facecolor": "#f4f4f4", "edgecolor": "0.7"},
    )  # fmt: skip
    ax.set_xticks([])
    ax.set_yticks([])


def _finite(values: pd.Series | np.ndarray) -> np.ndarray:
    """Float array of ``values`` (non-numbers become NaN)."""
    return np.asarray(pd.to_numeric(pd.Series(values), errors="coerce"), dtype=np.float64)


def segment_boundaries(history: pd.DataFrame) -> tuple[np.ndarray, list[tuple[float, str]]]:
    """Times where ``segment_id`` changes, and each segment's mid-time and id.

    Parameters
    ----------
    history
        Stored history with ``time_s`` [s] and ``segment_id``.

    Returns
    -------
    boundaries_s
        Start times [s] of every segment after the first.
    labels
        ``(mid_time_s, segment_id)`` per segment.
    """
    if "segment_id" not in history or "time_s" not in history or history.empty:
        return np.zeros(0), []
    t = _finite(history["time_s"])
    seg = history["segment_id"].astype(str).to_numpy()
    change = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(seg)]])
    labels = [(0.5 * (t[a] + t[b - 1]), str(seg[a])) for a, b in zip(starts, ends, strict=True)]
    return t[change], labels


def plot_time_history(
    history: pd.DataFrame, path: str | Path, title: str = ""
) -> tuple[Path, list[str]]:
    """Stacked time history of one run, sharing time (Fig. 7.9–7.14 style).

    Rows: hand-wheel angle [deg]; driver and motor torque [N·m]; μ [-];
    true (windowed) and estimated stiffness ratio [-]; ρ_d, ρ_f, ρ_k [-];
    IIR coefficient γ [-].  Dotted vertical lines mark road-segment
    boundaries (changes of ``segment_id``), labelled on the top row.

    Parameters
    ----------
    history
        Stored history (:data:`sbw_eval.history.STORED_COLUMNS`); missing or
        all-NaN columns leave a note on their panel.
    path
        Output PNG.
    title
        Figure title (run id and its parameters).

    Returns
    -------
    path
        The PNG written.
    notes
        One line per panel (or line) that had no finite data.
    """
    notes: list[str] = []
    fig = Figure(figsize=(7.5, 1.45 * len(HISTORY_PANELS) + 0.6), layout="constrained")
    axes = fig.subplots(len(HISTORY_PANELS), 1, sharex=True, squeeze=False)[:, 0]
    t = _finite(history["time_s"]) if "time_s" in history else np.zeros(0)
    has_time = bool(np.isfinite(t).any())
    boundaries, labels = segment_boundaries(history) if has_time else (np.zeros(0), [])
    for ax, (ylabel, lines) in zip(axes, HISTORY_PANELS, strict=True):
        ax.set_ylabel(ylabel, fontsize=8)
        drawn = 0
        missing: list[str] = []
        for k, (col, legend) in enumerate(lines):
            y = _finite(history[col]) if col in history else np.full(len(t), np.nan)
            if not has_time or not np.isfinite(y).any():
                missing.append(col)
                continue
            ax.plot(t, y, lw=0.9, color=f"C{k}", label=legend)
            drawn += 1
        if drawn == 0:
            what = ", ".join(missing)
            note_on(ax, f"no finite data: {what}" if has_time else "no finite time_s")
            notes.append(f"time history panel '{ylabel.splitlines()[0]}' skipped: no data ({what})")
            continue
        if missing:
            notes.append(f"time history: no finite data for {', '.join(missing)}")
        for b in boundaries:
            ax.axvline(b, color="0.45", lw=0.7, ls=":")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        if len(lines) > 1:
            ax.legend(fontsize=6.5, loc="upper right", ncol=len(lines), framealpha=0.7)
    if has_time and 0 < len(labels) <= 16:
        trans = blended_transform_factory(axes[0].transData, axes[0].transAxes)
        for mid, seg_id in labels:
            axes[0].text(mid, 1.02, seg_id, transform=trans, ha="center", va="bottom", fontsize=6.5)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path), notes


def plot_convergence(segments: pd.DataFrame, path: str | Path) -> tuple[Path, list[str]]:
    """Estimator convergence per surface.

    Left: box plot of ``convergence_time_s`` per surface with every segment as
    a jittered dot (coloured by controller) and the converged count ``k/N``
    of the segments where the estimator was scored (``identifiable``; finite
    ``est_rmse`` in tables without it).  Right: final estimated against
    settled true stiffness ratio per segment, coloured by surface, with the
    identity line and the band ``max(10 %, 0.02)``.

    Parameters
    ----------
    segments
        Per-segment table (``surface``, ``controller``, ``convergence_time_s``,
        ``converged``, ``identifiable`` or ``est_rmse``,
        ``final_estimated_stiffness_ratio``, ``settled_true_stiffness_ratio``).
    path
        Output PNG.
    """
    notes: list[str] = []
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    ax_box, ax_sc = fig.subplots(1, 2, squeeze=True)
    surfaces = list(dict.fromkeys(segments["surface"].astype(str))) if len(segments) else []
    controllers = list(dict.fromkeys(segments["controller"].astype(str))) if len(segments) else []
    c_col = palette(controllers, CONTROLLER_COLORS)
    s_col = palette(surfaces, SURFACE_COLORS)

    conv = _finite(segments["convergence_time_s"]) if "convergence_time_s" in segments else None
    if conv is None or not np.isfinite(conv).any():
        note_on(ax_box, "no finite convergence_time_s:\nno segment converged (or none was scored)")
        notes.append("convergence-time panel skipped: no finite convergence_time_s")
    else:
        rng = np.random.default_rng(0)
        surf = segments["surface"].astype(str).to_numpy()
        ctrl = segments["controller"].astype(str).to_numpy()
        data = [conv[(surf == s) & np.isfinite(conv)] for s in surfaces]
        pos = np.arange(len(surfaces))
        index = {s: i for i, s in enumerate(surfaces)}
        keep = [i for i, d in enumerate(data) if d.size]
        ax_box.boxplot(
            [data[i] for i in keep], positions=pos[keep], widths=0.5, showfliers=False,
            medianprops={"color": "k"},
        )  # fmt: skip
        for c in controllers:
            m = (ctrl == c) & np.isfinite(conv)
            if not m.any():
                continue
            x = np.array([index[s] for s in surf[m]], float) + rng.uniform(-0.18, 0.18, m.sum())
            ax_box.plot(x, conv[m], "o", ms=4, alpha=0.8, color=c_col[c], label=c)
        scored = _scored(segments)
        converged = (
            _finite(segments["converged"].astype("boolean").astype("Float64"))
            if "converged" in segments
            else np.full(len(segments), np.nan)
        )
        top = float(np.nanmax(conv))
        for i, s in enumerate(surfaces):
            m = (surf == s) & scored
            k = int(np.nansum(converged[m]))
            ax_box.text(i, top * 1.08 + 1e-9, f"{k}/{int(m.sum())} conv.", ha="center", fontsize=7)
        ax_box.set_xticks(pos, surfaces)
        ax_box.set_ylim(0.0, top * 1.2 + 1e-9)
        ax_box.set_ylabel("convergence time [s]")
        ax_box.set_xlabel("surface")
        ax_box.legend(fontsize=7, title="controller", title_fontsize=7, loc="lower right")
        ax_box.grid(alpha=0.3, axis="y")
    ax_box.set_title("time to enter and stay in the band of the true ratio", fontsize=9)

    xt, ye, ok = _pairs(segments)
    if not ok.any():
        note_on(ax_sc, "no identifiable segment with both a\nsettled true and an estimated ratio")
        notes.append("estimated-vs-true panel skipped: no paired stiffness ratios")
    else:
        surf = segments["surface"].astype(str).to_numpy()
        for s in surfaces:
            m = ok & (surf == s)
            if m.any():
                ax_sc.plot(xt[m], ye[m], "o", ms=5, alpha=0.8, color=s_col[s], label=s)
        lo = float(min(xt[ok].min(), ye[ok].min()))
        hi = float(max(xt[ok].max(), ye[ok].max()))
        pad = 0.05 * max(hi - lo, 0.1)
        line = np.array([lo - pad, hi + pad])
        _identity_band(ax_sc, line)
        ax_sc.set_xlim(line[0], line[1])
        ax_sc.set_ylim(line[0], line[1])
        ax_sc.set_aspect("equal", adjustable="box")
        ax_sc.set_xlabel("settled true stiffness ratio [-]")
        ax_sc.set_ylabel("final estimated stiffness ratio [-]")
        ax_sc.legend(fontsize=7, title="surface", title_fontsize=7)
        ax_sc.grid(alpha=0.3)
    ax_sc.set_title("estimate at the segment end against the segment's settled truth", fontsize=9)
    fig.suptitle("Road estimator convergence per surface")
    return save_figure(fig, path), notes


def _scored(segments: pd.DataFrame) -> np.ndarray:
    """Segments with an estimator score: ``identifiable`` (finite ``est_rmse`` without it)."""
    if "identifiable" in segments:
        return segments["identifiable"].astype("boolean").fillna(False).to_numpy(bool)
    if "est_rmse" in segments:
        return np.isfinite(_finite(segments["est_rmse"]))
    return np.ones(len(segments), bool)


def _pairs(segments: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Settled truth, final estimate and the mask of scored segments having both."""
    cols = ("settled_true_stiffness_ratio", "final_estimated_stiffness_ratio")
    if not all(c in segments for c in cols):
        nan = np.full(len(segments), np.nan)
        return nan, nan, np.zeros(len(segments), bool)
    xt, ye = _finite(segments[cols[0]]), _finite(segments[cols[1]])
    return xt, ye, np.isfinite(xt) & np.isfinite(ye) & _scored(segments)


def _identity_band(ax: Axes, line: np.ndarray) -> None:
    """The identity line and the convergence band ``max(10 %, 0.02)`` around it."""
    x = np.linspace(float(line[0]), float(line[1]), 200)
    half = np.maximum(0.1 * np.abs(x), 0.02)
    ax.plot(x, x, "k-", lw=0.8, label="identity")
    ax.fill_between(x, x - half, x + half, color="0.5", alpha=0.15, label="max(±10 %, ±0.02)")


def plot_paired_estimates(segments: pd.DataFrame, path: str | Path) -> tuple[Path, list[str]]:
    """Estimate against settled truth per controller (one panel each), by surface.

    Every identifiable segment with both values is one dot (colour: surface);
    the panel title gives the paired count and the mean estimate error
    ``(est − true)/true``.  The band is the convergence band ``max(10 %, 0.02)``.

    Parameters
    ----------
    segments
        Per-segment table (``surface``, ``controller``, ``identifiable``,
        ``final_estimated_stiffness_ratio``, ``settled_true_stiffness_ratio``).
    path
        Output PNG.
    """
    notes: list[str] = []
    controllers = list(dict.fromkeys(segments["controller"].astype(str))) if len(segments) else []
    surfaces = list(dict.fromkeys(segments["surface"].astype(str))) if len(segments) else []
    s_col = palette(surfaces, SURFACE_COLORS)
    n = max(1, len(controllers))
    fig = Figure(figsize=(3.6 * n + 0.6, 4.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, n, squeeze=False)[0])
    xt, ye, ok = _pairs(segments)
    if not ok.any():
        for ax in axes:
            note_on(ax, "no identifiable segment with both a\nsettled true and an estimated ratio")
        notes.append("paired estimate figure: no paired stiffness ratios")
        fig.suptitle("Estimated against settled true stiffness ratio")
        return save_figure(fig, path), notes
    lo = float(min(xt[ok].min(), ye[ok].min(), 0.0))
    hi = float(max(xt[ok].max(), ye[ok].max()))
    pad = 0.05 * max(hi - lo, 0.1)
    line = np.array([lo - pad, hi + pad])
    ctrl = segments["controller"].astype(str).to_numpy()
    surf = segments["surface"].astype(str).to_numpy()
    err = _finite(segments["estimate_error"]) if "estimate_error" in segments else None
    for ax, c in zip(axes, controllers, strict=False):
        m = ok & (ctrl == c)
        for s in surfaces:
            ms = m & (surf == s)
            if ms.any():
                ax.plot(
                    xt[ms], ye[ms], "o", ms=4, alpha=0.8, color=s_col[s], label=f"{s} ({ms.sum()})"
                )
        _identity_band(ax, line)
        ax.set_xlim(line[0], line[1])
        ax.set_ylim(line[0], line[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("settled true stiffness ratio [-]")
        ax.grid(alpha=0.3)
        mean_err = float(np.nanmean(err[m])) if err is not None and m.any() else np.nan
        ax.set_title(f"{c}: n = {int(m.sum())}, mean error {mean_err:+.3f}", fontsize=9)
        if m.any():
            ax.legend(fontsize=6, title="surface (n)", title_fontsize=6, loc="upper left")
        else:
            note_on(ax, "no paired segment")
    axes[0].set_ylabel("final estimated stiffness ratio [-]")
    fig.suptitle("Estimated against settled true stiffness ratio, paired per segment")
    return save_figure(fig, path), notes


def plot_feel_comparison(stats: pd.DataFrame, path: str | Path) -> tuple[Path, list[str]]:
    """Feel metrics of the controllers per surface: grouped bars with error bars.

    Parameters
    ----------
    stats
        Tidy table ``surface, controller, metric, mean, std, n`` (mean and
        standard deviation over runs, see :func:`reports.report.aggregate`)
        holding the metrics of :data:`FEEL_METRICS`.
    path
        Output PNG.
    """
    notes: list[str] = []
    fig = Figure(figsize=(4.0 * len(FEEL_METRICS), 4.0), layout="constrained")
    axes = fig.subplots(1, len(FEEL_METRICS), squeeze=False)[0]
    surfaces = list(dict.fromkeys(stats["surface"].astype(str))) if len(stats) else []
    controllers = list(dict.fromkeys(stats["controller"].astype(str))) if len(stats) else []
    c_col = palette(controllers, CONTROLLER_COLORS)
    width = 0.8 / max(1, len(controllers))
    for ax, (metric, label) in zip(axes, FEEL_METRICS.items(), strict=True):
        d = stats[stats["metric"] == metric]
        mean = _finite(d["mean"]) if len(d) else np.zeros(0)
        if not np.isfinite(mean).any():
            note_on(ax, f"no finite {metric}\nin these runs")
            notes.append(f"feel comparison panel '{metric}' skipped: no finite values")
            ax.set_title(label, fontsize=9)
            continue
        for j, c in enumerate(controllers):
            x, h, e = [], [], []
            for i, s in enumerate(surfaces):
                row = d[(d["surface"].astype(str) == s) & (d["controller"].astype(str) == c)]
                if row.empty or not np.isfinite(float(row["mean"].iloc[0])):
                    continue
                x.append(i - 0.4 + (j + 0.5) * width)
                h.append(float(row["mean"].iloc[0]))
                sd = float(row["std"].iloc[0])
                e.append(sd if np.isfinite(sd) else 0.0)
            if x:
                ax.bar(x, h, width * 0.95, yerr=e, capsize=3, color=c_col[c], label=c,
                       error_kw={"lw": 0.8})  # fmt: skip
        ax.set_xticks(np.arange(len(surfaces)), surfaces)
        ax.set_xlabel("surface")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.axhline(0.0, color="k", lw=0.5)
    handles, lbls = [], []
    for ax in axes:
        h, lab = ax.get_legend_handles_labels()
        if h:
            handles, lbls = h, lab
            break
    if handles:
        fig.legend(handles, lbls, loc="outside lower center", ncol=len(lbls), fontsize=8)
    fig.suptitle("Feel metrics per controller and surface (mean ± std over runs)")
    return save_figure(fig, path), notes


def plot_passivity_gamma(
    curves: pd.DataFrame,
    choices: pd.DataFrame,
    path: str | Path,
    observed_gamma: pd.DataFrame | None = None,
    candidates: Sequence[float] = (),
) -> tuple[Path, list[str]]:
    """Passivity margins and effective damping against the IIR coefficient γ.

    Rows, sharing γ: margins of (5.34a), (5.34b) and the corrected (5.35)
    [N·m]; margin of (5.33a) [N·m·s/rad] (independent of γ); effective
    damping (6.5) [N·m·s/rad].  The region where the nominal rendering is
    passive (both 5.33a and 5.35 hold) is shaded green, the candidate set of
    the update (6.6) grey; the γ chosen per case is starred and the final γ
    of the runs is shown as ticks.

    Parameters
    ----------
    curves
        Long table ``case, gamma, margin_5_33a, margin_5_34a, margin_5_34b,
        margin_5_35, passive, effective_damping_nms_per_rad``; the first case
        is the nominal one (ρ = 1).
    choices
        ``case, gamma, effective_damping_nms_per_rad`` of the γ selection.
    path
        Output PNG.
    observed_gamma
        ``surface, final_gamma`` from the runs (optional).
    candidates
        Candidate γ of the update (6.6).
    """
    notes: list[str] = []
    fig = Figure(figsize=(7.5, 8.0), layout="constrained")
    ax35, ax33, axd = fig.subplots(3, 1, sharex=True, squeeze=True)
    cases = list(dict.fromkeys(curves["case"].astype(str))) if len(curves) else []
    if not cases:
        for ax in (ax35, ax33, axd):
            note_on(ax, "passivity analysis unavailable")
        notes.append("passivity figure: no analysis rows")
        return save_figure(fig, path), notes
    colors = {c: ("k" if i == 0 else f"C{(i - 1) % 10}") for i, c in enumerate(cases)}
    nominal = curves[curves["case"].astype(str) == cases[0]].sort_values("gamma")
    g = _finite(nominal["gamma"])
    passive = nominal["passive"].astype(bool).to_numpy()
    for ax in (ax35, ax33, axd):
        top = ax is ax35
        trans = ax.get_xaxis_transform()
        ax.fill_between(g, 0, 1, where=passive, transform=trans, color="tab:green", alpha=0.12,
                        step="mid", label="passive (nominal)" if top else None)  # fmt: skip
        if len(candidates):
            ax.axvspan(min(candidates), max(candidates), color="0.5", alpha=0.12,
                       label="candidates (6.6)" if top else None)  # fmt: skip
        ax.grid(alpha=0.3)
    for case in cases:
        d = curves[curves["case"].astype(str) == case].sort_values("gamma")
        gg = _finite(d["gamma"])
        lw = 1.6 if case == cases[0] else 1.0
        ax35.plot(gg, _finite(d["margin_5_35"]), color=colors[case], lw=lw, label=f"(5.35) {case}")
        ax33.plot(gg, _finite(d["margin_5_33a"]), color=colors[case], lw=lw, label=case)
        axd.plot(gg, _finite(d["effective_damping_nms_per_rad"]), color=colors[case], lw=lw,
                 label=case)  # fmt: skip
    m35 = _finite(nominal["margin_5_35"])
    span = float(np.nanmax(np.abs(m35[np.isfinite(m35)]))) if np.isfinite(m35).any() else 1.0
    ax35.set_ylim(-1.5 * span, 1.5 * span)
    for col, style, name in (("margin_5_34a", "k--", "(5.34a)"), ("margin_5_34b", "k:", "(5.34b)")):
        y = _finite(nominal[col])
        off = bool(np.any(np.abs(y[np.isfinite(y)]) > 1.5 * span))
        label = f"{name} nominal" + (" (partly off scale)" if off else "")
        ax35.plot(g, y, style, lw=0.8, label=label)
    for ax in (ax35, ax33):
        ax.axhline(0.0, color="tab:red", lw=0.8)
    for _, row in choices.iterrows():
        case = str(row["case"])
        if case in colors and np.isfinite(float(row["gamma"])):
            axd.plot([float(row["gamma"])], [float(row["effective_damping_nms_per_rad"])], "*",
                     ms=11, color=colors[case], mec="k", mew=0.5)  # fmt: skip
    if observed_gamma is not None and len(observed_gamma):
        og = _finite(observed_gamma["final_gamma"])
        if np.isfinite(og).any():
            trans = axd.get_xaxis_transform()
            fin = og[np.isfinite(og)]
            axd.plot(fin, np.full(fin.size, 0.03), "|", transform=trans, color="tab:purple",
                     ms=12, label="final γ of runs")  # fmt: skip
        else:
            notes.append("passivity figure: no finite final_gamma in the segments")
    ax35.set_ylabel("margin [N·m]")
    ax35.set_title("friction/quantization condition (5.34a/b), corrected (5.35) = max", fontsize=9)
    ax35.legend(fontsize=6.5, ncol=2, loc="lower left")
    ax33.set_ylabel("margin (5.33a)\n[N·m·s/rad]")
    ax33.set_title("(5.33a) B_s − T K_m/2 (independent of γ)", fontsize=9)
    ax33.legend(fontsize=6.5, ncol=2, loc="lower left")
    axd.set_ylabel("effective damping (6.5)\n[N·m·s/rad]")
    axd.set_title("Σ_f Re⁺{B_m D(j2πf)}, f ∈ {0.2, 0.5, 1, 2} Hz; ★ = chosen γ", fontsize=9)
    axd.set_xlabel("IIR coefficient γ [-]")
    axd.legend(fontsize=6.5, ncol=2, loc="lower left")
    fig.suptitle("Passivity region and effective damping against γ (default sensor)")
    return save_figure(fig, path), notes


def plot_paired_differences(
    tidy: pd.DataFrame, metrics: dict[str, str], reference: str, path: str | Path
) -> tuple[Path, list[str]]:
    """Paired differences against the reference controller, one panel per metric.

    Parameters
    ----------
    tidy
        The scorecard's tidy table (:attr:`reports.scorecard.Scorecard.tidy`):
        ``surface, controller, metric, mean_difference, ci95_low, ci95_high``.
    metrics
        Metric column → panel title (unit in brackets).
    reference
        The reference controller (the zero line of every panel).
    path
        Output PNG.

    Notes
    -----
    A dot is the mean paired difference ``controller − reference`` over the
    matched runs of a surface, the bar its 95 % bootstrap interval; a surface
    without matched runs has no dot.
    """
    notes: list[str] = []
    n = len(metrics)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(4.2 * cols, 2.9 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    others = tidy[tidy["controller"] != reference] if len(tidy) else tidy
    surfaces = list(dict.fromkeys(tidy["surface"].astype(str))) if len(tidy) else []
    controllers = list(dict.fromkeys(others["controller"].astype(str))) if len(others) else []
    c_col = palette(controllers, CONTROLLER_COLORS)
    width = 0.8 / max(1, len(controllers))
    for ax, (metric, label) in zip(axes, metrics.items(), strict=False):
        d = others[others["metric"] == metric] if len(others) else others
        drawn = False
        for j, c in enumerate(controllers):
            dc = d[d["controller"] == c]
            for i, s in enumerate(surfaces):
                row = dc[dc["surface"] == s]
                if row.empty:
                    continue
                m = float(row["mean_difference"].iloc[0])
                if not np.isfinite(m):
                    continue
                lo, hi = float(row["ci95_low"].iloc[0]), float(row["ci95_high"].iloc[0])
                x = i - 0.4 + (j + 0.5) * width
                err = None
                if np.isfinite(lo) and np.isfinite(hi):
                    err = [[m - lo], [hi - m]]
                ax.errorbar([x], [m], yerr=err, fmt="o", ms=4, color=c_col[c], capsize=2,
                            lw=0.9, label=c if i == 0 or not drawn else None)  # fmt: skip
                drawn = True
        if not drawn:
            note_on(ax, "no matched runs\nwith a value")
            notes.append(f"paired-difference panel '{metric}' empty: no matched runs")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(np.arange(len(surfaces)), surfaces, fontsize=8)
        ax.set_title(f"Δ {label}", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    for ax in axes[n:]:
        ax.set_visible(False)
    handles, lbls = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in lbls:
                handles.append(h)
                lbls.append(lab)
    if handles:
        fig.legend(handles, lbls, loc="outside lower center", ncol=len(lbls), fontsize=8)
    fig.suptitle(
        f"Paired difference against {reference} over matched runs (95 % bootstrap interval)",
        fontsize=10,
    )
    return save_figure(fig, path), notes
