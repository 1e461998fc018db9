"""The whole grasp on the twin's lug from random pose errors within ± a fraction of every Table 3.1 bound at once.

A thin front end over `ftgrasp.sweep`: a ``uniform`` design (``--trials`` points drawn uniformly per axis within
± ``--fraction`` × Table 3.1, numpy's generator seeded with ``--seed``), each trial `ftgrasp.strategy.grasp.grasp`
on the default twin profile (28 ms, the testbed's parameters, the LORD sensor model) with its own noise seed, run
on a local Dask cluster (``--workers``, default every core) or ``--scheduler tcp://HOST:8786``. A success is a
grasp the controller reports seated; each success's seat is measured against the twin's true lug.

    python bench/grasp_success.py [--trials 50] [--seed 1] [--fraction 0.5] [--workers 2] [--switches-only]
                                  [--out DIR]

``--switches-only`` sets the twin gripper's ``opening_readout: false``: a valve gripper with reed switches only,
so the inward motion ends on the cylinder's stall and verify decides from the switches, the seat lift, the wrench
and the pose (the same points as without it, for a like-for-like success rate). ``--out`` keeps the sweep's folder
(its table resumes a stopped run, and ``ftgrasp sweep report DIR`` draws its figures).

Prints one JSON object: ``trials``, ``success_rate``, ``seated_pos_mm_max`` and ``seated_rot_deg_max`` over the
successes, ``false_success`` (reported seated but not within 0.5 mm and 0.5° of the true seat), the failures
with their step and reason, and the wall time per trial.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ftgrasp.sweep import run_sweep, spec_from_dict

#: The override that makes the twin gripper a reed-switches-only valve gripper (``--switches-only``).
SWITCHES_ONLY = "drivers.gripper.options.opening_readout=false"
ERRORS = ("dx_mm", "dy_mm", "dz_mm", "rx_deg", "ry_deg", "rz_deg")


def sweep(spec: dict[str, Any], out: str | None, workers: int | None, scheduler: str | None) -> list[dict[str, Any]]:
    """Run ``spec`` (a sweep spec as a dict) and return its rows; in a temporary folder unless ``out``."""
    with contextlib.ExitStack() as stack:
        folder = out or stack.enter_context(tempfile.TemporaryDirectory(prefix="ftgrasp-bench-"))
        return run_sweep(spec_from_dict(spec), Path(folder), workers=workers, scheduler=scheduler).rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1, help="the design's seed; trial k's noise seed is seed + k")
    ap.add_argument("--fraction", type=float, default=0.5, help="errors within ± this × Table 3.1")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: every core)")
    ap.add_argument("--scheduler", default=None, help="an existing Dask cluster (tcp://HOST:8786)")
    ap.add_argument("--switches-only", action="store_true", help="the twin gripper without its opening readout")
    ap.add_argument("--out", default=None, help="keep the sweep's folder here")
    args = ap.parse_args()
    spec = {"name": "grasp-success", "command": "grasp", "seed": args.seed,
            "set": [SWITCHES_ONLY] if args.switches_only else [],
            "design": {"kind": "uniform", "n": args.trials, "fraction": args.fraction, "seed": args.seed}}
    t0 = time.perf_counter()
    rows = sweep(spec, args.out, args.workers, args.scheduler)
    wins = [r for r in rows if r["ok"]]
    print(json.dumps({
        "trials": len(rows),
        "success_rate": round(len(wins) / len(rows), 4) if rows else None,
        "seated_pos_mm_max": max((r["seat_position_mm"] for r in wins if r["seat_position_mm"] is not None),
                                 default=None),
        "seated_rot_deg_max": max((r["seat_rotation_deg"] for r in wins if r["seat_rotation_deg"] is not None),
                                  default=None),
        "false_success": sum(1 for r in rows if r["false_success"]),
        "needed_retry": sum(1 for r in wins if (r["attempts"] or 1) > 1),
        "seat_lift_mm_range": [min((r["seat_lift_mm"] for r in wins if r["seat_lift_mm"] is not None), default=None),
                               max((r["seat_lift_mm"] for r in wins if r["seat_lift_mm"] is not None), default=None)],
        "error_fraction": args.fraction,
        "gripper": "switches only" if args.switches_only else "opening readout",
        "failures": [{"row": r["row"], "error": {k: round(r[k], 3) for k in ERRORS}, "failed_step": r["failed_step"],
                      "reason": r["reason"], "fault": r["fault"], "crashed": r["crashed"],
                      "seat_mm": r["seat_position_mm"], "seat_deg": r["seat_rotation_deg"]}
                     for r in rows if not r["ok"]],
        "wall_s_per_trial": round(sum(r["wall_s"] or 0.0 for r in rows) / max(1, len(rows)), 2),
        "wall_s": round(time.perf_counter() - t0, 1),
    }))
    return None


if __name__ == "__main__":
    sys.exit(main())
