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
