"""Policy bundles: a trained driver as data — a model card, the weights and the statistics.

A bundle is a folder of plain data files; loading one runs no code from it::

    NAME/
      card.json            model card, validated by :class:`Card` (unknown keys refused)
      policy.safetensors   the policy network's weights (safetensors: arrays, no pickle)
      normalisation.json   observation statistics (:class:`Statistics`), unless
                           the card says ``normalisation = "none"``

The card declares the network (:class:`NetworkCard`): the hidden layer sizes
and activation, an optional ``tanh`` on the output, the action bounds and how
the output maps onto them (``clip``: Stable-Baselines3's on-policy
algorithms; ``rescale`` from [-1, 1]: its squashed off-policy ones).  The
loader rebuilds that network with :mod:`torch` and fills in the weights, whose
names and shapes must be exactly ``layers.K.weight`` ``(out, in)`` and
``layers.K.bias`` ``(out,)``; every value must be finite.

Besides the network the card holds ``format`` (:data:`BUNDLE_FORMAT`),
``format_version`` (:data:`BUNDLE_FORMAT_VERSION`), ``algorithm``,
``env_id``/``env_kwargs``, the observation (``observation_version``,
``observation_names``, ``observation_shape``, ``action_shape``: those of
:mod:`envs.observation`), ``max_torque_nm``, ``normalisation`` and what the
trainer recorded (command, seed, steps, evaluation, library versions) or, for
an imported model, where it came from (``imported_from``).

Nothing pickled is ever loaded here: a bundle or path that holds pickled
objects — Stable-Baselines3's ``model.zip`` and ``vecnormalize.pkl``, a
TorchScript or ``torch.save`` file, a bundle of format version 1 — is refused
with :class:`~sbw_eval.errors.ParameterError` naming the one command that
converts it, for a user who trusts the file
(``sbw-eval bundle import SRC --out DIR --trust-pickle``,
:mod:`drivers.bundle_import`).  docs/bundles.md has the rule and the format.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError, model_validator

from envs.observation import N_OBS, OBS_NAMES
from sbw_eval.errors import ConfigFileError, ParameterError

BUNDLE_FORMAT = "sbw-policy-bundle"
"""``format`` of a bundle's card."""

BUNDLE_FORMAT_VERSION = 2
"""``format_version`` this package writes and reads (1 held pickles; it is only imported)."""

OBSERVATION_VERSION = 1
"""Version of the observation layout of :mod:`envs.observation` (11 values, v1 order)."""

CARD_NAME = "card.json"
WEIGHTS_NAME = "policy.safetensors"
STATS_NAME = "normalisation.json"
BUNDLE_FILES = (CARD_NAME, WEIGHTS_NAME, STATS_NAME)
"""The files a bundle may hold (others are ignored, pickles refused)."""

PICKLE_SUFFIXES = (".pkl", ".pickle", ".zip", ".pt", ".pth", ".ckpt", ".joblib")
"""Files that hold (or may hold) pickled objects: a bundle holding one is refused."""

MAX_CARD_BYTES = 1 << 20
MAX_STATS_BYTES = 1 << 20
MAX_WEIGHTS_BYTES = 64 << 20
"""Largest card, statistics and weights file read [bytes]."""

MAX_LAYER_WIDTH = 4096
MAX_HIDDEN_LAYERS = 16
"""Largest hidden layer and number of hidden layers a card may declare."""

SB3_ALGORITHMS = ("PPO", "SAC", "TD3", "A2C", "DDPG")
"""Stable-Baselines3 algorithms a bundle's policy may have been trained by."""

ALGORITHMS = (*SB3_ALGORITHMS, "BC")
"""``algorithm`` values of a card (``BC``: behaviour cloning, :mod:`drivers.clone`)."""

ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu", "silu", "gelu")
"""Hidden-layer activations a card may name (torch's defaults of each)."""

