"""Does `ftgrasp level` ever say ok when the tool is not flush? On the twin's lug, from tilts anywhere within ±
100 % of Table 3.1's X and Y bounds (11.1°, 6.3°) with random offsets within the X, Y and Z bounds.

Levelling on the lug is where identification is hard: the fingers, not a flat face, meet the lug, and a first
contact off the finger-bottom plane (a wedge or ridge on the lug's top or a face) gives a wrench whose point on
that plane is far from where the tool really touches. The trials look where it is hard: the four corners of the
(rx, ry) box at ± 100 % (each with a random offset), its four edge midpoints, then uniform draws inside it.

A **false ok** is a level that reports ok while the true residual tilt between the finger bottoms and the lug top
(`ftgrasp.report.residual_tilt_deg`, the twin's truth) is above ``--flush`` (0.5°). Prints one JSON object:
trials, ok, false_ok, the worst residual tilt among the oks, how the refusals were named, and every false ok.

    python bench/level_honesty.py [--trials 24] [--seed 1] [--flush 0.5]
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import tempfile
import time
from typing import Any

import numpy as np

from ftgrasp.errors import FtgraspError
from ftgrasp.profile import load_profile
from ftgrasp.report import Report, residual_tilt_deg
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import after_opening
from ftgrasp.strategy.level import level

#: Thesis Table 3.1, the single-axis tolerances: dx, dy, dz (mm) and rx, ry (deg).
BOUNDS = {"dx": 0.37 * 25.4, "dy": 0.34 * 25.4, "dz": 0.25 * 25.4, "rx": 11.1, "ry": 6.3}


def poses(trials: int, seed: int) -> list[dict[str, float]]:
    """The corners of the (rx, ry) box, its edge midpoints, then uniform draws; offsets uniform in ± the bounds."""
    rng = np.random.default_rng(seed)
    frame = [(sx, sy) for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)] + [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0),
                                                                      (-1.0, 0.0)]
    out = []
    for k in range(trials):
        sx, sy = frame[k] if k < len(frame) else (rng.uniform(-1, 1), rng.uniform(-1, 1))
        pose = {"rx": sx * BOUNDS["rx"], "ry": sy * BOUNDS["ry"]}
        pose.update({a: float(rng.uniform(-1, 1) * BOUNDS[a]) for a in ("dx", "dy", "dz")})
        out.append(pose)
    return out


def trial(pose: dict[str, float], out: str, extra: list[str]) -> dict[str, Any]:
    error = [f"drivers.ft.options.scene.error.{a}={v!r} {'mm' if a[0] == 'd' else 'deg'}" for a, v in pose.items()]
    overrides = [*extra, *error]
    session = Session(load_profile("twin", overrides), "level", out=out)
    report = Report(session)
    steps: list[Any] = []
    fault = None
    tilt = math.nan
    try:
        with session:
            steps = after_opening(session, level)
            tilt = residual_tilt_deg(session) or math.nan
    except FtgraspError as exc:
        fault = str(exc)
    steps = steps or list(session.steps)
    ok = bool(steps) and all(s.ok for s in steps) and steps[-1].step == "level" and fault is None
    failed = next((s for s in steps if not s.ok), None)
    summary = report.summary()
    identify = next((s for s in steps if s.step == "identify"), None)
    ev = identify.evidence if identify is not None else {}
    true = report.true_contact
    off = (math.hypot(ev["point_mm"][0] - true[0] * 1e3, ev["point_mm"][1] - true[1] * 1e3)
           if true is not None and "point_mm" in ev and all(math.isfinite(v) for v in ev["point_mm"]) else None)
    return {"pose": {k: round(v, 3) for k, v in pose.items()}, "ok": ok, "residual_tilt_deg": round(tilt, 3),
            "failed_step": None if failed is None else failed.step,
            "reason": fault if fault is not None else (None if failed is None else failed.reason),
            "identify": None if identify is None else identify.reason, "lean_deg": ev.get("lean_deg"),
            "true_contact_z_mm": None if true is None else round(true[2] * 1e3, 2),
            "identified_off_mm": None if off is None else round(off, 2),
            "scene": (summary.get("ground_truth") or {}).get("scene")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=24)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flush", type=float, default=0.5, help="a residual tilt above this (deg) is not flush")
    ap.add_argument("--verbose", action="store_true", help="include every trial")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a profile override for every trial (e.g. motions.level.max_friction=0.6)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        rows = [trial(p, out, a.overrides) for p in poses(a.trials, a.seed)]
    oks = [r for r in rows if r["ok"]]
    false_ok = [r for r in oks if not r["residual_tilt_deg"] <= a.flush]  # NaN (no truth) counts as false
    refusals = collections.Counter(f"{r['failed_step']}: {str(r['reason']).split(':')[0]}" for r in rows
                                   if not r["ok"])
    print(json.dumps({
        "trials": len(rows), "ok": len(oks), "false_ok": len(false_ok), "flush_deg": a.flush,
        "ok_residual_deg_max": max((r["residual_tilt_deg"] for r in oks), default=None),
        "refused": dict(refusals), "false_oks": false_ok,
        "corners_ok": sum(r["ok"] for r in rows[:4]), "wall_s": round(time.perf_counter() - t0, 1),
        **({"rows": rows} if a.verbose else {})}))


if __name__ == "__main__":
    main()
