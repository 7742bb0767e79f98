"""Import a pickled model once, for a user who trusts it, into a safe bundle.

This is the one place of the package that unpickles model files, and only
when the caller says it trusts them (``trust_pickle=True``; on the command
line ``sbw-eval bundle import SRC --out DIR --trust-pickle``).  It reads:

* a folder written with Stable-Baselines3's own API — exactly one model
  ``*.zip`` (``model.save``) and at most one ``*.pkl`` of VecNormalize
  statistics (``VecNormalize.save``);
* a bare Stable-Baselines3 model zip (no statistics);
* a bundle of format version 1 (``card.json`` with ``model.zip`` and
  ``vecnormalize.pkl``, or a behaviour-cloning ``policy.pt``): the card's
  record of the training is kept;
* a TorchScript file holding a ``Sequential`` of linear layers and
  activations (or version 1's behaviour-cloning module).

Supported policies: PPO and A2C (``MlpPolicy``, Gaussian actions, the action
clipped to its bounds), SAC (squashed Gaussian) and TD3/DDPG (``tanh``
actor), each with the flatten features extractor and an observation of shape
``(11,)`` and one action.  The network's linear layers and activations are
read off the loaded model, written as ``policy.safetensors`` with the
declared architecture in the card, and the statistics as
``normalisation.json``.  Before the bundle is kept, it is played on 256 probe
observations next to the source's own prediction
(``model.predict(vec_normalize.normalize_obs(obs), deterministic=True)``); a
difference over :data:`MAX_ACTION_DIFF` removes it and raises.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import shlex
import shutil
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.bundle import (
    BUNDLE_FORMAT,
    CARD_NAME,
    SB3_ALGORITHMS,
    ObsNormaliser,
    PolicyNetwork,
    check_out_folder,
    current_observation,
    library_versions,
    load_policy,
    mlp_network,
    write_bundle,
)
from envs.observation import N_OBS
from sbw_eval.errors import ParameterError

MAX_ACTION_DIFF = 1e-5
"""Largest |action| difference between the imported bundle and its source on the probes."""

N_PROBES = 256
"""Probe observations the import is checked on."""

V1_CARD_KEYS = (
    "algorithm", "env_id", "env_kwargs", "max_torque_nm", "training_command", "seed",
    "timesteps", "selected_at_timesteps", "hyperparameters", "training_wall_s", "training_cpu_s",
    "training_mse", "evaluation", "library_versions",
)  # fmt: skip
"""Fields of a version-1 card carried into the imported one."""

_ACTIVATION_NAMES = {
    "Tanh": "tanh", "ReLU": "relu", "ELU": "elu", "LeakyReLU": "leaky_relu", "SiLU": "silu",
    "GELU": "gelu",
}  # fmt: skip


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _class_name(module: Any) -> str:
    """A module's class name (a TorchScript module's original one)."""
    return str(getattr(module, "original_name", type(module).__name__))


def _activation(module: Any, where: str) -> str:
    name = _class_name(module)
    if name not in _ACTIVATION_NAMES:
        raise ParameterError(
            "network",
            f"{where}: layer {name} is not a linear layer or one of the activations "
            f"{sorted(_ACTIVATION_NAMES)}; it cannot be written as a bundle",
        )
    defaults = {"ELU": ("alpha", 1.0), "LeakyReLU": ("negative_slope", 0.01)}
    if name in defaults:
        attr, value = defaults[name]
        if float(getattr(module, attr, value)) != value:
            raise ParameterError(
                "network", f"{where}: {name} with {attr} ≠ {value} is not supported"
            )
    if name == "GELU" and getattr(module, "approximate", "none") != "none":
        raise ParameterError("network", f"{where}: GELU(approximate='tanh') is not supported")
    return _ACTIVATION_NAMES[name]


def network_from_modules(
    modules: Sequence[Any],
    where: str,
    *,
    output_tanh: bool = False,
    action_low: float = -1.0,
    action_high: float = 1.0,
    action_mapping: str = "clip",
) -> PolicyNetwork:
    """A :class:`PolicyNetwork` from an ordered list of torch modules (Linear, activations).

    ``Flatten`` and ``Identity`` are skipped; the activations between the
    linear layers must all be of one kind; a final ``Tanh`` after the last
    linear layer is the output activation.
    """
    weights: list[tuple[np.ndarray, np.ndarray]] = []
    acts: list[str] = []
    for module in modules:
        name = _class_name(module)
        if name in ("Flatten", "Identity"):
            continue
        if name == "Linear":
            if len(acts) < len(weights):
                raise ParameterError(
                    "network", f"{where}: two linear layers without an activation between"
                )
            bias = getattr(module, "bias", None)
            if bias is None:
                raise ParameterError("network", f"{where}: a linear layer without bias")
            weights.append(
                (
                    module.weight.detach().cpu().numpy().astype(np.float32),
                    bias.detach().cpu().numpy().astype(np.float32),
                )
            )
            continue
        act = _activation(module, where)
        if not weights or len(acts) >= len(weights):
            raise ParameterError("network", f"{where}: an activation not after a linear layer")
        acts.append(act)
    if not weights:
        raise ParameterError("network", f"{where}: no linear layer")
    tail_tanh = len(acts) == len(weights)  # an activation after the last layer
    if tail_tanh:
        if acts[-1] != "tanh":
            raise ParameterError(
                "network", f"{where}: the output activation must be tanh, got {acts[-1]}"
            )
        acts.pop()
    if len(set(acts)) > 1:
        raise ParameterError("network", f"{where}: hidden activations differ ({sorted(set(acts))})")
    if tail_tanh and output_tanh:
        raise ParameterError("network", f"{where}: tanh applied twice on the output")
    return mlp_network(
        weights, activation=acts[0] if acts else "tanh",
        output_activation="tanh" if (tail_tanh or output_tanh) else "none",
        action_low=action_low, action_high=action_high, action_mapping=action_mapping,
    )  # fmt: skip


def sb3_network(model: Any, where: str) -> PolicyNetwork:
    """The deterministic actor of a Stable-Baselines3 model as a :class:`PolicyNetwork`.

    Raises
    ------
    ParameterError
        Spaces other than ``(11,)``/``(1,)`` Boxes (field ``observation``), a
        policy this format cannot describe (field ``network``).
    """
    from gymnasium import spaces
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        StateDependentNoiseDistribution,
    )
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(obs_space, spaces.Box) or tuple(obs_space.shape) != (N_OBS,):
        raise ParameterError(
            "observation",
            f"policy {where!r} has observation_space {obs_space}, this package's environments "
            f"need a Box of shape ({N_OBS},)",
        )
    if not isinstance(act_space, spaces.Box) or tuple(act_space.shape) != (1,):
        raise ParameterError(
            "observation", f"policy {where!r} has action_space {act_space}, not a Box of shape (1,)"
        )
    low, high = float(act_space.low[0]), float(act_space.high[0])
    policy = model.policy
    if isinstance(policy, ActorCriticPolicy):
        if not isinstance(policy.pi_features_extractor, FlattenExtractor):
            raise ParameterError("network", f"{where}: only the flatten features extractor")
        dist = policy.action_dist
        if not isinstance(dist, DiagGaussianDistribution | StateDependentNoiseDistribution):
            raise ParameterError(
                "network", f"{where}: {type(dist).__name__} actions are not supported"
            )
        if policy.squash_output:
            raise ParameterError(
                "network", f"{where}: squashed on-policy actions are not supported"
            )
        modules = [*policy.mlp_extractor.policy_net, policy.action_net]
        return network_from_modules(modules, where, action_low=low, action_high=high)
    if isinstance(policy, SACPolicy):
        actor = policy.actor
        if actor.use_sde:
            raise ParameterError("network", f"{where}: SAC with gSDE is not supported")
        if not isinstance(actor.features_extractor, FlattenExtractor):
            raise ParameterError("network", f"{where}: only the flatten features extractor")
        return network_from_modules(
            [*actor.latent_pi, actor.mu], where, output_tanh=True, action_low=low,
            action_high=high, action_mapping="rescale",
        )  # fmt: skip
    if isinstance(policy, TD3Policy):
        td3_actor: Any = policy.actor
        if not isinstance(td3_actor.features_extractor, FlattenExtractor):
            raise ParameterError("network", f"{where}: only the flatten features extractor")
        net = network_from_modules(
            list(td3_actor.mu), where, action_low=low, action_high=high, action_mapping="rescale"
        )
        if net.spec.output_activation != "tanh":
            raise ParameterError("network", f"{where}: a TD3/DDPG actor ends in tanh")
        return net
    raise ParameterError("network", f"{where}: policy {type(policy).__name__} is not supported")


def load_sb3_model(path: Path, algorithm: str | None = None) -> tuple[Any, str]:
    """A Stable-Baselines3 model from a zip (CPU) and its algorithm's name — unpickles: trusted.

    With ``algorithm`` ``None`` each algorithm is tried (PPO first).
    """
    import stable_baselines3 as sb3

    if not zipfile.is_zipfile(path):
        raise ParameterError(
            "path", f"{str(path)!r} is not a saved Stable-Baselines3 model (not a zip file)"
        )
    names = [algorithm] if algorithm is not None else _candidates(path)
    errors = []
    for name in names:
        cls = getattr(sb3, name)
        try:
            return cls.load(path, device="cpu"), name
        except Exception as exc:  # a half-copied zip fails deep inside torch or pickle
            errors.append(f"{name}: {type(exc).__name__}: {exc}")
    reasons = "; ".join(errors).replace("\n", " ")
    raise ParameterError(
        "path",
        f"{str(path)!r} cannot be loaded as a Stable-Baselines3 model (damaged, incomplete or "
        f"of another algorithm: {reasons[:400]})",
    )


def _candidates(path: Path) -> list[str]:
    """The algorithms a zip's policy class (read from its JSON, not unpickled) points at."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data").decode("utf-8"))
        kind = str(data["policy_class"]["__module__"])
    except (KeyError, TypeError, ValueError, OSError, zipfile.BadZipFile):
        return list(SB3_ALGORITHMS)
    if "sac.policies" in kind:
        return ["SAC"]
    if "td3.policies" in kind:
        return ["TD3", "DDPG"]
    return ["PPO", "A2C"]


