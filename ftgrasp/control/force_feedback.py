"""Direct force feedback (thesis 4.5, used in 5.4 while the fingers close).

No driving increment: the motion is made purely by the contact wrench, per axis, on the selected axes only:

    dp = K_f ⊙ (f − f_ref) + dp_ff,      dr = K_t ⊙ (t − t_ref),

K_f (m/N per tick) and K_t (rad/(N·m) per tick) per axis, an unselected axis has gain 0 (its feedback is
exactly 0), and dp_ff is an optional constant feed-forward translation per tick (5.4: Z must move as much as
the fingers move in X; the feed-forward is applied as given, whatever the selection).

Sign: the wrench is the one *on the tool*; a positive gain moves the tool along the force, so a contact that
pushes the tool away is given way to and relieves itself (thesis: "a negative gain would make the robot push
with greater force against the contact"). ``w_ref`` is ``reference_wrench`` when given — the contact-free
wrench (zeros for a biased, gravity-compensated sensor) — else the wrench of the first tick, the thesis's
f_init/t_init (then the law holds the wrench the motion started with and relieves only what is induced later).

Settled: ``Finished("settled")`` once every selected component of the residual w − w_ref is within its
tolerance (``settle_force`` for forces, ``settle_torque`` for torques) for ``settle_ticks`` consecutive ticks,
the current one included. The residual, not w itself, is compared: it is what the law drives to zero (its fixed
point is w = w_ref), so with a contact-free reference it is exactly the residual contact wrench, and with a
first-tick reference the motion still settles when the wrench returns to where it started. Comparing w with
zero would never settle a motion whose reference holds a contact force. The tick budget ends an unsettled
motion with ``Finished("budget")``.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.backdrive import _wrench6
from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, positive

if TYPE_CHECKING:
    from ftgrasp.profile import ForceFeedbackSettings

__all__ = ["DirectForceFeedback"]


def _vec3(v: ArrayLike, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {a.tolist()}")
    x, y, z = a.tolist()
    return (x, y, z)


def _non_negative(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be ≥ 0, got {value!r}")
    return v


class DirectForceFeedback(Motion):
    """Move by K_f ⊙ (f − f_ref), turn by K_t ⊙ (t − t_ref) on the ``select``-ed axes (fx, fy, fz, tx, ty, tz)
    until the residual wrench has settled."""

    name = "force feedback"

    def __init__(self, force_gain: ArrayLike, torque_gain: ArrayLike, select: Sequence[bool], settle_force: float,
                 settle_torque: float, settle_ticks: int, max_ticks: int, reference_wrench: ArrayLike | None = None,
                 feedforward_dp: ArrayLike | None = None, frame: Array | None = None) -> None:
        super().__init__(max_ticks, frame)
        sel = tuple(bool(s) for s in select)
        if len(sel) != 6:
            raise ValueError(f"select must have 6 flags (fx, fy, fz, tx, ty, tz), got {len(sel)}")
        self.select = sel
        self.force_gain = _vec3(force_gain, "force_gain")
        self.torque_gain = _vec3(torque_gain, "torque_gain")
        self.settle_force = _non_negative(settle_force, "settle_force")
        self.settle_torque = _non_negative(settle_torque, "settle_torque")
        if int(settle_ticks) < 1:
            raise ValueError(f"settle_ticks must be at least 1, got {settle_ticks!r}")
        self.settle_ticks = int(settle_ticks)
        self._fixed_ref = reference_wrench is not None
        self._ref = _wrench6(reference_wrench, "reference_wrench")
        self.feedforward_dp = (0.0, 0.0, 0.0) if feedforward_dp is None else _vec3(feedforward_dp, "feedforward_dp")
        gains = (*self.force_gain, *self.torque_gain)
        # Unselected axes: gain 0.0 and an infinite tolerance, so neither the law nor the settle test sees them.
        self._g = tuple(g if s else 0.0 for g, s in zip(gains, sel, strict=True))
        tols = (self.settle_force,) * 3 + (self.settle_torque,) * 3
        self._tol = tuple(t if s else math.inf for t, s in zip(tols, sel, strict=True))
        self.settled_count = 0
        self._started = False
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)

    @classmethod
    def from_settings(cls, settings: ForceFeedbackSettings, period: float, reference_wrench: ArrayLike | None = None,
                      feedforward_velocity: ArrayLike | None = None,
                      frame: Array | None = None) -> DirectForceFeedback:
        """From the profile's ``motions.force_feedback`` (gains are per tick, as the thesis's K);
        ``feedforward_velocity`` (m/s) becomes the per-tick feed-forward dp = velocity × period."""
        period = positive(period, "period")
        ff = None
        if feedforward_velocity is not None:
            vx, vy, vz = _vec3(feedforward_velocity, "feedforward_velocity")
            ff = (vx * period, vy * period, vz * period)
        return cls(settings.force_gain, settings.torque_gain, settings.select, settings.settle_force,
                   settings.settle_torque, settings.settle_ticks, settings.max_ticks, reference_wrench, ff, frame)

    @property
    def reference_wrench(self) -> tuple[float, ...]:
        """w_ref: the given reference, or the first tick's wrench once the motion has started."""
        return self._ref

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        if tick.index == 0 or not self._started:
            if not self._fixed_ref:
                self._ref = tuple(w)
            self._started = True
            self.settled_count = 0
        r0, r1, r2, r3, r4, r5 = self._ref
        e = (w[0] - r0, w[1] - r1, w[2] - r2, w[3] - r3, w[4] - r4, w[5] - r5)
        t = self._tol
        if (abs(e[0]) <= t[0] and abs(e[1]) <= t[1] and abs(e[2]) <= t[2]
                and abs(e[3]) <= t[3] and abs(e[4]) <= t[4] and abs(e[5]) <= t[5]):
            self.settled_count += 1
            if self.settled_count >= self.settle_ticks:
                return Finished("settled", True, {"residual": list(e), "wrench": w, "p": tick.p.tolist(),
                                                  "r": tick.r.tolist(), "ticks": tick.index})
        else:
            self.settled_count = 0
        g = self._g
        ff = self.feedforward_dp
        self._dp[:] = (g[0] * e[0] + ff[0], g[1] * e[1] + ff[1], g[2] * e[2] + ff[2])
        self._dr[:] = (g[3] * e[3], g[4] * e[4], g[5] * e[5])
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        w = tick.wrench.tolist()
        return {**super().evidence(tick), "residual": [a - b for a, b in zip(w, self._ref, strict=True)],
                "settled_count": self.settled_count}