IMPORT_COMMAND = "sbw-eval bundle import {src} --out NEW_DIR --trust-pickle"
"""The one command that reads pickled model files (for a user who trusts them)."""

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def pickle_refusal(where: str, what: str) -> ParameterError:
    """The error for a path that holds pickled objects (field ``policy``)."""
    return ParameterError(
        "policy",
        f"{where!r} holds {what}, which can run code when loaded and is never loaded here "
        f"(bundles are data); if you trust it, convert it once: "
        f"{IMPORT_COMMAND.format(src=where)}",
    )


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class NetworkCard(_Strict):
    """The policy network a card declares (rebuilt by the loader, weights from the bundle)."""

    hidden_sizes: list[Annotated[int, Field(ge=1, le=MAX_LAYER_WIDTH)]] = Field(
        max_length=MAX_HIDDEN_LAYERS,
        description=f"a list of at most {MAX_HIDDEN_LAYERS} layer widths, each 1 … "
        f"{MAX_LAYER_WIDTH}",
    )
    activation: Literal["tanh", "relu", "elu", "leaky_relu", "silu", "gelu"] = Field(
        description=f"one of {list(ACTIVATIONS)}"
    )
    output_activation: Literal["none", "tanh"] = Field(description="'none' or 'tanh'")
    action_low: list[FiniteFloat] = Field(
        min_length=1, max_length=1, description="one finite number per action (1)"
    )
    action_high: list[FiniteFloat] = Field(
        min_length=1, max_length=1, description="one finite number per action (1), > action_low"
    )
    action_mapping: Literal["clip", "rescale"] = Field(
        description="'clip' (to the bounds) or 'rescale' (from [-1, 1] to the bounds)"
    )

    @model_validator(mode="after")
    def _bounds(self) -> NetworkCard:
        if not all(lo < hi for lo, hi in zip(self.action_low, self.action_high, strict=True)):
            raise ValueError("action_low must be below action_high")
        if self.action_mapping == "rescale" and self.output_activation != "tanh":
            raise ValueError("action_mapping 'rescale' needs output_activation 'tanh'")
        return self

    def layer_shapes(self, n_in: int, n_out: int) -> list[tuple[int, int]]:
        """``(out, in)`` of each linear layer."""
        sizes = [n_in, *self.hidden_sizes, n_out]
        return [(sizes[k + 1], sizes[k]) for k in range(len(sizes) - 1)]


_OPTIONAL_INT = Annotated[int, Field(ge=0, le=2**63 - 1)]


class Card(_Strict):
    """A bundle's model card (``card.json``)."""

    format: Literal["sbw-policy-bundle"] = Field(description=f"{BUNDLE_FORMAT!r}")
    format_version: int = Field(description=f"{BUNDLE_FORMAT_VERSION}")
    algorithm: Literal["PPO", "SAC", "TD3", "A2C", "DDPG", "BC"] = Field(
        description=f"one of {list(ALGORITHMS)}"
    )
    env_id: str = Field(max_length=200, description="a Gymnasium id such as 'sbw/Road-v0'")
    env_kwargs: dict[str, JsonValue] = Field(default_factory=dict, description="a JSON object")
    observation_version: int = Field(description=f"{OBSERVATION_VERSION}")
    observation_names: list[str] = Field(description=f"{list(OBS_NAMES)}")
    observation_shape: list[int] = Field(description=f"[{N_OBS}]")
    action_shape: list[int] = Field(description="[1]")
    max_torque_nm: FiniteFloat = Field(
        default=8.0, gt=0.0, le=50.0, description="a number in (0, 50] [N·m]"
    )
    normalisation: Literal["vecnormalize", "standardise", "none"] = Field(
        description=f"'vecnormalize' or 'standardise' (statistics in {STATS_NAME}) or 'none'"
    )
    network: NetworkCard = Field(description="the network (hidden_sizes, activation, ...)")
    training_command: str | None = Field(default=None, description="a string")
    seed: _OPTIONAL_INT | None = Field(default=None, description="an integer ≥ 0")
    timesteps: _OPTIONAL_INT | None = Field(default=None, description="an integer ≥ 0")
    selected_at_timesteps: _OPTIONAL_INT | None = Field(default=None, description="an integer ≥ 0")
    hyperparameters: dict[str, JsonValue] = Field(default_factory=dict, description="a JSON object")
    training_wall_s: FiniteFloat | None = Field(default=None, ge=0.0, description="seconds ≥ 0")
    training_cpu_s: FiniteFloat | None = Field(default=None, ge=0.0, description="seconds ≥ 0")
    training_mse: FiniteFloat | None = Field(default=None, ge=0.0, description="a number ≥ 0")
    evaluation: dict[str, JsonValue] = Field(default_factory=dict, description="a JSON object")
    library_versions: dict[str, str] = Field(
        default_factory=dict, description="an object of version strings"
    )
    imported_from: dict[str, JsonValue] | None = Field(
        default=None, description="a JSON object (source, file digests, command)"
    )

    @model_validator(mode="after")
    def _version(self) -> Card:
        if self.format_version != BUNDLE_FORMAT_VERSION:
            raise ValueError(
                f"format_version: {self.format_version} is not read here (this package reads "
                f"{BUNDLE_FORMAT_VERSION})"
            )
        return self


