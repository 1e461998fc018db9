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
SHIFT_MM = load_profile("twin").strategy.retry_shift * 1e3  # the re-position after a wedge or finger met the lug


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
    move = retry.evidence["move_mm"]
    # strategy.retry_shift along the side force, which the +X wedge met: within 25° of +X
    assert retry.ok and math.hypot(*move) == pytest.approx(SHIFT_MM, abs=0.01) and move[0] >= 0.9 * SHIFT_MM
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
def test_a_retry_asked_past_the_tolerance_stops_at_it_and_is_refused_there(tmp_path: Path) -> None:
    """With an X tolerance of 2 mm, the re-position of strategy.retry_shift along +X would put the approach point
    beyond it: it goes to 2 mm and says so; the lug is 5.6 mm off, so each close complies further along +X, and a
    retry asked that way with less than 0.5 mm left to the bound is refused. The grasp fails: the design promises
    nothing there, and verify compares the seat with the 2 mm bound."""
    steps, summary = _grasp(tmp_path, "strategy.tolerances.dx=2 mm")
    retries = [s for s in steps if s.step == "retry"]
    first = retries[0]
    assert first.ok and "held at the design's tolerance along x" in first.reason
    assert first.evidence["held_at_tolerance"] == ["x"] and first.evidence["offset_mm"][0] == pytest.approx(2.0)
    assert first.evidence["asked_mm"][0] == pytest.approx(SHIFT_MM, abs=1.0)
    assert all(abs(s.evidence["offset_mm"][0]) <= 2.0 + 1e-9 for s in retries)
    refused = [s for s in retries if not s.ok]
    assert refused and all(s.reason.startswith("refused") and "leaves less than 0.5 mm" in s.reason for s in refused)
    assert not summary["ok"]


def test_a_re_position_is_held_within_the_tolerances() -> None:
    """`within_tolerance`: Table 3.1's X, Y and Z-turn bounds (0.37 in, 0.34 in, 8.6°) bound the approach point's
    re-position; a move asked past one goes to it, the others as asked."""
    import numpy as np

    from ftgrasp.strategy.grasp import within_tolerance

    tol = load_profile("twin").strategy.tolerances.model_dump()
    x, y, z = 0.37 * INCH, 0.34 * INCH, math.radians(8.6)
    target, beyond = within_tolerance(np.array([0.006, 0.0, 0.0]), np.array([0.005, -0.002, 0.0]), tol)
    assert target == pytest.approx([x, -0.002, 0.0]) and beyond == ["x"]
    target, beyond = within_tolerance(np.array([0.0, -0.008, -0.1]), np.array([0.0, -0.005, -0.1]), tol)
    assert target == pytest.approx([0.0, -y, -z]) and beyond == ["y", "about z"]
    target, beyond = within_tolerance(np.array([x, 0.0, 0.0]), np.array([-0.005, 0.0, 0.0]), tol)
    assert target == pytest.approx([x - 0.005, 0.0, 0.0]) and beyond == []  # back from the bound: as asked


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
    assert retries and all(_within_bounds(s) for s in retries)


def _within_bounds(retry: StepResult) -> bool:
    """The retry's approach point within Table 3.1's X and Y bounds (0.37 in, 0.34 in) of the nominal one."""
    x, y = retry.evidence["offset_mm"]
    return abs(x) <= 0.37 * INCH * 1e3 + 1e-9 and abs(y) <= 0.34 * INCH * 1e3 + 1e-9


# --- what each failure says, without the twin ----------------------------------------------------------------------
class _Arm:
    def __init__(self, flange: Any) -> None:
        self.flange = flange

    def read(self) -> Any:
        return self


class _Gripper:
    def __init__(self, opening: float | None) -> None:
        self.opening = opening

    def read(self) -> Any:
        return self


def _session(flange: Any = None, opening: float | None = None) -> Any:
    """A session's face for `_diagnose`: the twin profile, the arm's flange, the (closed) gripper's opening."""
    import types

    import numpy as np

    return types.SimpleNamespace(profile=load_profile("twin"), tool_start=np.eye(4), E=np.eye(4),
                                 arm=_Arm(np.eye(4) if flange is None else flange), gripper=_Gripper(opening))


