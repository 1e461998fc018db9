"""A session: profile → registry → drivers → loop → motions → recorder, with a safe stop on any fault.

`Session` opens the cell's drivers through the registry, picks the clock (the sim clock when a driver simulates
its device, the wall clock otherwise), takes the sensor bias at rest, and runs motions one after another through
the same tick: **sense** (read F/T, arm, gripper; watchdog) → **compute** (bias → filter → gravity → frame
change → the motion's law → safety limits) → **act** (write the setpoint) → **record** (one log row).

Any fault — a safety limit, a driver exception, a stale or NaN sample, a record that cannot be written, SIGINT
or SIGTERM — stops the motion at once: the setpoint stays where it is (nothing more is written), the gripper
keeps its state (never drop what is held), the fault and its evidence are recorded, the drivers are closed and
`SafetyFault` is raised.

From `open` to the end of `close` the session is a `stopping.deferred` region: a signal only sets a flag, looked
at every tick before the setpoint is written, before every gripper command and at the start of every motion
(`ftgrasp.stopping`), so that the stop never lands inside a driver's write or a record's line, and a second
signal cannot cut the closing of the drivers short.

A session may run any number of motions: what it keeps per motion is bounded. The loop statistics of each run
are folded into one running total of fixed size, and identical consecutive motion results (a gripper waiting on
its switch holds for thousands of short motions) are kept once with a count.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ftgrasp import registry, spatial, stopping
from ftgrasp.control.base import Finished, Motion, Step, Tick
from ftgrasp.control.limits import SafetyLimits
from ftgrasp.errors import ConfigError, DriverError, FtgraspError, Interrupted, SafetyFault
from ftgrasp.hal import Arm, Driver, ForceTorqueSensor, Gripper, GripperCommand, GripperState, WrenchSample
from ftgrasp.loop import Clock, ControlLoop, LoopStats, SimClock, TickTiming, WallClock
from ftgrasp.mcaplog import write_mcap
from ftgrasp.profile import FrameSettings, Profile
from ftgrasp.record import Recorder, RecordError, check_out, new_session_dir
from ftgrasp.sensing.bias import compute_bias
from ftgrasp.sensing.filters import make_filter
from ftgrasp.sensing.gravity import GravityCompensator
from ftgrasp.sensing.pipeline import WrenchPipeline
from ftgrasp.tare import Tare
from ftgrasp.watchdog import Watchdog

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


#: Motion results a session keeps for its summary (the first half and the newest half beyond this many): the
#: strategies run tens of motions; a loop of thousands (a gripper waiting on a switch) must not grow memory.
MAX_RESULTS = 1000


class Session:
    """One run of the controller on one cell. Use as a context manager (``with Session(...) as s:``)."""

    def __init__(self, profile: Profile, command: str, out: str | Path | None = None, gui: bool = False) -> None:
        self.profile = profile
        self.command = command
        if out is not None and not str(out).strip():
            raise ConfigError("--out '' names no folder; give a folder for the session records (default sessions/)")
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
        #: Each motion's result (`_keep_result`): at most `MAX_RESULTS`, the first half and the newest half.
        self.results: list[dict[str, Any]] = []
        self.results_dropped = 0  # results left out of the middle of `results` to keep it bounded
        self._results_ok = True  # every non-hold motion so far ended ok, the dropped ones included
        #: The strategy's step results so far, in order (`ftgrasp.strategy.approach.finished` records them).
        self.steps: list[Any] = []
        #: Every motion's loop statistics folded into one, of a fixed size (`_fold_stats`); None before a run.
        self._loop_total: LoopStats | None = None
        self.fault: dict[str, Any] | None = None
        #: The contact stiffness (N/m) a contact hold measured, for the session's later approaches (None: none yet).
        self.contact_stiffness: float | None = None
        #: The tare kept for this sensor when the session opened (`ftgrasp.tare`), or None.
        self.tare: Tare | None = None
        #: Things the session noticed that are not faults (one line each), for the command to show.
        self.warnings: list[str] = []
        self._guard = contextlib.ExitStack()  # the deferred-signal region from open to the end of close
        self._owns_signals = False
        self.sim_time0 = 0.0
        self._t = 0.0
        self._sim_in_real_time: Any = None
        #: The per-tick checks of the evidence and what they remember between ticks (`ftgrasp.watchdog`).
        self.watchdog = Watchdog(profile, self.E)
        #: Called with a `TickInfo` after every recorded tick (e.g. a live view); one that raises is removed.
        self.observers: list[Callable[[TickInfo], None]] = []
        #: Called with (kind, data) for every event recorded (motion start/end, gripper, notes, the fault), e.g. by
        #: a report that notes what happened at a moment; one that raises is removed.
        self.listeners: list[Callable[[str, dict[str, Any]], None]] = []

    # --- opening and closing ------------------------------------------------------------------------------
    def open(self) -> Session:
        p = self.profile
        built: dict[str, Driver] = {}
        stopping.hold()  # a library user's session: handled until the last open session closes
        self._owns_signals = True
        self._guard.enter_context(stopping.deferred())
        try:
            stopping.check()
            check_out(self.out)  # an unusable output is refused before any device opens
            cell = registry.build_cell(p, self.gui)
            self.context = cell.context
            built = cell.drivers
            self.drivers = list(built.values())
            for d in self.drivers:
                d.configure()
                stopping.check()
            self.ft = built["ft"]  # type: ignore[assignment]
            self.arm = built["arm"]  # type: ignore[assignment]
            self.gripper = built.get("gripper")  # type: ignore[assignment]
            self.clock = self._make_clock()
            # A simulated cell on the wall clock runs in real time: it is advanced by each measured period.
            self._sim_in_real_time = self.context.simulation if isinstance(self.clock, WallClock) else None
            self.loop = ControlLoop(self.clock)
            for d in self.drivers:
                stopping.check()
                d.activate()
            stopping.check()
            self.folder = new_session_dir(self.out, self.command)
            self.recorder = Recorder(self.folder, p.dump(units=True), after_close=write_mcap)
            state = self.arm.read()
            self.T6_start = state.flange.copy()
            self.tool_start = self.T6_start @ self.E
            self._tool_start_inv = spatial.inverse(self.tool_start)
            self.tool_cmd = self.tool_start.copy()  # the commanded tool pose, updated every tick
            self.limits = SafetyLimits(p.limits, p.loop.period, self.tool_start)
            self.sim_time0 = self._stamp_now()
            self.tare = self._kept_tare()
            self.recorder.event("open", 0.0, drivers={r: d.name for r, d in built.items()},
                                clock=type(self.clock).__name__, period=p.loop.period, wall_time=time.time(),
                                tare=None if self.tare is None else self.tare.as_dict())
        except BaseException as exc:
            # A signal while the cell opens is a fault like one in a motion (a `SafetyFault`, recorded); any
            # other error keeps its kind (a refused profile exits 2) and is recorded once a record exists.
            raised = self._stop_fault(exc) if isinstance(exc, stopping.Stopped) else exc
            self._close_drivers()
            if self.fault is None and (self.recorder is not None or isinstance(raised, SafetyFault)):
                self._record_fault(raised)
            try:
                if self.recorder is not None:
                    self._event("close", drivers=self._driver_states())
                    with contextlib.suppress(RecordError):  # the error on its way out is the one to report
                        self.recorder.close(self.summary())
            finally:
                self._release_signals()
            if raised is exc:
                raise
            raise raised from exc
        return self

    def _kept_tare(self) -> Tare | None:
        """The tare kept for this sensor (shown by the session, used by ``ftgrasp move``); an unreadable tare file
        is a warning here, not a fault: the approach biases again anyway."""
        from ftgrasp.tare import load_tare

        try:
            return load_tare(self.profile)
        except ConfigError as exc:
            self.warnings.append(str(exc))
            return None

    def _release_signals(self) -> None:
        """Leave the deferred-signal region; uninstall the handlers if this session installed them."""
        self._guard.close()
        if self._owns_signals:
            self._owns_signals = False
            stopping.release()

    def _driver_states(self) -> dict[str, str]:
        """Each driver's lifecycle state by role, for the ``close`` event: the record shows that the stop reached
        every driver."""
        return {d.role or type(d).__name__: d.state.value for d in self.drivers}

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
        """Close the drivers (the gripper keeps its state) and write the summary; safe to call twice.

        A signal that arrived after the last safe point is recorded as the fault here. A summary that cannot be
        written raises `RecordError` when there is no other fault (it is the fault then); after another fault,
        the one already on its way out is what the caller reports, and ``self.fault`` keeps it."""
        try:
            self._close_drivers()
            signum = stopping.requested()
            if self.fault is None and signum is not None:
                self._record_fault(self._stop_fault(stopping.Stopped(signum)))
            if self.recorder is not None and not self.recorder.closed:
                with contextlib.suppress(RecordError):
                    self._event("close", drivers=self._driver_states())
                try:
                    self.recorder.close(self.summary() if summary is None else summary)
                except RecordError as exc:
                    if self.fault is None:
                        self._record_fault(exc)
                        raise
        finally:
            self._release_signals()

    def __enter__(self) -> Session:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        signum = stopping.requested()
        if exc is None and self.fault is None and signum is not None:
            exc = stopping.Stopped(signum)  # it came after the last safe point: the same fault, raised here
        if exc is not None and self.fault is None:
            if isinstance(exc, FtgraspError):  # our own error (a refused setting, a failed fit): as it is
                self._record_fault(exc)
            else:
                # Ctrl-C or an internal error between motions (the bias mean, a strategy's own code) is a
                # fault like one inside a motion: recorded, drivers closed, reported in one line.
                fault = self._fault(exc)
                self.close()
                raise fault from exc
        fault_before = self.fault
        self.close()
        if exc is None and fault_before is None and self.fault is not None:  # a signal during the close
            raise Interrupted(self.fault["message"], self.fault["evidence"])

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

    def apply_tare(self, tare: Tare) -> None:
        """Bias the sensor with a kept tare (`ftgrasp.tare`): its bias, and with a payload model the orientation
        it was taken in, so the model moves the weight in the bias to wherever the tool is."""
        self.pipeline.set_bias(np.asarray(tare.bias, dtype=float))
        if self.gravity is not None:
            self.gravity.rebias(tare.orientation)
        self._event("bias", bias=[float(v) for v in tare.bias], samples=0, tare_age_s=round(tare.age(), 3))

    def gripper_command(self, command: GripperCommand) -> None:
        """Command the gripper, unless a stop has been asked for (then `Stopped`: nothing more is commanded)."""
        if self.gripper is None:
            raise ConfigError("this profile has no gripper (drivers.gripper)")
        stopping.check()
        self.gripper.write(command)
        self._event("gripper", command=command.value)

    def run(self, motion: Motion, on_sample: Callable[[Array, Array], None] | None = None) -> Finished:
        """Run ``motion`` to its end through the loop; returns its `Finished`. Faults raise `SafetyFault`.

        ``on_sample(raw_wrench, flange_pose)`` is called with every good sample (e.g. to average readings).
        A signal stops it before the next setpoint is written (`stopping.check` at the start of every tick and
        just before the write) and is raised as an `Interrupted` fault.
        """
        try:
            stopping.check()  # a stop asked for between motions: this one does not start
        except stopping.Stopped as exc:
            raise self._fault(exc) from exc
        tool_at_start = self.tool_cmd.copy()
        M = motion.frame
        M_inv = spatial.inverse(M)
        self.pipeline.set_motion_frame(M)
        p = np.zeros(3)
        r = np.zeros(3)
        result: list[Finished] = []
        tick = Tick(0, self.profile.loop.period, self.pipeline.motion, p, r)
        measured = np.zeros(3)
        if motion.wants_measured:  # tool pose in M from the motion's start: M⁻¹ · T_S0⁻¹ · T_S · M
            tick.p_measured = measured
            to_motion = M_inv @ spatial.inverse(tool_at_start)
        last_seq: list[int | None] = [None]
        self._event("motion start", motion=motion.name)

        def step(timing: TickTiming) -> bool:
            stopping.check()
            if self._sim_in_real_time is not None:
                self._sim_in_real_time.advance(timing.dt)
            sensing = self.clock.now()
            sample = self.ft.read()
            arm = self.arm.read()
            grip: GripperState | None = self.gripper.read() if self.gripper is not None else None
            tool = arm.flange @ self.E  # the measured tool frame S, for the watchdog and the record
            ft_now = self._ft_now()  # the sensor's time base, for the watchdog's stamp checks and the sample's age
            self._watchdog(sample, ft_now, tool, grip, timing, self.clock.now() - sensing)
            if on_sample is not None:
                on_sample(sample.wrench, arm.flange)
            R_sensor = (arm.flange @ self.flange_to_sensor)[:3, :3]
            w = self.pipeline.process(sample.wrench, R_sensor)
            self.limits.check_wrench(self.pipeline.tool)
            tick.index = timing.index
            tick.dt = timing.dt
            tick.gripper_opening = grip.opening if grip is not None else None
            tick.sample_age = ft_now - sample.stamp
            tick.new_sample = sample.seq != last_seq[0]
            last_seq[0] = sample.seq
            if motion.wants_measured:
                measured[:] = (to_motion @ tool @ M)[:3, 3]
            out = motion.step(tick)
            if isinstance(out, Step):
                p_new = p + out.dp
                r_new = r + out.dr
                candidate = tool_at_start @ M @ spatial.delta_exact(p_new, r_new) @ M_inv
                self.limits.check_setpoint(candidate, self.tool_cmd)
                stopping.check()
                self.arm.write(candidate @ self.E_inv)
                p[:] = p_new
                r[:] = r_new
                self.tool_cmd = candidate
            else:
                result.append(out)
            self._record(timing, motion.name, sample.seq, tool, sample.wrench, w, grip)
            return not result

        try:
            stats = self.loop.run(step)
        except BaseException as exc:
            stats_seen = getattr(exc, "loop_stats", None)
            if isinstance(stats_seen, LoopStats):
                self._fold_stats(stats_seen)
            raise self._fault(exc) from exc
        self._fold_stats(stats)
        end = result[0]
        self._keep_result({"motion": motion.name, "reason": end.reason, "ok": end.ok, "data": end.data,
                           "ticks": stats.ticks})
        self._event("motion end", motion=motion.name, reason=end.reason, ok=end.ok, data=end.data)
        return end

    def _keep_result(self, result: dict[str, Any]) -> None:
        """Append a motion's result, or count it on the last one when it is the same motion ending the same way
        (``repeats``, with the ticks summed): a wait of many short holds keeps one entry, not one per hold."""
        if self.results:
            last = self.results[-1]
            if all(_same(last[k], result[k]) for k in ("motion", "reason", "ok", "data")):
                last["ticks"] += result["ticks"]
                last["repeats"] = last.get("repeats", 1) + 1
                return
        if result["motion"] != "hold" and not result["ok"]:
            self._results_ok = False
        self.results.append(result)
        if len(self.results) > MAX_RESULTS:  # a session of endless different motions stays bounded too
            del self.results[MAX_RESULTS // 2]
            self.results_dropped += 1

    def _fold_stats(self, run: LoopStats) -> None:
        """Fold one motion's loop statistics into the session's total (`fold_loop_stats`); the run is dropped."""
        self._loop_total = fold_loop_stats(self._loop_total, run)

    @property
    def stats(self) -> list[LoopStats]:
        """The session's loop statistics as a list for `LoopStats.merged`: one total of every motion run so far
        (empty before the first)."""
        return [] if self._loop_total is None else [self._loop_total]

    # --- per tick helpers ---------------------------------------------------------------------------------
    def _watchdog(self, sample: WrenchSample, ft_now: float, tool: Array, grip: GripperState | None,
                  timing: TickTiming, read_time: float) -> None:
        """The tick's evidence, checked before anything is computed or written (`ftgrasp.watchdog`): the sample,
        its sequence number and stamp, frozen values, how long the reads took (``read_time``, s on the loop's
        clock) and a run of overruns, the arm's reading against itself and its last setpoint, the gripper's
        supply (``ft_now``: now on the sensor's time base). A failed check raises `SafetyFault`: this tick writes
        nothing."""
        self.watchdog.check(sample, ft_now, tool, self.tool_cmd, self._stamp_now(), timing.skipped, grip,
                            read_time)

    def _record(self, timing: TickTiming, motion: str, seq: int, tool: Array, raw: Array, w: Array,
                grip: GripperState | None) -> None:
        assert self.recorder is not None
        self._t = self._stamp_now() - self.sim_time0
        inv0 = self._tool_start_inv
        self.recorder.tick(self._t, timing.index, timing.lateness, motion, seq, pose6(inv0 @ self.tool_cmd),
                           pose6(inv0 @ tool), raw, w, grip.opening if grip is not None else None)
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
        """Log an event and tell the listeners, who hear of it even when the log cannot take it (then
        `RecordError` follows)."""
        try:
            if self.recorder is not None:
                self.recorder.event(kind, self._stamp_now() - self.sim_time0, **data)
        finally:
            for listener in tuple(self.listeners):
                try:
                    listener(kind, data)
                except BaseException as exc:  # a listener's KeyboardInterrupt too: it is no Ctrl-C (that is a signal)
                    with contextlib.suppress(ValueError):
                        self.listeners.remove(listener)
                    if self.recorder is not None:
                        with contextlib.suppress(RecordError):
                            self.recorder.event("listener error", self._stamp_now() - self.sim_time0,
                                                error=str(exc))

    def _stop_fault(self, exc: stopping.Stopped) -> SafetyFault:
        """The fault a signal is: `Interrupted`, named after the signal (SIGINT or SIGTERM)."""
        return Interrupted(str(exc), {"signal": exc.name})

    def _fault(self, exc: BaseException) -> SafetyFault:
        """Turn any exception in the loop into a `SafetyFault`: nothing more is written, drivers get closed."""
        if isinstance(exc, stopping.Stopped):
            fault: SafetyFault = self._stop_fault(exc)
        elif isinstance(exc, KeyboardInterrupt):
            fault = Interrupted("interrupted (Ctrl-C): motion stopped where it was")
        elif isinstance(exc, SafetyFault):
            fault = exc
        elif isinstance(exc, DriverError):
            fault = SafetyFault(f"driver fault: {exc}", {"driver_error": str(exc)})
        elif isinstance(exc, FtgraspError):
            fault = SafetyFault(str(exc))
        else:
            fault = SafetyFault(f"internal error in the control tick: {type(exc).__name__}: {exc}",
                                {"exception": repr(exc)})
        try:
            self._record_fault(fault)
        finally:
            self._close_drivers()  # whatever the record does
        return fault

    def _record_fault(self, exc: BaseException) -> None:
        """Keep the fault and log it; a log that cannot take it any more does not hide the fault itself."""
        evidence = getattr(exc, "evidence", {})
        self.fault = {"message": str(exc), "type": type(exc).__name__, "evidence": evidence}
        with contextlib.suppress(RecordError):
            self._event("fault", **self.fault)

    # --- results ------------------------------------------------------------------------------------------
    def loop_summary(self) -> dict[str, Any]:
        return {} if self._loop_total is None else self._loop_total.as_dict()

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "command": self.command, "profile": self.profile.name, "ok": self.fault is None and self._results_ok,
            "motions": self.results, "motions_left_out": self.results_dropped,
            "steps": [step.as_dict() for step in self.steps], "fault": self.fault,
            "loop": self.loop_summary(),
            "folder": str(self.folder) if self.folder else None,
            "tare": None if self.tare is None else {"age_s": round(self.tare.age(), 1),
                                                     "contact_check": self.tare.check},
        }
        return out


def fold_loop_stats(total: LoopStats | None, run: LoopStats) -> LoopStats:
    """``total`` with ``run`` folded in (a new total, of ``run``'s capacity, when ``total`` is None).

    The total has the fixed size of one run's statistics, however many runs are folded in. Ticks and overruns
    are summed and the largest lateness kept, exactly; the lateness and compute samples are appended in time
    order to the total's rings, so its percentiles are those of every sample while the session has had fewer
    than ``capacity`` (65 536 by default: 30 min of 28 ms ticks), and of the latest ``capacity`` beyond — the
    rule `LoopStats` applies to one run. `LoopStats.merged` of the same runs gives the same figures as long as
    no ring has wrapped, and it keeps every run; this keeps none."""
    if total is None:
        total = LoopStats(run.period, capacity=run.capacity)
    total.ticks += run.ticks
    total.overruns += run.overruns
    total._max_lateness = max(total._max_lateness, run._max_lateness)
    total._lateness_count = _append_ring(total._lateness, total._lateness_count, run._lateness, run._lateness_count)
    total._compute_count = _append_ring(total._compute, total._compute_count, run._compute, run._compute_count)
    return total


def _append_ring(dst: NDArray[Any], dst_count: int, src: NDArray[Any], src_count: int) -> int:
    """Append ring ``src`` (``src_count`` samples written to it) to ring ``dst`` in time order, as if each
    sample had been written to ``dst`` in turn; returns ``dst``'s new count."""
    k = min(src_count, len(src), len(dst))  # the newest k samples of src, oldest first
    if k:
        wrapped = src_count > len(src)
        newest = np.roll(src, -(src_count % len(src)))[-k:] if wrapped else src[src_count - k:src_count]
        dst[(dst_count + src_count - k + np.arange(k)) % len(dst)] = newest
    return dst_count + src_count


def _same(a: Any, b: Any) -> bool:
    """Whether two recorded values are equal (False for values that cannot say, such as arrays)."""
    try:
        return type(a) is type(b) and bool(a == b)
    except Exception:
        return False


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
