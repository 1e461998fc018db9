"""The watchdog stops on the evidence of a broken stream within one tick, and writes nothing after it.

Each fault is injected at a known tick by wrapping the kinematic cell's drivers after the session has opened them
(a sensor whose values freeze, whose stamps run ahead or back, whose sequence goes back; an arm whose reading stops
following or jumps; a gripper that loses its air; a read that stalls the wall clock). The wrappers count the
ticks (one F/T read each) and the setpoints written, so each test asserts the tick the session stopped at and that
no setpoint was written from it on. The twin's testbed sensor model (whole FTU counts) shows that a normal
approach does not trip the frozen-wrench check.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import SafetyFault
from ftgrasp.hal import ArmState, GripperState, WrenchSample
from ftgrasp.loop import ControlLoop, WallClock
from ftgrasp.profile import load_profile
from ftgrasp.record import read_session
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach, approach_motions
from ftgrasp.strategy.level import level
from ftgrasp.watchdog import Watchdog
from tests.fixtures import world_of

PERIOD = 0.028  # s: thesis.yaml's loop.period, which sim.yaml extends (RCCL's 28 ms)
STEP = 1e-4  # m per tick: the thesis's approach, 3.6 mm/s × 28 ms (thesis.yaml motions.approach.speed)


class Tap:
    """Counts ticks (one F/T read each) and the ticks at which setpoints were written; ``k`` the injection tick."""

    def __init__(self) -> None:
        self.tick = -1
        self.k = 10**9
        self.writes: list[int] = []
        self.last_command: Any = None

    def after(self) -> list[int]:
        """The ticks, at or after the injection, at which a setpoint was written."""
        return [t for t in self.writes if t >= self.k]


class FT:
    """The session's F/T sensor seen through ``change(tap, sample) -> sample`` from tick ``tap.k`` on."""

    def __init__(self, inner: Any, tap: Tap, change: Callable[[Tap, WrenchSample], WrenchSample] | None) -> None:
        self.inner, self.tap, self.change = inner, tap, change
        self.simulated = inner.simulated
        self.name = inner.name

    def read(self) -> WrenchSample:
        self.tap.tick += 1
        sample = self.inner.read()
        if self.change is not None and self.tap.tick >= self.tap.k:
            sample = self.change(self.tap, sample)
        return sample

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class ArmTap:
    """The session's arm, counting writes, its reading seen through ``change(tap, state)`` from tick ``tap.k``."""

    def __init__(self, inner: Any, tap: Tap, change: Callable[[Tap, ArmState], ArmState] | None) -> None:
        self.inner, self.tap, self.change = inner, tap, change
        self.name = inner.name

    def read(self) -> ArmState:
        state = self.inner.read()
        if self.change is not None and self.tap.tick >= self.tap.k:
            state = self.change(self.tap, state)
        return state

    def write(self, flange: Any) -> None:
        self.tap.writes.append(self.tap.tick)
        self.tap.last_command = np.array(flange, dtype=float)
        self.inner.write(flange)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class GripperTap:
    def __init__(self, inner: Any, tap: Tap, change: Callable[[Tap, GripperState], GripperState] | None) -> None:
        self.inner, self.tap, self.change = inner, tap, change
        self.name = inner.name

    def read(self) -> GripperState:
        state = self.inner.read()
        if self.change is not None and self.tap.tick >= self.tap.k:
            state = self.change(self.tap, state)
        return state

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def sim_profile(*overrides: str) -> Any:
    # sim.yaml as shipped: 0.3 N and 0.005 N·m of sensor noise, the 20 N/mm plane 20 mm below the tool
    return load_profile("sim", list(overrides))


def wrapped(session: Session, ft: Any = None, arm: Any = None, gripper: Any = None) -> Tap:
    tap = Tap()
    session.ft = FT(session.ft, tap, ft)  # type: ignore[assignment]
    session.arm = ArmTap(session.arm, tap, arm)  # type: ignore[assignment]
    if session.gripper is not None:
        session.gripper = GripperTap(session.gripper, tap, gripper)  # type: ignore[assignment]
    return tap


