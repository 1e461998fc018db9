"""Step 1 of the grasp, the approach (thesis 5.2): bias at rest, translational position accommodation along
the finger Z axis until contact, then backdrive to relieve the contact force (appendix: FOR_DRIVE_MODE then
BACKDRIVE_MODE).

The approach and the backdrive watch the whole wrench (a force across the approach or a pull along it is a
named failure, ``data["failure"]``). No step leaves the tool pressing: an approach that failed on a force is
followed by the relieve step, and a relieve whose backdrive ends without relief (its tick budget or distance)
backs the tool off with a position move (`BackOff`) until the force is below the relieve threshold, and is
reported failed with the force before and after and the distance backed off."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftgrasp.control.backdrive import Backdrive, BackOff
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.profile import Profile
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


def finished(session: Session, step: str, ok: bool, reason: str, evidence: dict[str, Any] | None = None) -> StepResult:
    """The result of a step that has just ended, recorded on the session (`Session.steps`) as it ends: a fault
    later in the sequence then still reports every step finished before it, with its evidence."""
    result = StepResult(step, ok, reason, evidence if evidence is not None else {})
    session.record_step(result)
    return result


def approach_motions(profile: Profile) -> tuple[TranslationalAccommodation, Backdrive]:
    """The approach and the backdrive of ``profile``, built together before either runs: a parameter a law
    refuses must not stop a sequence half-way, with the tool pressing on the part. The backdrive's pull limit is
    the approach's contact threshold (a pull as large as a contact is the part holding the tool)."""
    m, period = profile.motions, profile.loop.period
    forward = TranslationalAccommodation.from_settings(m.approach, period, stall_fraction=m.approach.stall_fraction)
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


def approach(session: Session, relieve: bool = True) -> list[StepResult]:
    """Bias, approach until contact, and (``relieve``) back off until the contact force has relieved. An approach
    that failed on a force (across the approach or a pull) is relieved as well: it ended pressing on something."""
    forward, back = approach_motions(session.profile)
    session.take_bias()
    contact = session.run(forward)
    results = [finished(session, "approach", contact.ok, contact.reason, dict(contact.data))]
    if not contact.ok and contact.data.get("failure") == "lateral":
        results.append(relieve_contact(session, back))
        return results
    if not contact.ok or not relieve:
        return results
    results.append(relieve_contact(session, back))
    return results
