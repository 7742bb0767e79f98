"""The time history of one episode: what the scorer reads and the batch stores.

An :class:`EpisodeHistory` holds the full 1 kHz kernel output of an episode
(columns :data:`SAMPLES`, names :data:`sbw_eval.stack.layout.OUT_NAMES`: the state at the start of
each sample), one row per driver decision of what the environment knew at
the end of that step (position along the route, the road
segment and its μ, the windowed ground truth of the stiffness ratio), and the
run's metadata.  Sample ``k`` belongs to decision ``k // samples_per_step`` and
happens at ``k · sample_time_s``; decision ``j`` ends at
``(j + 1) · samples_per_step · sample_time_s`` (its ``time_s``).

:func:`stored_history` decimates it to the table written per run
(:data:`STORED_COLUMNS`, 100 Hz by default): enough for the chapter-7 style
plots, a few hundred kB per minute instead of 16 MB.  Its per-sample columns
are stamped with their sample time ``k · T``; its per-decision columns
(lateral offset, truth, segment) carry the value at the end of the decision
the sample belongs to.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sbw_eval.errors import ParameterError
from sbw_eval.spool import SampleSpool
from sbw_eval.stack import kernel as K
from sbw_eval.stack.layout import OUT
from sbw_eval.tables import DECISIONS, HISTORIES, TEXT_DTYPES, arrow_schema, from_layout

SAMPLES = from_layout(
    "samples",
    "The 1 kHz kernel outputs of an episode (`EpisodeHistory.samples`, the state at the start "
    "of each sample), declared by the kernel's layout (`sbw_eval.stack.layout.OUT`).",
    OUT,
)
"""The columns of :attr:`EpisodeHistory.samples` (names :data:`sbw_eval.stack.layout.OUT_NAMES`)."""

STEP_COLUMNS = DECISIONS.names
"""Columns of :attr:`EpisodeHistory.steps` (:data:`sbw_eval.tables.DECISIONS`; ``segment_id``
and ``surface`` are strings; ``true_stiffness_ratio`` is NaN while not identifiable)."""

STORED_COLUMNS = HISTORIES.names
"""Columns of the stored (decimated) history table (:data:`sbw_eval.tables.HISTORIES`)."""


_TEXT_STEP_COLUMNS = DECISIONS.of(*TEXT_DTYPES)
"""The text columns of the step table (``segment_id``, ``surface``); the others are floats."""


@dataclass(frozen=True)
class StepColumns:
    """An episode's step table as its columns, before (or without) its frame.

    What :func:`sbw_eval.batch.runner.drive_episode` fills, given as the
    ``steps`` of an :class:`EpisodeHistory`: the history's readers (the
    scorer, the stored history, :meth:`EpisodeHistory.step_values`) read these
    arrays, and :attr:`EpisodeHistory.steps` is built from them
    (:meth:`frame`) only when asked for, the frame that was built before
    every run (building it and reading it back a column at a time cost some
    10 % of a one-second run).

    Attributes
    ----------
    numbers
        The float columns (every column of :data:`STEP_COLUMNS` but the
        text ones; units as :data:`sbw_eval.tables.DECISIONS` declares), 1-D
        arrays of one length.
    text
        The text columns (``segment_id``, ``surface``): lists of ``str`` of
        that length.
    """

    numbers: dict[str, np.ndarray]
    text: dict[str, list[str]]

    def __post_init__(self) -> None:
        names = (*self.numbers, *self.text)
        if sorted(names) != sorted(STEP_COLUMNS) or set(self.text) != set(_TEXT_STEP_COLUMNS):
            raise ParameterError("steps", f"columns must be {list(STEP_COLUMNS)}, got {names}")
        lengths = {len(v) for v in self.numbers.values()} | {len(v) for v in self.text.values()}
        if len(lengths) != 1:
            raise ParameterError("steps", f"columns of different lengths {sorted(lengths)}")
        if not all(type(v) is str for values in self.text.values() for v in values):
            raise ParameterError("steps", "text columns must hold str values only")
        arrays = {c: np.array(v, dtype=object) for c, v in self.text.items()}
        object.__setattr__(self, "_text_arrays", arrays)  # what text_values reads of the frame

    def __len__(self) -> int:
        """Decisions [-]."""
        return len(self.numbers["time_s"])

    def values(self, name: str) -> np.ndarray:
        """A column's values, as :meth:`EpisodeHistory.step_values` gives them.

        Parameters
        ----------
        name
            A column of :data:`STEP_COLUMNS`.

        Returns
        -------
        numpy.ndarray
            float64 for a number column (its unit), ``str`` objects for a text one.
        """
        text: dict[str, np.ndarray] = self.__dict__["_text_arrays"]
        return text[name] if name in text else self.numbers[name]

    def frame(self) -> pd.DataFrame:
        """The step table: columns :data:`STEP_COLUMNS`, in their order (the floats float64)."""
        # the columns handed over in their order (a frame told `columns=` reorders: dearer)
        return pd.DataFrame(
            {c: self.text[c] if c in self.text else self.numbers[c] for c in STEP_COLUMNS}
        )


class _StepTable:
    """:attr:`EpisodeHistory.steps`: the frame given, or the one of its :class:`StepColumns`.

    A data descriptor: the history's ``__init__`` sets the field through it
    (``object.__setattr__``), and the frame of columns given is built on
    first access and kept.  The field itself is declared without a default;
    the descriptor is put on the class after :func:`~dataclasses.dataclass`
    made it.
    """

    def __get__(self, history: EpisodeHistory | None, owner: type | None = None) -> pd.DataFrame:
        if history is None:  # a dataclass field without a default
            raise AttributeError("steps")
        kept = history.__dict__
        frame: pd.DataFrame | None = kept.get("_steps_frame")
        if frame is None:
            frame = kept["_steps_frame"] = kept["_step_columns"].frame()
        return frame

    def __set__(self, history: EpisodeHistory, value: pd.DataFrame | StepColumns) -> None:
        if isinstance(value, StepColumns):
            history.__dict__["_step_columns"] = value
        else:
            history.__dict__["_steps_frame"] = value


@dataclass(frozen=True)
class EpisodeHistory:
    """One episode's time history.

    Attributes
    ----------
    meta
        Run metadata: ``run_id``, ``scenario``, ``env``, ``controller``,
        ``driver``, ``seed`` and, when the driver has them, ``release_s``
        (time the hands-off driver lets go [s]) and ``ramp`` (``True`` for a
        constant-rate transition driver).
    samples
        ``(n, N_OUT)`` kernel outputs at 1 kHz: an array, or the
        :class:`~sbw_eval.spool.SampleSpool` an episode run streamed them to
        (same values; indexed the same way, a column at a time).
    steps
        One row per decision, columns :data:`STEP_COLUMNS`: a frame.  Given
        as :class:`StepColumns` (what a run fills), the frame is built from
        them on first access and the history's own readers
        (:meth:`step_values`) read the columns without it.
    samples_per_step
        Samples per decision.
    sample_time_s
        Sample time [s].
    hand_wheel_inertia_kgm2
        Hand-wheel inertia [kg·m²] (for the stored-energy bookkeeping).
    """

    meta: dict[str, Any]
    samples: np.ndarray | SampleSpool
    steps: _StepTable = _StepTable()  # a pd.DataFrame, given as one or as StepColumns
    # no default before these: the descriptor's class access raises AttributeError, which
    # dataclasses reads as "no default" (mypy takes the descriptor for one)
    samples_per_step: int  # type: ignore[misc]
    sample_time_s: float  # type: ignore[misc]
    hand_wheel_inertia_kgm2: float = 0.0019
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.samples.ndim != 2 or self.samples.shape[1] != K.N_OUT:
            raise ParameterError("samples", f"must be (n, {K.N_OUT}), got {self.samples.shape}")
        columns: StepColumns | None = self.__dict__.get("_step_columns")
        decisions = len(self.steps if columns is None else columns)
        if self.samples.shape[0] != decisions * self.samples_per_step:
            raise ParameterError(
                "steps",
                f"{decisions} steps × {self.samples_per_step} ≠ {self.samples.shape[0]} samples",
            )
        if columns is None:  # a StepColumns has them all
            missing = set(STEP_COLUMNS) - set(self.steps.columns)
            if missing:
                raise ParameterError("steps", f"missing columns {sorted(missing)}")

    @property
    def time_s(self) -> np.ndarray:
        """Time of every sample [s]."""
        return np.arange(self.samples.shape[0]) * self.sample_time_s

    def column(self, name: str) -> np.ndarray:
        """A kernel output column by its name in ``OUT_NAMES``."""
        try:
            return self.samples[:, K.OUT_NAMES.index(name)]
        except ValueError:
            raise ParameterError("column", f"unknown output {name!r}") from None

    def per_sample(self, step_column: str) -> np.ndarray:
        """A step column repeated onto the samples of each decision."""
        return np.repeat(self.step_values(step_column), self.samples_per_step)

    def step_values(self, name: str) -> np.ndarray:
        """A step column's values, read without the frame where the history has its columns.

        Parameters
        ----------
        name
            A column of :data:`STEP_COLUMNS`.

        Returns
        -------
        numpy.ndarray
            ``steps[name].to_numpy(float)`` (float64, the column's unit) for a
            number column, :func:`text_values` of it for a text one; from the
            :class:`StepColumns` the history was given when it was, the same
            values.
        """
        columns: StepColumns | None = self.__dict__.get("_step_columns")
        if columns is not None:
            return columns.values(name)
        column = self.steps[name]
        return text_values(column) if name in _TEXT_STEP_COLUMNS else column.to_numpy(float)


_STR_DTYPE = pd.Series([], dtype=str).dtype
"""pandas' default text dtype (what ``astype(str)`` gives)."""


def text_values(column: pd.Series) -> np.ndarray:
    """``column.astype(str).to_numpy()``, without the copy when it is text already.

    A step table's text columns are built in pandas' default text dtype, for
    which ``astype(str)`` is a copy of the same values (half of the cost of
    reading them, once per segment cut and once per stored history).
    """
    if column.dtype == _STR_DTYPE:
        return column.to_numpy()
    return column.astype(str).to_numpy()


def _decimation(history: EpisodeHistory, rate_hz: float) -> int:
    """Samples per stored row at ``rate_hz`` (which must divide the sample rate)."""
    every = round(1.0 / (rate_hz * history.sample_time_s))
    if every < 1 or abs(every * rate_hz * history.sample_time_s - 1.0) > 1e-9:
        raise ParameterError("rate_hz", f"must divide {1 / history.sample_time_s:g} Hz")
    return every


def _stored_rows(history: EpisodeHistory, every: int, start: int, stop: int) -> pd.DataFrame:
    """The stored rows of the samples ``k`` in ``[start, stop)`` with ``k % every == every − 1``."""
    return pd.DataFrame(_stored_columns(history, every, start, stop), columns=list(STORED_COLUMNS))


def _stored_table(history: EpisodeHistory, every: int, start: int, stop: int) -> Any:
    """:func:`_stored_rows` as the arrow table ``Table.from_pandas`` makes of it, without the frame.

    The columns' arrays go to arrow as they are (a NaN stored as null, as
    pandas stores it) under :func:`sbw_eval.tables.arrow_schema`: the same table, so the
    same parquet bytes, at a fraction of the cost.  An empty piece (its
    text column has no value to type it) goes through the frame.
    """
    import pyarrow as pa

    columns = _stored_columns(history, every, start, stop)
    if columns["time_s"].size == 0:
        return pa.Table.from_pandas(
            pd.DataFrame(columns, columns=list(STORED_COLUMNS)), preserve_index=False
        )
    schema = arrow_schema(HISTORIES)
    arrays = [pa.array(columns[f.name], type=f.type, from_pandas=True) for f in schema]
    return pa.Table.from_arrays(arrays, schema=schema)


def _stored_columns(
    history: EpisodeHistory, every: int, start: int, stop: int
) -> dict[str, np.ndarray]:
    """The columns of :func:`_stored_rows` (:data:`STORED_COLUMNS`) as arrays."""
    samples = history.samples
    first = start + (every - 1 - start) % every
    idx = np.arange(first, stop, every)
    step_of = idx // history.samples_per_step

    def col(j: int) -> np.ndarray:  # one decimated column (a spool reads only that column)
        return samples[first:stop:every, j]

    return {
        "time_s": idx * history.sample_time_s,
        "theta_deg": np.rad2deg(col(K.O_THETA)),
        "omega_dps": np.rad2deg(col(K.O_OMEGA)),
        "driver_torque_nm": col(K.O_TSW),
        "motor_torque_nm": col(K.O_TMOT),
        "rack_load_nm": col(K.O_RK_LOAD),
        "mu": col(K.O_MU),
        "estimated_stiffness_ratio": col(K.O_EST_K),
        "true_stiffness_ratio": history.step_values("true_stiffness_ratio")[step_of],
        "rho_d": col(K.O_RHO_D),
        "rho_f": col(K.O_RHO_F),
        "rho_k": col(K.O_RHO_K),
        "gamma": col(K.O_GAMMA),
        "margin_5_33a": col(K.O_M33A),
        "margin_5_35": col(K.O_M35),
        "speed_kph": 3.6 * col(K.O_SPEED),
        "lateral_acc_mps2": col(K.O_AY_),
        "lateral_offset_m": history.step_values("lateral_offset_m")[step_of],
        "segment_id": history.step_values("segment_id")[step_of],
    }


def stored_history(history: EpisodeHistory, rate_hz: float = 100.0) -> pd.DataFrame:
    """The decimated table stored per run (:data:`STORED_COLUMNS`).

    Parameters
    ----------
    history
        The episode.
    rate_hz
        Output rate [Hz]; must divide the sample rate.
    """
    return _stored_rows(history, _decimation(history, rate_hz), 0, history.samples.shape[0])


STORED_ROWS_PER_GROUP = 2_000
"""Rows per parquet row group of :func:`write_stored_history` (20 s at 100 Hz) [-]."""


def write_stored_history(history: EpisodeHistory, path: Path | Any, rate_hz: float = 100.0) -> int:
    """Write :func:`stored_history` to a parquet file a row group at a time.

    Parameters
    ----------
    history
        The episode.
    path
        The file written [parquet], or an open pyarrow output stream to write it to.
    rate_hz
        Output rate [Hz]; must divide the sample rate.

    Returns
    -------
    int
        Rows written.

    Notes
    -----
    The file reads back (:func:`pandas.read_parquet`) as the frame of
    :func:`stored_history`, value for value and dtype for dtype, but only
    :data:`STORED_ROWS_PER_GROUP` rows are in memory at a time, so that an
    hour-long episode is written in the memory of a minute's.
    """
    import pyarrow.parquet as pq

    every = _decimation(history, rate_hz)
    n = history.samples.shape[0]
    span = every * STORED_ROWS_PER_GROUP
    rows = 0
    writer: Any = None
    try:
        for start in range(0, max(n, 1), span):
            table = _stored_table(history, every, start, min(start + span, n))
            if writer is None:
                writer = pq.ParquetWriter(path, table.schema)
            writer.write_table(table)
            rows += table.num_rows
    finally:
        if writer is not None:
            writer.close()
    return rows
