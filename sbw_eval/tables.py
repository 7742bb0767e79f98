"""The schema of every table a run or a batch writes: one declaration per table.

Each table is a :class:`Table` of :class:`Column` s (name, pandas dtype, unit,
one-line doc), and everything else is derived from it: the column lists of the
runner and the scorer, the frame a list of rows becomes
(:meth:`Table.frame`), the arrow schema, with its pandas metadata, that the
writers build their tables under (:func:`arrow_schema`), the columns the
report reads as text or as flags, and the docs' column reference
(:func:`reference_markdown`, the per-segment table of
:mod:`sbw_eval.metrics.segments` checked against :func:`reference_rst`).

The tables:

* :data:`SEGMENTS`: one row per road segment of a run (``runs/<id>.segments.parquet``,
  ``segments.parquet``/``.csv``), written by :mod:`sbw_eval.metrics.segments`;
* :data:`EPISODES`: one row per run, failed runs included (``episodes.parquet``/``.csv``),
  rows made by :mod:`sbw_eval.batch.runner`;
* :data:`DECISIONS`: one row per driver decision (50 Hz), the ``steps`` of an
  :class:`~sbw_eval.history.EpisodeHistory`;
* :data:`HISTORIES`: the stored, decimated history of a run (``histories/<id>.parquet``,
  100 Hz by default, :func:`sbw_eval.history.write_stored_history`).  The 1 kHz
  kernel outputs it is decimated from are declared by the kernel's layout
  (:data:`sbw_eval.stack.layout.OUT_NAMES`, :data:`~sbw_eval.stack.layout.OUT_UNITS`)
  and :data:`sbw_eval.history.SAMPLES` makes a :class:`Table` of them.

This module imports neither the stack nor pandas' writers at import time, so
that every layer (the scorer, the batch, the report) may import it.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

DTYPES = ("float64", "int64", "Int64", "bool", "boolean", "object", "str")
"""The pandas dtypes a column may have: ``Int64`` and ``boolean`` are the
nullable ones; text is ``str`` (pandas' string dtype, ``large_string`` in
arrow: what a frame of Python strings gets) or ``object`` (``string`` in
arrow: the segment table keeps its text columns ``object``)."""
TEXT_DTYPES = ("object", "str")
FLAG_DTYPES = ("bool", "boolean")

_TYPE_WORDS = {"object": "str", "int64": "int", "Int64": "int or <NA>", "bool": "bool",
               "boolean": "bool or NA", "float64": "1", "str": "str"}  # fmt: skip
"""What the reference shows in the unit column of a column without a unit."""
_PLACEHOLDER: dict[str, Any] = {"float64": 0.0, "int64": 0, "Int64": 0, "bool": False,
                                "boolean": False, "object": "", "str": ""}  # fmt: skip
"""A value of each dtype (the one-row frame :func:`arrow_schema` is built from)."""


@dataclass(frozen=True, kw_only=True)
class Column:
    """One column of a table.

    Attributes
    ----------
    name
        Column name (it carries the unit, ``duration_s``).
    dtype
        Its pandas dtype, one of :data:`DTYPES`.
    unit
        Unit of the values (``"1"``: dimensionless); empty for text, flags and counts.
    doc
        What it holds, one line.
    """

    name: str
    dtype: str
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"column {self.name!r}: the name must be an identifier")
        if self.dtype not in DTYPES:
            raise ValueError(f"column {self.name}: dtype {self.dtype!r} is not one of {DTYPES}")

    @property
    def unit_text(self) -> str:
        """The unit, or the kind of value where it has none (``str``, ``bool or NA``)."""
        return self.unit or _TYPE_WORDS[self.dtype]


@dataclass(frozen=True, kw_only=True)
class Table:
    """A table's columns, in order.

    Attributes
    ----------
    name
        The table (``segments``).
    doc
        What a row is and where the table is written.
    columns
        The columns in file order; names unique.
    """

    name: str
    doc: str
    columns: tuple[Column, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.columns]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"table {self.name}: needs columns with unique names")

    @property
    def names(self) -> tuple[str, ...]:
        """Column names in order."""
        return tuple(c.name for c in self.columns)

    @property
    def dtypes(self) -> dict[str, str]:
        """Pandas dtype by column name."""
        return {c.name: c.dtype for c in self.columns}

    def of(self, *dtypes: str) -> tuple[str, ...]:
        """Names of the columns of the given dtypes, in order."""
        return tuple(c.name for c in self.columns if c.dtype in dtypes)

    def __getitem__(self, name: str) -> Column:
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(name)

    def frame(self, values: Mapping[str, Sequence[Any]]) -> pd.DataFrame:
        """A frame of the columns, each built in its dtype from its values.

        ``values`` maps every column name to its values (a missing value
        NaN, or ``None``/``NA`` in a nullable column); the frame is the one
        ``pd.DataFrame(rows, columns=names).astype(dtypes)`` would make, built
        a column at a time (cheaper, and a text column stays ``object``).
        """
        return pd.DataFrame(
            {c.name: _column(values[c.name], c.dtype) for c in self.columns},
            columns=list(self.names),
        )

    def arrow_table(self, values: Mapping[str, Sequence[Any]]) -> Any:
        """The arrow table ``Table.from_pandas(self.frame(values))`` makes, without the frame.

        For values already of their column's kind (text ``str``, flags ``bool``,
        integers ``int`` or, nullable, ``None``; a NaN float stored as null, as
        pandas stores it) and at least one row; the schema is :func:`arrow_schema`.
        """
        import pyarrow as pa

        # the float columns as slices of one arrow array (a few µs per column saved)
        floats = [c.name for c in self.columns if c.dtype == "float64"]
        rows = len(values[floats[0]]) if floats else 0
        packed: dict[str, Any] = {}
        if rows:
            block = np.array([values[name] for name in floats], dtype=np.float64)
            whole = pa.array(block.ravel(), from_pandas=True)  # NaN → null, as from_pandas
            packed = {name: whole.slice(i * rows, rows) for i, name in enumerate(floats)}
        arrays = [
            packed[c.name] if c.name in packed else _arrow_array(values[c.name], c.dtype)
            for c in self.columns
        ]
        return pa.Table.from_arrays(arrays, schema=arrow_schema(self))


def _column(values: Sequence[Any], dtype: str) -> Any:
    """One column of :meth:`Table.frame` in its dtype."""
    if dtype == "object":  # kept object (pandas would infer its string dtype from an array)
        return pd.Series(values, dtype=object)
    if dtype == "str":
        return pd.Series(values, dtype="str")
    if dtype in ("float64", "int64", "bool"):
        return np.array(values, dtype=dtype)
    if dtype == "Int64":
        return pd.array(values, dtype="Int64")
    return pd.array(values, dtype="boolean")


def _arrow_array(values: Sequence[Any], dtype: str) -> Any:
    """One column of :meth:`Table.arrow_table`."""
    import pyarrow as pa

    if dtype == "float64":  # NaN → null, as from_pandas stores it
        return pa.array(np.array(values, dtype=np.float64), from_pandas=True)
    if dtype == "object":
        return pa.array(values, type=pa.string())
    if dtype == "str":
        return pa.array(values, type=pa.large_string())
    if dtype in ("int64", "bool"):
        return pa.array(np.array(values, dtype=dtype))
    if dtype == "Int64":
        return pa.array([None if v is None else int(v) for v in values], pa.int64())
    return pa.array([None if v is None or v is pd.NA else bool(v) for v in values], pa.bool_())


@functools.cache
def arrow_schema(table: Table) -> Any:
    """The arrow schema (with its pandas metadata) ``Table.from_pandas`` gives a frame of ``table``.

    Built once per process from a one-row :meth:`Table.frame` whose every
    column holds a value: the schema, and the pandas metadata in it, depend
    only on the columns' dtypes, not on their values, as long as no text
    column is wholly missing.
    """
    import pyarrow as pa

    row = {c.name: [_PLACEHOLDER[c.dtype]] for c in table.columns}
    return pa.Table.from_pandas(table.frame(row), preserve_index=False).schema


def from_layout(name: str, doc: str, columns: Iterable[Any]) -> Table:
    """A float table of a kernel array's labelled columns (``label``, ``unit``, ``doc``)."""
    return Table(
        name=name,
        doc=doc,
        columns=tuple(
            Column(name=c.label, dtype="float64", unit="1" if c.unit == "-" else c.unit, doc=c.doc)
            for c in columns
        ),
    )


