"""Observation layout and action scaling shared by the environments and the drivers.

Every environment of this package returns the same ``float32`` vector; the
drivers read it by these indices.  All values are SI.

| index | name | unit | bounds |
|---|---|---|---|
| 0 | hand-wheel angle | rad | ±3π |
| 1 | hand-wheel rate | rad/s | ±100 |
| 2 | speed | m/s | 0 … 70 |
| 3 | yaw rate | rad/s | ±5 |
| 4 | lateral offset from the lane centre (left +) | m | ±20 |
| 5 | heading error to the lane direction (left +) | rad | ±π |
| 6 | path curvature at the vehicle (left +) | 1/m | ±0.5 |
| 7 | path curvature 1 s ahead | 1/m | ±0.5 |
| 8 | path curvature 2 s ahead | 1/m | ±0.5 |
| 9 | last hand-wheel motor torque | N·m | ±50 |
| 10 | lateral acceleration | m/s² | ±30 |
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from sbw_eval.errors import ParameterError

(OBS_ANGLE, OBS_RATE, OBS_SPEED, OBS_YAW_RATE, OBS_OFFSET, OBS_HEADING, OBS_CURV_0,
 OBS_CURV_1, OBS_CURV_2, OBS_MOTOR_TORQUE, OBS_LAT_ACC) = range(11)  # fmt: skip
N_OBS = 11
OBS_NAMES = (
    "angle_rad", "rate_rad_s", "speed_mps", "yaw_rate_rad_s", "lateral_offset_m",
    "heading_error_rad", "curvature_1pm", "curvature_1s_1pm", "curvature_2s_1pm",
    "motor_torque_nm", "lateral_acc_mps2",
)  # fmt: skip
OBS_HIGH = np.array(
    [3 * np.pi, 100.0, 70.0, 5.0, 20.0, np.pi, 0.5, 0.5, 0.5, 50.0, 30.0], dtype=np.float32
)
OBS_LOW = -OBS_HIGH
OBS_LOW[OBS_SPEED] = 0.0


def observation_space() -> spaces.Box:
    """The observation Box of every environment (see the module table)."""
    return spaces.Box(low=OBS_LOW.copy(), high=OBS_HIGH.copy(), dtype=np.float32)


def clip_observation(values: np.ndarray) -> np.ndarray:
    """Clip to the documented bounds and cast to ``float32``."""
    return np.clip(values, OBS_LOW, OBS_HIGH).astype(np.float32)


def action_to_torque(action: Any, max_torque_nm: float) -> float:
    """Hand-wheel torque [N·m] of a normalised policy action.

    Parameters
    ----------
    action
        Normalised action, a scalar or an array of shape ``(1,)``; values
        outside [-1, 1] are clipped.
    max_torque_nm
        Torque of action +1 [N·m].

    Returns
    -------
    float
        ``clip(action, -1, 1) · max_torque_nm`` [N·m].

    Raises
    ------
    ParameterError
        If the action is not a real number (booleans, complex numbers and
        text are refused), not of shape ``()`` or ``(1,)``, or not finite
        (field ``action``).
    """
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        fast = float(action[0])  # the policies' own case, checked without conversions
        if math.isfinite(fast):
            return min(max(fast, -1.0), 1.0) * max_torque_nm
    if isinstance(action, bool | np.bool_):
        raise ParameterError("action", f"must be a real number, not a boolean, got {action!r}")
    raw = np.asarray(action)
    if raw.dtype.kind not in "iuf":  # booleans, complex numbers, text and objects are not torques
        raise ParameterError(
            "action",
            f"must be a real number or a float array of shape (1,), got dtype {raw.dtype} "
            f"({action!r})",
        )
    arr = raw.astype(np.float64)
    if arr.shape not in ((), (1,)):
        raise ParameterError("action", f"must be a scalar or have shape (1,), got {arr.shape}")
    value = float(arr.reshape(-1)[0])
    if not np.isfinite(value):
        raise ParameterError("action", f"must be finite, got {value}")
    return float(np.clip(value, -1.0, 1.0)) * max_torque_nm
