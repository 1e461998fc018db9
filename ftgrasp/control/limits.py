"""Hard safety limits, independent of any motion's thresholds.

Checked every tick by the session, whatever motion runs:

- the contact wrench against force and torque ceilings (a threshold may be overshot — the thesis measured
  about 500 % at contact — a ceiling may not);
- each new setpoint against the largest step per tick (speed × period) from the previous one;
- each new setpoint against a workspace box and a tilt cone around the start pose of the tool frame.

A violation raises `SafetyFault` with the measured values as evidence; the session then stops where it is.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ftgrasp import spatial
from ftgrasp.errors import SafetyFault
from ftgrasp.profile import LimitSettings

Array = NDArray[np.float64]

#: Relative slack on the per-tick step, so a step of exactly speed × period is allowed despite rounding.
_STEP_SLACK = 1e-9


class SafetyLimits:
    """The limits of one session: ``settings`` from the profile, ``period`` (s), ``start`` tool pose (4x4)."""

    def __init__(self, settings: LimitSettings, period: float, start: Array) -> None:
        self.settings = settings
        self.max_step = settings.max_speed * period * (1 + _STEP_SLACK)
        self.max_turn = settings.max_angular_speed * period * (1 + _STEP_SLACK)
        self.start = np.asarray(start, dtype=float).copy()
        self.start_inv = spatial.inverse(self.start)
        ws = settings.workspace
        self.lo = np.array([ws.x[0], ws.y[0], ws.z[0]])
        self.hi = np.array([ws.x[1], ws.y[1], ws.z[1]])

    def check_wrench(self, wrench: Array) -> None:
        """Raise `SafetyFault` when the tool-frame wrench (N, N·m) exceeds a ceiling."""
        f = math.sqrt(float(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2))
        t = math.sqrt(float(wrench[3] ** 2 + wrench[4] ** 2 + wrench[5] ** 2))
        if f > self.settings.max_force:
            raise SafetyFault(f"force {f:.1f} N exceeds the ceiling limits.max_force = {self.settings.max_force:.1f} N",
                              {"force_N": f, "limit_N": self.settings.max_force, "wrench": wrench.tolist()})
        if t > self.settings.max_torque:
            raise SafetyFault(
                f"torque {t:.2f} N*m exceeds the ceiling limits.max_torque = {self.settings.max_torque:.2f} N*m",
                {"torque_Nm": t, "limit_Nm": self.settings.max_torque, "wrench": wrench.tolist()})

    def check_setpoint(self, new: Array, previous: Array) -> None:
        """Raise `SafetyFault` when the tool-frame setpoint ``new`` (4x4) steps, leaves the box or tilts too far."""
        dx, dy, dz = new[0, 3] - previous[0, 3], new[1, 3] - previous[1, 3], new[2, 3] - previous[2, 3]
        step = math.sqrt(dx * dx + dy * dy + dz * dz)
        if step > self.max_step:
            raise SafetyFault(
                f"setpoint step {step * 1e3:.3f} mm in one tick exceeds limits.max_speed × period"
                f" = {self.max_step * 1e3:.3f} mm", {"step_m": step, "limit_m": self.max_step})
        turn = spatial.rotation_angle(previous[:3, :3].T @ new[:3, :3])
        if turn > self.max_turn:
            raise SafetyFault(
                f"setpoint rotation {math.degrees(turn):.3f} deg in one tick exceeds limits.max_angular_speed"
                f" × period = {math.degrees(self.max_turn):.3f} deg", {"turn_rad": turn, "limit_rad": self.max_turn})
        local = self.start_inv[:3, :3] @ new[:3, 3] + self.start_inv[:3, 3]
        if not (self.lo[0] <= local[0] <= self.hi[0] and self.lo[1] <= local[1] <= self.hi[1]
                and self.lo[2] <= local[2] <= self.hi[2]):
            axis = "xyz"[int(np.argmax(np.maximum(self.lo - local, local - self.hi)))]
            raise SafetyFault(
                f"setpoint leaves the workspace box along {axis}: tool at ({local[0] * 1e3:.1f}, {local[1] * 1e3:.1f},"
                f" {local[2] * 1e3:.1f}) mm from the start (limits.workspace.{axis})",
                {"position_m": local.tolist(), "lo_m": self.lo.tolist(), "hi_m": self.hi.tolist()})
        tilt = spatial.tilt(self.start[:3, :3], new[:3, :3])
        if tilt > self.settings.tilt_cone:
            raise SafetyFault(
                f"setpoint tilts {math.degrees(tilt):.2f} deg from the start, beyond limits.tilt_cone ="
                f" {math.degrees(self.settings.tilt_cone):.2f} deg",
                {"tilt_rad": tilt, "limit_rad": self.settings.tilt_cone})
