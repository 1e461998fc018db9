"""Steps 3 to 5 of the grasp (thesis 5.4, 3.3): inward finger motion, center, verify; and release.

`grasp` runs the whole sequence from the approach point: the fingers open, approach and level (`level`), then

- **check height** (3.3: "the position of the fingers must be checked after the approach motion"), right after
  the approach, before anything turns: the approach met the lug within ``strategy.tolerances.dz`` of where it
  should be (``strategy.approach_height`` below the start), plus what a lug tilted within ``rx``/``ry`` adds
  out at ``strategy.contact_reach`` (12.6 mm with the defaults): a finger landed on the lug's top far from
  where the feet should meet it (a wedge or the plate, 26 mm early) is caught before levelling turns the tool;
  a ridge landed on the top (12 mm early) is within that allowance and is caught by the next check;
- **check contact**, after levelling: still within ``dz``, and levelling turned the tool by no more than
  ``rx``/``ry``;
- **inward finger motion**: the gripper closes while `FingerClose` (direct force feedback, Z tracking the
  fingers) lets the arm follow the V-grooves and the triangular cutouts;
- **center**: with the fingers closed, direct force feedback on every axis until the residual wrench has
  settled (the arm's setpoint catches up with where the lug holds the fingers);
- **verify**: the finger opening lies in ``strategy.opening_window`` (the opening a seated lug gives: a wedge
  or ridge resting on a face instead of in its groove leaves the fingers millimetres wider), the wrench
  settled, and the pose change from the approach point to the seat is plausible: within Table 3.1's bounds on
  every axis. Beyond the bounds the design guarantees nothing and the wrench of a failed grasp can look like a
  good one's (3.3), so such a grasp is reported failed, never as success.

`release` opens the fingers, backs off along −Z of the tool by ``strategy.back_off`` and departs to the
approach point above the lug as found (``approach_height`` above the seat's lug frame).

Every step ends in a `StepResult`; the first failure stops the sequence, named with its reason and evidence.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftgrasp import spatial
from ftgrasp.control.grasp import FingerClose
from ftgrasp.control.move import PositionMove
from ftgrasp.hal import GripperCommand
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import StepResult, finished
from ftgrasp.strategy.level import level

AXES = ("dx", "dy", "dz", "rx", "ry", "rz")


def measured_tool(session: Session) -> np.ndarray:
    """The tool frame S where the arm says it is (4x4, base frame)."""
    return session.arm.read().flange @ session.E


def pose_change(session: Session) -> dict[str, float]:
    """The measured tool pose against the nominal seat (``approach_height`` − ``seat_offset`` along the start's
    tool Z), in the start tool frame: dx, dy, dz (m) and the rotation vector rx, ry, rz (rad)."""
    s = session.profile.strategy
    nominal = spatial.transform(None, (0.0, 0.0, s.approach_height - s.seat_offset))
    rel = spatial.inverse(session.tool_start @ nominal) @ measured_tool(session)
    r = spatial.log_so3(rel[:3, :3])
    return {"dx": float(rel[0, 3]), "dy": float(rel[1, 3]), "dz": float(rel[2, 3]),
            "rx": float(r[0]), "ry": float(r[1]), "rz": float(r[2])}


def _beyond(change: dict[str, float], tolerances: dict[str, float], axes: tuple[str, ...]) -> list[str]:
    return [a for a in axes if abs(change[a]) > tolerances[a]]


def _describe(change: dict[str, float], tolerances: dict[str, float], axes: list[str]) -> str:
    parts = []
    for a in axes:
        if a.startswith("d"):
            parts.append(f"{a} {change[a] * 1e3:+.2f} mm (tolerance {tolerances[a] * 1e3:.2f} mm)")
        else:
            parts.append(f"{a} {math.degrees(change[a]):+.2f} deg (tolerance {math.degrees(tolerances[a]):.2f} deg)")
    return ", ".join(parts)


def _evidence_change(change: dict[str, float]) -> dict[str, Any]:
    return {**{f"{a}_mm": round(change[a] * 1e3, 3) for a in AXES[:3]},
            **{f"{a}_deg": round(math.degrees(change[a]), 3) for a in AXES[3:]},
            "frame": "tool frame S at the approach point (X the lug's X; Y and Z the lug's −Y and −Z)"}


def wait_gripper(session: Session, command: GripperCommand, step: str) -> StepResult:
    """Command the gripper and wait for its end switch (open) or for the fingers to stop (close)."""
    if session.gripper is None:
        return finished(session, step, False, "no gripper", {"note": "this profile has no drivers.gripper"})
    p = session.profile
    session.gripper_command(command)
    period = p.loop.period
    chunk = max(1, round(0.1 / period))
    limit = math.ceil(p.strategy.gripper_timeout / period)
    ticks = 0
    last = None
    still = 0
    while ticks < limit:
        session.run(Hold(chunk))
        ticks += chunk
        g = session.gripper.read()
        if not g.pressure_ok:
            return finished(session, step, False, "supply pressure lost", {"opening": g.opening,
                            "after_s": round(ticks * period, 3)})
        if command is GripperCommand.OPEN and g.open_switch:
            return finished(session, step, True, "open", {"opening": g.opening, "after_s": round(ticks * period, 3)})
        if command is GripperCommand.CLOSE:
            if g.closed_switch:
                return finished(session, step, True, "closed",
                                {"opening": g.opening, "after_s": round(ticks * period, 3)})
            if g.opening is not None and last is not None and abs(g.opening - last) < 1e-5:
                still += 1
                if still >= 2:
                    return finished(session, step, True, "stopped", {"opening": g.opening,
                                    "after_s": round(ticks * period, 3)})
            else:
                still = 0
            last = g.opening
    g = session.gripper.read()
    return finished(session, step, False, "timeout", {"opening": g.opening, "open_switch": g.open_switch,
                    "closed_switch": g.closed_switch,
                    "timeout_s": p.strategy.gripper_timeout})


def open_for_approach(session: Session) -> list[StepResult]:
    """The fingers open before an approach, when there is a gripper (they must straddle the lug)."""
    if session.gripper is None:
        return []
    return [wait_gripper(session, GripperCommand.OPEN, "open")]


def _pressure_lost(session: Session) -> str | None:
    """The reason to fail when the gripper's supply pressure is gone (the fingers no longer hold)."""
    if session.gripper is not None and not session.gripper.read().pressure_ok:
        return "supply pressure lost: the fingers do not hold the lug"
    return None


