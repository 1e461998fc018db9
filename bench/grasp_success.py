"""The whole grasp on the twin's lug from random pose errors within ± 50 % of every Table 3.1 bound at once.

Trial k draws the lug's pose error with ``drivers.ft.options.scene.seed = seed + k`` (uniform per axis within
± ``error_fraction`` × ``error_bounds``, the twin profile's 0.5 × Table 3.1) and runs `ftgrasp.strategy.grasp.grasp`
with the default twin profile (28 ms, the testbed's parameters, the LORD sensor model). A success is a grasp the
controller reports seated; each success's seat is measured against the twin's true lug.

    python bench/grasp_success.py [--trials 50] [--seed 1] [--jobs 2] [--fraction 0.5] [--switches-only]

``--switches-only`` sets the twin gripper's ``opening_readout: false``: a valve gripper with reed switches only,
so the inward motion ends on the cylinder's stall and verify decides from the switches, the seat lift, the wrench
and the pose (the same seeds as without it, for a like-for-like success rate).

Prints one JSON object: ``trials``, ``success_rate``, ``seated_pos_mm_max`` and ``seated_rot_deg_max`` over the
successes, ``false_success`` (reported seated but not within 0.5 mm and 0.5° of the true seat), the failures
with their step and reason, and the wall time per trial.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from ftgrasp.errors import FtgraspError
from ftgrasp.profile import load_profile
from ftgrasp.report import ground_truth, seat_error
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import grasp

SEATED_MM, SEATED_DEG = 0.5, 0.5
#: The override that makes the twin gripper a reed-switches-only valve gripper (``--switches-only``).
SWITCHES_ONLY = "drivers.gripper.options.opening_readout=false"


def trial(overrides: list[str], out: str) -> dict[str, Any]:
    """One grasp with ``overrides`` on the twin profile: reported outcome, the failed step, the true seat."""
    t0 = time.perf_counter()
    profile = load_profile("twin", overrides)
    steps: list[Any] = []
    seat = None
    fault = None
    error: dict[str, float] = {}
    try:
        with Session(profile, "grasp", out=out) as session:
            truth = ground_truth(session) or {}
            error = truth.get("pose_error", {})
            steps = grasp(session)
            seat = seat_error(session)
    except FtgraspError as exc:
        fault = str(exc)
    ok = bool(steps) and steps[-1].step == "verify" and all(s.ok for s in steps) and fault is None
    failed = next((s for s in steps if not s.ok), None)
    seated = seat is not None and seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG
    lift = steps[-1].evidence.get("seat_lift_mm") if steps and steps[-1].step == "verify" else None
    return {"overrides": overrides, "ok": ok, "seated": bool(seated), "seat": seat, "fault": fault,
            "seat_lift_mm": lift,
            "error": {k: round(v * 1e3, 3) if k[0] == "d" else round(math.degrees(v), 3) for k, v in error.items()},
            "failed_step": None if failed is None else failed.step,
            "reason": None if failed is None else failed.reason, "wall_s": round(time.perf_counter() - t0, 2)}


def run_trials(overrides: list[list[str]], jobs: int) -> list[dict[str, Any]]:
    with tempfile.TemporaryDirectory() as out:
        if jobs <= 1:
            return [trial(o, out) for o in overrides]
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            return list(pool.map(trial, overrides, [out] * len(overrides)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1, help="trial k uses drivers.ft.options.scene.seed = seed + k")
    ap.add_argument("--fraction", type=float, default=0.5, help="errors within ± this × Table 3.1")
    ap.add_argument("--jobs", type=int, default=2, help="trials run in this many processes")
    ap.add_argument("--switches-only", action="store_true", help="the twin gripper without its opening readout")
    args = ap.parse_args()
    mode = [SWITCHES_ONLY] if args.switches_only else []
    overrides = [[f"drivers.ft.options.scene.seed={args.seed + k}",
                  f"drivers.ft.options.scene.error_fraction={args.fraction}",
                  f"drivers.ft.options.seed={args.seed + k}", *mode] for k in range(args.trials)]
    t0 = time.perf_counter()
    results = run_trials(overrides, args.jobs)
    wins = [r for r in results if r["ok"]]
    out = {
        "trials": len(results),
        "success_rate": round(len(wins) / len(results), 4) if results else None,
        "seated_pos_mm_max": max((r["seat"]["position_mm"] for r in wins), default=None),
        "seated_rot_deg_max": max((r["seat"]["rotation_deg"] for r in wins), default=None),
        "false_success": sum(1 for r in wins if not r["seated"]),
        "seat_lift_mm_range": [min((r["seat_lift_mm"] for r in wins if r["seat_lift_mm"] is not None), default=None),
                               max((r["seat_lift_mm"] for r in wins if r["seat_lift_mm"] is not None), default=None)],
        "error_fraction": args.fraction,
        "gripper": "switches only" if args.switches_only else "opening readout",
        "failures": [{k: r[k] for k in ("overrides", "error", "failed_step", "reason", "fault", "seat", "seat_lift_mm")}
                     for r in results if not r["ok"]],
        "wall_s_per_trial": round(sum(r["wall_s"] for r in results) / max(1, len(results)), 2),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
