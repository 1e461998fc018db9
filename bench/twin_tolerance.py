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
tolerance when every feature landed in its mouth (`features_engaged`'s terms, from the twin's ground truth, judged
for each feature at the tick its apex first reached its lug face: `first_reach`): every wedge's apex between the
V-groove's mouth edges at both ends, every ridge's between the notch's. That is Table 3.1's criterion, the one
`ftgrasp design` computes, taken in the physics with the tool as the arm has moved it by then: it measures where
the apexes land, not what the controller makes of it afterwards. The two can differ either way: on the capture
maps of ``bench/design_vs_twin.py``, a wedge that landed in its groove with the lug turned 5.4° about Y was walked
out of it by the Z feedback (+0.77 mm on arrival, -0.61 mm at rest; the center step still seated the lug), and
ridges that landed outside their notches at the corners of dy:rz were drawn in (-2.8 mm on arrival, +6.3 mm at
rest). Each row's reason gives the margin as judged, at the first stop and at rest. (A trial whose open fingers
came down on the lug on the way to the pre-grasp pose fails there: `LANDED`, from the twin's contact forces. It
once read the sensor, whose speed-dependent noise on that move tripped it on half the probes of +dz with nothing
touching: 0.60 mm.)

Two later moments are kept as ``--judge``; neither measures the geometry alone:
- ``first-stop``, the fingers' first stop after both wedges touch: about Z past the geometric limit the ridges land
  on the flat faces outside their notches, and the arm's accommodation about Z then slides them across the faces
  (about 0.4° a second) into the notches, the opening still changing, so the first stop comes late: 10.1-10.8°
  (with a 3000-tick budget for the inward step the twin engaged the lug turned 16.5°): the controller's rate and
  budget;
