"""Step 1 of the grasp, the approach (thesis 5.2): bias at rest, translational position accommodation along
the finger Z axis until contact, then backdrive to relieve the contact force (appendix: FOR_DRIVE_MODE then
BACKDRIVE_MODE).

The approach and the backdrive watch the whole wrench (a force across the approach or a pull along it is a
named failure, ``data["failure"]``). No step leaves the tool pressing: an approach that failed on a force is
followed by the relieve step, and a relieve whose backdrive ends without relief (its tick budget or distance)
backs the tool off with a position move (`BackOff`) until the force is below the relieve threshold, and is
reported failed with the force before and after and the distance backed off."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftgrasp.control.backdrive import Backdrive, BackOff
from ftgrasp.control.contact import ContactBudget, ContactDetector, ContactHold
from ftgrasp.control.translational import ApproachSchedule, TranslationalAccommodation
from ftgrasp.profile import Profile
from ftgrasp.sensing.filters import make_filter
from ftgrasp.session import Session


@dataclass
class StepResult:
    """The typed result of one strategy step: ``ok``, a ``reason`` word and the measured ``evidence``."""

    step: str
    ok: bool
    reason: str
    evidence: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"step": self.step, "ok": self.ok, "reason": self.reason, "evidence": self.evidence}


#: The step that ends a retry's re-positioning (`ftgrasp.strategy.grasp.recover`): an attempt starts after it.
RETRY_END = "re-position"
#: The step that opens fingers held off the seat to close them again (``strategy.recloses``): a close starts
#: after it.
RECLOSE = "open to close again"


def final_attempt(steps: list[StepResult]) -> list[StepResult]:
    """The steps of the last attempt of a sequence that may have retried or closed again (those after the last
    re-position or re-opening): what decides whether it succeeded; earlier failures are what the retries and
    re-closes answered."""
    last = max((i for i, s in enumerate(steps) if s.step in (RETRY_END, RECLOSE) and s.ok), default=-1)
    return steps[last + 1:]


def finished(session: Session, step: str, ok: bool, reason: str, evidence: dict[str, Any] | None = None) -> StepResult:
    """The result of a step that has just ended, recorded on the session (`Session.steps`) as it ends: a fault
    later in the sequence then still reports every step finished before it, with its evidence."""
    result = StepResult(step, ok, reason, evidence if evidence is not None else {})
    session.record_step(result)
    return result


def ramp_lag(profile: Profile) -> float:
    """The ramp lag (s) of the profile's own wrench filter (`ftgrasp.sensing.filters.make_filter`): how far behind
    a steadily rising force its output falls, measured by feeding it a ramp (0 without a filter)."""
    period = profile.loop.period
    f = make_filter(profile.filter, period)
    if f is None:
        return 0.0
    out = np.zeros(6)
    n = 400
    for k in range(n):
        f.update(np.full(6, float(k)), out)
    return max(0.0, float(n - 1 - out[2])) * period


def band_start(profile: Profile) -> float:
    """How far along the approach the part may first be met (m): ``strategy.approach_height`` less the Z
    tolerance and what a tilt within the X and Y tolerances adds out at ``strategy.contact_reach`` (the allowance
    `ftgrasp.strategy.grasp.check_height` gives)."""
    s = profile.strategy
    tol = s.tolerances
    rx, ry = s.contact_reach
    return float(s.approach_height - tol.dz - rx * math.sin(tol.ry) - ry * math.sin(tol.rx))


def approach_schedule(profile: Profile, session: Session | None = None) -> ApproachSchedule:
    """The approach's speed schedule (`ApproachSchedule`): the profile's ``motions.approach``, the band from the
    strategy (`band_start`), the sensor's declared filtering and the profile's own (`ramp_lag`), and the contact
    stiffness a hold of this ``session`` has measured when ``motions.hold.learn_stiffness`` (else the profile's)."""
    a, period = profile.motions.approach, profile.loop.period
    stiffness, source = a.contact_stiffness, "profile"
    if session is not None and session.contact_stiffness is not None and profile.motions.hold.learn_stiffness:
        stiffness, source = session.contact_stiffness, "learned"
    peak = a.peak_force if a.peak_force is not None else PEAK_RATIO * a.force_threshold
    budget = ContactBudget(peak, stiffness, period, min(a.min_speed, a.speed), a.speed, stiffness_source=source,
                           damping=a.contact_damping)
    declared = float(getattr(session.ft, "filter_delay", 0.0)) if session is not None else 0.0
    constant = a.schedule == "constant"
    return ApproachSchedule(a.speed if constant else a.free_speed, band_start(profile),
                            profile.motions.move.acceleration, budget, filter_delay=declared + ramp_lag(profile),
                            arm_lag=a.arm_lag, sensing_delay=a.sensing_delay, constant=constant, run_on=a.run_on)


#: The peak budget when ``motions.approach.peak_force`` is null, as a multiple of the contact threshold.
PEAK_RATIO = 1.75


def approach_motions(profile: Profile, session: Session | None = None) -> tuple[TranslationalAccommodation, Backdrive]:
    """The approach and the backdrive of ``profile``, built together before either runs: a parameter a law
    refuses must not stop a sequence half-way, with the tool pressing on the part. The backdrive's pull limit is
    the approach's contact threshold (a pull as large as a contact is the part holding the tool). The approach
    has its schedule (`approach_schedule`) and, with ``motions.approach.rate_detection``, a force-rise detector."""
    m, period = profile.motions, profile.loop.period
    a = m.approach
    detector = (ContactDetector(a.rate_sigmas, a.rate_floor, a.rate_window) if a.rate_detection else None)
    forward = TranslationalAccommodation.from_settings(a, period, stall_fraction=a.stall_fraction,
                                                       schedule=approach_schedule(profile, session),
                                                       detector=detector,
                                                       max_step=0.9 * profile.limits.max_speed * period)
    back = Backdrive.from_settings(m.backdrive, period, direction=m.approach.direction, reference_wrench=np.zeros(6),
                                   max_pull_force=m.approach.force_threshold)
    back_off_motion(profile)  # the relieve's fallback: refused here, before anything moves, if it would be
    return forward, back


def back_off_motion(profile: Profile) -> BackOff:
    """The relieve step's fallback: back along −approach by at most ``motions.backdrive.back_off_distance`` at
    ``motions.move``'s speed, until the force is at most |``motions.backdrive.force_threshold``|."""
    m = profile.motions
    return BackOff.from_settings(m.backdrive, m.move, profile.loop.period, m.approach.direction,
                                 reference_wrench=np.zeros(6))


def _force(wrench: Any) -> float:
    return float(np.linalg.norm(np.asarray(wrench, dtype=float)[:3]))


def relieve_contact(session: Session, back: Backdrive) -> StepResult:
    """The "relieve" step: backdrive along the approach until the contact force has relieved.

    A backdrive that ends without relief (its tick budget, its distance, a force across the approach), or
    relieved along the approach but still pressed sideways by more than |force_threshold| (a finger against a
    face), is followed by `back_off_motion`; the step then fails, its reason and evidence giving the force before
    and after and the distance backed off. A pull is not backed into further: that would only pull harder."""
    relief = session.run(back)
    data = dict(relief.data)
    limit = abs(session.profile.motions.backdrive.force_threshold)
    sideways = float(data.get("lateral_force", 0.0))
    if data.get("failure") == "pull" or (relief.ok and sideways <= limit):
        return finished(session, "relieve", relief.ok, relief.reason, data)
    before = _force(data["wrench"])
    backdriven = float(data.get("distance", 0.0))
    off = session.run(back_off_motion(session.profile))
    after = _force(off.data["wrench"])
    backed = float(off.data.get("distance", 0.0))
    ended = (f"relieved along the approach but still {sideways:.1f} N sideways" if relief.ok
             else f"ended on {relief.reason}")
    what = (f"the backdrive {ended}, {before:.1f} N after {backdriven * 1e3:.3f} mm;"
            f" backed off {backed * 1e3:.2f} mm more")
    if off.ok:
        reason = f"no relief: {what} to {after:.1f} N (at most {limit:.1f} N)"
    else:
        reason = (f"no relief: {what}, the whole motions.backdrive.back_off_distance, and the tool still presses"
                  f" {after:.1f} N (more than {limit:.1f} N)")
    evidence = {**data, "backdrive_reason": relief.reason, "force_before": before, "force_after": after,
                "backdrive_distance": backdriven, "back_off_distance": backed,
                "backed_off": backdriven + backed, "back_off_reason": off.reason, "wrench_after": off.data["wrench"]}
    return finished(session, "relieve", False, reason, evidence)


def contact_hold(session: Session, forward: TranslationalAccommodation, contact: Any, samples: int) -> ContactHold:
    """The force-regulated hold (`ContactHold`) after ``forward`` made ``contact``: at ``motions.hold.force`` (the
    approach's threshold when null), with the stiffness the approach assumed, waiting between its steps as long as
    the approach measured a force takes to show (its sensing and arm delays, twice the filtering for a whole
    window, and a tick to act), then collecting ``samples``."""
    p = session.profile
    m, period = p.motions, p.loop.period
    target = m.hold.force if m.hold.force is not None else m.approach.force_threshold
    d = forward.delays()
    # the arm's response: its stop lag (measured braking from the free speed), its following lag at the contact
    # speed (the thesis's law never brakes), its run-on, whichever is longest
    v = float(contact.data.get("speed_at_contact") or 0.0)
    following = d.get("lead", 0.0) / v if v > 0.0 else 0.0
    arm = max(d.get("stop_lag", 0.0), following, d.get("run_on", 0.0))
    show = d.get("age", 0.0) + 2.0 * d.get("filter", 0.0) + arm
    wait = 1 + math.ceil(show / period - 1e-9)
    stiffness = forward.schedule.budget.stiffness if forward.schedule is not None else m.approach.contact_stiffness
    return ContactHold(m.approach.direction, target, stiffness, wait, m.hold.tolerance * target, samples,
                       0.5 * p.limits.max_speed * period, math.ceil(m.hold.max_time / period) + samples + 1,
                       min_force=m.level.min_force, f_init=forward.f_init,
                       # the approach's limit until the force has come up to the target, then the backdrive's (a
                       # contact pressed at the threshold leans more: a foot on a tilted top's edge, 100 N)
                       max_lateral_force=m.backdrive.max_lateral_force,
                       lateral_key="motions.backdrive.max_lateral_force",
                       lean_force=m.approach.max_lateral_force, lean_key="motions.approach.max_lateral_force",
                       max_in_step=float(contact.data.get("speed_at_contact") or m.approach.speed) * period)


def hold_contact(session: Session, forward: TranslationalAccommodation, contact: Any,
                 samples: int) -> tuple[StepResult, ContactHold, Any]:
    """Run `contact_hold` after a contact; the approach's step is recorded with its peak (the approach's and the
    hold's until its first move: the contact's transient), what was predicted for it, and the hold's result. A
    stiffness the hold measured is kept on the session (`Session.contact_stiffness`) for later approaches."""
    hold = contact_hold(session, forward, contact, samples)
    held = session.run(hold)
    if hold.learned is not None and held.ok:
        # the stiffest a settled hold has measured in this session: a first foot on a part can be much softer than
        # both feet on it, and a later approach sized for the softer one would hit the stiffer one too fast
        session.contact_stiffness = max(hold.learned, session.contact_stiffness or 0.0)
    peak = max(forward.peak, hold.peak_stop)
    evidence = {**dict(contact.data), "peak_force": peak,
                "hold": {k: held.data.get(k) for k in ("force", "force_mean", "target", "peak_settle",
                                                         "peak_regulating", "peak_hold",
                                                         "settled_after",
                                                         "ticks", "stiffness", "stiffness_learned",
                                                         "stiffness_overshoot", "moved",
                                                         "samples")}}
    at = forward.at_contact
    if hold.learned is not None and at is not None:
        # the same prediction with the stiffness the hold measured: what the model says, the prior aside
        evidence["stiffness_measured"] = hold.learned
        evidence["predicted_peak_measured_stiffness"] = forward.predicted_peak(at["speed"], 0.5, hold.learned,
                                                                               delays=at)
        # and from the force read when contact was declared (the tick's phase is in it)
        evidence["predicted_peak_at_contact_measured_stiffness"] = forward.predicted_peak(
            at["speed"], stiffness=hold.learned, seen=at["seen"], delays=at)
    if held.ok:
        return finished(session, "approach", True, contact.reason, evidence), hold, held
    if held.data.get("failure") == "lateral":
        evidence.update(failure="lateral", lateral_force=held.data["lateral_force"])
        return finished(session, "approach", False, f"contact, then {held.reason}", evidence), hold, held
    reason = f"contact, then the hold did not settle: {held.data.get('note', held.reason)}"
    return finished(session, "approach", False, reason, evidence), hold, held


def approach(session: Session, relieve: bool = True) -> list[StepResult]:
    """Bias, approach until contact, hold the contact without pushing on (`hold_contact`), and (``relieve``)
    back off until the contact force has relieved. An approach that failed on a force (across the approach or a
    pull) is relieved as well: it ended pressing on something."""
    forward, back = approach_motions(session.profile, session)
    session.take_bias()
    contact = session.run(forward)
    if contact.ok:
        step, _, _ = hold_contact(session, forward, contact, 0)
        results = [step]
        if relieve or not step.ok:
            results.append(relieve_contact(session, back))
        return results
    results = [finished(session, "approach", contact.ok, contact.reason, dict(contact.data))]
    if contact.data.get("failure") == "lateral":
        results.append(relieve_contact(session, back))
    return results