def run_approach(tmp_path: Path, offset: int, *, ft: Any = None, arm: Any = None, gripper: Any = None,
                 profile: Any = None) -> tuple[Session, Tap, SafetyFault]:
    """Bias at rest, then inject from the approach's tick ``offset`` on and approach until the fault."""
    profile = profile or sim_profile()
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        tap = wrapped(s, ft, arm, gripper)
        forward, _ = approach_motions(profile)
        s.take_bias()
        tap.k = tap.tick + 1 + offset
        s.run(forward)
    return s, tap, info.value


def replace(sample: WrenchSample, **changes: Any) -> WrenchSample:
    return dataclasses.replace(sample, **changes)


# --- the F/T stream -----------------------------------------------------------------------------------------
def test_frozen_values_stop_the_approach_on_the_tenth_repeat(tmp_path: Path) -> None:
    frozen: dict[str, Any] = {}

    def freeze(tap: Tap, sample: WrenchSample) -> WrenchSample:
        # the stream goes on (seq and stamp advance) but hands over the values of tick k
        value = frozen.setdefault("w", sample.wrench.copy())
        return replace(sample, wrench=value.copy())

    s, tap, fault = run_approach(tmp_path, 50, ft=freeze)  # 50 ticks = 5 mm into the 20 mm of free space
    n = s.profile.watchdog.frozen_samples
    assert n == 10  # the default (profile.WatchdogSettings.frozen_samples)
    assert "watchdog.frozen_samples 10" in str(fault) and "frozen" in str(fault)
    # tick k is the first of the identical samples: the tenth is tick k + 9, and it writes nothing
    assert tap.tick == tap.k + n - 1
    assert max(tap.writes) == tap.tick - 1
    assert fault.evidence["samples"] == n
    # the tool moved 9 ticks of 0.1 mm (the approach's speed before contact) meanwhile
    # (the law's step is 0.1 mm less the noise's share of the threshold: 0.3 N of 69.5 N, under 2 %)
    assert fault.evidence["travel_m"] == pytest.approx((n - 1) * STEP, rel=0.02)


def test_frozen_values_at_rest_are_not_a_fault(tmp_path: Path) -> None:
    """A sensor at rest in whole counts repeats its values by right: the check needs the tool to move."""
    from ftgrasp.session import Hold

    frozen: dict[str, Any] = {}

    def freeze(tap: Tap, sample: WrenchSample) -> WrenchSample:
        return replace(sample, wrench=frozen.setdefault("w", sample.wrench.copy()).copy())

    with Session(sim_profile(), "t", out=tmp_path) as s:
        tap = wrapped(s, ft=freeze)
        s.take_bias()
        tap.k = tap.tick + 1
        s.run(Hold(40))  # 40 identical samples, 4 × frozen_samples, with the arm still
        assert s.watchdog.noisy and s.watchdog.frozen_count == 40


def test_a_stamp_from_the_future(tmp_path: Path) -> None:
    # 0.25 s ahead: far beyond watchdog.max_stamp_lead (1 ms), and not older than loop.max_sample_age
    _, tap, fault = run_approach(tmp_path, 30, ft=lambda tap, smp: replace(smp, stamp=smp.stamp + 0.25))
    assert "250 ms in the future (limit watchdog.max_stamp_lead 1 ms)" in str(fault)
    assert tap.tick == tap.k and tap.after() == []


def test_time_going_back(tmp_path: Path) -> None:
    # 0.1 s back: less than loop.max_sample_age (150 ms), so only the stamp's decrease can tell
    _, tap, fault = run_approach(tmp_path, 30, ft=lambda tap, smp: replace(smp, stamp=smp.stamp - 0.1))
    assert "stamp went back 72 ms" in str(fault)  # 100 ms back from one period (28 ms) later
    assert tap.tick == tap.k and tap.after() == []