- ``rest``, the end of the inward motion: a lug turned about Y (which the levelling of the real sequence takes out,
  and which the arm here does not give way to) leaves the near wedge low on its groove's lower flank and the far
  one high on its upper flank, and the Z force feedback walks the tool up by the residual (about 25 N, 5-6 mm over
  15-20 s) until the near wedge is centred and the far one out of its groove, which took about a fifth off the
  tolerance about Y (measured before the landing check read the twin's contacts; it depends on the noise seed).

Then the center step (all six axes) removes the remaining error, and each trial
also reports whether the tool ended seated, within 0.5 mm and 0.5° of the true seat with the opening in
``strategy.opening_window``: the full law can seat beyond the features' reach (a lug turned about Y, whose
wedges rest on its faces, is turned in by the center step's torque feedback). The tolerance is the largest e
that engages, found by bisection between 0 (engaged) and 2 × Table 3.1's value; the reported value is the
smaller of the two signs, with ``seated`` saying whether that trial also seated. The bisection is a sweep
(`ftgrasp.sweep`, design ``bisect``, this module's `capture` as its trial) on a local Dask cluster
(``--workers``) or ``--scheduler``: every case and sign bisects at once.

The feet's flat bottoms (feature C) are taken out of the collision for these runs: a lug displaced towards the
fingers, or turned about X or Y, would otherwise start inside them — the approach and levelling of the real
sequence are what take up those errors, and Table 3.1's cases are the capture of features A and B alone. The
strategy's plausibility checks (which compare with Table 3.1 itself) are not used here.

    python bench/twin_tolerance.py [--steps 7] [--cases I,II,...] [--seed 1] [--workers 2] [--out DIR]

Prints one JSON object: per case the measured tolerance, the thesis's value, their ratio and both signs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from drivers.twin import puma_urdf
from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import FtgraspError
from ftgrasp.hal import GripperCommand
from ftgrasp.report import seat_error
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import center, inward, wait_gripper
from ftgrasp.sweep import spec_from_dict
from ftgrasp.sweep.design import bisection_rounds

sys.path.insert(0, str(Path(__file__).resolve().parent))
from grasp_success import sweep

#: Table 3.1 (SI): case, axis, value, unit for printing
CASES = (("I", "dx", 0.0094, "mm"), ("II", "dy", 0.0086, "mm"), ("III", "dz", 0.00635, "mm"),
         ("IV", "rx", math.radians(11.1), "deg"), ("V", "ry", math.radians(6.3), "deg"),
         ("VI", "rz", math.radians(8.6), "deg"))
SEATED_MM, SEATED_DEG = 0.5, 0.5
#: The axes the arm gives way on while the fingers close (thesis 5.4: Y, Z and about Z, X by the fingers'
#: travel; "the alignment about both the X and Y axis [has] already been performed").
THESIS_5_4 = "[true, true, true, false, false, true]"
#: A contact force this large (N) between the tool and the lug while the open fingers go down to the pre-grasp pose
#: means they came down on it. From the twin's truth (the summed normal forces of the contacts), not the sensor's
#: reading: the testbed sensor's speed-dependent noise alone reads up to 17-24 N on that move (measured with no
#: contact at all), which judged from the reading failed trials at random ("landed" on 4 of 8 probes of +dz).
LANDED = 20.0
#: A wedge or ridge whose apex is within this (m) of the lug's face line has reached it.
REACHED = 0.0005
#: When a trial judges engagement (``--judge``): ``first-reach`` (the default: each feature as its apex arrived at
#: its face), ``first-stop`` (the fingers' first stop) or ``rest`` (the end of the inward motion); see the module
#: doc. Each is its own trial (`TRIALS`: ``twin_tolerance:capture_first_reach``, ...), so the judge is in the
#: sweep's spec and a folder swept with one judge is not resumed with another. Measured on the shipped design,
#: 7 steps, one run each: first-reach dx 9.40, dy 8.87, dz 6.25 mm, rx 10.41, ry 6.01, rz 8.87°; first-stop dx
#: 9.40, dy 9.27, dz 6.45 mm, rx 10.58, ry 6.89, rz 10.75° (10.08-10.75° over earlier runs, as the twin's servo
#: timing changed); rest, before the landing check used the twin's truth: ry 5.32-6.20°, rz 9.27°.
JUDGES = ("first-reach", "first-stop", "rest")
TRIALS = {judge: "twin_tolerance:capture_" + judge.replace("-", "_") for judge in JUDGES}


def features_engaged(world: Any) -> dict[str, Any]:
    """Whether every wedge's apex is in its groove's mouth and every ridge's in its notch's, at both ends.

    From the twin's ground truth: the apex lines in each finger's frame (`drivers.twin.lug.finger_geometry`)
    taken into the true lug frame L. A wedge's apex at (x, z) is in the V-groove's mouth when it has reached the
    face (|x| < a + `REACHED`) between the mouth's edges, |z − zc| < h; a ridge's at (x, y) in the notch's when
    |y| < n. Inside a mouth the flanks, larger by the fit, hold the apex where the clamp has pushed it. ``margin_mm``
    is the smallest slack: negative when a feature missed (−1000 when one has not reached its face).
    """
    slack = [value if reached else -1.0 for reached, value in feature_slack(world)]
    margin = min(slack)
    return {"engaged": bool(margin > 0.0), "margin_mm": round(margin * 1e3, 3)}


def feature_slack(world: Any) -> list[tuple[bool, float]]:
    """Per wedge end and ridge end (each finger's, 8 in all): whether its apex has reached its lug face, and its
    slack in its mouth (m, negative outside it): `features_engaged`'s terms."""
    o = world.scene.lug
    L_inv = spatial.inverse(world.scene.pose)
    a, h, n, zc = o.half_width, o.groove_half_height, o.notch_half_width, -o.groove_depth_z
    zw = o.seat_gap + o.groove_depth_z  # the wedge's line in S's z
    z0, z1 = o.seat_gap + 0.001, o.seat_gap + o.groove_depth_z - 2.0 * h - 0.0005  # the ridge's ends
    wedge, ridge = h + o.fit, n + o.fit
    out: list[tuple[bool, float]] = []
    for link in puma_urdf.FINGER_LINKS:
        T = L_inv @ world.link_pose(link)
        for y in (-0.5 * o.finger_width, 0.5 * o.finger_width):
            x_l, _, z_l = (T @ np.array([-wedge, y, zw, 1.0]))[:3]
            out.append((bool(abs(x_l) < a + REACHED), float(h - abs(z_l - zc))))
        for z in (z0, z1):
            x_l, y_l, _ = (T @ np.array([-ridge, 0.0, z, 1.0]))[:3]
            out.append((bool(abs(x_l) < a + REACHED), float(n - abs(y_l))))
    return out


def first_reach(world: Any) -> tuple[Any, dict[str, Any]]:
    """An ``on_sample`` watcher for the inward motion and what it found: each feature's slack at the tick its
    apex first reached its lug face, the design's own criterion (the tool as it was when each apex arrived);
    ``engagement`` once every feature has arrived (None while one has not)."""
    state: dict[str, Any] = {"slack": {}, "engagement": None}

    def watch(raw: Any, flange: Any) -> None:
        if state["engagement"] is not None:
            return
        first = state["slack"]
        features = feature_slack(world)
        for i, (reached, value) in enumerate(features):
            if reached and i not in first:
                first[i] = value
        if len(first) == len(features):
            margin = min(first.values())
            state["engagement"] = {"engaged": bool(margin > 0.0), "margin_mm": round(margin * 1e3, 3)}

    return watch, state


def _wedge_on_the_lug(world: Any, link: int) -> bool:
    """Whether finger ``link`` touches the lug with its wedge (a contact at the wedge's height in the finger)."""
    o = world.scene.lug
    zw = o.seat_gap + o.groove_depth_z
    F_inv = spatial.inverse(world.link_pose(link))
    for body in world.scene.bodies:
        for c in world.p.getContactPoints(bodyA=world.robot, bodyB=body, linkIndexA=link,
                                          physicsClientId=world.client):
            if abs((F_inv @ np.array([*c[5], 1.0]))[2] - zw) < o.groove_half_height + o.fit + 0.001:
                return True
    return False


def first_stop(world: Any, stopped: float) -> tuple[Any, dict[str, Any]]:
    """An ``on_sample`` watcher for the inward motion and what it found: `features_engaged` at the fingers'
    first stop, the first tick after both wedges have touched the lug at which the opening changed by less than
    ``stopped`` (m a tick)."""
    state: dict[str, Any] = {"both": False, "last": None, "engagement": None}

    def watch(raw: Any, flange: Any) -> None:
        if state["engagement"] is not None or world.jaws is None:
            return
        opening = world.jaws.opening()
        if not state["both"]:
            state["both"] = all(_wedge_on_the_lug(world, link) for link in puma_urdf.FINGER_LINKS)
        elif state["last"] is not None and abs(opening - state["last"]) < stopped:
            state["engagement"] = features_engaged(world)
        state["last"] = opening

    return watch, state


def contact_force(world: Any) -> float:
    """The summed normal force (N) of every contact between the arm (tool, fingers) and the scene's bodies now."""
    return float(sum(c[9] for body in world.scene.bodies
                     for c in world.p.getContactPoints(bodyA=world.robot, bodyB=body, physicsClientId=world.client)))


def capture_first_reach(profile: Any, out: str) -> dict[str, Any]:
    """A sweep's trial (``trial: twin_tolerance:capture_first_reach``): `capture`, each feature judged as its apex
    reaches its face."""
    return capture(profile, out, "first-reach")


def capture_first_stop(profile: Any, out: str) -> dict[str, Any]:
    """A sweep's trial: `capture` judged at the fingers' first stop."""
    return capture(profile, out, "first-stop")


def capture_rest(profile: Any, out: str) -> dict[str, Any]:
    """A sweep's trial: `capture` judged at the end of the inward motion."""
    return capture(profile, out, "rest")


def capture(profile: Any, out: str, judge: str = "first-reach") -> dict[str, Any]:
    """One trial: the lug displaced as ``profile`` says; did the closing fingers engage it, judged by ``judge``
    (`JUDGES`)? The row's verdict: ``ok`` (engaged), the reason (with whether it also seated). Under
    ``first-reach`` a trial whose eight apexes all reached their faces is judged by them even if the inward motion
    then failed (the geometry decided before); one where some never arrived is judged at rest, where a feature off
    its face counts as missed."""
    if judge not in JUDGES:
        raise ValueError(f"judge {judge!r}: one of {', '.join(JUDGES)}")
    s = profile.strategy
    try:
        with Session(profile, "tolerance", out=out) as session:
            opened = wait_gripper(session, GripperCommand.OPEN, "open")
            if not opened.ok:
                return {"ok": False, "failed_step": "open", "reason": opened.reason}
            session.take_bias()
            down = PositionMove.from_settings(profile.motions.move, profile.loop.period,
                                              (0.0, 0.0, s.approach_height - s.seat_offset))
            world = session.context.shared["twin.world"]
            peak = [0.0]

            def watch(raw: Any, flange: Any) -> None:
                peak[0] = max(peak[0], contact_force(world))

            end = session.run(down, on_sample=watch)
            if not end.ok:
                return {"ok": False, "failed_step": "pre-grasp move", "reason": end.reason}
            if peak[0] > LANDED:  # a wedge or ridge came down on the lug: the fingers cannot get there
                return {"ok": False, "failed_step": "pre-grasp move",
                        "reason": f"fingers landed on the lug ({peak[0]:.0f} N)"}
            watch_stop, stop = first_stop(world, profile.motions.grasp.stopped_speed * profile.loop.period)
            watch_reach, reach = first_reach(world)

            def watch_both(raw: Any, flange: Any) -> None:
                watch_stop(raw, flange)
                watch_reach(raw, flange)

            closed = inward(session, on_sample=watch_both)
            at_rest = features_engaged(world)
            judged = reach if judge == "first-reach" else stop if judge == "first-stop" else {"engagement": None}
            engagement = judged["engagement"] or at_rest
            centred = center(session) if closed.ok else closed
            seat = seat_error(session)
            g = session.gripper.read() if session.gripper is not None else None
    except FtgraspError as exc:  # a fault (e.g. the fingers pressing on the lug's top): not captured
        return {"ok": False, "fault": str(exc)[:300]}
    assert seat is not None
    opening = g.opening if g is not None else None
    lo, hi = s.opening_window
    engaged = engagement["engaged"] and (closed.ok or judged["engagement"] is not None)
    seated = (seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG and opening is not None
              and lo <= opening <= hi)
    return {"ok": bool(engaged), "failed_step": None if engaged else "inward finger motion",
            "reason": f"{'seated' if seated else 'not seated'}; margin {engagement['margin_mm']} mm as judged, "
                      f"{(reach['engagement'] or {}).get('margin_mm')} mm as each apex arrived, "
                      f"{(stop['engagement'] or {}).get('margin_mm')} mm at the first stop, "
                      f"{at_rest['margin_mm']} mm at rest; inward: {closed.reason}; "
                      f"center: {centred.reason}",
            "seat_position_mm": seat["position_mm"], "seat_rotation_deg": seat["rotation_deg"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=7, help="bisection steps per case and sign")
    ap.add_argument("--cases", default="I,II,III,IV,V,VI", help="which of Table 3.1's cases")
    ap.add_argument("--seed", type=int, default=1, help="sensor noise seed")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: every core)")
    ap.add_argument("--scheduler", default=None, help="an existing Dask cluster (tcp://HOST:8786)")
    ap.add_argument("--out", default=None, help="keep the sweep's folder here")
    ap.add_argument("--verbose", action="store_true", help="include every trial")
    ap.add_argument("--judge", choices=JUDGES, default="first-reach",
                    help="when engagement is judged (see JUDGES)")
    ap.add_argument("--select", default=THESIS_5_4,
                    help="the axes the arm gives way on while the fingers close (motions.grasp.select; default "
                         "thesis 5.4's: X, Y, Z and about Z)")
    args = ap.parse_args()
    wanted = [c for c in CASES if c[0] in set(args.cases.split(","))]
    spec = {"name": "twin-tolerance", "command": "grasp", "trial": TRIALS[args.judge], "seed": args.seed,
            "set": ["drivers.ft.options.scene.lug.colliding_feet=false", f"motions.grasp.select={args.select}"],
            "design": {"kind": "bisect", "axes": [c[1] for c in wanted], "low": 0.0, "high": 2.0,
                       "steps": args.steps}}
    rows = sweep(spec, args.out, args.workers, args.scheduler)
    _, state = bisection_rounds(spec_from_dict(spec), rows)
    out: dict[str, Any] = {"judge": args.judge, "cases": {}}
    for case, axis, bound, unit in wanted:
        scale = 1e3 if unit == "mm" else math.degrees(1.0)
        sides = {sign: state.get(f"{axis}{sign}", {}) for sign in "+-"}
        lows = {sign: float(v.get("low") or 0.0) for sign, v in sides.items()}
        weaker = min(lows, key=lambda k: lows[k])
        measured = lows[weaker] * bound
        at = next((r for r in rows if r["probe"] == f"{axis}{weaker}" and r["ok"]
                   and abs((r["fraction_probe"] or 0.0) - lows[weaker]) < 1e-9), None)
        resolution = max(float(v.get("high") or v.get("low") or 0.0) - float(v.get("low") or 0.0)
                         for v in sides.values())
        entry: dict[str, Any] = {
            "axis": axis, "unit": unit, "measured": round(measured * scale, 3),
            "thesis": round(bound * scale, 3), "ratio": round(measured / bound, 3),
            "plus": round(lows["+"] * bound * scale, 3), "minus": round(lows["-"] * bound * scale, 3),
            "resolution": round(resolution * bound * scale, 3),
            "seated": None if at is None else str(at["reason"]).startswith("seated"),
            "seat_mm": None if at is None else at["seat_position_mm"],
            "seat_deg": None if at is None else at["seat_rotation_deg"],
        }
        if args.verbose:
            entry["trials"] = [{k: r[k] for k in ("probe", "round", "fraction_probe", "ok", "reason")}
                               for r in rows if r["probe"] and r["probe"][:2] == axis]
        out["cases"][case] = entry
    ratios = [c["ratio"] for c in out["cases"].values()]
    out["within_25_percent"] = bool(ratios) and all(0.75 <= r <= 1.25 for r in ratios)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