def _approach(ok: bool, reason: str, wrench: list[float], **evidence: Any) -> StepResult:
    return StepResult("approach", ok, reason, {"wrench": wrench, **evidence})


@pytest.mark.parametrize(("steps", "move_mm"), [
    # across the approach: strategy.retry_shift along the side force
    ([StepResult("open", True, "open"), _approach(False, "lateral force ...", [33.0, 0.0, -10.0, 0, 0, 0],
                                                  failure="lateral")], (SHIFT_MM, 0.0)),
    # met 26 mm early with the moment of a contact 60 mm out along −X (τ = r × F: τy = −rx·fz): toward −X
    ([StepResult("open", True, "open"), _approach(True, "contact", [0.0, 0.0, -10.0, 0.0, -0.6, 0.0]),
      StepResult("check height", False, "the lug is not where it should be", {"dz_mm": 26.0})], (-SHIFT_MM, 0.0)),
    # a held contact that slid, 40 mm out along +Y (τx = ry·fz): toward +Y
    ([StepResult("open", True, "open"),
      _approach(False, "contact, then the hold did not settle: ...", [0.0, 0.0, -10.0, -0.4, 0.0, 0.0])],
     (0.0, SHIFT_MM)),
    # relieved along the approach but still pressed sideways (a finger against the lug's side): along the force
    ([StepResult("open", True, "open"), _approach(True, "contact", [0.0, 0.0, -10.0, 0, 0, 0]),
      StepResult("relieve", False, "no relief: ... still 23.3 N sideways ...",
                 {"backdrive_reason": "relieved", "lateral_force": 23.3, "wrench": [0.0, -23.3, -1.0, 0, 0, 0]})],
     (0.0, -SHIFT_MM)),
])
def test_each_explained_failure_moves_the_approach_point_its_way(steps: list[StepResult],
                                                                 move_mm: tuple[float, float]) -> None:
    from ftgrasp.strategy.grasp import _diagnose

    found = _diagnose(_session(), steps, None)
    assert found is not None
    assert [round(float(v) * 1e3, 3) for v in found[1][:2]] == pytest.approx(list(move_mm), abs=1e-6)


def test_the_close_that_moved_the_tool_is_followed_and_the_unexplained_are_not() -> None:
    import numpy as np

    from ftgrasp import spatial
    from ftgrasp.strategy.grasp import _diagnose

    moved = spatial.transform(spatial.rot_z(math.radians(2.0)), (0.004, -0.002, 0.0))
    inward = [StepResult("open", True, "open"), StepResult("inward finger motion", False, "not at rest")]
    found = _diagnose(_session(moved), inward, np.eye(4))
    assert found is not None
    assert found[1] == pytest.approx([0.004, -0.002, math.radians(2.0)])
    assert _diagnose(_session(), inward, np.eye(4)) is None  # the close moved nothing: no idea where the lug is
    near_axis = [StepResult("open", True, "open"), _approach(True, "contact", [0.0, 0.0, -10.0, 0.0, 0.05, 0.0]),
                 StepResult("check height", False, "the lug is not where it should be", {"dz_mm": 26.0})]
    assert _diagnose(_session(), near_axis, None) is None  # 5 mm off the axis: no finger's edge
    levelled = [StepResult("open", True, "open"), StepResult("check contact", False, "beyond rx", {"rx_deg": 12.0})]
    assert _diagnose(_session(), levelled, None) is None  # beyond the design's bound: never retried