# ------------------------------------------------------------------ the reference in the docs
def reference_rst(table: Table, definition_rule: int = 44) -> str:
    """The table's columns as a reStructuredText simple table (name, unit, definition).

    The last column's text may run past its rule (``definition_rule`` [characters]),
    as reStructuredText allows.
    """
    w = (
        max(len("Column"), *(len(c.name) for c in table.columns)),
        max(len("Unit"), *(len(c.unit_text) for c in table.columns)),
        definition_rule,
    )
    rule = " ".join("=" * n for n in w)
    head = f"{'Column':<{w[0]}} {'Unit':<{w[1]}} Definition"
    rows = [f"{c.name:<{w[0]}} {c.unit_text:<{w[1]}} {c.doc}".rstrip() for c in table.columns]
    return "\n".join([rule, head, rule, *rows, rule]) + "\n"


def _cell(text: str) -> str:
    """Text for a Markdown table cell (a ``|`` escaped, ``<`` as an entity)."""
    return text.replace("|", "\\|").replace("<", "&lt;")


def reference_markdown(tables: Iterable[Table]) -> str:
    """The docs page of the tables' columns (Markdown, one section per table)."""
    parts = [
        "# Table columns\n",
        "Generated from `sbw_eval.tables` when the site is built: the declaration the "
        "writers, the report and these docs share.  A unit `1` is dimensionless; a "
        "column without a unit shows its kind of value (`str`, `int`, `bool`, `or NA`: "
        "nullable).\n",
    ]
    for t in tables:
        parts.append(f"## {t.name}\n\n{t.doc}\n")
        lines = ["| Column | dtype | Unit | Definition |", "|---|---|---|---|"]
        lines += [
            f"| `{c.name}` | {c.dtype} | {_cell(c.unit_text)} | {_cell(c.doc)} |" for c in t.columns
        ]
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def _c(name: str, dtype: str, unit: str, doc: str) -> Column:
    return Column(name=name, dtype=dtype, unit=unit, doc=doc)