def load_vecnormalize(path: Path) -> Any:
    """The VecNormalize object of a ``VecNormalize.save`` pickle — unpickles: trusted."""
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with path.open("rb") as fh:
            vn = pickle.load(fh)  # the user passed --trust-pickle
    except Exception as exc:
        raise ParameterError(
            "path", f"{str(path)!r} is not readable VecNormalize statistics ({exc})"
        ) from None
    if not isinstance(vn, VecNormalize):
        raise ParameterError(
            "path", f"{str(path)!r} holds a {type(vn).__name__}, not VecNormalize statistics"
        )
    return vn


def vecnormalize_normaliser(vn: Any, where: str) -> ObsNormaliser | None:
    """The statistics of a VecNormalize (``None`` when it does not normalise observations)."""
    if not vn.norm_obs:
        return None
    rms: Any = vn.obs_rms
    mean = np.asarray(rms.mean, dtype=np.float64)
    if mean.shape != (N_OBS,):
        raise ParameterError(
            "observation",
            f"{where!r} normalises observations of shape {mean.shape}, this package's are "
            f"({N_OBS},)",
        )
    norm = ObsNormaliser(
        mean, np.asarray(rms.var, dtype=np.float64), float(vn.epsilon), float(vn.clip_obs)
    )
    norm.statistics()  # finite means, positive variances
    return norm