def test_a_sequence_number_going_back(tmp_path: Path) -> None:
    _, tap, fault = run_approach(tmp_path, 30, ft=lambda tap, smp: replace(smp, seq=smp.seq - 10))
    assert "sequence number went back" in str(fault)
    assert fault.evidence["previous_seq"] - fault.evidence["seq"] == 9  # 10 back from one sample later
    assert tap.tick == tap.k and tap.after() == []


def test_a_saturated_sample_still_stops(tmp_path: Path) -> None:
    _, tap, fault = run_approach(tmp_path, 30, ft=lambda tap, smp: replace(smp, saturated=True, status=4))
    assert "saturated" in str(fault)
    assert tap.tick == tap.k and tap.after() == []


def test_an_old_sample_still_stops(tmp_path: Path) -> None:
    """A stamp that stops advancing while the sequence goes on ages by a period a tick: loop.max_sample_age."""
    held: dict[str, float] = {}
    _, tap, fault = run_approach(tmp_path, 30, ft=lambda tap, smp: replace(
        smp, stamp=held.setdefault("t", smp.stamp)))
    limit = load_profile("sim").loop.max_sample_age  # 150 ms
    ticks = math.floor(limit / PERIOD) + 1  # 6: the first tick whose sample is older than the limit
    assert "limit loop.max_sample_age 150 ms" in str(fault)
    assert tap.tick == tap.k + ticks and tap.after() == list(range(tap.k, tap.k + ticks))


# --- the arm ------------------------------------------------------------------------------------------------
def test_a_jump_in_the_arm_reading(tmp_path: Path) -> None:
    def jump(tap: Tap, state: ArmState) -> ArmState:
        flange = state.flange.copy()
        flange[0, 3] += 0.5  # 0.5 m along base X
        return ArmState(flange, state.joints, state.stamp)

    _, tap, fault = run_approach(tmp_path, 30, arm=jump)
    # 0.05 m/s × 28 ms = 1.4 mm (limits.max_speed) + 2 mm (watchdog.max_pose_jump)
    assert "jumped 500.0 mm in 28 ms (limit 3.4 mm" in str(fault) and "watchdog.max_pose_jump" in str(fault)
    assert tap.tick == tap.k and tap.after() == []