_F, _S, _T, _B = "float64", "object", "str", "bool"

SEGMENTS = Table(
    name="segments",
    doc="One row per road segment of a run (`runs/<run_id>.segments.parquet`, and all runs' "
    "in `segments.parquet`/`.csv`); the rules behind each metric are in "
    "`sbw_eval.metrics.segments`.",
    columns=(
        _c("run_id", _S, "", "meta['run_id']"),
        _c("scenario", _S, "", "meta['scenario']"),
        _c("env", _S, "", "meta['env']"),
        _c("controller", _S, "", "meta['controller']"),
        _c("actuator", _S, "", "meta['actuator'] (hand-wheel actuator, \"direct\")"),
        _c("driver", _S, "", "meta['driver']"),
        _c("faults", _S, "", "meta['faults'] (fault preset, default \"nominal\")"),
        _c("seed", "Int64", "", "meta['seed'] (<NA> when None)"),
        _c("segment_index", "int64", "", "0, 1, ... in time order"),
        _c("segment_id", _S, "", "road segment id of its decisions"),
        _c("surface", _S, "", "surface at the segment's first decision"),
        _c("mu", _F, "1", "road μ at the segment's first decision"),
        _c("start_s", _F, "s", "time of the segment's first sample"),
        _c("end_s", _F, "s", "end of the segment's last decision"),
        _c("duration_s", _F, "s", "end_s − start_s"),
        _c("speed_min_kph", _F, "km/h", "least speed over the segment"),
        _c("speed_max_kph", _F, "km/h", "largest speed over the segment"),
        _c("grip_demand_ratio", _F, "1", "peak of |a_y| / (μ·g) over the segment"),
        # feel
        _c("torque_at_zero_deg_nm", _F, "N·m", "mean |T_sw| where the angle crosses 0 deg"),
        _c("torque_gradient_nm_per_deg", _F, "N·m/deg",
           "on-centre slope of T_sw against the angle"),
        _c("hysteresis_area_nm_deg", _F, "N·m·deg", "mean T_sw–angle loop area per cycle"),
        _c("hysteresis_width_deg", _F, "deg", "angle width of the loop at zero torque"),
        _c("hysteresis_torque_width_nm", _F, "N·m", "torque width of the loop at 0 deg"),
        _c("steering_sensitivity_g_per_100deg", _F, "g/100 deg",
           "on-centre slope of a_y against the angle"),
        _c("transition_torque_deadband_deg", _F, "deg",
           "angle where T_sw first exceeds 10 % of final"),
        _c("transition_torque_at_5deg_nm", _F, "N·m", "T_sw where the ramp first reaches 5 deg"),
        _c("transition_torque_at_10deg_nm", _F, "N·m", "T_sw where the ramp first reaches 10 deg"),
        _c("transition_gradient_5_10_nm_per_deg", _F, "N·m/deg", "(T(10 deg) − T(5 deg)) / 5 deg"),
        _c("return_overshoot_deg", _F, "deg", "swing past the centre after the release"),
        _c("return_remaining_deg", _F, "deg", "|angle| 4 s after the release"),
        _c("return_window_complete", "boolean", "",
           "the run lasted the whole 4 s window (NA: no release)"),
        _c("hf_torque_rms_nm", _F, "N·m", "RMS of T_sw in the 5–50 Hz band"),
        _c("min_margin_5_33a", _F, "N·m·s/rad", "least margin of (5.33a) over the segment"),
        _c("min_margin_5_35", _F, "N·m", "least margin of (5.35) over the segment"),
        _c("loop_verdict", _S, "", "whole loop \"stable\" or \"unstable\" (Rules)"),
        _c("loop_verdict_reason", _S, "", "why not \"stable\" (\"\" when stable; Rules)"),
        _c("min_rack_loop_margin", _F, "1/s", "least decay rate of the sampled rack loop (Rules)"),
        _c("generated_energy_j", _F, "J", "energy generated by the rendering (Rules)"),
        _c("limit_cycle", _B, "", "small sustained oscillation hands off"),
        # estimator
        _c("identifiable", _B, "", "the segment excites the stiffness ratio"),
        _c("excitation_rad", _F, "rad", "rack-steer excitation θ_exc of the segment"),
        _c("converged", _B, "", "estimate inside the band of the truth at the end"),
        _c("convergence_time_s", _F, "s", "segment start to entering the band for good"),
        _c("est_rmse", _F, "1", "RMS of estimate − settled truth"),
        _c("est_bias", _F, "1", "mean of estimate − settled truth"),
        _c("est_final_error", _F, "1", "estimate − settled truth at the segment end"),
        _c("estimate_error", _F, "1", "est_final_error / settled truth (|truth| >= 0.02)"),
        _c("final_estimated_stiffness_ratio", _F, "1", "est_stiffness_ratio at the last sample"),
        _c("settled_true_stiffness_ratio", _F, "1",
           "least-squares truth over the segment's last 3.33 s"),
        _c("final_rho_d", _F, "1", "ρ_d at the segment's last sample"),
        _c("final_rho_f", _F, "1", "ρ_f at the segment's last sample"),
        _c("final_rho_k", _F, "1", "ρ_k at the segment's last sample"),
        _c("final_gamma", _F, "1", "IIR coefficient γ at the last sample"),
    ),
)  # fmt: skip
"""Per-segment scores (:func:`sbw_eval.metrics.segments.score_segments`)."""

