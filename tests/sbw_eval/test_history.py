"""The stored history table: written a row group at a time, read back as the whole frame."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sbw_eval import history as H
from sbw_eval.batch.runner import drive_episode
from sbw_eval.errors import ParameterError
from sbw_eval.spool import SampleSpool
from sbw_eval.stack import kernel as K
from scenarios.schema import scenario_from_dict

SCENARIO = {
    "name": "h", "env": "road", "duration_s": 3.0, "seed": 2, "controller": "proposed",
    "speed": {"kph": 60.0}, "segments": [{"length_m": 20.0, "surface": "dry"},
                                         {"length_m": 400.0, "surface": "wet"}],
    "driver": {"name": "model-based", "params": {"weave_amplitude_rad": 0.3}},
}  # fmt: skip


@pytest.fixture(scope="module")
def episode():
    history, _ = drive_episode(scenario_from_dict(SCENARIO), "h")
    return history


def test_a_run_streams_its_samples_to_a_spool(episode):
    assert isinstance(episode.samples, SampleSpool)
    n = len(episode.steps) * episode.samples_per_step
    assert episode.samples.shape == (n, len(K.OUT_NAMES))
    assert list(episode.steps["segment_id"].unique()) == ["0", "1"]


def test_written_groups_read_back_as_the_whole_frame(episode, tmp_path, monkeypatch):
    monkeypatch.setattr(H, "STORED_ROWS_PER_GROUP", 70)  # several groups, a ragged last one
    path = tmp_path / "h.parquet"
    rows = H.write_stored_history(episode, path)
    whole = H.stored_history(episode)
    assert rows == len(whole) == 300
    assert pq.ParquetFile(path).num_row_groups == 5
    back = pd.read_parquet(path)
    pd.testing.assert_frame_equal(back, whole, check_exact=True)
    # the same table as writing the whole frame at once
    whole.to_parquet(tmp_path / "w.parquet", index=False)
    pd.testing.assert_frame_equal(back, pd.read_parquet(tmp_path / "w.parquet"), check_exact=True)


def test_a_rate_that_does_not_divide_is_named(episode, tmp_path):
    with pytest.raises(ParameterError, match="rate_hz"):
        H.write_stored_history(episode, tmp_path / "x.parquet", rate_hz=300.0)
    with pytest.raises(ParameterError, match="rate_hz"):
        H.stored_history(episode, rate_hz=3000.0)


def _through_the_frame(history, every, start, stop):
    return pa.Table.from_pandas(H._stored_rows(history, every, start, stop), preserve_index=False)


def test_the_stored_table_is_the_one_pandas_makes_of_the_frame(episode):
    """Built from the arrays without the frame: same schema, pandas metadata and values."""
    samples = np.array(episode.samples[0 : episode.samples.shape[0]])
    samples[9, K.O_THETA] = np.nan  # a stored sample (k % 10 == 9): null, as pandas stores it
    history = replace(episode, samples=samples)
    every, n = H._decimation(history, 100.0), samples.shape[0]
    for start, stop in ((0, n), (317, 1234), (5, 5)):  # the whole, a piece, an empty piece
        have, want = (
            H._stored_table(history, every, start, stop),
            _through_the_frame(history, every, start, stop),
        )
        assert have.equals(want, check_metadata=True)
    assert H._stored_table(history, every, 0, n).column("theta_deg").null_count == 1


def test_the_file_is_the_one_written_through_the_frame(episode, tmp_path, monkeypatch):
    monkeypatch.setattr(H, "STORED_ROWS_PER_GROUP", 70)
    H.write_stored_history(episode, tmp_path / "arrays.parquet")
    monkeypatch.setattr(H, "_stored_table", _through_the_frame)
    H.write_stored_history(episode, tmp_path / "frame.parquet")
    assert (tmp_path / "arrays.parquet").read_bytes() == (tmp_path / "frame.parquet").read_bytes()


def _frame_values(steps: pd.DataFrame, name: str) -> np.ndarray:
    """What the readers took of the frame before the columns were kept."""
    if name in ("segment_id", "surface"):
        return H.text_values(steps[name])
    return steps[name].to_numpy(float)


def test_a_runs_step_columns_are_read_without_the_frame_and_equal_it():
    """A run hands its step columns over (StepColumns): read as the frame's, frame built lazily."""
    from sbw_eval.metrics.segments import score_segment_rows, segments_frame

    history, _ = drive_episode(scenario_from_dict({**SCENARIO, "duration_s": 1.5}), "c")
    columns = history.__dict__["_step_columns"]
    assert isinstance(columns, H.StepColumns)
    rows = score_segment_rows(history)
    table = H._stored_table(history, 10, 0, history.samples.shape[0])
    assert "_steps_frame" not in history.__dict__  # scored and stored without the frame
    steps = history.steps
    assert steps is history.steps  # built once, kept
    assert list(steps.columns) == list(H.STEP_COLUMNS)
    text = ("segment_id", "surface")
    assert {c: str(t) for c, t in steps.dtypes.items()} == {
        c: "str" if c in text else "float64" for c in H.STEP_COLUMNS
    }
    assert list(steps["segment_id"].unique()) == ["0", "1"]
    for name in H.STEP_COLUMNS:
        have, want = history.step_values(name), _frame_values(steps, name)
        assert have.dtype == want.dtype
        np.testing.assert_array_equal(have, want)
        per_sample = np.repeat(steps[name].to_numpy(), history.samples_per_step)
        np.testing.assert_array_equal(history.per_sample(name), per_sample)
    # the same history from its frame (how a user builds one): same rows, same stored table
    framed = replace(history, steps=steps.copy())
    assert "_step_columns" not in framed.__dict__
    for name in H.STEP_COLUMNS:
        np.testing.assert_array_equal(framed.step_values(name), history.step_values(name))
    pd.testing.assert_frame_equal(
        segments_frame(score_segment_rows(framed)), segments_frame(rows), check_exact=True
    )
    assert H._stored_table(framed, 10, 0, framed.samples.shape[0]).equals(table, True)


def test_step_columns_are_checked():
    numbers = {c: np.zeros(2) for c in H.STEP_COLUMNS if c not in ("segment_id", "surface")}
    H.StepColumns(numbers, {"segment_id": ["0", "0"], "surface": ["dry", "dry"]})
    with pytest.raises(ParameterError, match="lengths"):
        H.StepColumns(numbers, {"segment_id": ["0"], "surface": ["dry", "dry"]})
    with pytest.raises(ParameterError, match="columns"):
        H.StepColumns(numbers, {"segment_id": ["0", "0"]})
    with pytest.raises(ParameterError, match="str"):
        H.StepColumns(numbers, {"segment_id": ["0", "0"], "surface": ["dry", None]})


def test_a_run_with_a_label_other_than_text_keeps_its_frame():
    """The runner hands over the frame itself (which converts such a value as it did)."""
    from sbw_eval.batch.runner import _step_columns

    frame = _step_columns(np.zeros((6, 2)), ["0", "0"], ["dry", None])  # type: ignore[list-item]
    assert isinstance(frame, pd.DataFrame)
    assert list(frame.columns) == list(H.STEP_COLUMNS)
    kept = _step_columns(np.zeros((6, 2)), ["0", "0"], ["dry", "dry"])
    assert isinstance(kept, H.StepColumns)
    pd.testing.assert_frame_equal(kept.frame(), frame.assign(surface=["dry", "dry"]))
