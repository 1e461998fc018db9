"""Step 1 of the grasp, the approach (thesis 5.2): bias at rest, translational position accommodation along
the finger Z axis until contact, then backdrive to relieve the contact force (appendix: FOR_DRIVE_MODE then
BACKDRIVE_MODE)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftgrasp.control.backdrive import Backdrive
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
    refuses must not stop a sequence half-way, with the tool pressing on the part."""
    m, period = profile.motions, profile.loop.period
    forward = TranslationalAccommodation.from_settings(m.approach, period, stall_fraction=m.approach.stall_fraction)
    back = Backdrive.from_settings(m.backdrive, period, direction=m.approach.direction, reference_wrench=np.zeros(6))
    return forward, back


def relieve_contact(session: Session, back: Backdrive) -> StepResult:
    """The "relieve" step: backdrive along the approach until the contact force has relieved."""
    relief = session.run(back)
    return finished(session, "relieve", relief.ok, relief.reason, dict(relief.data))


def approach(session: Session, relieve: bool = True) -> list[StepResult]:
    """Bias, approach until contact, and (``relieve``) back off until the contact force has relieved."""
    forward, back = approach_motions(session.profile)
    session.take_bias()
    contact = session.run(forward)
    results = [finished(session, "approach", contact.ok, contact.reason, dict(contact.data))]
    if not contact.ok or not relieve:
        return results
    results.append(relieve_contact(session, back))
    return results
