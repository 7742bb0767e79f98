"""The disk-backed sample spool reads back exactly what was appended, in every indexing form."""

import os

import numpy as np
import pytest

from sbw_eval.errors import ParameterError
from sbw_eval.spool import SampleSpool


def filled(n: int, cols: int = 5, block: int = 7, piece: int = 3, seed: int = 0):
    """A spool and the array it holds, appended ``piece`` rows at a time."""
    data = np.random.default_rng(seed).normal(size=(n, cols))
    sp = SampleSpool(cols, block_rows=block)
    for a in range(0, n, piece):
        sp.append(data[a : a + piece])
    return sp, data


@pytest.mark.parametrize(("n", "block", "piece"), [(0, 4, 3), (1, 4, 3), (20, 4, 3), (23, 7, 5),
                                                   (50, 50, 50), (61, 8, 20)])  # fmt: skip
def test_round_trip_across_block_edges(n, block, piece):
    sp, data = filled(n, block=block, piece=piece)
    assert sp.shape == data.shape and len(sp) == n and sp.ndim == 2
    np.testing.assert_array_equal(np.asarray(sp), data)  # bit for bit (array_equal on floats)
    for j in range(data.shape[1]):
        np.testing.assert_array_equal(sp.column(j), data[:, j])


def test_every_indexing_form_matches_numpy():
    sp, data = filled(45, block=8, piece=4)
    idx = np.array([0, 3, 44, 17, 17, -1])
    cases = [
        (slice(None), 2), (slice(5, 30), 0), (slice(9, 44, 10), 4), (slice(-6, None), 1),
        (slice(30, 5), 3), (idx, 2),
    ]  # fmt: skip
    for rows, col in cases:
        np.testing.assert_array_equal(sp[rows, col], data[rows, col])
    np.testing.assert_array_equal(sp[7], data[7])
    np.testing.assert_array_equal(sp[-1], data[-1])
    assert sp[12, 3] == data[12, 3]
    np.testing.assert_array_equal(sp[10:20], data[10:20])
    np.testing.assert_array_equal(sp[1::9], data[1::9])
    np.testing.assert_array_equal(sp[idx], data[idx])


def test_a_stepped_read_keeps_no_full_column():
    sp, _ = filled(40, block=8)
    part = sp[3::10, 1]
    assert part.base is None  # a copy: the column read for it can be freed


def test_pending_rows_are_read_from_the_buffer():
    sp, data = filled(10, block=8, piece=10)  # 8 on disk, 2 in the buffer
    np.testing.assert_array_equal(sp[6:10, 0], data[6:10, 0])
    sp.append(data[:1])
    assert len(sp) == 11
    np.testing.assert_array_equal(sp[10], data[0])


def test_the_file_has_no_name_on_disk(tmp_path):
    sp2 = SampleSpool(3, block_rows=2, directory=str(tmp_path))
    sp2.append(np.ones((9, 3)))
    assert os.listdir(tmp_path) == []  # unlinked: nothing to leave behind if the process dies
    np.testing.assert_array_equal(sp2[:, 1], np.ones(9))
    sp2.close()
    assert len(sp2) == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"n_columns": 0}, "n_columns"), ({"n_columns": 2.0}, "n_columns"),
     ({"n_columns": 2, "block_rows": 0}, "block_rows")],
)  # fmt: skip
def test_bad_construction_is_named(kwargs, field):
    with pytest.raises(ParameterError) as err:
        SampleSpool(**kwargs)
    assert err.value.field == field


def test_bad_appends_and_indices_are_named():
    sp, _ = filled(12, cols=4)
    with pytest.raises(ParameterError, match="rows"):
        sp.append(np.zeros((3, 5)))
    with pytest.raises(ParameterError, match="rows"):
        sp.append(np.zeros(4))
    with pytest.raises(ParameterError, match="column"):
        sp.column(4)
    with pytest.raises(ParameterError, match="index"):
        sp[::-1, 0]
    with pytest.raises(ParameterError, match="index"):
        sp[:, 1.5]
    with pytest.raises(ParameterError, match="index"):
        sp[1, 2, 3]
    with pytest.raises(ParameterError, match="index"):
        sp[np.array([0.5]), 0]
    with pytest.raises(IndexError):
        sp[12]
    with pytest.raises(IndexError):
        sp[np.array([3, 12]), 0]
