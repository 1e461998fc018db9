"""The sweep engine's throughput on one Dask worker against two, on the same trials, in one run.

The same ``--trials`` trials (a ``uniform`` design within ± 0.5 × Table 3.1, each a whole ``--command`` on the twin
profile) run twice on a local Dask cluster, first with one worker process, then with two, each into a folder of
its own. Throughput is trials per minute of wall time from the sweep's start (cluster start-up included) to its
last row (16 trials by default: with 3 s grasps, 8 left a worker idle at the end for a tenth of the run). The
distributed path's overhead per trial is what the wall time holds beyond the trials' own:
(wall × workers − Σ trial wall) / trials, against the mean trial's wall time (the cluster's start, the scheduling,
the rows' transfer and writes, a worker idle at the end).

    python bench/sweep_scaling.py [--trials 16] [--command grasp]

Prints one JSON object: per worker count the wall time, throughput and overhead; ``speedup_2_vs_1`` and
``overhead_fraction_2`` (the targets: at least 1.7 and at most 0.10).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from ftgrasp.sweep import run_sweep, spec_from_dict


def one(spec: dict[str, Any], workers: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="ftgrasp-scaling-") as folder:
        t0 = time.perf_counter()
        result = run_sweep(spec_from_dict(spec), Path(folder), workers=workers)
        wall = time.perf_counter() - t0
    rows = result.rows
    own = sum(float(r["wall_s"] or 0.0) for r in rows)
    mean = own / len(rows) if rows else 0.0
    overhead = (wall * workers - own) / len(rows) if rows else 0.0
    return {"workers": workers, "trials": len(rows), "wall_s": round(wall, 2),
            "trials_per_min": round(60.0 * len(rows) / wall, 2), "trial_wall_s_mean": round(mean, 3),
            "overhead_s_per_trial": round(overhead, 3),
            "overhead_fraction": round(overhead / mean, 4) if mean else None,
            "ok": sum(1 for r in rows if r["ok"]), "false_success": sum(1 for r in rows if r["false_success"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--command", default="grasp", choices=["grasp", "level", "approach"])
    args = ap.parse_args()
    spec = {"name": "scaling", "command": args.command,
            "design": {"kind": "uniform", "n": args.trials, "fraction": 0.5, "seed": 3}}
    runs = [one(spec, 1), one(spec, 2)]
    print(json.dumps({"cores": os.cpu_count(), "command": args.command, "runs": runs,
                      "speedup_2_vs_1": round(runs[1]["trials_per_min"] / runs[0]["trials_per_min"], 3),
                      "overhead_fraction_2": runs[1]["overhead_fraction"]}))


if __name__ == "__main__":
    main()
