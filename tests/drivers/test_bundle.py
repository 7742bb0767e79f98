"""Policy bundles are data: SB3's own files are imported once, on trust, and then play the same."""

import json
import re
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from drivers.bundle import (
    CARD_NAME,
    OBSERVATION_VERSION,
    STATS_NAME,
    WEIGHTS_NAME,
    current_observation,
    load_policy,
    load_torch_policy,
    mlp_network,
    read_bundle,
    read_card,
    write_bundle,
)
from drivers.bundle_import import import_bundle
from drivers.catalogue import LEARNED_BUNDLE, make_driver
from envs.observation import N_OBS, OBS_NAMES, OBS_SPEED, action_to_torque
from envs.road_env import SbwRoadEnv
from sbw_eval.cli import main
from sbw_eval.errors import ParameterError

DATA = Path(__file__).parent / "data"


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


@pytest.fixture(scope="module")
def imported(sb3_folder, tmp_path_factory) -> Path:
    folder, _ = sb3_folder
    out = tmp_path_factory.mktemp("imp") / "bundle"
    import_bundle(folder, out, trust_pickle=True)
    return out


@pytest.mark.slow
def test_imported_bundle_plays_as_sb3_predict_of_normalize_obs(sb3_folder, imported):
    folder, obs = sb3_folder
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize.load(
        str(folder / "vecnormalize.pkl"), DummyVecEnv([lambda: SbwRoadEnv(duration_s=2.0)])
    )
    venv.training = False
    model = PPO.load(folder / "ppo_driver.zip", device="cpu")
    driver = make_driver(f"policy:{imported}")
    assert driver.policy_record["kind"] == "bundle"
    assert driver.policy_record["normalisation"] == "vecnormalize"
    assert sorted(p.name for p in imported.iterdir()) == [CARD_NAME, STATS_NAME, WEIGHTS_NAME]
    norm = driver.loaded.normaliser
    for o in obs:
        want = venv.normalize_obs(o)
        np.testing.assert_allclose(norm(o), want, rtol=1e-6, atol=1e-6)
        action, _ = model.predict(want, deterministic=True)
        got = driver.loaded.predict(o)
        np.testing.assert_allclose(got, action, rtol=0.0, atol=1e-6)
        assert driver.act(o, {}) == pytest.approx(action_to_torque(action, 8.0), abs=1e-5)
    venv.close()


@pytest.mark.slow
def test_import_records_its_source_and_the_check(sb3_folder, imported):
    card = read_card(imported)
    src = card["imported_from"]
    assert src["kind"] == "sb3-folder" and set(src["files_sha256"]) == {
        "ppo_driver.zip", "vecnormalize.pkl",
    }  # fmt: skip
    assert card["network"]["hidden_sizes"] == [64, 64] and card["network"]["activation"] == "tanh"
    assert card["observation_version"] == OBSERVATION_VERSION
    assert card["observation_names"] == list(OBS_NAMES)


