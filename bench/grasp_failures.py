"""Grasps that must fail: the lug displaced by 1.5 × a Table 3.1 bound on one axis at a time (thesis 3.3).

Beyond a bound the design guarantees no grasp, and the wrench of a failed grasp can look like a good one's, so
the controller must report every such grasp failed — never seated. A thin front end over `ftgrasp.sweep`: a
``points`` design with, per axis, the error at ± ``--factor`` × its bound (the other axes at zero), each repeated
``--trials`` / 2 times with its own sensor noise seed; each trial `ftgrasp.strategy.grasp.grasp` on the default
twin profile, on a local Dask cluster (``--workers``) or ``--scheduler``.

A *false success* is a grasp reported seated with the error outside the tolerance; *detected* is a grasp
reported failed (by the contact check after approach and levelling, the inward finger motion, or verify). Also
printed: which step caught each axis's errors, and how many of the trials the twin's physics actually seated
(the approach and levelling take up Z and tilt errors, so those can be physically seated and are still beyond
what the design promises).

    python bench/grasp_failures.py [--trials 20] [--factor 1.5] [--workers 2] [--axes dx,dy,...] [--switches-only]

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

from grasp_success import SWITCHES_ONLY, sweep

from ftgrasp.sweep.spec import TABLE_3_1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="trials per axis (half of each sign)")
    ap.add_argument("--factor", type=float, default=1.5, help="error = factor × the Table 3.1 bound")
    ap.add_argument("--axes", default="dx,dy,dz,rx,ry,rz")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: every core)")
    ap.add_argument("--scheduler", default=None, help="an existing Dask cluster (tcp://HOST:8786)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--switches-only", action="store_true", help="the twin gripper without its opening readout")
    ap.add_argument("--out", default=None, help="keep the sweep's folder here")
    args = ap.parse_args()
    axes = args.axes.split(",")
    points = [{axis: sign * args.factor * TABLE_3_1[axis]} for axis in axes for sign in (1.0, -1.0)]
    spec = {"name": "grasp-failures", "command": "grasp", "seed": args.seed, "repeats": max(1, args.trials // 2),
            "set": [SWITCHES_ONLY] if args.switches_only else [], "design": {"kind": "points", "points": points}}
    t0 = time.perf_counter()
    rows = sweep(spec, args.out, args.workers, args.scheduler)
    per_axis: dict[str, Any] = {}
    for axis in axes:
        rs = [r for r in rows if abs(r[f"f_{axis}"]) > 0]
        per_axis[axis] = {
            "trials": len(rs),
            "error": round(args.factor * TABLE_3_1[axis] * (1e3 if axis[0] == "d" else math.degrees(1.0)), 3),
            "unit": "mm" if axis[0] == "d" else "deg",
            "reported_seated": sum(bool(r["ok"]) for r in rs),
            "detected": sum(not r["ok"] for r in rs),
            "physically_seated": sum(r["true_ok"] is True for r in rs),
            "seat_lift_mm": sorted(r["seat_lift_mm"] for r in rs if r["seat_lift_mm"] is not None),
            "caught_by": dict(Counter((f"{r['failed_step']}: {r['reason']}" if r["failed_step"] else
                                       f"fault: {r['fault'] or r['crashed']}")[:90] for r in rs if not r["ok"])),
        }
    total = len(rows)
    print(json.dumps({"false_success": sum(bool(r["ok"]) for r in rows),
                      "detected_rate": round(sum(not r["ok"] for r in rows) / total, 4) if total else None,
                      "factor": args.factor, "trials": total,
                      "gripper": "switches only" if args.switches_only else "opening readout", "per_axis": per_axis,
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
