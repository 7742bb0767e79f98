"""The segment frame built a column at a time is the frame ``DataFrame(rows).astype`` gave."""

import hashlib
import io

import pandas as pd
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
