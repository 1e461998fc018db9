"""A Universal Robots e-Series arm over RTDE: the arm (``ur-rtde``), its built-in wrist force/torque sensor
(``ur-ft``) and a pneumatic valve on its tool connector (``ur-tool-valve``).

Each driver opens an RTDE connection of its own (a controller serves several clients; each asks only for what
it reads, at its own rate) and reads the newest data package its connection's receiving thread kept. Every read
refuses a package older than ``stale_after`` and a connection that dropped (`DeviceTimeout`, naming it), and a
package with NaN or inf in any value, or a pose whose rotation vector is longer than 2π (`DriverError`).

``ur-rtde`` streams flange setpoints into RTDE input registers that the control program `program.SERVO_PROGRAM`,
sent to the controller on activate, turns into ``servoj`` motion every controller cycle (2 ms on the e-Series);
its watchdog stops the arm when setpoints stop coming, so a dead loop, a killed process or a cut cable stops
the arm within ``watchdog`` on the controller's side. Every read checks the safety mode (a protective stop, an
emergency stop, a safeguard stop), the robot mode and, while active, that the program still runs: each is a
named fault.

``ur-ft`` reads ``actual_TCP_force``: the controller's wrist wrench, payload compensated, in base-frame
orientation about the active TCP; the driver moves it to the flange (the sensor frame) with ``actual_TCP_pose``
and ``tcp_offset`` of the same package.

``ur-tool-valve`` is the valve gripper of `drivers.gripper.valve` on the tool connector: its solenoid(s) on the
tool digital outputs (``tool_digital_output_mask``/``tool_digital_output``), its reed switches on the tool
digital inputs (bits 16 and 17 of ``actual_digital_input_bits``).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.gripper.valve import ValveGripper, ValveOptions
from drivers.ur import program as prog
from drivers.ur.rtde import DEFAULT_PORT, Recipe, RtdeClient, send_script
from ftgrasp import spatial
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.hal import Arm, ArmState, DriverContext, ForceTorqueSensor, Lifecycle, WrenchSample
from ftgrasp.quantities import Angle, Frequency, Length, Time

Array = np.ndarray

#: The e-Series controller's cycle: RTDE's highest output rate (RTDE guide).
MAX_FREQUENCY = 500.0


class UrLinkOptions(BaseModel):
    """Where the controller is and how often its data packages come."""

    model_config = ConfigDict(extra="forbid")

    host: str = Field(description="the controller's IP address or host name (pendant: Settings > System > Network)")
    rtde_port: int = Field(DEFAULT_PORT, ge=1, le=65535, description="the RTDE interface's TCP port")
    frequency: Frequency = Field(MAX_FREQUENCY, ge=1.0, le=MAX_FREQUENCY,
                                 description="data packages per second (the e-Series sends at most 500)")
    stale_after: Time = Field(0.05, gt=0, description="read() fails when the newest data package is older (s)")
    connect_timeout: Time = Field(1.0, gt=0, description="s to wait for the connection and each set-up answer")

    @model_validator(mode="after")
    def _stale_after_packages(self) -> Self:
        if self.stale_after < 2.0 / self.frequency:
            raise ValueError(f"stale_after {self.stale_after:g} s is shorter than two data packages at "
                             f"{self.frequency:g} Hz; make it at least {2.0 / self.frequency:g} s")
        return self


def _pose_matrix(p: Sequence[float]) -> Array:
    """UR's p[x, y, z, rx, ry, rz] (m, rotation vector in rad) as a 4x4 transform."""
    return spatial.transform(spatial.exp_so3(np.asarray(p[3:6], dtype=float)), np.asarray(p[0:3], dtype=float))


#: The outputs that are UR poses p[x, y, z, rx, ry, rz]: the controller's rotation vectors are at most π long.
POSE_OUTPUTS = ("actual_TCP_pose", "tcp_offset")


