import re
from pathlib import Path

import numpy as np
import pytest
import torch

from drivers.base import Driver, to_action
from drivers.bundle import OBSERVATION_VERSION, read_card
from drivers.catalogue import make_driver
from drivers.learned import CallableDriver, PolicyDriver, Sb3Driver, TorchDriver
from drivers.train import main, train_ppo
from envs.observation import N_OBS, OBS_SPEED, action_to_torque
from envs.road_env import SbwRoadEnv
from sbw_eval.errors import ParameterError

TINY = {
    "total_timesteps": 1024, "n_steps": 256, "batch_size": 64, "n_envs": 1, "duration_s": 5.0,
    "eval_every": 512, "eval_duration_s": 1.0, "progress": False,
}  # fmt: skip
"""A few seconds of PPO on 2 cores: enough to exercise training, not to learn to drive."""


def _obs(value: float = 0.1) -> np.ndarray:
    obs = np.full(N_OBS, value, dtype=np.float32)
    obs[OBS_SPEED] = 22.0
    return obs


def _fixed_observations(n: int = 16) -> np.ndarray:
    rng = np.random.default_rng(0)
    obs = rng.uniform(-0.5, 0.5, (n, N_OBS)).astype(np.float32)
    obs[:, OBS_SPEED] = 22.0
    return obs


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ppo") / "driver"
    return train_ppo(out=out, seed=7, **TINY)


# ----------------------------------------------------------------- CallableDriver
def test_callable_driver_scales_and_clips_the_action():
    assert CallableDriver(lambda o: 0.25).act(_obs(), {}) == pytest.approx(2.0)
    assert CallableDriver(lambda o: np.array([-0.5]), max_torque_nm=4.0).act(_obs(), {}) == -2.0
    assert CallableDriver(lambda o: np.array([3.0], dtype=np.float32)).act(_obs(), {}) == 8.0
    assert CallableDriver(lambda o: -7).act(_obs(), {}) == -8.0


def test_callable_driver_sees_the_float32_observation():
    seen = []
    d = CallableDriver(lambda o: seen.append(o) or 0.0)
    d.act(_obs(0.3).astype(np.float64), {})
    assert seen[0].dtype == np.float32 and seen[0].shape == (N_OBS,)


@pytest.mark.parametrize(
    "action",
    [np.nan, np.inf, -np.inf, np.array([np.nan]), np.zeros(2), np.zeros((1, 1)), "left", None],
    ids=["nan", "inf", "-inf", "nan-array", "shape-2", "shape-1x1", "str", "none"],
)
def test_callable_driver_rejects_bad_actions(action):
    with pytest.raises(ParameterError, match="action"):
        CallableDriver(lambda o: action).act(_obs(), {})


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: CallableDriver(3.0), "policy"),
        (lambda: CallableDriver(lambda o: 0.0, max_torque_nm=0.0), "max_torque_nm"),
        (lambda: CallableDriver(lambda o: 0.0, max_torque_nm=np.nan), "max_torque_nm"),
        (lambda: CallableDriver(lambda o: 0.0).act(np.zeros(3), {}), "obs"),
        (lambda: Sb3Driver(object()), "model"),
        (lambda: TorchDriver(lambda x: x), "module"),
        (lambda: TorchDriver(torch.nn.Linear(N_OBS, 2)).act(_obs(), {}), "action"),
        (lambda: action_to_torque([0.1, 0.2], 8.0), "action"),
    ],
)
def test_bad_learned_driver_parameters(factory, field):
    with pytest.raises(ParameterError, match=field):
        factory()


# ----------------------------------------------------------------- TorchDriver
def _linear(weight: np.ndarray, bias: float) -> torch.nn.Linear:
    lin = torch.nn.Linear(N_OBS, 1)
    with torch.no_grad():
        lin.weight.copy_(torch.from_numpy(weight.astype(np.float32)).reshape(1, N_OBS))
        lin.bias.fill_(bias)
    return lin


def test_torch_driver_gives_the_analytic_torque():
    w = np.linspace(-0.05, 0.05, N_OBS)
    w[OBS_SPEED] = 0.01
    obs = _obs(0.2)
    d = TorchDriver(_linear(w, 0.03), max_torque_nm=6.0)
    expected = 6.0 * (float(w @ obs.astype(np.float64)) + 0.03)
    assert d.act(obs, {}) == pytest.approx(expected, rel=1e-6)
    assert TorchDriver(_linear(np.zeros(N_OBS), 5.0)).act(obs, {}) == 8.0  # clipped to +1