class Statistics(_Strict):
    """Observation statistics (``normalisation.json``).

    ``clip((obs − mean) / sqrt(var + epsilon), −clip_obs, clip_obs)``, as
    Stable-Baselines3's ``VecNormalize.normalize_obs``.
    """

    mean: list[FiniteFloat] = Field(description=f"{N_OBS} finite numbers")
    var: list[Annotated[float, Field(gt=0.0, allow_inf_nan=False)]] = Field(
        description=f"{N_OBS} finite numbers > 0"
    )
    epsilon: FiniteFloat = Field(ge=0.0, le=1.0, description="a number in [0, 1]")
    clip_obs: FiniteFloat = Field(gt=0.0, le=1e6, description="a number in (0, 1e6]")

    @model_validator(mode="after")
    def _shapes(self) -> Statistics:
        if len(self.mean) != N_OBS or len(self.var) != N_OBS:
            raise ValueError(
                f"mean and var must have {N_OBS} values each (the observation's), got "
                f"{len(self.mean)} and {len(self.var)}"
            )
        return self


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

    def statistics(self) -> Statistics:
        """The validated statistics (raises :class:`ParameterError` for bad values)."""
        try:
            return Statistics(
                mean=[float(v) for v in np.asarray(self.mean).reshape(-1)],
                var=[float(v) for v in np.asarray(self.var).reshape(-1)],
                epsilon=float(self.epsilon), clip_obs=float(self.clip_obs),
            )  # fmt: skip
        except ValidationError as exc:
            raise ParameterError("normalisation", _format_error(exc, Statistics)) from None

    @classmethod
    def from_statistics(cls, stats: Statistics) -> ObsNormaliser:
        """The transform of validated statistics."""
        return cls(
            np.array(stats.mean, dtype=np.float64), np.array(stats.var, dtype=np.float64),
            float(stats.epsilon), float(stats.clip_obs),
        )  # fmt: skip


