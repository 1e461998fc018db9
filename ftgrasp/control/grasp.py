"""Inward finger motion (thesis 5.4): the gripper closes while direct force feedback lets the arm follow.

The strategy commands the gripper closed and runs this motion. Each tick, on the selected axes,

    dp = K_f ⊙ (f − f_ref) + dz_follow,      dr = K_t ⊙ (t − t_ref),

clipped to ``max_step`` (m) and ``max_turn`` (rad) per tick, so a hard contact is given way to at the arm's
safe speed instead of faulting on the setpoint limit. As the fingers close, the V-grooves (A) and the
triangular cutouts (B) turn the closing force into forces along Y and Z and torques about the three axes; the
law moves the arm along them, which aligns the fingers with the lug.

Z tracking (5.4: "the amount which we want to move in the Z direction is the same as the amount we moved by
the fingers in the X direction"): while a wedge rides a 45° groove flank — the Z residual beyond
``engage_force`` and at least the lateral (X, Y) residual while the fingers are still closing (faster than
``stopped``) — the setpoint also moves along that force by as much as each finger moved this tick (half the
change of the gripper's opening), so the arm keeps pace with the fingers instead of lagging until the force has
built up. ``follow`` scales it (1 for 45° flanks, 0 off). Wedges riding flanks push along Z, and sideways only
as much; a lug off to one side, one jaw pressed into its groove, pushes mostly sideways while the opening
shrinks by the arm's own travel over to it: following that lifted the far wedge over its groove (the twin
missed lugs 6 and 9 mm off in X).

Ends ``Finished("closed")`` once the fingers have stopped (the opening changed by less than ``stopped`` m per
tick, over the last ``stopped_ticks`` ticks, for ``settle_ticks`` ticks; the strategy makes the span 28 ms at
any period: clamped jaws chatter by about ±5 µm at 125 Hz, which one 2 ms tick would take for motion) and
the residual wrench averaged over those ticks is within ``settle_force`` / ``settle_torque`` on the selected
axes; ``Finished("budget")`` otherwise. The average, not each tick: a jaw pressed by a constant-force cylinder
into a 45° flank is a relay (its force does not shrink with the offset), so a clamped lug chatters by a few
newtons about the seat on top of the sensor's noise, and a tick-by-tick test would never pass.

A gripper without an opening readout (reed switches only): the fingers cannot be followed or seen to stop, so
with ``stall_ticks`` set the law runs without Z tracking (the Z gain alone gives way to the flanks, and the
cylinder slows under that load) and ends ``Finished("stalled")`` once ``stall_ticks`` have passed — the stroke
time: a cylinder that has not reached its closed switch by then stopped on something — and the residual averaged
over the last ``settle_ticks`` ticks is within the tolerances (the arm has given way to the clamp). Whether it
stopped on the lug or closed empty is the closed switch's to say, which the strategy reads next. Without
``stall_ticks`` a missing opening is refused (``Finished("no opening")``).

Sign: the wrench is the one on the tool; a positive gain gives way to it (see `force_feedback`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.backdrive import _wrench6
from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, positive
from ftgrasp.control.force_feedback import _non_negative, _vec3

__all__ = ["FingerClose"]


class FingerClose(Motion):
    """Direct force feedback while the fingers close, until they have stopped on the lug and the wrench settled."""

    name = "inward finger motion"
    goal = "closed"

    def __init__(self, force_gain: ArrayLike, torque_gain: ArrayLike, select: Sequence[bool], *, settle_force: float,
                 settle_torque: float, settle_ticks: int, stopped: float, engage_force: float, follow: float,
                 max_step: float, max_turn: float, max_ticks: int, reference_wrench: ArrayLike | None = None,
                 frame: Array | None = None, stall_ticks: int | None = None, stopped_ticks: int = 1) -> None:
        super().__init__(max_ticks, frame)
        sel = tuple(bool(s) for s in select)
        if len(sel) != 6:
            raise ValueError(f"select must have 6 flags (fx, fy, fz, tx, ty, tz), got {len(sel)}")
        self.select = sel
        gains = (*_vec3(force_gain, "force_gain"), *_vec3(torque_gain, "torque_gain"))
        if any(g < 0 for g in gains):
            raise ValueError(f"gains must be ≥ 0 (a negative gain pushes harder into the contact), got {gains}")
        self._g = tuple(g if s else 0.0 for g, s in zip(gains, sel, strict=True))
        tols = (_non_negative(settle_force, "settle_force"),) * 3 + (_non_negative(settle_torque, "settle_torque"),) * 3
        self._tol = tuple(t if s else math.inf for t, s in zip(tols, sel, strict=True))
        if int(settle_ticks) < 1:
            raise ValueError(f"settle_ticks must be at least 1, got {settle_ticks!r}")
        self.settle_ticks = int(settle_ticks)
        self.stopped = positive(stopped, "stopped")
        self.engage_force = _non_negative(engage_force, "engage_force")
        self.follow = _non_negative(follow, "follow")
        self.max_step = positive(max_step, "max_step")
        self.max_turn = positive(max_turn, "max_turn")
        self._ref = _wrench6(reference_wrench, "reference_wrench")
        if stall_ticks is not None and int(stall_ticks) < 1:
            raise ValueError(f"stall_ticks must be at least 1 (the stroke time in ticks), got {stall_ticks!r}")
        self.stall_ticks = None if stall_ticks is None else int(stall_ticks)
        self._last_opening: float | None = None
        if int(stopped_ticks) < 1:
            raise ValueError(f"stopped_ticks must be at least 1, got {stopped_ticks!r}")
        self.stopped_ticks = int(stopped_ticks)
        self._openings: deque[float] = deque(maxlen=self.stopped_ticks + 1)
        self._window: deque[list[float]] = deque(maxlen=self.settle_ticks)
        self.still = 0
        self.followed = 0.0  # m of Z tracking so far
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)

    def _step(self, tick: Tick) -> Step | Finished:
        opening = tick.gripper_opening
        if opening is None or not math.isfinite(opening):
            if self.stall_ticks is None:
                return Finished("no opening", False, {"note": "the gripper reports no finger opening"})
            return self._step_blind(tick)
        moved = 0.0 if self._last_opening is None else self._last_opening - opening  # + closing
        self._last_opening = opening
        self._openings.append(opening)
        span = len(self._openings) - 1
        moved_span = (self._openings[0] - opening) / span if span else 0.0  # per tick, over stopped_ticks
        w = tick.wrench.tolist()
        e = [a - b for a, b in zip(w, self._ref, strict=True)]
        window = self._window
        window.append(e)
        if tick.index > 0 and abs(moved_span) < self.stopped:
            self.still += 1
            if self.still >= self.settle_ticks:
                mean = [sum(col) / len(window) for col in zip(*window, strict=True)]
                if all(abs(v) <= t for v, t in zip(mean, self._tol, strict=True)):
                    return Finished(self.goal, True, {"opening": opening, "residual": mean, "wrench": w,
                                                      "p": tick.p.tolist(), "r": tick.r.tolist(),
                                                      "z_followed": self.followed, "ticks": tick.index})
        else:
            self.still = 0
        g = self._g
        dp = [g[0] * e[0], g[1] * e[1], g[2] * e[2]]
        if (self.follow > 0.0 and moved > self.stopped and self.select[2] and abs(e[2]) > self.engage_force
                and abs(e[2]) >= math.hypot(e[0], e[1])):
            dz = math.copysign(self.follow * 0.5 * moved, e[2])
            dp[2] += dz
            self.followed += dz
        return self._clipped(dp, [g[3] * e[3], g[4] * e[4], g[5] * e[5]])

    def _step_blind(self, tick: Tick) -> Step | Finished:
        """Switches only: force feedback without Z tracking; stalled after ``stall_ticks`` with a settled mean."""
        assert self.stall_ticks is not None
        w = tick.wrench.tolist()
        e = [a - b for a, b in zip(w, self._ref, strict=True)]
        window = self._window
        window.append(e)
        if tick.index >= self.stall_ticks and len(window) >= self.settle_ticks:
            mean = [sum(col) / len(window) for col in zip(*window, strict=True)]
            if all(abs(v) <= t for v, t in zip(mean, self._tol, strict=True)):
                return Finished("stalled", True, {"opening": None, "residual": mean, "wrench": w,
                                                  "p": tick.p.tolist(), "r": tick.r.tolist(),
                                                  "z_followed": 0.0, "ticks": tick.index,
                                                  "note": f"no closed switch expected before {self.stall_ticks} "
                                                          "ticks: the cylinder stopped; the switches say where"})
        g = self._g
        return self._clipped([g[0] * e[0], g[1] * e[1], g[2] * e[2]], [g[3] * e[3], g[4] * e[4], g[5] * e[5]])

    def _clipped(self, dp: list[float], dr: list[float]) -> Step:
        n = math.sqrt(dp[0] ** 2 + dp[1] ** 2 + dp[2] ** 2)
        if n > self.max_step:
            dp = [v * self.max_step / n for v in dp]
        n = math.sqrt(dr[0] ** 2 + dr[1] ** 2 + dr[2] ** 2)
        if n > self.max_turn:
            dr = [v * self.max_turn / n for v in dr]
        self._dp[:] = dp
        self._dr[:] = dr
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        w = tick.wrench.tolist()
        return {**super().evidence(tick), "opening": tick.gripper_opening,
                "residual": [a - b for a, b in zip(w, self._ref, strict=True)], "z_followed": self.followed}
