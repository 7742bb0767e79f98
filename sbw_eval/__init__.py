"""sbw-eval: the steer-by-wire (SBW) haptic stack and its evaluation harness.

The package holds the physics and the controller of the dissertation
"Artificial Steering Model based Haptic Control of Steer by Wire System with
Tire-Road Condition Parameter Update" (SNU, 2021): the hand-wheel plant,
the sensor chain, the artificial steering model, the passivity analysis and
the feedforward impedance control, plus the studies and the command line
that run them.  Equation numbers ``(x.y)`` in comments refer to that text.
"""

from sbw_eval.errors import ConfigFileError, ParameterError, SbwError, SimulationError

__all__ = ["ConfigFileError", "ParameterError", "SbwError", "SimulationError"]
__version__ = "0.1.0"
