"""Rack disturbances of the surfaces (gravel, curb strikes) for the environments.

:data:`sbw_eval.surfaces.SURFACES` gives gravel a band-limited random rack
torque and a curb a half-sine strike when the front axle enters it.  The
environments know the surface under the front axle per 1 ms sample;
:class:`RackDisturbance` turns that into the kernel's ``rack_disturbance_nm``
input.  The gravel sequence of an episode is generated once at ``reset`` from
the episode's seed (same seed, same road noise).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sbw_eval.stack.vehicle import curb_strike_torque, gravel_torque_sequence
from sbw_eval.surfaces import SURFACES, surface


class RackDisturbance:
    """Per-sample rack disturbance of an episode.

    Parameters
    ----------
    sample_time_s
        Sample time [s].
    duration_s
        Longest episode [s] (the gravel sequence is generated for it).
    seed
        Seed of the gravel sequence.
    """

    def __init__(self, sample_time_s: float, duration_s: float, seed: int) -> None:
        self.sample_time_s = sample_time_s
        self.n = int(np.ceil(duration_s / sample_time_s)) + 1
        self.seed = seed
        self._gravel: np.ndarray | None = None
        self._strike_start_s: float | None = None
        self._strike: tuple[float, float] = (0.0, 0.0)
        self._last_surface: str | None = None

    def _gravel_at(self, k: np.ndarray) -> np.ndarray:
        if self._gravel is None:
            rms = SURFACES["gravel"].disturbance_nm
            self._gravel = gravel_torque_sequence(
                self.n, rms_nm=rms, rng=np.random.default_rng(self.seed),
                sample_time_s=self.sample_time_s,
            )  # fmt: skip
        return self._gravel[np.minimum(k, self.n - 1)]

    @property
    def striking(self) -> bool:
        """Whether a curb strike is under way (it goes on over any surface)."""
        return self._strike_start_s is not None

    def quiet(self, last_surface: str) -> float:
        """:meth:`torque_nm` of a decision known to be undisturbed: 0.0.

        For a caller that knows that no sample of the decision is on a
        disturbing surface and no strike is under way (:attr:`striking`);
        only the surface of the last sample is needed (a curb strikes when
        the front axle enters it from another surface).
        """
        self._last_surface = last_surface
        return 0.0

    def torque_nm(self, first_sample: int, surfaces: Sequence[str]) -> float | np.ndarray:
        """Disturbance for samples ``first_sample …`` given the surface of each [N·m].

        Parameters
        ----------
        first_sample
            Index of the first sample since ``reset``.
        surfaces
            Surface under the front axle per sample.

        Returns
        -------
        float or numpy.ndarray
            0.0 when no sample is disturbed, else one value per sample.
        """
        if self._strike_start_s is None and all(
            surface(s).disturbance is None for s in set(surfaces)
        ):
            self._last_surface = surfaces[-1]
            return 0.0
        out = np.zeros(len(surfaces))
        t0 = first_sample * self.sample_time_s
        for j, name in enumerate(surfaces):
            spec = surface(name)
            t = t0 + j * self.sample_time_s
            if spec.disturbance == "curb" and self._last_surface != name:
                self._strike_start_s = t
                self._strike = (spec.disturbance_nm, spec.duration_s)
            self._last_surface = name
            if spec.disturbance == "gravel":
                out[j] += float(self._gravel_at(np.array([first_sample + j]))[0])
            if self._strike_start_s is not None:
                amp, dur = self._strike
                out[j] += curb_strike_torque(t, self._strike_start_s, amp, dur)
                if t > self._strike_start_s + dur:
                    self._strike_start_s = None
        return out
