"""The lab cell over its wire formats with the PyBullet twin as its physics (``ftgrasp emulate cell --physics twin``).

`TwinPhysics` owns one `drivers.twin.world.TwinWorld` (the twin's PUMA 560 on its servos, the wrist sensor's
fixed joint and the testbed sensor model, the pneumatic gripper's model driving the lug scene's jaws, a scene
with its pose error) and steps it in a thread of its own, paced to the wall clock: every millisecond of wall
time is one 1 kHz physics step. `TwinCell` runs that thread in a process of its own
(`drivers.emulators.twin_process.PhysicsProcess`: PyBullet holds Python's interpreter lock through a step, which
in one process with the bus threads left the physics 60 % of a core), with the contact solver capped at 10
iterations a step (``solver_iterations``; the in-process twin keeps PyBullet's 50): the jaws clamping the lug cost
about 1 ms a step at 50 on a 2-core host, too slow for the wall clock. `TwinPhysics.lag_max_s` says how far the
physics ever fell behind, and `bench/hil_grasp.py` reports it. Every PyBullet call is made on that thread; the
emulators only exchange numbers with it under a lock:

- the six CiA 402 drives (`Cia402ArmEmulator` with ``plant=``) hand it their joint targets at each SYNC, which
  it ramps into the twin's servos over the drives' interpolation period, and report its measured joints as
  their actual positions (0x6064). The drives' joints are `drivers.arm.puma560`'s, which the twin's PUMA uses
  too, so no conversion sits between them; the drives start at the twin's start joints;
- the ATI Net CAN OEM (`AtiCanEmulator`) serves, at each poll, the sample the twin's sensor model
  (`TestbedSensorModel`: the LORD sensor's 83 Hz, window filter, noise, FTU counts) delivers now: the wrench
  the tool exerts on the sensor, in the sensor frame, as the ATI driver reports it;
- the CiA 401 node (`Cia401ValveEmulator`) drives a `TwinCylinder`: the valve's outputs command the twin's
  gripper model, its inputs are the model's reed switches and supply pressure switch.

The controller sees the twin only through those frames. What really happened (`TwinPhysics.truth`: the tool's
pose, the scene's truth, the tool against the lug's true seat) is for the bench: ``--truth FILE`` writes it
when the emulator stops.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import NDArray

from drivers.emulators.atican import AtiCanEmulator, default_matrix
from drivers.emulators.base import EmulatorContext
from drivers.emulators.cia401 import Cia401ValveEmulator
from drivers.emulators.cia402 import Cia402ArmEmulator
from drivers.emulators.cylinder import Position, ValveKind, ValveSpool
from drivers.emulators.twin_process import PhysicsProcess
from drivers.twin import puma_urdf
from drivers.twin.gripper import JawDrive, PneumaticGripperModel, TwinGripperOptions
from drivers.twin.options import TwinArmOptions, TwinSensorOptions
from drivers.twin.physics import TIME_STEP
from drivers.twin.sensor_model import NO_WRENCH, IdealSensorModel, SensorModel, TestbedSensorModel
from drivers.twin.world import TwinWorld
from ftgrasp.hal import DriverContext, GripperCommand

Array = NDArray[np.float64]
FLANGE_TO_TOOL = 0.1624  # m: the thesis's plate tool, as profiles/thesis.yaml (and so lab-emulated) has it
CHUNK_STEPS = 4  # physics steps run at once before the lock is let go (about 0.2 ms of CPU)
IDLE_S = 0.0005  # how long the thread sleeps when it has caught up with the wall clock
MAX_LAG_S = 0.5  # further behind than this, the physics gives up catching up: it slips (counted in ``slips``)


def tool_settings(flange_to_tool: float = FLANGE_TO_TOOL) -> dict[str, Any]:
    """The profile's ``tool`` section as the twin reads it: S ``flange_to_tool`` (m) along the flange's Z, the
    sensor frame at the flange (lab-emulated's, from thesis.yaml)."""
    return {"flange_to_tool": {"xyz": (0.0, 0.0, flange_to_tool), "rpy": (0.0, 0.0, 0.0)},
            "flange_to_sensor": {"xyz": (0.0, 0.0, 0.0), "rpy": (0.0, 0.0, 0.0)}}


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars turned into lists and floats, for JSON."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class TwinPhysics:
    """The twin world stepped in real time in a thread (see the module doc). ``scene`` is the sensor driver's
    ``scene`` options (`drivers.twin.options.SceneOptions` as a dict: name, error, seed, lug, ...); ``gripper``
    the twin gripper's options (its ``rest`` must be the emulated valve's)."""

    def __init__(self, scene: Mapping[str, Any] | None = None, *, gripper: Mapping[str, Any] | None = None,
                 arm: Mapping[str, Any] | None = None, sensor_model: Literal["testbed", "ideal"] = "testbed",
                 noise_seed: int | None = None, flange_to_tool: float = FLANGE_TO_TOOL,
                 solver_iterations: int | None = None) -> None:
        self.sensor_options = TwinSensorOptions.model_validate(
            {"model": sensor_model, "scene": dict(scene or {}), **({} if noise_seed is None else {"seed": noise_seed})})
        self.arm_options = TwinArmOptions.model_validate(dict(arm or {}))
        self.gripper_options = TwinGripperOptions.model_validate(dict(gripper or {}))
        context = DriverContext(settings={"tool": tool_settings(flange_to_tool)})
        self.world = TwinWorld(self.sensor_options, self.arm_options, self.gripper_options, context)
        w = self.world
        if solver_iterations is not None:
            if not 1 <= solver_iterations <= 1000:
                raise ValueError(f"solver_iterations: {solver_iterations} is not between 1 and 1000")
            w.set_solver_iterations(solver_iterations)
        self.sensor: SensorModel = IdealSensorModel()
        if self.sensor_options.model == "testbed":
            self.sensor = TestbedSensorModel(w, self.sensor_options.testbed, self.sensor_options.noise_seed)
        self.gripper = PneumaticGripperModel(self.gripper_options)
        self._jaws: JawDrive | None = None
        hook: Callable[[], None]
        if w.jaws is None:
            def hook() -> None:
                self.gripper.step(TIME_STEP, w.time + TIME_STEP)
        else:
            self._jaws = JawDrive(self.gripper, w.jaws, lambda: w.time)
            hook = self._jaws
        w.pre_step.append(hook)
        self.q_start = np.asarray(w.q_start, dtype=float).copy()
        self._lock = threading.Lock()  # the numbers exchanged with the emulators
        self._physics = threading.Lock()  # the world itself (held while stepping, and by `truth`)
        # Commands in the order they came, each with the wall-clock step it came at: a physics that fell behind
        # applies them at the physics time they were meant for, not all at once when it catches up.
        self._commands: collections.deque[tuple[int, str, Any]] = collections.deque()
        self._t0: float | None = None
        self._base = w.steps
        self._joints = w.joint_positions()
        truth = w.wrench if self.sensor.reads_truth else NO_WRENCH
        self._wrench = self.sensor.sample(truth, w.time, w.seq).wrench.copy()
        self._gripper_state = self._read_gripper()
        self.lag_max_s = 0.0  # the furthest the physics ever fell behind the wall clock
        self.slips = 0  # times it fell more than MAX_LAG_S behind and let the wall clock go
        self.lag_by_second: dict[int, float] = {}  # wall second since start → the worst lag in it, when over 10 ms
        self.commands = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._truth: dict[str, Any] | None = None
        #: called on the physics thread after every step, with the step's joints, wrench and gripper state (how
        #: `drivers.emulators.twin_process` publishes them to another process)
        self.on_step: Callable[[], None] | None = None

    # --- what the emulators exchange with it (any thread) ----------------------------------------------
    @property
    def tool(self) -> Array:
        """The tool frame S in the flange frame (4×4), as the twin's arm carries it."""
        return np.asarray(self.world.E, dtype=float).copy()

    def clock(self) -> tuple[float | None, int]:
        """(the wall-clock time the physics counts from, or None before `start`; the world step it was then):
        the world step due now is ``base + int((time.monotonic() - t0) / TIME_STEP)``."""
        with self._lock:
            return self._t0, self._base

    def post_at(self, step: int, kind: str, value: Any) -> None:
        """Queue a command (``arm``: (q, steps); ``valve``: a `GripperCommand`; ``pressure``: False) for world
        step ``step``: what a command from another process, stamped with the step it came at, goes through."""
        with self._lock:
            # Never later than now here: a stamp taken just before a slip (`_slip`) counts from the old base.
            step = min(step, self._due_step())
            if self._commands:
                step = max(step, self._commands[-1][0])  # in the order they came
            self._commands.append((step, kind, value))
            if kind == "arm":
                self.commands += 1

    def _due_step(self) -> int:
        """The world step that corresponds to the wall clock now (the thread's start is step ``_base``)."""
        t0 = self._t0
        return self._base if t0 is None else self._base + int((time.monotonic() - t0) / TIME_STEP)

    def _post(self, kind: str, value: Any) -> None:
        with self._lock:
            self._commands.append((self._due_step(), kind, value))

    def command(self, q: Array, period_s: float) -> None:
        """`JointPlant`: ramp the twin's joint servos to ``q`` (rad) over ``period_s``."""
        self._post("arm", (np.asarray(q, dtype=float).copy(), max(1, round(period_s / TIME_STEP))))
        self.commands += 1

    def joints(self) -> Array:
        """`JointPlant`: the twin's measured joints (rad) after the latest physics step."""
        with self._lock:
            return self._joints.copy()

    def wrench(self, t: float = 0.0) -> Array:
        """A `WrenchSource`: what the twin's sensor model delivers now (N, N·m, sensor frame)."""
        with self._lock:
            return self._wrench.copy()

    def command_gripper(self, command: GripperCommand) -> None:
        """The valve switched (open / close)."""
        self._post("valve", command)

    def lose_pressure(self) -> None:
        self._post("pressure", False)

    def gripper_state(self) -> dict[str, Any]:
        """The gripper model after the latest step: opening (m), open/closed switches, supply, valve."""
        with self._lock:
            return dict(self._gripper_state)

    # --- the physics thread ----------------------------------------------------------------------------
    def _read_gripper(self) -> dict[str, Any]:
        m = self.gripper
        return {"opening": float(m.opening), "open_switch": bool(m.open_switch),
                "closed_switch": bool(m.closed_switch), "supply_ok": bool(m.supply_ok), "valve": m.valve,
                "speed": float(m.speed)}

    def _apply_commands(self) -> int | None:
        """Apply the commands due by the world's step now; returns the step of the next one (None: none)."""
        steps = self.world.steps
        due: list[tuple[str, Any]] = []
        with self._lock:
            while self._commands and self._commands[0][0] <= steps:
                due.append(self._commands.popleft()[1:])
            following = self._commands[0][0] if self._commands else None
        for kind, value in due:
            if kind == "arm":
                self.world.servo.command(value[0], value[1])
            elif kind == "valve" and value is not self.gripper.valve:
                if self._jaws is not None:
                    self._jaws.wake()
                self.gripper.command(value)
            elif kind == "pressure":
                if self._jaws is not None:
                    self._jaws.wake()
                self.gripper.lose_pressure()
        return following

    def _step(self, n: int) -> None:
        w = self.world
        with self._physics:
            following = self._apply_commands()
            if following is not None:
                n = max(1, min(n, following - w.steps))
            w.advance(n * TIME_STEP)
            joints = w.joint_positions()
            wrench = self.sensor.sample(w.wrench if self.sensor.reads_truth else NO_WRENCH, w.time, w.seq).wrench.copy()
            gripper = self._read_gripper()
        with self._lock:
            self._joints, self._wrench, self._gripper_state = joints, wrench, gripper
        if self.on_step is not None:
            self.on_step()

    def _run(self) -> None:
        # Under `ftgrasp emulate cell --realtime` the process is SCHED_FIFO, for the bus threads' replies; the
        # physics, which runs flat out when it is behind, must not be: a FIFO thread that does not block keeps a
        # bus thread of the same priority off its core (FIFO does not share a core in time slices).
        with contextlib.suppress(OSError, AttributeError):
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # this thread only (Linux)
        try:
            with self._lock:
                self._t0, self._base = time.monotonic(), self.world.steps
                self._commands = collections.deque((self._base, kind, value) for _, kind, value in self._commands)
            while not self._stop.is_set():
                with self._lock:
                    t0, base = self._t0, self._base
                behind = (time.monotonic() - t0) / TIME_STEP - (self.world.steps - base)
                if behind < 1.0:
                    self._stop.wait(IDLE_S)
                    continue
                lag = behind * TIME_STEP
                if lag > MAX_LAG_S:
                    self._slip(int(behind))
                if lag > 0.010:
                    second = int(time.monotonic() - t0)
                    self.lag_by_second[second] = round(max(lag, self.lag_by_second.get(second, 0.0)), 4)
                self.lag_max_s = max(self.lag_max_s, lag)
                self._step(min(CHUNK_STEPS, int(behind)))
        except BaseException as exc:  # recorded: `error` is looked at by the cell
            self.error = exc

    def _slip(self, steps: int) -> None:
        """Let the wall clock go ``steps`` ahead of the physics (which could not keep up): what was queued is due
        now."""
        with self._lock:
            self._base -= steps
            now = self.world.steps
            self._commands = collections.deque((min(at, now), kind, value) for at, kind, value in self._commands)
        self.slips += 1

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="twin-physics", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop stepping (the world stays, for `truth`); safe twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        with self._physics:
            if self._truth is None and not self.world.closed:
                self._truth = self._read_truth()
            self.world.close()

    # --- the truth (the bench's, never the controller's) ----------------------------------------------
    def _read_truth(self) -> dict[str, Any]:
        w = self.world
        truth = w.ground_truth()
        tool = w.link_pose(puma_urdf.TOOL_LINK)
        seat = w.scene.seat_error(tool)
        truth["seat_error"] = None if seat is None else {"position_mm": seat[0], "rotation_deg": seat[1]}
        truth["gripper"] = {k: (v.value if isinstance(v, GripperCommand) else v)
                            for k, v in self._read_gripper().items()}
        truth["scene"] = self.sensor_options.scene.name
        truth["pose_error"] = self.sensor_options.scene.pose_error()
        truth["lag_max_ms"] = self.lag_max_s * 1e3
        truth["lag_by_second"] = {str(k): v for k, v in sorted(self.lag_by_second.items())}
        truth["slips"] = self.slips
        truth["physics_time"] = w.time
        truth["arm_commands"] = self.commands
        return dict(_plain(truth))

    def truth(self) -> dict[str, Any]:
        """What really happened, now (or as it was at `close`): the world's ground truth, ``seat_error`` (the tool
        against the lug's true seat, mm and deg; None off the lug), the gripper, the pose error, the lag."""
        with self._physics:
            if self._truth is not None:
                return dict(self._truth)
            return self._read_truth()


class TwinCylinder(ValveSpool):
    """`drivers.emulators.cylinder.PneumaticCylinder`'s interface over the twin's gripper model, for
    `Cia401ValveEmulator`: the valve (``set_solenoid`` / ``set_coils``) commands the model, the switches and the
    opening are the model's after the latest physics step. The twin steps itself: `advance` does nothing."""

    def __init__(self, physics: TwinPhysics | PhysicsProcess, valve: ValveKind = "single", rest: Position = "closed",
                 spool: Position | None = None) -> None:
        o = physics.gripper_options
        if valve == "single" and rest != o.rest:
            raise ValueError(f"the valve rests {rest} but the twin's gripper starts {o.rest}: make them agree")
        self.physics = physics
        self.stroke = float(o.stroke)
        self.speed = self.stroke / float(o.stroke_time)
        self.valve = valve
        self.rest: Position = rest
        self.spool: Position = spool if spool is not None else rest
        self.switch_band = float(o.switch_band)
        self.part_width: float | None = None
        self.stuck: dict[Position, bool] = {}
        self._spool_moved()

    def _spool_moved(self) -> None:
        self.physics.command_gripper(GripperCommand.OPEN if self.spool == "open" else GripperCommand.CLOSE)

    # --- the world ---------------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Nothing: the twin's physics thread steps the gripper with the arm."""

    def set_part(self, width: float | None) -> None:
        raise ValueError("the twin's gripper closes on the scene's lug, not on a part of a given width")

    @property
    def pressure(self) -> bool:
        return bool(self.physics.gripper_state()["supply_ok"])

    @pressure.setter
    def pressure(self, on: bool) -> None:
        if not on:
            self.physics.lose_pressure()

    @property
    def opening(self) -> float:
        """The twin's opening readout (m)."""
        return float(self.physics.gripper_state()["opening"])

    @property
    def open_switch(self) -> bool:
        return self.stuck.get("open", bool(self.physics.gripper_state()["open_switch"]))

    @property
    def closed_switch(self) -> bool:
        return self.stuck.get("closed", bool(self.physics.gripper_state()["closed_switch"]))

    @property
    def pressure_ok(self) -> bool:
        return self.pressure

    @property
    def holding(self) -> bool:
        """Closed on something: the valve closing, the fingers stopped short of the closed switch."""
        s = self.physics.gripper_state()
        return (self.spool == "closed" and not s["closed_switch"] and not s["open_switch"]
                and abs(float(s["speed"])) < 1e-3)


class TwinCell(EmulatorContext):
    """`drivers.emulators.cell.EmulatedCell`'s emulators (six CiA 402 drives, the CiA 401 valve node, the ATI
    sensor) on ``bus_config`` with `TwinPhysics` behind them (see the module doc), in a process of its own
    (`PhysicsProcess`) unless ``process`` is False. ``scene``, ``gripper``, ``arm``: the twin's options of those
    names (dicts); ``truth_path``: where `stop` writes `TwinPhysics.truth` as JSON."""

    def __init__(self, bus_config: Mapping[str, Any], *, scene: Mapping[str, Any] | None = None,
                 gripper: Mapping[str, Any] | None = None, arm: Mapping[str, Any] | None = None,
                 sensor_model: Literal["testbed", "ideal"] = "testbed", noise_seed: int | None = None,
                 arm_nodes: Sequence[int] = (1, 2, 3, 4, 5, 6), valve_node: int = 10, ft_base_id: int = 0x0A,
                 truth_path: str | Path | None = None, process: bool = True,
                 solver_iterations: int | None = None) -> None:
        self.bus_config = dict(bus_config)
        gripper = {"rest": "closed", **dict(gripper or {})}
        self.physics: TwinPhysics | PhysicsProcess
        if process:  # the world on a core of its own (drivers/emulators/twin_process.py says why)
            self.physics = PhysicsProcess(TwinPhysics, scene, gripper=gripper, arm=arm, sensor_model=sensor_model,
                                          noise_seed=noise_seed, solver_iterations=solver_iterations)
        else:
            self.physics = TwinPhysics(scene, gripper=gripper, arm=arm, sensor_model=sensor_model,
                                       noise_seed=noise_seed, solver_iterations=solver_iterations)
        self.tool = self.physics.tool
        self.solver_iterations = 50 if solver_iterations is None else solver_iterations
        # The twin's wrist servos are softer than a real PUMA's (drivers/twin/servo.py): the jaws clamping the lug
        # bend joint 5 by tens of mrad, so the drives' following error window (0x6065) is 0.2 rad, not 0.05.
        self.arm = Cia402ArmEmulator(self.bus_config, arm_nodes, start_joints=tuple(self.physics.q_start),
                                     following_error_limit=0.2, plant=self.physics)
        self.cylinder = TwinCylinder(self.physics, rest=gripper["rest"])
        self.valve = Cia401ValveEmulator(self.bus_config, valve_node, self.cylinder)  # type: ignore[arg-type]
        # A larger sensor than the emulator's default Mini45-like one (±330 N, ±13 N·m): jaws closing on the lug's
        # flanks put 10-15 N·m through the wrist. 22,000 and 2,000 counts per gauge count: about ±660 N, ±65 N·m.
        self.ft = AtiCanEmulator(self.bus_config, ft_base_id, self.physics.wrench,
                                 matrix=default_matrix(force_gain=22_000.0, torque_gain=2_000.0))
        self.truth_path = None if truth_path is None else Path(truth_path)
        self._started = False

    @property
    def error(self) -> BaseException | None:
        """What stopped the physics thread or an emulator (None while all run)."""
        for part in (self.physics, self.arm, self.valve, self.ft):
            if part.error is not None:
                return part.error
        return None

    def truth(self) -> dict[str, Any]:
        """`TwinPhysics.truth`, with how the bus looked from here: the SYNCs heard and their longest gap."""
        out = self.physics.truth()
        out["syncs"] = self.arm.syncs
        out["sync_gap_max_ms"] = self.arm.sync_gap_max_s * 1e3
        return out

    def start(self) -> Self:
        self.physics.start()
        try:
            self.arm.start()
            self.valve.start()
            self.ft.start()
        except BaseException:
            self.stop()
            raise
        self._started = True
        return self

    def stop(self) -> None:
        for emulator in (self.ft, self.valve, self.arm):
            with contextlib.suppress(Exception):
                emulator.stop()
        self.physics.close()
        if self.truth_path is not None:
            self.write_truth(self.truth_path)

    def write_truth(self, path: str | Path) -> None:
        """Write `truth` as it is now to ``path`` (JSON), whole or not at all (a temporary file renamed)."""
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.truth(), allow_nan=True))
        tmp.replace(path)


def describe(cell: TwinCell) -> str:
    """One line for people: the scene and its pose error."""
    o = cell.physics.sensor_options.scene
    e = o.pose_error()
    parts = [f"{k} {v * 1e3:+.2f} mm" if k[0] == "d" else f"{k} {math.degrees(v):+.2f} deg" for k, v in e.items()
             if v != 0.0]
    where = "in a process of its own" if isinstance(cell.physics, PhysicsProcess) else "in a thread"
    return (f"twin {o.name} scene" + (f", pose error {', '.join(parts)}" if parts else ", no pose error")
            + f"; physics {where}, {cell.solver_iterations} solver iterations a step")