EPISODES = Table(
    name="episodes",
    doc="One row per run, failed runs included (`episodes.parquet`/`.csv`; the row is in the "
    "run record `runs/<run_id>.json` too).",
    columns=(
        _c("run_id", _T, "", "the run's id in the sweep"),
        _c("scenario", _T, "", "scenario name"),
        _c("env", _T, "", "environment id (sbw/Road-v0, …)"),
        _c("controller", _T, "", "hand-wheel controller"),
        _c("actuator", _T, "", "hand-wheel actuator (\"direct\")"),
        _c("driver", _T, "", "driver"),
        _c("surface", _T, "", "surface label of the run (its segments' surfaces, sorted)"),
        _c("speed_kph", _F, "km/h", "start speed of the scenario"),
        _c("faults", _T, "", "fault preset (\"nominal\")"),
        _c("seed", "int64", "", "the scenario's seed"),
        _c("status", _T, "", "\"ok\" or \"failed\""),
        _c("error", _T, "", "`Type: message` of a failed run, empty otherwise"),
        _c("end_reason", _T, "", "why the episode ended (envs.ego.END_REASONS, error, timeout)"),
        _c("requested_duration_s", _F, "s", "the scenario's duration_s"),
        _c("duration_s", _F, "s", "simulated duration (NaN for a failed run)"),
        _c("collided", _B, "", "the ego car hit another"),
        _c("left_road", _B, "", "the ego car left the road"),
        _c("diverged", _B, "", "the simulation diverged (non-finite state)"),
        _c("diverged_at_s", _F, "s", "time it diverged (NaN: it did not)"),
        _c("max_abs_lateral_offset_m", _F, "m", "largest |lateral offset| over the decisions"),
        _c("n_segments", "int64", "", "segments scored (0 for a failed run)"),
    ),
)  # fmt: skip
"""Per-run rows (:func:`sbw_eval.batch.runner.run_scenario` and
:func:`~sbw_eval.batch.runner.failed_episode`)."""

