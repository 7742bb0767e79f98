"""Plug-in controllers for the tests, referred to by import path."""

import numba

from sbw_eval.stack.controllers import FeelController
from sbw_eval.stack.controllers.builtin import POSITION_ERROR, RACK_FORCE, rack_force_step

RACK_FORCE_CLONE = FeelController(
    name="rack-force-clone",
    step=numba.njit(fastmath={"contract"})(rack_force_step.py_func),
    parameters=RACK_FORCE.parameters,
    state_size=RACK_FORCE.state_size,
)
"""The built-in rack-force law compiled as a user's plug-in (its own kernel copy)."""
POSITION_ERROR_PYTHON = FeelController(
    name="position-error-python",
    step=POSITION_ERROR.step.py_func,
    parameters=POSITION_ERROR.parameters,
    adapts_rack_stiffness=False,
)
"""The built-in position-error law in plain Python."""
NOT_A_CONTROLLER = 3.0


def make_clone() -> FeelController:
    """A factory: resolving ``module:make_clone`` calls it."""
    return RACK_FORCE_CLONE