@pytest.mark.parametrize(("moved_mm", "opening_mm", "expected_mm"), [
    # the twin profile's window is 47-50 mm around the seated 48.5 mm: 58.9 mm is one finger held off by 10.4 mm
    # (its ridge on a face), the tool 5.2 mm past the lug's centre toward it, along the closing axis X
    ((9.6, 1.0), 58.9, (4.4, 1.0)),
    ((-9.6, 1.0), 58.9, (-4.4, 1.0)),
    ((3.0, -2.0), 58.9, (0.0, -2.0)),  # never back past where the close started
    ((9.6, 1.0), 49.0, (9.6, 1.0)),  # seated width: the tool is where the lug is
    ((9.6, 1.0), None, (9.6, 1.0)),  # no opening readout: nothing to correct by
])
def test_a_close_stopped_wide_is_followed_to_the_lugs_centre(moved_mm: tuple[float, float], opening_mm: float | None,
                                                             expected_mm: tuple[float, float]) -> None:
    from ftgrasp import spatial
    from ftgrasp.strategy.grasp import _diagnose

    moved = spatial.transform(None, (moved_mm[0] * 1e-3, moved_mm[1] * 1e-3, 0.0))
    verify = [StepResult("open", True, "open"), StepResult("inward finger motion", True, "closed"),
              StepResult("center", True, "settled"), StepResult("verify", False, "finger opening ... is wider ...")]
    import numpy as np

    found = _diagnose(_session(moved, None if opening_mm is None else opening_mm * 1e-3), verify, np.eye(4))
    assert found is not None
    assert [round(float(v) * 1e3, 3) for v in found[1][:2]] == pytest.approx(list(expected_mm), abs=1e-6)


def test_only_fingers_that_came_to_rest_closed_are_taken_as_one_held_off() -> None:
    """A close whose budget ran out (the fingers still moving, or never closed) says nothing of a finger held off:
    the approach point follows the tool as it is; and a correction that leaves less than the 0.5 mm a retry needs
    (the close moved 3 mm along X with one finger 10.4 mm off: the lug is where the close began) is no retry."""
    import numpy as np

    from ftgrasp import spatial
    from ftgrasp.strategy.grasp import _diagnose

    moved = spatial.transform(None, (0.0096, 0.001, 0.0))
    timed_out = [StepResult("open", True, "open"), StepResult("inward finger motion", False, "not at rest")]
    found = _diagnose(_session(moved, 0.0589), timed_out, np.eye(4))
    assert found is not None and found[1][:2] == pytest.approx([0.0096, 0.001])
    closed = [StepResult("open", True, "open"), StepResult("inward finger motion", True, "closed"),
              StepResult("verify", False, "finger opening ... is wider ...")]
    short = spatial.transform(None, (0.003, 0.0, 0.0))
    assert _diagnose(_session(short, 0.0589), closed, np.eye(4)) is None
    # a center step that did not settle: the fingers were still sliding in, the opening is not of fingers at rest
    unsettled = [StepResult("open", True, "open"), StepResult("inward finger motion", True, "closed"),
                 StepResult("center", False, "the residual wrench did not settle"),
                 StepResult("verify", False, "finger opening ... is wider ...")]
    found = _diagnose(_session(moved, 0.0534), unsettled, np.eye(4))
    assert found is not None and found[1][:2] == pytest.approx([0.0096, 0.001])
    # a re-close that could not open: the opening read is not of fingers at rest closed
    reopen_failed = [*closed, StepResult("open to close again", False, "the open switch did not make")]
    found = _diagnose(_session(moved, 0.0589), reopen_failed, np.eye(4))
    assert found is not None and found[1][:2] == pytest.approx([0.0096, 0.001])


