"""Relieve contact forces by backing along the approach direction (thesis 4.4; appendix ``BACKDRIVE_MODE``).

Each tick the tool backs off along −u by a fixed increment, ``dp = −increment·u``, until the contact force
along u has relieved:

    δF = (f − f_ref) · u,        relieved when δF ≥ force_threshold (N, ≤ 0; the appendix's −8 FTU).

``f_ref`` is ``reference_wrench``, the contact-free wrench. In the appendix, ``initforce`` is not re-read
between the approach and the backdrive, so its ``fdiff`` measures the whole contact force, not its change since
the backdrive began; with a biased, gravity-compensated sensor the contact-free wrench is ~0, the default.
Sign: the contact reaction on the tool points along −u, so δF < 0 while pressing; backing off raises it
towards 0, and the motion ends once the contact force magnitude is at most |force_threshold| while (for a
negative threshold) some contact is kept: the appendix's "relieve forces but still keep contact".

The appendix's test is ``if (FABS(fdiff) < BACK_THRESHOLD)`` with ``BACK_THRESHOLD -8.0``: an absolute value
is never below a negative number, so the original never stopped on force — only its 536-sample log buffer
(``scnt > 535``) ended the move. Implemented instead is the evident intent, δF ≥ force_threshold.

Distance: ``Finished("no relief")`` once max_distance (m) has been backed without relief; the last step is
shrunk to the remainder so that the tool never backs further than max_distance. The thesis's 4.4 loop
``while ‖δF‖ > ε`` (backdrive "to zero the forces") is the case force_threshold = −ε.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, positive, unit_vector

if TYPE_CHECKING:
    from ftgrasp.profile import BackdriveSettings

__all__ = ["Backdrive"]

_DONE = 1e-12   # m: a remainder this small counts as max_distance reached


def _wrench6(w: ArrayLike | None, name: str) -> tuple[float, ...]:
    if w is None:
        return (0.0,) * 6
    a = np.asarray(w, dtype=np.float64).reshape(-1)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 6 finite numbers (fx, fy, fz, tx, ty, tz), got {a.tolist()}")
    return tuple(a.tolist())


class Backdrive(Motion):
    """Back off along −``direction`` by ``increment`` (m per tick) until δF ≥ ``force_threshold`` (N, ≤ 0) or
    ``max_distance`` (m) has been backed."""

    name = "backdrive"

    def __init__(self, direction: ArrayLike, increment: float, force_threshold: float, max_distance: float,
                 max_ticks: int, reference_wrench: ArrayLike | None = None, frame: Array | None = None) -> None:
        super().__init__(max_ticks, frame)
        self.direction = unit_vector(direction, "direction")
        self.increment = positive(increment, "increment")
        thr = float(force_threshold)
        if not (math.isfinite(thr) and thr <= 0.0):
            raise ValueError("force_threshold is the contact force along the direction at which the backdrive "
                             f"stops; the contact pushes along −u, so it must be ≤ 0 (e.g. −11.12 N), got {thr!r}")
        self.force_threshold = thr
        self.max_distance = positive(max_distance, "max_distance")
        self.reference_wrench = _wrench6(reference_wrench, "reference_wrench")
        self._u = tuple(self.direction.tolist())
        self.delta_force = 0.0
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)

    @classmethod
    def from_settings(cls, settings: BackdriveSettings, period: float, direction: ArrayLike,
                      reference_wrench: ArrayLike | None = None, frame: Array | None = None) -> Backdrive:
        """From the profile's ``motions.backdrive``: increment = speed × period; ``direction`` is the approach
        direction it reverses."""
        return cls(direction, settings.speed * positive(period, "period"), settings.force_threshold,
                   settings.max_distance, settings.max_ticks, reference_wrench, frame)

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        ux, uy, uz = self._u
        f0 = self.reference_wrench
        dF = (w[0] - f0[0]) * ux + (w[1] - f0[1]) * uy + (w[2] - f0[2]) * uz
        self.delta_force = dF
        px, py, pz = tick.p.tolist()
        dist = math.sqrt(px * px + py * py + pz * pz)
        if dF >= self.force_threshold:
            return Finished("relieved", True, {"wrench": w, "delta_force": dF, "distance": dist,
                                               "ticks": tick.index, "p": [px, py, pz]})
        remaining = self.max_distance - dist
        if remaining <= _DONE:
            return Finished("no relief", False, {"wrench": w, "delta_force": dF, "distance": dist,
                                                 "ticks": tick.index, "p": [px, py, pz]})
        s = -min(self.increment, remaining)
        self._dp[:] = (s * ux, s * uy, s * uz)
        self._dr[:] = (0.0, 0.0, 0.0)
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "delta_force": self.delta_force,
                "distance": float(np.linalg.norm(tick.p))}
