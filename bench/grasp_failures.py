"""Grasps that must fail: the lug displaced by 1.5 × a Table 3.1 bound on one axis at a time (thesis 3.3).

Beyond a bound the design guarantees no grasp, and the wrench of a failed grasp can look like a good one's, so
the controller must report every such grasp failed — never seated. Per axis, ``--trials`` grasps alternate the
error's sign and vary the sensor's noise seed, the other axes at zero; each runs `ftgrasp.strategy.grasp.grasp`
on the default twin profile.

A *false success* is a grasp reported seated with the error outside the tolerance; *detected* is a grasp
reported failed (by the contact check after approach and levelling, the inward finger motion, or verify). Also
printed: which step caught each axis's errors, and how many of the trials the twin's physics actually seated
(the approach and levelling take up Z and tilt errors, so those can be physically seated and are still beyond
what the design promises).

    python bench/grasp_failures.py [--trials 20] [--factor 1.5] [--jobs 2] [--axes dx,dy,...] [--switches-only]

``--switches-only``: the twin gripper without its opening readout (reed switches only; see grasp_success.py).

Prints one JSON object: ``{"false_success": 0, "detected_rate": ..., "per_axis": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from grasp_success import SWITCHES_ONLY, run_trials

BOUNDS = {"dx": 0.0094, "dy": 0.0086, "dz": 0.00635, "rx": math.radians(11.1), "ry": math.radians(6.3),
          "rz": math.radians(8.6)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="trials per axis")
    ap.add_argument("--factor", type=float, default=1.5, help="error = factor × the Table 3.1 bound")
    ap.add_argument("--axes", default="dx,dy,dz,rx,ry,rz")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--switches-only", action="store_true", help="the twin gripper without its opening readout")
    args = ap.parse_args()
    mode = [SWITCHES_ONLY] if args.switches_only else []
    axes = args.axes.split(",")
    overrides = []
    for axis in axes:
        unit = "m" if axis[0] == "d" else "rad"
        for k in range(args.trials):
            sign = 1.0 if k % 2 == 0 else -1.0
            value = sign * args.factor * BOUNDS[axis]
            overrides.append([f"drivers.ft.options.scene.error.{axis}={value!r} {unit}",
                              f"drivers.ft.options.seed={args.seed + k}", *mode])
    t0 = time.perf_counter()
    results = run_trials(overrides, args.jobs)
    per_axis: dict[str, Any] = {}
    for i, axis in enumerate(axes):
        rs = results[i * args.trials:(i + 1) * args.trials]
        per_axis[axis] = {
            "trials": len(rs), "error": round(args.factor * BOUNDS[axis] * (1e3 if axis[0] == "d" else
                                                                           math.degrees(1.0)), 3),
            "unit": "mm" if axis[0] == "d" else "deg",
            "reported_seated": sum(r["ok"] for r in rs),
            "detected": sum(not r["ok"] for r in rs),
            "physically_seated": sum(r["seated"] for r in rs),
            "seat_lift_mm": sorted(r["seat_lift_mm"] for r in rs if r["seat_lift_mm"] is not None),
            "caught_by": dict(Counter((f"{r['failed_step']}: {r['reason']}" if r["failed_step"] else
                                       f"fault: {r['fault']}")[:90] for r in rs if not r["ok"])),
        }
    total = len(results)
    false_success = sum(r["ok"] for r in results)
    print(json.dumps({"false_success": false_success,
                      "detected_rate": round(sum(not r["ok"] for r in results) / total, 4) if total else None,
                      "factor": args.factor, "trials": total,
                      "gripper": "switches only" if args.switches_only else "opening readout", "per_axis": per_axis,
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
