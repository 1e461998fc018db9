"""Tests of ftgrasp.loop: the deadline grid, the overrun rule, the sim clock, GC/scheduler handling.

Timing logic runs on a fake time source (every reading costs 1 µs, sleeps are exact) so the assertions are exact
on a noisy machine; one smoke test uses the real clock and checks the loop's own accounting of it.
"""

from __future__ import annotations

import gc
import json
import os
import time
import warnings
from typing import Any

import pytest

from ftgrasp.loop import ControlLoop, LoopStats, SimClock, TickTiming, WallClock

PERIOD = 0.010  # s; default late tolerance is then min(0.25·period, 2 ms) = 2 ms (WallClock docstring)
STATS_KEYS = "period_ms ticks overruns lateness_ms_p50 lateness_ms_p99 lateness_ms_max compute_us_median compute_us_p99"


class FakeTime:
    """A time source whose every reading costs ``cost`` s (like a spinning CPU) and whose sleeps are exact."""

    def __init__(self, cost: float = 1e-6) -> None:
        self.now = 1000.0
        self.cost = cost
        self.sleeps: list[float] = []
        self.oversleep: list[float] = []  # extra s added to the next sleeps (a preempted process)

    def time(self) -> float:
        self.now += self.cost
        return self.now

    def sleep(self, dt: float) -> None:
        assert dt > 0
        self.sleeps.append(dt)
        self.now += dt + (self.oversleep.pop(0) if self.oversleep else 0.0)

    def clock(self, period: float = PERIOD, **kw: Any) -> WallClock:
        return WallClock(period, time_fn=self.time, sleep_fn=self.sleep, **kw)


class FakeSim:
    def __init__(self) -> None:
        self.time = 5.0
        self.advances: list[float] = []

    def advance(self, dt: float) -> None:
        self.advances.append(dt)
        self.time += dt


def run_recording(clock: WallClock | SimClock, n: int, work: Any = None) -> tuple[LoopStats, list[TickTiming]]:
    """Run ``n`` ticks; ``work(timing)`` runs inside each; returns the stats and every timing seen."""
    seen: list[TickTiming] = []

    def tick(timing: TickTiming) -> bool:
        seen.append(timing)
        if work is not None:
            work(timing)
        return True

    return ControlLoop(clock).run(tick, max_ticks=n), seen


def test_deadlines_are_absolute_a_slow_tick_does_not_shift_the_grid() -> None:
    ft = FakeTime()

    def work(timing: TickTiming) -> None:
        ft.now += 0.6 * PERIOD

    clock = ft.clock()
    assert clock.spin == pytest.approx(0.001)  # default: 0.1·period within [0.5, 2.5] ms
    stats, seen = run_recording(clock, 20, work)
    assert stats.ticks == 20 and stats.overruns == 0
    for k, timing in enumerate(seen, start=1):
        assert timing.index == k - 1
        assert timing.t - timing.lateness == pytest.approx(k * PERIOD, abs=1e-9)  # deadline k = start + k·period
        # woke at the deadline, not 0.6 period after the last one: the wake is the first reading at or past the
        # deadline, and readings are ft.cost (1 µs) apart
        assert 0.0 <= timing.lateness <= ft.cost
    assert [t.dt for t in seen[1:]] == pytest.approx([PERIOD] * 19, abs=ft.cost)  # two such wakes apart
    # It slept to deadline − spin (0.4 period − 1 ms after each tick) and spun the rest; the sleep is shorter by
    # the last wake's lateness and the one reading before it, each under ft.cost.
    assert ft.sleeps[1:] == pytest.approx([0.4 * PERIOD - 0.001] * 19, abs=2 * ft.cost)


