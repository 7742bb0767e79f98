"""The example spring-damper with a stiffer spring, under the same declared name (for compare)."""

from __future__ import annotations

import dataclasses

from examples.custom_controller.spring_damper import SPRING_DAMPER, SpringDamperParams

STIFF = dataclasses.replace(SPRING_DAMPER, params=SpringDamperParams(stiffness_nm_per_rad=6.0))
"""``spring-damper`` with twice the default spring (3 → 6 N·m/rad)."""
