"""The capture region in six dimensions: the sweeps of ``bench/sweeps/`` on the twin's default profile (28 ms).

- ``corners-0.6``: all 64 sign combinations of ± 0.6 × every Table 3.1 bound at once;
- ``uniform-0.8``: 64 points uniform within ± 0.8 × every bound;
- ``corners-1.0``: the 64 corners at ± 1.0 ×;
- ``outside``: 32 points uniform within ± 2 × every bound (the largest error of nearly each 1.2-2 × its bound).

Each runs as `ftgrasp sweep` does (a local Dask cluster, ``--workers``, or ``--scheduler``) into
``--out``/NAME, so a stopped bench resumes where it stopped, and leaves its figures there.

    python bench/capture_region.py [--only corners-0.6,...] [--out sweeps] [--workers 2]

Prints one JSON object: per sweep its trials, success rate (reported seated and truly so), false successes,
how many successes needed a retry, and the failing steps; then ``corners_0_6_seated``, ``uniform_0_8_seated``,
``corners_1_0_seated`` and ``false_success_total`` (targets: ≥ 0.95, ≥ 0.95, measured, 0).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from ftgrasp.sweep import load_spec, run_sweep, write_report

SWEEPS = ("corners-0.6", "uniform-0.8", "corners-1.0", "outside")
HERE = Path(__file__).resolve().parent / "sweeps"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SWEEPS), help="which sweeps, comma-separated")
    ap.add_argument("--out", default="sweeps", help="the sweeps' folders go under this")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: every core)")
    ap.add_argument("--scheduler", default=None, help="an existing Dask cluster (tcp://HOST:8786)")
    args = ap.parse_args()
    out: dict[str, Any] = {"sweeps": {}}
    t0 = time.perf_counter()
    for name in args.only.split(","):
        spec = load_spec(HERE / f"{name}.yaml")
        result = run_sweep(spec, Path(args.out) / name, workers=args.workers, scheduler=args.scheduler)
        summary = write_report(result.folder, spec)
        out["sweeps"][name] = {k: summary[k] for k in ("trials", "success", "success_rate", "reported_ok",
                                                       "false_success", "needed_retry", "failed_steps",
                                                       "by_fraction", "figures")}
    rate = {name: out["sweeps"].get(name, {}).get("success_rate") for name in SWEEPS}
    out.update(corners_0_6_seated=rate["corners-0.6"], uniform_0_8_seated=rate["uniform-0.8"],
               corners_1_0_seated=rate["corners-1.0"],
               false_success_total=sum(s["false_success"] for s in out["sweeps"].values()),
               wall_s=round(time.perf_counter() - t0, 1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
