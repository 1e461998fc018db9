"""Step 2 of the grasp, alignment (thesis 5.3): identify the contact point from static readings at contact,
relieve the contact force, then rotate about the contact point until the finger bottoms lie flush, each of the
tool's X and Y rotations stopping on its own torque threshold (rotational position accommodation, 4.3)."""

from __future__ import annotations

import math

import numpy as np

from ftgrasp.control.rotational import RotationalAccommodation
from ftgrasp.sensing.contact import estimate_contact, surface_from_settings
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import StepResult, approach_motions


def level(session: Session) -> list[StepResult]:
    """Bias, approach to contact, identify the contact point, relieve, and rotate about the point until level."""
    p = session.profile
    m, period = p.motions, p.loop.period
    forward, back = approach_motions(p)
    session.take_bias()
    contact = session.run(forward)
    results = [StepResult("approach", contact.ok, contact.reason, dict(contact.data))]
    if not contact.ok:
        return results

    # The contact point from many static samples at contact (not one reading), in the tool frame S.
    samples: list[np.ndarray] = []
    session.run(Hold(m.level.samples), on_sample=lambda w, f: samples.append(session.pipeline.tool.copy()))
    estimate = estimate_contact(np.array(samples[2:]), surface_from_settings(p.tool.surface),
                                min_force=m.level.min_force)
    evidence = {"point_mm": [round(float(v) * 1e3, 3) for v in estimate.point], "std_mm": estimate.std_mm,
                "samples": estimate.n_samples}
    reason = "point contact"
    if not estimate.ok:
        # A line or plane contact cannot give a point (thesis 5.3.1); what it gives is its centre of pressure,
        # and a couple about the normal (friction twisting the edge). If no torque about X or Y is left beyond
        # the levelling threshold, the fingers already lie flush. If there is, the contact is a line (an edge of
        # the plate): turning about the normal to its centre of pressure turns about that edge, which levels it.
        torque = np.mean(np.array(samples[2:]), axis=0)[3:5]
        evidence["torque_xy_Nm"] = [round(float(v), 4) for v in torque]
        twisted = (estimate.reason or "").startswith("couple")
        if twisted and bool(np.all(np.abs(torque) < m.level.torque_threshold)):
            results.append(StepResult("identify", True, "plane contact: already flush", evidence))
            results.append(StepResult("level", True, "already flush", {"torque_xy_Nm": evidence["torque_xy_Nm"]}))
            return results
        if not twisted:
            results.append(StepResult("identify", False, estimate.reason or "no contact point", evidence))
            return results
        reason = "line contact: turning about its centre of pressure"
    results.append(StepResult("identify", True, reason, evidence))
    if math.hypot(float(estimate.point[0]), float(estimate.point[1])) < 1e-3:
        results.append(StepResult("level", True, "already level", {"note": "contact at the tool centre"}))
        return results

    relief = session.run(back)
    results.append(StepResult("relieve", relief.ok, relief.reason, dict(relief.data)))
    if not relief.ok:
        return results
    turn = session.run(RotationalAccommodation.from_settings(m.level, period, point=tuple(estimate.point)))
    results.append(StepResult("level", turn.ok, turn.reason, dict(turn.data)))
    return results


def residual_tilt_deg(session: Session) -> float | None:
    """On a simulated cell that knows the fixture: the angle (deg) between the finger bottoms and its top."""
    sim = session.context.simulation
    truth = getattr(sim, "ground_truth", None)
    if not callable(truth):
        return None
    gt = truth()
    if "top_normal" not in gt or "tool_pose" not in gt:
        return None
    z_tool = np.asarray(gt["tool_pose"])[:3, 2]
    normal = np.asarray(gt["top_normal"])
    return math.degrees(math.acos(max(-1.0, min(1.0, float(-z_tool @ normal)))))