@dataclass(frozen=True)
class PolicyNetwork:
    """A feed-forward policy as data: the declared network and its weights.

    Attributes
    ----------
    spec
        The architecture (:class:`NetworkCard`).
    weights
        ``(weight, bias)`` of each linear layer, float32, ``(out, in)`` and
        ``(out,)``.
    """

    spec: NetworkCard
    weights: tuple[tuple[np.ndarray, np.ndarray], ...]

    def tensors(self) -> dict[str, np.ndarray]:
        """The weights under their bundle names (``layers.K.weight`` / ``.bias``)."""
        out: dict[str, np.ndarray] = {}
        for k, (w, b) in enumerate(self.weights):
            out[f"layers.{k}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
            out[f"layers.{k}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
        return out


class BundleNetwork:
    """The rebuilt network: ``predict(obs)`` as Stable-Baselines3's deterministic ``predict``.

    Parameters
    ----------
    network
        The declared network and its weights (checked by :func:`check_network`).
    """

    def __init__(self, network: PolicyNetwork) -> None:
        import torch

        spec = network.spec
        act: dict[str, Callable[[], torch.nn.Module]] = {
            "tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU,
            "leaky_relu": torch.nn.LeakyReLU, "silu": torch.nn.SiLU, "gelu": torch.nn.GELU,
        }  # fmt: skip
        layers: list[torch.nn.Module] = []
        for k, (w, b) in enumerate(network.weights):
            lin = torch.nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(np.array(w, dtype=np.float32)))
                lin.bias.copy_(torch.from_numpy(np.array(b, dtype=np.float32)))
            layers.append(lin)
            if k < len(network.weights) - 1:
                layers.append(act[spec.activation]())
        if spec.output_activation == "tanh":
            layers.append(torch.nn.Tanh())
        self.net = torch.nn.Sequential(*layers).eval()
        self.spec = spec
        self.low = np.array(spec.action_low, dtype=np.float32)
        self.high = np.array(spec.action_high, dtype=np.float32)

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The action of a float32 observation ``(11,)`` (and no recurrent state)."""
        import torch

        if not deterministic:
            raise ParameterError(
                "deterministic", "a bundle holds the deterministic policy only (True)"
            )
        x = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        with torch.no_grad():
            y = self.net(torch.from_numpy(x)).numpy().reshape(-1)
        if self.spec.action_mapping == "clip":
            return np.clip(y, self.low, self.high), None
        return self.low + (0.5 * (y + 1.0) * (self.high - self.low)), None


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
        ``"bundle"`` (or ``"torchscript"``, :func:`load_torch_policy` with
        ``trust_code``).
    algorithm
        ``PPO`` … ``BC``.
    normalisation
        ``"vecnormalize"``, ``"standardise"`` or ``"none"``.
    card
        The model card (``{}`` when there is none).
    notes
        What the run record should state.
    max_torque_nm
        Torque of action +1 [N·m] the policy was trained with.
    normaliser
        The observation transform, or ``None``.
    model
        The rebuilt network (:class:`BundleNetwork`) or TorchScript module.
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


# --------------------------------------------------------------------------- validation
def _format_error(exc: ValidationError, model: type[BaseModel]) -> str:
    """The first error of a validation as one line: the field, what is wrong, what is allowed."""
    err = exc.errors()[0]
    loc = [str(p) for p in err["loc"]]
    key = ".".join(loc) or "(file)"
    if err["type"] == "extra_forbidden":
        owner: type[BaseModel] = model
        if loc[:1] == ["network"] and model is Card:
            owner = NetworkCard
        return f"{key}: unknown key; allowed keys {sorted(owner.model_fields)}"
    msg = str(err["msg"]).removeprefix("Value error, ")
    allowed = None
    fields: dict[str, Any] = dict(model.model_fields)
    if loc and loc[0] in fields:
        info = fields[loc[0]]
        if loc[0] == "network" and len(loc) > 1 and loc[1] in NetworkCard.model_fields:
            info = NetworkCard.model_fields[loc[1]]
        allowed = info.description
    if err["type"] == "missing":
        return f"{key}: missing" + (f" (allowed: {allowed})" if allowed else "")
    if err["type"] == "value_error":  # the model's own checks name their fields
        return msg if not loc else f"{key}: {msg}"
    given = repr(err.get("input"))
    given = given if len(given) <= 60 else given[:57] + "..."
    return f"{key}: {msg}, got {given}" + (f" (allowed: {allowed})" if allowed else "")


def validate_card(data: Any, where: str) -> Card:
    """A validated :class:`Card` from parsed JSON (:class:`ConfigFileError` naming ``where``)."""
    if isinstance(data, dict) and data.get("format") == BUNDLE_FORMAT:
        version = data.get("format_version")
        if version == 1:
            raise pickle_refusal(
                str(Path(where).parent), "a bundle of format version 1 (pickled model files)"
            )
    try:
        return Card.model_validate(data)
    except ValidationError as exc:
        raise ConfigFileError(where, _format_error(exc, Card)) from None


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


def check_network(
    spec: NetworkCard, tensors: Mapping[str, np.ndarray], where: str
) -> PolicyNetwork:
    """The weights of ``spec`` from named arrays: exact names, shapes, float32, finite."""
    shapes = spec.layer_shapes(N_OBS, 1)
    want: dict[str, tuple[int, ...]] = {}
    for k, (n_out, n_in) in enumerate(shapes):
        want[f"layers.{k}.weight"] = (n_out, n_in)
        want[f"layers.{k}.bias"] = (n_out,)
    missing = sorted(set(want) - set(tensors))
    extra = sorted(set(tensors) - set(want))
    if missing or extra:
        raise ConfigFileError(
            where,
            f"weights {missing or extra} {'missing' if missing else 'not in the network'}; the "
            f"card's network needs exactly {sorted(want)}",
        )
    weights = []
    for k in range(len(shapes)):
        pair = []
        for part in ("weight", "bias"):
            name = f"layers.{k}.{part}"
            arr = tensors[name]
            if arr.dtype != np.float32:
                raise ConfigFileError(where, f"{name}: must be float32, got {arr.dtype}")
            if arr.shape != want[name]:
                raise ConfigFileError(
                    where, f"{name}: shape {arr.shape} does not match the card's network "
                    f"(needs {want[name]})",
                )  # fmt: skip
            if not np.all(np.isfinite(arr)):
                raise ConfigFileError(where, f"{name}: holds non-finite values")
            pair.append(arr)
        weights.append((pair[0], pair[1]))
    return PolicyNetwork(spec, tuple(weights))


# --------------------------------------------------------------------------- reading
def _read_file(path: Path, limit: int) -> bytes:
    """A bundle file's bytes: a regular file inside the folder (no symlink), at most ``limit``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        raise ParameterError("path", f"bundle {str(path.parent)!r} lacks {path.name}") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ParameterError(
                "path",
                f"{str(path)!r} is a symbolic link; a bundle's files must be regular files in "
                "its folder",
            ) from None
        raise ParameterError("path", f"{str(path)!r} cannot be read ({exc.strerror})") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ParameterError("path", f"{str(path)!r} is not a regular file")
        if st.st_size > limit:
            raise ParameterError(
                "path", f"{str(path)!r} is {st.st_size} bytes; at most {limit} are read"
            )
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise ParameterError(
            "path", f"{str(path)!r} is over {limit} bytes; at most {limit} are read"
        )
    return data


