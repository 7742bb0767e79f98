"""Policy bundles: SB3's own files play back with their statistics; mismatches are refused."""

import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from drivers.bundle import (
    CARD_NAME,
    OBSERVATION_VERSION,
    load_policy,
    read_card,
    write_bundle,
)
from drivers.catalogue import LEARNED_BUNDLE, make_driver
from envs.observation import N_OBS, OBS_NAMES, OBS_SPEED, action_to_torque
from envs.road_env import SbwRoadEnv
from sbw_eval.errors import ParameterError


@pytest.fixture(scope="module")
def sb3_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """PPO + VecNormalize trained and saved with Stable-Baselines3's own API, nothing of ours."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    folder = tmp_path_factory.mktemp("sb3")
    venv = VecNormalize(DummyVecEnv([lambda: SbwRoadEnv(duration_s=2.0)]), clip_obs=5.0)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=2, seed=3, device="cpu")
    model.learn(total_timesteps=256)
    model.save(folder / "ppo_driver")
    venv.save(str(folder / "vecnormalize.pkl"))
    venv.training = False
    rng = np.random.default_rng(1)
    obs = rng.normal(0.0, 0.3, (12, N_OBS)).astype(np.float32)
    obs[:, OBS_SPEED] = 22.0
    obs[0, 4] = 15.0  # far outside the statistics: VecNormalize clips it at ±5
    expected = np.stack([venv.normalize_obs(o) for o in obs])
    assert np.abs(expected).max() == pytest.approx(5.0)
    venv.close()
    return folder, obs


def test_sb3_folder_plays_back_with_its_vecnormalize_statistics(sb3_folder):
    folder, obs = sb3_folder
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize.load(
        str(folder / "vecnormalize.pkl"), DummyVecEnv([lambda: SbwRoadEnv(duration_s=2.0)])
    )
    venv.training = False
    model = PPO.load(folder / "ppo_driver.zip", device="cpu")
    driver = make_driver(f"policy:{folder}")
    assert driver.policy_record["kind"] == "sb3-folder"
    assert driver.policy_record["normalisation"] == "vecnormalize"
    norm = driver.loaded.normaliser
    for o in obs:
        want = venv.normalize_obs(o)
        np.testing.assert_allclose(norm(o), want, rtol=1e-6, atol=1e-6)
        action, _ = model.predict(want, deterministic=True)
        assert driver.act(o, {}) == pytest.approx(action_to_torque(action, 8.0), abs=1e-6)
    venv.close()


def test_bare_zip_plays_unnormalised_and_says_so(sb3_folder):
    folder, obs = sb3_folder
    bare = make_driver(f"policy:{folder / 'ppo_driver.zip'}")
    with_stats = make_driver(f"policy:{folder}")
    assert bare.policy_record["normalisation"] == "none"
    assert "without observation normalisation" in bare.policy_record["notes"][0]
    # the statistics matter: the same observations give other actions without them
    assert [bare.act(o, {}) for o in obs] != [with_stats.act(o, {}) for o in obs]


def test_statistics_file_alone_is_refused_pointing_at_the_folder(sb3_folder):
    folder, _ = sb3_folder
    with pytest.raises(ParameterError, match=re.escape(f"policy:{folder}")):
        make_driver(f"policy:{folder / 'vecnormalize.pkl'}")


def _bundle_from(folder: Path, out: Path, **card_changes) -> Path:
    card = {"algorithm": "PPO", "normalisation": "vecnormalize", "env_id": "sbw/Road-v0"}
    path = write_bundle(
        out, card, {"model.zip": folder / "ppo_driver.zip", "vecnormalize.pkl": folder /
                    "vecnormalize.pkl"},
    )  # fmt: skip
    if card_changes:
        data = json.loads((path / CARD_NAME).read_text())
        data.update(card_changes)
        (path / CARD_NAME).write_text(json.dumps(data))
    return path


def test_bundle_round_trip_and_atomic_replace(sb3_folder, tmp_path):
    folder, obs = sb3_folder
    path = _bundle_from(folder, tmp_path / "b")
    first = [make_driver(f"policy:{path}").act(o, {}) for o in obs]
    assert first == [make_driver(f"policy:{folder}").act(o, {}) for o in obs]
    _bundle_from(folder, tmp_path / "b")  # replaced in place, no leftovers beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]
    card = read_card(path)
    assert card["observation_version"] == OBSERVATION_VERSION
    assert card["observation_names"] == list(OBS_NAMES)


@pytest.mark.parametrize(
    "changes",
    [
        {"observation_version": OBSERVATION_VERSION + 1},
        {"observation_shape": [12]},
        {"observation_names": list(reversed(OBS_NAMES))},
    ],
    ids=["version", "shape", "names"],
)
def test_mismatched_observation_is_refused(sb3_folder, tmp_path, changes):
    folder, _ = sb3_folder
    path = _bundle_from(folder, tmp_path / "b", **changes)
    with pytest.raises(ParameterError, match="retrain") as err:
        make_driver(f"policy:{path}")
    assert err.value.field == "observation"


def test_model_of_another_observation_shape_is_refused(tmp_path):
    from stable_baselines3 import PPO

    class Small(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    PPO("MlpPolicy", Small(), n_steps=64, batch_size=64, device="cpu").save(tmp_path / "m.zip")
    with pytest.raises(ParameterError, match=r"\(5,\)") as err:
        make_driver(f"policy:{tmp_path / 'm.zip'}")
    assert err.value.field == "observation"


def test_writing_over_a_folder_that_is_not_a_bundle_is_refused(sb3_folder, tmp_path):
    folder, _ = sb3_folder
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "keep.txt").write_text("mine")
    with pytest.raises(ParameterError, match="not a bundle"):
        _bundle_from(folder, tmp_path / "data")
    assert (tmp_path / "data" / "keep.txt").read_text() == "mine"


# ----------------------------------------------------------------- torch:PATH
def test_torchscript_file_drives_through_torch_prefix(tmp_path):
    lin = torch.nn.Linear(N_OBS, 1)
    with torch.no_grad():
        lin.weight.fill_(0.01)
        lin.bias.fill_(-0.02)
    path = tmp_path / "policy.pt"
    torch.jit.save(torch.jit.script(torch.nn.Sequential(lin, torch.nn.Tanh())), str(path))
    driver = make_driver(f"torch:{path}")
    obs = np.full(N_OBS, 0.5, dtype=np.float32)
    want = 8.0 * np.tanh(0.01 * obs.astype(np.float64).sum() - 0.02)
    assert driver.act(obs, {}) == pytest.approx(want, rel=1e-5)
    assert driver.policy_record["kind"] == "torchscript"


def test_torchscript_of_the_wrong_shape_is_refused(tmp_path):
    path = tmp_path / "wide.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(N_OBS, 2)), str(path))
    with pytest.raises(ParameterError, match="one action"):
        make_driver(f"torch:{path}")
    narrow = tmp_path / "narrow.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(4, 1)), str(narrow))
    with pytest.raises(ParameterError, match=r"\(1, 11\)"):
        make_driver(f"torch:{narrow}")
    (tmp_path / "junk.pt").write_bytes(b"no")
    with pytest.raises(ParameterError, match="TorchScript"):
        make_driver(f"torch:{tmp_path / 'junk.pt'}")


# ----------------------------------------------------------------- the shipped driver
def test_shipped_learned_bundle_is_small_and_current():
    size = sum(p.stat().st_size for p in LEARNED_BUNDLE.iterdir())
    assert size <= 1_000_000
    card = read_card(LEARNED_BUNDLE)
    assert card["algorithm"] == "PPO" and card["normalisation"] == "vecnormalize"
    final = {e["surface"]: e for e in card["evaluation"]["final"]}
    assert final["dry"]["time_s"] == 60.0 and final["dry"]["max_abs_offset_m"] <= 0.5
    driver = make_driver("learned")
    assert driver.policy_record["normalisation"] == "vecnormalize"
    assert load_policy(LEARNED_BUNDLE).card == card
