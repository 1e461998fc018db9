"""Payload identification accuracy on synthetic data: seeded trials of `identify_payload`.

Each trial: the payload (1.5 kg, centre of mass (4, −3, 55) mm in the sensor frame — a gripper with fingers),
random sensor offsets (±5 N, ±0.3 N·m), a start orientation within 10° of tool-down, 6 poses from
``generate_poses(6, 30°)``, and at each pose ``--samples`` raw readings with white noise (σ 0.5 N per force and
0.02 N·m per torque component) averaged into the static reading the fit gets. Prints one JSON object.

Why average: the fit's standard errors are σ_m ≈ 0.092·σ_f kg/N and σ_(m·c) ≈ 0.13·σ_t kg·m/(N·m) for these
poses, σ the noise of each reading given to it. With single readings (``--samples 1``) that is 46 g on the mass
(3 % of 1.5 kg) and ~1.8 mm per axis on the centre of mass; averaging N samples divides both by √N.

    python bench/gravity_id.py [--trials 200] [--samples 150] [--seed 7]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from ftgrasp import spatial
from ftgrasp.sensing.gravity import Payload, generate_poses, gravity_wrench, identify_payload

MASS = 1.5
COM = np.array([0.004, -0.003, 0.055])
FORCE_SIGMA = 0.5
TORQUE_SIGMA = 0.02
CONE = math.radians(30.0)
TOOL_DOWN = spatial.rot_x(math.pi)  # sensor Z pointing down in the base


def trial(rng: np.random.Generator, samples: int, poses: int) -> tuple[float, float, float]:
    """(mass error %, centre-of-mass error mm, condition number) of one seeded trial."""
    payload = Payload(MASS, COM, rng.uniform(-5, 5, 3), rng.uniform(-0.3, 0.3, 3))
    tilt = rng.normal(size=3)
    base = TOOL_DOWN @ spatial.exp_so3(tilt / np.linalg.norm(tilt) * rng.uniform(0, math.radians(10)))
    Rs = generate_poses(poses, CONE, base)
    offsets = np.concatenate([payload.force_offset, payload.torque_offset])
    sigma = np.array([FORCE_SIGMA] * 3 + [TORQUE_SIGMA] * 3)
    readings = np.array([(gravity_wrench(payload, R) + offsets + rng.normal(size=(samples, 6)) * sigma).mean(axis=0)
                         for R in Rs])
    fit = identify_payload(Rs, readings)
    return (abs(fit.mass - MASS) / MASS * 100.0, float(np.linalg.norm(fit.com - COM)) * 1e3, fit.condition)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--samples", type=int, default=150, help="raw samples averaged per pose")
    parser.add_argument("--poses", type=int, default=6)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    results = np.array([trial(rng, args.samples, args.poses) for _ in range(args.trials)])
    print(json.dumps({
        "trials": args.trials,
        "mass_err_pct_max": round(float(results[:, 0].max()), 4),
        "mass_err_pct_mean": round(float(results[:, 0].mean()), 4),
        "com_err_mm_max": round(float(results[:, 1].max()), 4),
        "com_err_mm_mean": round(float(results[:, 1].mean()), 4),
        "cond_median": round(float(np.median(results[:, 2])), 3),
        "poses": args.poses,
        "samples_per_pose": args.samples,
        "force_sigma_N": FORCE_SIGMA,
        "torque_sigma_Nm": TORQUE_SIGMA,
        "mass_kg": MASS,
    }))


if __name__ == "__main__":
    main()