def _sb3_source(
    model_path: Path, stats_path: Path | None, algorithm: str | None
) -> tuple[PolicyNetwork, ObsNormaliser | None, str, Callable[[np.ndarray], np.ndarray]]:
    model, algo = load_sb3_model(model_path, algorithm)
    network = sb3_network(model, str(model_path))
    vn = load_vecnormalize(stats_path) if stats_path is not None else None
    normaliser = vecnormalize_normaliser(vn, str(stats_path)) if vn is not None else None

    def reference(obs: np.ndarray) -> np.ndarray:
        x = vn.normalize_obs(obs) if vn is not None and vn.norm_obs else obs
        action, _ = model.predict(x, deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(-1)

    return network, normaliser, algo, reference


def _torchscript_source(
    path: Path,
) -> tuple[PolicyNetwork, ObsNormaliser | None, Callable[[np.ndarray], np.ndarray]]:
    import torch

    try:
        module = torch.jit.load(str(path), map_location="cpu").eval()
    except Exception as exc:
        raise ParameterError(
            "path", f"{str(path)!r} is not a TorchScript file (torch.jit.save) ({exc})"
        ) from None
    names = dict(module.named_buffers())
    normaliser = None
    if _class_name(module) == "Sequential":
        modules = list(module.children())
    elif set(names) == {"mean", "std"} and hasattr(module, "net"):  # version 1's BC module
        mean = names["mean"].double().numpy()
        std = names["std"].double().numpy()
        normaliser = ObsNormaliser(mean, std**2, 0.0, 10.0)
        modules = list(module.net.children())
    else:
        raise ParameterError(
            "network",
            f"{str(path)!r}: only a TorchScript Sequential of linear layers and activations "
            "can be written as a bundle",
        )
    network = network_from_modules(modules, str(path))

    def reference(obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.asarray(obs, dtype=np.float32).reshape(1, N_OBS))
        with torch.no_grad():
            y = module(x)
        return np.clip(y.double().numpy().reshape(-1), -1.0, 1.0)

    return network, normaliser, reference


def _probes(normaliser: ObsNormaliser | None) -> np.ndarray:
    """Probe observations: around the statistics (some beyond their clip), else N(0, 1)."""
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 2.0, (N_PROBES, N_OBS))
    if normaliser is None:
        return z.astype(np.float32)
    return (normaliser.mean + np.sqrt(normaliser.var) * z).astype(np.float32)


