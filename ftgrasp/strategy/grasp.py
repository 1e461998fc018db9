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
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ftgrasp import spatial
from ftgrasp.control.grasp import FingerClose
from ftgrasp.control.move import PositionMove
from ftgrasp.hal import GripperCommand
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import RECLOSE, RETRY_END, StepResult, final_attempt, finished
from ftgrasp.strategy.level import level

Array = NDArray[np.float64]

AXES = ("dx", "dy", "dz", "rx", "ry", "rz")
#: The span (s) over which the fingers' motion is judged stopped (`FingerClose`): the testbed's 28 ms tick, longer
#: than the clamped jaws' chatter (±5 µm at 125 Hz on the twin's lug), which one 2 ms tick takes for motion.
STOPPED_SPAN = 0.028


def measured_tool(session: Session) -> np.ndarray:
    """The tool frame S where the arm says it is (4x4, base frame)."""
    return session.arm.read().flange @ session.E


def nominal_lug(session: Session) -> np.ndarray:
    """Where the strategy believes the lug frame L is (4x4, base): ``approach_height`` below the start tool frame,
    X the start tool's X, Y and Z its −Y and −Z (S = L · Trans(0, 0, gap) · Rx(π), `drivers.twin.lug`'s seat)."""
    s = session.profile.strategy
    L0: np.ndarray = session.tool_start @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, s.approach_height))
    return L0


LUG_FRAME = "the nominal lug frame L0 (approach_height below the start: X the tool's X, Y and Z its −Y and −Z)"


def lug_error(session: Session, gap: float = 0.0, seated: bool = False) -> dict[str, float]:
    """The lug's pose error estimated from the measured tool pose, in the nominal lug frame L0, in the scene's
    convention L = L0 · Trans(dx, dy, dz) · Rz(rz) Ry(ry) Rx(rx): m and rad.

    The tool's XY plane is taken to lie ``gap`` above the lug's top (0 with the feet on it, after the approach or
    levelling; ``seat_offset`` when ``seated``), its Z being the lug's −Z. Seated, the whole pose is known. Before
    the fingers close only the top plane is: its normal gives rx and ry (rz taken as 0: a turn about the lug's Z
    leaves the top where it is) and dz is the plane's height along L0's Z on L0's Z axis (dx, dy taken as 0: a
    lug off sideways by d and tilted by θ adds d·tan θ); dx, dy and rz are then returned as NaN (unobserved).
    """
    T = spatial.inverse(nominal_lug(session)) @ measured_tool(session)
    L = T @ spatial.inverse(spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, gap)))
    R, p = L[:3, :3], L[:3, 3]
    if seated:
        return {"dx": float(p[0]), "dy": float(p[1]), "dz": float(p[2]),
                "rx": math.atan2(float(R[2, 1]), float(R[2, 2])),
                "ry": math.asin(max(-1.0, min(1.0, -float(R[2, 0])))),
                "rz": math.atan2(float(R[1, 0]), float(R[0, 0]))}
    n = R[:, 2]
    nan = math.nan
    return {"dx": nan, "dy": nan, "dz": float(n @ p) / float(n[2]),
            "rx": math.asin(max(-1.0, min(1.0, -float(n[1])))), "ry": math.atan2(float(n[0]), float(n[2])),
            "rz": nan}


def pose_change(session: Session) -> dict[str, float]:
    """The seated lug's pose error (`lug_error` with the feet ``seat_offset`` above its top), in L0."""
    return lug_error(session, gap=session.profile.strategy.seat_offset, seated=True)


def _beyond(change: dict[str, float], tolerances: dict[str, float], axes: tuple[str, ...]) -> list[str]:
    return [a for a in axes if math.isfinite(change[a]) and abs(change[a]) > tolerances[a]]


def allowed(tolerances: dict[str, float], allowance: dict[str, float]) -> dict[str, float]:
    """Each tolerance widened by its reading's ``allowance`` (``strategy.tolerance_allowance``)."""
    return {a: tolerances[a] + allowance.get(a, 0.0) for a in tolerances}


def _describe(change: dict[str, float], tolerances: dict[str, float], axes: list[str],
              words: dict[str, str] | None = None, allowance: dict[str, float] | None = None) -> str:
    """Each of ``axes`` as read against its bound, called ``words[axis]`` (default: tolerance), and the
    ``allowance`` it was given on top (when not 0)."""
    parts = []
    for a in axes:
        word = (words or {}).get(a, "tolerance")
        extra = (allowance or {}).get(a, 0.0)
        if a.startswith("d"):
            plus = f" + {extra * 1e3:.2f} mm allowance" if extra > 0.0 else ""
            parts.append(f"{a} {change[a] * 1e3:+.2f} mm ({word} {tolerances[a] * 1e3:.2f} mm{plus})")
        else:
            plus = f" + {math.degrees(extra):.2f} deg allowance" if extra > 0.0 else ""
            parts.append(f"{a} {math.degrees(change[a]):+.2f} deg ({word} {math.degrees(tolerances[a]):.2f} deg"
                         f"{plus})")
    return ", ".join(parts)


