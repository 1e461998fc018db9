"""The compute step's wrench processing, in the order the design fixes (docs/design.md):

    raw (sensor frame) → − bias → filter → − gravity wrench of the payload → tool frame S → motion frame M

Every stage works in preallocated arrays; the frame changes are precomputed 6×6 matrices (the adjoint
transpose, thesis eq. 6.2/6.3), so one tick costs a few small matrix products and no allocation.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ftgrasp import spatial

Array = NDArray[np.float64]


class WrenchFilter(Protocol):
    """A filter stage: writes the filtered value of ``x`` into ``out`` (both shape (6,))."""

    def update(self, x: Array, out: Array) -> None: ...

    def reset(self, x: Array) -> None: ...


class GravityModel(Protocol):
    """A gravity stage: subtracts, in place, the payload's weight for sensor orientation ``R_sensor`` (base)."""

    def compensate(self, w: Array, R_sensor: Array) -> None: ...


def wrench_matrix(T_ab: Array) -> Array:
    """The 6×6 matrix X with w_a = X · w_b for a wrench in frame b (T_ab: pose of b in a)."""
    X: Array = spatial.adjoint(spatial.inverse(T_ab)).T
    return X


class WrenchPipeline:
    """Bias, filter, gravity and frame changes for one session.

    ``tool_to_sensor``: the sensor frame's pose in the tool frame S (4×4).
    """

    def __init__(self, tool_to_sensor: Array, filt: WrenchFilter | None = None,
                 gravity: GravityModel | None = None) -> None:
        self.X_tool = wrench_matrix(np.asarray(tool_to_sensor, dtype=float))
        self.X_motion = np.eye(6)
        self.filter = filt
        self.gravity = gravity
        self.bias = np.zeros(6)
        self._a = np.zeros(6)
        self._b = np.zeros(6)
        self.tool = np.zeros(6)
        self.motion = np.zeros(6)

    def set_bias(self, bias: Array) -> None:
        self.bias[:] = bias
        if self.filter is not None:
            self.filter.reset(np.zeros(6))

    def set_motion_frame(self, frame: Array) -> None:
        """Torques about, and components along, the motion frame M (pose of M in the tool frame S)."""
        self.X_motion = wrench_matrix(spatial.inverse(np.asarray(frame, dtype=float)))

    def process(self, raw: Array, R_sensor: Array) -> Array:
        """Process one raw sample; returns the wrench in the motion frame (also kept in ``self.tool``)."""
        np.subtract(raw, self.bias, out=self._a)
        if self.filter is not None:
            self.filter.update(self._a, self._b)
            self._a[:] = self._b
        if self.gravity is not None:
            self.gravity.compensate(self._a, R_sensor)
        np.matmul(self.X_tool, self._a, out=self.tool)
        np.matmul(self.X_motion, self.tool, out=self.motion)
        return self.motion
