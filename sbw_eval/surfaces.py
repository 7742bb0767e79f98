"""Road surfaces: friction coefficient and rack disturbance, with sources.

Peak μ of a passenger-car tyre, typical mid-range figures of the
road-friction literature (Wong, *Theory of Ground Vehicles*, 4th ed.,
Table 1.3; Pacejka, *Tyre and Vehicle Dynamics*, 3rd ed., ch. 1):

| surface | μ | rack disturbance | source |
|---|---|---|---|
| dry | 0.85 | none | dry asphalt 0.8–0.9; the dissertation's nominal road |
| wet | 0.5 | none | wet asphalt 0.5–0.7; the dissertation's wet test road |
| snow | 0.3 | none | packed snow 0.2–0.3 |
| ice | 0.1 | none | glare ice 0.05–0.15 |
| gravel | 0.6 | 5–50 Hz random, 3 N·m RMS | loose gravel 0.5–0.7 (Wong) |
| curb | 0.85 | half-sine 40 N·m, 30 ms, on entry | dry asphalt with a curb strike |

The gravel disturbance is the one of the feel comparison
(:mod:`sbw_eval.studies.compare_feel`); the curb strike is about five times
the steady rack load of a 0.3 g weave.

Disturbances are rack torques in rack-steer coordinates added to the tyre
load (kernel input ``rack_disturbance_nm``).
"""

from __future__ import annotations

from dataclasses import dataclass

from sbw_eval.errors import ParameterError


@dataclass(frozen=True, kw_only=True)
class Surface:
    """One surface of the table.

    Attributes
    ----------
    mu
        Peak friction coefficient [-].
    disturbance
        ``None``, ``"gravel"`` (random band-limited rack torque) or ``"curb"``
        (a strike when the front axle enters the segment).
    disturbance_nm
        RMS (gravel) or peak (curb) of the disturbance [N·m].
    duration_s
        Length of a curb strike [s].
    source
        Where the figures come from.
    """

    mu: float
    disturbance: str | None = None
    disturbance_nm: float = 0.0
    duration_s: float = 0.0
    source: str = ""


SURFACES: dict[str, Surface] = {
    "dry": Surface(mu=0.85, source="dry asphalt 0.8–0.9 (Wong Table 1.3); dissertation nominal"),
    "wet": Surface(mu=0.5, source="wet asphalt 0.5–0.7 (Wong Table 1.3); dissertation wet road"),
    "snow": Surface(mu=0.3, source="packed snow 0.2–0.3 (Wong Table 1.3)"),
    "ice": Surface(mu=0.1, source="glare ice 0.05–0.15 (Wong Table 1.3)"),
    "gravel": Surface(
        mu=0.6,
        disturbance="gravel",
        disturbance_nm=3.0,
        source="loose gravel 0.5–0.7 (Wong); 5–50 Hz rack torque 3 N·m RMS",
    ),
    "curb": Surface(
        mu=0.85,
        disturbance="curb",
        disturbance_nm=40.0,
        duration_s=0.03,
        source="dry asphalt; 40 N·m, 30 ms half-sine curb strike on entry",
    ),
}
"""The surface table by name."""

SURFACE_MU: dict[str, float] = {name: s.mu for name, s in SURFACES.items()}
"""Friction coefficient per surface name [-]."""

NETWORK_SURFACE = "network"
"""Surface name that keeps a SUMO network's own lane friction (whole route or one edge)."""


def surface(name: str) -> Surface:
    """A surface by name; unknown names raise naming the choices."""
    try:
        return SURFACES[name]
    except KeyError:
        raise ParameterError(
            "surface", f"must be one of {sorted(SURFACES)}, got {name!r}"
        ) from None


def surface_mu(name: str) -> float:
    """Friction coefficient of a named surface; unknown names raise naming the choices."""
    return surface(name).mu
