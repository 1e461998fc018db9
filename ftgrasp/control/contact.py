"""Making contact without the overshoot: the contact-speed law, the force-rate contact detector and the
force-regulated contact hold.

Why. A stop-on-detection approach peaks at about

    F_peak ≈ F_d + K · v · T_d,

F_d the force at which contact is declared, K the contact stiffness (the part in series with the arm), v the
speed at contact and T_d the time from touching to the setpoint standing still: the sensor's sample age and its
filtering (the ramp lag of a window or low-pass), the arm's following lag, and the tick (contact falls anywhere
in one: T/2 on average, T at worst). At 28 ms with the testbed's sensor (T_d ≈ 40 ms) and 3e6 N/m, 3.6 mm/s
gives 0.4 kN: the ~500 % the thesis measured (6.5.2). Only v, F_d and T_d can be chosen.

- `ContactBudget` turns that into a speed: the fastest whose worst-case peak (the tick's whole period) is within
  a peak budget P, with the filter's response to a ramp (`window_time`) and the arm's lead on its setpoint
  measured on the way; it predicts the expected peak (half a period).
- `ContactDetector` lowers F_d: a sample whose force along the approach has risen from the mean of the recent
  free-space samples by more than ``sigmas`` × their standard deviation (and at least ``floor``) declares contact
  before the level threshold. The window ends ``gap`` samples before the newest, so that a contact's first
  samples do not raise the noise they are compared with; it only counts new samples (a sequence number that
  moved) and is silent until it has ``min_samples``.
- `ContactHold` replaces a frozen setpoint after contact. A setpoint frozen inside the part lets the arm's servo
  (its integral) push on toward it: the held force climbed to 3.6–5.3 × the threshold on the twin's lug. The hold
  regulates the force along the approach to ``target``: first secant steps (move by the force error over the
  stiffness, wait until the sensor shows the result, learn the stiffness from what it showed; two steps in a row
  that went past their aims show the stiffness is at least their secants, and the gain is kept below that), then,
  once within ``tolerance``, a slow integral regulation while it collects ``samples`` for contact identification.
  Its fixed point is the target force whatever the servo does, so nothing winds up.

Sign convention as in `ftgrasp.control.translational`: the wrench is the force on the tool; pressing along +u
makes the force along u negative, so the pressing force is F_n = −(f − f_init)·u.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, positive, unit_vector

__all__ = ["ContactBudget", "ContactDetector", "ContactHold", "window_time"]


def window_time(detect_force: float, rate: float, filter_lag: float) -> float:
    """How long (s) after a touch a filtered reading of a force rising at ``rate`` (N/s) first shows
    ``detect_force`` (N), for a filter of ramp lag ``filter_lag`` (s): F_d / rate without a filter; with one, a
    window of about twice its lag L averages the ramp, so its output rises as rate·t² / (4L) while the window
    fills (up to rate·L at t = 2L) and trails the ramp by L after: √(4·L·F_d / rate) for F_d ≤ rate·L, else
    F_d / rate + L."""
    if rate <= 0.0:
        return math.inf
    direct = detect_force / rate
    if filter_lag <= 0.0:
        return direct
    if detect_force <= rate * filter_lag:
        return math.sqrt(4.0 * filter_lag * detect_force / rate)
    return direct + filter_lag


@dataclass(frozen=True)
class ContactBudget:
    """What the approach knows about the contact it is heading for, and the speed that keeps it within budget.

    ``peak_force`` P (N): the budget; ``stiffness`` K (N/m) and where it came from (``stiffness_source``:
    "profile" or "learned"); ``period`` T (s); ``min_speed`` and ``max_speed`` (m/s) bound the contact speed.

    The peak of a contact at speed v: the tool travels on from the touch until the reading shows F_d
    (`window_time`), the sample's age and the tick (a fraction ``phase`` of it: ½ expected, 1 at worst) pass
    before the setpoint stands still, and the arm then closes its lead on the setpoint, measured on the way as
    a following lag τ_a and an offset c (lead = c + τ_a·v):

        F_peak = K · (v · (t_w + age + phase·T + τ_a) + c),

    or, where the contact's ``damping`` b makes more of it while the tool still moves, K·v·(t_w + age + phase·T)
    + b·v (the damper's b·v is in the reading from the touch on, so t_w is the time to show F_d − b·v).
    """

    peak_force: float
    stiffness: float
    period: float
    min_speed: float
    max_speed: float
    stiffness_source: str = "profile"
    #: The contact's damping c (N·s/m): while the tool still moves at v it adds c·v, gone once it stands.
    damping: float = 0.0

    def __post_init__(self) -> None:
        for name in ("peak_force", "stiffness", "period", "min_speed", "max_speed"):
            positive(getattr(self, name), name)

    def peak(self, speed: float, detect_force: float, age: float, filter_lag: float, arm_lag: float = 0.0,
             arm_offset: float = 0.0, phase: float = 0.5, stiffness: float | None = None) -> float:
        """The peak (N) of a contact at ``speed`` (m/s); see the class docstring. The arm's lead at that speed is
        ``arm_offset`` + ``arm_lag`` × speed (m). ``stiffness`` replaces K."""
        k = self.stiffness if stiffness is None else stiffness
        v = max(speed, 0.0)
        lead = max(arm_offset, 0.0) + max(arm_lag, 0.0) * v
        if v == 0.0:
            return k * lead
        # the reading shows the spring's part of the force (the damper's c·v is there from the touch on)
        moving = self.damping * v
        t_seen = window_time(max(detect_force - moving, 0.0), k * v, filter_lag) + max(age, 0.0) + phase * self.period
        return max(k * (v * t_seen + lead), k * v * t_seen + moving)

    def speed(self, detect_force: float, age: float, filter_lag: float, arm_lag: float = 0.0,
              arm_offset: float = 0.0) -> float:
        """The fastest contact speed (m/s) within the bounds whose worst-case peak (phase 1) is within budget
        (``min_speed`` when none is)."""
        lo, hi = self.min_speed, self.max_speed

        def worst(v: float) -> float:
            return self.peak(v, detect_force, age, filter_lag, arm_lag, arm_offset, 1.0)

        if worst(hi) <= self.peak_force:
            return hi
        if worst(lo) >= self.peak_force:
            return lo
        while hi - lo > 1e-7 * lo:  # the peak rises monotonically with the speed (to 1e-7: it runs every tick)
            mid = 0.5 * (lo + hi)
            if worst(mid) <= self.peak_force:
                lo = mid
            else:
                hi = mid
        return lo

class ContactDetector:
    """Contact declared from the whole signal: the force along the approach against the recent free-space samples.

    ``update(pressing, new)`` with the pressing force F_n (N, positive into the part) of each tick and whether the
    sample is new; returns True on the sample that declares contact. ``threshold`` is the rise that would declare
    it now (N): max(``floor``, ``sigmas`` · σ) with σ the standard deviation of the window (inf while warming up).
    """

    def __init__(self, sigmas: float, floor: float, window: int, gap: int = 3, min_samples: int | None = None) -> None:
        self.sigmas = positive(sigmas, "sigmas")
        self.floor = positive(floor, "floor")
        if window < 4:
            raise ValueError(f"the detector's window must hold at least 4 samples, got {window}")
        if gap < 0:
            raise ValueError(f"the detector's gap must be ≥ 0, got {gap}")
        self.window = int(window)
        self.gap = int(gap)
        self.min_samples = int(min_samples) if min_samples is not None else max(4, self.window // 2)
        self._recent: deque[float] = deque()  # the newest `gap` samples, not yet in the window
        self._win: deque[float] = deque()
        self._sum = 0.0
        self._sq = 0.0
        self.rise = 0.0  # the newest sample's rise over the window's mean (N)

    @property
    def ready(self) -> bool:
        return len(self._win) >= self.min_samples

    @property
    def mean(self) -> float:
        return self._sum / len(self._win) if self._win else 0.0

    @property
    def sigma(self) -> float:
        n = len(self._win)
        if n < 2:
            return math.inf
        var = (self._sq - self._sum * self._sum / n) / (n - 1)
        return math.sqrt(max(var, 0.0))

    @property
    def threshold(self) -> float:
        if not self.ready:
            return math.inf
        # the window mean's own scatter adds σ/√n to the comparison
        return max(self.floor, self.sigmas * self.sigma * math.sqrt(1.0 + 1.0 / len(self._win)))

    def update(self, pressing: float, new: bool) -> bool:
        if not new:
            return False
        threshold = self.threshold
        self.rise = pressing - self.mean if self._win else 0.0
        if self.rise >= threshold:
            return True
        self._recent.append(pressing)
        if len(self._recent) > self.gap:
            x = self._recent.popleft()
            self._win.append(x)
            self._sum += x
            self._sq += x * x
            if len(self._win) > self.window:
                y = self._win.popleft()
                self._sum -= y
                self._sq -= y * y
        return False


#: The stiffnesses a hold may learn (N/m): the envelope's for ``motions.approach.contact_stiffness``.
STIFFNESS_RANGE = (1e4, 1e8)


def _slope(points: list[tuple[float, float]], min_span: float = 0.0) -> float | None:
    """The least-squares slope dF/dx (N/m) of (x, F) points, when they span at least 0.1 µm and ``min_span`` N
    and it is positive."""
    if len(points) < 2:
        return None
    x = np.array([p[0] for p in points])
    f = np.array([p[1] for p in points])
    dx = x - x.mean()
    if float(np.ptp(x)) < 1e-7 or float(np.ptp(f)) < min_span:
        return None
    k = float(dx @ (f - f.mean()) / (dx @ dx))
    return k if k > 0.0 else None


class ContactHold(Motion):
    """Hold a contact at ``target`` N along ``direction`` u without winding up (see the module docstring).

    ``stiffness`` (N/m) is the first guess of the contact stiffness, ``wait`` the ticks a move takes to show in
    the samples (≥ 1), ``tolerance`` (N) the band that counts as settled, ``samples`` the ticks collected once
    settled (`collected`, the wrenches in the motion frame), ``max_step`` (m) the most the setpoint moves in a
    tick, ``f_init`` the force (3,) the approach started from. Ends "held" (ok) after the samples, "budget" (not
    ok) when ``max_ticks`` pass first (the contact counted lost when the force stays under ``min_force``), or a
    named "lateral" failure when the force across u reaches ``lean_force`` before the force along u has first come
    up to the target (as the approach, still pressing toward it, fails on a face met sideways), or
    ``max_lateral_force`` after (as the backdrive does on a finger dragged along a face).
    """

    name = "contact hold"
    wants_measured = True  # the stiffness is learned from where the tool really went

    def __init__(self, direction: ArrayLike, target: float, stiffness: float, wait: int, tolerance: float,
                 samples: int, max_step: float, max_ticks: int, *, min_force: float = 0.0,
                 f_init: ArrayLike | None = None, frame: Array | None = None, max_lateral_force: float = math.inf,
                 lateral_key: str = "max_lateral_force", lean_force: float = math.inf,
                 lean_key: str = "max_lateral_force", max_in_step: float | None = None) -> None:
        super().__init__(max_ticks, frame)
        self.u = unit_vector(direction, "direction")
        self.target = positive(target, "target")
        self.stiffness = positive(stiffness, "stiffness")
        self.prior_stiffness = self.stiffness
        self.wait = max(1, int(wait))
        self.tolerance = positive(tolerance, "tolerance")
        self.samples = max(0, int(samples))
        self.max_step = positive(max_step, "max_step")
        #: the most it moves INTO the part in a tick (m): the approach's own contact speed, which the peak budget
        #: allowed for; backing off may be as fast as ``max_step``
        self.max_in_step = min(self.max_step, positive(max_in_step, "max_in_step")) if max_in_step else self.max_step
        self.min_force = float(min_force)
        self.f_init = np.zeros(3) if f_init is None else np.asarray(f_init, dtype=float).reshape(3)
        self.max_lateral_force = float(max_lateral_force)
        self.lateral_key = lateral_key
        self.lean_force = float(lean_force)
        self.lean_key = lean_key
        self._reached = False  # the force has come up to the target (within the tolerance) once
        self.collected: list[Array] = []
        self.peak_stop = 0.0  # the largest pressing force until the first move: the approach's transient
        self.peak_settle = 0.0  # the largest pressing force before settling
        self.peak_regulating = 0.0  # the largest from the first move on: the hold's own doing
        self._checks = 0
        self._first_move: int | None = None
        self.peak_hold = 0.0  # the largest pressing force while the samples are collected
        self.learned: float | None = None  # a stiffness measured from a secant step (N/m)
        self.settled_at: int | None = None
        self._pending = 0.0  # what is left of the current secant move (m, along u)
        self._moved_at = 0  # the approach's stop is the first move to see the result of
        self._last_move = 0.0  # the latest secant move (m along u)
        self._points: list[tuple[float, float]] = []  # (position along u m, force N) at each settled check
        self._travel = 0.0  # the setpoint's travel along u so far (m)
        #: the last secant move's start: (force N, the force it aimed at N, the setpoint's travel m)
        self._aim: tuple[float, float, float] | None = None
        #: the stiffness two moves in a row past their aim showed, kept as the gain's floor (`_overshot`)
        self.overshoot_stiffness: float | None = None
        self._last_secant: float | None = None  # the secant of the last move, when it overshot its aim (N/m)
        self._dp: Array = np.zeros(3)
        self._dr: Array = np.zeros(3)
        self._out = Step(self._dp, self._dr)

    @property
    def sampling(self) -> bool:
        return self.settled_at is not None

    def _pressing(self, tick: Tick) -> float:
        w = tick.wrench
        return -float((w[0] - self.f_init[0]) * self.u[0] + (w[1] - self.f_init[1]) * self.u[1]
                      + (w[2] - self.f_init[2]) * self.u[2])

    def _move(self, dx: float) -> Step:
        """Move the setpoint by ``dx`` (m) along u this tick (clipped to max_step; the rest on later ticks)."""
        step = max(-self.max_step, min(self.max_in_step, dx))
        self._dp[:] = step * self.u
        self._travel += step
        return self._out

    def _step(self, tick: Tick) -> Step | Finished:
        f = self._pressing(tick)
        d = tick.wrench[:3] - self.f_init
        lateral = float(np.linalg.norm(d + f * self.u))
        if f >= self.target - self.tolerance:
            self._reached = True
        limit, key = ((self.max_lateral_force, self.lateral_key) if self._reached
                      else (self.lean_force, self.lean_key))
        if lateral >= limit:
            return Finished(f"lateral force {lateral:.1f} N across the approach while holding, beyond {key} "
                            f"{limit:.1f} N (a face pressed sideways)", False,
                            {**self._data(tick, f), "failure": "lateral", "lateral_force": lateral})
        # the hold waits `wait` ticks before its first move: long enough for the approach's stop to show, so the
        # transient the approach caused is what it reads until then; after, the force is the hold's own doing
        if self._first_move is None or tick.index <= self._first_move:
            self.peak_stop = max(self.peak_stop, f)
        else:
            self.peak_regulating = max(self.peak_regulating, f)  # the hold's own doing, not the approach's
        if self.settled_at is None:
            self.peak_settle = max(self.peak_settle, f)
            if self._pending > 0.0 and f >= self.target + self.tolerance:
                # pressing in while the force already shows past the band: stop there, and look again
                self._pending = 0.0
                self._moved_at = tick.index
            if self._pending != 0.0:  # a secant move still under way
                out = self._move(self._pending)
                self._pending -= float(out.dp @ self.u)
                if abs(self._pending) < 1e-12:
                    self._pending = 0.0
                    self._moved_at = tick.index
                return out
            if tick.index - self._moved_at < self.wait:
                return self._move(0.0)
            # the sensor now shows the last move: learn the stiffness from where the tool went (the arm's reading;
            # the setpoint's when there is none): the slope of force on position over every settled check in contact
            x = float(tick.p_measured @ self.u) if tick.p_measured is not None else float(tick.p @ self.u)
            self._checks += 1
            if f > self.min_force:
                self._points.append((x, f))
                # a slope only from readings a tenth of the force apart (five of the LORD's counts at 50 FTU: a count
                # of noise on a one-count span made a 40× softer stiffness, and a 1.8 mm step into the part), and
                # never more than 3× from the last estimate in one step
                k = _slope(self._points, min_span=0.1 * self.target)
                if k is not None:
                    k = min(max(k, self.stiffness / 3.0, STIFFNESS_RANGE[0]), 3.0 * self.stiffness, STIFFNESS_RANGE[1])
                    self.learned = k
                    self.stiffness = max(k, self.overshoot_stiffness or 0.0)
            self._overshot(f)
            error = f - self.target
            if abs(error) <= 0.5 * self.tolerance and (self.learned is not None or self._checks >= 4):
                self.settled_at = tick.index  # settled well inside the band (a contact too stiff to move measurably
                return self._move(0.0)        # in a probe gives no slope: then after a few checks)
            aim = self.target
            if self._first_move is None:
                # a probe first: to half the force (from above or below), so that two readings far apart give
                # the stiffness before a step sized by it goes for the whole force
                aim = 0.5 * self.target
                error = f - aim
            self._aim = (f, aim, self._travel) if aim == self.target else None  # not the probe
            self._last_move = -error / self.stiffness  # along u: back off when pressing too hard
            if self._first_move is None:
                self._first_move = tick.index
            out = self._move(self._last_move)
            self._pending = self._last_move - float(out.dp @ self.u)
            if abs(self._pending) < 1e-12:
                self._pending = 0.0
                self._moved_at = tick.index
            return out
        # settled: collect, and keep the force at the target with an integral of gain 0.5 / wait per tick (a third
        # of the gain at which a loop read `wait` ticks late turns unstable, 2 sin(π / (4·wait + 2)))
        self.peak_hold = max(self.peak_hold, f)
        if len(self.collected) >= self.samples:
            return Finished("held", True, self._data(tick, f))
        self.collected.append(tick.wrench.copy())
        gain = 0.5 / (self.wait * self.stiffness)
        return self._move(-(f - self.target) * gain)

    def _overshot(self, f: float) -> None:
        """After a secant move has shown (force ``f``): whether it went past the force it aimed at, by more than
        half the band and a tenth of the target (a count of noise is not an overshoot). Two such moves in a row,
        each back past the aim of the other, are the signature of a gain too high: a step sized by a stiffness half
        the true one or less lands as far past the aim as it started short of it, and the next one back again, a
        limit cycle that never settles (the error's factor per step is 1 − k_true / k), which a slope fitted over
        every check, a soft first contact and sliding included, need not see. When the two moves' secants Δf / Δx
        agree (within 30 %: one stiffness, as a limit cycle shows), the stiffness is raised to the smaller: at most
        3× in one step, and never past 3× the prior, so that a force that swings by itself (a vibration,
        stick-slip) cannot ratchet it up through ever smaller moves. The raised stiffness is kept as a floor
        (`overshoot_stiffness`) until a move falls short of its aim by more than half the way (the gain now too
        low), when the fitted slope takes over again. The probe is left out (its start is the approach's
        transient, which relaxes whatever the move), a single overshoot too (a contact that slipped once), and a
        step that began or ended out of contact (at most ``min_force``)."""
        if self._aim is None:
            return
        f0, aim, x0 = self._aim
        self._aim = None
        dx, df = self._travel - x0, f - f0
        before, after = f0 - aim, f - aim
        if min(f0, f) <= self.min_force:
            self._last_secant = None
            return  # out of contact at either end: the step says nothing of the contact's stiffness
        if (self.overshoot_stiffness is not None and before * after > 0.0 and abs(after) > 0.5 * abs(before)
                and abs(before) >= 0.1 * self.target):
            self.overshoot_stiffness = None  # fell short: the floor was too high
            if self.learned is not None:
                self.stiffness = self.learned
        past = (dx != 0.0 and before * after < 0.0 and abs(after) > 0.5 * self.tolerance
                and abs(df) >= 0.1 * self.target and df / dx > 0.0)
        if not past:
            self._last_secant = None
            return
        k, previous = df / dx, self._last_secant
        self._last_secant = k
        if previous is None or min(k, previous) < 0.7 * max(k, previous):
            return  # a limit cycle's two steps show one stiffness; a force swinging by itself shows two at random
        ceiling = 3.0 * self.prior_stiffness
        k = min(k, previous, 3.0 * self.stiffness, ceiling, STIFFNESS_RANGE[1])
        if k > self.stiffness:
            self.overshoot_stiffness = k
            self.stiffness = k

    def _data(self, tick: Tick, force: float) -> dict[str, Any]:
        held = [-float((w[:3] - self.f_init) @ self.u) for w in self.collected]
        return {"force": force, "force_mean": float(np.mean(held)) if held else None, "target": self.target,
                "peak_stop": self.peak_stop, "peak_settle": self.peak_settle,
                "peak_regulating": self.peak_regulating,
                "peak_hold": self.peak_hold,
                "settled_after": self.settled_at, "ticks": tick.index, "stiffness": self.stiffness,
                "stiffness_learned": self.learned, "stiffness_overshoot": self.overshoot_stiffness,
                "moved": float(tick.p @ self.u), "samples": len(self.collected)}

    def evidence(self, tick: Tick) -> dict[str, Any]:
        f = self._pressing(tick)
        lost = f < self.min_force
        return {**super().evidence(tick), **self._data(tick, f),
                "note": ("the contact was lost: the force stayed below the least a contact point needs" if lost else
                         f"the force did not settle within the tolerance (with a stiffness of {self.stiffness:.3g}"
                         f" N/m from {self.prior_stiffness:.3g} assumed: motions.approach.contact_stiffness may be"
                         " far off)")}
