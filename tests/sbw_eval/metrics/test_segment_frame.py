"""The segment frame is the frame ``DataFrame(rows).astype`` gave; the rows' arrow table its bytes.

The frame is built a column at a time; the arrow table built from the rows
without a frame writes that frame's parquet bytes.
"""

import hashlib
import io
import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sbw_eval.batch.runner import drive_episode
from sbw_eval.metrics import segments as S
from scenarios.sweep import load_sweep, substitute
from tests.support import SMOKE_SWEEP as SMOKE


def _by_astype(rows):
    return pd.DataFrame(rows, columns=list(S.SEGMENT_COLUMNS)).astype(S._DTYPES)


def _parquet_sha(df):
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return hashlib.sha256(buf.getvalue()).hexdigest()


def _rows(history):
    ids, release = S._meta(history), S._release_sample(history)
    resolution = S._resolution_rad(history)
    return [
        S._score_one(history, ids, i, seg, release, resolution)
        for i, seg in enumerate(S.cut_segments(history))
    ]


@pytest.fixture(scope="module")
def rows():
    _, runs = load_sweep(SMOKE)
    run = next(r for r in runs if r.scenario.env == "road")
    history, _ = drive_episode(substitute(run.scenario, duration_s=2.0), run.run_id)
    return _rows(history)


@pytest.mark.parametrize("missing", [None, "seed", "return_window_complete", "limit_cycle",
                                     "surface"])  # fmt: skip
def test_the_frame_and_its_parquet_bytes_are_unchanged(rows, missing):
    rows = [dict(r) for r in rows]
    if missing is not None:  # a key a row lacks is NaN (a bool column's NaN reads True)
        for r in rows:
            r.pop(missing, None)
        rows[0][S.SEGMENT_COLUMNS[-1]] = None
    want, have = _by_astype(rows), S._frame(rows)
    pd.testing.assert_frame_equal(have, want, check_exact=True)
    assert _parquet_sha(have) == _parquet_sha(want)


def test_no_rows_give_the_same_empty_frame():
    pd.testing.assert_frame_equal(S._frame([]), _by_astype([]))
    assert _parquet_sha(S._frame([])) == _parquet_sha(_by_astype([]))


def _table_sha(table):
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="snappy")  # what a batch worker writes
    return hashlib.sha256(buf.getvalue()).hexdigest()


@pytest.mark.parametrize("missing", [None, "seed", "return_window_complete", "limit_cycle",
                                     "surface"])  # fmt: skip
def test_the_arrow_table_writes_the_frame_s_parquet_bytes(rows, missing):
    rows = [dict(r) for r in rows]
    if missing is not None:  # not plain rows: the table goes through the frame
        for r in rows:
            r.pop(missing, None)
        rows[0][S.SEGMENT_COLUMNS[-1]] = None
    assert S._plain_rows(rows) is (missing is None)
    table = S.segments_table(rows)
    want = pa.Table.from_pandas(S._frame(rows), preserve_index=False)
    assert table.equals(want, check_metadata=True)
    assert _table_sha(table) == _parquet_sha(S._frame(rows))


def test_plain_rows_with_missing_values_give_the_frame_s_nulls(rows):
    """NaN, None and NA in plain rows: stored as the frame stores them (nulls), byte for byte."""
    base = rows[0]
    rows = [dict(base, segment_index=i) for i in range(3)]
    rows[0].update(seed=None, return_window_complete=pd.NA, hf_torque_rms_nm=math.nan)
    rows[1].update(return_window_complete=True, est_rmse=np.float64(0.25), start_s=1)
    rows[2].update(return_window_complete=None, converged=np.True_, mu=math.nan)
    assert S._plain_rows(rows)
    table = S.segments_table(rows)
    assert table.column("seed").null_count == 1
    assert table.column("return_window_complete").null_count == 2
    assert table.column("hf_torque_rms_nm").null_count >= 1
    assert table.equals(pa.Table.from_pandas(S._frame(rows), preserve_index=False),
                        check_metadata=True)  # fmt: skip
    assert _table_sha(table) == _parquet_sha(S._frame(rows))


def test_no_rows_give_the_same_empty_table():
    assert not S._plain_rows([])
    assert _table_sha(S.segments_table([])) == _parquet_sha(S._frame([]))


def test_the_frame_of_the_rows_is_score_segments():
    _, runs = load_sweep(SMOKE)
    run = next(r for r in runs if r.scenario.env == "road")
    history, _ = drive_episode(substitute(run.scenario, duration_s=0.5), run.run_id)
    pd.testing.assert_frame_equal(
        S.segments_frame(S.score_segment_rows(history)), S.score_segments(history),
        check_exact=True,
    )  # fmt: skip
