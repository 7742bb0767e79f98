"""The template ``step()`` of the three environments, around one run of the kernel.

Every env of this package takes a driver decision the same way:

1. the action becomes the driver torque (:meth:`envs.ego.SbwEgo.torque_from_action`);
2. :meth:`SbwEnvBase._kernel_inputs` (the env's hook): the cruise control's
   speed per sample and the friction under the front axle per sample (the
   road's :meth:`envs.road.RoadPath.mu_at` along the axle's path), with the
   rack disturbance of the surface;
3. the kernel runs the decision (:meth:`envs.ego.SbwEgo.advance`);
4. :meth:`SbwEnvBase._after_decision` (the env's hook): the car placed on
   its road (:meth:`envs.road.RoadPath.project`), traffic advanced, and what
   may end the episode, as a :class:`StepEnd`;
5. the end (:func:`envs.ego.end_reason`), the reward, ``info`` and the
   observation (hooks :meth:`~SbwEnvBase._reward`, :meth:`~SbwEnvBase._step_info`,
   :meth:`~SbwEnvBase._step_observation`).

A failure (``diverged``, ``collided``, ``left_road``) or a scenario's own end
(:attr:`StepEnd.scenario_done`) terminates; a limit (``route_end``,
``duration``) truncates.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from envs.ego import EgoEnvMixin, end_reason
from envs.observation import observation_space
from sbw_eval.errors import ParameterError

FAILURES = ("diverged", "collided", "left_road")
"""End reasons that terminate an episode (the others truncate it)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class StepEnd:
    """What may end the episode after a decision (:func:`envs.ego.end_reason`'s flags)."""

    diverged: bool
    collided: bool = False
    left_road: bool = False
    route_end: bool = False
    time_up: bool = False
    scenario_done: bool = False
    """The scenario ended itself (a wrapped highway-env env's own end): terminated."""


class SbwEnvBase(EgoEnvMixin, ABC):
    """The template ``step()`` (module docstring); an env supplies the hooks.

    Mixed in before ``gymnasium.Env`` (or ``gymnasium.Wrapper``), whose
    ``step`` it replaces.  The env sets ``_needs_reset`` (``True`` until
    ``reset``).
    """

    _needs_reset: bool
    render_mode: str | None
    action_space: Any  # gymnasium's Env (an attribute) or Wrapper (a property) declares it
    observation_space: Any
    _info: Callable[..., dict[str, Any]]
    """The ``info`` of the env now (also after ``reset``)."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one driver decision (``samples_per_step`` samples at 1 kHz)."""
        if self._needs_reset:
            raise ParameterError("reset", "call reset() before step() (and after an episode ended)")
        torque = self.ego.torque_from_action(action)
        speed, mu, disturbance = self._kernel_inputs()
        diverged = self.ego.advance(torque, speed, mu, disturbance)
        end = self._after_decision(diverged)
        reason = end_reason(
            diverged=end.diverged, collided=end.collided, left_road=end.left_road,
            route_end=end.route_end, time_up=end.time_up,
        )  # fmt: skip
        terminated = reason in FAILURES or end.scenario_done
        truncated = reason is not None and not terminated
        if terminated or truncated:
            self._needs_reset = True
        reward = self._reward(end)
        info = self._step_info(end)
        info["end_reason"] = reason
        return self._step_observation(), reward, terminated, truncated, info

    def _init_api(self, render_mode: str | None) -> None:
        """The Gymnasium side of an env: ``render_mode``, the spaces, no episode yet.

        Raises
        ------
        ParameterError
            A ``render_mode`` other than ``None`` or ``"rgb_array"``.
        """
        if render_mode not in (None, "rgb_array"):
            raise ParameterError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space()
        self._needs_reset = True

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _kernel_inputs(
        self,
    ) -> tuple[np.ndarray | float | None, np.ndarray | float | None, np.ndarray | float]:
        """``(speed, μ, rack disturbance)`` of the decision for :meth:`SbwEgo.advance`.

        Speed and μ per sample (or one value), or ``None`` where the hook
        wrote them into the ego's input columns.
        """

    @abstractmethod
    def _after_decision(self, diverged: bool) -> StepEnd:
        """Place the car on its road after the kernel ran; what may end the episode."""

    @abstractmethod
    def _reward(self, end: StepEnd) -> float:
        """The step's reward."""

    def _step_info(self, end: StepEnd) -> dict[str, Any]:
        """The step's ``info`` (``end_reason`` is added): :meth:`_info` and ``off_road``."""
        info: dict[str, Any] = self._info()
        info["off_road"] = end.left_road
        return info

    @abstractmethod
    def _observation(self) -> np.ndarray:
        """The observation now (also after ``reset``)."""

    def _step_observation(self) -> np.ndarray:
        """The observation after the step: :meth:`_observation`, unless the env has it already."""
        return self._observation()
