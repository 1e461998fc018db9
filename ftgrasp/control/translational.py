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

Speed schedule (``schedule``, `ApproachSchedule`; ftgrasp's, not the thesis's). The thesis moved at one speed
from the start to the contact. With a schedule the nominal increment is no longer fixed: the tool moves at
``free_speed`` while the part cannot be near (short of ``slow_from``, the near edge of the band the fixture's
position is known within), slows at ``deceleration`` on the way to that edge, and crosses the band at the contact
speed `ftgrasp.control.contact.ContactBudget.speed` picks for the peak budget from what the motion has measured
on the way: the sensor samples' age, the filtering's ramp lag it is told (``filter_delay``), the arm's following
lag (the setpoint's lead over the measured tool, over the speed), the detector's threshold and the stiffness.
A ``detector`` (`ContactDetector`) declares contact on a significant rise of the force along u before the level
threshold. The contact's evidence gives the speed, the delays, the stiffness and the predicted peak.

Buffers: the arrays in the returned `Step` belong to the motion and are rewritten on the next call; copy them
to keep them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ftgrasp.control.base import Array, Finished, Motion, Step, Tick, fraction, positive, unit_vector
from ftgrasp.control.contact import ContactBudget, ContactDetector

if TYPE_CHECKING:
    from ftgrasp.profile import ApproachSettings

__all__ = ["ApproachSchedule", "TranslationalAccommodation"]


#: How long (s) at the free speed the brake ends short of the band (`TranslationalAccommodation._scheduled_speed`).
BRAKE_MARGIN = 0.05


@dataclass(frozen=True)
class ApproachSchedule:
    """Where and how fast to approach (see the module docstring): ``free_speed`` (m/s) short of ``slow_from`` (m
    along u from the start), slowing at ``deceleration`` (m/s²) to the contact speed the ``budget`` picks; the
    sensor's filtering adds ``filter_delay`` (s) to the measured sample age; ``arm_lag`` (s) is the arm's
    following lag assumed until the motion has measured its own; ``sensing_delay`` (s), when given, replaces the
    measured age and the filter delay."""

    free_speed: float
    slow_from: float
    deceleration: float
    budget: ContactBudget
    filter_delay: float = 0.0
    arm_lag: float = 0.0
    sensing_delay: float | None = None
    #: How long (s) the arm runs on at its speed after the brake (its servo's response): the part of its motion
    #: the brake cannot take back.
    run_on: float = 0.0
    #: The thesis's law under the same bookkeeping: ``free_speed`` all the way, nothing slowed (the evidence still
    #: gives the delays and the peak predicted for that speed).
    constant: bool = False

    def __post_init__(self) -> None:
        positive(self.free_speed, "free_speed")
        positive(self.deceleration, "deceleration")
        if not (math.isfinite(self.slow_from)):
            raise ValueError(f"slow_from must be finite, got {self.slow_from!r}")


class TranslationalAccommodation(Motion):
    """Approach along ``direction`` u at ``increment`` ΔP (m per tick) until the contact force along u
    reaches ``force_threshold`` F_thr (N, > 0), or ``max_distance`` (m) is travelled without contact
    (within ``position_tolerance``, m). See the module docstring for the law and its signs."""

    name = "approach"

    def __init__(self, direction: ArrayLike, increment: float, force_threshold: float, max_distance: float,
                 position_tolerance: float, max_ticks: int, frame: Array | None = None, *,
                 stall_fraction: float = 0.0, max_lateral_force: float = math.inf,
                 lateral_key: str = "max_lateral_force", schedule: ApproachSchedule | None = None,
                 detector: ContactDetector | None = None, max_step: float = math.inf) -> None:
        super().__init__(max_ticks, frame)
        self.max_step = float(max_step)  # the most the brake steps back in one tick (m): limits.max_speed × period
        self.schedule = schedule
        self.detector = detector
        self.wants_measured = schedule is not None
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
        self.speed = self.increment                      # the nominal increment of the latest tick (m)
        self.peak = 0.0                                  # the largest pressing force from the contact on (N)
        self._age_sum = 0.0
        self._age_n = 0
        self._age_now = math.nan  # the newest sample's age (s)
        self._lead: float | None = None  # the setpoint's lead on the measured tool along u (m), smoothed
        self._last_along: float | None = None
        self._tool_speed: float | None = None
        self._cruise: tuple[float, float] | None = None  # (free speed, its steady lead)
        self._brake: tuple[float, float, float, float] | None = None  # braking from it (see _observe)
        self._stop_lag: float | None = None  # the overtravel per unit of speed braking showed (s)
        self._pending: Finished | None = None  # the contact, ended after the braking tick
        self._brake_left = 0.0  # what is left of the brake's step back (m)
        self._at_contact: dict[str, float] | None = None
        self._prev_speed = 0.0
        self._steady = 0
        self.contact_speed: float | None = None          # the band's speed (m/s) once the schedule has chosen it

    @classmethod
    def from_settings(cls, settings: ApproachSettings, period: float, frame: Array | None = None, *,
                      stall_fraction: float = 0.0, schedule: ApproachSchedule | None = None,
                      detector: ContactDetector | None = None, max_step: float = math.inf
                      ) -> TranslationalAccommodation:
        """From the profile's ``motions.approach``: ΔP = speed × period."""
        return cls(settings.direction, settings.speed * positive(period, "period"), settings.force_threshold,
                   settings.max_distance, settings.position_tolerance, settings.max_ticks, frame,
                   stall_fraction=stall_fraction, max_lateral_force=settings.max_lateral_force,
                   lateral_key="motions.approach.max_lateral_force", schedule=schedule, detector=detector,
                   max_step=max_step)

    @property
    def f_init(self) -> Array:
        """The force (3,) the approach started from: its contact forces are measured from it."""
        return np.array(self._f_init, dtype=float)

    # --- what the schedule measures on the way ---------------------------------------------------------
    @property
    def sample_age(self) -> float:
        """The mean age of the samples so far (s; 0 before any)."""
        return self._age_sum / self._age_n if self._age_n else 0.0

    @property
    def arm(self) -> tuple[float, float]:
        """The arm's part of the peak as (lag τ_a s, offset c m): how far the tool goes on once the setpoint
        stands still. τ_a is the overtravel per unit of speed the arm showed when the approach braked from its
        free speed (the servo's stored lag: a tool that runs ahead of its setpoint after braking will run into
        the part by as much after a stop); before any braking, the schedule's ``arm_lag``. c is |the setpoint's
        lead on the measured tool along u| now, smoothed over a few ticks (a servo still unwinding)."""
        lag = self._stop_lag if self._stop_lag is not None else (self.schedule.arm_lag if self.schedule else 0.0)
        return lag, abs(self._lead) if self._lead is not None else 0.0

    def delays(self) -> dict[str, float]:
        """What the contact speed is chosen from: the samples' ``age`` (s; measured, or ``sensing_delay``), the
        ``filter`` ramp lag (s), the arm's ``stop_lag`` (s) and ``lead`` (m, `arm`), its ``run_on`` after a brake
        (s), and the ``period`` (s)."""
        sch = self.schedule
        if sch is None:
            return {}
        lag, lead = self.arm
        age, filt = ((sch.sensing_delay, 0.0) if sch.sensing_delay is not None
                     else (self.sample_age, sch.filter_delay))
        return {"age": age, "filter": filt, "stop_lag": lag, "lead": lead, "run_on": sch.run_on,
                "period": sch.budget.period}

    def _arm_terms(self, speed: float, d: dict[str, float]) -> tuple[float, float]:
        """The arm's (lag s, offset m) in the peak: braking, only its run-on and whatever lead the brake does not
        cover (a servo unwinding by more than its stop lag × the speed); without a brake, its stop lag and lead."""
        if self._brakes:
            return d["run_on"], max(0.0, d["lead"] - d["stop_lag"] * speed)
        return d["stop_lag"], d["lead"]

    def detect_force(self) -> float:
        """The force (N) at which contact would be declared now: the detector's threshold, else the level's."""
        if self.detector is not None and self.detector.ready:
            return min(self.force_threshold, self.detector.threshold)
        return self.force_threshold

    def predicted_peak(self, speed: float, phase: float = 0.5, stiffness: float | None = None,
                       seen: float | None = None, delays: dict[str, float] | None = None) -> float:
        """The peak (N) `ContactBudget.peak` predicts for a contact now at ``speed``: a priori (the force it would
        be declared at, ``phase`` of a tick), or from the force ``seen`` when it was declared (the tick's phase is
        then in it). With a braking schedule the arm's stop lag is taken back by the brake, only its lead
        remains."""
        assert self.schedule is not None
        d = self.delays() if delays is None else delays
        lag, offset = self._arm_terms(speed, d)
        if seen is not None:  # the force read when contact was declared, by a sample of that tick's own age
            return self.schedule.budget.peak(speed, max(seen, 0.0), d.get("seen_age", d["age"]), d["filter"], lag,
                                             offset, 0.0, stiffness)
        return self.schedule.budget.peak(speed, d.get("detect_force", self.detect_force()), d["age"], d["filter"],
                                         lag, offset, phase, stiffness)

    @property
    def at_contact(self) -> dict[str, float] | None:
        """What the contact was predicted from, as it stood when contact was declared (`delays`, with
        ``detect_force``, ``speed`` and ``seen``, the force read then); None before."""
        return self._at_contact

    @property
    def _brakes(self) -> bool:
        return self.schedule is not None and not self.schedule.constant

    def _observe(self, tick: Tick) -> None:
        self._age_now = tick.sample_age
        if tick.new_sample and math.isfinite(tick.sample_age) and tick.sample_age >= 0.0:
            self._age_sum += tick.sample_age
            self._age_n += 1
        if tick.p_measured is None:
            return
        ux, uy, uz = self._u
        along = tick.p_measured[0] * ux + tick.p_measured[1] * uy + tick.p_measured[2] * uz
        if self._last_along is not None and tick.dt > 0.0:
            self._tool_speed = (along - self._last_along) / tick.dt  # the tool's own speed along u (m/s)
        self._last_along = along
        lead = ((tick.p[0] - tick.p_measured[0]) * ux + (tick.p[1] - tick.p_measured[1]) * uy
                + (tick.p[2] - tick.p_measured[2]) * uz)
        if not math.isfinite(lead):
            return
        self._lead = lead if self._lead is None else self._lead + 0.5 * (lead - self._lead)
        v = self._prev_speed
        if self._brake is None:
            if self._steady >= 5 and self.schedule is not None and v >= 0.9 * self.schedule.free_speed:
                self._cruise = (v, lead)  # the lead at the free speed, steady
            elif self._cruise is not None and v < 0.9 * self._cruise[0]:
                self._brake = (*self._cruise, lead, v)  # braking: (speed, lead before, least lead, least speed)
        else:
            v0, lead0, least, slowest = self._brake
            least, slowest = min(least, lead), min(slowest, v)
            self._brake = (v0, lead0, least, slowest)
            if v0 > slowest:
                self._stop_lag = max(self._stop_lag or 0.0, (lead0 - least) / (v0 - slowest))

    def _scheduled_speed(self, dist: float) -> float:
        """The speed (m/s) for this tick: free, slowing toward the band, or the budget's contact speed."""
        sch = self.schedule
        assert sch is not None
        if sch.constant:
            self.contact_speed = sch.free_speed
            return sch.free_speed
        d = self.delays()
        lag, offset = self._arm_terms(self._prev_speed, d)
        contact = sch.budget.speed(self.detect_force(), d["age"], d["filter"], lag, offset)
        ahead = sch.slow_from - dist
        if ahead <= 0.0:
            self.contact_speed = contact
            return contact
        # the brake ends BRAKE_MARGIN of free travel short of the band: an arm braking from the free speed runs on
        # ahead of its setpoint (the twin's by 0.2-0.5 mm from 20 mm/s)
        ahead = max(0.0, ahead - BRAKE_MARGIN * sch.free_speed)
        return min(sch.free_speed, math.sqrt(contact * contact + 2.0 * sch.deceleration * ahead))

    def _contact_evidence(self) -> dict[str, Any]:
        sch = self.schedule
        if sch is None:
            return {}
        d = self.delays()
        v = self._prev_speed
        self._at_contact = {**d, "detect_force": self.detect_force(), "speed": v, "seen": -self.delta_force,
                            "seen_age": self._age_now if math.isfinite(self._age_now) else d["age"]}
        return {"speed_at_contact": v, "tool_speed_at_contact": self._tool_speed, "contact_speed": self.contact_speed,
                "predicted_peak": self.predicted_peak(v, 0.5), "predicted_peak_worst": self.predicted_peak(v, 1.0),
                "predicted_peak_at_contact": self.predicted_peak(v, seen=-self.delta_force),
                "budget_met": bool(self.predicted_peak(v, 1.0) <= sch.budget.peak_force * (1.0 + 1e-3)),
                "detect_force": self.detect_force(), "peak_budget": sch.budget.peak_force,
                "stiffness": sch.budget.stiffness, "stiffness_source": sch.budget.stiffness_source,
                "delays_ms": {"sample_age": round(d["age"] * 1e3, 3), "filter": round(d["filter"] * 1e3, 3),
                              "stop_lag": round(d["stop_lag"] * 1e3, 3), "run_on": round(d["run_on"] * 1e3, 3),
                              "period": round(d["period"] * 1e3, 3)},
                "arm_lead_mm": round(d["lead"] * 1e3, 4)}

    def _contact(self, end: Finished) -> Step | Finished:
        """Contact: with a budget schedule, brake first — step the setpoint back by the overtravel the arm is
        expected to add (its stop lag × the speed), in one tick or, beyond ``max_step``, in as few as it takes,
        then the contact's `Finished` on the tick after."""
        self.peak = max(self.peak, -float(end.data.get("delta_force", 0.0)))  # the contact's, not free-space noise
        sch = self.schedule
        if sch is None or sch.constant:
            return end
        back = self.arm[0] * self._prev_speed
        if back <= 0.0:
            return end
        end.data["brake"] = back
        self._pending = end
        self._brake_left = back
        return self._brake_step()

    def _brake_step(self) -> Step:
        step = min(self._brake_left, self.max_step)
        self._brake_left -= step
        if self._brake_left < 1e-12:
            self._brake_left = 0.0
        ux, uy, uz = self._u
        self._dp[:] = (-step * ux, -step * uy, -step * uz)
        self._dr[:] = (0.0, 0.0, 0.0)
        return self._out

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
        if self._pending is not None:  # braking after the contact: part of the contact's transient
            self.peak = max(self.peak, -dF)
        px, py, pz = tick.p.tolist()
        dist = math.sqrt(px * px + py * py + pz * pz)
        if self.schedule is not None:
            self._observe(tick)
        if lateral >= self.max_lateral_force and lateral >= -dF:  # leaning more than 45°: not the part ahead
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
        if self._pending is not None:
            if self._brake_left > 0.0:
                return self._brake_step()
            return self._pending
        if dF <= -self.force_threshold or dF <= self._slow_limit:
            return self._contact(Finished("contact", True, _ended(w, dF, lateral, dist, tick.index, [px, py, pz],
                                                                  detected_by="level", **self._contact_evidence())))
        if self.detector is not None:
            threshold = self.detector.threshold
            if self.detector.update(-dF, tick.new_sample):
                if lateral >= -dF:  # more than 45° off the approach: a face met sideways, not the part ahead
                    return Finished(
                        f"lateral force {lateral:.1f} N across the approach against {-dF:.1f} N along it when the"
                        " force rose (a face met sideways, not a contact ahead)", False,
                        _ended(w, dF, lateral, dist, tick.index, [px, py, pz], failure="lateral",
                               limit=self.max_lateral_force, detected_by="force rise"))
                return self._contact(Finished("contact", True, _ended(
                    w, dF, lateral, dist, tick.index, [px, py, pz], detected_by="force rise",
                    rise=self.detector.rise, rise_threshold=threshold, **self._contact_evidence())))
        remaining = self.max_distance - dist
        if remaining < self.position_tolerance:
            return Finished("no contact", False, {"distance": dist, "delta_force": dF, "ticks": tick.index,
                                                  "wrench": w, "p": [px, py, pz]})
        if self.schedule is not None:
            v = self._scheduled_speed(dist)
            self._steady = self._steady + 1 if abs(v - self._prev_speed) <= 0.02 * v else 0
            self._prev_speed = v
            self.drive = v * tick.dt
            self.gain = self.drive / self.force_threshold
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