def _evidence_change(change: dict[str, float]) -> dict[str, Any]:
    def value(a: str) -> float | None:
        v = change[a]
        return None if not math.isfinite(v) else round(v * 1e3, 3) if a[0] == "d" else round(math.degrees(v), 3)

    unobserved = [a for a in AXES if not math.isfinite(change[a])]
    return {**{f"{a}_mm": value(a) for a in AXES[:3]}, **{f"{a}_deg": value(a) for a in AXES[3:]},
            "frame": LUG_FRAME, **({"unobserved": unobserved} if unobserved else {})}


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


def after_opening(session: Session, step: Callable[[Session], list[StepResult]]) -> list[StepResult]:
    """The fingers opened (`open_for_approach`), then ``step`` (an approach, a level); when they did not open,
    nothing moves: fingers that may be closed or half open do not straddle the lug, they land on it."""
    opened = open_for_approach(session)
    if not all(s.ok for s in opened):
        return opened
    return opened + step(session)


def _pressure_lost(session: Session) -> str | None:
    """The reason to fail when the gripper's supply pressure is gone (the fingers no longer hold)."""
    if session.gripper is not None and not session.gripper.read().pressure_ok:
        return "supply pressure lost: the fingers do not hold the lug"
    return None


#: Turns about Z tried (over ± the Z-turn tolerance) for a top's normal that the check reads without rz.
_RZ_SAMPLES = 181


def top_within(change: dict[str, float], tol: dict[str, float]) -> tuple[dict[str, float], float | None]:
    """Whether some lug within every tolerance gives the top plane measured (``change``: `lug_error` before the
    fingers close, rx, ry and dz read in L0 with dx, dy and rz unobserved), and the bounds it was checked against.

    The top's normal n is the lug's Z, Rz(rz)·Ry(ry)·Rx(rx)·ẑ in L0: a lug turned about Z by rz shows its rx and
    ry mixed in L0 (at the corner of the box, rx 11.1° and ry 6.3° turned by 8.6° read as ry 7.9°). So the tilt
    fits when, for some |rz| within its tolerance, Rz(−rz)·n reads within the rx and ry tolerances; the turn found
    is returned (0 when the tilt fits as read, else the one that fits best; None: none fits). The top plane's
    height on L0's Z axis is dz + (nx·dx + ny·dy)/nz, so a tilted lug off sideways within the X and Y tolerances
    reads up to (|nx|·tol_dx + |ny|·tol_dy)/nz more or less than its dz: the returned bounds' dz is widened by
    that."""
    rx, ry = change["rx"], change["ry"]
    n = np.array([math.cos(rx) * math.sin(ry), -math.sin(rx), math.cos(rx) * math.cos(ry)])
    bounds = dict(tol)
    bounds["dz"] = tol["dz"] + (abs(float(n[0])) * tol["dx"] + abs(float(n[1])) * tol["dy"]) / float(n[2])
    if not all(math.isfinite(v) for v in (*n, bounds["dz"])) or n[2] <= 0.0:
        return bounds, None  # no reading, or a top facing away: nothing within the box gives it

    def ratio(value: float, limit: float) -> float:
        return abs(value) / limit if limit > 0.0 else (0.0 if value == 0.0 else math.inf)

    def worst(rz: float) -> float:
        c, s_ = math.cos(rz), math.sin(rz)
        x, y = c * n[0] + s_ * n[1], -s_ * n[0] + c * n[1]  # Rz(−rz)·n
        return max(ratio(math.asin(max(-1.0, min(1.0, -y))), tol["rx"]), ratio(math.atan2(x, n[2]), tol["ry"]))

    if worst(0.0) <= 1.0:
        return bounds, 0.0  # read as it is, no turn about Z needed
    from scipy import optimize  # (here: 0.2 s of import that a session whose check needs no turn does not pay)

    # the grid's best turn, then the best within a grid step of it (the worst ratio is smooth there, or a kink
    # where its two terms cross: bounded minimisation finds either to 1e-9 rad)
    grid = np.linspace(-tol["rz"], tol["rz"], _RZ_SAMPLES)
    ratios = [worst(float(rz)) for rz in grid]
    i = int(np.argmin(ratios))
    best_rz, best = float(grid[i]), ratios[i]
    if tol["rz"] > 0.0:
        step = float(grid[1] - grid[0])
        found = optimize.minimize_scalar(worst, bounds=(max(-tol["rz"], best_rz - step),
                                                        min(tol["rz"], best_rz + step)),
                                         method="bounded", options={"xatol": 1e-9})
        if found.fun < best:
            best_rz, best = float(found.x), float(found.fun)
    return bounds, best_rz if best <= 1.0 else None


