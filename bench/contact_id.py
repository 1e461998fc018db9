"""Contact-point identification accuracy on the flat face: many-sample least squares against one reading.

Each trial (fixed seed): a point contact uniform within 80 mm of the face centre (the face z = 0 of S), a
normal force of 50 FTU (69.5 N, FOR_THRESHOLD) pushing on the tool along −z plus a random tangential friction
force of at most 0.2 of it, and 1.5 s of static samples at 35.7 Hz (53) with white noise σ 1.4 N per force and
0.06 N·m per torque component. `estimate_contact` gets all 53 (no noise level given: it estimates its own); the
single-reading figure is the thesis's method (`planar_contact`, eq. 5.2/5.3) on the first sample.

The noise reproduces Table 6.1's single-reading scatter: the thesis reports mean absolute X and Y errors of
0.55–0.90 mm per axis (``single_reading_mean_abs_axis_error_mm`` here, and per point A, B, C in
``single_reading_table_6_1_mean_abs_xy_mm``) and worst radial errors of 1.7–2.5 mm over ten trials per point.
With 1.4 N of force noise the X error grows with the distance from the centre (δp_x = p_x·δf_z/f_z), where
the thesis saw none: its force noise must have been nearer 0.6 N.
Prints one JSON object; errors are radial (in the face), mm.

    python bench/contact_id.py [--trials 1000] [--seed 11]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from ftgrasp.sensing.contact import Plane, estimate_contact, planar_contact

FTU = 1.3901  # N
NORMAL_FORCE = 50 * FTU
RADIUS = 0.080
FRICTION = 0.2
FORCE_SIGMA = 1.4
TORQUE_SIGMA = 0.06
RATE = 35.7
DURATION = 1.5


def wrench(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The noiseless wrench (N, N·m, about S) of 50 FTU pressing at ``p`` with random friction."""
    rt, at = FRICTION * NORMAL_FORCE * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    f = np.array([rt * math.cos(at), rt * math.sin(at), -NORMAL_FORCE])
    return np.concatenate([f, np.cross(p, f)])


def noisy(w: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` samples (n×6) of ``w`` with the sensor's white noise."""
    out: np.ndarray = w + rng.normal(size=(n, 6)) * np.array([FORCE_SIGMA] * 3 + [TORQUE_SIGMA] * 3)
    return out


def table_6_1(rng: np.random.Generator, readings: int = 10_000) -> dict[str, list[float]]:
    """Single-reading mean |error| in X and Y (mm) at the thesis's points A (0, 0), B (30, 0), C (60, 0) mm."""
    out = {}
    for name, x in (("A_0mm", 0.0), ("B_30mm", 0.030), ("C_60mm", 0.060)):
        p = np.array([x, 0.0, 0.0])
        err = np.array([planar_contact(s)[:2] - p[:2] for s in (noisy(wrench(p, rng), 1, rng)[0]
                                                                 for _ in range(readings))])
        out[name] = [round(float(v) * 1e3, 3) for v in np.abs(err).mean(axis=0)]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    n = math.floor(DURATION * RATE)  # samples that arrive within 1.5 s: 53
    face = Plane()
    errors, single, single_axis, rejected = [], [], [], []
    for _ in range(args.trials):
        r, a = RADIUS * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        p = np.array([r * math.cos(a), r * math.sin(a), 0.0])
        samples = noisy(wrench(p, rng), n, rng)
        est = estimate_contact(samples, face)
        if not est.ok:
            rejected.append(est.reason)
        errors.append(float(np.linalg.norm(est.point[:2] - p[:2])))
        one = planar_contact(samples[0])
        single.append(float(np.linalg.norm(one[:2] - p[:2])))
        single_axis.extend(np.abs(one[:2] - p[:2]).tolist())
    mm = 1e3
    print(json.dumps({
        "mean_error_mm": round(float(np.mean(errors)) * mm, 4),
        "worst_error_mm": round(float(np.max(errors)) * mm, 4),
        "trials": args.trials,
        "samples": n,
        "single_reading_mean_error_mm": round(float(np.mean(single)) * mm, 4),
        "single_reading_worst_error_mm": round(float(np.max(single)) * mm, 4),
        "single_reading_mean_abs_axis_error_mm": round(float(np.mean(single_axis)) * mm, 4),
        "rejected": len(rejected),
        "single_reading_table_6_1_mean_abs_xy_mm": table_6_1(rng),
    }))


if __name__ == "__main__":
    main()
