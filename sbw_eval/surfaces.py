"""Road surfaces and their friction coefficients (peak μ of a passenger-car tyre).

Values are typical mid-range figures of the road-friction literature (e.g.
Wong, *Theory of Ground Vehicles*, 4th ed., Table 1.3; Pacejka 2012, ch. 1):
dry asphalt 0.8–0.9 (0.85 is the dissertation's nominal road), wet asphalt
0.5–0.7 (0.5 is the dissertation's wet test road), packed snow 0.2–0.3,
ice 0.05–0.15.
"""

from __future__ import annotations

from sbw_eval.errors import ParameterError

SURFACE_MU: dict[str, float] = {"dry": 0.85, "wet": 0.5, "snow": 0.3, "ice": 0.1}
"""Friction coefficient per surface name [-]."""


def surface_mu(name: str) -> float:
    """Friction coefficient of a named surface; unknown names raise naming the choices."""
    try:
        return SURFACE_MU[name]
    except KeyError:
        raise ParameterError(
            "surface", f"must be one of {sorted(SURFACE_MU)}, got {name!r}"
        ) from None