def test_torch_driver_runs_without_grad_in_eval_mode():
    class Probe(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.drop = torch.nn.Dropout(p=0.9)
            self.lin = _linear(np.full(N_OBS, 0.01), 0.0)
            self.grad_enabled: list[bool] = []

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            assert x.shape == (1, N_OBS) and x.dtype == torch.float32
            self.grad_enabled.append(torch.is_grad_enabled())
            return self.lin(self.drop(x))

    probe = Probe().train()
    d = TorchDriver(probe)
    assert not probe.training
    first = [d.act(_obs(), {}) for _ in range(5)]
    assert len(set(first)) == 1  # dropout off
    assert probe.grad_enabled == [False] * 5


# ----------------------------------------------------------------- the Driver contract
@pytest.mark.slow
@pytest.mark.parametrize(
    "make",
    [
        lambda path: CallableDriver(lambda o: float(np.tanh(o.sum()))),
        lambda path: TorchDriver(_linear(np.full(N_OBS, 0.02), -0.1)),
        lambda path: Sb3Driver.load(path),
    ],
    ids=["callable", "torch", "sb3"],
)
def test_every_learned_driver_honours_the_interface(make, trained):
    driver = make(trained)
    assert isinstance(driver, Driver)
    obs = _fixed_observations()
    driver.reset(seed=0)
    first = [driver.act(o, {}) for o in obs]
    driver.reset(seed=0)
    again = [driver.act(o, {}) for o in obs]
    assert first == again and all(np.isfinite(first))
    assert all(abs(t) <= 8.0 for t in first)


# ----------------------------------------------------------------- trained PPO
@pytest.mark.slow
def test_trained_policy_drives_an_episode_through_the_catalogue(trained):
    assert sorted(p.name for p in trained.iterdir()) == [
        "card.json", "normalisation.json", "policy.safetensors",
    ]  # fmt: skip
    assert [p.name for p in trained.parent.iterdir()] == [trained.name]  # no temp folder left
    env = SbwRoadEnv(duration_s=2.0)
    driver = make_driver("policy:" + str(trained), env.dt_s)
    assert isinstance(driver, PolicyDriver)
    assert driver.policy_record["normalisation"] == "vecnormalize"
    obs, info = env.reset(seed=0)
    driver.reset(0)
    torques = []
    done = False
    while not done:
        torques.append(driver.act(obs, info))
        obs, _, term, trunc, info = env.step(to_action(torques[-1], env.max_torque_nm))
        done = term or trunc
    assert len(torques) == round(2.0 / env.dt_s) or term
    assert np.all(np.isfinite(torques)) and np.max(np.abs(torques)) <= env.max_torque_nm


@pytest.mark.slow
def test_the_card_describes_the_training(trained):
    card = read_card(trained)
    assert card["algorithm"] == "PPO" and card["env_id"] == "sbw/Road-v0"
    assert card["seed"] == 7 and card["timesteps"] == 1024
    assert card["observation_version"] == OBSERVATION_VERSION
    assert card["normalisation"] == "vecnormalize"
    assert card["training_command"].startswith("sbw-eval train --out ")
    assert [e["steps"] for e in card["evaluation"]["during_training"]] == [512, 1024]
    assert [e["surface"] for e in card["evaluation"]["final"]] == ["dry", "wet", "snow"]
    assert card["env_kwargs"]["speed_kph"] == 80.0


@pytest.mark.slow
def test_two_loads_give_identical_actions(trained):
    a, b = Sb3Driver.load(trained), Sb3Driver.load(str(trained))
    obs = _fixed_observations()
    assert [a.act(o, {}) for o in obs] == [b.act(o, {}) for o in obs]
    # the same policy through the catalogue, and the bundle's own model zip bare
    c = make_driver(f"policy:{trained}")
    assert [c.act(o, {}) for o in obs] == [a.act(o, {}) for o in obs]
    with pytest.raises(ParameterError, match="deterministic"):
        Sb3Driver.load(trained, deterministic=False)  # a bundle holds the mean action only


@pytest.mark.slow
def test_same_seed_trains_the_same_policy(trained, tmp_path):
    again = train_ppo(out=tmp_path / "again", seed=7, **TINY)
    assert again == tmp_path / "again"
    obs = _fixed_observations()
    a, b = Sb3Driver.load(trained), Sb3Driver.load(again)
    assert [a.act(o, {}) for o in obs] == [b.act(o, {}) for o in obs]


def test_missing_policy_file_names_the_path():
    with pytest.raises(ParameterError, match=re.escape("/no/such/file.zip")) as err:
        make_driver("policy:/no/such/file.zip")
    assert err.value.field == "path"


def test_unreadable_policy_file_is_a_parameter_error(tmp_path):
    bad = tmp_path / "junk.zip"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ParameterError, match=re.escape("junk.zip")):
        Sb3Driver.load(bad)


