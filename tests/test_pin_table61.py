"""Thesis Table 6.1 on the twin's pin scene (bench/pin_table61.py, one trial per point): the plate lowered onto
the tapered pin at A, B, C = (0, 0), (30, 0), (60, 0) mm until 50 FTU through the testbed sensor model (noise,
window filter, 1 FTU / 1 LTU counts); the contact point from one static reading (the thesis's eq. 5.2/5.3) and
from the static samples levelling uses (`estimate_contact`), against the pin's true contact point.

Bounds. Over the bench's 10 trials per point (seed 1 + 100·i + k) the worst radial errors were 2.03 mm for
the single reading (the thesis: 1.70-2.46 mm) and 1.12 mm for the averaged estimate; the trials here (k = 0)
gave 0.6-1.7 mm and 0.2-0.6 mm. A single reading taken at any tick of the hold instead of the first reached
3.8 mm (the bench's ``single_any_sample``): its error is the 1 FTU counts of the lateral force carried to S
over the sensor's 0.16 m lever (±0.16 m · 0.7 N / 70 N ≈ ±1.6 mm per axis) plus the contact's slow settling.
4 mm covers that worst reading; 2.5 mm for the average is twice the bench's worst.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from ftgrasp.profile import load_profile
from ftgrasp.sensing.contact import estimate_contact, planar_contact, surface_from_settings
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import approach

POINTS = {"A": (0, (0.0, 0.0)), "B": (1, (0.030, 0.0)), "C": (2, (0.060, 0.0))}
OFFSET, TILT = 0.3e-3, math.radians(0.5)  # the pin's pose error bounds: ±0.3 mm in x, y, z; ±0.5° about x, y
SINGLE_BOUND, AVERAGED_BOUND = 0.004, 0.0025  # m radial; see the module doc


@pytest.mark.parametrize("point", sorted(POINTS))
def test_the_pin_contact_point_is_identified_within_table_6_1s_scatter(tmp_path: Path, point: str) -> None:
    i, (x, y) = POINTS[point]
    seed = 1 + 100 * i  # the bench's first trial at this point
    rng = np.random.default_rng(seed)
    error = {"dx": rng.uniform(-OFFSET, OFFSET), "dy": rng.uniform(-OFFSET, OFFSET),
             "dz": rng.uniform(-OFFSET, OFFSET), "rx": rng.uniform(-TILT, TILT), "ry": rng.uniform(-TILT, TILT)}
    profile = load_profile("twin", ["drivers.ft.options.scene.name=pin", f"drivers.ft.options.scene.pin_position=[{x!r}, {y!r}]",
                                    f"drivers.ft.options.seed={seed}",
                                    *(f"drivers.ft.options.scene.error.{k}={v!r}" for k, v in error.items())])
    level = profile.motions.level
    with Session(profile, "approach", out=tmp_path) as s:
        steps = approach(s, relieve=False)
        assert steps[0].ok and steps[0].reason == "contact", steps
        samples: list[np.ndarray] = []
        s.run(Hold(level.samples), on_sample=lambda w, f: samples.append(s.pipeline.tool.copy()))
        truth = s.context.simulation.ground_truth()  # type: ignore[union-attr]
    static = np.array(samples[2:])  # as levelling does: its first two samples dropped
    true_xy = np.array(truth["pin_contact_tool"][:2])
    assert 50 * 1.3901 <= -static[0][2] <= 60 * 1.3901  # pressed to the 50 FTU threshold, a little over
    single = planar_contact(static[0])[:2] - true_xy
    estimate = estimate_contact(static, surface_from_settings(profile.tool.surface), min_force=level.min_force)
    assert estimate.ok, estimate
    averaged = estimate.point[:2] - true_xy
    print(f"pin {point}: single {single * 1e3} mm, averaged {averaged * 1e3} mm")
    assert np.linalg.norm(single) < SINGLE_BOUND, (point, single)
    assert np.linalg.norm(averaged) < AVERAGED_BOUND, (point, averaged)