def _check(session: Session, step: str, axes: tuple[str, ...], tol: dict[str, float] | None = None) -> StepResult:
    """The lug's estimated error (`lug_error`, feet on its top) on ``axes`` against the tolerances: per axis, and
    for the top's tilt and height as some lug within every tolerance could give them (`top_within`)."""
    s = session.profile.strategy
    tol = s.tolerances.model_dump() if tol is None else tol
    allowance = s.tolerance_allowance.model_dump()
    wide = allowed(tol, allowance)
    change = lug_error(session)
    evidence = {**_evidence_change(change), "checked": list(axes)}
    if "rx" in axes or "ry" in axes:
        bounds, turn = top_within(change, wide)
        evidence["dz_bound_mm"] = round(bounds["dz"] * 1e3, 3)
        beyond = _beyond(change, bounds, tuple(a for a in axes if a not in ("rx", "ry")))
        if turn is None:
            beyond += [a for a in ("rx", "ry") if a in axes]
        elif turn != 0.0:  # within the tolerances only for a lug turned about Z (at least this much)
            evidence["fits_with_rz_deg"] = round(math.degrees(turn), 3)
        if beyond:
            words = {"dz": "bound for a top so tilted, off sideways within the X and Y tolerances"}
            shown = {a: bounds[a] - allowance[a] for a in bounds}
            why = "the lug is not where it should be: " + _describe(change, shown, beyond, words, allowance)
            if turn is None:
                why += (f"; no turn about Z within {math.degrees(wide['rz']):.2f} deg reads the tilt within rx "
                        f"{math.degrees(wide['rx']):.2f} and ry {math.degrees(wide['ry']):.2f} deg")
            return finished(session, step, False, why, evidence)
        return finished(session, step, True, "within the design's tolerances", evidence)
    beyond = _beyond(change, wide, axes)
    if beyond:
        return finished(session, step, False, "the lug is not where it should be: "
                        + _describe(change, tol, beyond, allowance=allowance), evidence)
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
    """After levelling: the top's tilt and height as a lug within every tolerance could give them (`top_within`:
    the turn within X's and Y's for some turn about Z within Z's, the height within the Z tolerance widened by what
    a tilted lug off sideways within X's and Y's adds)."""
    return _check(session, "check contact", ("dz", "rx", "ry"))


def _finger_motion(session: Session, *, follow: bool, settle: Any, name: str,
                   stall_ticks: int | None = None) -> FingerClose:
    """The grasp's law with the grasp's gains, on ``settle``'s axes (``select``) and to its tolerances."""
    p = session.profile
    g, period = p.motions.grasp, p.loop.period
    motion = FingerClose(g.force_gain, g.torque_gain, settle.select, settle_force=settle.settle_force,
                         settle_torque=settle.settle_torque, settle_ticks=settle.settle_ticks,
                         stopped=g.stopped_speed * period, engage_force=g.engage_force,
                         follow=g.follow if follow else 0.0,
                         max_step=min(g.max_speed, p.limits.max_speed) * period,
                         max_turn=min(g.max_angular_speed, p.limits.max_angular_speed) * period,
                         max_ticks=settle.max_ticks, reference_wrench=np.zeros(6), stall_ticks=stall_ticks,
                         stopped_ticks=max(1, round(STOPPED_SPAN / period)))
    motion.name = name
    return motion


def _has_opening(session: Session) -> bool:
    """Whether the gripper reads a finger opening (`GripperState.opening` a number; None: reed switches only)."""
    return session.gripper is not None and session.gripper.read().opening is not None


def stroke_time(session: Session) -> float:
    """How long a full close may take (s): the gripper's stroke time when it declares one (at most
    ``strategy.gripper_timeout``), else that timeout."""
    timeout = float(session.profile.strategy.gripper_timeout)
    declared = session.gripper.capabilities().stroke_time if session.gripper is not None else None
    return timeout if declared is None else min(float(declared), timeout)