@pytest.mark.slow
def test_training_refuses_a_folder_that_is_not_empty_before_training(tmp_path, monkeypatch, capsys):
    import stable_baselines3

    from sbw_eval.cli import main as sbw_eval

    def no_training(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(stable_baselines3, "PPO", no_training)
    out = tmp_path / "full"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ParameterError, match="not empty") as err:
        train_ppo(out=out, seed=0, **TINY)
    assert err.value.field == "out"
    assert main(["--out", str(out), "--timesteps", "64", "--quiet"]) == 2
    assert capsys.readouterr().err.startswith("error: out: ")
    # behaviour cloning: refused before the batch folder is even looked at
    assert (
        sbw_eval(["train", "--algo", "bc", "--from", str(tmp_path / "none"), "--out", str(out)])
        == 2
    )
    err_text = capsys.readouterr().err
    assert err_text.startswith("error: out: ") and "not empty" in err_text
    assert err_text.count("\n") == 1
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_unknown_driver_mentions_policy_path():
    with pytest.raises(ParameterError, match="policy:PATH") as err:
        make_driver("no-such-driver")
    assert "learned" in str(err.value) and "torch:PATH" in str(err.value)
    with pytest.raises(ParameterError, match="needs a path"):
        make_driver("policy:")


@pytest.mark.slow
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"total_timesteps": 0}, "total_timesteps"),
        ({"total_timesteps": 1.5}, "total_timesteps"),
        ({"seed": -1}, "seed"),
        ({"n_envs": 0}, "n_envs"),
        ({"speed_kph": 5.0}, "speed_kph"),
        ({"speed_spread_kph": -1.0}, "speed_spread_kph"),
        ({"surface": "mud"}, "surface"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"n_steps": 1}, "n_steps"),
        ({"n_steps": 100, "batch_size": 64}, "batch_size"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"gamma": 1.5}, "gamma"),
        ({"eval_every": 0}, "eval_every"),
    ],
)
def test_bad_training_arguments(kwargs, field, tmp_path):
    args = {"out": tmp_path / "m", "total_timesteps": 64, "seed": 0, "n_envs": 1, **kwargs}
    with pytest.raises(ParameterError, match=field):
        train_ppo(**args)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_training_command_line(tmp_path, capsys):
    out = tmp_path / "cli" / "bundle"
    argv = ["--out", str(out), "--timesteps", "200", "--seed", "1", "--speed-kph", "60",
            "--surface", "wet", "--duration-s", "2", "--n-steps", "128", "--batch-size", "64",
            "--n-envs", "1", "--eval-every", "128", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "bundle" in printed and "256 steps" in printed and "evaluation at 80 km/h" in printed
    card = read_card(out)
    assert card["env_kwargs"]["surface"] == "wet" and card["timesteps"] == 256
    assert "--surface wet" in card["training_command"]


def test_training_command_line_rejects_bad_input(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["--out", str(out), "--timesteps", "0", "--seed", "0"]) == 2
    assert capsys.readouterr().err.startswith("error: total_timesteps:")
    assert not out.exists()
    assert main(["--out", str(out), "--algo", "ppo", "--from", str(tmp_path)]) == 2
    assert "--from" in capsys.readouterr().err


@pytest.mark.slow
def test_sbw_eval_train_subcommand_writes_a_bundle(tmp_path, capsys):
    from sbw_eval.cli import main as sbw_eval

    out = tmp_path / "via-cli"
    argv = ["train", "--out", str(out), "--timesteps", "128", "--n-steps", "128",
            "--batch-size", "64", "--n-envs", "1", "--duration-s", "2", "--eval-every", "128",
            "--quiet"]  # fmt: skip
    assert sbw_eval(argv) == 0
    assert "saved PPO bundle" in capsys.readouterr().out
    assert make_driver(f"policy:{out}").policy_record["kind"] == "bundle"
    assert sbw_eval(["train", "--out", str(out), "--algo", "bc"]) == 2
    assert "--from" in capsys.readouterr().err