DECISIONS = Table(
    name="decisions",
    doc="One row per driver decision (50 Hz): what the environment knew at the end of the "
    "step (`EpisodeHistory.steps`; decimated into the stored history).",
    columns=(
        _c("time_s", _F, "s", "end of the decision"),
        _c("s_m", _F, "m", "position along the route"),
        _c("lateral_offset_m", _F, "m", "lateral offset from the lane centre"),
        _c("mu", _F, "1", "road μ under the front axle"),
        _c("segment_id", _T, "", "road segment id"),
        _c("surface", _T, "", "surface of the segment"),
        _c("true_stiffness_ratio", _F, "1", "windowed ground truth (NaN while not identifiable)"),
        _c("speed_mps", _F, "m/s", "speed"),
    ),
)  # fmt: skip
"""The step table of a run (:func:`sbw_eval.batch.runner.drive_episode`)."""

HISTORIES = Table(
    name="histories",
    doc="The stored history of a run, decimated from the 1 kHz kernel outputs "
    "(`histories/<run_id>.parquet`, 100 Hz by default): per-sample columns at the sample "
    "time, per-decision columns the value at the end of the sample's decision.",
    columns=(
        _c("time_s", _F, "s", "sample time k·T"),
        _c("theta_deg", _F, "deg", "hand-wheel angle"),
        _c("omega_dps", _F, "deg/s", "hand-wheel rate"),
        _c("driver_torque_nm", _F, "N·m", "mean driver torque over the sample"),
        _c("motor_torque_nm", _F, "N·m", "hand-wheel motor torque delivered"),
        _c("rack_load_nm", _F, "N·m", "rack load of the truth vehicle"),
        _c("mu", _F, "1", "friction coefficient"),
        _c("estimated_stiffness_ratio", _F, "1", "estimated stiffness ratio Δ̂_k"),
        _c("true_stiffness_ratio", _F, "1", "windowed ground truth of the decision"),
        _c("rho_d", _F, "1", "update ratio ρ_d"),
        _c("rho_f", _F, "1", "update ratio ρ_f"),
        _c("rho_k", _F, "1", "update ratio ρ_k"),
        _c("gamma", _F, "1", "hand-wheel IIR coefficient γ"),
        _c("margin_5_33a", _F, "N·m·s/rad", "passivity margin (5.33a)"),
        _c("margin_5_35", _F, "N·m", "passivity margin (5.35)"),
        _c("speed_kph", _F, "km/h", "speed"),
        _c("lateral_acc_mps2", _F, "m/s²", "lateral acceleration"),
        _c("lateral_offset_m", _F, "m", "lateral offset of the decision"),
        _c("segment_id", _T, "", "road segment id of the decision"),
    ),
)  # fmt: skip
"""The stored (decimated) history (:func:`sbw_eval.history.stored_history`)."""

TABLES = (SEGMENTS, EPISODES, DECISIONS, HISTORIES)
"""Every declared table, in the order of the docs' reference."""