def _json(path: Path, limit: int) -> Any:
    data = _read_file(path, limit)
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        reason = exc.msg if isinstance(exc, json.JSONDecodeError) else type(exc).__name__
        raise ConfigFileError(str(path), f"is not a JSON file ({reason})") from None


def _refuse_pickles(folder: Path) -> None:
    """Refuse a folder that holds files of :data:`PICKLE_SUFFIXES`."""
    try:
        names = sorted(e.name for e in os.scandir(folder))
    except OSError as exc:
        raise ParameterError("path", f"{str(folder)!r} cannot be listed ({exc.strerror})") from None
    pickled = [n for n in names if n.lower().endswith(PICKLE_SUFFIXES)]
    if pickled:
        raise pickle_refusal(str(folder), f"pickled model files ({', '.join(pickled)})")


@dataclass(frozen=True)
class BundleData:
    """What a bundle folder holds, validated (no torch needed)."""

    folder: Path
    card: Card
    network: PolicyNetwork
    normaliser: ObsNormaliser | None


def read_bundle(folder: str | Path) -> BundleData:
    """Read and check a bundle folder: card, weights and statistics; runs nothing from it.

    Raises
    ------
    ParameterError
        A path that is not a bundle, holds pickled objects (field ``policy``,
        naming the import command), a file that is missing, a symbolic link or
        too large (field ``path``), an observation of another layout (field
        ``observation``).
    ConfigFileError
        A card, statistics or weights file with bad content (names the file
        and the key).
    """
    from safetensors import SafetensorError
    from safetensors.numpy import load as load_tensors

    p = Path(folder)
    where = str(p)
    if not p.is_dir():
        raise ParameterError("path", f"no bundle folder at {where!r}")
    _refuse_pickles(p)
    if not (p / CARD_NAME).exists() and not (p / CARD_NAME).is_symlink():
        raise ParameterError(
            "path", f"{where!r} is not a policy bundle (no {CARD_NAME}; docs/bundles.md)"
        )
    card = validate_card(_json(p / CARD_NAME, MAX_CARD_BYTES), str(p / CARD_NAME))
    check_observation(card.model_dump(), where)
    raw = _read_file(p / WEIGHTS_NAME, MAX_WEIGHTS_BYTES)
    try:
        tensors = load_tensors(raw)
    except (SafetensorError, ValueError, TypeError, OverflowError) as exc:
        raise ConfigFileError(
            str(p / WEIGHTS_NAME), f"is not a safetensors file of float32 arrays ({exc})"
        ) from None
    network = check_network(card.network, tensors, str(p / WEIGHTS_NAME))
    stats_path = p / STATS_NAME
    has_stats = stats_path.exists() or stats_path.is_symlink()
    normaliser = None
    if card.normalisation == "none":
        if has_stats:
            raise ConfigFileError(
                str(p / CARD_NAME),
                f"normalisation: 'none', but the bundle holds {STATS_NAME} (say which: "
                "'vecnormalize'/'standardise' or remove the file)",
            )
    else:
        data = _json(stats_path, MAX_STATS_BYTES)
        try:
            stats = Statistics.model_validate(data)
        except ValidationError as exc:
            raise ConfigFileError(str(stats_path), _format_error(exc, Statistics)) from None
        normaliser = ObsNormaliser.from_statistics(stats)
    return BundleData(p, card, network, normaliser)