def inward(session: Session, on_sample: Callable[[Array, Array], None] | None = None) -> StepResult:
    """Close the fingers while direct force feedback lets the arm follow the grooves (thesis 5.4).
    ``on_sample`` is handed every good sample of the motion, as `Session.run` hands it.

    With an opening readout the motion ends when the opening settles. With reed switches only it ends when the
    stroke time has passed with the wrench settled (the gripper's own, `GripperCapabilities.stroke_time`, else
    ``strategy.gripper_timeout``, the longest any close may take); the closed switch then tells a part (not made:
    the cylinder stalled on the lug) from an empty close (made)."""
    p = session.profile
    g = p.motions.grasp
    readout = _has_opening(session)
    stroke = stroke_time(session)
    stall = None if readout else math.ceil(stroke / p.loop.period)
    motion = _finger_motion(session, follow=True, settle=g, name="inward finger motion", stall_ticks=stall)
    session.gripper_command(GripperCommand.CLOSE)
    end = session.run(motion, on_sample=on_sample)
    evidence = {k: v for k, v in end.data.items() if k in ("opening", "residual", "z_followed", "ticks", "note")}
    lost = _pressure_lost(session)
    if lost is not None:
        return finished(session, "inward finger motion", False, lost, evidence)
    if end.reason == "budget":
        return finished(session, "inward finger motion", False, "the fingers did not come to rest on the lug",
                        {**evidence, "max_ticks": g.max_ticks})
    if not readout and end.ok and session.gripper is not None:
        sw = session.gripper.read()
        evidence = {**evidence, "open_switch": sw.open_switch, "closed_switch": sw.closed_switch,
                    "stroke_time_s": stroke}
        if sw.closed_switch:
            return finished(session, "inward finger motion", False, "the closed switch is made: the fingers closed "
                            "empty, the lug is not between them", evidence)
        if sw.open_switch:
            return finished(session, "inward finger motion", False, "the open switch is still made after the stroke "
                            "time: the valve did not switch (air, solenoid) or the switch is stuck", evidence)
        return finished(session, "inward finger motion", True, "stalled on the lug (neither switch made after the "
                        "stroke time)", evidence)
    return finished(session, "inward finger motion", end.ok, end.reason, evidence)


def _settle(session: Session, name: str, stall_ticks: int | None, unsettled: str) -> StepResult:
    """Null the residual wrench (the grasp's law without Z tracking, settled to ``motions.force_feedback``)."""
    ff = session.profile.motions.force_feedback
    end = session.run(_finger_motion(session, follow=False, settle=ff, name=name, stall_ticks=stall_ticks))
    evidence = {k: v for k, v in end.data.items() if k in ("residual", "ticks")}
    if not end.ok:
        return finished(session, name, False, unsettled, {**evidence, "max_ticks": ff.max_ticks})
    return finished(session, name, True, "settled", evidence)


def center(session: Session) -> StepResult:
    """Null the residual wrench with the fingers closed: the same direct force feedback, settled to the tighter
    ``motions.force_feedback`` tolerances, no Z tracking."""
    # switches only: the fingers are already closed, the settle window is the stall
    stall = None if _has_opening(session) else session.profile.motions.force_feedback.settle_ticks
    return _settle(session, "center", stall, "the residual wrench did not settle")


def unload(session: Session) -> StepResult:
    """Switches only, before the fingers close: null the wrench with the fingers still open (the center law,
    settled to ``motions.force_feedback``), so that the feet rest on the lug's top without pressing into it. The
    tool pose then is where `seat_lift` measures from: levelling leaves the feet pressed with tens of newtons,
    which the contact's compliance turns into tenths of a millimetre that the close would release (200 N/mm: 44 N
    is 0.22 mm, half the seat lift a seated lug gives)."""
    return _settle(session, "unload", session.profile.motions.force_feedback.settle_ticks,
                   "the wrench on the open fingers did not settle")


def seat_lift_tolerance(strategy: Any) -> float:
    """How far the seated tool's lift off the top (from where the feet rested on it unloaded, along the lug's Z)
    may stray from ``seat_offset``: ``strategy.seat_lift_tolerance``, and never more than half the offset (so that
    a tool nothing lifted, lift 0, is always outside the window). The lug's design sets it: its wedges and ridges
    are 0.15 mm (the fit) larger than the grooves and notches, so that seated both sets of flanks lie on the lug's
    at once and hold the feet ``seat_offset`` off the top; a jaw more than the fit from its seat has a flank off the
    lug's, and on a 45° flank that is as much in Z. Measured on the twin (bench/grasp_success.py --switches-only,
    20 trials): seated lifts 0.46–0.55 mm; a ridge resting on a face instead of in its notch lifts the feet
    0.1–0.3 mm (friction of the clamped ridges on the faces), which half the seat gap did not always split."""
    return float(min(strategy.seat_lift_tolerance, 0.5 * strategy.seat_offset))


def seat_lift(session: Session, contact: np.ndarray) -> float:
    """How far (m) the tool has moved off the lug's top since ``contact`` (the tool pose, base, with the feet
    flush and unloaded on the top, `unload`), along the top's normal (the contact tool's −Z)."""
    now = measured_tool(session)
    n = -contact[:3, 2]
    return float(n @ (now[:3, 3] - contact[:3, 3]))


