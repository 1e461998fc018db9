"""The inward-finger-motion law (`ftgrasp.control.grasp.FingerClose`) on scripted ticks."""

from __future__ import annotations

import numpy as np
import pytest

from ftgrasp.control.base import Finished, Step, Tick
from ftgrasp.control.grasp import FingerClose

KF, KT = 1e-6, 1e-4  # the law's gains: m/N and rad/(N·m) per tick
MAX_STEP = 3e-4       # m per tick


def law(**kw: float) -> FingerClose:
    args = {"settle_force": 10.0, "settle_torque": 0.3, "settle_ticks": 5, "stopped": 2e-5, "engage_force": 5.0,
            "follow": 1.0, "max_step": MAX_STEP, "max_turn": 3e-3, "max_ticks": 200}
    args.update(kw)
    return FingerClose((KF, KF, KF), (KT, KT, KT), (True,) * 6, reference_wrench=np.zeros(6),
                       **args)  # type: ignore[arg-type]


def tick(i: int, wrench: list[float], opening: float | None) -> Tick:
    return Tick(i, 0.028, np.asarray(wrench, dtype=float), np.zeros(3), np.zeros(3), opening)  # 28 ms (§6.1.1)


def test_gives_way_along_the_force_and_clips_to_the_safe_step() -> None:
    m = law()
    out = m.step(tick(0, [0, 50.0, 0, 0, 0, 0.2], 0.06))
    assert isinstance(out, Step)
    assert out.dp.tolist() == pytest.approx([0.0, KF * 50.0, 0.0])  # along the force, K_f·f
    assert out.dr.tolist() == pytest.approx([0.0, 0.0, KT * 0.2])
    out = m.step(tick(1, [1000.0, 0, 0, 0, 0, 0], 0.06))  # 1 mm asked for: clipped to 0.3 mm
    assert isinstance(out, Step) and np.linalg.norm(out.dp) == pytest.approx(MAX_STEP)


def test_z_tracks_the_fingers_only_while_they_close_on_a_flank() -> None:
    m = law()
    m.step(tick(0, [0, 0, -40.0, 0, 0, 0], 0.060))
    out = m.step(tick(1, [0, 0, -40.0, 0, 0, 0], 0.059))  # the opening closed 1 mm: each finger 0.5 mm
    assert isinstance(out, Step)
    assert out.dp[2] == pytest.approx(-MAX_STEP)  # 0.04 mm of feedback + 0.5 mm of tracking, clipped to 0.3 mm
    assert m.followed == pytest.approx(-(0.060 - 0.059) / 2)  # follow = 1: each finger's travel
    before = m.followed
    m.step(tick(2, [0, 0, -40.0, 0, 0, 0], 0.059))  # stopped: no tracking
    m.step(tick(3, [0, 0, -2.0, 0, 0, 0], 0.058))   # closing, but no flank force: no tracking
    assert m.followed == before


def test_z_does_not_track_a_finger_pressed_sideways_into_its_groove() -> None:
    """One jaw clamped on a lug off to one side: the closing is the arm's travel over to it, the Z force the
    wedge's seat in its groove. Following it would lift the far wedge over its groove."""
    m = law()
    m.step(tick(0, [-150.0, 0, -40.0, 0, 0, 0], 0.060))
    out = m.step(tick(1, [-150.0, 0, -40.0, 0, 0, 0], 0.059))
    assert isinstance(out, Step)
    assert m.followed == 0.0
    assert out.dp[2] == pytest.approx(KF * -40.0)  # the feedback alone
    out = m.step(tick(2, [-30.0, 0, -40.0, 0, 0, 0], 0.058))  # the Z force dominates: a wedge on a flank
    assert m.followed == pytest.approx(-(0.059 - 0.058) / 2)


def test_closed_once_the_fingers_stop_and_the_mean_residual_settles() -> None:
    m = law()
    # A chattering clamp: ±12 N about zero, each tick beyond the 10 N tolerance, the mean within it.
    wrenches = [[0, 12.0 * (-1) ** i, 0, 0, 0, 0] for i in range(20)]
    ends = []
    for i, w in enumerate(wrenches):
        out = m.step(tick(i, w, 0.0432))
        if isinstance(out, Finished):
            ends.append((i, out))
            break
    assert ends and ends[0][1].reason == "closed" and ends[0][1].ok
    assert ends[0][0] == 5  # settle_ticks (5) still ticks after the first
    assert abs(ends[0][1].data["residual"][1]) <= 10.0  # settle_force


def test_moving_fingers_or_a_standing_force_do_not_count_as_closed() -> None:
    m = law(max_ticks=30)
    out: Step | Finished = Step(np.zeros(3), np.zeros(3))
    for i in range(30):
        out = m.step(tick(i, [0, 0, 0, 0, 0, 0], 0.06 - 1e-3 * i))  # still closing
        assert isinstance(out, Step)
    assert isinstance(m.step(tick(30, [0] * 6, 0.03)), Finished)  # the budget
    m = law(max_ticks=30)
    for i in range(30):
        out = m.step(tick(i, [0, 30.0, 0, 0, 0, 0], 0.0432))  # stopped, but pressed 30 N aside
        assert isinstance(out, Step)


def test_without_an_opening_and_without_a_stroke_time_the_law_refuses() -> None:
    out = law().step(tick(0, [0] * 6, None))
    assert isinstance(out, Finished) and not out.ok and out.reason == "no opening"


STALL = 12  # ticks: the stroke time given to the law, chosen for the test (more than settle_ticks, 5)


def test_switches_only_the_law_gives_way_and_stalls_after_the_stroke_time_once_settled() -> None:
    m = law(stall_ticks=STALL)
    out = m.step(tick(0, [0, 0, -40.0, 0, 0, 0], None))
    assert isinstance(out, Step)
    assert out.dp.tolist() == pytest.approx([0.0, 0.0, -40.0 * KF])  # K_f·f alone: no Z tracking without an opening
    assert m.followed == 0.0
    ends = []
    for i in range(1, 40):
        out = m.step(tick(i, [0, 12.0 * (-1) ** i, 0, 0, 0, 0], None))  # a clamp chattering ±12 N about zero
        if isinstance(out, Finished):
            ends.append((i, out))
            break
    assert ends and ends[0][1].reason == "stalled" and ends[0][1].ok
    assert ends[0][0] == STALL  # not before the stroke time, and at once after it with the mean settled
    assert ends[0][1].data["opening"] is None


def test_switches_only_a_standing_force_never_counts_as_stalled() -> None:
    m = law(stall_ticks=STALL, max_ticks=40)
    outs = [m.step(tick(i, [0, 30.0, 0, 0, 0, 0], None)) for i in range(40)]  # pressed 30 N aside (> 10 N)
    assert all(isinstance(o, Step) for o in outs)
    assert isinstance(m.step(tick(40, [0, 30.0, 0, 0, 0, 0], None)), Finished)  # the budget


def test_negative_gains_are_refused() -> None:
    with pytest.raises(ValueError, match="negative gain"):
        FingerClose((-1e-6, 0, 0), (0, 0, 0), (True,) * 6, settle_force=1, settle_torque=1, settle_ticks=1,
                    stopped=1e-5, engage_force=0, follow=0, max_step=1e-3, max_turn=1e-3, max_ticks=10)