def read_card(folder: str | Path) -> dict[str, Any]:
    """The validated card of a bundle folder, as a JSON-ready mapping."""
    p = Path(folder)
    _refuse_pickles(p)
    card = validate_card(_json(p / CARD_NAME, MAX_CARD_BYTES), str(p / CARD_NAME))
    return card.model_dump(mode="json", exclude_none=True)


def check_policy_path(path: str | Path, *, torchscript: bool = False) -> None:
    """Check what ``policy:PATH`` (or ``torch:PATH``) names, building no network.

    For scenario and sweep validation: raises as :func:`load_policy` would
    (``torch:PATH`` always: TorchScript is a program, never loaded by name).
    """
    if torchscript:
        raise pickle_refusal(str(path), "a TorchScript program (torch:PATH)")
    p = _resolve(path)
    if p.is_dir():
        read_bundle(p)
    else:
        _refuse_file(p)


# --------------------------------------------------------------------------- writing
def write_bundle(
    target: str | Path,
    card: Mapping[str, Any],
    network: PolicyNetwork,
    normaliser: ObsNormaliser | None = None,
) -> Path:
    """Write a bundle folder atomically; refuses a target that exists and is not empty.

    The files are written into a temporary folder beside ``target``, checked
    by reading them back (:func:`read_bundle`), and the folder renamed into
    place (a reader never sees a half-written bundle).

    Parameters
    ----------
    target
        Bundle folder to create (absent or empty).
    card
        Model card fields; the format, the observation and ``network`` are
        added, ``normalisation`` from ``normaliser`` unless given
        (``"standardise"`` for fitted statistics of behaviour cloning).
    network
        The policy network and its weights.
    normaliser
        The observation statistics, or ``None``.
    """
    from safetensors.numpy import save as save_tensors

    out = check_out_folder(target)
    full: dict[str, Any] = {"format": BUNDLE_FORMAT, "format_version": BUNDLE_FORMAT_VERSION}
    full.update(card)
    full.update(current_observation())
    full["network"] = network.spec.model_dump()
    if "normalisation" not in full or normaliser is None:
        full["normalisation"] = "vecnormalize" if normaliser is not None else "none"
    checked = validate_card(full, f"{out / CARD_NAME} (being written)")
    check_network(checked.network, network.tensors(), f"{out / WEIGHTS_NAME} (being written)")
    stats = normaliser.statistics() if normaliser is not None else None
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    tmp.mkdir()
    try:
        (tmp / WEIGHTS_NAME).write_bytes(save_tensors(network.tensors()))
        if stats is not None:
            (tmp / STATS_NAME).write_text(json.dumps(stats.model_dump(), indent=2) + "\n")
        text = json.dumps(checked.model_dump(mode="json", exclude_none=True), indent=2)
        (tmp / CARD_NAME).write_text(text + "\n")
        read_bundle(tmp)
        if out.is_dir():
            out.rmdir()  # empty (checked above); rename replaces only an absent folder
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def check_out_folder(target: str | Path, field_name: str = "out") -> Path:
    """A bundle's output folder: absent or an empty folder (checked before any work)."""
    out = Path(target)
    if out.name in ("", ".", ".."):
        raise ParameterError(field_name, f"must name a folder, got {str(target)!r}")
    if out.is_symlink():
        raise ParameterError(field_name, f"{str(target)!r} is a symbolic link; name a new folder")
    if out.exists() and not out.is_dir():
        raise ParameterError(field_name, f"{str(target)!r} is a file; a bundle is a folder")
    if out.is_dir() and any(out.iterdir()):
        raise ParameterError(
            field_name, f"{str(target)!r} is not empty; give a new or empty folder (nothing "
            "in it is replaced)",
        )  # fmt: skip
    return out


