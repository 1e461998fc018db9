"""bench/twin_tolerance.py's landing check: from the twin's contact forces, not the sensor's reading."""

from __future__ import annotations

import sys
from pathlib import Path

from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import wait_gripper
from tests.fixtures import world_of

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import twin_tolerance

SEATED = ["drivers.ft.options.model=ideal", "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"]


def test_the_landing_check_reads_the_contacts_nothing_touching_is_zero(tmp_path: Path) -> None:
    """At the start the open fingers stand 50 mm above the lug (``scene.clearance``): no contact force at all,
    whatever the sensor's noise reads. Seated and closed on it, the jaws squeeze the lug with far more than `LANDED`
    (the cylinder's p·A is 5 bar × π (20 mm)² / 4 = 157 N a jaw)."""
    with Session(load_profile("twin"), "t", out=tmp_path / "open") as s:
        assert twin_tolerance.contact_force(world_of(s)) == 0.0
    with Session(load_profile("twin", SEATED), "t", out=tmp_path / "seated") as s:
        assert wait_gripper(s, GripperCommand.CLOSE, "close").ok
        assert twin_tolerance.contact_force(world_of(s)) > 2 * twin_tolerance.LANDED