def test_a_stall_of_2_5_periods_skips_exactly_the_missed_deadlines_without_catch_up() -> None:
    ft = FakeTime()
    calls: list[float] = []

    def work(timing: TickTiming) -> None:
        calls.append(ft.now)
        if timing.index == 2:  # the tick at deadline 3 takes 2.5 periods: deadlines 4 and 5 pass meanwhile
            ft.now += 2.5 * PERIOD

    stats, seen = run_recording(ft.clock(), 6, work)
    assert len(calls) == 6  # no burst of catch-up ticks
    deadlines = [round((t.t - t.lateness) / PERIOD, 6) for t in seen]
    assert deadlines == [1, 2, 3, 6, 7, 8]  # back on the same grid
    assert stats.overruns == 2
    assert [t.skipped for t in seen] == [0, 0, 0, 2, 0, 0]
    assert seen[3].dt == pytest.approx(3 * PERIOD, abs=ft.cost)  # wakes at deadlines 3 and 6, each < 1 reading late
    # Deadline 4 was found 1.5 periods late, deadline 5 0.5 periods late: both kept in the lateness statistics
    # (plus tick 3's lateness and the reading that found it, each under ft.cost).
    assert stats.lateness_ms_max == pytest.approx(1.5 * PERIOD * 1e3, abs=2 * ft.cost * 1e3)
    # 8 samples: 6 on-time wakes and the stall's 15 and 5 ms; np.percentile's 99th interpolates between the top two
    assert 0.5 * PERIOD * 1e3 < stats.lateness_ms_p99 < 1.5 * PERIOD * 1e3
    assert stats.lateness_ms_p50 <= ft.cost * 1e3  # the median is an on-time wake


def test_a_late_wake_within_tolerance_runs_and_beyond_it_is_skipped() -> None:
    ft = FakeTime()
    ft.oversleep = [0.0, 0.001]  # the 2nd sleep wakes 1 ms late: below the 2 ms tolerance, the tick runs
    stats, seen = run_recording(ft.clock(spin=0.0005), 4)
    # it slept to deadline − spin, so it wakes 1 ms − spin late, plus the one reading that finds it
    assert stats.overruns == 0 and seen[1].lateness == pytest.approx(0.001 - 0.0005, abs=ft.cost)

    ft = FakeTime()
    ft.oversleep = [0.0, 0.032]  # the 2nd sleep wakes 31.5 ms after deadline 2 (a preempted process)
    stats, seen = run_recording(ft.clock(spin=0.0005), 4)
    assert stats.overruns == 3  # deadlines 2, 3, 4 found 31.5, 21.5, 11.5 ms late: counted and skipped
    deadlines = [round((t.t - t.lateness) / PERIOD, 6) for t in seen]
    assert deadlines == [1, 5, 6, 7]  # deadline 5, 1.5 ms late (within tolerance), runs at once
    # 32 ms − spin − 3 periods past deadline 5, plus two readings (the one that found the overrun, the next one)
    late_5 = 0.032 - 0.0005 - 3 * PERIOD + 2 * ft.cost
    assert seen[1].skipped == 3 and seen[1].lateness == pytest.approx(late_5, abs=1e-12)  # 1e-12: float64 at 1000 s
    assert stats.lateness_ms_max == pytest.approx((0.032 - 0.0005 + ft.cost) * 1e3, abs=1e-9)  # deadline 2's

    ft = FakeTime()
    ft.oversleep = [0.0, 0.0335]  # 33 ms after deadline 2: deadline 5 is then 3 ms late, beyond 2 ms: skipped too
    stats, seen = run_recording(ft.clock(spin=0.0005), 4)
    assert stats.overruns == 4 and [round((t.t - t.lateness) / PERIOD, 6) for t in seen] == [1, 6, 7, 8]


def test_period_below_one_millisecond_is_rejected_with_the_minimum() -> None:
    for make in (WallClock, SimClock):
        with pytest.raises(ValueError, match=r"at least 1 ms \(got 0.5 ms\)"):
            make(0.0005)
        assert make(0.001).period == 0.001


