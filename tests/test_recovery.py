"""Recovery: a capture that failed in a way its evidence explains is tried again from a re-positioned approach
point; one that the evidence does not explain, or whose re-position would leave the design's tolerances, is not.
Never a false success: every grasp reported seated here is checked against the twin's true seat."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from ftgrasp.profile import load_profile
from ftgrasp.report import Report
from ftgrasp.session import Session
from ftgrasp.strategy.approach import StepResult, final_attempt
from ftgrasp.strategy.grasp import grasp

INCH = 0.0254
# A corner of the error box at 0.6 × every Table 3.1 bound (thesis: 0.37 in, 0.34 in, 0.25 in, 11.1°, 6.3°,
# 8.6°) with ry negative: the +X finger's wedge meets the lug's edge sideways on the way down (33 N across the
# approach against 10 N along it), so the first approach fails.
CORNER = {"dx": 0.6 * 0.37 * INCH, "dy": 0.6 * 0.34 * INCH, "dz": 0.6 * 0.25 * INCH,
          "rx": 0.6 * math.radians(11.1), "ry": -0.6 * math.radians(6.3), "rz": 0.6 * math.radians(8.6)}
SEATED_MM, SEATED_DEG = 0.5, 0.5  # the grasp's criterion against the true seat


def _grasp(tmp_path: Path, *extra: str, error: dict[str, float] | None = None,
           seed: int = 3) -> tuple[list[StepResult], dict[str, Any]]:
    """The twin grasp from ``error`` (default: the corner above): its steps and its summary (with the truth)."""
    overrides = [f"drivers.ft.options.scene.error.{k}={v!r}" for k, v in (CORNER if error is None else error).items()]
    overrides += [f"drivers.ft.options.seed={seed}", "record.figures=false", *extra]
    session = Session(load_profile("twin", overrides), "grasp", out=tmp_path)
    report = Report(session)
    with session:
        steps = grasp(session)
        report.measure()
    summary, _ = report.finish(steps, "verify")
    return steps, summary


def test_final_attempt_is_what_follows_the_last_reposition() -> None:
    s = [StepResult("approach", False, "lateral"), StepResult("retry", True, "x"),
         StepResult("re-position", True, "arrived"), StepResult("approach", True, "contact"),
         StepResult("verify", True, "seated")]
    assert [x.step for x in final_attempt(s)] == ["approach", "verify"]
    assert final_attempt(s[:1]) == s[:1]  # no retry: the whole sequence
    failed_move = [*s[:2], StepResult("re-position", False, "fault")]
    assert final_attempt(failed_move) == failed_move  # a re-position that failed starts no attempt


@pytest.mark.long  # whole grasps on the twin
def test_a_wedge_met_sideways_is_retried_and_seats(tmp_path: Path) -> None:
    steps, summary = _grasp(tmp_path)
    names = [s.step for s in steps]
    assert names[:2] == ["open", "approach"] and not steps[1].ok
    assert steps[1].evidence["failure"] == "lateral"
    retry = steps[names.index("retry")]
    assert retry.ok and retry.evidence["move_mm"] == pytest.approx([3.0, 0.0], abs=1.0)  # strategy.retry_shift
    assert names[-3:] == ["inward finger motion", "center", "verify"]
    assert summary["ok"] and summary["attempts"] == 2
    seat = summary["seat_error"]
    assert seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG


@pytest.mark.long
def test_without_retries_the_same_corner_fails_and_says_so(tmp_path: Path) -> None:
    steps, summary = _grasp(tmp_path, "strategy.retries=0")
    assert not summary["ok"] and "retry" not in [s.step for s in steps]
    assert summary["attempts"] == 1


@pytest.mark.long
def test_a_retry_beyond_the_tolerance_is_refused(tmp_path: Path) -> None:
    """With an X tolerance of 2 mm, the 3 mm re-position would put the approach point beyond it: refused, and
    the grasp fails (the design promises nothing there)."""
    steps, summary = _grasp(tmp_path, "strategy.tolerances.dx=2 mm")
    retry = next(s for s in steps if s.step == "retry")
    assert not retry.ok and retry.reason.startswith("refused") and "along x" in retry.reason
    assert steps[-1] is retry and not summary["ok"]


@pytest.mark.long
def test_a_finger_landed_on_the_top_is_retried_toward_its_side(tmp_path: Path) -> None:
    """A lug 0.74 × Table 3.1's X bound off and turned 0.75 × its Z bound: a finger comes down on its top, 31.6 mm
    earlier than the feet would (beyond the Z tolerance, 0.25 in plus what the tilt allowance adds), off to the +X
    side. The retry moves the approach point toward that side; the grasp then seats on the true seat."""
    error = {"dx": 0.0069418468896836295, "dy": 0.0031060574856323787, "dz": 0.0004188648523619316,
             "rx": -0.06915713949313629, "ry": -0.05970121674958084, "rz": 0.11285602082396952}
    steps, summary = _grasp(tmp_path, error=error, seed=5)
    names = [s.step for s in steps]
    first = names.index("check height")
    assert not steps[first].ok and steps[first].evidence["dz_mm"] > 25.0
    retry = steps[names.index("retry")]
    assert retry.ok and "early" in retry.reason and retry.evidence["move_mm"][0] > 2.0  # toward +X
    assert summary["ok"] and summary["attempts"] >= 2
    seat = summary["seat_error"]
    assert seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG


@pytest.mark.long
def test_beyond_the_bound_the_retries_never_make_a_success(tmp_path: Path) -> None:
    """1.5 × Table 3.1's X bound (thesis 3.3: beyond a bound the design guarantees no grasp): whatever the retries
    do, the grasp is reported failed — the re-positions are bounded by the same tolerance, and verify compares the
    seat with where the lug should be."""
    steps, summary = _grasp(tmp_path, error={"dx": 0.0141})
    assert not summary["ok"]
    retries = [s for s in steps if s.step == "retry"]
    assert retries and all(abs(v) <= 0.37 * INCH * 1e3 for s in retries for v in s.evidence["offset_mm"])