def _check(session: Session, step: str, axes: tuple[str, ...], tol: dict[str, float] | None = None) -> StepResult:
    s = session.profile.strategy
    tol = s.tolerances.model_dump() if tol is None else tol
    change = pose_change(session)
    beyond = _beyond(change, tol, axes)
    evidence = _evidence_change(change)
    if beyond:
        return finished(session, step, False, "the lug is not where it should be: " + _describe(change, tol, beyond),
                        evidence)
    return finished(session, step, True, "within the design's tolerances", evidence)


def check_height(session: Session) -> StepResult:
    """Right after the approach (3.3): the contact lay within the Z tolerance of where the lug should be, widened
    by what a lug tilted within the X and Y tolerances adds where the fingers may meet it (``contact_reach``);
    the exact check follows levelling."""
    s = session.profile.strategy
    tol = s.tolerances.model_dump()
    rx, ry = s.contact_reach
    tol["dz"] += rx * math.sin(tol["ry"]) + ry * math.sin(tol["rx"])
    return _check(session, "check height", ("dz",), tol)


def check_contact(session: Session) -> StepResult:
    """After levelling: the contact within the Z tolerance and the turn within X's and Y's."""
    return _check(session, "check contact", ("dz", "rx", "ry"))


def _finger_motion(session: Session, *, follow: bool, settle: Any, name: str) -> FingerClose:
    """The grasp's law with the grasp's gains, on ``settle``'s axes (``select``) and to its tolerances."""
    p = session.profile
    g, period = p.motions.grasp, p.loop.period
    motion = FingerClose(g.force_gain, g.torque_gain, settle.select, settle_force=settle.settle_force,
                         settle_torque=settle.settle_torque, settle_ticks=settle.settle_ticks,
                         stopped=g.stopped_speed * period, engage_force=g.engage_force,
                         follow=g.follow if follow else 0.0,
                         max_step=min(g.max_speed, p.limits.max_speed) * period,
                         max_turn=min(g.max_angular_speed, p.limits.max_angular_speed) * period,
                         max_ticks=settle.max_ticks, reference_wrench=np.zeros(6))
    motion.name = name
    return motion


def inward(session: Session) -> StepResult:
    """Close the fingers while direct force feedback lets the arm follow the grooves (thesis 5.4)."""
    g = session.profile.motions.grasp
    motion = _finger_motion(session, follow=True, settle=g, name="inward finger motion")
    session.gripper_command(GripperCommand.CLOSE)
    end = session.run(motion)
    evidence = {k: v for k, v in end.data.items() if k in ("opening", "residual", "z_followed", "ticks", "note")}
    lost = _pressure_lost(session)
    if lost is not None:
        return finished(session, "inward finger motion", False, lost, evidence)
    if end.reason == "budget":
        return finished(session, "inward finger motion", False, "the fingers did not come to rest on the lug",
                        {**evidence, "max_ticks": g.max_ticks})
    return finished(session, "inward finger motion", end.ok, end.reason, evidence)


