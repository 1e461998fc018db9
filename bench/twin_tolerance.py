"""The twin lug's single-axis tolerances, measured in the physics, beside the thesis's Table 3.1.

Table 3.1 gives, for each axis alone, the largest error of the lug's pose for which the grasp is still
mechanically feasible when the fingers close from the nominal pre-grasp pose (3.3: "Assuming the fingers are
brought within the tolerances ..., a grasp is mechanically feasible"). They "were computed through geometrical
analysis of the lug and fingers. If these tolerances are met, compliant control strategies will be applied to
eliminate the remaining position and orientation errors." Measured here in the physics, per case and sign: the
arm takes the fingers (open) to where a seated lug would have them if the lug were where the controller believes
(``strategy.approach_height − seat_offset`` below the approach point), the lug really being displaced by e on
that one axis, and the fingers close with the grasp's direct force feedback on the axes of thesis 5.4 (X, Y, Z
and about Z; about X and Y the levelling of the real sequence has already aligned them). A trial is within the
tolerance when the features engaged as the fingers came to rest (`features_engaged`, from the twin's ground
truth): every wedge's apex reached its lug face between the V-groove's mouth edges at both ends, and every
ridge's between the notch's. Then the center step (all six axes) removes the remaining error, and each trial
also reports whether the tool ended seated, within 0.5 mm and 0.5° of the true seat with the opening in
``strategy.opening_window``: the full law can seat beyond the features' reach (a lug turned about Y, whose
wedges rest on its faces, is turned in by the center step's torque feedback). The tolerance is the largest e
that engages, found by bisection between 0 (engaged) and 2 × Table 3.1's value; the reported value is the
smaller of the two signs, with ``seated`` saying whether that trial also seated.

The feet's flat bottoms (feature C) are taken out of the collision for these runs: a lug displaced towards the
fingers, or turned about X or Y, would otherwise start inside them — the approach and levelling of the real
sequence are what take up those errors, and Table 3.1's cases are the capture of features A and B alone. The
strategy's plausibility checks (which compare with Table 3.1 itself) are not used here.

    python bench/twin_tolerance.py [--steps 7] [--cases I,II,...] [--seed 1]

Prints one JSON object: per case the measured tolerance, the thesis's value, their ratio and both signs.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from typing import Any

import numpy as np

from drivers.twin import puma_urdf
from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import FtgraspError
from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.report import seat_error
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import center, inward, wait_gripper

#: Table 3.1 (SI): case, axis, value, unit for printing
CASES = (("I", "dx", 0.0094, "mm"), ("II", "dy", 0.0086, "mm"), ("III", "dz", 0.00635, "mm"),
         ("IV", "rx", math.radians(11.1), "deg"), ("V", "ry", math.radians(6.3), "deg"),
         ("VI", "rz", math.radians(8.6), "deg"))
SEATED_MM, SEATED_DEG = 0.5, 0.5
#: The axes the arm gives way on while the fingers close (thesis 5.4: Y, Z and about Z, X by the fingers'
#: travel; "the alignment about both the X and Y axis [has] already been performed").
THESIS_5_4 = "[true, true, true, false, false, true]"
#: A force this large (N) while the open fingers go down to the pre-grasp pose means they came down on the lug.
LANDED = 20.0
#: A wedge or ridge whose apex is within this (m) of the lug's face line has reached it.
REACHED = 0.0005


def features_engaged(world: Any) -> dict[str, Any]:
    """Whether every wedge's apex is in its groove's mouth and every ridge's in its notch's, at both ends.

    From the twin's ground truth: the apex lines in each finger's frame (`drivers.twin.lug.finger_geometry`)
    taken into the true lug frame L. A wedge's apex at (x, z) is in the V-groove's mouth when it has reached the
    face (|x| < a + `REACHED`) between the mouth's edges, |z − zc| < h; a ridge's at (x, y) in the notch's when
    |y| < n. Inside a mouth the flanks, larger by the fit, hold the apex where the clamp has pushed it. ``margin_mm``
    is the smallest slack: negative when a feature missed (−1000 when one has not reached its face).
    """
    o = world.scene.lug
    L_inv = spatial.inverse(world.scene.pose)
    a, h, n, zc = o.half_width, o.groove_half_height, o.notch_half_width, -o.groove_depth_z
    zw = o.seat_gap + o.groove_depth_z  # the wedge's line in S's z
    z0, z1 = o.seat_gap + 0.001, o.seat_gap + o.groove_depth_z - 2.0 * h - 0.0005  # the ridge's ends
    wedge, ridge = h + o.fit, n + o.fit
    slack = []
    for link in puma_urdf.FINGER_LINKS:
        T = L_inv @ world.link_pose(link)
        for y in (-0.5 * o.finger_width, 0.5 * o.finger_width):
            x_l, _, z_l = (T @ np.array([-wedge, y, zw, 1.0]))[:3]
            slack.append(h - abs(z_l - zc) if abs(x_l) < a + REACHED else -1.0)
        for z in (z0, z1):
            x_l, y_l, _ = (T @ np.array([-ridge, 0.0, z, 1.0]))[:3]
            slack.append(n - abs(y_l) if abs(x_l) < a + REACHED else -1.0)
    margin = min(slack)
    return {"engaged": bool(margin > 0.0), "margin_mm": round(margin * 1e3, 3)}


def captured(axis: str, error: float, seed: int, out: str) -> dict[str, Any]:
    """One trial: the lug displaced by ``error`` on ``axis`` (m or rad); did the closing fingers seat it?"""
    unit = "m" if axis[0] == "d" else "rad"
    profile = load_profile("twin", [f"drivers.ft.options.scene.error.{axis}={error!r} {unit}",
                                    "drivers.ft.options.scene.lug.colliding_feet=false",
                                    f"motions.grasp.select={THESIS_5_4}",
                                    f"drivers.ft.options.seed={seed}"])
    s = profile.strategy
    result: dict[str, Any] = {"error": error}
    try:
        with Session(profile, "tolerance", out=out) as session:
            opened = wait_gripper(session, GripperCommand.OPEN, "open")
            if not opened.ok:
                return {**result, "ok": False, "why": f"open: {opened.reason}"}
            session.take_bias()
            down = PositionMove.from_settings(profile.motions.move, profile.loop.period,
                                              (0.0, 0.0, s.approach_height - s.seat_offset))
            bias = session.pipeline.bias.copy()
            peak = [0.0]

            def watch(raw: Any, flange: Any) -> None:
                peak[0] = max(peak[0], float(np.linalg.norm(raw[:3] - bias[:3])))

            end = session.run(down, on_sample=watch)
            if not end.ok:
                return {**result, "ok": False, "why": f"pre-grasp move: {end.reason}"}
            if peak[0] > LANDED:  # a wedge or ridge came down on the lug: the fingers cannot get there
                return {**result, "ok": False, "why": f"fingers landed on the lug ({peak[0]:.0f} N)"}
            closed = inward(session)
            engagement = features_engaged(session.context.shared["twin.world"])
            centred = center(session) if closed.ok else closed
            seat = seat_error(session)
            g = session.gripper.read() if session.gripper is not None else None
    except FtgraspError as exc:  # a fault (e.g. the fingers pressing on the lug's top): not captured
        return {**result, "ok": False, "why": f"fault: {exc}"}
    assert seat is not None
    opening = g.opening if g is not None else None
    lo, hi = s.opening_window
    engaged = closed.ok and engagement["engaged"]
    seated = (seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG and opening is not None
              and lo <= opening <= hi)
    return {**result, "ok": bool(engaged), "seated": bool(seated), "seat": seat,
            "engagement_margin_mm": engagement["margin_mm"],
            "opening_mm": None if opening is None else opening * 1e3, "closed": closed.reason,
            "center": centred.reason}


def tolerance(axis: str, bound: float, sign: float, steps: int, seed: int, out: str) -> dict[str, Any]:
    """Bisect the largest captured |error| in direction ``sign`` between 0 and 2 × ``bound``."""
    lo, hi = 0.0, 2.0 * bound
    first = captured(axis, sign * hi, seed, out)
    if first["ok"]:
        return {"tolerance": hi, "note": "engaged at twice the thesis's value", "trials": [first], "at": first}
    trials = [first]
    at: dict[str, Any] | None = None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        t = captured(axis, sign * mid, seed, out)
        trials.append(t)
        if t["ok"]:
            lo, at = mid, t
        else:
            hi = mid
    return {"tolerance": lo, "resolution": hi - lo, "trials": trials, "at": at}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=7, help="bisection steps per case and sign")
    ap.add_argument("--cases", default="I,II,III,IV,V,VI", help="which of Table 3.1's cases")
    ap.add_argument("--seed", type=int, default=1, help="sensor noise seed")
    ap.add_argument("--verbose", action="store_true", help="include every trial")
    args = ap.parse_args()
    wanted = set(args.cases.split(","))
    out: dict[str, Any] = {"cases": {}}
    with tempfile.TemporaryDirectory() as folder:
        for case, axis, bound, unit in CASES:
            if case not in wanted:
                continue
            scale = 1e3 if unit == "mm" else math.degrees(1.0)
            sides = {}
            for sign in (1.0, -1.0):
                r = tolerance(axis, bound, sign, args.steps, args.seed, folder)
                sides["+" if sign > 0 else "-"] = r
            weaker = min(sides.values(), key=lambda r: r["tolerance"])
            measured = weaker["tolerance"]
            at = weaker["at"]
            entry: dict[str, Any] = {
                "axis": axis, "unit": unit, "measured": round(measured * scale, 3),
                "thesis": round(bound * scale, 3), "ratio": round(measured / bound, 3),
                "plus": round(sides["+"]["tolerance"] * scale, 3), "minus": round(sides["-"]["tolerance"] * scale, 3),
                "resolution": round(max(r.get("resolution", 0.0) for r in sides.values()) * scale, 3),
                "seated": None if at is None else at["seated"],
                "seat_mm": None if at is None or "seat" not in at else round(at["seat"]["position_mm"], 3),
                "seat_deg": None if at is None or "seat" not in at else round(at["seat"]["rotation_deg"], 3),
            }
            if args.verbose:
                entry["trials"] = {k: v["trials"] for k, v in sides.items()}
            out["cases"][case] = entry
    ratios = [c["ratio"] for c in out["cases"].values()]
    out["within_25_percent"] = bool(ratios) and all(0.75 <= r <= 1.25 for r in ratios)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
