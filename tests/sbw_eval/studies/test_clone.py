"""Behaviour cloning from a batch folder: the replayed pairs, the fit, the bundle."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drivers.bundle import read_card
from drivers.catalogue import make_driver
from sbw_eval.batch.engine import run_batch
from sbw_eval.batch.layout import file_digest
from sbw_eval.batch.provenance import seal
from sbw_eval.errors import ParameterError
from sbw_eval.studies.clone import collect, train_bc

pytestmark = pytest.mark.slow  # every test runs a batch or fits on one

SCENARIO = """name = "bc_road"
env = "road"
duration_s = 3.0
seed = 0
[speed]
kph = 80.0
[[segments]]
length_m = 1600.0
surface = "dry"
[driver]
name = "model-based"
params = { weave_amplitude_rad = 0.2, weave_frequency_hz = 0.5 }
"""


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bc")
    (root / "road.toml").write_text(SCENARIO)
    (root / "sweep.toml").write_text('name = "bc"\nscenarios = ["road.toml"]\nseeds = [0, 1]\n')
    run_batch(root / "sweep.toml", root / "out", workers=1)
    return root / "out"


def test_replayed_pairs_are_the_recorded_driving(batch):
    x, y, ids = collect(batch)
    assert len(ids) == 2 and x.shape == (300, 11) and y.shape == (300,)
    assert np.all(np.abs(y) <= 1.0) and np.std(y) > 0.01  # the weave moves the wheel


def test_bc_bundle_plugs_in_and_follows_the_recorded_driver(batch, tmp_path):
    out = train_bc(from_dir=batch, out=tmp_path / "bc", epochs=40, eval_duration_s=1.0,
                   progress=False)  # fmt: skip
    card = read_card(out)
    assert card["algorithm"] == "BC" and card["normalisation"] == "standardise"
    assert card["timesteps"] == 300 and len(card["env_kwargs"]["runs"]) == 2
    x, y, _ = collect(batch)
    driver = make_driver(f"policy:{out}")
    got = np.array([driver.act(o, {}) for o in x]) / 8.0
    # the fit explains most of the recorded torque's variance
    assert np.mean((got - y) ** 2) < 0.1 * np.var(y)


def test_edited_history_is_refused(batch, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(batch, copy)
    hist = next((copy / "histories").glob("*.parquet"))
    df = pd.read_parquet(hist)
    df["lateral_offset_m"] += 0.05
    df.to_parquet(hist, index=False)
    with pytest.raises(ParameterError, match="differs from its record"):
        collect(copy)  # the file is not what the batch wrote
    # recorded as if the batch had written it (a folder of another version): the replay refuses
    rec_path = copy / "runs" / f"{hist.stem}.json"
    rec = json.loads(rec_path.read_text())
    rec["files"]["history"].update(file_digest(hist))
    rec_path.write_text(json.dumps(seal(rec)))  # sealed as the batch seals its records
    with pytest.raises(ParameterError, match="does not replay"):
        collect(copy)


def test_folder_that_is_not_a_batch_is_refused(tmp_path):
    with pytest.raises(ParameterError, match=r"sweep\.json"):
        collect(tmp_path)