@dataclass(frozen=True, kw_only=True)
class _Source:
    """What :func:`import_bundle` reads: the files of one kind of pickled source."""

    kind: str
    """``bundle-v1``, ``sb3-folder``, ``sb3-zip`` or ``torchscript``."""
    card: dict[str, Any] = field(default_factory=dict)
    """The keys kept from a version-1 card (empty otherwise)."""
    algorithm: str | None = None
    model_path: Path | None = None
    stats_path: Path | None = None
    torch_path: Path | None = None


def _classify(s: Path) -> _Source:
    """Name the kind of source at ``s`` and the files to read (nothing unpickled yet)."""
    if s.is_dir() and (s / CARD_NAME).is_file():
        return _v1_source(s)
    if s.is_dir():
        zips, pkls = sorted(s.glob("*.zip")), sorted(s.glob("*.pkl"))
        if len(zips) != 1 or len(pkls) > 1:
            raise ParameterError(
                "src", f"{str(s)!r} holds {len(zips)} model zip(s) and {len(pkls)} .pkl file(s); "
                "an SB3 folder holds exactly one model zip and at most one VecNormalize .pkl",
            )  # fmt: skip
        return _Source(kind="sb3-folder", model_path=zips[0], stats_path=pkls[0] if pkls else None)
    if (
        s.suffix.lower() == ".zip"
        and zipfile.is_zipfile(s)
        and "data" in zipfile.ZipFile(s).namelist()
    ):
        return _Source(kind="sb3-zip", model_path=s)
    if s.suffix.lower() in (".pt", ".pth") or zipfile.is_zipfile(s):
        return _Source(kind="torchscript", torch_path=s)
    raise ParameterError(
        "src", f"{str(s)!r} is not an SB3 folder or zip, a version-1 bundle or TorchScript"
    )


