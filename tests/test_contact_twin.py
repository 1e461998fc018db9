"""The budget approach, the force-rise detector and the contact hold on the twin, through the testbed's LORD
sensor model (83 Hz inside, window of 4, 1 FTU counts, speed-dependent vibration; thesis §6.5.1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

pytest.importorskip("pybullet")

from ftgrasp.cli import cli
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach_motions
from ftgrasp.strategy.level import level

FTU = 1.3901  # N (thesis §6.1.3)
THRESHOLD = 50 * FTU  # FOR_THRESHOLD (thesis appendix)
HOLD_BOUND = 1.25 * THRESHOLD  # the hold may not press on beyond a quarter over the approach's threshold


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_false_contact_in_free_space_at_18_mm_s(tmp_path: Path, seed: int) -> None:
    """18 mm/s, the thesis's fast speed, where the testbed sensor's free-space noise peaks at 9 FTU (Fig. 6-6):
    80 mm straight up from the lug (nothing there) with the detector on ends without a contact."""
    profile = load_profile("twin", [f"drivers.ft.options.seed={seed}", "motions.approach.schedule=constant",
                                    "motions.approach.speed=18 mm/s", "motions.approach.direction=[0, 0, -1]",
                                    "motions.approach.max_distance=80 mm"])
    with Session(profile, "approach", out=tmp_path) as s:
        forward, _ = approach_motions(profile, s)
        assert forward.detector is not None
        s.take_bias()
        end = s.run(forward)
    assert not end.ok and end.reason == "no contact", end
    assert end.data["distance"] == pytest.approx(0.080, abs=1e-4)


def test_the_approach_holds_its_contact_at_the_threshold_on_the_block(tmp_path: Path) -> None:
    """The block 50 mm below, 3e6 N/m (a stiff steel fixture), the strategy told 50 mm ± 6.35 mm (Table 3.1's dz):
    the contact peaks within the 1.75 × 50 FTU budget (the thesis's law: ~460 %, §6.5.2), and the hold that
    follows keeps the held samples at the threshold within its 10 % band (and a count), never beyond 1.25 × it."""
    profile = load_profile("twin", ["drivers.ft.options.scene.name=block", "drivers.ft.options.scene.clearance=50 mm",
                                    "drivers.ft.options.scene.stiffness=3e6 N/m", "strategy.approach_height=50 mm",
                                    "strategy.contact_reach=[0 mm, 0 mm]", "motions.approach.contact_stiffness=3e6",
                                    "envelope.widen=[motions.grasp.force_gain]"])
    with Session(profile, "level", out=tmp_path) as s:
        steps = level(s)
    first = steps[0]
    assert first.step == "approach" and first.ok, first
    ev = first.evidence
    assert ev["peak_force"] <= 1.75 * THRESHOLD
    assert ev["detected_by"] == "force rise" and ev["contact_speed"] < 0.0036
    assert ev["hold"]["peak_hold"] <= HOLD_BOUND and ev["hold"]["peak_regulating"] <= HOLD_BOUND
    assert abs(ev["hold"]["force_mean"] - THRESHOLD) <= 0.1 * THRESHOLD + FTU
    assert ev["stiffness_measured"] == pytest.approx(3e6, rel=0.25)
    assert all(st.ok for st in steps), [(st.step, st.reason) for st in steps]


def test_the_lug_is_met_and_held_without_pressing_on(tmp_path: Path) -> None:
    """The default twin cell: both feet on the lug's top. The thesis law pressed 140-214 N at contact and the hold
    climbed to 249-368 N (3.6-5.3 × 50 FTU): now the contact stays within its 1.75 × 50 FTU budget and the hold,
    once the contact's transient has passed, within 1.25 × 50 FTU."""
    result = CliRunner().invoke(cli, ["level", "--json", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    ev = next(st for st in data["steps"] if st["step"] == "approach")["evidence"]
    assert ev["peak_force"] <= 1.75 * THRESHOLD
    assert ev["hold"]["peak_hold"] <= HOLD_BOUND and ev["hold"]["peak_regulating"] <= HOLD_BOUND


def test_check_reports_the_sensing_delay_of_the_testbed_sensor(tmp_path: Path) -> None:
    """The LORD model: 2 ms of delivery latency, an 83 Hz internal rate, a window of 4 (ramp lag 1.5 periods,
    18.1 ms): read at a loop's own pace a sample is 2 ms plus on average half a period (6 ms) old, so the sensing
    delay lies between 2 + 18.1 and 2 + 12 + 18.1 ms."""
    result = CliRunner().invoke(cli, ["check", "--json", "--seconds", "1"])
    assert result.exit_code == 0, result.output
    ft = next(r for r in json.loads(result.output)["roles"] if r["role"] == "ft")
    assert ft["measured"]["filter_delay_ms"] == pytest.approx(1.5 / 83 * 1e3, abs=0.01)
    assert 2.0 + 18.07 <= ft["measured"]["sensing_delay_ms"] <= 2.0 + 12.05 + 18.07


def test_the_thesis_law_is_still_there() -> None:
    """``schedule: constant`` (and no force-rise detector) is the thesis's approach: 3.6 mm/s all the way."""
    profile = load_profile("twin", ["motions.approach.schedule=constant", "motions.approach.rate_detection=false"])
    forward, _ = approach_motions(profile)
    assert isinstance(forward, TranslationalAccommodation) and forward.detector is None
    assert forward.schedule is not None and forward.schedule.constant
    assert forward.schedule.free_speed == pytest.approx(0.0036)


@pytest.mark.long
def test_the_whole_grasp_runs_on_a_2_ms_loop_with_the_fast_sensor(tmp_path: Path) -> None:
    """profiles/twin-fast.yaml: the ATI-class sensor read every 2 ms (14 ticks per testbed tick). The whole grasp
    seats the lug, the contact within its budget and held within 1.25 × 50 FTU, the loop at its period."""
    result = CliRunner().invoke(cli, ["grasp", "--profile", "twin-fast", "--json", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["ok"] is True and data["steps"][-1]["reason"] == "seated"
    assert data["loop"]["period_ms"] == pytest.approx(2.0)
    ev = next(st for st in data["steps"] if st["step"] == "approach")["evidence"]
    assert ev["peak_force"] <= 1.75 * THRESHOLD
    assert ev["hold"]["peak_hold"] <= HOLD_BOUND and ev["hold"]["peak_regulating"] <= HOLD_BOUND