def center(session: Session) -> StepResult:
    """Null the residual wrench with the fingers closed: the same direct force feedback, settled to the tighter
    ``motions.force_feedback`` tolerances, no Z tracking."""
    ff = session.profile.motions.force_feedback
    end = session.run(_finger_motion(session, follow=False, settle=ff, name="center"))
    evidence = {k: v for k, v in end.data.items() if k in ("residual", "ticks")}
    if not end.ok:
        return finished(session, "center", False, "the residual wrench did not settle",
                        {**evidence, "max_ticks": ff.max_ticks})
    return finished(session, "center", True, "settled", evidence)


def verify(session: Session, centred: StepResult) -> StepResult:
    """Opening in the window, wrench settled, pose change within Table 3.1's bounds."""
    s = session.profile.strategy
    tol = s.tolerances.model_dump()
    g = session.gripper.read() if session.gripper is not None else None
    opening = g.opening if g is not None else None
    change = pose_change(session)
    evidence: dict[str, Any] = {"opening_mm": None if opening is None else round(opening * 1e3, 3),
                                "opening_window_mm": [round(v * 1e3, 3) for v in s.opening_window],
                                "pose_change": _evidence_change(change)}
    lo, hi = s.opening_window
    lost = _pressure_lost(session)
    if lost is not None:
        return finished(session, "verify", False, lost, evidence)
    if opening is None:
        return finished(session, "verify", False,
                        "the gripper reports no opening: the finger positions cannot be checked", evidence)
    if not lo <= opening <= hi:
        why = ("a wedge or ridge is not in its groove" if opening > hi else
               "the fingers closed past the seat: the lug is not between them")
        where = "wider" if opening > hi else "narrower"
        return finished(session, "verify", False, f"finger opening {opening * 1e3:.2f} mm is {where} than a seated lug "
                        f"gives ({lo * 1e3:.2f}–{hi * 1e3:.2f} mm): {why}", evidence)
    if not centred.ok:
        return finished(session, "verify", False, "the wrench did not settle", evidence)
    beyond = _beyond(change, tol, AXES)
    if beyond:
        return finished(session, "verify", False, "implausible pose change: " + _describe(change, tol, beyond),
                        evidence)
    return finished(session, "verify", True, "seated", evidence)


def _ready(session: Session) -> StepResult | None:
    """A failed "prepare" step when the grasp cannot be done here, before anything moves."""
    if session.gripper is None:
        return finished(session, "prepare", False, "no gripper", {"note": "this profile has no drivers.gripper"})
    if session.gripper.read().opening is None:
        return finished(session, "prepare", False,
                        "the gripper reports no finger opening: the grasp needs it to follow the fingers as they "
                        "close and to verify the seat (3.3); use a gripper with an opening readout",
                        {"driver": session.gripper.name})
    return None


def grasp(session: Session) -> list[StepResult]:
    """Open, approach, level, check, close, center, verify; stops at the first failed step."""
    refused = _ready(session)
    if refused is not None:
        return [refused]
    opened = wait_gripper(session, GripperCommand.OPEN, "open")
    steps = [opened]
    if not opened.ok:
        return steps
    steps += level(session, after_contact=check_height)
    if not all(s.ok for s in steps):
        return steps
    checked = check_contact(session)
    steps.append(checked)
    if not checked.ok:
        return steps
    closed = inward(session)
    steps.append(closed)
    if not closed.ok:
        steps.append(verify(session, closed))
        return steps
    centred = center(session)
    steps += [centred, verify(session, centred)]
    return steps


def release(session: Session) -> list[StepResult]:
    """Open the fingers, back off along −Z of the tool, depart to the approach point above the lug as found."""
    p = session.profile
    s, period = p.strategy, p.loop.period
    steps = [wait_gripper(session, GripperCommand.OPEN, "open")]
    if not steps[-1].ok:
        return steps
    back = PositionMove.from_settings(p.motions.move, period, (0.0, 0.0, -s.back_off))
    end = session.run(back)
    steps.append(finished(session, "back off", end.ok, end.reason, {"distance_mm": round(s.back_off * 1e3, 3)}))
    if not end.ok:
        return steps
    rest = max(0.0, s.approach_height - s.seat_offset - s.back_off)
    depart = PositionMove.from_settings(p.motions.move, period, (0.0, 0.0, -rest))
    end = session.run(depart)
    steps.append(finished(session, "depart", end.ok, end.reason, {"distance_mm": round(rest * 1e3, 3)}))
    return steps
