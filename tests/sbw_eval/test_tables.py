"""One schema per table: the declarations of ``sbw_eval.tables`` and what is derived from them."""

import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from reports import compare, scorecard
from reports import report as R
from sbw_eval import history as H
from sbw_eval import tables as T
from sbw_eval.batch import runner
from sbw_eval.metrics import segments as S
from sbw_eval.stack import layout as L


def test_the_segment_reference_in_the_scorer_docstring_is_the_declaration():
    assert S.__doc__ is not None
    assert T.reference_rst(T.SEGMENTS) in S.__doc__


def test_the_column_lists_are_the_declarations():
    assert S.SEGMENT_COLUMNS == T.SEGMENTS.names
    assert runner.EPISODE_COLUMNS == T.EPISODES.names
    assert H.STEP_COLUMNS == T.DECISIONS.names
    assert H.STORED_COLUMNS == T.HISTORIES.names
    assert H.SAMPLES.names == L.OUT_NAMES


def test_a_failed_episode_row_has_every_declared_column_and_no_other():
    row = {"run_id": "r", "scenario": "s", "env": "road", "controller": "proposed",
           "driver": "weave", "surface": "dry", "speed_kph": 60.0, "faults": "nominal",
           "seed": 0, "duration_s": 2.0}  # fmt: skip
    assert tuple(runner.failed_episode(row, "ValueError: x")) == T.EPISODES.names


def test_the_stored_history_keeps_the_kernel_units_of_the_outputs_it_copies():
    copied = ("driver_torque_nm", "motor_torque_nm", "rack_load_nm", "mu", "rho_d", "rho_f",
              "rho_k", "gamma")  # fmt: skip
    for name in copied:
        assert T.HISTORIES[name].unit == H.SAMPLES[name].unit, name
    assert H.SAMPLES["theta_rad"].unit == "rad" and H.SAMPLES["mu"].unit == "1"


def _rows(n):
    out = []
    for i in range(n):
        row = {c: float(i) + 0.5 for c in T.SEGMENTS.of("float64")}
        row.update({c: f"t{i}" for c in T.SEGMENTS.of("object")})
        row.update({c: bool(i % 2) for c in T.SEGMENTS.of("bool")})
        row.update(seed=None if i == 1 else i, segment_index=i, return_window_complete=pd.NA)
        row["mu"] = math.nan
        out.append(row)
    return out


def test_the_arrow_table_is_the_frame_from_pandas():
    rows = _rows(3)
    values = {c: [r[c] for r in rows] for c in T.SEGMENTS.names}
    frame = T.SEGMENTS.frame(values)
    assert dict(frame.dtypes.astype(str)) == T.SEGMENTS.dtypes
    want = pa.Table.from_pandas(frame, preserve_index=False)
    have = T.SEGMENTS.arrow_table(values)
    assert have.schema.equals(want.schema, check_metadata=True)
    assert have.equals(want)
    assert have.column("mu").null_count == 3 and have.column("seed").null_count == 1


@pytest.mark.parametrize("table", T.TABLES, ids=lambda t: t.name)
def test_the_schema_is_the_one_from_pandas_of_a_frame_of_the_declared_dtypes(table):
    frame = pd.DataFrame(
        {c.name: pd.Series([T._PLACEHOLDER[c.dtype]] * 2).astype(c.dtype) for c in table.columns}
    )
    want = pa.Table.from_pandas(frame, preserve_index=False).schema
    assert T.arrow_schema(table).equals(want, check_metadata=True)
    assert T.arrow_schema(table).names == list(table.names)


def test_a_table_refuses_a_repeated_name_and_a_column_an_unknown_dtype():
    col = T.Column(name="a_s", dtype="float64", unit="s", doc="a")
    with pytest.raises(ValueError, match="unique"):
        T.Table(name="t", doc="", columns=(col, col))
    with pytest.raises(ValueError, match="dtype"):
        T.Column(name="b", dtype="float32")
    with pytest.raises(ValueError, match="identifier"):
        T.Column(name="a b", dtype="float64")


def test_the_report_reads_the_declared_text_and_flag_columns():
    for table in (T.SEGMENTS, T.EPISODES):
        assert set(table.of(*T.TEXT_DTYPES)) <= set(R.TEXT_COLUMNS)
        assert set(table.of("bool", "boolean")) <= set(R.BOOL_COLUMNS)
    assert set(R.SEGMENT_REQUIRED) <= set(T.SEGMENTS.names)
    assert set(R.EPISODE_REQUIRED) <= set(T.EPISODES.names)
    assert set(R.EPISODE_DEFAULTS) <= {*T.EPISODES.names, "attempts", "wall_s"}  # runs.csv
    assert set(compare.PAIR_KEY) | set(scorecard.MATCH_KEY) <= set(T.EPISODES.names)
    numeric = {k for k in compare.PAIR_KEY if T.EPISODES[k].dtype not in T.TEXT_DTYPES}
    assert numeric == {"speed_kph", "seed"}
    frame = pd.DataFrame({"run_id": [np.nan], "status": ["ok"], "converged": ["true"],
                          "mu": ["0.5"]})  # fmt: skip
    got = R._normalise(frame)
    assert got.loc[0, "run_id"] == R.MISSING and got.loc[0, "status"] == "ok"
    assert bool(got.loc[0, "converged"]) and got.loc[0, "mu"] == 0.5


def test_the_docs_reference_lists_every_column_of_every_table():
    page = T.reference_markdown(T.TABLES)
    for table in T.TABLES:
        assert f"## {table.name}" in page
        for c in table.columns:
            doc = c.doc.replace("|", "\\|").replace("<", "&lt;")
            unit = c.unit_text.replace("<", "&lt;")
            assert f"| `{c.name}` | {c.dtype} | {unit} | {doc} |" in page


def test_the_docs_hook_generates_the_reference_with_the_kernel_outputs():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "tools" / "mkdocs_hooks.py"
    spec = importlib.util.spec_from_file_location("mkdocs_hooks", path)
    assert spec is not None and spec.loader is not None
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    page = hooks.table_columns_page()
    assert page == T.reference_markdown((*T.TABLES, H.SAMPLES))
    assert "## samples" in page and "| `theta_rad` | float64 | rad |" in page
