"""A session: profile → registry → drivers → loop → motions → recorder, with a safe stop on any fault.

`Session` opens the cell's drivers through the registry, picks the clock (the sim clock when a driver simulates
its device, the wall clock otherwise), takes the sensor bias at rest, and runs motions one after another through
the same tick: **sense** (read F/T, arm, gripper; watchdog) → **compute** (bias → filter → gravity → frame
change → the motion's law → safety limits) → **act** (write the setpoint) → **record** (one log row).

Any fault — a safety limit, a driver exception, a stale or NaN sample, Ctrl-C or SIGTERM — stops the motion at
once: the setpoint stays where it is (nothing more is written), the gripper keeps its state (never drop what is
held), the fault and its evidence are recorded, the drivers are closed and `SafetyFault` is raised.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ftgrasp import registry, spatial
from ftgrasp.control.base import Finished, Motion, Step, Tick
from ftgrasp.control.limits import SafetyLimits
from ftgrasp.errors import ConfigError, DriverError, FtgraspError, Interrupted, SafetyFault
from ftgrasp.hal import Arm, Driver, ForceTorqueSensor, Gripper, GripperCommand, GripperState
from ftgrasp.loop import Clock, ControlLoop, LoopStats, SimClock, TickTiming, WallClock
from ftgrasp.profile import FrameSettings, Profile
from ftgrasp.record import Recorder, new_session_dir
from ftgrasp.sensing.bias import compute_bias
from ftgrasp.sensing.filters import make_filter
from ftgrasp.sensing.gravity import GravityCompensator
from ftgrasp.sensing.pipeline import WrenchPipeline

Array = NDArray[np.float64]


def frame_matrix(f: FrameSettings) -> Array:
    return spatial.transform(spatial.rpy(*f.rpy), np.asarray(f.xyz, dtype=float))


def pose6(T_rel: Array) -> Array:
    """A relative pose as (x, y, z, rx, ry, rz): translation (m) and rotation vector (rad)."""
    return np.concatenate([T_rel[:3, 3], spatial.log_so3(T_rel[:3, :3])])


@dataclass(frozen=True)
class TickInfo:
    """What `Session.observers` are given after every recorded tick (the same values as the ticks.csv row).

    ``motion``: the running motion's name; ``t``: s since the session opened, as recorded; ``tick``: index within
    the motion; ``wrench``: the processed wrench in the motion frame (a copy; N, N·m); ``lateness_ms``: the
    tick's lateness, ms; ``opening``: the gripper's finger opening, m (None without a gripper)."""

    motion: str
    t: float
    tick: int
    wrench: Array
    lateness_ms: float
    opening: float | None


class Session:
    """One run of the controller on one cell. Use as a context manager (``with Session(...) as s:``)."""

    def __init__(self, profile: Profile, command: str, out: str | Path | None = None, gui: bool = False) -> None:
        self.profile = profile
        self.command = command
        self.out = Path(out) if out is not None else Path(profile.record.out)
        self.gui = gui
        self.context = registry.driver_context(profile, gui)
        self.E = frame_matrix(profile.tool.flange_to_tool)
        self.E_inv = spatial.inverse(self.E)
        self.flange_to_sensor = frame_matrix(profile.tool.flange_to_sensor)
        self.gravity = GravityCompensator.from_settings(profile.payload, profile.gravity)
        self.pipeline = WrenchPipeline(self.E_inv @ self.flange_to_sensor,
                                       make_filter(profile.filter, profile.loop.period), self.gravity)
        self.drivers: list[Driver] = []
        self.ft: ForceTorqueSensor
        self.arm: Arm
        self.gripper: Gripper | None = None
        self.recorder: Recorder | None = None
        self.folder: Path | None = None
        self.results: list[dict[str, Any]] = []
        #: The strategy's step results so far, in order (`ftgrasp.strategy.approach.finished` records them).
        self.steps: list[Any] = []
        self.stats: list[LoopStats] = []
        self.fault: dict[str, Any] | None = None
        self.sim_time0 = 0.0
        self._last_seq = -1
        self._stale = 0
        self._t = 0.0
        self._sim_in_real_time: Any = None
        self._stale_limit = profile.loop.stale_ticks
        #: Called with a `TickInfo` after every recorded tick (e.g. a live view); one that raises is removed.
        self.observers: list[Callable[[TickInfo], None]] = []
        #: Called with (kind, data) for every event recorded (motion start/end, gripper, notes, the fault), e.g. by
        #: a report that notes what happened at a moment; one that raises is removed.
        self.listeners: list[Callable[[str, dict[str, Any]], None]] = []

    # --- opening and closing ------------------------------------------------------------------------------
    def open(self) -> Session:
        p = self.profile
        built: dict[str, Driver] = {}
        try:
            cell = registry.build_cell(p, self.gui)
            self.context = cell.context
            built = cell.drivers
            self.drivers = list(built.values())
            for d in self.drivers:
                d.configure()
            self.ft = built["ft"]  # type: ignore[assignment]
            self.arm = built["arm"]  # type: ignore[assignment]
            self.gripper = built.get("gripper")  # type: ignore[assignment]
            self.clock = self._make_clock()
            # A simulated cell on the wall clock runs in real time: it is advanced by each measured period.
            self._sim_in_real_time = self.context.simulation if isinstance(self.clock, WallClock) else None
            self.loop = ControlLoop(self.clock)
            for d in self.drivers:
                d.activate()
            self.folder = new_session_dir(self.out, self.command)
            self.recorder = Recorder(self.folder, p.dump(units=True))
            state = self.arm.read()
            self.T6_start = state.flange.copy()
            self.tool_start = self.T6_start @ self.E
            self._tool_start_inv = spatial.inverse(self.tool_start)
            self.tool_cmd = self.tool_start.copy()  # the commanded tool pose, updated every tick
            self.limits = SafetyLimits(p.limits, p.loop.period, self.tool_start)
            self.sim_time0 = self._stamp_now()
            self.recorder.event("open", 0.0, drivers={r: d.name for r, d in built.items()},
                                clock=type(self.clock).__name__, period=p.loop.period)
            # period ticks of the sensor's own stand-still allowed: stale_ticks, and at least stale_time
            self._stale_limit = max(p.loop.stale_ticks, math.ceil(p.loop.stale_time / p.loop.period - 1e-9))
        except BaseException as exc:
            self._close_drivers()
            if self.recorder is not None:
                self._record_fault(exc)
                self.recorder.close(self.summary())
            raise
        return self

    def _make_clock(self) -> Clock:
        lp = self.profile.loop
        sim = self.context.simulation
        if lp.clock == "sim" and sim is None:
            raise ConfigError("loop.clock is 'sim' but no driver simulates its device; use loop.clock: wall")
        if lp.clock == "sim" or (lp.clock == "auto" and sim is not None):
            return SimClock(lp.period, sim)
        return WallClock(lp.period, spin=lp.spin, realtime=lp.realtime, freeze_gc=lp.realtime)

    def _ft_now(self) -> float:
        """Now, on the F/T driver's time base (simulated time for a simulated sensor)."""
        sim = self.context.simulation
        return sim.time if sim is not None and self.ft.simulated else time.monotonic()

    def _stamp_now(self) -> float:
        sim = self.context.simulation
        return sim.time if sim is not None else time.monotonic()

    def _close_drivers(self) -> None:
        for d in reversed(self.drivers):
            with contextlib.suppress(Exception):  # closing must reach every driver, whatever one raises
                d.close()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Close the drivers (the gripper keeps its state) and write the summary; safe to call twice."""
        self._close_drivers()
        if self.recorder is not None and not self.recorder.closed:
            self.recorder.close(self.summary() if summary is None else summary)

    def __enter__(self) -> Session:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if exc is not None and self.fault is None:
            if isinstance(exc, FtgraspError):  # our own error (a refused setting, a failed fit): as it is
                self._record_fault(exc)
            else:
                # Ctrl-C or an internal error between motions (the bias mean, a strategy's own code) is a
                # fault like one inside a motion: recorded, drivers closed, reported in one line.
                fault = self._fault(exc)
                self.close()
                raise fault from exc
        self.close()

    # --- running ------------------------------------------------------------------------------------------
    def take_bias(self) -> Array:
        """Hold still for ``bias.samples`` ticks and bias the sensor with their mean (refused if not at rest)."""
        n = self.profile.bias.samples
        samples = np.zeros((n, 6))
        count = 0

        R_sensor = np.eye(3)

        def collect(w_raw: Array, flange: Array) -> None:
            nonlocal count, R_sensor
            if count < n:
                samples[count] = w_raw
                count += 1
            R_sensor = (flange @ self.flange_to_sensor)[:3, :3]

        self.run(Hold(n), on_sample=collect)
        bias = compute_bias(samples[:count], self.profile.bias.max_force_spread, self.profile.bias.max_torque_spread)
        self.pipeline.set_bias(bias)
        if self.gravity is not None:
            self.gravity.rebias(R_sensor)
        self._event("bias", bias=bias.tolist(), samples=count)
        return bias

    def gripper_command(self, command: GripperCommand) -> None:
        if self.gripper is None:
            raise ConfigError("this profile has no gripper (drivers.gripper)")
        self.gripper.write(command)
        self._event("gripper", command=command.value)

    def run(self, motion: Motion, on_sample: Callable[[Array, Array], None] | None = None) -> Finished:
        """Run ``motion`` to its end through the loop; returns its `Finished`. Faults raise `SafetyFault`.

        ``on_sample(raw_wrench, flange_pose)`` is called with every good sample (e.g. to average readings).
        """
        tool_at_start = self.tool_cmd.copy()
        M = motion.frame
        M_inv = spatial.inverse(M)
        self.pipeline.set_motion_frame(M)
        p = np.zeros(3)
        r = np.zeros(3)
        result: list[Finished] = []
        tick = Tick(0, self.profile.loop.period, self.pipeline.motion, p, r)
        self._event("motion start", motion=motion.name)

        def step(timing: TickTiming) -> bool:
            if self._sim_in_real_time is not None:
                self._sim_in_real_time.advance(timing.dt)
            sample = self.ft.read()
            arm = self.arm.read()
            grip: GripperState | None = self.gripper.read() if self.gripper is not None else None
            self._watchdog(sample.wrench, sample.seq, sample.stamp, sample.saturated, sample.status)
            if on_sample is not None:
                on_sample(sample.wrench, arm.flange)
            R_sensor = (arm.flange @ self.flange_to_sensor)[:3, :3]
            w = self.pipeline.process(sample.wrench, R_sensor)
            self.limits.check_wrench(self.pipeline.tool)
            tick.index = timing.index
            tick.dt = timing.dt
            tick.gripper_opening = grip.opening if grip is not None else None
            out = motion.step(tick)
            if isinstance(out, Step):
                p_new = p + out.dp
                r_new = r + out.dr
                candidate = tool_at_start @ M @ spatial.delta_exact(p_new, r_new) @ M_inv
                self.limits.check_setpoint(candidate, self.tool_cmd)
                self.arm.write(candidate @ self.E_inv)
                p[:] = p_new
                r[:] = r_new
                self.tool_cmd = candidate
            else:
                result.append(out)
            self._record(timing, motion.name, sample.seq, arm.flange, sample.wrench, w, grip)
            return not result

        with self._signals():
            try:
                stats = self.loop.run(step)
            except BaseException as exc:
                stats_seen = getattr(exc, "loop_stats", None)
                if stats_seen is not None:
                    self.stats.append(stats_seen)
                raise self._fault(exc) from exc
        self.stats.append(stats)
        end = result[0]
        self.results.append({"motion": motion.name, "reason": end.reason, "ok": end.ok, "data": end.data,
                             "ticks": stats.ticks})
        self._event("motion end", motion=motion.name, reason=end.reason, ok=end.ok, data=end.data)
        return end

    # --- per tick helpers ---------------------------------------------------------------------------------
    def _watchdog(self, w: Array, seq: int, stamp: float, saturated: bool, status: int) -> None:
        lp = self.profile.loop
        if not (math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2]) and math.isfinite(w[3])
                and math.isfinite(w[4]) and math.isfinite(w[5])):
            raise SafetyFault("the F/T sensor sent a sample with NaN or inf; check the sensor and its cable",
                              {"wrench": w.tolist(), "seq": seq})
        lim = self.profile.limits
        if (max(abs(w[0]), abs(w[1]), abs(w[2])) > lim.sensor_force_range
                or max(abs(w[3]), abs(w[4]), abs(w[5])) > lim.sensor_torque_range):
            raise SafetyFault("the F/T sample is out of the sensor's range (limits.sensor_force_range "
                              f"{lim.sensor_force_range:g} N, sensor_torque_range {lim.sensor_torque_range:g} N*m)",
                              {"wrench": w.tolist(), "seq": seq})
        if saturated:
            raise SafetyFault("the F/T sensor is saturated (a gauge at its limit); the wrench is unusable",
                              {"wrench": w.tolist(), "seq": seq, "status": status})
        if seq == self._last_seq:
            self._stale += 1
            if self._stale >= self._stale_limit:
                raise SafetyFault(f"the F/T sensor stopped: sequence number {seq} has not advanced for "
                                  f"{self._stale} ticks; check its link", {"seq": seq, "ticks": self._stale})
        else:
            self._stale = 0
            self._last_seq = seq
        age = self._ft_now() - stamp
        if age > lp.max_sample_age:
            raise SafetyFault(f"the F/T sample is {age * 1e3:.0f} ms old (limit loop.max_sample_age "
                              f"{lp.max_sample_age * 1e3:.0f} ms); the sensor's stream stalled",
                              {"age_s": age, "seq": seq})

    def _record(self, timing: TickTiming, motion: str, seq: int, flange: Array, raw: Array, w: Array,
                grip: GripperState | None) -> None:
        assert self.recorder is not None
        self._t = self._stamp_now() - self.sim_time0
        inv0 = self._tool_start_inv
        self.recorder.tick(self._t, timing.index, timing.lateness, motion, seq, pose6(inv0 @ self.tool_cmd),
                           pose6(inv0 @ flange @ self.E), raw, w, grip.opening if grip is not None else None)
        if self.observers:
            self._notify(TickInfo(motion, self._t, timing.index, w.copy(), timing.lateness * 1e3,
                                  grip.opening if grip is not None else None))

    def _notify(self, info: TickInfo) -> None:
        """Give ``info`` to every observer; one that raises is removed and the error recorded as an event."""
        for observer in tuple(self.observers):
            try:
                observer(info)
            except Exception as exc:
                with contextlib.suppress(ValueError):
                    self.observers.remove(observer)
                self._event("observer error", error=str(exc))

    def record_step(self, result: Any) -> None:
        """Keep a strategy step's result (a `StepResult`) as it ends, and log it as a ``step`` event."""
        self.steps.append(result)
        self._event("step", step=result.step, ok=result.ok, reason=result.reason)

    def note(self, event: str, **data: Any) -> None:
        """Record an event of the strategy's (e.g. the contact identified) in the session log."""
        self._event(event, **data)

    def _event(self, kind: str, **data: Any) -> None:
        if self.recorder is not None:
            self.recorder.event(kind, self._stamp_now() - self.sim_time0, **data)
        for listener in tuple(self.listeners):
            try:
                listener(kind, data)
            except Exception as exc:
                with contextlib.suppress(ValueError):
                    self.listeners.remove(listener)
                if self.recorder is not None:
                    self.recorder.event("listener error", self._stamp_now() - self.sim_time0, error=str(exc))

    def _fault(self, exc: BaseException) -> SafetyFault:
        """Turn any exception in the loop into a `SafetyFault`: nothing more is written, drivers get closed."""
        if isinstance(exc, KeyboardInterrupt):
            fault: SafetyFault = Interrupted("interrupted (Ctrl-C): motion stopped where it was")
        elif isinstance(exc, SafetyFault):
            fault = exc
        elif isinstance(exc, DriverError):
            fault = SafetyFault(f"driver fault: {exc}", {"driver_error": str(exc)})
        elif isinstance(exc, FtgraspError):
            fault = SafetyFault(str(exc))
        else:
            fault = SafetyFault(f"internal error in the control tick: {type(exc).__name__}: {exc}",
                                {"exception": repr(exc)})
        self._record_fault(fault)
        self._close_drivers()
        return fault

    def _record_fault(self, exc: BaseException) -> None:
        evidence = getattr(exc, "evidence", {})
        self.fault = {"message": str(exc), "type": type(exc).__name__, "evidence": evidence}
        self._event("fault", **self.fault)

    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        """SIGTERM is handled like Ctrl-C while motions run (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def on_term(signum: int, frame: FrameType | None) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, on_term)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)

    # --- results ------------------------------------------------------------------------------------------
    def loop_summary(self) -> dict[str, Any]:
        if not self.stats:
            return {}
        total = LoopStats.merged(self.stats)
        return total.as_dict()

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "command": self.command, "profile": self.profile.name, "ok": self.fault is None and all(
                r["ok"] for r in self.results if r["motion"] != "hold"),
            "motions": self.results, "steps": [step.as_dict() for step in self.steps], "fault": self.fault,
            "loop": self.loop_summary(),
            "folder": str(self.folder) if self.folder else None,
        }
        return out


class Hold(Motion):
    """Hold the setpoint for ``n`` ticks (used to take the bias at rest)."""

    name = "hold"

    def __init__(self, n: int) -> None:
        super().__init__(max_ticks=n + 1)
        self.n = n
        self._zero = Step(np.zeros(3), np.zeros(3))

    def _step(self, tick: Tick) -> Step | Finished:
        if tick.index + 1 >= self.n:
            return Finished("held", True, {"ticks": self.n})
        return self._zero