def _unusable(values: Mapping[str, Any]) -> list[str]:
    """The names of the floating-point values with NaN or inf, and of the poses whose rotation vector is longer
    than 2π (no UR rotation vector is: a garbled package, whose rotation would overflow)."""
    bad: list[str] = []
    for name, v in values.items():
        if isinstance(v, float):
            if not math.isfinite(v):
                bad.append(name)
        elif isinstance(v, tuple) and v and isinstance(v[0], float) and (
                not all(math.isfinite(x) for x in v)
                or (name in POSE_OUTPUTS and math.hypot(v[3], v[4], v[5]) > 2 * math.pi)):
            bad.append(name)
    return bad


def _flange_of(values: Mapping[str, Any]) -> Array:
    """The flange pose (4x4, base frame) of a data package: ``actual_TCP_pose`` less the active ``tcp_offset``."""
    return np.asarray(_pose_matrix(values["actual_TCP_pose"]) @ spatial.inverse(_pose_matrix(values["tcp_offset"])))


def _pose_vector(T: Array) -> list[float]:
    """A 4x4 transform as UR's p[x, y, z, rx, ry, rz]."""
    return [float(v) for v in np.concatenate([T[:3, 3], spatial.log_so3(T[:3, :3])])]


class _RtdeDriver:
    """What the three drivers share: the connection, its set-up, and fresh packages."""

    name: str
    options: BaseModel
    link: UrLinkOptions
    client: RtdeClient
    input: Recipe | None
    version: tuple[int, int, int, int]
    #: the oldest PolyScope 5 minor version the driver works with, and why (PolyScope X, 10.x, is newer)
    MIN_VERSION: ClassVar[tuple[int, str]] = (10, "PolyScope 5.10 or newer")
    #: the driver's name when the profile gives none
    DEFAULT_NAME: ClassVar[str] = ""
    # the newest package looked at (its count), the controller's timestamp on the newest new one, when that
    # arrived, and how many new ones have (`_fresh`)
    _seen: int | None = None
    _controller_time: float | None = None
    _new_at: float | None = None
    _new_count: int = 0

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name or self.DEFAULT_NAME)  # type: ignore[call-arg]
        assert isinstance(self.options, UrLinkOptions)
        self.link = self.options

    def _open(self, outputs: Sequence[str], inputs: Sequence[str] = ()) -> None:
        o = self.link
        client = RtdeClient(o.host, o.rtde_port, who=self.name, timeout=o.connect_timeout)
        self.client = client
        self.input = None
        try:
            client.connect()
            self.version = client.controller_version()
            major, minor = self.version[:2]
            need_minor, why = self.MIN_VERSION
            if major < 5:
                raise DriverError(f"{self.name}: the controller at {client.where} runs software "
                                  f"{'.'.join(map(str, self.version))}, a CB-Series controller; this driver is for "
                                  f"the e-Series ({why})")
            if major == 5 and minor < need_minor:
                raise DriverError(f"{self.name}: the controller at {client.where} runs PolyScope "
                                  f"{'.'.join(map(str, self.version))}; this driver needs {why}: update it")
            client.setup_outputs(outputs, o.frequency)
            if inputs:
                self.input = client.setup_inputs(inputs)
            client.start()
            client.wait_first(max(o.connect_timeout, 10.0 / o.frequency))
            self._seen, self._controller_time, self._new_at, self._new_count = None, None, None, 0  # afresh
        except BaseException:
            client.close()
            raise

    def _fresh(self) -> tuple[dict[str, Any], float, int]:
        """The newest data package, when it arrived and how many new ones have (a count). New means the
        controller's own ``timestamp`` moved on: a package whose timestamp stands still is a repeat (a stalled
        or replayed stream) and counts as none, so a stream of repeats goes stale; one whose timestamp went back
        is refused (a replay, or a controller that restarted)."""
        values, stamp, count = self.client.latest()
        bad = _unusable(values)
        if bad:
            raise DriverError(f"{self.name}: the controller at {self.client.where} sent {', '.join(bad)} with NaN, "
                              "inf or a rotation vector longer than 2 pi; nothing of that data package is used: a "
                              "garbled stream or a controller fault, see the pendant's log")
        if count != self._seen:  # a package not looked at before
            self._seen = count
            ts = float(values.get("timestamp", math.nan))
            last = self._controller_time
            if last is not None and ts < last:
                raise DriverError(f"{self.name}: the controller's timestamp went back from {last:.3f} s to {ts:.3f} s "
                                  f"({self.client.where}): a replayed stream, or a controller that restarted; "
                                  "nothing of it is used")
            if last is None or ts > last:
                self._controller_time = ts
                self._new_at = stamp
                self._new_count += 1
        new_at = stamp if self._new_at is None else self._new_at
        age = time.monotonic() - new_at
        if age > self.link.stale_after:
            raise DeviceTimeout(f"{self.name}: no RTDE data package from {self.client.where} for {age * 1e3:.0f} ms "
                                f"(stale_after {self.link.stale_after * 1e3:g} ms, {self.link.frequency:g} Hz "
                                f"expected; none newer than the controller's timestamp {self._controller_time} s): "
                                "the controller or the network stalls, or the stream repeats itself")
        return values, new_at, self._new_count

    def _on_close(self) -> None:
        self.client.close()

    def _link_identity(self) -> dict[str, Any]:
        version = getattr(self, "version", None)  # absent before configure
        software = "not read yet (not configured)" if version is None else ".".join(map(str, version))
        return {"controller": f"{self.link.host}:{self.link.rtde_port}, software {software}",
                "rate_hz": self.link.frequency}


