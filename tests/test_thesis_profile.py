"""The thesis profile: the appendix's parameters where they work on the twin, and a whole grasp with them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.profile import load_profile

FTU = 5 * 0.028349523125 * 9.80665   # N: 5 ounce-force (thesis §6.1.3)
SAMPLE = 0.028                       # s: SMPL (§6.1.1)


def test_the_thesis_profile_keeps_the_appendix_values_that_work() -> None:
    p = load_profile("thesis")
    m = p.motions
    assert m.approach.force_threshold == pytest.approx(50 * FTU)            # FOR_THRESHOLD
    assert m.approach.speed == pytest.approx(3.6e-3)                        # 3.6 mm/s (§6.5.1)
    assert m.approach.max_ticks == m.backdrive.max_ticks == m.level.max_ticks == 536   # forceValues[536]
    assert m.backdrive.force_threshold == pytest.approx(-8 * FTU)           # BACK_THRESHOLD
    assert m.level.angular_speed == pytest.approx(0.0001 / SAMPLE)          # rot_drive
    assert m.approach.max_lateral_force == pytest.approx(50 * FTU)          # FOR_THRESHOLD sideways
    assert m.backdrive.max_lateral_force == pytest.approx(100 * FTU)        # twice it
    # the twin needs a faster backdrive than back_drive's 0.0001 mm per sample: in 536 samples that backs
    # 0.054 mm, while the 536 samples at 1.8 mm/s back 27 mm
    assert 536 * m.backdrive.speed * SAMPLE > 0.001 > 536 * 0.0001e-3


def test_a_thesis_profile_whose_seat_disagrees_with_the_lug_names_the_key(tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["grasp", "--profile", "thesis", "--set", "strategy.seat_offset=1 mm",
                                 "--out", str(tmp_path)])
    assert r.exit_code == 2 and "strategy.seat_offset" in r.output and "seat_gap" in r.output


@pytest.mark.long
def test_ftgrasp_grasp_profile_thesis_seats_the_lug(tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["grasp", "--profile", "thesis", "--json", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["ok"] is True
    steps = [s["step"] for s in data["steps"]]
    assert steps[-1] == "verify" and "relieve" in steps and all(s["ok"] for s in data["steps"])
