"""Gravity compensation on the twin: calibrate the payload with `ftgrasp calibrate`'s procedure, then turn the
tool to random orientations within ±30° and measure what is left of its weight in the processed wrench.

The twin's tool hangs 1 kg below the wrist sensor. With compensation the residual force should stay within 2 %
of that weight; without it (bias only, as on the testbed) it grows with the tilt. Prints one JSON object.

    python bench/twin_gravity.py [--poses 50] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.calibrate import calibrate

CELL = ["drivers.ft.options.scene.name=block", "drivers.ft.options.scene.clearance=150 mm", "limits.tilt_cone=40 deg",
        "calibrate.cone=30 deg", "bias.samples=150", "filter.kind=none", "motions.move.angular_speed=20 deg/s"]


def residuals(profile_overrides: list[str], orientations: list[np.ndarray], out: str) -> np.ndarray:
    profile = load_profile("twin", profile_overrides)
    forces = []
    with Session(profile, "gravity", out=out) as s:
        s.take_bias()
        start = s.tool_cmd[:3, :3].copy()
        for R_rel in orientations:
            r = spatial.log_so3(s.tool_cmd[:3, :3].T @ (start @ R_rel))
            s.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (0, 0, 0), tuple(r)))
            s.run(Hold(20))
            acc: list[np.ndarray] = []
            s.run(Hold(100), on_sample=lambda w, f, acc=acc: acc.append(s.pipeline.tool[:3].copy()))
            forces.append(np.linalg.norm(np.mean(acc[1:], axis=0)))
    return np.array(forces)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quantise", choices=["on", "off"], default="off",
                    help="the testbed sensor's 1 FTU counts (1.39 N: 14 %% of this 1 kg tool's weight)")
    a = ap.parse_args()
    CELL.append(f"drivers.ft.options.testbed.quantise={'true' if a.quantise == 'on' else 'false'}")
    rng = np.random.default_rng(a.seed)
    orientations = []
    for _ in range(a.poses):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        orientations.append(spatial.exp_so3(axis * math.radians(rng.uniform(0.0, 30.0))))
    with tempfile.TemporaryDirectory() as out:
        payload_file = Path(out) / "payload.yaml"
        with Session(load_profile("twin", CELL), "calibrate", out=out) as s:
            fit = calibrate(s, payload_file).fit
        weight = fit.mass * 9.80665
        comp = residuals([*CELL, f"payload.file={payload_file}"], orientations, out)
        nocomp = residuals([*CELL, "gravity.compensate=false"], orientations, out)
    print(json.dumps({"poses": a.poses, "quantise_1_ftu": a.quantise == "on", "mass_kg": round(fit.mass, 4),
                      "com_mm": [round(v * 1e3, 2) for v in fit.com],
                      "residual_pct_of_weight_max_comp": round(float(comp.max() / weight * 100), 3),
                      "residual_pct_of_weight_mean_comp": round(float(comp.mean() / weight * 100), 3),
                      "residual_pct_of_weight_max_nocomp": round(float(nocomp.max() / weight * 100), 2)}))


if __name__ == "__main__":
    main()
