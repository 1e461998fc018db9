"""Thesis Table 6.1 on the twin's pin scene (bench/pin_table61.py, one trial per point): the plate lowered onto
the tapered pin at A, B, C = (0, 0), (30, 0), (60, 0) mm until 50 FTU through the testbed sensor model (noise,
window filter, 1 FTU / 1 LTU counts); the contact point from one static reading (the thesis's eq. 5.2/5.3) and
from the static samples levelling uses (`estimate_contact`), against the pin's true contact point.

Bounds, from the thesis and the physics of the reading, not from runs:

- single reading: Table 6.1's worst radial error, 2.46 mm (point C). The thesis notes the errors do not grow with
  the distance from the plate's centre, so its worst row bounds every point. It is also what the sensor's
  counts alone allow: the contact point is x = −Ty/Fz, y = Tx/Fz at the plate, and a lateral force read to
  ±0.5 FTU carries ±0.5 FTU × 162.4 mm (the tool length, Appendix A) of torque to the plate; over the 50 FTU
  contact force that is ±1.62 mm per axis, 2.30 mm radially, before any noise.
- averaged estimate: Table 6.1's *mean* error at its worst point, hypot(0.80, 0.90) = 1.20 mm. Averaging the
  hold's static samples removes the reading-to-reading scatter (noise, a count flickering) that makes a single
  reading's worst case, so the average must do at least as well as a typical single reading did.
- contact force: the 50 FTU threshold (FOR_THRESHOLD, Appendix A), at which the contact hold keeps it after the
  approach, within its 10 % band (motions.hold.tolerance), plus a count.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from ftgrasp.profile import load_profile
from ftgrasp.report import ground_truth
from ftgrasp.sensing.contact import estimate_contact, planar_contact, surface_from_settings
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import approach

POINTS = {"A": (0, (0.0, 0.0)), "B": (1, (0.030, 0.0)), "C": (2, (0.060, 0.0))}  # Table 6.1's nominal points
OFFSET, TILT = 0.3e-3, math.radians(0.5)  # the pin's pose error bounds: ±0.3 mm in x, y, z; ±0.5° about x, y
FTU = 1.3901  # N: 1 FTU of the LORD sensor = 5 oz force
THRESHOLD = 50 * FTU  # N, FOR_THRESHOLD (Appendix A)
TOOL_LENGTH = 0.1624  # m, flange to the plate tool's bottom surface (Appendix A)
SINGLE_BOUND = 2.46e-3  # m radial, Table 6.1's worst (point C); see the module doc
AVERAGED_BOUND = math.hypot(0.80e-3, 0.90e-3)  # m radial, Table 6.1's mean |x|, |y| at point C: 1.20 mm
SKIP = 2  # levelling drops the first two samples of its hold


def test_the_bounds_follow_from_the_sensors_counts() -> None:
    """The single-reading bound is no tighter than what 1 FTU counts alone allow (module doc)."""
    per_axis = 0.5 * FTU * TOOL_LENGTH / THRESHOLD  # half a lateral count over the lever, per unit contact force
    assert per_axis == pytest.approx(1.62e-3, abs=0.01e-3)
    assert math.sqrt(2) * per_axis <= SINGLE_BOUND
    assert AVERAGED_BOUND < SINGLE_BOUND


@pytest.mark.parametrize("point", sorted(POINTS))
def test_the_pin_contact_point_is_identified_within_table_6_1s_scatter(tmp_path: Path, point: str) -> None:
    i, (x, y) = POINTS[point]
    seed = 1 + 100 * i  # the bench's first trial at this point
    rng = np.random.default_rng(seed)
    error = {"dx": rng.uniform(-OFFSET, OFFSET), "dy": rng.uniform(-OFFSET, OFFSET),
             "dz": rng.uniform(-OFFSET, OFFSET), "rx": rng.uniform(-TILT, TILT), "ry": rng.uniform(-TILT, TILT)}
    # the thesis's experiment with its law: 3.6 mm/s to 50 FTU, no force-rise detection
    profile = load_profile("twin", ["drivers.ft.options.scene.name=pin", "motions.approach.schedule=constant",
                                    "motions.approach.rate_detection=false",
                                    f"drivers.ft.options.scene.pin_position=[{x!r}, {y!r}]",
                                    f"drivers.ft.options.seed={seed}",
                                    *(f"drivers.ft.options.scene.error.{k}={v!r}" for k, v in error.items())])
    assert profile.motions.approach.force_threshold == pytest.approx(THRESHOLD, rel=1e-3)  # the thesis's 50 FTU
    level = profile.motions.level
    with Session(profile, "approach", out=tmp_path) as s:
        steps = approach(s, relieve=False)
        assert steps[0].ok and steps[0].reason == "contact", steps
        samples: list[np.ndarray] = []
        s.run(Hold(level.samples), on_sample=lambda w, f: samples.append(s.pipeline.tool.copy()))
        # until ftgrasp.report.ground_truth(session) lands: the simulation's own truth
        truth = ground_truth(s) or {}
    static = np.array(samples[SKIP:])  # as levelling does
    true_xy = np.array(truth["pin_contact_tool"][:2])
    # held at the threshold: within the contact hold's 10 % band (motions.hold.tolerance) and a count
    assert 0.9 * THRESHOLD - FTU <= -static[0][2] <= 1.1 * THRESHOLD + FTU
    single = planar_contact(static[0])[:2] - true_xy
    estimate = estimate_contact(static, surface_from_settings(profile.tool.surface), min_force=level.min_force)
    assert estimate.ok, estimate
    averaged = estimate.point[:2] - true_xy
    print(f"pin {point}: single {single * 1e3} mm, averaged {averaged * 1e3} mm")
    assert np.linalg.norm(single) < SINGLE_BOUND, (point, single)
    assert np.linalg.norm(averaged) < AVERAGED_BOUND, (point, averaged)