def test_an_arm_that_stops_following(tmp_path: Path) -> None:
    """The reading stops where it is while the setpoints go on: the fault on the first tick beyond the limit."""
    held: dict[str, Any] = {}
    errors: dict[int, float] = {}
    E = None

    def stuck(tap: Tap, state: ArmState) -> ArmState:
        flange = held.setdefault("T", state.flange.copy())
        d = (tap.last_command @ E)[:3, 3] - (flange @ E)[:3, 3]
        errors[tap.tick] = float(np.linalg.norm(d))
        return ArmState(flange.copy(), state.joints, state.stamp)

    profile = sim_profile()
    s = Session(profile, "t", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        E = s.E
        tap = wrapped(s, arm=stuck)
        s.take_bias()
        tap.k = tap.tick + 5
        # 30 mm along the tool's X at motions.move's speed (20 mm/s, MoveSettings.speed: 0.56 mm a tick)
        s.run(PositionMove.from_settings(profile.motions.move, PERIOD, (0.03, 0.0, 0.0)))
    limit = profile.watchdog.max_following_error
    first = min(t for t, e in errors.items() if e > limit)
    assert "from its setpoint (limit watchdog.max_following_error 10 mm): it is not following" in str(info.value)
    assert tap.tick == first and max(tap.writes) == first - 1
    assert info.value.evidence["error_m"] == pytest.approx(errors[first], rel=1e-9)


def test_a_following_error_in_rotation() -> None:
    profile = sim_profile()
    dog = Watchdog(profile, np.eye(4))
    sample = WrenchSample(np.zeros(6), 0.0, 1)
    turned = spatial.transform(spatial.rot_x(math.radians(4.0)), np.zeros(3))
    # 4 deg: beyond the default watchdog.max_following_angle (3 deg); no translation error
    with pytest.raises(SafetyFault, match=r"turned 4\.00 deg from its setpoint \(limit watchdog.max_following_angle"):
        dog.check(sample, 0.0, turned, np.eye(4), 0.0, 0, None)


def test_a_jump_in_the_arm_reading_in_rotation() -> None:
    dog = Watchdog(sim_profile(), np.eye(4))
    sample = WrenchSample(np.zeros(6), 0.0, 1)
    dog.check(sample, 0.0, np.eye(4), np.eye(4), 0.0, 0, None)
    turned = spatial.transform(spatial.rot_z(math.radians(5.0)), np.zeros(3))
    # 0.35 rad/s × 28 ms = 0.56 deg (limits.max_angular_speed) + 1 deg (watchdog.max_turn_jump): 5 deg is a jump
    with pytest.raises(SafetyFault, match=r"turned 5\.00 deg in 28 ms \(limit 1\.56"):
        dog.check(WrenchSample(np.ones(6), PERIOD, 2), PERIOD, turned, turned, PERIOD, 0, None)


# --- the loop -----------------------------------------------------------------------------------------------
class FakeTime:
    """A wall clock's time and sleep, advanced only by sleeping and by a slow read."""

    def __init__(self) -> None:
        self.now = 0.0

    def time(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += max(0.0, dt)


def on_fake_time(s: Session, clock: FakeTime) -> None:
    """An open session of the kinematic cell on the wall clock, put on ``clock``'s time (the cell is advanced by
    each measured period, as a simulated cell on the wall clock is)."""
    s.clock = WallClock(PERIOD, spin=0.0, freeze_gc=False, time_fn=clock.time, sleep_fn=clock.sleep)
    s.loop = ControlLoop(s.clock)


def test_a_slow_read_stops_on_its_own_tick(tmp_path: Path) -> None:
    """Every read from tick k takes 0.5 s (a sensor that answers late): the tick that waited for it writes nothing."""
    clock = FakeTime()

    def slow(tap: Tap, sample: WrenchSample) -> WrenchSample:
        clock.now += 0.5
        return sample

    profile = sim_profile("loop.clock=wall")
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        on_fake_time(s, clock)
        tap = wrapped(s, ft=slow)
        forward, _ = approach_motions(profile)
        s.take_bias()
        tap.k = tap.tick + 1 + 20
        s.run(forward)
    assert "this tick's reads took 500 ms (limit watchdog.max_read_time 250 ms)" in str(info.value)
    assert tap.tick == tap.k and tap.after() == []


def test_a_stall_is_a_run_of_overruns(tmp_path: Path) -> None:
    """The process stalls for 1 s after tick k's write (swap, a stopped VM): tick k + 1 sees 35 deadlines skipped."""
    clock = FakeTime()
    profile = sim_profile("loop.clock=wall")
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        on_fake_time(s, clock)
        tap = wrapped(s)
        write = s.arm.write

        def stalling(flange: Any) -> None:
            write(flange)
            if tap.tick == tap.k:
                clock.now += 1.0

        s.arm.write = stalling  # type: ignore[method-assign]
        forward, _ = approach_motions(profile)
        s.take_bias()
        tap.k = tap.tick + 1 + 20
        s.run(forward)
    # tick k + 1 wakes 1 s after tick k's deadline, 0.972 s after its own; beyond WallClock's 2 ms tolerance that
    # is ceil((0.972 − 0.002) / 0.028) = 35 deadlines skipped (ftgrasp/loop.py's overrun rule), 980 ms
    skipped = math.ceil((1.0 - PERIOD - 0.002) / PERIOD)
    assert f"the loop missed {skipped} deadlines in a row (980 ms" in str(info.value)
    assert "limit watchdog.max_overrun_time 500 ms" in str(info.value)
    # tick k wrote before the stall; tick k + 1 saw the run and wrote nothing
    assert tap.tick == tap.k + 1 and tap.after() == [tap.k]


def test_runs_of_overruns_shorter_than_the_bound_are_no_fault() -> None:
    """A run is the deadlines skipped in a row with no tick run between them: a tick that runs ends it."""
    dog = Watchdog(sim_profile(), np.eye(4))
    # 17 × 28 ms = 476 ms, inside watchdog.max_overrun_time (500 ms); a loop late on every tick still runs
    for skipped in (1, 0, 10, 17, 0, *[1] * 30):
        dog.check_overruns(skipped)
    with pytest.raises(SafetyFault, match="missed 18 deadlines in a row"):
        dog.check_overruns(18)  # 18 × 28 ms = 504 ms without a tick


# --- the gripper --------------------------------------------------------------------------------------------
def test_a_pressure_loss_on_any_tick(tmp_path: Path) -> None:
    _, tap, fault = run_approach(tmp_path, 30, gripper=lambda tap, g: dataclasses.replace(g, pressure_ok=False))
    assert "lost its supply pressure" in str(fault) and "watchdog.gripper_pressure" in str(fault)
    assert tap.tick == tap.k and tap.after() == []


def test_a_pressure_loss_on_the_twin_stops_the_motion_on_that_tick(tmp_path: Path) -> None:
    """The twin's supply goes as the grasp's relieve step ends, before it levels the fingers on the lug: the next
    motion stops on its first tick, not steps later; the steps before it are kept."""
    from ftgrasp.strategy.grasp import grasp

    s = Session(load_profile("twin"), "grasp", out=tmp_path)
    lost: list[float] = []

    def cut_the_air(kind: str, data: dict[str, Any]) -> None:
        if kind == "step" and data.get("step") == "relieve" and not lost:
            assert s.gripper is not None
            s.gripper.lose_pressure()  # type: ignore[attr-defined]
            lost.append(world_of(s).time)

    with pytest.raises(SafetyFault) as info, s:
        tap = wrapped(s)
        s.listeners.append(cut_the_air)
        grasp(s)
    assert "lost its supply pressure" in str(info.value) and "watchdog.gripper_pressure" in str(info.value)
    assert lost and [step.step for step in s.steps][-1] == "relieve" and all(step.ok for step in s.steps)
    log = read_session(s.folder)
    fault_t = next(e["t"] for e in log.events if e["kind"] == "fault")
    assert lost[0] - 1e-9 <= fault_t < lost[0] + PERIOD + 1e-9  # the first tick after the loss
    # the tick that saw it is not recorded and wrote nothing: the last row is the tick before
    assert log.columns["t"][-1] == pytest.approx(fault_t - PERIOD, abs=1e-9)
    assert tap.tick not in tap.writes and max(tap.writes) < tap.tick


# --- no false alarms ----------------------------------------------------------------------------------------
def test_a_normal_approach_and_level_on_the_kinematic_cell(tmp_path: Path) -> None:
    with Session(sim_profile("motions.approach.speed=20 mm/s"), "level", out=tmp_path) as s:
        steps = level(s)
        assert s.watchdog.noisy  # the check was armed: the sensor's 0.3 N showed at rest
    assert all(step.ok for step in steps), [(x.step, x.reason) for x in steps]


def test_the_twin_testbed_sensor_approach_does_not_trip_the_frozen_check(tmp_path: Path) -> None:
    """The testbed LORD model hands over whole FTU counts: at rest they repeat, moving (3.6 mm/s) they do not
    repeat in all six axes ten times running. One approach to the lug, about 500 ticks (50 mm at 0.1 mm a tick)."""
    with Session(load_profile("twin"), "approach", out=tmp_path) as s:
        seen: list[int] = []
        check = s.watchdog.check_frozen

        def spy(*args: Any) -> None:
            check(*args)
            seen.append(s.watchdog.frozen_count)

        s.watchdog.check_frozen = spy  # type: ignore[method-assign]
        steps = approach(s)
        assert s.watchdog.noisy
    assert all(step.ok for step in steps), [(x.step, x.reason) for x in steps]
    # armed, and the longest run of six identical axes (at rest in the opening and the bias, moving slowly in the
    # approach's band at under 1 mm/s) stays below the ten that would fault; and ten ticks at that speed travel
    # 0.28 mm, under watchdog.frozen_travel's 0.5 mm, so a run of whole counts there could not fault either
    assert len(seen) > 300 and max(seen) < s.profile.watchdog.frozen_samples