def verify(session: Session, centred: StepResult, contact: np.ndarray | None = None) -> StepResult:
    """Seated or not, from the evidence there is: the switches (closed on a part, not empty), the opening window
    when the gripper reads an opening, else the seat lift (`seat_lift`, with ``contact`` the tool pose after
    levelling); the wrench settled; the lug's estimated pose within Table 3.1's bounds. The evidence's
    ``decided_by`` lists what was used."""
    s = session.profile.strategy
    tol = s.tolerances.model_dump()
    g = session.gripper.read() if session.gripper is not None else None
    opening = g.opening if g is not None else None
    change = pose_change(session)
    decided: list[str] = []
    evidence: dict[str, Any] = {"opening_mm": None if opening is None else round(opening * 1e3, 3),
                                "opening_window_mm": [round(v * 1e3, 3) for v in s.opening_window],
                                "pose_change": _evidence_change(change), "decided_by": decided}
    if g is not None:
        evidence["switches"] = {"open": g.open_switch, "closed": g.closed_switch}
    lift = None if contact is None else seat_lift(session, contact)
    lift_tol = seat_lift_tolerance(s)
    if lift is not None:
        evidence["seat_lift_mm"] = round(lift * 1e3, 3)
        evidence["seat_lift_expected_mm"] = [round((s.seat_offset - lift_tol) * 1e3, 3),
                                             round((s.seat_offset + lift_tol) * 1e3, 3)]
    lo, hi = s.opening_window
    lost = _pressure_lost(session)
    if lost is not None:
        return finished(session, "verify", False, lost, evidence)
    if g is not None:
        decided.append("switches")
        if g.closed_switch:
            return finished(session, "verify", False, "the closed switch is made: the fingers closed empty, the lug "
                            "is not between them", evidence)
        if g.open_switch:
            return finished(session, "verify", False, "the open switch is made: the fingers are not closed on the "
                            "lug", evidence)
    if opening is not None:
        decided.append("opening window")
        if not lo <= opening <= hi:
            why = ("a wedge or ridge is not in its groove" if opening > hi else
                   "the fingers closed past the seat: the lug is not between them")
            where = "wider" if opening > hi else "narrower"
            return finished(session, "verify", False, f"finger opening {opening * 1e3:.2f} mm is {where} than a "
                            f"seated lug gives ({lo * 1e3:.2f}–{hi * 1e3:.2f} mm): {why}", evidence)
    else:
        if lift is None:
            return finished(session, "verify", False, "no finger opening and no contact height to check the seat "
                            "against: the finger positions cannot be checked", evidence)
        decided.append("seat lift")
        if abs(lift - s.seat_offset) > lift_tol:
            why = ("nothing lifted the feet off the top: a wedge or ridge rests on a face, not in its groove"
                   if lift < s.seat_offset else "the feet stand too far off the top: a wedge rides a groove's lip")
            return finished(session, "verify", False, f"seat lift {lift * 1e3:+.2f} mm off the lug's top, not "
                            f"{s.seat_offset * 1e3:.2f} ± {lift_tol * 1e3:.2f} mm: {why}", evidence)
    decided.append("wrench settled")
    if not centred.ok:
        return finished(session, "verify", False, "the wrench did not settle", evidence)
    decided.append("pose change")
    allowance = s.tolerance_allowance.model_dump()
    beyond = _beyond(change, allowed(tol, allowance), AXES)
    if beyond:
        return finished(session, "verify", False, "implausible pose change: "
                        + _describe(change, tol, beyond, allowance=allowance), evidence)
    return finished(session, "verify", True, "seated", evidence)


def _ready(session: Session) -> StepResult | None:
    """A failed "prepare" step when the grasp cannot be done here, before anything moves: only without a gripper
    (one with reed switches only is used with the evidence it gives)."""
    if session.gripper is None:
        return finished(session, "prepare", False, "no gripper", {"note": "this profile has no drivers.gripper"})
    return None


def grasp(session: Session) -> list[StepResult]:
    """Open, approach, level, check, close, center, verify; stops at the first failed step. A capture that failed
    in a way its evidence explains is tried again from a re-positioned approach point (`recover`), up to
    ``strategy.retries`` times; each attempt's steps are recorded, the retries' own steps between them."""
    refused = _ready(session)
    if refused is not None:
        return [refused]
    steps: list[StepResult] = []
    offset = np.zeros(3)  # the approach point's re-position so far: x, y (m) and the turn about Z (rad), frame S0
    for attempt in range(1 + session.profile.strategy.retries):
        tried, contact, close_starts = _attempt(session)
        steps += tried
        last = final_attempt(tried)  # after a re-close, the close that followed it decides
        if last and all(s.ok for s in last) and last[-1].step == "verify":
            return steps
        if attempt == session.profile.strategy.retries:
            break
        moved, offset_next = recover(session, tried, contact, offset, close_starts)
        steps += moved
        if offset_next is None or not all(s.ok for s in moved):
            break
        offset = offset_next
    return steps


