"""Rotational position accommodation about the contact point (thesis 4.3, 5.3.2; appendix ``ROTATE_MODE``).

The tool turns about a unit axis u in the XY plane of the motion frame M — M is the tool frame S translated to
the identified contact point, so the wrench the session passes in has its torques about the contact point —
by a nominal increment ΔR per tick, slowed by the torque along u:

    δT = (t − t_init) · u,      K = ΔR / T_thr,      dr = (ΔR + K·δT) · u,      dp = 0.

Sign convention, as in translational accommodation: the surface resists the rotation, so its torque on the tool
about the contact point points along −u; δT < 0 slows the rotation, to zero at δT = −T_thr (the thesis prints
``− K·δT``; its appendix code writes ``rx += (rot_drive + tdiff*gain)*rotx``, the form used here).

Per-axis stop (thesis 4.3, 5.3.2): u_x is set to 0 once |t_x − t_x,init| ≥ T_thr, u_y once
|t_y − t_y,init| ≥ T_thr, each on its own, before δT and dr are computed in that tick; δT then uses the
zeroed u, so the remaining axis carries on alone at ΔR·|u_y|. An axis whose u component is 0 from the start
counts as stopped. The motion ends with ``Finished("level")`` when no axis is left.

Added stop (appendix): |δT| ≥ T_thr also stops every axis still moving. The printed per-axis rule alone is
inconsistent with the speed law for an oblique u: a surface tilted about u itself gives a torque −τ·u, whose
components reach only T_thr·|u_x| and T_thr·|u_y| when the speed has already fallen to zero at δT = −T_thr,
so neither per-axis threshold is ever met and the tool would stall until its budget ran out. The appendix
stops on ``FABS(tdiff) < ROT_THRESHOLD`` with tdiff the torque along u — exactly this condition. With one axis
already stopped, |δT| ≥ T_thr implies the per-axis test for the other, so the two rules agree.

``stall_fraction`` (default 0) also stops when δT ≤ −(1 − stall_fraction)·T_thr; see
`ftgrasp.control.translational` (an ideal contact is approached geometrically and never quite reaches the
threshold).

``Finished("max angle")`` ends the motion at the first tick on which the angle turned |r| ≥ max_angle (it
may overshoot by less than one step, ≤ 2ΔR).

`RotationalAccommodation.about_contact` builds the motion for a contact point c = (x, y, ·) in S as the
appendix does: u = (−y, x, 0)/√(x² + y²) = ẑ × ĉ and ``frame`` = translation to c. Why this sign: the session
applies T_S = T_S0 · M · Δ(0, r) · M⁻¹, so a tool point q moves by r × (q − c) to first order. The far side of
the plate (q − c = −s·ĉ, s > 0) moves by θ·(ẑ × ĉ) × (−s ĉ) = +θ·s·ẑ for r = θ·u, θ > 0: along +Z of the tool,
toward the object — the plate pivots on the contact point and its far side comes down onto the surface. Once
it is down, pressing further pushes the tool along −Z at the far side, a torque (−s ĉ) × (−F ẑ) = −s·F·u about
the contact point: δT < 0, as the law expects.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick
from ftgrasp.control.translational import _fraction, _positive, unit_vector

if TYPE_CHECKING:
    from ftgrasp.profile import LevelSettings

__all__ = ["RotationalAccommodation"]

_PLANAR_TOL = 1e-12


class RotationalAccommodation(Motion):
    """Rotate about ``axis`` u (XY plane of M, normalised) at ``increment`` ΔR (rad per tick) until the torque
    about each active axis reaches ``torque_threshold`` T_thr (N·m), or ``max_angle`` (rad) is turned."""

    name = "level"

    def __init__(self, axis: ArrayLike, increment: float, torque_threshold: float, max_angle: float,
                 max_ticks: int, frame: Array | None = None, *, stall_fraction: float = 0.0) -> None:
        super().__init__(max_ticks, frame)
        raw = np.asarray(axis, dtype=np.float64).reshape(-1)
        u = unit_vector(raw, "axis")
        if abs(float(u[2])) > _PLANAR_TOL:
            raise ValueError(f"axis must lie in the XY plane of the motion frame (z = 0), got {raw.tolist()}")
        u[2] = 0.0
        self.axis = u
        self.increment = _positive(increment, "increment")
        self.torque_threshold = _positive(torque_threshold, "torque_threshold")
        self.max_angle = _positive(max_angle, "max_angle")
        self.stall_fraction = _fraction(stall_fraction, "stall_fraction")
        self.gain = self.increment / self.torque_threshold    # K
        self._slow_limit = -(1.0 - self.stall_fraction) * self.torque_threshold
        self._t_init = (0.0, 0.0, 0.0)
        self._started = False
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)
        self._reset()

    def _reset(self) -> None:
        self.ux, self.uy = float(self.axis[0]), float(self.axis[1])
        #: tick at which each axis stopped (0 for an axis that was never active), None while it still moves
        self.stopped: dict[str, int | None] = {"x": None if self.ux != 0.0 else 0,
                                               "y": None if self.uy != 0.0 else 0}
        self.delta_torque = 0.0

    @classmethod
    def about_contact(cls, point: ArrayLike, increment: float, torque_threshold: float, max_angle: float,
                      max_ticks: int, *, stall_fraction: float = 0.0) -> RotationalAccommodation:
        """Level about the contact ``point`` (m, in S): u = ẑ × ĉ (appendix rotx = −y/ρ, roty = x/ρ) and
        ``frame`` = translation to the point. ValueError when the point is on the Z axis (no unique axis)."""
        c = np.asarray(point, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"point must be 3 finite numbers, got {c.tolist()}")
        x, y = float(c[0]), float(c[1])
        rho = math.hypot(x, y)
        if rho == 0.0:
            raise ValueError("the contact point is on the tool's Z axis: no rotation axis can be chosen")
        frame = np.eye(4)
        frame[:3, 3] = c
        return cls((-y / rho, x / rho, 0.0), increment, torque_threshold, max_angle, max_ticks, frame,
                   stall_fraction=stall_fraction)

    @classmethod
    def from_settings(cls, settings: LevelSettings, period: float, *, axis: ArrayLike | None = None,
                      point: ArrayLike | None = None, frame: Array | None = None,
                      stall_fraction: float = 0.0) -> RotationalAccommodation:
        """From the profile's ``motions.level``: ΔR = angular_speed × period. Give either the contact ``point``
        (see `about_contact`) or an ``axis`` (with an optional ``frame``)."""
        if (axis is None) == (point is None):
            raise ValueError("give exactly one of axis or point")
        inc = settings.angular_speed * _positive(period, "period")
        if point is not None:
            if frame is not None:
                raise ValueError("frame is implied by point; do not give both")
            return cls.about_contact(point, inc, settings.torque_threshold, settings.max_angle,
                                     settings.max_ticks, stall_fraction=stall_fraction)
        assert axis is not None
        return cls(axis, inc, settings.torque_threshold, settings.max_angle, settings.max_ticks, frame,
                   stall_fraction=stall_fraction)

    def _finished_level(self, tick: Tick, w: list[float], angle: float, by: str) -> Finished:
        return Finished("level", True, {"stopped": dict(self.stopped), "by": by, "wrench": w,
                                        "torque": w[3:6], "delta_torque": self.delta_torque,
                                        "angle": angle, "r": tick.r.tolist(), "ticks": tick.index})

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        if tick.index == 0 or not self._started:
            self._t_init = (w[3], w[4], w[5])
            self._started = True
            self._reset()
        t0 = self._t_init
        dtx, dty = w[3] - t0[0], w[4] - t0[1]
        thr = self.torque_threshold
        stopped = self.stopped
        if self.ux != 0.0 and abs(dtx) >= thr:
            self.ux = 0.0
            stopped["x"] = tick.index
        if self.uy != 0.0 and abs(dty) >= thr:
            self.uy = 0.0
            stopped["y"] = tick.index
        rx, ry, rz = tick.r.tolist()
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        ux, uy = self.ux, self.uy
        if ux == 0.0 and uy == 0.0:
            return self._finished_level(tick, w, angle, "axes")
        dT = dtx * ux + dty * uy            # u_z = 0
        self.delta_torque = dT
        if abs(dT) >= thr or dT <= self._slow_limit:
            for k, c in (("x", ux), ("y", uy)):
                if c != 0.0:
                    stopped[k] = tick.index
            self.ux = self.uy = 0.0
            return self._finished_level(tick, w, angle, "along axis")
        if angle >= self.max_angle:
            return Finished("max angle", False, {"angle": angle, "r": [rx, ry, rz], "wrench": w,
                                                 "delta_torque": dT, "stopped": dict(stopped),
                                                 "ticks": tick.index})
        s = self.increment + self.gain * dT
        self._dr[:] = (s * ux, s * uy, 0.0)
        self._dp[:] = (0.0, 0.0, 0.0)
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "delta_torque": self.delta_torque, "stopped": dict(self.stopped),
                "angle": float(np.linalg.norm(tick.r))}
