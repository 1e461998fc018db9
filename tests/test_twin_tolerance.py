"""bench/twin_tolerance.py's landing check: from the twin's contact forces, not the sensor's reading."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from ftgrasp.strategy.grasp import wait_gripper
from tests.fixtures import world_of

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import twin_tolerance

SEATED = ["drivers.ft.options.model=ideal", "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"]


def test_the_landing_check_reads_the_contacts_nothing_touching_is_zero(tmp_path: Path) -> None:
    """At the start the open fingers stand 50 mm above the lug (``scene.lug.approach_height``): no contact at all,
    whatever the sensor's noise reads. Seated and closed on it, the jaws squeeze the lug with far more than `LANDED`
    (the cylinder's p·A is 5 bar × π (20 mm)² / 4 = 157 N a jaw)."""
    with Session(load_profile("twin"), "t", out=tmp_path / "open") as s:
        assert twin_tolerance.contact_force(world_of(s)) == 0.0
    with Session(load_profile("twin", SEATED), "t", out=tmp_path / "seated") as s:
        assert wait_gripper(s, GripperCommand.CLOSE, "close").ok
        assert twin_tolerance.contact_force(world_of(s)) > 2 * twin_tolerance.LANDED


def _trial(tmp_path: Path, axis: str, value: float, seed: int) -> dict[str, object]:
    profile = load_profile("twin", ["drivers.ft.options.scene.lug.colliding_feet=false",
                                    f"motions.grasp.select={twin_tolerance.THESIS_5_4}",
                                    f"drivers.ft.options.scene.error.{axis}={value!r}",
                                    f"drivers.ft.options.seed={seed}"])
    return twin_tolerance.capture_first_reach(profile, str(tmp_path / f"{axis}{value}{seed}"))


@pytest.mark.long  # five trials of the bench (about 5 s)
def test_a_trial_fails_as_landed_only_when_the_fingers_came_down_on_the_lug(tmp_path: Path) -> None:
    """With the testbed sensor's noise (three seeds), a lug 6.2 mm off along Z, inside Table 3.1's 6.35 mm, is
    reached and engaged; one 10% past the open fingers' 9.4 mm clearance along X (Table 3.1 case I) puts a wedge
    over the lug's top, and the trial fails on the way down, the contact force well over `LANDED`."""
    for seed in (1, 2, 3):
        inside = _trial(tmp_path, "dz", 0.0062, seed)
        assert inside["failed_step"] is None and inside["ok"] is True, inside
    for sign in (1.0, -1.0):
        landed = _trial(tmp_path, "dx", sign * 1.1 * 0.0094, 1)
        assert landed["failed_step"] == "pre-grasp move" and "landed" in str(landed["reason"]), landed