def test_sim_clock_advances_once_per_tick_by_exactly_the_period_and_never_sleeps(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def no_sleep(dt: float) -> None:
        raise AssertionError("the sim clock slept")

    monkeypatch.setattr(time, "sleep", no_sleep)
    sim = FakeSim()
    advances_at_tick: list[int] = []
    stats, seen = run_recording(SimClock(0.028, sim), 50, lambda t: advances_at_tick.append(len(sim.advances)))
    assert sim.advances == [0.028] * 50
    assert advances_at_tick == list(range(1, 51))  # exactly one advance before each tick
    assert [t.t for t in seen] == pytest.approx([0.028 * k for k in range(1, 51)])  # since start (sim began at 5 s)
    assert all(t.lateness == 0.0 and t.dt == pytest.approx(0.028) for t in seen)
    assert stats.ticks == 50 and stats.overruns == 0 and stats.lateness_ms_max == 0.0


def test_sim_clock_without_simulation_counts_virtual_time() -> None:
    _, seen = run_recording(SimClock(0.002), 3)
    assert [t.t for t in seen] == pytest.approx([0.002, 0.004, 0.006])


def test_tick_returning_false_ends_the_loop_and_compute_time_is_measured() -> None:
    def tick(timing: TickTiming) -> bool:
        time.sleep(0.002)  # the work: time.sleep suspends for at least its argument (Python docs)
        return timing.index < 4

    stats = ControlLoop(SimClock(0.01)).run(tick)
    assert stats.ticks == 5
    assert stats.compute_us_median >= 2000.0 and stats.compute_us_p99 >= 2000.0
    d = stats.as_dict()
    assert sorted(d) == sorted(STATS_KEYS.split())
    assert json.loads(json.dumps(d)) == d and d["period_ms"] == 10.0 and d["ticks"] == 5


def test_stats_ring_keeps_the_latest_samples_and_the_all_time_max() -> None:
    stats = LoopStats(0.01, capacity=8)
    for i in range(20):
        stats.record_lateness(0.001 * i)
    assert stats.lateness_ms_p50 == pytest.approx(15.5)  # median of 12..19 ms
    assert stats.lateness_ms_max == pytest.approx(19.0)
    assert LoopStats(0.01).as_dict()["lateness_ms_p99"] == 0.0


def test_gc_is_frozen_for_the_run_and_restored_when_the_tick_raises() -> None:
    assert gc.isenabled()
    frozen_before = gc.get_freeze_count()
    ft = FakeTime()
    loop = ControlLoop(ft.clock())
    inside: list[bool] = []

    def tick(timing: TickTiming) -> bool:
        inside.append(gc.isenabled())
        if timing.index == 2:
            raise ValueError("driver fault")
        return True

    with pytest.raises(ValueError, match="driver fault") as info:
        loop.run(tick)
    assert inside == [False, False, False]
    assert gc.isenabled() and gc.get_freeze_count() == frozen_before
    assert loop.stats.ticks == 3 and info.value.loop_stats is loop.stats  # type: ignore[attr-defined]


def test_keyboard_interrupt_propagates_with_stats_kept() -> None:
    ft = FakeTime()
    loop = ControlLoop(ft.clock())

    def tick(timing: TickTiming) -> bool:
        if timing.index == 4:
            raise KeyboardInterrupt
        return True

    with pytest.raises(KeyboardInterrupt):
        loop.run(tick)
    assert loop.stats.ticks == 5 and loop.stats.as_dict()["ticks"] == 5 and gc.isenabled()


def test_realtime_without_permission_warns_once_and_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    ft = FakeTime()
    clock = ft.clock(realtime=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first, _ = run_recording(clock, 5)
        second, _ = run_recording(clock, 5)  # a second run on the same clock does not warn again
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1
    assert "SCHED_FIFO" in messages[0] and "CAP_SYS_NICE" in messages[0] and "ulimit -r" in messages[0]
    assert "loop.realtime: false" in messages[0]
    assert first.ticks == 5 and second.ticks == 5


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="POSIX scheduling API not available")
def test_realtime_scheduling_is_restored_on_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, int]] = []
    monkeypatch.setattr(
        os, "sched_setscheduler", lambda pid, policy, param: calls.append((policy, param.sched_priority))
    )
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    run_recording(FakeTime().clock(realtime=True, priority=70), 2)
    assert calls == [(os.SCHED_FIFO, 70), before]


def test_wall_clock_smoke_real_time_5ms_40_ticks() -> None:
    clock = WallClock(0.005)
    t0 = time.perf_counter()
    stats, seen = run_recording(clock, 40)
    elapsed = time.perf_counter() - t0
    assert stats.ticks == 40
    # On the real clock every tick ran at a deadline of the 5 ms grid (a whole number of periods after start, to
    # float64 rounding), no later than the late tolerance (the overrun rule, module docstring of ftgrasp.loop) ...
    grid = [(t.t - t.lateness) / clock.period for t in seen]
    assert grid == pytest.approx([round(k) for k in grid], abs=1e-9)
    assert all(0.0 <= t.lateness <= clock.late_tolerance for t in seen)
    # ... the 40th at deadline 40 plus the deadlines skipped as overruns, so at least 40 periods of real time
    # after start, which came after t0,
    assert round(grid[-1]) == 40 + stats.overruns
    assert elapsed >= seen[-1].t
    # ... and not much later: time.sleep wakes at most 2.5 ms late (WallClock docstring, measured on a VM), so
    # after sleeping to deadline − spin (0.5 ms) a wake is at most 2 ms late, less than one period beyond the
    # 1.25 ms tolerance: a wait skips at most one deadline.
    assert stats.overruns <= stats.ticks
