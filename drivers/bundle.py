"""Policy bundles: a trained driver model, its observation statistics and a model card.

A bundle is a folder::

    NAME/
      card.json          model card (below)
      model.zip          Stable-Baselines3 model (``model.save``), or
      policy.pt          TorchScript module observation -> action (behaviour cloning)
      vecnormalize.pkl   VecNormalize statistics (``venv.save``), when trained with them

The card (JSON) holds ``format`` (:data:`BUNDLE_FORMAT`), ``format_version``,
``algorithm`` (``PPO``, ``SAC``, ``TD3``, ``A2C``, ``DDPG`` or ``BC``),
``env_id`` and ``env_kwargs``, ``observation_version``
(:data:`OBSERVATION_VERSION`), ``observation_names`` and
``observation_shape``, ``action_shape``, ``max_torque_nm``,
``normalisation`` (``"vecnormalize"``, ``"in-model"`` — inside a TorchScript
module — or ``"none"``), ``training_command``,
``seed``, ``timesteps``, ``evaluation`` (what the trainer measured) and
``library_versions``.

:func:`load_policy` reads, besides a bundle:

* a folder written with Stable-Baselines3's own API and no card — exactly
  one model ``*.zip`` and at most one ``*.pkl`` of VecNormalize statistics;
* a bare model zip — played without normalisation, which the returned
  :class:`LoadedPolicy` states (``normalisation = "none"``,
  ``notes``) so the run record carries it.

A policy whose observation version, names or shape differ from this
package's is refused with :class:`~sbw_eval.errors.ParameterError`.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import uuid
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.observation import N_OBS, OBS_NAMES
from sbw_eval.errors import ParameterError

BUNDLE_FORMAT = "sbw-policy-bundle"
"""``format`` of a bundle's card."""

BUNDLE_FORMAT_VERSION = 1
"""``format_version`` this package writes and reads."""

OBSERVATION_VERSION = 1
"""Version of the observation layout of :mod:`envs.observation` (11 values, v1 order)."""

CARD_NAME = "card.json"
MODEL_NAME = "model.zip"
TORCH_NAME = "policy.pt"
VECNORM_NAME = "vecnormalize.pkl"

SB3_ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")
"""Stable-Baselines3 algorithms a bundle's model may be saved by."""

ALGORITHMS = (*SB3_ALGORITHMS, "BC")
"""``algorithm`` values of a card (``BC``: a TorchScript module, :data:`TORCH_NAME`)."""


@dataclass(frozen=True)
class ObsNormaliser:
    """VecNormalize's observation transform as plain arrays.

    ``clip((obs − mean) / sqrt(var + epsilon), −clip_obs, clip_obs)``, exactly
    as :meth:`stable_baselines3.common.vec_env.VecNormalize.normalize_obs`.
    """

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The normalised observation (float32, same shape)."""
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


@dataclass(frozen=True)
class LoadedPolicy:
    """A policy read from disk: what plays it and what is known about it.

    Attributes
    ----------
    predict
        Maps the raw observation (float32, ``(11,)``) to the normalised
        action (``(1,)``), normalisation applied.
    source
        The path it was read from.
    kind
        ``"bundle"``, ``"sb3-folder"`` (SB3 files, no card) or ``"sb3-zip"``.
    algorithm
        ``PPO`` … ``BC``.
    normalisation
        ``"vecnormalize"`` or ``"none"``.
    card
        The model card (``{}`` when there is none).
    notes
        What the run record should state (e.g. missing normalisation).
    max_torque_nm
        Torque of action +1 [N·m] the policy was trained with.
    normaliser
        The observation transform, or ``None``.
    model
        The Stable-Baselines3 model or TorchScript module itself.
    """

    predict: Callable[[np.ndarray], np.ndarray]
    source: str
    kind: str
    algorithm: str
    normalisation: str
    card: Mapping[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    max_torque_nm: float = 8.0
    normaliser: ObsNormaliser | None = None
    model: Any = None

    def record(self) -> dict[str, Any]:
        """What a run record stores about the policy (JSON-ready)."""
        return {
            "source": self.source,
            "kind": self.kind,
            "algorithm": self.algorithm,
            "normalisation": self.normalisation,
            "observation_version": self.card.get("observation_version"),
            "seed": self.card.get("seed"),
            "timesteps": self.card.get("timesteps"),
            "notes": list(self.notes),
        }


def current_observation() -> dict[str, Any]:
    """The card fields that describe this package's observation."""
    return {
        "observation_version": OBSERVATION_VERSION,
        "observation_names": list(OBS_NAMES),
        "observation_shape": [N_OBS],
        "action_shape": [1],
    }


