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

``stall_fraction`` (default 0) also stops every axis still moving once they turn at most stall_fraction·ΔR,
(ΔR + K·δT)·|u| ≤ stall_fraction·ΔR with |u| the length of what is left of u: while both axes move that is
δT ≤ −(1 − stall_fraction)·T_thr, as in `ftgrasp.control.translational` (an ideal contact is approached
geometrically and never quite reaches the threshold); once one has stopped it also ends a remaining axis with a
tiny component of u — a contact point almost on the other axis — which would otherwise crawl at ΔR·|u_x| until
the tick budget, never able to build its threshold. ``by`` is "stall" when only that ended the motion.

``Finished("max angle")`` ends the motion at the first tick on which the angle turned |r| ≥ max_angle (it
may overshoot by less than one step, ≤ 2ΔR).

`RotationalAccommodation.about_contact` builds the motion for a contact point c = (x, y, ·) in S as the
appendix does: u = (−y, x, 0)/√(x² + y²) = ẑ × ĉ and ``frame`` = translation to c. Why this sign: the session
applies T_S = T_S0 · M · Δ(0, r) · M⁻¹, so a tool point q moves by r × (q − c) to first order. The far side of
the plate (q − c = −s·ĉ, s > 0) moves by θ·(ẑ × ĉ) × (−s ĉ) = +θ·s·ẑ for r = θ·u, θ > 0: along +Z of the tool,
toward the object — the plate pivots on the contact point and its far side comes down onto the surface. Once
it is down, pressing further pushes the tool along −Z at the far side, a torque (−s ĉ) × (−F ẑ) = −s·F·u about
the contact point: δT < 0, as the law expects.

