"""The approach and the relieve watch the whole wrench and never leave the tool pressing (strategy/approach.py).

On the twin, a lug displaced sideways beyond Table 3.1's X bound puts a finger against a face: the approach ends
as a named failure, not a contact, and the relieve backs the tool off. On the kinematic cell, the appendix's
back_drive (0.0001 mm per sample) cannot relieve a contact within its 536 samples: the relieve step fails and a
position move backs the tool off to below the relieve threshold."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach
from tests.fixtures import world_of

FTU = 5 * 0.028349523125 * 9.80665   # N: 5 ounce-force (thesis §6.1.3)
DX_BOUND = 0.37 * 25.4               # mm: Table 3.1 case I, the largest X error the fingers capture
SIM_K = 20.0                         # N/mm: the kinematic cell's spring plane (drivers/sim/world.py)
SIM_PLANE = 20.0                     # mm: the plane below the tool at the start (profiles/sim.yaml)


def test_a_finger_run_along_a_face_is_a_named_failure_and_is_backed_off(tmp_path: Path) -> None:
    """10 mm along X, beyond Table 3.1's 9.40 mm: a finger meets the lug's face sideways, well before the lug top
    (50 mm below, strategy.approach_height); the approach must not call that a contact."""
    dx = 10.0
    assert dx > DX_BOUND
    profile = load_profile("twin", [f"drivers.ft.options.scene.error.dx={dx} mm"])
    with Session(profile, "approach", out=tmp_path) as s:
        steps = approach(s)
        wrench = s.pipeline.tool.copy()
    assert [st.step for st in steps] == ["approach", "relieve"], steps
    first = steps[0]
    limit = 50 * FTU                  # motions.approach.max_lateral_force, FOR_THRESHOLD (App. A)
    assert not first.ok and first.evidence["failure"] == "lateral"
    assert first.evidence["lateral_force"] >= limit
    # moving, the approach's limit (50 FTU); pressed and held, the backdrive's (100 FTU, App. A's twice FOR_THRESHOLD)
    assert "lateral force" in first.reason and ("motions.approach.max_lateral_force 69.5 N" in first.reason
                                                or "motions.backdrive.max_lateral_force 139.0 N" in first.reason)
    assert first.evidence["distance"] < 0.050          # met above the lug's top: a face, not the top
    # relieved along the approach but pressed sideways, so the relieve backs off and says it failed
    relieve = steps[1]
    assert not relieve.ok and relieve.evidence["force_after"] <= 8 * FTU   # BACK_THRESHOLD (App. A)
    assert relieve.evidence["force_before"] > 8 * FTU
    assert 0.0 < relieve.evidence["backed_off"] <= 0.010 + 0.0001   # motions.backdrive.back_off_distance
    assert float(np.linalg.norm(wrench[:3])) <= 8 * FTU             # the command ends with the tool free


def test_a_relieve_that_runs_out_of_ticks_fails_and_backs_off_to_a_safe_force(tmp_path: Path) -> None:
    """The appendix's back_drive, 0.0001 mm per 28 ms sample, for its 536 samples: 0.0536 mm, 1.07 N of relief on
    the 20 N/mm spring, from about 50 FTU."""
    profile = load_profile("sim", ["drivers.ft.options.noise_force=0", "drivers.ft.options.noise_torque=0",
                                   "motions.backdrive.speed=0.0001 mm / (28 ms)", "motions.backdrive.max_ticks=536"])
    with Session(profile, "approach", out=tmp_path) as s:
        steps = approach(s)
        world = world_of(s)
    assert [st.step for st in steps] == ["approach", "relieve"]
    assert steps[0].ok
    relieve = steps[1]
    ev = relieve.evidence
    assert not relieve.ok and ev["backdrive_reason"] == "budget"
    assert ev["backdrive_distance"] == pytest.approx(536 * 0.0001e-3, rel=1e-9)
    # the contact is held at 50 FTU within motions.hold.tolerance (10 %); the backdrive takes off k·0.0536 mm
    assert ev["force_before"] >= 0.9 * 50 * FTU - SIM_K * 0.0536 - 1e-6
    assert ev["force_after"] <= 8 * FTU
    # the spring: the force it took off needed at least (before − after)/k of backing (more with the sensor's lag),
    # and no more than motions.backdrive.back_off_distance (10 mm)
    assert ev["force_before"] - ev["force_after"] <= SIM_K * ev["back_off_distance"] * 1e3 + 1e-6
    assert ev["back_off_distance"] <= 0.010 + 1e-9
    assert f"{ev['force_before']:.1f} N" in relieve.reason and f"to {ev['force_after']:.1f} N" in relieve.reason
    assert world is not None and float(np.linalg.norm(world.contact_force)) <= 8 * FTU + 1e-6
    assert ev["backed_off"] * 1e3 < SIM_PLANE   # backed off, not gone back to the start
