"""Step 2 of the grasp, alignment (thesis 5.3): identify the contact point from static readings at contact,
relieve the contact force, rotate about the contact point until the far side is down — each of the tool's X
and Y rotations stopping on its own torque threshold (rotational position accommodation, 4.3) — and then
settle the face flush.

Why a settle stage (the thesis's steps end at the thresholds). The threshold stop is a stop on torque, and the
torque is made by pressing the far side *into* the fixture: an axis stops only once the contact has been
turned past flush by T_thr / K, K the rotational stiffness of contact and arm about the pivot. On the twin's
block (200 N/mm flat-face contact, the plate 60 mm wide, the PUMA's wrist compliance) K about the tool's X axis
is a few hundred N·m/rad, so the thesis's 1.766 N·m left 0.1-0.15° after a corner contact (the far side a
plate's width away) and up to 0.6° after a line contact: when an edge of the plate lands (a tilt about one
axis), its centre of pressure lies near the middle of the edge, the axis u = ẑ × ĉ is almost along the edge,
and once the main axis has stopped the other keeps turning alone at ΔR·|u| about a point a few cm from the
long edge until it has pressed 1.766 N·m out of it (measured: ~160 N·m/rad, 0.58° past flush). Lowering the
threshold would only shrink that in proportion, and stop on the torque noise sooner.

The settle stage (`FlushAccommodation`) uses the other thing a flush face tells: with the fixture's top under
the whole face, a flush, evenly pressed face carries its load with its centre of pressure at the face centre,
so the contact's torque about the centre is zero, and any tilt left shows as a torque about the centre of the
sign of the side that presses harder. So it turns about the face centre by K·(t_x, t_y) — the accommodation
gain of the first stage, K = ΔR / T_thr, capped at ΔR per tick — while keeping the contact: it presses along
the approach direction when the force falls below the relieve force |BACK_THRESHOLD| (the approach's gain
ΔP / F_thr, capped at ΔP) and backs off only beyond the approach's F_thr — and ends when the torques about X
and Y, averaged over ``motions.level.flush_window`` ticks, are both within ``flush_band`` × T_thr (1/16) of
zero with contact kept. Its fixed
point is the flush face whatever the contact stiffness; the band only sets how close (about 0.03° about X on
the twin's block). A plane contact found at the identification (no torque beyond T_thr) goes straight to it,
so a slightly tilted face is settled too instead of being declared flush (or, when friction's couple did not
show, taken for a point a millimetre off the centre and turned about). On the lug the two feet straddle the
centre and the settle stage holds there too (`FlushAccommodation` on a surface smaller than the face).

A line contact cannot give a point (5.3.1): what it gives is its centre of pressure, and it shows either as a
couple about the force axis (friction twisting the edge) or as a centre of pressure that moves while the load
settles along the edge. Turning about the normal to that centre of pressure turns about the edge and levels
it; the other tilt, which the line cannot show, is left to the settle stage.

Gravity: with compensation off the bias taken at the start stays in the readings after the tool has turned,
so the contact's torque carries the change of the payload's moment m·g × c; the settle stage then balances the
contact against it and leaves a tilt of about that torque over the contact's rotational stiffness. The twin's
1 kg tool, its centre of mass 72 mm above the face, makes 0.11 N·m at 8.9° (the size of the band: 0.06°
left at worst against 0.04° compensated); a 2 kg gripper 122 mm above it makes 0.39 N·m (0.14° against 0.04°;
`bench/level_residual.py`). The pivot of the first stage does not drift with it: the contact point is
identified before anything turns, while the bias still holds, and the turn is a position-controlled rotation
about that fixed frame; what the bias error moves is where the readings put the contact (by Δt / F_n, some
millimetres at these forces) and when each axis reaches its threshold.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ftgrasp.control.rotational import FlushAccommodation, RotationalAccommodation
from ftgrasp.sensing.contact import estimate_contact, surface_from_settings
from ftgrasp.session import Session
from ftgrasp.strategy.approach import StepResult, approach_motions, finished, hold_contact, relieve_contact

#: The event `level` records when the held samples have identified the contact (whatever the estimate said).
CONTACT_IDENTIFIED = "contact identified"


def lean_deg(force: np.ndarray, surface: object) -> float:
    """How far the force on the tool leans from the face's inward normal (deg): 0 pressing straight on the face,
    90 along it; a contact on the face leans at most its friction angle."""
    normal = np.asarray(getattr(surface, "normal", (0.0, 0.0, 1.0)), dtype=float)
    f_n = -float(force @ normal)
    f_t = float(np.linalg.norm(force + f_n * normal))
    return math.degrees(math.atan2(f_t, f_n))


def flush_motion(session: Session) -> FlushAccommodation:
    """The settle stage for ``session``'s profile: about the tool face's centre, from the levelling,
    approach and relieve parameters (see the module docstring)."""
    p = session.profile
    m, period = p.motions, p.loop.period
    surface = surface_from_settings(p.tool.surface)
    centre = np.asarray(getattr(surface, "point", np.zeros(3)), dtype=float)
    frame = np.eye(4)
    frame[:3, 3] = centre
    lv, ap = m.level, m.approach
    return FlushAccommodation.from_settings(
        lv, period, band=lv.flush_band * lv.torque_threshold, settle_ticks=lv.flush_window,
        hold_force=max(abs(m.backdrive.force_threshold), 2.0 * lv.min_force),
        force_gain=ap.speed * period / ap.force_threshold, force_increment=ap.speed * period,
        max_force=ap.force_threshold, direction=ap.direction, frame=frame)


def level(session: Session, after_contact: Callable[[Session], StepResult | None] | None = None) -> list[StepResult]:
    """Bias, approach to contact, identify the contact point, relieve, rotate about the point until the far side
    is down, and settle the face flush. Steps: approach, identify, relieve, turn (when the contact is a point
    or a line off the centre), level.

    ``after_contact(session)``, when given, runs right after the approach has met the part: a failed result it
    returns ends the sequence there, before anything turns (the grasp checks where the contact was, 3.3)."""
    p = session.profile
    m, period = p.motions, p.loop.period
    forward, back = approach_motions(p, session)
    settle = flush_motion(session)  # built before anything moves: a refused parameter must not stop half-way
    session.take_bias()
    contact = session.run(forward)
    hold = None
    if contact.ok:
        # The contact held at the hold's force, not pushed on toward a setpoint inside the part; the samples for
        # the contact point are the ones the hold collects once settled.
        step, hold, held = hold_contact(session, forward, contact, m.level.samples)
        results = [step]
        if not held.ok:
            results.append(relieve_contact(session, back))
            return results
    else:
        results = [finished(session, "approach", contact.ok, contact.reason, dict(contact.data))]
    if not contact.ok and contact.data.get("failure") == "lateral":  # it ended pressing on a face: back off
        results.append(relieve_contact(session, back))
        return results
    if contact.ok and after_contact is not None:
        checked = after_contact(session)
        if checked is not None:
            results.append(checked)
            if not checked.ok:  # back off first: the tool must not be left pressing on the part
                results.append(relieve_contact(session, back))
                return results
    if not contact.ok or hold is None:
        return results

    # The contact point from many static samples at contact (not one reading), in the tool frame S: the hold's,
    # taken once its force had settled (the hold's frame is S).
    held = np.array(hold.collected)
    surface = surface_from_settings(p.tool.surface)
    estimate = estimate_contact(held, surface, min_force=m.level.min_force, max_friction=m.level.max_friction)
    torque = np.mean(held, axis=0)[3:5]
    force = np.mean(held, axis=0)[:3]
    # std_mm: the point's accuracy (repeatability and the model-consistency term together, ContactEstimate)
    evidence = {"point_mm": [round(float(v) * 1e3, 3) for v in estimate.point], "std_mm": estimate.std_mm,
                "repeatability_mm": estimate.repeatability_mm, "model_mm": estimate.model_mm,
                "samples": estimate.n_samples, "torque_xy_Nm": [round(float(v), 4) for v in torque],
                "lean_deg": round(lean_deg(force, surface), 2)}
    session.note(CONTACT_IDENTIFIED, contact=estimate.kind.value, ok=estimate.ok, point_mm=evidence["point_mm"])
    line = estimate.kind.line
    if not estimate.ok and not (line and bool(np.all(np.isfinite(estimate.point)))):
        results.append(finished(session, "identify", False, estimate.reason or "no contact point", evidence))
        results.append(relieve_contact(session, back))  # the tool must not be left pressing on the part
        return results
    turn = None
    if bool(np.all(np.abs(torque) < m.level.torque_threshold)):
        # No torque about X or Y beyond the levelling threshold: the face touches (nearly) flush, a plane
        # contact, or a point at the centre; there is nothing for the first stage to turn, the settle stage
        # takes what tilt is left.
        reason = "plane contact: no turn needed" if line else "contact near the centre: no turn needed"
    elif math.hypot(float(estimate.point[0]), float(estimate.point[1])) < 1e-3:
        reason = "contact at the tool centre: no turn axis"
    else:
        reason = "line contact: turning about its centre of pressure" if line else "point contact"
        turn = RotationalAccommodation.from_settings(m.level, period, point=tuple(estimate.point),
                                                     stall_fraction=m.level.turn_stall)
    if line:
        evidence["contact"] = estimate.kind.value
    results.append(finished(session, "identify", True, reason, evidence))

    results.append(relieve_contact(session, back))
    if not results[-1].ok:
        return results
    if turn is not None:
        turned = session.run(turn)
        results.append(finished(session, "turn", turned.ok, turned.reason, dict(turned.data)))
        if not turned.ok:
            return results
    flush = session.run(settle)
    results.append(finished(session, "level", flush.ok, flush.reason, dict(flush.data)))
    return results
