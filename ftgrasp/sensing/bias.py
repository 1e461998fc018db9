"""Sensor bias: the average of N wrench samples taken at rest (thesis 6.4.3).

Biasing subtracts the reading at rest from every later reading, so the tool's weight in the start orientation
and the sensor's offset vanish. It is only valid at rest and out of contact: a spread larger than the sensor's
noise means the arm was moving or touching something, and the bias is refused with the measured spread.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ftgrasp.errors import SafetyFault

Array = NDArray[np.float64]


class BiasRefused(SafetyFault):
    """The samples taken for the bias were not at rest (their spread exceeds the profile's limits)."""


def compute_bias(samples: Array, max_force_spread: float, max_torque_spread: float) -> Array:
    """The mean of ``samples`` (N×6, N and N·m), or `BiasRefused` when their spread shows motion or contact.

    The spread is the largest per-axis standard deviation of the forces (N) and of the torques (N·m).
    """
    data = np.asarray(samples, dtype=float)
    if data.ndim != 2 or data.shape[1] != 6 or data.shape[0] < 1:
        raise ValueError(f"bias needs an N×6 array of wrenches, got shape {data.shape}")
    if not np.all(np.isfinite(data)):
        raise BiasRefused("bias refused: a sample contains NaN or inf", {"samples": int(data.shape[0])})
    spread = data.std(axis=0) if data.shape[0] > 1 else np.zeros(6)
    f_spread, t_spread = float(spread[:3].max()), float(spread[3:].max())
    failed = []
    if f_spread > max_force_spread:
        failed.append((f"force spread {f_spread:.3g} N over the limit {max_force_spread:.3g} N",
                       "bias.max_force_spread"))
    if t_spread > max_torque_spread:
        failed.append((f"torque spread {t_spread:.3g} N*m over the limit {max_torque_spread:.3g} N*m",
                       "bias.max_torque_spread"))
    if failed:
        raise BiasRefused(
            f"bias refused: the sensor is not at rest ({'; '.join(what for what, _ in failed)}); stop the arm and "
            f"move it out of contact, or raise {' and '.join(key for _, key in failed)}",
            {"force_spread_N": f_spread, "torque_spread_Nm": t_spread, "samples": int(data.shape[0]),
             "failed": [key for _, key in failed]})
    mean: Array = data.mean(axis=0)
    return mean
