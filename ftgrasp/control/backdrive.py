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

The whole wrench is watched: before the relief test, a force across u of ``max_lateral_force`` (N) or more
(‖δf − (δf·u)·u‖, a finger dragging along a face as it backs off) and a pull along +u of ``max_pull_force``
(N) or more (the tool held back by the part: that δF would otherwise read as "relieved") end the motion as a
named failure, ``ok`` false, ``data["failure"]`` "lateral" or "pull", the reason saying how much.

`BackOff` is what follows a backdrive that ran out of ticks or distance (the relieve step of
`ftgrasp.strategy.approach`): a `PositionMove` straight back along −u at the profile's move speed, ended as
soon as the whole contact force ‖f − f_ref‖ is at most |force_threshold|, or after its bounded distance.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, positive, unit_vector
from ftgrasp.control.move import PositionMove

if TYPE_CHECKING:
    from ftgrasp.profile import BackdriveSettings, MoveSettings

__all__ = ["BackOff", "Backdrive"]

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
                 max_ticks: int, reference_wrench: ArrayLike | None = None, frame: Array | None = None, *,
                 max_lateral_force: float = math.inf, max_pull_force: float = math.inf,
                 lateral_key: str = "max_lateral_force") -> None:
        super().__init__(max_ticks, frame)
        for value, what in ((max_lateral_force, lateral_key), (max_pull_force, "max_pull_force")):
            if not float(value) > 0.0:
                raise ValueError(f"{what} must be positive, got {value!r}")
        self.max_lateral_force = float(max_lateral_force)
        self.max_pull_force = float(max_pull_force)
        self.lateral_key = lateral_key
        self.lateral_force = 0.0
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
                      reference_wrench: ArrayLike | None = None, frame: Array | None = None, *,
                      max_pull_force: float = math.inf) -> Backdrive:
        """From the profile's ``motions.backdrive``: increment = speed × period; ``direction`` is the approach
        direction it reverses; ``max_pull_force`` (N) is the approach's contact threshold, taken the other way."""
        return cls(direction, settings.speed * positive(period, "period"), settings.force_threshold,
                   settings.max_distance, settings.max_ticks, reference_wrench, frame,
                   max_lateral_force=settings.max_lateral_force, max_pull_force=max_pull_force,
                   lateral_key="motions.backdrive.max_lateral_force")

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        ux, uy, uz = self._u
        f0 = self.reference_wrench
        dfx, dfy, dfz = w[0] - f0[0], w[1] - f0[1], w[2] - f0[2]
        dF = dfx * ux + dfy * uy + dfz * uz
        lx, ly, lz = dfx - dF * ux, dfy - dF * uy, dfz - dF * uz
        lateral = math.sqrt(lx * lx + ly * ly + lz * lz)
        self.delta_force = dF
        self.lateral_force = lateral
        px, py, pz = tick.p.tolist()
        dist = math.sqrt(px * px + py * py + pz * pz)
        data = {"wrench": w, "delta_force": dF, "lateral_force": lateral, "distance": dist, "ticks": tick.index,
                "p": [px, py, pz]}
        if lateral >= self.max_lateral_force:
            return Finished(f"lateral force {lateral:.1f} N across the approach while backing off, beyond "
                            f"{self.lateral_key} {self.max_lateral_force:.1f} N", False,
                            {"failure": "lateral", "limit": self.max_lateral_force, **data})
        if dF >= self.max_pull_force:
            return Finished(f"pulled: force along the approach {dF:+.1f} N while backing off, beyond "
                            f"{self.max_pull_force:.1f} N (the part holds the tool back)", False,
                            {"failure": "pull", "limit": self.max_pull_force, **data})
        if dF >= self.force_threshold:
            return Finished("relieved", True, data)
        remaining = self.max_distance - dist
        if remaining <= _DONE:
            return Finished("no relief", False, data)
        s = -min(self.increment, remaining)
        self._dp[:] = (s * ux, s * uy, s * uz)
        self._dr[:] = (0.0, 0.0, 0.0)
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "delta_force": self.delta_force, "lateral_force": self.lateral_force,
                "distance": float(np.linalg.norm(tick.p))}


class BackOff(Motion):
    """Back straight off along −``direction`` up to ``distance`` (m) with a position move (``move``), ending
    ``Finished("relieved")`` on the first tick whose whole force ‖f − f_ref‖ is at most ``force`` (N, > 0), or
    ``Finished("still pressing", ok=False)`` once the move has arrived at ``distance``."""

    name = "back off"

    def __init__(self, direction: ArrayLike, distance: float, force: float, move: PositionMove,
                 reference_wrench: ArrayLike | None = None) -> None:
        super().__init__(move.max_ticks, move.frame)
        self.direction = unit_vector(direction, "direction")
        self.distance = positive(distance, "distance")
        self.force = positive(force, "force")
        self.move = move
        self.reference_wrench = _wrench6(reference_wrench, "reference_wrench")

    @classmethod
    def from_settings(cls, backdrive: BackdriveSettings, move: MoveSettings, period: float, direction: ArrayLike,
                      reference_wrench: ArrayLike | None = None) -> BackOff:
        """``motions.backdrive.back_off_distance`` along −``direction`` at ``motions.move``'s speed, until the
        force is at most |``motions.backdrive.force_threshold``|."""
        u = unit_vector(direction, "direction")
        target = -backdrive.back_off_distance * u
        mv = PositionMove.from_settings(move, period, target)
        force = abs(backdrive.force_threshold)
        if force == 0.0:
            raise ValueError("motions.backdrive.force_threshold is 0 N: backing off until no force at all never "
                             "ends on noise; set it below 0, e.g. -8 FTU")
        return cls(u, backdrive.back_off_distance, force, mv, reference_wrench)

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        f0 = self.reference_wrench
        fx, fy, fz = w[0] - f0[0], w[1] - f0[1], w[2] - f0[2]
        force = math.sqrt(fx * fx + fy * fy + fz * fz)
        px, py, pz = tick.p.tolist()
        dist = math.sqrt(px * px + py * py + pz * pz)
        data = {"wrench": w, "force": force, "distance": dist, "ticks": tick.index, "p": [px, py, pz]}
        if force <= self.force:
            return Finished("relieved", True, data)
        out = self.move.step(tick)
        if isinstance(out, Finished):
            return Finished("still pressing", False, data)
        return out