def test_after_a_re_close_the_finger_held_off_is_judged_by_that_close() -> None:
    """The first close began at x = −9 mm and stopped wide; the re-close began where that one ended, at +2 mm (its
    −X finger now held off, 4 mm wide: the tool moved −4 mm in it, ending at −2 mm). The lug's centre lies δ/2 =
    (52.5 − 48.5)/2 = 2 mm back along the re-close's motion, at 0: the approach point follows the whole motion
    since the first contact (+7 mm) corrected by +2 mm, to +9 mm from the first contact, i.e. 0 in the start
    frame when the first contact was at −9 mm."""

    from ftgrasp import spatial
    from ftgrasp.strategy.grasp import _diagnose

    first = spatial.transform(None, (-0.009, 0.0, 0.0))
    reclose_start = spatial.transform(None, (0.002, 0.0, 0.0))
    now = spatial.transform(None, (-0.002, 0.0, 0.0))
    steps = [StepResult("open", True, "open"), StepResult("inward finger motion", True, "closed"),
             StepResult("verify", False, "finger opening ... is wider ..."),
             StepResult("open to close again", True, "open"), StepResult("inward finger motion", True, "closed"),
             StepResult("verify", False, "finger opening ... is wider ...")]
    found = _diagnose(_session(now, 0.0525), steps, first, [first, reclose_start])
    assert found is not None
    assert [round(float(v) * 1e3, 3) for v in found[1][:2]] == pytest.approx([9.0, 0.0], abs=1e-6)
    # a re-close that moved less than δ/4 = 1 mm (it began at −1.5 mm and ended at −2 mm) began with the same finger
    # held off: the first close's motion judges, +7 mm toward the +X finger, so the lug's centre is δ/2 = 2 mm back of
    # where the tool is: the approach point follows +7 − 2 = +5 mm
    found = _diagnose(_session(now, 0.0525), steps, first, [first, spatial.transform(None, (-0.0015, 0.0, 0.0))])
    assert found is not None
    assert [round(float(v) * 1e3, 3) for v in found[1][:2]] == pytest.approx([5.0, 0.0], abs=1e-6)


@pytest.mark.long
def test_fingers_held_off_the_seat_by_friction_are_closed_again_and_seat(tmp_path: Path) -> None:
    """A corner at 0.6 × every bound (dx, dy +, dz, rx −, ry +, rz −; sensor seed 14) where the first close stops
    with the fingers 58.8 mm apart: one finger's wedge or ridge held on the lug's face by friction (μ 0.4), 10 mm
    off its groove, while the arm has already complied toward the lug. Opened and closed again from there
    (strategy.recloses), it seats against the twin's true seat, without a retry; without re-closes and retries the
    same corner fails."""
    error = {"dx": 0.6 * 0.37 * INCH, "dy": 0.6 * 0.34 * INCH, "dz": -0.6 * 0.25 * INCH,
             "rx": -0.6 * math.radians(11.1), "ry": 0.6 * math.radians(6.3), "rz": -0.6 * math.radians(8.6)}
    steps, summary = _grasp(tmp_path, error=error, seed=14)
    names = [s.step for s in steps]
    assert "open to close again" in names and "retry" not in names  # seated by the re-close, without a retry
    assert summary["attempts"] == 1
    first = steps[names.index("verify")]
    assert not first.ok and first.evidence["opening_mm"] > 50.0  # strategy.opening_window's top
    assert summary["ok"] and names[-1] == "verify" and steps[-1].ok
    seat = summary["seat_error"]
    assert seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG
    _, without = _grasp(tmp_path / "without", "strategy.recloses=0", "strategy.retries=0", error=error, seed=14)
    assert not without["ok"]


@pytest.mark.long
def test_a_finger_held_off_after_the_re_closes_is_retried_from_the_lugs_centre_and_seats(tmp_path: Path) -> None:
    """A corner at 0.6 × every bound (dx +, dy −, dz −, rx +, ry +, rz −; sensor seed 26) whose closes all stop
    about 10.4 mm wider than the seated 48.5 mm: one finger held off its groove by a wedge or ridge on a face, the
    arm complied 9.6 mm along X, past the X bound of 9.4 mm (Table 3.1: 0.37 in). On the rack the tool then sits
    half the excess opening past the lug's centre, so the retry goes 5.2 mm less far, within the bound, and
    seats."""
    error = {"dx": 0.6 * 0.37 * INCH, "dy": -0.6 * 0.34 * INCH, "dz": -0.6 * 0.25 * INCH,
             "rx": 0.6 * math.radians(11.1), "ry": 0.6 * math.radians(6.3), "rz": -0.6 * math.radians(8.6)}
    steps, summary = _grasp(tmp_path, error=error, seed=26)
    retries = [s for s in steps if s.step == "retry"]
    assert retries and retries[0].ok and "wider than seated" in retries[0].reason
    assert all(_within_bounds(s) for s in retries)
    assert summary["ok"] and steps[-1].step == "verify" and steps[-1].ok
    seat = summary["seat_error"]
    assert seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG
