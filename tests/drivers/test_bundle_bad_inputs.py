"""Bad bundles and cards: one line on stderr, exit 2, no traceback, nothing from the bundle run.

Each case spoils a copy of the shipped bundle (or crafts a pickle-bearing
one whose payload would write a marker file when unpickled) and drives it
through ``sbw-eval drive``; the crafted ones also through ``run`` (a
scenario naming the bundle) and ``batch`` (a sweep of that scenario).
"""

import base64
import json
import pickle
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from drivers.bundle import CARD_NAME, STATS_NAME, WEIGHTS_NAME
from drivers.catalogue import LEARNED_BUNDLE
from sbw_eval.cli import main

MARKER = "MARKER"


class _Payload:
    """Unpickled, it creates ``path`` (what a crafted bundle would do to its user)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _payload(tmp: Path) -> bytes:
    return pickle.dumps(_Payload(tmp / MARKER))


def _crafted_zip(path: Path, tmp: Path) -> None:
    """An SB3-looking model zip whose ``data`` holds a ``:serialized:`` payload."""
    data = {
        "policy_class": {
            ":type:": "<class 'abc.ABCMeta'>",
            ":serialized:": base64.b64encode(_payload(tmp)).decode(),
        },
        "observation_space": {":type:": "<class 'gymnasium.spaces.box.Box'>",
                              ":serialized:": base64.b64encode(_payload(tmp)).decode()},
    }  # fmt: skip
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("policy.pth", b"")
        z.writestr("_stable_baselines3_version", "2.9.2")


def _v1_bundle(tmp: Path) -> Path:
    """A format-1 bundle: card, a crafted model.zip and a pickle payload in vecnormalize.pkl."""
    b = tmp / "v1"
    b.mkdir()
    card = json.loads((LEARNED_BUNDLE / CARD_NAME).read_text())
    card = {
        k: card[k]
        for k in (
            "algorithm",
            "env_id",
            "observation_version",
            "observation_names",
            "observation_shape",
            "action_shape",
        )
    }
    card.update(format="sbw-policy-bundle", format_version=1, normalisation="vecnormalize")
    (b / CARD_NAME).write_text(json.dumps(card))
    _crafted_zip(b / "model.zip", tmp)
    (b / "vecnormalize.pkl").write_bytes(_payload(tmp))
    return b


def _sb3_folder(tmp: Path) -> Path:
    b = tmp / "sb3"
    b.mkdir()
    _crafted_zip(b / "ppo.zip", tmp)
    (b / "vecnormalize.pkl").write_bytes(_payload(tmp))
    return b


def _bare_zip(tmp: Path) -> Path:
    _crafted_zip(tmp / "model.zip", tmp)
    return tmp / "model.zip"


def _copy(tmp: Path) -> Path:
    b = tmp / "bundle"
    shutil.copytree(LEARNED_BUNDLE, b)
    return b


def _stats(change: Callable[[dict], None]) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        b = _copy(tmp)
        stats = json.loads((b / STATS_NAME).read_text())
        change(stats)
        (b / STATS_NAME).write_text(json.dumps(stats))  # NaN and Infinity as JSON allows them
        return b

    return make


def _card(change: Callable[[dict], None]) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        b = _copy(tmp)
        card = json.loads((b / CARD_NAME).read_text())
        change(card)
        (b / CARD_NAME).write_text(json.dumps(card))
        return b

    return make


def _weights(change: Callable[[dict], None]) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        from safetensors.numpy import load, save

        b = _copy(tmp)
        tensors = dict(load((b / WEIGHTS_NAME).read_bytes()))
        change(tensors)
        (b / WEIGHTS_NAME).write_bytes(save(tensors))
        return b

    return make


def _write(name: str, data: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        b = _copy(tmp)
        (b / name).write_bytes(data)
        return b

    return make


def _remove(name: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        b = _copy(tmp)
        (b / name).unlink()
        return b

    return make


def _symlinked_stats(tmp: Path) -> Path:
    b = _copy(tmp)
    outside = tmp / "outside.json"
    shutil.copyfile(b / STATS_NAME, outside)
    (b / STATS_NAME).unlink()
    (b / STATS_NAME).symlink_to(outside)
    return b


def _extra_pickle(tmp: Path) -> Path:
    b = _copy(tmp)
    (b / "extra.pkl").write_bytes(_payload(tmp))
    return b


def _set(key, value):
    def change(d):
        d[key] = value

    return change


def _item(key, index, value):
    def change(d):
        d[key][index] = value

    return change


def _net(key, value):
    def change(card):
        card["network"][key] = value

    return change


def _torchscript(tmp: Path) -> str:
    (tmp / "policy.pt").write_bytes(b"PK\x03\x04")
    return f"torch:{tmp / 'policy.pt'}"


CASES = [
    # --- statistics
    ("nan mean", _stats(_item("mean", 0, float("nan"))), "mean.0: Input should be a finite"),
    ("negative variance", _stats(_item("var", 3, -0.5)), "var.3: Input should be greater than 0"),
    ("zero variance", _stats(_item("var", 2, 0.0)), "var.2: Input should be greater than 0"),
    ("infinite variance", _stats(_item("var", 1, float("inf"))), "var.1:"),
    ("mean of 10 values", _stats(lambda s: s["mean"].pop()), "must have 11 values"),
    ("epsilon below 0", _stats(_set("epsilon", -1.0)), "epsilon:"),
    ("clip_obs 0", _stats(_set("clip_obs", 0.0)), "clip_obs:"),
    ("statistics: unknown key", _stats(_set("count", 3)), "count: unknown key"),
    ("statistics: a string", _stats(_set("mean", "zeros")), "mean:"),
    ("statistics: not JSON", _write(STATS_NAME, b"\x80\x81garbage"), "is not a JSON file"),
    ("statistics: oversized", _write(STATS_NAME, b" " * (2 << 20) + b"{}"), "at most"),
    ("statistics: symlink out of the bundle", _symlinked_stats, "symbolic link"),
    ("statistics: missing", _remove(STATS_NAME), f"lacks {STATS_NAME}"),
    # --- weights
    ("weights: missing", _remove(WEIGHTS_NAME), f"lacks {WEIGHTS_NAME}"),
    ("weights: garbage", _write(WEIGHTS_NAME, b"\x00" * 64), "not a safetensors file"),
    (
        "weights: truncated",
        _write(WEIGHTS_NAME, b"\x10\x00\x00\x00\x00\x00\x00\x00{"),
        "not a safetensors file",
    ),
    (
        "weights: NaN",
        _weights(lambda t: t["layers.0.weight"].__setitem__((0, 0), np.nan)),
        "layers.0.weight: holds non-finite",
    ),
    (
        "weights: float64",
        _weights(lambda t: t.__setitem__("layers.1.bias", t["layers.1.bias"].astype(np.float64))),
        "must be float32",
    ),
    (
        "weights: an extra tensor",
        _weights(lambda t: t.__setitem__("layers.9.weight", np.zeros((1, 1), np.float32))),
        "not in the network",
    ),
    (
        "weights: shape mismatch",
        _card(_net("hidden_sizes", [32, 64])),
        "does not match the card's network",
    ),
    # --- card
    ("card: unknown key", _card(_set("learning_rate", 0.1)), "learning_rate: unknown key"),
    (
        "card: max_torque_nm = 'abc'",
        _card(_set("max_torque_nm", "abc")),
        "max_torque_nm: Input should be a valid number, got 'abc' (allowed: a number in (0, 50]",
    ),
    ("card: max_torque_nm 80", _card(_set("max_torque_nm", 80.0)), "max_torque_nm:"),
    ("card: algorithm DQN", _card(_set("algorithm", "DQN")), "algorithm: Input should be"),
    ("card: seed true", _card(_set("seed", True)), "seed:"),
    ("card: format_version 3", _card(_set("format_version", 3)), "format_version: 3"),
    ("card: activation swish", _card(_net("activation", "swish")), "network.activation:"),
    ("card: network unknown key", _card(_net("dropout", 0.1)), "network.dropout: unknown key"),
    ("card: no network", _card(lambda c: c.pop("network")), "network: missing"),
    ("card: bounds reversed", _card(_net("action_low", [2.0])), "action_low must be below"),
    ("card: stats beside 'none'", _card(_set("normalisation", "none")), "normalisation: 'none'"),
    ("card: not JSON", _write(CARD_NAME, b"{"), "is not a JSON file"),
    (
        "card: nested 100000 deep",
        _write(CARD_NAME, b"[" * 100_000 + b"]" * 100_000),
        "is not a JSON file",
    ),
    ("card: a list", _write(CARD_NAME, b"[1]"), "(file):"),
    ("card: missing", _remove(CARD_NAME), "not a policy bundle"),
    # --- pickles and programs
    ("a pickle added to a bundle", _extra_pickle, "extra.pkl"),
    ("format-1 bundle with pickle payloads", _v1_bundle, "sbw-eval bundle import"),
    ("SB3 folder with payloads", _sb3_folder, "sbw-eval bundle import"),
    ("SB3 zip with a :serialized: payload", _bare_zip, "sbw-eval bundle import"),
]


def _name(make: Callable[[Path], object], tmp: Path) -> str:
    made = make(tmp)
    return made if isinstance(made, str) else f"policy:{made}"


def _one_line_exit_2(code: int, err: str, text: str, tmp: Path) -> None:
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert text in err, err
    assert not (tmp / MARKER).exists()


@pytest.mark.parametrize("name, make, text", CASES, ids=[c[0] for c in CASES])
def test_bad_bundle_through_drive(tmp_path, capsys, name, make, text):
    driver = _name(make, tmp_path)
    code = main(["drive", "--driver", driver, "--duration-s", "0.2"])
    _one_line_exit_2(code, capsys.readouterr().err, text, tmp_path)


def test_torchscript_by_name_through_drive(tmp_path, capsys):
    code = main(["drive", "--driver", _torchscript(tmp_path), "--duration-s", "0.2"])
    _one_line_exit_2(code, capsys.readouterr().err, "TorchScript program", tmp_path)


SCENARIO = """name = "crafted"
env = "road"
duration_s = 1.0
[speed]
kph = 80.0
[[segments]]
length_m = 400.0
surface = "dry"
[driver]
name = "{driver}"
"""

CRAFTED = [(c[0], c[1]) for c in CASES[-4:]] + [("torch:PATH", _torchscript)]


@pytest.mark.slow
@pytest.mark.parametrize("name, make", CRAFTED, ids=[c[0] for c in CRAFTED])
def test_crafted_bundle_through_run_and_batch(tmp_path, capsys, name, make):
    driver = _name(make, tmp_path)
    (tmp_path / "s.toml").write_text(SCENARIO.format(driver=driver))
    code = main(["run", str(tmp_path / "s.toml"), "--json"])
    captured = capsys.readouterr()
    assert captured.out == ""
    _one_line_exit_2(code, captured.err, "--out NEW_DIR --trust-pickle", tmp_path)
    (tmp_path / "w.toml").write_text('name = "w"\nscenarios = ["s.toml"]\n')
    out = tmp_path / "out"
    code = main(["batch", str(tmp_path / "w.toml"), "--out", str(out), "--json"])
    _one_line_exit_2(code, capsys.readouterr().err, "--out NEW_DIR --trust-pickle", tmp_path)
    assert not out.exists() or not any(out.rglob("*"))
    # a sweep that names the bundle as one of its drivers
    (tmp_path / "d.toml").write_text(SCENARIO.format(driver="model-based"))
    (tmp_path / "w2.toml").write_text(
        f'name = "w2"\nscenarios = ["d.toml"]\ndrivers = ["{driver}"]\n'
    )
    code = main(["batch", str(tmp_path / "w2.toml"), "--out", str(out)])
    _one_line_exit_2(code, capsys.readouterr().err, "--trust-pickle", tmp_path)


def test_the_payloads_are_live(tmp_path):
    """The crafted files do write the marker when unpickled: the tests above can fail."""
    from stable_baselines3.common.save_util import json_to_data

    b = _v1_bundle(tmp_path)
    pickle.loads((b / "vecnormalize.pkl").read_bytes())
    assert (tmp_path / MARKER).exists()
    (tmp_path / MARKER).unlink()
    with zipfile.ZipFile(b / "model.zip") as z:
        json_to_data(z.read("data").decode())
    assert (tmp_path / MARKER).exists()


def test_the_catalogue_is_large_enough():
    assert len(CASES) >= 12