def _attempt(session: Session) -> tuple[list[StepResult], np.ndarray | None, list[np.ndarray]]:
    """One capture from the approach point: the steps, the tool pose where the fingers began to close, and the
    poses where each close began (the first, then each re-close's)."""
    opened = wait_gripper(session, GripperCommand.OPEN, "open")
    steps = [opened]
    if not opened.ok:
        return steps, None, []
    steps += level(session, after_contact=check_height)
    if not all(s.ok for s in steps):
        return steps, None, []
    checked = check_contact(session)
    steps.append(checked)
    if not checked.ok:
        return steps, None, []
    if not _has_opening(session):  # the seat lift is then the evidence: measure it from an unloaded contact
        unloaded = unload(session)
        steps.append(unloaded)
        if not unloaded.ok:
            return steps, None, []
    contact = measured_tool(session)
    starts = [contact]
    for reclose in range(1 + session.profile.strategy.recloses):
        if reclose:  # the fingers stopped short of the seat, held by friction where the arm has complied to
            opened = wait_gripper(session, GripperCommand.OPEN, RECLOSE)
            steps.append(opened)
            if not opened.ok:
                return steps, contact, starts
            starts.append(measured_tool(session))
        closed = inward(session)
        steps.append(closed)
        if not closed.ok:
            steps.append(verify(session, closed, contact))
        else:
            centred = center(session)
            steps += [centred, verify(session, centred, contact)]
        if steps[-1].ok or not _jammed(session):
            break
    return steps, contact, starts


def _jammed(session: Session) -> bool:
    """Whether the fingers stopped wider than a seated lug gives (a wedge or ridge held on a face or flank)."""
    g = session.gripper.read() if session.gripper is not None else None
    return g is not None and g.opening is not None and g.opening > session.profile.strategy.opening_window[1]


#: A close that moved the tool less than this (m) sideways, or turned it less than `TURNED_MIN` (rad) about Z, says
#: nothing about where the lug is; a retry that would move the approach point less is not worth one.
COMPLIED_MIN = 0.5e-3
TURNED_MIN = math.radians(0.5)


def _held_off(session: Session, start_R: np.ndarray, now: np.ndarray, starts: list[np.ndarray]) -> np.ndarray | None:
    """For a close whose fingers stopped wider than a seated lug gives (the gripper's opening, still closed, past
    ``opening_window``'s top by δ from its middle): the correction (x, y m in S0, and δ m) from where the closes
    took the tool (``now``) to where the lug's centre is; ``starts`` are the tool poses where each close began.

    The jaws are on a rack, so one finger held off its groove by a wedge or ridge resting on a face puts the tool
    δ/2 off the lug's centre along the closing axis (the tool's X), toward that finger; and that finger is the one
    the tool moved toward, since the first jaw to touch pushes the arm its way until the other meets the lug. A
    re-close that moved the tool less than δ/4 along the axis began with the same finger held off as it ended, and
    says nothing of which; one that moved more set it (from the centre it moves δ/2, from the other finger held off
    δ). So the motion is taken from the start of the last close that moved the tool at least δ/4 along the axis
    (the first close otherwise), and the correction is δ/2 back against it, never more than that motion. None when
    the opening is not known or not wider than the window."""
    g = session.gripper.read() if session.gripper is not None else None
    opening = g.opening if g is not None else None
    s = session.profile.strategy
    lo, hi = s.opening_window
    if opening is None or opening <= hi or getattr(g, "open_switch", False) or not starts:
        return None  # no readout, seated width, or not closed at all
    excess = opening - 0.5 * (lo + hi)  # from the seated opening, the window's middle
    closing = start_R.T @ now[:3, 0]
    axis = np.array([closing[0], closing[1], 0.0])
    norm = float(np.hypot(axis[0], axis[1]))
    if norm <= 0.0:
        return None
    axis /= norm

    def along(a: np.ndarray, b: np.ndarray) -> float:  # the motion from pose a to pose b along the axis (m)
        return float(axis @ (start_R.T @ (b[:3, 3] - a[:3, 3])))

    ends = [*starts[1:], now]  # a re-close begins where the close before it ended (opening moves no arm)
    begin = next((a for a, b in zip(reversed(starts), reversed(ends), strict=True)
                  if abs(along(a, b)) >= 0.25 * excess), starts[0])
    moved = along(begin, now)
    back = -math.copysign(min(0.5 * excess, abs(moved)), moved)
    return np.array([back * axis[0], back * axis[1], excess])


