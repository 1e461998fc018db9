"""Translational position accommodation (thesis 4.2; appendix ``find_rot_evfn``, ``FOR_DRIVE_MODE``).

The tool moves along a unit direction u (in the motion frame M) by a nominal increment ΔP per tick; on contact
the increment shrinks in proportion to the contact force along u:

    δF = (f − f_init) · u,      K = ΔP / F_thr,      dp = (ΔP + K·δF) · u,      dr = 0.

Sign convention. ``Tick.wrench`` is the force *on the tool*. Approaching a surface along +u, the surface's
reaction on the tool points along −u, so δF is negative in contact and the speed ΔP·(1 + δF/F_thr) falls
linearly to exactly zero at δF = −F_thr. The thesis prints the update as ``ΔP·u − K·δF·u``, which slows down
only for a δF that grows positive with contact (a sensor that reports the force the tool exerts); its own
appendix code writes ``t->p += (for_drive + fdiff*gain)*dir``, the form used here. A force pulling the tool
along +u (δF > 0) speeds it up, to at most 2ΔP per tick just before δF reaches F_thr, where it is a failure.

The whole wrench is watched, not only δF. The appendix tests ``FABS(fdiff)``, so a pull along +u also counted
as contact, and a force across u was never looked at: a finger running down a side face pushed sideways with
up to 190 N on the twin while the approach went on, and then stopped on the tool being pulled. Here, before
the contact test, two forces end the motion as a named failure (``ok`` false, the reason saying what and how
much, ``data["failure"]`` "lateral" or "pull" for a strategy to branch on):

* lateral: ‖δf − (δf·u)·u‖ ≥ ``max_lateral_force`` (N; δf = f − f_init): the tool meets something sideways;
* pull: δF ≥ F_thr: the tool is being pulled along the approach, which no surface ahead of it does.

Stopping (appendix order, after those): contact — δF ≤ −F_thr ends the motion with ``Finished("contact")`` and the
wrench at contact in ``data`` (the thesis saves it for the next step: contact-point identification and
backdrive). Then distance: with remaining = max_distance − |p|, remaining < position_tolerance ends it with
``Finished("no contact")``; a remaining distance below ΔP shrinks the increment to the remainder, and the gain
K = ΔP/F_thr is recomputed from the shrunk increment, as the appendix does (``for_drive = FABS(pdiff)``;
``gain = for_drive / FOR_THRESHOLD``), so the last free-space step lands exactly on max_distance. The
appendix tests ``FABS(pdiff) < POS_THRESHOLD``; here a negative remainder (already past the limit) also ends
the motion instead of moving on.

``stall_fraction`` (default 0, the thesis's behaviour) also declares contact when the law has slowed to at
most that fraction of ΔP, i.e. δF ≤ −(1 − stall_fraction)·F_thr. Without it, a contact with no latency and no
overshoot is approached geometrically — δF tends to −F_thr but never reaches it — and only the tick budget
ends the motion; with latency or noise (the testbed overshot by ~500 %) the threshold is crossed.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call; copy them
to keep them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, fraction, positive, unit_vector

if TYPE_CHECKING:
    from ftgrasp.profile import ApproachSettings

__all__ = ["TranslationalAccommodation"]


class TranslationalAccommodation(Motion):
    """Approach along ``direction`` u at ``increment`` ΔP (m per tick) until the contact force along u
    reaches ``force_threshold`` F_thr (N, > 0), or ``max_distance`` (m) is travelled without contact
    (within ``position_tolerance``, m). See the module docstring for the law and its signs."""

    name = "approach"

    def __init__(self, direction: ArrayLike, increment: float, force_threshold: float, max_distance: float,
                 position_tolerance: float, max_ticks: int, frame: Array | None = None, *,
                 stall_fraction: float = 0.0, max_lateral_force: float = math.inf,
                 lateral_key: str = "max_lateral_force") -> None:
        super().__init__(max_ticks, frame)
        self.direction = unit_vector(direction, "direction")
        self.increment = positive(increment, "increment")
        self.force_threshold = positive(force_threshold, "force_threshold")
        self.max_distance = positive(max_distance, "max_distance")
        self.position_tolerance = float(position_tolerance)
        if not (math.isfinite(self.position_tolerance) and self.position_tolerance >= 0.0):
            raise ValueError(f"position_tolerance must be ≥ 0, got {position_tolerance!r}")
        self.stall_fraction = fraction(stall_fraction, "stall_fraction")
        self.max_lateral_force = float(max_lateral_force)
        if not (self.max_lateral_force > 0.0):
            raise ValueError(f"{lateral_key} must be positive, got {max_lateral_force!r}")
        self.lateral_key = lateral_key
        self.lateral_force = 0.0
        self._u = tuple(self.direction.tolist())
        self._slow_limit = -(1.0 - self.stall_fraction) * self.force_threshold
        self._f_init = (0.0, 0.0, 0.0)
        self._started = False
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)
        self._reset()

    def _reset(self) -> None:
        self.drive = self.increment                      # ΔP, shrunk near max_distance
        self.gain = self.drive / self.force_threshold    # K
        self.delta_force = 0.0                           # δF of the latest tick

    @classmethod
    def from_settings(cls, settings: ApproachSettings, period: float, frame: Array | None = None, *,
                      stall_fraction: float = 0.0) -> TranslationalAccommodation:
        """From the profile's ``motions.approach``: ΔP = speed × period."""
        return cls(settings.direction, settings.speed * positive(period, "period"), settings.force_threshold,
                   settings.max_distance, settings.position_tolerance, settings.max_ticks, frame,
                   stall_fraction=stall_fraction, max_lateral_force=settings.max_lateral_force,
                   lateral_key="motions.approach.max_lateral_force")

    def _step(self, tick: Tick) -> Step | Finished:
        w = tick.wrench.tolist()
        if tick.index == 0 or not self._started:
            self._f_init = (w[0], w[1], w[2])
            self._started = True
            self._reset()
        ux, uy, uz = self._u
        f0 = self._f_init
        dfx, dfy, dfz = w[0] - f0[0], w[1] - f0[1], w[2] - f0[2]
        dF = dfx * ux + dfy * uy + dfz * uz
        lx, ly, lz = dfx - dF * ux, dfy - dF * uy, dfz - dF * uz
        lateral = math.sqrt(lx * lx + ly * ly + lz * lz)
        self.delta_force = dF
        self.lateral_force = lateral
        px, py, pz = tick.p.tolist()
        dist = math.sqrt(px * px + py * py + pz * pz)
        if lateral >= self.max_lateral_force:
            return Finished(
                f"lateral force {lateral:.1f} N across the approach, beyond {self.lateral_key} "
                f"{self.max_lateral_force:.1f} N (a face met sideways, not a contact ahead)", False,
                _ended(w, dF, lateral, dist, tick.index, [px, py, pz], failure="lateral",
                       limit=self.max_lateral_force))
        if dF >= self.force_threshold:
            return Finished(
                f"pulled: force along the approach {dF:+.1f} N, beyond the contact threshold "
                f"{self.force_threshold:.1f} N the other way (the tool is being pulled, not pressing)", False,
                _ended(w, dF, lateral, dist, tick.index, [px, py, pz], failure="pull", limit=self.force_threshold))
        if dF <= -self.force_threshold or dF <= self._slow_limit:
            return Finished("contact", True, _ended(w, dF, lateral, dist, tick.index, [px, py, pz]))
        remaining = self.max_distance - dist
        if remaining < self.position_tolerance:
            return Finished("no contact", False, {"distance": dist, "delta_force": dF, "ticks": tick.index,
                                                  "wrench": w, "p": [px, py, pz]})
        if remaining < self.drive:
            self.drive = remaining
            self.gain = remaining / self.force_threshold
        s = self.drive + self.gain * dF
        self._dp[:] = (s * ux, s * uy, s * uz)
        self._dr[:] = (0.0, 0.0, 0.0)
        return self._out

    def evidence(self, tick: Tick) -> dict[str, Any]:
        return {**super().evidence(tick), "delta_force": self.delta_force, "lateral_force": self.lateral_force,
                "distance": float(np.linalg.norm(tick.p))}


def _ended(wrench: list[float], delta_force: float, lateral: float, distance: float, ticks: int, p: list[float],
           **more: Any) -> dict[str, Any]:
    """The evidence an approach ends with (contact, a pull, a lateral force): what it read and how far it went."""
    return {**more, "wrench": wrench, "delta_force": delta_force, "lateral_force": lateral, "distance": distance,
            "ticks": ticks, "p": p}