def _v1_source(s: Path) -> _Source:
    """A version-1 bundle folder: its card checked against this package's observation."""
    try:
        old = json.loads((s / CARD_NAME).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError("src", f"{str(s / CARD_NAME)!r} is not readable ({exc})") from None
    if not isinstance(old, dict) or old.get("format") != BUNDLE_FORMAT:
        raise ParameterError("src", f"{str(s / CARD_NAME)!r} is not a {BUNDLE_FORMAT} card")
    if old.get("format_version") != 1:
        raise ParameterError(
            "src", f"{str(s)!r} is a bundle of format version {old.get('format_version')!r}; "
            "only version 1 (pickled files) is imported",
        )  # fmt: skip
    for key, value in current_observation().items():
        if old.get(key) != value:
            raise ParameterError(
                "observation",
                f"policy {str(s)!r} was trained on {key} = {old.get(key)!r}, this package's "
                f"environments give {value!r}: it cannot drive them (retrain it)",
            )
    card = {k: old[k] for k in V1_CARD_KEYS if k in old}
    algorithm = str(old.get("algorithm"))
    model_path = stats_path = torch_path = None
    if algorithm == "BC":
        torch_path = s / "policy.pt"
    else:
        model_path = s / "model.zip"
        stats_path = s / "vecnormalize.pkl" if (s / "vecnormalize.pkl").is_file() else None
        if old.get("normalisation") == "vecnormalize" and stats_path is None:
            raise ParameterError("src", f"{str(s)!r} was trained with VecNormalize but lacks "
                                        "vecnormalize.pkl")  # fmt: skip
    return _Source(
        kind="bundle-v1", card=card, algorithm=algorithm, model_path=model_path,
        stats_path=stats_path, torch_path=torch_path,
    )  # fmt: skip


def import_bundle(
    src: str | Path, out: str | Path, *, trust_pickle: bool = False, command: str | None = None
) -> dict[str, Any]:
    """Convert a pickled model (module docstring) into a safe bundle at ``out``.

    Parameters
    ----------
    src
        SB3 folder, SB3 zip, version-1 bundle or TorchScript file.
    out
        Bundle folder to write (absent or empty; checked before ``src`` is read).
    trust_pickle
        Must be ``True``: reading ``src`` unpickles it, which can run code.
    command
        The command line to record in the card's ``imported_from``.

    Returns
    -------
    dict
        What was written (JSON-ready): ``out``, ``source``, ``kind``,
        ``algorithm``, ``normalisation``, ``network``, ``source_files``
        (SHA-256 of each file read) and ``max_abs_action_diff`` on the probes.

    Raises
    ------
    ParameterError
        Without ``trust_pickle`` (field ``--trust-pickle``), a bad ``out``
        (field ``--out``), a source that is missing, damaged or cannot be
        described by the bundle format.
    """
    s = Path(src)
    if not trust_pickle:
        raise ParameterError(
            "--trust-pickle",
            f"reading {str(s)!r} unpickles it, which can run any code the file holds; pass "
            "--trust-pickle only for a file you trust (e.g. one you trained yourself)",
        )
    target = check_out_folder(out, "--out")
    if not s.exists():
        raise ParameterError("src", f"no file or folder at {str(s)!r}")
    source = _classify(s)
    card, algorithm, kind = source.card, source.algorithm, source.kind
    model_path, stats_path, torch_path = source.model_path, source.stats_path, source.torch_path
    if torch_path is not None:
        if not torch_path.is_file():
            raise ParameterError("src", f"no TorchScript file at {str(torch_path)!r}")
        network, normaliser, reference = _torchscript_source(torch_path)
        algorithm = algorithm or "BC"
        read = [torch_path]
        norm_name = "standardise" if normaliser is not None else "none"
    else:
        assert model_path is not None
        if not model_path.is_file():
            raise ParameterError("src", f"{str(s)!r} lacks its model ({model_path.name})")
        network, normaliser, algorithm, reference = _sb3_source(model_path, stats_path, algorithm)
        read = [model_path] + ([stats_path] if stats_path is not None else [])
        norm_name = "vecnormalize" if normaliser is not None else "none"
    card.setdefault("env_id", "sbw/Road-v0")
    card.setdefault("max_torque_nm", 8.0)
    card.setdefault("library_versions", library_versions())
    card.update(algorithm=algorithm, normalisation=norm_name)
    digests = {p.name: sha256(p) for p in read}
    card["imported_from"] = {
        "source": str(s.resolve()), "kind": kind, "files_sha256": digests,
        "command": command or shlex.join(
            ["sbw-eval", "bundle", "import", str(s), "--out", str(target), "--trust-pickle"]
        ),
    }  # fmt: skip
    path = write_bundle(target, card, network, normaliser)
    played = load_policy(path)
    probes = _probes(normaliser)
    diff = max(float(np.max(np.abs(played.predict(o) - reference(o)))) for o in probes)
    if not diff <= MAX_ACTION_DIFF:
        shutil.rmtree(path, ignore_errors=True)
        raise ParameterError(
            "src", f"{str(s)!r}: the converted policy differs from the source by {diff:.3g} "
            f"in the action on the probes (at most {MAX_ACTION_DIFF}); nothing written",
        )  # fmt: skip
    return {
        "out": str(path), "source": str(s), "kind": kind, "algorithm": algorithm,
        "normalisation": norm_name, "network": network.spec.model_dump(),
        "source_files_sha256": digests, "probes": N_PROBES, "max_abs_action_diff": diff,
    }  # fmt: skip
