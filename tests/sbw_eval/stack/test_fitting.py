import json

import numpy as np
import pytest

from sbw_eval.errors import ConfigFileError
from sbw_eval.stack.fitting import (
    DEFAULT_TARGETS_PATH,
    fit_file,
    fit_table,
    fitted_vs_target,
    load_targets,
    regressors,
    target_points,
)
from sbw_eval.stack.steering_model import DEFAULT_TABLE_PATH, N_DAMP, N_STIFF, load_table


def test_shipped_table_is_what_fit_produces():
    refit = fit_file(DEFAULT_TARGETS_PATH)
    shipped = load_table(DEFAULT_TABLE_PATH)
    np.testing.assert_allclose(refit.a, shipped.a, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(refit.b, shipped.b, rtol=1e-9, atol=1e-12)
    assert refit.meta["targets_sha256"] == shipped.meta["targets_sha256"]


def test_fit_is_nonnegative_and_close_to_the_targets():
    table = fit_file(DEFAULT_TARGETS_PATH)
    assert np.all(table.a >= 0) and np.all(table.b >= 0)
    pts = fitted_vs_target(table, load_targets())
    scale = np.abs(pts["torque_nm"]).max()
    assert np.sqrt(np.mean((pts["fitted_nm"] - pts["torque_nm"]) ** 2)) < 0.03 * scale


def test_fit_reproduces_targets_built_from_known_coefficients():
    targets = load_targets()
    pts = target_points(targets)
    rng = np.random.default_rng(7)
    truth = np.zeros(N_STIFF + N_DAMP)
    truth[[3, 12, 19]] = rng.uniform(0.005, 0.02, 3)
    truth[[N_STIFF + 5, N_STIFF + 19, N_STIFF + N_DAMP - 1]] = [0.002, 0.0004, 0.15]
    x = regressors(pts["angle_deg"].to_numpy(), pts["rate_dps"].to_numpy(), targets.f_sen_per_dps)
    torque = x @ truth
    data = targets.model_dump()
    k = 0
    for w in data["weave"]:
        n = len(w["angle_deg"])
        w["torque_nm"] = torque[k : k + n].tolist()
        k += n
    for tr in data["transition"]:
        n = len(tr["angle_deg"])
        tr["torque_nm"] = torque[k : k + n].tolist()
        k += n
    synthetic = type(targets).model_validate(data)
    table = fit_table(synthetic, ridge=0.0)
    fitted = fitted_vs_target(table, synthetic)
    np.testing.assert_allclose(fitted["fitted_nm"], fitted["torque_nm"], atol=1e-6)
    assert np.all(table.a >= 0) and np.all(table.b >= 0)


BAD_TARGETS = [
    ("garbage = [", "malformed TOML"),
    ('f_sen_per_dps = 0.2\n[meta]\nvehicle = "x"\nsources = ["s"]\n', "zero_speed"),
]


@pytest.mark.parametrize("text, fragment", BAD_TARGETS)
def test_malformed_target_files(tmp_path, text, fragment):
    p = tmp_path / "t.toml"
    p.write_text(text)
    with pytest.raises(ConfigFileError, match=fragment):
        load_targets(p)


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("f_sen_per_dps = 0.2", "f_sen = 0.2", "f_sen"),
        ("k0_per_s = 2.0", "k0_per_s = -2.0", "zero_speed.k0_per_s"),
        ("frequency_hz = 0.2", 'frequency_hz = "fast"', "weave.0.frequency_hz"),
        ("speed_kph = 10.0", "speed_kph = 5.0", "weave.0.speed_kph"),
    ],
)
def test_target_file_with_bad_key_names_the_key(tmp_path, old, new, key):
    text = DEFAULT_TARGETS_PATH.read_text().replace(old, new, 1)
    p = tmp_path / "t.toml"
    p.write_text(text)
    with pytest.raises(ConfigFileError, match=key.replace(".", r"\.")):
        load_targets(p)


def test_missing_target_file(tmp_path):
    with pytest.raises(ConfigFileError, match="not found"):
        load_targets(tmp_path / "none.toml")


def test_table_metadata_records_provenance():
    meta = json.loads(DEFAULT_TABLE_PATH.read_text())["meta"]
    assert meta["targets"] == "steering_targets.toml"
    assert "ridge" in meta and "residual_rms_nm" in meta