# --------------------------------------------------------------------------- loading
def _resolve(path: str | Path) -> Path:
    p = Path(path)
    if not p.exists() and Path(f"{p}.zip").is_file():
        p = Path(f"{p}.zip")
    if not p.exists() and not p.is_symlink():
        raise ParameterError("path", f"no saved policy at {str(path)!r}")
    return p


def _refuse_file(p: Path) -> None:
    """A policy path that is a file: pickled or not, it is not a bundle."""
    if p.suffix.lower() in (".zip", ".pkl", ".pickle"):
        what = (
            "a Stable-Baselines3 model zip (pickled objects)" if p.suffix.lower() == ".zip"
            else "pickled observation statistics"
        )  # fmt: skip
        raise pickle_refusal(str(p), what)
    if p.suffix.lower() in PICKLE_SUFFIXES:
        raise pickle_refusal(str(p), "a torch file (a pickled or TorchScript program)")
    raise ParameterError(
        "path", f"{str(p)!r} is a file; a policy is a bundle folder (docs/bundles.md)"
    )


def _predict(
    net: BundleNetwork, normaliser: ObsNormaliser | None
) -> Callable[[np.ndarray], np.ndarray]:
    def predict(obs: np.ndarray) -> np.ndarray:
        x = normaliser(obs) if normaliser is not None else np.asarray(obs, dtype=np.float32)
        action, _ = net.predict(x)
        return np.asarray(action, dtype=np.float64).reshape(-1)

    return predict


