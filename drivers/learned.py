"""Learned drivers: adapters that turn a trained policy into a :class:`~drivers.base.Driver`.

A learned policy maps the observation vector of :mod:`envs.observation` to
the environment's normalised action (hand-wheel torque / ``max_torque_nm``,
in [-1, 1]).  The adapters here check what the policy returns (finite, one
value), clip it to [-1, 1] and scale it back to N·m, so a learned policy
drives exactly like a scripted one:

* :class:`CallableDriver` — any callable ``obs -> action``;
* :class:`Sb3Driver` — a Stable-Baselines3 model (anything with
  ``predict(obs, deterministic=...)``), with its VecNormalize statistics
  when it has them; :meth:`Sb3Driver.load` reads a policy bundle
  (:mod:`drivers.bundle`: data only, the network rebuilt from its card);
* :class:`TorchDriver` — a ``torch.nn.Module`` mapping a ``(1, 11)`` float32
  tensor to a ``(1, 1)`` action;
* :class:`PolicyDriver` — any policy read from disk by
  :func:`drivers.bundle.load_policy` (``policy:PATH``, ``learned``) or, for a
  caller who trusts a TorchScript program,
  :func:`drivers.bundle.load_torch_policy`; its
  :attr:`~PolicyDriver.policy_record` goes into the run record.

The policies are feed-forward: no recurrent state is carried between
decisions.  ``torch`` and ``stable_baselines3`` are imported only when an
adapter that needs them is used, so ``import drivers`` stays fast.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from drivers.bundle import SB3_ALGORITHMS, LoadedPolicy, ObsNormaliser, load_policy
from envs.observation import N_OBS, action_to_torque
from sbw_eval.errors import ParameterError
from sbw_eval.validation import in_range

if TYPE_CHECKING:
    import torch

MAX_TORQUE_LIMIT_NM = 50.0
"""Largest accepted ``max_torque_nm`` [N·m] (the environments' own limit)."""


@runtime_checkable
class PolicyPredictor(Protocol):
    """Anything with Stable-Baselines3's ``predict`` (a model or a policy)."""

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> tuple[Any, Any]:
        """Action (and recurrent state) for an observation."""


def _max_torque(value: float) -> float:
    """Validated torque of action +1 [N·m], in (0, 50]."""
    return in_range("max_torque_nm", value, 0.0, MAX_TORQUE_LIMIT_NM, low_open=True)


def _observation(obs: Any) -> np.ndarray:
    """The observation as a float32 vector of shape ``(N_OBS,)``; raises otherwise."""
    try:
        arr = np.asarray(obs, dtype=np.float32)
    except (TypeError, ValueError):
        raise ParameterError("obs", f"must be a float array of shape ({N_OBS},)") from None
    if arr.shape != (N_OBS,):
        raise ParameterError("obs", f"must have shape ({N_OBS},), got {arr.shape}")
    return arr


class CallableDriver:
    """A driver from any callable ``obs -> normalised action``.

    Parameters
    ----------
    policy
        Maps the float32 observation vector (shape ``(11,)``) to the
        normalised action in [-1, 1] (a scalar or shape ``(1,)``).
    max_torque_nm
        Torque of action +1 [N·m], 0 … 50; must match the environment the
        policy was trained on.
    """

    def __init__(self, policy: Callable[[np.ndarray], Any], max_torque_nm: float = 8.0) -> None:
        if not callable(policy):
            raise ParameterError("policy", f"must be callable, got {type(policy).__name__}")
        self.policy = policy
        self.max_torque_nm = _max_torque(max_torque_nm)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (a stateless policy has nothing to clear)."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque of the policy's action [N·m]."""
        return action_to_torque(self.policy(_observation(obs)), self.max_torque_nm)


class Sb3Driver:
    """A driver from a Stable-Baselines3 model (or anything with its ``predict``).

    Parameters
    ----------
    model
        Trained model; ``model.predict(obs, deterministic=...)`` returns
        ``(action, state)`` with the normalised action of shape ``(1,)``.
        If it has ``observation_space`` / ``action_space``, their shapes must
        be ``(11,)`` and ``(1,)``.
    max_torque_nm
        Torque of action +1 [N·m], 0 … 50; must match the environment the
        model was trained on.
    deterministic
        Use the mean action (``True``) or sample from the policy.  When
        sampling, ``reset(seed)`` seeds torch's global generator.
    normaliser
        The VecNormalize observation transform the model was trained with
        (:class:`drivers.bundle.ObsNormaliser`), or ``None``.
    """

    policy_record: dict[str, Any] | None = None

    def __init__(
        self,
        model: PolicyPredictor,
        max_torque_nm: float = 8.0,
        deterministic: bool = True,
        normaliser: ObsNormaliser | None = None,
    ) -> None:
        if not callable(getattr(model, "predict", None)):
            raise ParameterError(
                "model", f"must have a predict(obs, deterministic=...) method, got {model!r}"
            )
        for field, expected in (("observation_space", (N_OBS,)), ("action_space", (1,))):
            space = getattr(model, field, None)
            shape = getattr(space, "shape", None)
            if shape is not None and tuple(shape) != expected:
                raise ParameterError(
                    f"model.{field}", f"must have shape {expected}, got {tuple(shape)}"
                )
        self.model = model
        self.max_torque_nm = _max_torque(max_torque_nm)
        self.deterministic = bool(deterministic)
        self.normaliser = normaliser

    @classmethod
    def load(
        cls, path: str | Path, max_torque_nm: float = 8.0, deterministic: bool = True
    ) -> Sb3Driver:
        """A driver from a policy bundle of a Stable-Baselines3 algorithm, with its statistics.

        Parameters
        ----------
        path
            A bundle folder (:func:`drivers.bundle.load_policy`); SB3's own
            pickled files are refused, naming ``sbw-eval bundle import``.
        max_torque_nm
            Torque of action +1 [N·m].
        deterministic
            Must be ``True``: a bundle holds the deterministic policy.

        Raises
        ------
        ParameterError
            If the path does not exist, is not a bundle or holds pickled
            objects (fields ``path``, ``policy``; the message names the path),
            or the model's observation does not match (field ``observation``).
        ConfigFileError
            A bundle file with bad content.
        """
        loaded = load_policy(path, deterministic=deterministic)
        if loaded.algorithm not in SB3_ALGORITHMS:
            raise ParameterError(
                "path",
                f"{loaded.source!r} holds a {loaded.algorithm} policy, not a Stable-Baselines3 "
                "model: load it with make_driver('policy:PATH')",
            )
        driver = cls(
            loaded.model, max_torque_nm=max_torque_nm, deterministic=deterministic,
            normaliser=loaded.normaliser,
        )  # fmt: skip
        driver.policy_record = loaded.record()
        return driver

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; when sampling, seed torch's global generator."""
        if seed is not None and not self.deterministic:
            import torch

            torch.manual_seed(seed)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque of the model's action [N·m]."""
        x = _observation(obs)
        if self.normaliser is not None:
            x = self.normaliser(x)
        action, _ = self.model.predict(x, deterministic=self.deterministic)
        return action_to_torque(action, self.max_torque_nm)


class TorchDriver:
    """A driver from a ``torch.nn.Module`` (a policy network).

    Parameters
    ----------
    module
        Maps a ``(1, 11)`` float32 tensor (the observation) to a ``(1, 1)``
        tensor (the normalised action).  It is put in eval mode and run under
        ``torch.no_grad()``, on the device of its first parameter.
    max_torque_nm
        Torque of action +1 [N·m], 0 … 50.
    """

    def __init__(self, module: torch.nn.Module, max_torque_nm: float = 8.0) -> None:
        import torch

        if not isinstance(module, torch.nn.Module):
            raise ParameterError(
                "module", f"must be a torch.nn.Module, got {type(module).__name__}"
            )
        self.module = module.eval()
        self.max_torque_nm = _max_torque(max_torque_nm)
        first = next(module.parameters(), None)
        self.device = first.device if first is not None else torch.device("cpu")

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (puts the module back in eval mode)."""
        self.module.eval()

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque of the module's action [N·m]."""
        import torch

        x = torch.from_numpy(_observation(obs)).reshape(1, N_OBS).to(self.device)
        with torch.no_grad():
            y = self.module(x)
        if not isinstance(y, torch.Tensor):
            raise ParameterError("action", f"module must return a tensor, got {type(y).__name__}")
        if tuple(y.shape) != (1, 1):
            raise ParameterError(
                "action", f"module output must have shape (1, 1), got {tuple(y.shape)}"
            )
        return action_to_torque(y.detach().cpu().double().numpy().reshape(1), self.max_torque_nm)


class PolicyDriver:
    """A driver from a policy read from disk (a bundle, or trusted TorchScript).

    Parameters
    ----------
    loaded
        What :func:`drivers.bundle.load_policy` (or ``load_torch_policy``)
        returned.
    max_torque_nm
        Torque of action +1 [N·m]; default the policy's own (from its card,
        8 N·m otherwise).

    Attributes
    ----------
    policy_record
        What the run record states about the policy (source, algorithm,
        normalisation, notes such as a missing normalisation).
    """

    def __init__(self, loaded: LoadedPolicy, max_torque_nm: float | None = None) -> None:
        if not isinstance(loaded, LoadedPolicy):
            raise ParameterError(
                "loaded", f"must be a drivers.bundle.LoadedPolicy, got {type(loaded).__name__}"
            )
        self.loaded = loaded
        self.max_torque_nm = _max_torque(
            loaded.max_torque_nm if max_torque_nm is None else max_torque_nm
        )
        self.policy_record: dict[str, Any] = loaded.record()

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (the policies are deterministic and stateless)."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> float:
        """Hand-wheel torque of the policy's action [N·m]."""
        return action_to_torque(self.loaded.predict(_observation(obs)), self.max_torque_nm)
