"""The twin lug's single-axis tolerances, measured in the physics, beside the thesis's Table 3.1.

Table 3.1 gives, for each axis alone, the largest error of the lug's pose for which the grasp is still
mechanically feasible when the fingers close from the nominal pre-grasp pose (3.3: "Assuming the fingers are
brought within the tolerances ..., a grasp is mechanically feasible"). Measured here the same way, per case and
sign: the arm takes the fingers (open) to where a seated lug would have them if the lug were where the
controller believes (``strategy.approach_height − seat_offset`` below the approach point), the lug really being
displaced by e on that one axis; the fingers close with the grasp's direct force feedback (inward finger motion,
then center), and the trial counts as captured when the tool ends within 0.5 mm and 0.5° of the true seat with
the finger opening in ``strategy.opening_window``. The tolerance is the largest e that is captured, found by
bisection between 0 (captured) and 2 × Table 3.1's value; the reported value is the smaller of the two signs.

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

from ftgrasp.control.move import PositionMove
from ftgrasp.errors import FtgraspError
from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import center, inward, seat_error, wait_gripper

#: Table 3.1 (SI): case, axis, value, unit for printing
CASES = (("I", "dx", 0.0094, "mm"), ("II", "dy", 0.0086, "mm"), ("III", "dz", 0.00635, "mm"),
         ("IV", "rx", math.radians(11.1), "deg"), ("V", "ry", math.radians(6.3), "deg"),
         ("VI", "rz", math.radians(8.6), "deg"))
SEATED_MM, SEATED_DEG = 0.5, 0.5
#: A force this large (N) while the open fingers go down to the pre-grasp pose means they came down on the lug.
LANDED = 20.0


def captured(axis: str, error: float, seed: int, out: str) -> dict[str, Any]:
    """One trial: the lug displaced by ``error`` on ``axis`` (m or rad); did the closing fingers seat it?"""
    unit = "m" if axis[0] == "d" else "rad"
    profile = load_profile("twin", [f"twin.error.{axis}={error!r} {unit}",
                                    "drivers.ft.options.scene.lug.colliding_feet=false",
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
            centred = center(session) if closed.ok else closed
            seat = seat_error(session)
            g = session.gripper.read() if session.gripper is not None else None
    except FtgraspError as exc:  # a fault (e.g. the fingers pressing on the lug's top): not captured
        return {**result, "ok": False, "why": f"fault: {exc}"}
    assert seat is not None
    opening = g.opening if g is not None else None
    lo, hi = s.opening_window
    in_window = opening is not None and lo <= opening <= hi
    ok = seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG and in_window
    return {**result, "ok": bool(ok), "seat": seat, "opening_mm": None if opening is None else opening * 1e3,
            "closed": closed.reason, "center": centred.reason}


def tolerance(axis: str, bound: float, sign: float, steps: int, seed: int, out: str) -> dict[str, Any]:
    """Bisect the largest captured |error| in direction ``sign`` between 0 and 2 × ``bound``."""
    lo, hi = 0.0, 2.0 * bound
    first = captured(axis, sign * hi, seed, out)
    if first["ok"]:
        return {"tolerance": hi, "note": "captured at twice the thesis's value", "trials": [first]}
    trials = [first]
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        t = captured(axis, sign * mid, seed, out)
        trials.append(t)
        if t["ok"]:
            lo = mid
        else:
            hi = mid
    return {"tolerance": lo, "resolution": hi - lo, "trials": trials}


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
            measured = min(r["tolerance"] for r in sides.values())
            entry: dict[str, Any] = {
                "axis": axis, "unit": unit, "measured": round(measured * scale, 3),
                "thesis": round(bound * scale, 3), "ratio": round(measured / bound, 3),
                "plus": round(sides["+"]["tolerance"] * scale, 3), "minus": round(sides["-"]["tolerance"] * scale, 3),
                "resolution": round(max(r.get("resolution", 0.0) for r in sides.values()) * scale, 3),
            }
            if args.verbose:
                entry["trials"] = {k: v["trials"] for k, v in sides.items()}
            out["cases"][case] = entry
    ratios = [c["ratio"] for c in out["cases"].values()]
    out["within_25_percent"] = bool(ratios) and all(0.75 <= r <= 1.25 for r in ratios)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