def load_policy(path: str | Path, *, deterministic: bool = True) -> LoadedPolicy:
    """Read a policy bundle (module docstring); nothing from the folder is executed.

    Parameters
    ----------
    path
        The bundle folder.
    deterministic
        Must be ``True``: a bundle holds the deterministic policy.

    Raises
    ------
    ParameterError
        Missing, unreadable or pickle-bearing paths (fields ``path``,
        ``policy``), a mismatched observation (field ``observation``).
    ConfigFileError
        Bad card, statistics or weights (names the file and key).
    """
    if not deterministic:
        raise ParameterError("deterministic", "a bundle holds the deterministic policy only")
    p = _resolve(path)
    if not p.is_dir():
        _refuse_file(p)
    data = read_bundle(p)
    net = BundleNetwork(data.network)
    card = data.card.model_dump(mode="json", exclude_none=True)
    return LoadedPolicy(
        predict=_predict(net, data.normaliser), source=str(p), kind="bundle",
        algorithm=data.card.algorithm, normalisation=data.card.normalisation, card=card,
        max_torque_nm=float(data.card.max_torque_nm), normaliser=data.normaliser, model=net,
    )  # fmt: skip


def load_torch_policy(path: str | Path, *, trust_code: bool = False) -> LoadedPolicy:
    """A TorchScript file: raw observation ``(1, 11)`` → action ``(1, 1)`` — code, so trusted only.

    TorchScript is a serialized program (and its loader unpickles): it runs
    only when the caller says it trusts the file.  The driver name
    ``torch:PATH`` never does; ``sbw-eval bundle import PATH --out DIR
    --trust-pickle`` converts a plain ``Sequential`` of linear layers into a
    bundle.

    Parameters
    ----------
    path
        The TorchScript file (``torch.jit.save``).
    trust_code
        ``True`` to load it; otherwise :class:`ParameterError` (field
        ``policy``) naming the import command.
    """
    p = Path(path)
    if not trust_code:
        raise pickle_refusal(str(p), "a TorchScript program (torch:PATH)")
    import torch

    if not p.is_file():
        raise ParameterError("path", f"no TorchScript file at {str(p)!r}")
    try:
        module = torch.jit.load(str(p), map_location="cpu")
    except Exception as exc:
        raise ParameterError(
            "path", f"{str(p)!r} is not a TorchScript file (torch.jit.save) ({exc})"
        ) from None
    module.eval()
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

    def predict(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(1, N_OBS)
        with torch.no_grad():
            out = module(torch.from_numpy(x))
        return out.detach().double().numpy().reshape(1)

    return LoadedPolicy(
        predict=predict, source=str(p), kind="torchscript", algorithm="torchscript",
        normalisation="none", model=module,
        notes=(f"{p}: a TorchScript program, loaded because the caller trusted it",),
    )  # fmt: skip


def mlp_network(
    weights: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    activation: str = "tanh",
    output_activation: str = "none",
    action_low: float = -1.0,
    action_high: float = 1.0,
    action_mapping: str = "clip",
) -> PolicyNetwork:
    """A :class:`PolicyNetwork` from linear layers' ``(weight, bias)`` (checked).

    Raises
    ------
    ParameterError
        Bad architecture values (field ``network``) or weights.
    """
    hidden = [int(np.asarray(w).shape[0]) for w, _ in weights[:-1]]
    try:
        spec = NetworkCard(
            hidden_sizes=hidden, activation=activation,  # type: ignore[arg-type]
            output_activation=output_activation,  # type: ignore[arg-type]
            action_low=[float(action_low)], action_high=[float(action_high)],
            action_mapping=action_mapping,  # type: ignore[arg-type]
        )  # fmt: skip
    except ValidationError as exc:
        raise ParameterError("network", _format_error(exc, NetworkCard)) from None
    tensors = {}
    for k, (w, b) in enumerate(weights):
        tensors[f"layers.{k}.weight"] = np.asarray(w, dtype=np.float32)
        tensors[f"layers.{k}.bias"] = np.asarray(b, dtype=np.float32)
    try:
        return check_network(spec, tensors, "network")
    except ConfigFileError as exc:
        raise ParameterError("network", exc.message) from None