Settling flush (`FlushAccommodation`, the second stage of `ftgrasp.strategy.level`). The per-axis stops are
stops on torque, and the torque comes from pressing the far side into the surface: each axis stops only once it
has turned past flush by about T_thr / K_c, K_c the rotational stiffness of contact and arm about the pivot
(0.3-0.6° on the twin about the plate's short X lever). What a flush face tells instead: loaded evenly on a
surface under the whole face, its centre of pressure lies at the face centre, so the contact's torque about
the centre is zero; a tilt left shows as a torque about the centre toward the side that presses harder.
`FlushAccommodation` turns about the face centre (M = S translated to the face centre; the face is M's z = 0
plane, its tilt axes M's X and Y) by the same accommodation gain K = ΔR / T_thr on that torque, and keeps the
contact along the pressing direction u:

    e = (t_x, t_y) − t_flush,     dr = (clip(K·e_x, ±ΔR), clip(K·e_y, ±ΔR), 0),
    F_n = −f · u,                 dp = min(K_f·(F_hold − F_n), ΔP) · u      while F_n < F_hold,
                                  dp = max(K_f·(F_max − F_n), −ΔP) · u     while F_n > F_max,  else 0.

Sign: a side at y > 0 pressing harder makes t_x = y·f_z < 0 (f_z < 0, the surface pushes along −Z), and a
rotation θ about X moves that side by θ·y along +Z, into the surface, so θ must be < 0: dr = +K·e. Keeping a
contact force keeps the torque meaningful while the pressing side lifts: a face turned about its centre would
otherwise leave the surface when its centre was above it. The hold is one-sided on purpose (it presses when the
contact is lighter than F_hold and backs off only beyond F_max): it only has to keep the contact, and a
two-sided force loop at the approach's gain rings on a stiff contact (the twin's lug, some 300 N/mm with the
arm, seen two ticks late). The fixed point is e = 0 with F_hold ≤ F_n ≤ F_max, the flush face whatever the
contact stiffness; if the surface is smaller than the face but still under it on both sides of the centre (the
lug's top under the two feet), a flush face's true moment about the centre is F_n times the offset of the
supported area's centroid, which t_flush = 0 takes for tilt: F_n·offset / K_c, thousandths of a degree at the
relieve force on a stiff contact. ``Finished("level")`` once the mean of e over the last ``settle_ticks``
ticks is within ``band`` on both axes with F_n ≥ ``min_force`` throughout (the mean, because the force
readings come in whole counts that make steps of the torque about a point far from the sensor).
``t_flush`` (default 0) is for a surface that does not lie under the whole face. ``Finished("max angle")``
as above, on the angle turned by this stage.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, fraction, positive, unit_vector

if TYPE_CHECKING:
    from ftgrasp.profile import LevelSettings

__all__ = ["FlushAccommodation", "RotationalAccommodation"]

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
        self.increment = positive(increment, "increment")
        self.torque_threshold = positive(torque_threshold, "torque_threshold")
        self.max_angle = positive(max_angle, "max_angle")
        self.stall_fraction = fraction(stall_fraction, "stall_fraction")
        self.gain = self.increment / self.torque_threshold    # K
        self._stall_speed = self.stall_fraction * self.increment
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
        inc = settings.angular_speed * positive(period, "period")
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
        s = self.increment + self.gain * dT
        # stalled: the axes still moving turn at most stall_fraction·ΔR (|u| = 1 while both move)
        reached = abs(dT) >= thr
        if reached or s * math.sqrt(ux * ux + uy * uy) <= self._stall_speed:
            for k, c in (("x", ux), ("y", uy)):
                if c != 0.0:
                    stopped[k] = tick.index
            self.ux = self.uy = 0.0
            return self._finished_level(tick, w, angle, "along axis" if reached or s <= self._stall_speed
                                        else "stall")
        if angle >= self.max_angle:
            return Finished("max angle", False, {"angle": angle, "r": [rx, ry, rz], "wrench": w,
                                                 "delta_torque": dT, "stopped": dict(stopped),
                                                 "ticks": tick.index})
        self._dr[:] = (s * ux, s * uy, 0.0)
        self._dp[:] = (0.0, 0.0, 0.0)
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "delta_torque": self.delta_torque, "stopped": dict(self.stopped),
                "angle": float(np.linalg.norm(tick.r))}


class FlushAccommodation(Motion):
    """Turn about the face centre (``frame``) by K·(t_xy − ``flush_torque``), K = ``increment`` /
    ``torque_threshold`` and at most ``increment`` (rad per tick) per axis, while keeping the force along
    ``direction`` between ``hold_force`` and ``max_force`` (N; no upper bound when None) with gain ``force_gain``
    (m/N per tick, at most ``force_increment`` m per tick), until the mean torque error over ``settle_ticks``
    ticks is within ``band`` (N·m) on X and Y with at least ``min_force`` (N) of contact; or ``max_angle`` (rad)
    is turned. See the module docstring."""

    name = "flush"

    def __init__(self, increment: float, torque_threshold: float, band: float, settle_ticks: int,
                 hold_force: float, force_gain: float, force_increment: float, min_force: float,
                 max_angle: float, max_ticks: int, frame: Array | None = None, *,
                 direction: ArrayLike = (0.0, 0.0, 1.0), flush_torque: ArrayLike = (0.0, 0.0),
                 max_force: float | None = None) -> None:
        super().__init__(max_ticks, frame)
        self.increment = positive(increment, "increment")
        self.torque_threshold = positive(torque_threshold, "torque_threshold")
        self.gain = self.increment / self.torque_threshold
        self.band = positive(band, "band")
        if int(settle_ticks) < 1:
            raise ValueError(f"settle_ticks must be at least 1, got {settle_ticks!r}")
        self.settle_ticks = int(settle_ticks)
        self.hold_force = positive(hold_force, "hold_force")
        self.max_force = math.inf if max_force is None else positive(max_force, "max_force")
        if self.max_force < self.hold_force:
            raise ValueError(f"max_force ({max_force!r} N) must be at least hold_force ({hold_force!r} N)")
        self.force_gain = positive(force_gain, "force_gain")
        self.force_increment = positive(force_increment, "force_increment")
        self.min_force = float(min_force)
        if not (math.isfinite(self.min_force) and self.min_force >= 0.0):
            raise ValueError(f"min_force must be ≥ 0, got {min_force!r}")
        self.max_angle = positive(max_angle, "max_angle")
        self.direction = unit_vector(direction, "direction")
        ref = np.asarray(flush_torque, dtype=np.float64).reshape(-1)
        if ref.shape != (2,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"flush_torque must be 2 finite numbers (tx, ty), got {ref.tolist()}")
        self.flush_torque = (float(ref[0]), float(ref[1]))
        self._window: deque[tuple[float, float, float]] = deque(maxlen=self.settle_ticks)
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)
        self.mean_error = (math.nan, math.nan)

    @classmethod
    def from_settings(cls, settings: LevelSettings, period: float, *, band: float, settle_ticks: int,
                      hold_force: float, force_gain: float, force_increment: float,
                      direction: ArrayLike = (0.0, 0.0, 1.0), frame: Array | None = None,
                      flush_torque: ArrayLike = (0.0, 0.0), max_force: float | None = None) -> FlushAccommodation:
        """From the profile's ``motions.level``: ΔR = angular_speed × period, K = ΔR / torque_threshold, the
        angle and tick budgets and ``min_force``; the rest as given (see the class)."""
        inc = settings.angular_speed * positive(period, "period")
        return cls(inc, settings.torque_threshold, band, settle_ticks, hold_force, force_gain, force_increment,
                   settings.min_force, settings.max_angle, settings.max_ticks, frame, direction=direction,
                   flush_torque=flush_torque, max_force=max_force)

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        if tick.index == 0:
            self._window.clear()
        u = self.direction
        fn = -(w[0] * u[0] + w[1] * u[1] + w[2] * u[2])
        ex, ey = w[3] - self.flush_torque[0], w[4] - self.flush_torque[1]
        self._window.append((ex, ey, fn))
        n = len(self._window)
        mx = sum(e[0] for e in self._window) / n
        my = sum(e[1] for e in self._window) / n
        self.mean_error = (mx, my)
        rx, ry, rz = tick.r.tolist()
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        if (n == self.settle_ticks and abs(mx) <= self.band and abs(my) <= self.band
                and min(e[2] for e in self._window) >= self.min_force):
            return Finished("level", True, {"by": "flush", "mean_torque_error": [mx, my], "wrench": w,
                                            "normal_force": fn, "angle": angle, "r": [rx, ry, rz],
                                            "p": tick.p.tolist(), "ticks": tick.index})
        if angle >= self.max_angle:
            return Finished("max angle", False, {"angle": angle, "r": [rx, ry, rz], "wrench": w,
                                                 "mean_torque_error": [mx, my], "ticks": tick.index})
        lim = self.increment
        k = self.gain
        self._dr[:] = (min(lim, max(-lim, k * ex)), min(lim, max(-lim, k * ey)), 0.0)
        # Keep the contact, do not regulate it: press when lighter than F_hold, back off only beyond F_max. A
        # two-sided force loop at this gain rings on a stiff contact (the lug: ~300 N/mm with the arm, two ticks
        # of sensor lag); one-sided, it stops as soon as the force is back.
        if fn < self.hold_force:
            s = min(self.force_increment, self.force_gain * (self.hold_force - fn))
        elif fn > self.max_force:
            s = max(-self.force_increment, self.force_gain * (self.max_force - fn))
        else:
            s = 0.0
        self._dp[:] = (s * u[0], s * u[1], s * u[2])
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "mean_torque_error": list(self.mean_error),
                "angle": float(np.linalg.norm(tick.r))}