@pytest.mark.slow
def test_import_command_line(sb3_folder, tmp_path, capsys):
    folder, _ = sb3_folder
    out = tmp_path / "cli"
    assert (
        main(["bundle", "import", str(folder), "--out", str(out), "--trust-pickle", "--json"]) == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert result["out"] == str(out) and result["max_abs_action_diff"] <= 1e-6
    assert result["probes"] == 256
    # without the trust flag nothing is read or written
    again = tmp_path / "again"
    assert main(["bundle", "import", str(folder), "--out", str(again)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --trust-pickle:") and err.count("\n") == 1
    assert not again.exists()
    # an output folder that is not empty is refused before the source is read
    (again).mkdir()
    (again / "mine.txt").write_text("keep")
    assert main(["bundle", "import", str(folder), "--out", str(again), "--trust-pickle"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in again.iterdir()] == ["mine.txt"]


@pytest.mark.slow
def test_sb3_files_are_refused_naming_the_import_command(sb3_folder):
    folder, _ = sb3_folder
    for path in (
        folder,
        folder / "ppo_driver.zip",
        folder / "ppo_driver",
        folder / "vecnormalize.pkl",
    ):
        with pytest.raises(ParameterError, match=re.escape("sbw-eval bundle import")) as err:
            make_driver(f"policy:{path}")
        assert err.value.field == "policy" and "--trust-pickle" in str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["SAC", "TD3"])
def test_off_policy_actors_import_with_their_action_bounds(algo, tmp_path):
    import stable_baselines3 as sb3

    class Env(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (N_OBS,), np.float32)
        action_space = gym.spaces.Box(-2.0, 3.0, (1,), np.float32)

    model = getattr(sb3, algo)("MlpPolicy", Env(), seed=0, device="cpu")
    model.save(tmp_path / "m.zip")
    out = tmp_path / "b"
    result = import_bundle(tmp_path / "m.zip", out, trust_pickle=True)
    assert result["normalisation"] == "none" and result["algorithm"] == algo
    policy = load_policy(out)
    obs = np.random.default_rng(0).normal(0.0, 3.0, (32, N_OBS)).astype(np.float32)
    for o in obs:
        want, _ = model.predict(o, deterministic=True)
        np.testing.assert_allclose(policy.predict(o), want, rtol=0.0, atol=1e-5)
    assert read_card(out)["network"]["action_mapping"] == "rescale"


@pytest.mark.slow
def test_model_of_another_observation_shape_is_refused_at_import(tmp_path):
    from stable_baselines3 import PPO

    class Small(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    PPO("MlpPolicy", Small(), n_steps=64, batch_size=64, device="cpu").save(tmp_path / "m.zip")
    with pytest.raises(ParameterError, match=r"\(11,\)") as err:
        import_bundle(tmp_path / "m.zip", tmp_path / "b", trust_pickle=True)
    assert err.value.field == "observation"
    assert not (tmp_path / "b").exists()


# ----------------------------------------------------------------- the format
def _small_network(seed: int = 0):
    rng = np.random.default_rng(seed)
    return mlp_network(
        [(rng.normal(0, 0.3, (8, N_OBS)), rng.normal(0, 0.1, 8)),
         (rng.normal(0, 0.3, (1, 8)), rng.normal(0, 0.1, 1))],
        activation="relu", output_activation="tanh",
    )  # fmt: skip


def test_write_then_read_round_trip_and_no_replacing(tmp_path):
    net = _small_network()
    path = write_bundle(tmp_path / "b", {"algorithm": "BC", "env_id": "sbw/Road-v0",
                                         "max_torque_nm": 6.0}, net)  # fmt: skip
    data = read_bundle(path)
    assert data.normaliser is None and data.card.normalisation == "none"
    for (w, b), (w2, b2) in zip(net.weights, data.network.weights, strict=True):
        assert np.array_equal(w, w2) and np.array_equal(b, b2)
    obs = np.linspace(-1, 1, N_OBS).astype(np.float32)
    want = np.tanh(net.weights[1][0] @ np.maximum(net.weights[0][0] @ obs + net.weights[0][1], 0)
                   + net.weights[1][1])  # fmt: skip
    np.testing.assert_allclose(load_policy(path).predict(obs), want, rtol=1e-5)
    assert make_driver(f"policy:{path}").max_torque_nm == 6.0
    with pytest.raises(ParameterError, match="not empty"):
        write_bundle(path, {"algorithm": "BC", "env_id": "sbw/Road-v0"}, net)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no temporary left


@pytest.mark.parametrize(
    "changes",
    [
        {"observation_version": OBSERVATION_VERSION + 1},
        {"observation_shape": [12]},
        {"observation_names": list(reversed(OBS_NAMES))},
    ],
    ids=["version", "shape", "names"],
)
def test_mismatched_observation_is_refused(tmp_path, changes):
    path = write_bundle(tmp_path / "b", {"algorithm": "BC", "env_id": "sbw/Road-v0"},
                        _small_network())  # fmt: skip
    card = json.loads((path / CARD_NAME).read_text())
    card.update(changes)
    (path / CARD_NAME).write_text(json.dumps(card))
    with pytest.raises(ParameterError, match="retrain") as err:
        make_driver(f"policy:{path}")
    assert err.value.field == "observation"


# ----------------------------------------------------------------- TorchScript
def _torchscript(tmp_path: Path) -> tuple[Path, torch.nn.Module]:
    lin = torch.nn.Linear(N_OBS, 1)
    with torch.no_grad():
        lin.weight.fill_(0.01)
        lin.bias.fill_(-0.02)
    module = torch.nn.Sequential(torch.nn.Linear(N_OBS, 4), torch.nn.Tanh(),
                                 torch.nn.Linear(4, 1), torch.nn.Tanh())  # fmt: skip
    path = tmp_path / "policy.pt"
    torch.jit.save(torch.jit.script(module), str(path))
    return path, module


def test_torchscript_is_code_refused_by_name_and_converted_on_trust(tmp_path):
    path, module = _torchscript(tmp_path)
    with pytest.raises(ParameterError, match="TorchScript program") as err:
        make_driver(f"torch:{path}")
    assert "sbw-eval bundle import" in str(err.value)
    with pytest.raises(ParameterError, match="TorchScript program"):
        load_torch_policy(path)
    trusted = load_torch_policy(path, trust_code=True)  # the Python API's explicit trust
    assert trusted.kind == "torchscript"
    out = tmp_path / "b"
    assert import_bundle(path, out, trust_pickle=True)["kind"] == "torchscript"
    policy = load_policy(out)
    obs = np.random.default_rng(0).normal(0.0, 1.0, (16, N_OBS)).astype(np.float32)
    for o in obs:
        with torch.no_grad():
            want = module(torch.from_numpy(o.reshape(1, N_OBS))).numpy().reshape(1)
        np.testing.assert_allclose(policy.predict(o), want, atol=1e-6)
        np.testing.assert_allclose(trusted.predict(o), want, atol=1e-6)


def test_torchscript_that_is_not_a_sequential_is_not_converted(tmp_path):
    class Odd(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x[:, :1] * 2.0

    path = tmp_path / "odd.pt"
    torch.jit.save(torch.jit.script(Odd()), str(path))
    with pytest.raises(ParameterError, match="Sequential"):
        import_bundle(path, tmp_path / "b", trust_pickle=True)
    assert not (tmp_path / "b").exists()


def test_format_1_bc_bundle_imports_with_its_standardisation(tmp_path):
    class Clone(torch.nn.Module):  # what behaviour cloning exported before bundles were data
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.linspace(-0.5, 0.5, N_OBS))
            self.register_buffer("std", torch.linspace(0.5, 2.0, N_OBS))
            self.net = torch.nn.Sequential(
                torch.nn.Linear(N_OBS, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1), torch.nn.Tanh()
            )

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.net(torch.clamp((x - self.mean) / self.std, -10.0, 10.0))

    old = tmp_path / "v1"
    old.mkdir()
    module = Clone()
    torch.jit.save(torch.jit.script(module), str(old / "policy.pt"))
    card = {"format": "sbw-policy-bundle", "format_version": 1, "algorithm": "BC",
            "normalisation": "in-model", "env_id": "sbw/Road-v0", "seed": 3,
            **current_observation()}  # fmt: skip
    (old / CARD_NAME).write_text(json.dumps(card))
    with pytest.raises(ParameterError, match="bundle import"):
        make_driver(f"policy:{old}")
    result = import_bundle(old, tmp_path / "new", trust_pickle=True)
    assert result["normalisation"] == "standardise" and result["kind"] == "bundle-v1"
    assert read_card(tmp_path / "new")["seed"] == 3
    policy = load_policy(tmp_path / "new")
    for o in np.random.default_rng(0).normal(0.0, 3.0, (16, N_OBS)).astype(np.float32):
        with torch.no_grad():
            want = module(torch.from_numpy(o.reshape(1, N_OBS))).numpy().reshape(1)
        np.testing.assert_allclose(policy.predict(o), want, atol=1e-6)


# ----------------------------------------------------------------- the shipped driver
def test_shipped_learned_bundle_is_data_small_and_current():
    names = sorted(p.name for p in LEARNED_BUNDLE.iterdir())
    assert names == [CARD_NAME, STATS_NAME, WEIGHTS_NAME]
    size = sum(p.stat().st_size for p in LEARNED_BUNDLE.iterdir())
    assert size <= 100_000
    card = read_card(LEARNED_BUNDLE)
    assert card["algorithm"] == "PPO" and card["normalisation"] == "vecnormalize"
    final = {e["surface"]: e for e in card["evaluation"]["final"]}
    assert final["dry"]["time_s"] == 60.0 and final["dry"]["max_abs_offset_m"] <= 0.5
    driver = make_driver("learned")
    assert driver.policy_record["normalisation"] == "vecnormalize"
    assert load_policy(LEARNED_BUNDLE).card == card


def test_shipped_learned_bundle_acts_as_the_pickled_one_did():
    """Actions recorded from the format-1 bundle (SB3 predict) before it was converted."""
    recorded = json.loads((DATA / "learned_v1_actions.json").read_text())
    card = read_card(LEARNED_BUNDLE)
    assert card["imported_from"]["files_sha256"] == recorded["source_sha256"]
    obs = np.array(recorded["observations"], dtype=np.float32)
    want = np.array(recorded["actions"])
    assert obs.shape == (700, N_OBS) and np.ptp(want) == 2.0  # both action bounds reached
    policy = load_policy(LEARNED_BUNDLE)
    got = np.array([policy.predict(o) for o in obs])
    np.testing.assert_array_equal(got, want)


def test_a_copied_bundle_plays_the_same(tmp_path):
    shutil.copytree(LEARNED_BUNDLE, tmp_path / "copy")
    obs = np.full(N_OBS, 0.1, dtype=np.float32)
    obs[OBS_SPEED] = 22.0
    assert make_driver(f"policy:{tmp_path / 'copy'}").act(obs, {}) == make_driver("learned").act(
        obs, {}
    )
