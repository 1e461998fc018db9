"""Thesis Table 6.1 on the twin: the flat plate lowered onto the tapered pin at A, B, C = (0, 0), (30, 0),
(60, 0) mm of S until 50 FTU, the contact point identified from the wrench, against the pin's true position.

Each trial (``drivers.ft.options.scene.name=pin``, the default ``twin`` profile: the testbed sensor model with its
noise, window filter and 1 FTU / 1 LTU quantisation) approaches the pin (`approach`, no relief), then holds still for
``motions.level.samples`` (40) control ticks and keeps the processed wrench (S) of each, as
`ftgrasp.strategy.level.level` does. Two identifications:

- ``single``: the thesis's way, one static reading: `planar_contact` (x = −Ty/Fz, y = Tx/Fz) on the first of
  the static samples level uses (the third tick of the hold);
- ``averaged``: `estimate_contact` on the static samples level uses (all but the first two), on the profile's
  tool surface, with level's ``min_force``;
- ``single_any_sample`` (not in the thesis): `planar_contact` on every one of those static samples, each
  counted as a single reading, pooled over the trials: a reading taken at any moment of the hold, not only at
  the first. The trials differ only in noise seed and a small pose error, so the reading at one fixed tick
  is much alike from trial to trial.

Against the truth: ``ground_truth()["pin_contact_tool"]`` (the top of the pin's ball in S at the start).

Trial k (0-based) at point i (A 0, B 1, C 2) has seed ``--seed`` + 100·i + k: it seeds the sensor model's
noise (``drivers.ft.options.seed``) and the pin's pose error, drawn uniformly within ±``--offset`` (0.3 mm) in
dx, dy, dz and ±``--tilt`` (0.5°) in rx, ry of the pin's nominal tip frame (``drivers.ft.options.scene.error``;
rz is irrelevant for a ball tip): a pin a few tenths of a mm and half a degree off where it was meant to be.

Errors are per trial, mm in S: mean |x|, mean |y|, worst radial, and the mean signed x (the thesis noted its
estimates lean positive). ``errors_grow_with_distance``: whether the single-reading radial error grows with
the distance from the plate's centre, judged by the least-squares slope of radial error against nominal
distance over all trials: more than two standard errors above zero (slope and its standard error in
``growth``). Prints one JSON object.

    python bench/pin_table61.py [--trials 10] [--seed 1] [--offset 0.3] [--tilt 0.5]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from typing import Any

import numpy as np

from ftgrasp.profile import load_profile
from ftgrasp.report import ground_truth
from ftgrasp.sensing.contact import estimate_contact, planar_contact, surface_from_settings
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import approach

POINTS = {"A": (0.0, 0.0), "B": (0.030, 0.0), "C": (0.060, 0.0)}
THESIS = {"A": (0.72, 0.82, 2.08), "B": (0.57, 0.55, 1.70), "C": (0.80, 0.90, 2.46)}
SKIP = 2  # level.py drops the first two samples of its hold


def trial(x: float, y: float, seed: int, offset: float, tilt: float, out: str) -> dict[str, Any]:
    """One approach onto the pin at (x, y) m of S; the single-reading and averaged errors (m, xy in S)."""
    rng = np.random.default_rng(seed)
    error = {"dx": rng.uniform(-offset, offset), "dy": rng.uniform(-offset, offset),
             "dz": rng.uniform(-offset, offset), "rx": rng.uniform(-tilt, tilt), "ry": rng.uniform(-tilt, tilt)}
    overrides = ["drivers.ft.options.scene.name=pin", f"drivers.ft.options.scene.pin_position=[{x!r}, {y!r}]",
                 f"drivers.ft.options.seed={seed}"]
    overrides += [f"drivers.ft.options.scene.error.{k}={v!r}" for k, v in error.items()]
    profile = load_profile("twin", overrides)
    level = profile.motions.level
    with Session(profile, "approach", out=out) as s:
        steps = approach(s, relieve=False)
        if not (steps[0].ok and steps[0].reason == "contact"):
            raise RuntimeError(f"no contact with the pin at ({x}, {y}) m, seed {seed}: {steps[0]}")
        samples: list[np.ndarray] = []
        s.run(Hold(level.samples), on_sample=lambda w, f: samples.append(s.pipeline.tool.copy()))
        truth = ground_truth(s) or {}
    static = np.array(samples[SKIP:])
    true_xy = np.array(truth["pin_contact_tool"][:2])
    estimate = estimate_contact(static, surface_from_settings(profile.tool.surface), min_force=level.min_force)
    every = np.array([planar_contact(w)[:2] for w in static]) - true_xy
    return {"single": every[0], "every": every, "averaged": estimate.point[:2] - true_xy,
            "accepted": estimate.ok, "reason": estimate.reason, "force": float(-static[0][2])}


def summary(errors: list[np.ndarray]) -> dict[str, float]:
    e = np.array(errors) * 1e3
    return {"mean_abs_x_mm": round(float(np.mean(np.abs(e[:, 0]))), 3),
            "mean_abs_y_mm": round(float(np.mean(np.abs(e[:, 1]))), 3),
            "worst_radial_mm": round(float(np.max(np.linalg.norm(e, axis=1))), 3),
            "mean_x_mm": round(float(np.mean(e[:, 0])), 3)}


def growth(radial: dict[str, list[float]]) -> dict[str, float]:
    """Least-squares slope of radial error (mm) against nominal distance (per 100 mm) and its standard error."""
    d = np.concatenate([[math.hypot(*POINTS[k]) * 10.0] * len(v) for k, v in radial.items()])
    r = np.concatenate([np.array(v) for v in radial.values()])
    A = np.stack([np.ones_like(d), d], axis=1)
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    resid = r - A @ coef
    cov = np.linalg.inv(A.T @ A) * float(resid @ resid) / max(len(r) - 2, 1)
    return {"slope_mm_per_100mm": round(float(coef[1]), 3), "slope_se": round(float(math.sqrt(cov[1, 1])), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--offset", type=float, default=0.3, help="pin position error bound, mm per axis")
    ap.add_argument("--tilt", type=float, default=0.5, help="pin tilt error bound, deg about x and y")
    a = ap.parse_args()
    points: dict[str, Any] = {}
    radial: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as out:
        for i, (name, (x, y)) in enumerate(POINTS.items()):
            runs = [trial(x, y, a.seed + 100 * i + k, a.offset * 1e-3, math.radians(a.tilt), out)
                    for k in range(a.trials)]
            radial[name] = [float(np.linalg.norm(r["single"])) * 1e3 for r in runs]
            mx, my, worst = THESIS[name]
            points[name] = {
                "nominal_mm": [round(x * 1e3, 3), round(y * 1e3, 3)], "trials": a.trials,
                "single": summary([r["single"] for r in runs]),
                "averaged": summary([r["averaged"] for r in runs]),
                "single_any_sample": summary([e for r in runs for e in r["every"]]),
                "averaged_rejected": [r["reason"] for r in runs if not r["accepted"]],
                "normal_force_N": round(float(np.mean([r["force"] for r in runs])), 2),
                "thesis": {"mean_abs_x_mm": mx, "mean_abs_y_mm": my, "worst_radial_mm": worst},
            }
    g = growth(radial)
    print(json.dumps({"points": points,
                      "errors_grow_with_distance": bool(g["slope_mm_per_100mm"] > 2.0 * g["slope_se"]),
                      "growth": g,
                      "pin_pose_error": {"offset_mm": a.offset, "tilt_deg": a.tilt, "seeds": f"{a.seed} + 100*i + k"}}))


if __name__ == "__main__":
    main()