# --- ur-rtde ---------------------------------------------------------------------------------------------------
class UrRtdeArmOptions(UrLinkOptions):
    """Options of ``ur-rtde``. Times accept units; plain numbers are seconds."""

    script_port: int = Field(30002, ge=1, le=65535, description="the secondary client interface, which takes "
                                                                 "URScript programs")
    upload_program: bool = Field(True, description="send the servo program on activate; false: the program is "
                                                   "started on the pendant (a URP that runs its text)")
    watchdog: Time = Field(0.1, ge=0.004, le=10.0, description="the program stops the arm when no new setpoint "
                                                              "came for this long (s)")
    lookahead_time: Time = Field(0.1, ge=0.03, le=0.2, description="servoj's lookahead time (s)")
    gain: float = Field(300.0, ge=100.0, le=2000.0, description="servoj's proportional gain")
    start_timeout: Time = Field(2.0, gt=0, description="s for the program to start after it was sent")
    max_step: Length = Field(0.01, gt=0, description="a setpoint further than this from the last is refused (m)")
    max_turn: Angle = Field(math.radians(5.0), gt=0, description="a setpoint turned further than this from the "
                                                                  "last is refused (rad)")


class UrRtdeArm(_RtdeDriver, Arm):
    """A UR e-Series arm, flange setpoints servoed by `program.SERVO_PROGRAM` through RTDE input registers."""

    Options: ClassVar[type[BaseModel]] = UrRtdeArmOptions
    OUTPUTS: ClassVar[tuple[str, ...]] = (
        "timestamp", "actual_q", "actual_TCP_pose", "tcp_offset", "robot_mode", "safety_mode", "runtime_state",
        "speed_scaling", prog.ACTED_ON, prog.STATE)

    DEFAULT_NAME: ClassVar[str] = "ur-rtde"

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name)
        assert isinstance(self.options, UrRtdeArmOptions)
        self.opts: UrRtdeArmOptions = self.options
        self._seq = 0
        self._last: Array | None = None

    @classmethod
    def profile_problems(cls, profile: Any, options: Mapping[str, BaseModel]) -> list[str]:
        """The program's watchdog must outlast a few loop periods, or it stops the arm between two setpoints."""
        arm = options.get("arm")
        period = float(profile.loop.period)
        if isinstance(arm, UrRtdeArmOptions) and arm.watchdog < 3 * period:
            return [f"drivers.arm.options.watchdog {arm.watchdog * 1e3:g} ms is under three loop periods "
                    f"({3 * period * 1e3:g} ms): the program would stop the arm between setpoints; raise it"]
        return []

    def _on_configure(self) -> None:
        self._open(self.OUTPUTS, prog.INPUTS)
        try:
            self._check(self._fresh()[0], program=False)
        except BaseException:
            self.client.close()
            raise

    def _values(self, command: int, target: Array) -> dict[str, Any]:
        o = self.opts
        values: dict[str, Any] = {prog.COMMAND: command, prog.SEQUENCE: self._seq,
                                  prog.WATCHDOG: max(1, round(o.watchdog * 1e3)),
                                  prog.LOOKAHEAD: float(o.lookahead_time), prog.GAIN: float(o.gain)}
        values.update(zip(prog.TARGET, _pose_vector(target), strict=True))
        return values

    def _on_activate(self) -> None:
        values, _, _ = self._fresh()
        self._check(values, program=False)
        if values["speed_scaling"] < 0.999:
            raise DriverError(f"{self.name}: the speed slider is at {values['speed_scaling'] * 100:.0f} %: set it to "
                              "100 % on the pendant (servoj keeps to the loop's timing only at full speed)")
        here = _flange_of(values)
        self._seq += 1
        self.client.send(self.input, self._values(0, here))  # type: ignore[arg-type]
        try:
            if self.opts.upload_program:
                send_script(self.opts.host, self.opts.script_port, prog.SERVO_PROGRAM, who=self.name,
                            timeout=self.opts.connect_timeout)
            self._await_program()
        except BaseException:  # the program may be running on the controller already: nothing may be left behind
            self._stop_program()
            raise
        self._last = here

    def _await_program(self) -> None:
        """Wait (``start_timeout``) for the program to play and hold; `DriverError` saying why it did not."""
        deadline = time.monotonic() + self.opts.start_timeout
        while True:
            values, _, _ = self._fresh()
            self._check(values, program=False)
            if values["runtime_state"] == prog.PLAYING and values[prog.STATE] == prog.ProgramState.HOLDING:
                break
            if time.monotonic() > deadline:
                how = ("the pendant must be in Remote Control for a program sent over the network"
                       if self.opts.upload_program else "start the program that runs the servo program's text on "
                       "the pendant")
                raise DriverError(
                    f"{self.name}: the servo program did not start within {self.opts.start_timeout:g} s (runtime "
                    f"state {prog.mode_text(prog.RUNTIME_STATES, values['runtime_state'])}, program state "
                    f"{values[prog.STATE]}): {how}; the pendant's log says why a program stopped")
            time.sleep(0.002)

    def _stop_program(self) -> None:
        """End the uploaded program (the arm decelerates); best effort: the link may be gone."""
        if self.opts.upload_program:
            with contextlib.suppress(Exception):
                send_script(self.opts.host, self.opts.script_port, prog.STOP_PROGRAM, who=self.name,
                            timeout=self.opts.connect_timeout)

    def _on_deactivate(self) -> None:
        """Hold (the program decelerates the arm), then end the program; best effort: the link may be gone."""
        with contextlib.suppress(Exception):
            target = self._last if self._last is not None else _flange_of(self.client.latest()[0])
            self._seq += 1
            self.client.send(self.input, self._values(0, target))  # type: ignore[arg-type]
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                values = self.client.latest()[0]
                if values[prog.STATE] != prog.ProgramState.SERVOING:
                    break
                time.sleep(0.002)
        self._stop_program()
        self._last = None

    def _check(self, values: Mapping[str, Any], *, program: bool) -> None:
        """A named fault for a safety stop, an arm that does not run, and (``program``) a program that stopped."""
        fault = prog.safety_fault(values["safety_mode"])
        if fault is not None:
            name, what = fault
            raise DriverError(f"{self.name}: {name} (safety mode "
                              f"{prog.mode_text(prog.SAFETY_MODES, values['safety_mode'])}): {what}")
        if values["robot_mode"] != prog.ROBOT_RUNNING:
            raise DriverError(f"{self.name}: the arm is not running (robot mode "
                              f"{prog.mode_text(prog.ROBOT_MODES, values['robot_mode'])}): power it on and release "
                              "the brakes on the pendant")
        if not program:
            return
        state = values[prog.STATE]
        known = state in prog.ProgramState._value2member_map_  # another program's value in the register: not ours
        if values["runtime_state"] != prog.PLAYING or not known or state in (prog.ProgramState.NOT_RUNNING,
                                                                              prog.ProgramState.WATCHDOG):
            text = prog.PROGRAM_STATE_TEXT.get(state, str(state)) if known else f"state unknown ({state})"
            raise DriverError(f"{self.name}: the control program stopped on the controller (runtime state "
                              f"{prog.mode_text(prog.RUNTIME_STATES, values['runtime_state'])}, program "
                              f"{text}); the arm is stopped: see the pendant's log, then run again")
        if state == prog.ProgramState.UNREACHABLE:
            raise DriverError(f"{self.name}: the controller found no inverse kinematics solution for the setpoint; "
                              "the arm holds: a setpoint out of reach or through a singularity")

    def _read(self) -> ArmState:
        values, stamp, _ = self._fresh()
        self._check(values, program=self.state is Lifecycle.ACTIVE)
        return ArmState(_flange_of(values), np.asarray(values["actual_q"], dtype=float), stamp)

    def _write(self, flange_setpoint: Array) -> None:
        T = np.asarray(flange_setpoint, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise DriverError(f"{self.name}: a setpoint that is not a finite 4x4 transform; nothing sent")
        if self._last is not None:
            step = float(np.linalg.norm(T[:3, 3] - self._last[:3, 3]))
            turn = spatial.rotation_angle(self._last[:3, :3].T @ T[:3, :3])
            if step > self.opts.max_step or turn > self.opts.max_turn:
                raise DriverError(f"{self.name}: a setpoint {step * 1e3:.1f} mm and {math.degrees(turn):.2f} deg from "
                                  f"the last (max_step {self.opts.max_step * 1e3:g} mm, max_turn "
                                  f"{math.degrees(self.opts.max_turn):g} deg); nothing sent, the arm holds")
        self._seq += 1
        self.client.send(self.input, self._values(1, T))  # type: ignore[arg-type]
        self._last = T

    def identity(self) -> dict[str, Any]:
        return {"driver": self.name, "model": "Universal Robots e-Series over RTDE (ftgrasp_servo program)",
                **self._link_identity()}


# --- ur-ft -----------------------------------------------------------------------------------------------------
class UrForceTorqueOptions(UrLinkOptions):
    """Options of ``ur-ft``."""

    filter_delay: Time = Field(0.0, ge=0.0, description="how far the controller's filtering makes the wrench trail "
                                                        "a rising force (s); UR does not state it: measure it")


class UrForceTorque(_RtdeDriver, ForceTorqueSensor):
    """The e-Series' built-in wrist force/torque sensor, in the flange frame, at the RTDE rate."""

    Options: ClassVar[type[BaseModel]] = UrForceTorqueOptions
    OUTPUTS: ClassVar[tuple[str, ...]] = ("timestamp", "actual_TCP_force", "actual_TCP_pose", "tcp_offset")
    MIN_VERSION: ClassVar[tuple[int, str]] = (0, "PolyScope 5.0 or newer, the e-Series' wrist sensor")

    DEFAULT_NAME: ClassVar[str] = "ur-ft"

    @property
    def filter_delay(self) -> float:
        assert isinstance(self.options, UrForceTorqueOptions)
        return float(self.options.filter_delay)

    def _on_configure(self) -> None:
        self._open(self.OUTPUTS)

    def _read(self) -> WrenchSample:
        values, stamp, count = self._fresh()
        w = np.asarray(values["actual_TCP_force"], dtype=float)
        flange = _flange_of(values)
        force = w[:3]
        tcp_point = np.asarray(values["actual_TCP_pose"][:3], dtype=float)
        torque = w[3:] + np.cross(tcp_point - flange[:3, 3], force)  # about the flange, not the TCP
        R = flange[:3, :3]
        return WrenchSample(np.concatenate([R.T @ force, R.T @ torque]), stamp, count)

    def identity(self) -> dict[str, Any]:
        return {"driver": self.name, "model": "UR e-Series built-in wrist F/T sensor (actual_TCP_force)",
                "frame": "flange", **self._link_identity()}


# --- ur-tool-valve ---------------------------------------------------------------------------------------------
TOOL_BIT = 16  # tool digital input/output 0 in actual_digital_input_bits / actual_digital_output_bits
TOOL_CHANNELS = 2


class UrToolValveOptions(ValveOptions, UrLinkOptions):
    """Options of ``ur-tool-valve``: the valve and switches of `ValveOptions` on the tool connector's two digital
    outputs and two digital inputs."""

    frequency: Frequency = Field(125.0, ge=1.0, le=MAX_FREQUENCY, description="data packages per second")
    tool_voltage: Literal[12, 24] = Field(24, description="the tool connector's output voltage the valve needs "
                                                          "(V), as set in the installation")

    @model_validator(mode="after")
    def _tool_channels(self) -> Self:
        if self.pressure_input is not None:
            raise ValueError("the tool connector has two digital inputs, both taken by the reed switches: "
                             "drop pressure_input")
        wrong = [c for c in (*self.outputs, *self.inputs) if c >= TOOL_CHANNELS]
        if wrong:
            raise ValueError(f"the tool connector has digital outputs and inputs 0 and 1 only, not {wrong[0]}")
        return self


class UrToolValve(_RtdeDriver, ValveGripper):
    """A pneumatic valve gripper on the UR tool connector."""

    Options: ClassVar[type[BaseModel]] = UrToolValveOptions
    OUTPUTS: ClassVar[tuple[str, ...]] = ("timestamp", "actual_digital_input_bits", "actual_digital_output_bits",
                                          "tool_output_voltage")
    INPUTS: ClassVar[tuple[str, ...]] = ("tool_digital_output_mask", "tool_digital_output")
    MIN_VERSION: ClassVar[tuple[int, str]] = (0, "PolyScope 5.0 or newer")

    DEFAULT_NAME: ClassVar[str] = "ur-tool-valve"

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name)
        assert isinstance(self.options, UrToolValveOptions)
        self.tool_opts: UrToolValveOptions = self.options

    def _on_configure(self) -> None:
        self._open(self.OUTPUTS, self.INPUTS)
        try:
            values, _, _ = self._fresh()
            volts = values["tool_output_voltage"]
            if volts != self.tool_opts.tool_voltage:
                raise DriverError(f"{self.name}: the tool connector's output voltage is {volts} V, the valve needs "
                                  f"{self.tool_opts.tool_voltage} V: set it under Installation > General > Tool I/O")
            bits = int(values["actual_digital_output_bits"])
            self._adopt_outputs({c: bool(bits >> (TOOL_BIT + c) & 1) for c in self.valve.outputs})
        except BaseException:
            self.client.close()
            raise

    def _on_close(self) -> None:
        try:
            self._finish_pulse()
        finally:
            self.client.close()

    def _set_outputs(self, levels: Mapping[int, bool]) -> None:
        mask = sum(1 << c for c in levels)
        value = sum(1 << c for c, on in levels.items() if on)
        assert self.input is not None
        self.client.send(self.input, {"tool_digital_output_mask": mask, "tool_digital_output": value})

    def _get_inputs(self) -> tuple[Mapping[int, bool], float]:
        values, stamp, _ = self._fresh()
        bits = int(values["actual_digital_input_bits"])
        return {c: bool(bits >> (TOOL_BIT + c) & 1) for c in self.valve.inputs}, stamp

    def identity(self) -> dict[str, Any]:
        return {**super().identity(), "connector": "UR tool connector", **self._link_identity()}