def library_versions() -> dict[str, str]:
    """Versions of the libraries a model depends on (for the card)."""
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
    }


def write_bundle(
    target: str | Path,
    card: Mapping[str, Any],
    files: Mapping[str, Path],
) -> Path:
    """Write a bundle folder atomically.

    The files are copied into a temporary folder beside ``target``, the card
    written, and the folder renamed into place (an existing bundle at
    ``target`` is replaced; a reader never sees a half-written one).

    Parameters
    ----------
    target
        Bundle folder to create.
    card
        Model card; :func:`current_observation` and the format fields are
        added.
    files
        Bundle file name (:data:`MODEL_NAME`, :data:`TORCH_NAME`,
        :data:`VECNORM_NAME`) → existing file to copy.
    """
    out = Path(target)
    if out.name in ("", ".", ".."):
        raise ParameterError("out", f"must name a folder, got {str(target)!r}")
    if out.exists() and not out.is_dir():
        raise ParameterError("out", f"{str(target)!r} is a file; a bundle is a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / CARD_NAME).is_file():
        raise ParameterError(
            "out", f"{str(target)!r} is a folder that is not a bundle; refusing to replace it"
        )
    unknown = set(files) - {MODEL_NAME, TORCH_NAME, VECNORM_NAME}
    if unknown:
        raise ParameterError("files", f"unknown bundle file(s) {sorted(unknown)}")
    full = {"format": BUNDLE_FORMAT, "format_version": BUNDLE_FORMAT_VERSION, **card}
    full.update(current_observation())
    if full.get("algorithm") not in ALGORITHMS:
        raise ParameterError(
            "algorithm", f"must be one of {list(ALGORITHMS)}, got {full.get('algorithm')!r}"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    old = out.with_name(f".{out.name}.{os.getpid()}.{uuid.uuid4().hex}.old")
    tmp.mkdir()
    try:
        for name, src in files.items():
            shutil.copyfile(src, tmp / name)
        (tmp / CARD_NAME).write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
        if out.exists():
            os.replace(out, old)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return out


def read_card(folder: Path) -> dict[str, Any]:
    """The validated card of a bundle folder."""
    path = folder / CARD_NAME
    try:
        card = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError(
            "path", f"{str(path)!r} is not a readable model card ({exc})"
        ) from None
    if not isinstance(card, dict) or card.get("format") != BUNDLE_FORMAT:
        raise ParameterError("path", f"{str(path)!r} is not a {BUNDLE_FORMAT} card")
    if card.get("format_version") != BUNDLE_FORMAT_VERSION:
        raise ParameterError(
            "path",
            f"{str(path)!r}: bundle format_version {card.get('format_version')!r}, "
            f"this package reads {BUNDLE_FORMAT_VERSION}",
        )
    check_observation(card, str(folder))
    if card.get("algorithm") not in ALGORITHMS:
        raise ParameterError(
            "path",
            f"{str(path)!r}: algorithm must be one of {list(ALGORITHMS)}, "
            f"got {card.get('algorithm')!r}",
        )
    return card


def check_observation(card: Mapping[str, Any], where: str) -> None:
    """Refuse a card whose observation differs from this package's (field ``observation``)."""
    want = current_observation()
    for key in ("observation_version", "observation_shape", "action_shape", "observation_names"):
        got = card.get(key)
        if got != want[key]:
            raise ParameterError(
                "observation",
                f"policy {where!r} was trained on {key} = {got!r}, this package's "
                f"environments give {want[key]!r}: it cannot drive them (retrain it)",
            )


def _check_spaces(model: Any, where: str) -> None:
    """Refuse a model whose observation/action spaces are not (11,) / (1,)."""
    for name, expected in (("observation_space", (N_OBS,)), ("action_space", (1,))):
        shape = getattr(getattr(model, name, None), "shape", None)
        if shape is not None and tuple(shape) != expected:
            raise ParameterError(
                "observation",
                f"policy {where!r} has {name} of shape {tuple(shape)}, this package's "
                f"environments need {expected}",
            )


def load_sb3_model(path: Path, algorithm: str | None = None) -> tuple[Any, str]:
    """A Stable-Baselines3 model from a zip (CPU) and its algorithm's name.

    With ``algorithm`` ``None`` the zip's policy class decides (PPO/A2C share
    one, PPO is tried first).
    """
    import stable_baselines3 as sb3

    if not zipfile.is_zipfile(path):
        raise ParameterError(
            "path", f"{str(path)!r} is not a saved Stable-Baselines3 model (not a zip file)"
        )
    names = [algorithm] if algorithm is not None else list(SB3_ALGORITHMS)
    errors = []
    for name in names:
        cls = getattr(sb3, name)
        try:
            return cls.load(path, device="cpu"), name
        except (zipfile.BadZipFile, KeyError, ValueError, AssertionError, EOFError) as exc:
            errors.append(f"{name}: {exc}")
        except Exception as exc:  # a half-copied zip fails deep inside torch or pickle
            raise ParameterError(
                "path",
                f"{str(path)!r} cannot be loaded as a Stable-Baselines3 model (damaged or "
                f"incomplete: {type(exc).__name__}: {exc})",
            ) from None
    raise ParameterError(
        "path", f"{str(path)!r} is not a saved Stable-Baselines3 model ({'; '.join(errors)})"
    )


def load_normaliser(path: Path) -> ObsNormaliser:
    """The observation transform of a VecNormalize pickle (``venv.save``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with path.open("rb") as fh:
            vn = pickle.load(fh)
    except Exception as exc:
        raise ParameterError(
            "path", f"{str(path)!r} is not readable VecNormalize statistics ({exc})"
        ) from None
    if not isinstance(vn, VecNormalize):
        raise ParameterError(
            "path", f"{str(path)!r} holds a {type(vn).__name__}, not VecNormalize statistics"
        )
    rms: Any = vn.obs_rms  # one RunningMeanStd for a Box observation
    mean = np.asarray(rms.mean, dtype=np.float64)
    if mean.shape != (N_OBS,):
        raise ParameterError(
            "observation",
            f"{str(path)!r} normalises observations of shape {mean.shape}, "
            f"this package's are ({N_OBS},)",
        )
    if not vn.norm_obs:
        mean = np.zeros(N_OBS)
        var = np.ones(N_OBS) - vn.epsilon
        return ObsNormaliser(mean, var, float(vn.epsilon), float("inf"))
    return ObsNormaliser(
        mean, np.asarray(rms.var, dtype=np.float64), float(vn.epsilon), float(vn.clip_obs)
    )


def _sb3_predict(
    model: Any, normaliser: ObsNormaliser | None, deterministic: bool
) -> Callable[[np.ndarray], np.ndarray]:
    def predict(obs: np.ndarray) -> np.ndarray:
        x = normaliser(obs) if normaliser is not None else obs
        action, _ = model.predict(x, deterministic=deterministic)
        return np.asarray(action, dtype=np.float64).reshape(-1)

    return predict


def _torch_predict(
    module: Any, path: str, normaliser: ObsNormaliser | None
) -> Callable[[np.ndarray], np.ndarray]:
    import torch

    def predict(obs: np.ndarray) -> np.ndarray:
        x = normaliser(obs) if normaliser is not None else np.asarray(obs, dtype=np.float32)
        with torch.no_grad():
            y = module(torch.from_numpy(x.reshape(1, N_OBS)))
        if not isinstance(y, torch.Tensor) or y.numel() != 1:
            raise ParameterError(
                "action", f"TorchScript module {path!r} must return one value per observation"
            )
        return y.detach().double().numpy().reshape(1)

    return predict


def load_torchscript(path: Path) -> Any:
    """A TorchScript module from a file (``torch.jit.save``), in eval mode on the CPU."""
    import torch

    if not path.is_file():
        raise ParameterError("path", f"no TorchScript file at {str(path)!r}")
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except Exception as exc:
        raise ParameterError(
            "path", f"{str(path)!r} is not a TorchScript file (torch.jit.save) ({exc})"
        ) from None
    module.eval()
    return module


def load_torch_policy(path: str | Path) -> LoadedPolicy:
    """A TorchScript file (``torch:PATH``): raw observation ``(1, 11)`` → action ``(1, 1)``.

    The module receives the observation as this package's environments give
    it (no normalisation: a module that needs it carries it inside).
    """
    p = Path(path)
    module = load_torchscript(p)
    import torch

    try:
        with torch.no_grad():
            y = module(torch.zeros(1, N_OBS))
    except Exception as exc:
        raise ParameterError(
            "observation",
            f"TorchScript module {str(p)!r} does not accept a (1, {N_OBS}) float32 "
            f"observation ({type(exc).__name__}: {exc})",
        ) from None
    if not isinstance(y, torch.Tensor) or y.numel() != 1:
        shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
        raise ParameterError(
            "action", f"TorchScript module {str(p)!r} must return one action, got {shape}"
        )
    return LoadedPolicy(
        predict=_torch_predict(module, str(p), None), source=str(p), kind="torchscript",
        algorithm="torchscript", normalisation="none", model=module,
    )  # fmt: skip


def load_policy(path: str | Path, *, deterministic: bool = True) -> LoadedPolicy:
    """Read a bundle, an SB3 folder or a bare SB3 zip (module docstring).

    Parameters
    ----------
    path
        The bundle folder, SB3 folder or model zip (``PATH.zip`` is tried when
        ``PATH`` does not exist, as Stable-Baselines3 does).
    deterministic
        Use the policy's mean action.

    Raises
    ------
    ParameterError
        Missing or unreadable files (field ``path``), a mismatched
        observation (field ``observation``).
    """
    p = Path(path)
    if not p.exists() and Path(f"{p}.zip").is_file():
        p = Path(f"{p}.zip")
    if not p.exists():
        raise ParameterError("path", f"no saved policy at {str(path)!r}")
    where = str(p)
    if p.is_dir():
        if (p / CARD_NAME).is_file():
            return _load_bundle(p, deterministic)
        return _load_sb3_folder(p, deterministic)
    if p.suffix == ".pkl":
        raise ParameterError(
            "path",
            f"{where!r} holds observation statistics, not a model: give the folder that holds "
            f"both the model zip and this file (policy:{p.parent})",
        )
    model, algo = load_sb3_model(p)
    _check_spaces(model, where)
    note = (
        f"{where}: a bare model zip, played without observation normalisation "
        "(if it was trained with VecNormalize, give the folder holding its statistics)"
    )
    return LoadedPolicy(
        predict=_sb3_predict(model, None, deterministic),
        source=where, kind="sb3-zip", algorithm=algo, normalisation="none", notes=(note,),
        model=model,
    )  # fmt: skip


def _load_bundle(folder: Path, deterministic: bool) -> LoadedPolicy:
    card = read_card(folder)
    where = str(folder)
    vec = folder / VECNORM_NAME
    declared = card.get("normalisation", "none")
    if declared == "vecnormalize" and not vec.is_file():
        raise ParameterError(
            "path", f"bundle {where!r} was trained with VecNormalize but lacks {VECNORM_NAME}"
        )
    normaliser = load_normaliser(vec) if vec.is_file() else None
    torque = float(card.get("max_torque_nm", 8.0))
    if card["algorithm"] == "BC":
        model: Any = load_torchscript(folder / TORCH_NAME)
        predict = _torch_predict(model, str(folder / TORCH_NAME), normaliser)
    else:
        model_path = folder / MODEL_NAME
        if not model_path.is_file():
            raise ParameterError("path", f"bundle {where!r} lacks its model ({MODEL_NAME})")
        model, _ = load_sb3_model(model_path, card["algorithm"])
        _check_spaces(model, where)
        predict = _sb3_predict(model, normaliser, deterministic)
    return LoadedPolicy(
        predict=predict, source=where, kind="bundle", algorithm=card["algorithm"],
        normalisation="vecnormalize" if normaliser is not None else str(declared), card=card,
        max_torque_nm=torque, normaliser=normaliser, model=model,
    )  # fmt: skip


def _load_sb3_folder(folder: Path, deterministic: bool) -> LoadedPolicy:
    where = str(folder)
    zips = sorted(folder.glob("*.zip"))
    pkls = sorted(folder.glob("*.pkl"))
    if len(zips) != 1:
        raise ParameterError(
            "path",
            f"{where!r} has no {CARD_NAME} and {len(zips)} model zip(s); a folder without a card "
            "must hold exactly one SB3 model zip (and at most one VecNormalize .pkl)",
        )
    if len(pkls) > 1:
        raise ParameterError(
            "path", f"{where!r} holds {len(pkls)} .pkl files; which are the statistics?"
        )
    model, algo = load_sb3_model(zips[0])
    _check_spaces(model, where)
    normaliser = load_normaliser(pkls[0]) if pkls else None
    notes: tuple[str, ...] = ()
    if normaliser is None:
        notes = (f"{where}: no VecNormalize statistics beside the model; played unnormalised",)
    return LoadedPolicy(
        predict=_sb3_predict(model, normaliser, deterministic), source=where, kind="sb3-folder",
        algorithm=algo, normalisation="vecnormalize" if normaliser else "none", notes=notes,
        normaliser=normaliser, model=model,
    )  # fmt: skip