def _diagnose(session: Session, steps: list[StepResult], contact: np.ndarray | None,
              close_starts: list[np.ndarray] | None = None) -> tuple[str, np.ndarray] | None:
    """What the failed attempt says about where the lug is, as a change of the approach point (x, y m and the
    turn about Z rad, in the start tool frame S0), with the reason; None when the evidence explains nothing.
    ``contact`` is the tool pose where the fingers first began to close, ``close_starts`` where each close began
    (the first, then each re-close's; None: the first alone)."""
    failed = next((s for s in steps if not s.ok), None)
    if failed is None:
        return None
    s = session.profile.strategy
    start_R = session.tool_start[:3, :3]
    met_sideways = failed.step == "approach" and failed.evidence.get("failure") == "lateral"
    # relieved along the approach but still pressed sideways: a finger against the lug's side, as on the approach
    pressed_sideways = failed.step == "relieve" and failed.evidence.get("backdrive_reason") == "relieved"
    if met_sideways or pressed_sideways:
        w = np.asarray(failed.evidence.get("wrench", [0.0] * 6), dtype=float)
        side = start_R.T @ (measured_tool(session)[:3, :3] @ np.array([w[0], w[1], 0.0]))
        norm = float(np.hypot(side[0], side[1]))
        if norm <= 0.0:
            return None
        move = np.array([side[0] / norm * s.retry_shift, side[1] / norm * s.retry_shift, 0.0])
        what = "met the lug sideways" if met_sideways else "still pressed the lug sideways once relieved"
        return (f"a wedge {what} ({norm:.1f} N): the approach point moves {s.retry_shift * 1e3:.1f} mm "
                "along the side force", move)
    sliding = failed.step == "approach" and failed.reason.startswith("contact, then the hold did not settle")
    early = failed.step == "check height" and steps[1].step == "approach" and steps[1].ok
    if sliding or early:
        # Met off to one side: a wedge or ridge came down on the lug's top (early: beyond the Z tolerance), or on
        # an edge it slid off while the contact was held, the lug lying further toward that side than believed.
        # The contact's moment says which side: r = (−τy, τx) / fz for a force along Z.
        w = np.asarray((failed if sliding else steps[1]).evidence.get("wrench", [0.0] * 6), dtype=float)
        change = 0.0 if sliding else failed.evidence.get("dz_mm")
        if change is None or change < 0.0 or abs(w[2]) < 1e-6:
            return None
        r = np.array([-w[4] / w[2], w[3] / w[2], 0.0])
        reach = float(np.hypot(r[0], r[1]))
        if reach < s.contact_reach[1] * 0.5:  # near the tool's axis: not a finger's edge
            return None
        side = start_R.T @ (measured_tool(session)[:3, :3] @ (r / reach))
        norm = float(np.hypot(side[0], side[1]))
        move = np.array([side[0] / norm * s.retry_shift, side[1] / norm * s.retry_shift, 0.0])
        what = "the held contact slid" if sliding else f"met {change:.1f} mm early"
        return (f"{what}, {reach * 1e3:.0f} mm off the tool's axis (a finger on the lug's top or edge): the "
                f"approach point moves {s.retry_shift * 1e3:.1f} mm toward that side", move)
    closing = failed.step in ("inward finger motion", "center", "verify")
    if closing and contact is not None:
        # The close's force feedback moved the arm toward where the jaws found the lug: start from there.
        now = measured_tool(session)
        shift = start_R.T @ (now[:3, 3] - contact[:3, 3])
        turn = spatial.log_so3(contact[:3, :3].T @ now[:3, :3])
        move = np.array([shift[0], shift[1], float(turn[2])])
        moved = float(np.hypot(move[0], move[1]))
        # one finger held off its groove (`_held_off`): only for fingers that came to rest closed on the lug in the
        # last close
        names = [x.step for x in steps]
        last_close = max((i for i, n in enumerate(names) if n == "inward finger motion"), default=-1)
        reopened = max((i for i, n in enumerate(names) if n == RECLOSE), default=-1)
        # at rest: the close came to rest and its center step settled (a wrench still moving is fingers sliding in)
        rested = (last_close > reopened and steps[last_close].ok
                  and all(x.ok for x in steps[last_close + 1:] if x.step == "center"))
        held = _held_off(session, start_R, now, close_starts or [contact]) if rested else None
        if held is not None:
            move[:2] += held[:2]
        if not _moves(move):
            return None
        if held is not None:
            return (f"the close moved the tool {moved * 1e3:.1f} mm and {math.degrees(move[2]):+.1f} deg toward the "
                    f"lug with the fingers stopped {held[2] * 1e3:.1f} mm wider than seated (one held off by its "
                    f"wedge or ridge, the tool half that past the lug's centre): the approach point follows to "
                    f"{np.hypot(move[0], move[1]) * 1e3:.1f} mm", move)
        return (f"the close moved the tool {moved * 1e3:.1f} mm and "
                f"{math.degrees(move[2]):+.1f} deg toward the lug: the approach point follows", move)
    return None


def _moves(change: np.ndarray) -> bool:
    """Whether a change of the approach point (x, y m, the turn about Z rad) is one a retry is worth: at least
    `COMPLIED_MIN` sideways or `TURNED_MIN` about Z."""
    return float(np.hypot(change[0], change[1])) >= COMPLIED_MIN or abs(float(change[2])) >= TURNED_MIN


def within_tolerance(offset: np.ndarray, move: np.ndarray,
                     tolerances: dict[str, float]) -> tuple[np.ndarray, list[str]]:
    """The approach point's re-position ``offset`` + ``move`` (x, y m, the turn about Z rad, frame S0) held within
    Table 3.1's X, Y and Z-turn ``tolerances`` of where the lug should be, and the axes (x, y, about z) on which the
    move asked for more. The lug lies within those bounds, or the design promises nothing: a move that asks past
    one goes as far as the bound, the most the lug can be off that way."""
    limit = np.array([tolerances["dx"], tolerances["dy"], tolerances["rz"]])
    wanted = np.asarray(offset, dtype=float) + np.asarray(move, dtype=float)
    beyond = [name for name, value, bound in zip(("x", "y", "about z"), wanted, limit, strict=True)
              if abs(value) > bound]
    return np.clip(wanted, -limit, limit), beyond


def recover(session: Session, steps: list[StepResult], contact: np.ndarray | None,
            offset: np.ndarray, close_starts: list[np.ndarray] | None = None
            ) -> tuple[list[StepResult], np.ndarray | None]:
    """After a failed capture: if its evidence says where the lug is (`_diagnose`), open the fingers, rise
    ``strategy.retry_clearance`` along the tool's −Z, and go to the approach point moved by what was learnt (the
    start pose's orientation, turned about Z by the learnt turn). A move past Table 3.1's X, Y or Z-turn tolerance
    from where the lug should be stops at it (`within_tolerance`), the step saying so; refused, with the step
    saying why, when the bound leaves less than a retry is worth (`_moves`) or the move leaves
    the workspace. Returns the steps and the new offset (None: no retry)."""
    p = session.profile
    s, period = p.strategy, p.loop.period
    found = _diagnose(session, steps, contact, close_starts)
    if found is None:
        return [], None
    why, move = found
    target, beyond = within_tolerance(offset, move, s.tolerances.model_dump())
    moved = target - offset
    evidence = {"offset_mm": [round(float(v) * 1e3, 3) for v in target[:2]],
                "turn_deg": round(math.degrees(target[2]), 3),
                "move_mm": [round(float(v) * 1e3, 3) for v in moved[:2]],
                "move_turn_deg": round(math.degrees(moved[2]), 3),
                **({"held_at_tolerance": beyond,
                    "asked_mm": [round(float(v) * 1e3, 3) for v in move[:2]],
                    "asked_turn_deg": round(math.degrees(move[2]), 3)} if beyond else {})}
    if beyond:
        along = ", ".join(beyond)
        if not _moves(moved):
            return [finished(session, "retry", False, f"refused: {why}, but the design's tolerance along {along} "
                             f"(Table 3.1) leaves less than {COMPLIED_MIN * 1e3:.1f} mm or "
                             f"{math.degrees(TURNED_MIN):.1f} deg to move that way",
                             evidence)], None
        why += f", held at the design's tolerance along {along} (Table 3.1)"
    ws = p.limits.workspace
    if not (ws.x[0] <= target[0] <= ws.x[1] and ws.y[0] <= target[1] <= ws.y[1]):
        return [finished(session, "retry", False, f"refused: {why}, but that leaves the workspace "
                         "(limits.workspace)", evidence)], None
    out = [finished(session, "retry", True, why, evidence)]
    opened = wait_gripper(session, GripperCommand.OPEN, "open")
    out.append(opened)
    if not opened.ok:
        return out, None
    rise = session.run(PositionMove.from_settings(p.motions.move, period, (0.0, 0.0, -s.retry_clearance)))
    out.append(finished(session, "rise", rise.ok, rise.reason, {"distance_mm": round(s.retry_clearance * 1e3, 3)}))
    if not rise.ok:
        return out, None
    goal = session.tool_start @ spatial.transform(spatial.rot_z(float(target[2])), (target[0], target[1], 0.0))
    rel = spatial.inverse(measured_tool(session)) @ goal
    back = session.run(PositionMove.from_settings(p.motions.move, period, rel[:3, 3], spatial.log_so3(rel[:3, :3])))
    out.append(finished(session, RETRY_END, back.ok, back.reason, evidence))
    if not back.ok:
        return out, None
    return out, target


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
