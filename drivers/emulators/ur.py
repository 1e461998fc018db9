"""A Universal Robots UR5e controller on localhost: RTDE on one TCP port, URScript programs on another, a spring
plane under the tool and a pneumatic gripper on the tool connector.

What a client meets (`UrEmulator`):

- **RTDE** (UR's "Real-Time Data Exchange (RTDE) Guide"), default port 30004, any number of clients. Packages
  are big-endian: uint16 size (the 3-byte header included), uint8 type, payload. Served: ``V`` protocol version
  (1 and 2 accepted and kept for the connection; anything else answered 0), ``v`` controller version
  (5.15.0.121, a UR5e on PolyScope 5.15), ``O`` setup outputs (v2: float64 frequency, 1–500 Hz, then the comma
  separated names; v1: the names alone, sent at 500 Hz; several output recipes per connection in v2), ``I`` setup
  inputs, ``S`` start, ``P`` pause, ``U`` data packages both ways (v2: with the recipe id first; v1 output
  packages carry none) and ``M`` text messages from the client (accepted and ignored). A setup answers a recipe id
  and the comma separated types; a name the controller does not know is typed ``NOT_FOUND``, an input field that
  another connected client set up is ``IN_USE``, and such a recipe gets id 0 and is not usable (nor is a v2
  output recipe with a frequency outside 1–500 Hz). ``S`` succeeds when the connection has at least one usable
  recipe. Input data packages are applied as they arrive; one whose recipe id is not set up, or whose size does
  not match its recipe, is answered with an ``M`` error message (v2: length-prefixed message and source, then the
  level; v1: level then message) and otherwise ignored. Field names and types are UR's table (the RTDE guide's
  lists; the same table as ``data_package.cpp`` of UR's C++ client library), every output typed as there, with
  a modelled or plausible constant value; ``input_*_register_*`` are readable back as outputs.
- **Secondary client interface** (URScript manual, "Remote control via TCP/IP"), default port 30002: the
  client sends URScript text. A ``def``/``sec`` block is complete at its closing ``end`` (nested blocks
  counted); a line outside a block is a program of its own. A new program replaces the running one. The
  program whose first line starts with ``def ftgrasp_servo():`` is run as described below; a ``sec`` program
  (which runs beside the primary one on a real controller and may not move the arm) is recorded and ignored; any
  other program stops the running one and the arm decelerates to rest (runtime_state STOPPED). While the robot
  is not RUNNING with safety NORMAL no program starts. Nothing is sent back on this port (a real controller
  streams its primary/secondary robot-state packages there; they are not emulated).

The controller cycle is 500 Hz (the e-Series' real-time rate, RTDE guide). One thread does all of it: it sleeps
on the sockets until the next 2 ms deadline, steps the physics and the program, and sends every output package
that is due. Sockets are non-blocking with TCP_NODELAY; a package that does not fit a client's send buffer is
dropped whole (counted in `packages_dropped`), so a client that does not read never holds up the others.

**The ftgrasp servo program** (its register contract). Inputs: ``input_int_register_24`` the command (0 hold:
decelerate to rest and stay; 1 servo to the target), ``input_int_register_25`` the setpoint sequence number,
``input_int_register_26`` the watchdog in ms (0: 100 ms), ``input_double_register_24..29`` the target flange
pose p[x, y, z, rx, ry, rz] in the base frame with a zero TCP, ``input_double_register_30`` servoj's
lookahead_time (0.03–0.2 s, 0: 0.1 s), ``input_double_register_31`` servoj's gain (100–2000, 0: 300). Outputs:
``output_int_register_24`` the sequence number read in the last cycle, ``output_int_register_25`` the program
state: 0 not running, 1 holding, 2 servoing, 3 stopped by the watchdog (the arm decelerates, the program ends),
4 target unreachable (no IK solution within the joint limits; the arm holds, and the state stays 4 until the
command goes to 0). The watchdog runs in command 1: the sequence number unchanged for longer than the watchdog
(counted from the last change, or from the switch to command 1) ends the program with state 3. The program
stopped from outside (the pendant's Stop, another program, a protective or emergency stop) leaves state 0.

**Servo model.** The joint target is ``get_inverse_kin(target, qnear=actual_q)`` (`ur5e.inverse_kinematics`,
solved again when the target registers change). The joints follow it with a first-order lag of time constant
τ = lookahead_time · 300 / gain (the defaults give τ = 0.1 s; servoj's lookahead smooths, its gain stiffens),
q += (q_target − q)(1 − e^(−dt/τ)) every 2 ms, each joint's step capped at the UR5e datasheet's π rad/s times
``speed_scaling`` (the speed slider set through RTDE). Holding, and after any stop of the program, each joint's
speed ramps down at 4 rad/s² (stopj). A protective stop or an emergency stop halts the joints at once. A step
that would cross a joint limit (±2π) stops there with a protective stop.

**Wrench.** A plane (a point and its upward unit normal; optionally tilted about base x then y) under the tool;
the tool is a plate of probe points in the flange frame (default: the corners of a 40 mm square and its centre,
162.4 mm along flange z). Each probe below the plane by δ pushes with k·δ along the normal (default k = 2e4 N/m).
``actual_TCP_force`` is the wrench the surroundings exert on the tool, forces in N and torques in N·m about the
active TCP point, both in base-frame axes (as UR reports it), with the payload's weight removed: in free air it
is only the sensor noise (Gaussian, default σ 0.3 N and 0.01 N·m, well below the UR5e datasheet's F/T precision
of 3.5 N and 0.2 N·m). ``ft_raw_wrench`` is the same wrench in the same frame, with the payload's weight
(``payload`` kg at ``payload_cog`` in the flange frame, g = 9.81 m/s²) not removed. A contact force magnitude
above ``force_limit`` (default 150 N, UR's default Normal-mode force limit) while a program runs or the arm moves
is a protective stop: safety_mode 3, safety_status_bits bits 2 and 10, the arm halts, the program stops.

**Tool connector** (URScript manual's tool I/O; UR5e datasheet: 2 digital outputs, 2 digital inputs, 0/12/24 V).
``tool_digital_output_mask``/``tool_digital_output`` set the two outputs. A `PneumaticCylinder` (see
`drivers.emulators.cylinder`) hangs on them: single solenoid on output 0 (energised = close, the spring opens)
or, with ``valve="double"``, close on output 0 and open on output 1; 0.4 s for a full stroke either way; the
open reed switch on tool input 0, the closed one on tool input 1 (bits 16, 17 of actual_digital_input_bits).
With ``part_width`` set the jaws stop on the part mid-stroke: neither switch. The outputs drive the valve only
while the arm is powered and ``tool_voltage`` is not 0 (an emergency stop powers the arm off, the valve drops).

**Robot and safety state** (values as UR's RTDE guide and client library define them): robot_mode 7 RUNNING,
3 POWER_OFF; safety_mode 1 NORMAL, 3 PROTECTIVE_STOP, 7 ROBOT_EMERGENCY_STOP; safety_status_bits bit 0 normal,
2 protective stopped, 6 robot emergency stopped, 7 emergency stopped, 10 stopped due to safety; runtime_state
1 STOPPED, 2 PLAYING; robot_status_bits bit 0 power on, bit 1 program running. An emergency stop powers the arm
off (robot_mode 3), as an e-Series does; `reset` stands for releasing it, powering on and brakes off.

Default start: joints (0, −90°, 90°, −90°, −90°, 0), the flange at (−0.4919, −0.1333, 0.4879) m pointing
straight down (flange z along −base z); the tool plate 162.4 mm below the flange, the plane 20 mm below it
(z = 0.3055 m).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import selectors
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.emulators import ur5e
from drivers.emulators.base import (
    Parser,
    ThreadedEmulator,
    finite,
    non_negative,
    positive,
    profile_line,
    serve_until_stopped,
)
from drivers.emulators.cylinder import PneumaticCylinder, Position, ValveKind, Wiring
from drivers.emulators.sources import WrenchSource

Array = NDArray[np.float64]

CYCLE_S = 0.002
"""The e-Series controller cycle: 500 Hz (RTDE guide)."""
CONTROLLER_VERSION = (5, 15, 0, 121)
"""What ``v`` answers: major, minor, bugfix, build (a PolyScope 5.15 UR5e)."""

START_JOINTS = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
"""The default start joints: the flange 0.49 m in front of the base, 0.49 m up, pointing straight down."""
PLATE_DEPTH = 0.1624
"""Default probe plate depth along flange z (m)."""
DEFAULT_PROBES = tuple((x, y, PLATE_DEPTH) for x, y in
                       ((0.02, 0.02), (-0.02, 0.02), (-0.02, -0.02), (0.02, -0.02), (0.0, 0.0)))
"""The corners of a 40 mm square and its centre, in the flange frame (m)."""
GRAVITY = 9.81
STOP_DECELERATION = 4.0
"""Joint deceleration (rad/s²) when holding or after a program stops."""

# robot_mode, safety_mode, runtime_state (RTDE guide; UR client library's enums)
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_SYSTEM_EMERGENCY_STOP = 6
SAFETY_ROBOT_EMERGENCY_STOP = 7
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
# safety_status_bits
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE = 1 << 2
SAFETY_BIT_SYSTEM_ESTOP = 1 << 5
SAFETY_BIT_ROBOT_ESTOP = 1 << 6
SAFETY_BIT_ESTOP = 1 << 7
SAFETY_BIT_SAFETY_STOP = 1 << 10
# joint_mode (UR client library's JointMode)
JOINT_MODE_POWER_OFF = 239
JOINT_MODE_RUNNING = 253

# ftgrasp servo program registers and states
REG_COMMAND, REG_SEQ, REG_WATCHDOG = 24, 25, 26
REG_TARGET = 24  # input_double_register_24..29
REG_LOOKAHEAD, REG_GAIN = 30, 31
OUT_SEQ, OUT_STATE = 24, 25
STATE_NOT_RUNNING, STATE_HOLDING, STATE_SERVOING, STATE_WATCHDOG, STATE_UNREACHABLE = 0, 1, 2, 3, 4
SERVO_PROGRAM_LINE = "def ftgrasp_servo():"

MSG_ERROR, MSG_WARNING, MSG_INFO = 1, 2, 3  # RTDE text message levels

# --- UR's RTDE field table -----------------------------------------------------------------------------------
_STRUCT = {"DOUBLE": "d", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "BOOL": "?",
           "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}


def _input_table() -> dict[str, str]:
    t = {"speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
         "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
         "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
         "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
         "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
         "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
         "external_force_torque": "VECTOR6D",
         "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32"}
    t.update({f"input_bit_register_{i}": "BOOL" for i in range(64, 128)})
    t.update({f"input_int_register_{i}": "INT32" for i in range(48)})
    t.update({f"input_double_register_{i}": "DOUBLE" for i in range(48)})
    return t


_V6 = "VECTOR6D"
_OUTPUT_PLAIN: dict[str, str] = {
    "timestamp": "DOUBLE", "target_q": _V6, "target_qd": _V6, "target_qdd": _V6, "target_current": _V6,
    "target_moment": _V6, "actual_q": _V6, "actual_qd": _V6, "actual_current": _V6,
    "actual_current_window": _V6, "actual_current_as_torque": _V6, "joint_control_output": _V6,
    "actual_TCP_pose": _V6, "actual_TCP_speed": _V6, "actual_TCP_force": _V6, "target_TCP_pose": _V6,
    "target_TCP_speed": _V6, "tcp_offset": _V6, "actual_TCP_acceleration": _V6, "target_TCP_acceleration": _V6,
    "actual_digital_input_bits": "UINT64", "actual_configurable_digital_input_bits": "UINT64",
    "joint_temperatures": _V6, "actual_execution_time": "DOUBLE", "target_execution_time": "DOUBLE",
    "robot_mode": "INT32", "joint_mode": "VECTOR6INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE", "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE", "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE", "actual_joint_voltage": _V6, "actual_digital_output_bits": "UINT64",
    "actual_configurable_digital_output_bits": "UINT64", "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D", "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32", "analog_io_types": "UINT32", "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE", "standard_analog_output0": "DOUBLE", "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE", "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "actual_robot_energy_consumed": "DOUBLE", "actual_robot_braking_energy_dissipated": "DOUBLE",
    "encoder0_raw": "INT32", "encoder1_raw": "INT32", "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32", "euromap67_24V_voltage": "DOUBLE", "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32", "tool_analog_input_types": "UINT32", "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE", "tool_output_voltage": "INT32", "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE", "tool_output_mode": "UINT8", "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8", "tcp_force_scalar": "DOUBLE", "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE", "ft_raw_wrench": _V6, "wrench_calc_from_currents": _V6,
    "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": _V6, "script_control_line": "UINT32",
    "time_scale_source": "INT32", "target_gravity": "VECTOR3D", "target_base_acceleration": _V6,
    "control_step": "UINT64", "target_base_wrench": _V6,
}


def _output_table() -> dict[str, str]:
    t = dict(_OUTPUT_PLAIN)
    t.update({f"output_bit_register_{i}": "BOOL" for i in range(64, 128)})
    t.update({f"output_int_register_{i}": "INT32" for i in range(48)})
    t.update({f"output_double_register_{i}": "DOUBLE" for i in range(48)})
    # inputs the controller reports back
    t.update({name: typ for name, typ in _input_table().items() if name.startswith("input_")})
    return t


INPUT_TYPES: dict[str, str] = _input_table()
"""Every RTDE input field and its type (RTDE guide)."""
OUTPUT_TYPES: dict[str, str] = _output_table()
"""Every RTDE output field and its type (RTDE guide), the input registers included."""


def _packer(types: Sequence[str]) -> struct.Struct:
    return struct.Struct(">B" + "".join(_STRUCT[t] for t in types))


# --- connections -------------------------------------------------------------------------------------------
@dataclass
class _OutputRecipe:
    rid: int
    names: list[str]
    packer: struct.Struct
    frequency: float
    getters: list[Callable[[UrEmulator], tuple[Any, ...]]] = field(default_factory=list)
    phase: float = 1.0  # ≥ 1: due


@dataclass
class _InputRecipe:
    rid: int
    names: list[str]
    types: list[str]
    packer: struct.Struct


@dataclass
class _Conn:
    sock: socket.socket
    kind: str  # "rtde" or "script"
    rx: bytearray = field(default_factory=bytearray)
    tx: bytearray = field(default_factory=bytearray)
    protocol: int = 1
    outputs: dict[int, _OutputRecipe] = field(default_factory=dict)
    inputs: dict[int, _InputRecipe] = field(default_factory=dict)
    owned: set[str] = field(default_factory=set)
    started: bool = False
    next_id: int = 1
    dropped: int = 0
    depth: int = 0  # script: open blocks
    block: list[str] = field(default_factory=list)
    closed: bool = False


class UrEmulator(ThreadedEmulator):
    """A UR5e controller: RTDE server, URScript receiver, the spring plane and the tool valve (see the module).

    ``rtde_port`` / ``script_port`` 0 pick free ports; the bound ones are the attributes of the same names once
    `start` has run. ``surface_below`` is the plane's distance under the probe plate at the start pose (m),
    ``tilt_x``/``tilt_y`` its tilt about base x then y (rad), ``stiffness`` N/m per probe, ``force_limit`` N.
    ``tcp_offset`` the active TCP p[...] in the flange frame; ``payload`` kg at ``payload_cog`` (flange frame, m).
    ``force_noise``/``torque_noise`` the noise σ (N, N·m), ``seed`` the noise generator's seed. ``valve``
    ``"single"`` or ``"double"``, ``stroke_time`` s for a full stroke, ``part_width`` a part in the jaws (as a
    fraction of the stroke, 0–1 exclusive; None: empty jaws), ``tool_voltage`` 0, 12 or 24 V. ``send_buffer``
    the kernel send buffer of each client socket (bytes): what a client that does not read can fall behind
    before its packages are dropped.
    """

    def __init__(self, *, host: str = "127.0.0.1", rtde_port: int = 30004, script_port: int = 30002,
                 start_joints: Sequence[float] | None = None, surface_below: float = 0.020,
                 tilt_x: float = 0.0, tilt_y: float = 0.0, stiffness: float = 2e4, force_limit: float = 150.0,
                 probes: Sequence[Sequence[float]] = DEFAULT_PROBES,
                 tcp_offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 payload: float = 1.0, payload_cog: Sequence[float] = (0.0, 0.0, 0.06),
                 force_noise: float = 0.3, torque_noise: float = 0.01, seed: int | None = None,
                 valve: ValveKind = "single", stroke_time: float = 0.4, part_width: float | None = None,
                 tool_voltage: int = 24, send_buffer: int = 1 << 16, rest: Position = "closed",
                 source: WrenchSource | None = None) -> None:
        super().__init__()
        if tool_voltage not in (0, 12, 24):
            raise ValueError(f"tool_voltage is 0, 12 or 24 V, got {tool_voltage}")
        self.host = host
        self.send_buffer = send_buffer
        self.rtde_port = rtde_port
        self.script_port = script_port
        self._lock = threading.RLock()
        self._listeners: dict[socket.socket, str] = {}
        self._conns: dict[socket.socket, _Conn] = {}
        self._sel: selectors.BaseSelector | None = None
        self._requests: list[tuple[Callable[[], None], threading.Event]] = []
        self._rng = np.random.default_rng(seed)
        self.force_noise = force_noise
        self.torque_noise = torque_noise
        self.stiffness = stiffness
        self.force_limit = force_limit
        self.probes = np.array(probes, dtype=float).reshape(-1, 3)
        self._tcp = ur5e.pose_to_matrix(tcp_offset)
        self.tcp_offset = np.array(tcp_offset, dtype=float)
        self.payload = payload
        self.payload_cog = np.array(payload_cog, dtype=float)
        # the arm
        self._q = np.array(START_JOINTS if start_joints is None else start_joints, dtype=float)
        self._qd = np.zeros(6)
        self._q_target = self._q.copy()
        self._time = 0.0
        self._steps = 0
        # the plane: through the point surface_below under the lowest probe at the start pose
        t0 = ur5e.forward_kinematics(self._q)
        lowest = min(float((t0 @ np.append(p, 1.0))[2]) for p in self.probes)
        tilt = _rot_y(tilt_y) @ _rot_x(tilt_x)
        self.plane_normal = tilt @ np.array([0.0, 0.0, 1.0])
        self.plane_point = np.array([t0[0, 3], t0[1, 3], lowest - surface_below])
        # state
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.safety_status_bits = SAFETY_BIT_NORMAL
        self.runtime_state = RUNTIME_STOPPED
        self.speed_scaling = 1.0
        self._in_int = [0] * 48
        self._in_double = [0.0] * 48
        self._in_bits = 0  # 128 input bit registers
        self._out_int = [0] * 48
        self._out_double = [0.0] * 48
        self._out_bits = 0
        self._inputs: dict[str, Any] = {name: (0.0,) * 6 if typ == _V6 else 0 for name, typ in INPUT_TYPES.items()
                                        if not name.startswith("input_")}
        self._std_out = 0
        self._conf_out = 0
        self._tool_out = 0
        self._std_in = 0
        self._conf_in = 0
        self._tool_in_forced: int | None = None
        self.tool_voltage = tool_voltage
        self.tool_output_modes = (2, 2)  # sourcing (PNP), as the e-Series' default
        self.cylinder = PneumaticCylinder(stroke=0.02, full_stroke_time=stroke_time, valve=valve, rest=rest)
        self.source = source
        self.wiring = Wiring(output=0, close_output=0, open_output=1, open_input=0, closed_input=1,
                             pressure_input=None)
        if part_width is not None:
            self.cylinder.set_part(part_width * self.cylinder.stroke)
        # the program
        self.programs_received: list[str] = []
        self._pending_program: str | None = None
        self._servo_running = False
        self._last_seq: int | None = None
        self._seq_changed_at = 0.0
        self._prev_command = 0
        self._solved_target: tuple[float, ...] | None = None
        self._stall_until = 0.0
        self._forced_outputs: dict[str, tuple[Any, ...]] = {}
        self.packages_sent = 0
        self.packages_dropped = 0
        self._wrench = np.zeros(6)
        self._contact = np.zeros(6)
        self._gravity_wrench = np.zeros(6)
        self._update_kinematics()

    # --- lifecycle ---------------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return "UrEmulator"

    def _open(self) -> None:
        opened: list[socket.socket] = []
        try:
            for kind, port in (("rtde", self.rtde_port), ("script", self.script_port)):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                opened.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((self.host, port))
                except OSError as exc:
                    raise PortInUse(kind, port, exc) from exc
                s.listen(8)
                s.setblocking(False)
                self._listeners[s] = kind
                if kind == "rtde":
                    self.rtde_port = s.getsockname()[1]
                else:
                    self.script_port = s.getsockname()[1]
        except BaseException:
            for s in opened:
                s.close()
            self._listeners.clear()
            raise
        self._sel = selectors.DefaultSelector()
        for s in self._listeners:
            self._sel.register(s, selectors.EVENT_READ)

    def _close(self) -> None:
        with self._lock:
            for conn in list(self._conns.values()):
                self._drop(conn)
            for s in self._listeners:
                s.close()
            self._listeners.clear()
            if self._sel is not None:
                self._sel.close()
                self._sel = None

    def _run(self) -> None:
        sel = self._sel
        assert sel is not None
        next_t = time.monotonic() + CYCLE_S
        while not self._stop.is_set():
            timeout = next_t - time.monotonic()
            events = sel.select(timeout) if timeout > 0 else sel.select(0)
            with self._lock:
                for key, _ in events:
                    s: Any = key.fileobj
                    if s in self._listeners:
                        self._accept(s)
                    elif s in self._conns:
                        self._receive(self._conns[s])
                now = time.monotonic()
                if now < next_t:
                    continue
                cycles = int((now - next_t) / CYCLE_S) + 1
                next_t += cycles * CYCLE_S
                for _ in range(min(cycles, 25)):
                    self._step()
                if cycles > 25:
                    self._time += (cycles - 25) * CYCLE_S
                self._serve_requests()
                if now >= self._stall_until:
                    self._send_due(cycles)
                else:
                    for conn in self._conns.values():
                        self._flush(conn)

    def _serve_requests(self) -> None:
        while self._requests:
            fn, done = self._requests.pop(0)
            try:
                fn()
            finally:
                done.set()

    def _in_loop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the emulator's thread between two cycles (at once when the thread is not running)."""
        if self._thread is None or not self._thread.is_alive():
            with self._lock:
                fn()
            return
        done = threading.Event()
        with self._lock:
            self._requests.append((fn, done))
        done.wait(2.0)

    # --- sockets -------------------------------------------------------------------------------------------
    def _accept(self, listener: socket.socket) -> None:
        try:
            sock, _ = listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer)
        conn = _Conn(sock=sock, kind=self._listeners[listener])
        self._conns[sock] = conn
        assert self._sel is not None
        self._sel.register(sock, selectors.EVENT_READ)

    def _drop(self, conn: _Conn) -> None:
        if conn.closed:
            return
        conn.closed = True
        self._conns.pop(conn.sock, None)
        if self._sel is not None:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(conn.sock)
        with contextlib.suppress(OSError):
            conn.sock.close()

    def _receive(self, conn: _Conn) -> None:
        while True:
            try:
                data = conn.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop(conn)
                return
            if not data:
                self._drop(conn)
                return
            conn.rx += data
            if len(data) < 65536:
                break
        if conn.kind == "rtde":
            self._parse_rtde(conn)
        else:
            self._parse_script(conn)

    def _flush(self, conn: _Conn) -> None:
        if not conn.tx or conn.closed:
            return
        try:
            n = conn.sock.send(conn.tx)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(conn)
            return
        del conn.tx[:n]

    def _send(self, conn: _Conn, kind: int, payload: bytes, droppable: bool = False) -> bool:
        """Queue one package and try to send; a droppable one is dropped when the client's buffer is full."""
        if conn.closed:
            return False
        self._flush(conn)
        if droppable and conn.tx:
            conn.dropped += 1
            self.packages_dropped += 1
            return False
        conn.tx += struct.pack(">HB", len(payload) + 3, kind) + payload
        if len(conn.tx) > 1 << 20:  # a client that reads nothing for long: as a dead one
            self._drop(conn)
            return False
        self._flush(conn)
        return True

    # --- RTDE ----------------------------------------------------------------------------------------------
    def _parse_rtde(self, conn: _Conn) -> None:
        while len(conn.rx) >= 3 and not conn.closed:
            size, kind = struct.unpack_from(">HB", conn.rx)
            if size < 3:
                self._drop(conn)
                return
            if len(conn.rx) < size:
                return
            payload = bytes(conn.rx[3:size])
            del conn.rx[:size]
            self._package(conn, kind, payload)

    def _message(self, conn: _Conn, text: str, level: int = MSG_ERROR) -> None:
        msg = text.encode()[:255]
        source = b"RTDE"
        if conn.protocol >= 2:
            payload = bytes([len(msg)]) + msg + bytes([len(source)]) + source + bytes([level])
        else:
            payload = bytes([level]) + msg
        self._send(conn, ord("M"), payload)

    def _package(self, conn: _Conn, kind: int, payload: bytes) -> None:
        c = chr(kind)
        if c == "V":
            version = struct.unpack_from(">H", payload)[0] if len(payload) >= 2 else 0
            ok = version in (1, 2)
            if ok:
                conn.protocol = version
            self._send(conn, kind, bytes([int(ok)]))
        elif c == "v":
            self._send(conn, kind, struct.pack(">IIII", *CONTROLLER_VERSION))
        elif c == "O":
            self._setup_outputs(conn, payload)
        elif c == "I":
            self._setup_inputs(conn, payload)
        elif c == "S":
            ok = bool(conn.outputs or conn.inputs)
            conn.started = conn.started or ok
            for r in conn.outputs.values():
                r.phase = 1.0
            self._send(conn, kind, bytes([int(ok)]))
        elif c == "P":
            conn.started = False
            self._send(conn, kind, b"\x01")
        elif c == "U":
            self._input_package(conn, payload)
        elif c == "M":
            pass
        else:
            self._message(conn, f"unknown package type {kind}")

    def _names(self, raw: bytes) -> list[str]:
        # empty names (a trailing comma, as ur_rtde sends) are skipped, as the controller does
        return [n for n in (part.strip() for part in raw.decode("utf-8", "replace").split(",")) if n]

    def _setup_outputs(self, conn: _Conn, payload: bytes) -> None:
        if conn.protocol >= 2:
            if len(payload) < 8:
                self._send(conn, ord("O"), b"\x00")
                return
            frequency = struct.unpack_from(">d", payload)[0]
            names = self._names(payload[8:])
        else:
            frequency = 1.0 / CYCLE_S
            names = self._names(payload)
        types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
        usable = "NOT_FOUND" not in types and conn.next_id < 256
        if conn.protocol >= 2 and not 1.0 <= frequency <= 1.0 / CYCLE_S:
            usable = False
            self._message(conn, f"output frequency {frequency:g} Hz is outside 1-500 Hz")
        rid = 0
        if usable:
            if conn.protocol < 2:
                conn.outputs.clear()
            rid = conn.next_id
            conn.next_id += 1
            conn.outputs[rid] = _OutputRecipe(rid, names, _packer(types), frequency, [_getter(n) for n in names])
        text = ",".join(types).encode()
        self._send(conn, ord("O"), (bytes([rid]) + text) if conn.protocol >= 2 else text)

    def _setup_inputs(self, conn: _Conn, payload: bytes) -> None:
        names = self._names(payload)
        owners = {name for other in self._conns.values() if other is not conn for name in other.owned}
        types = ["IN_USE" if n in owners else INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
        usable = "NOT_FOUND" not in types and "IN_USE" not in types and conn.next_id < 256
        rid = 0
        if usable:
            rid = conn.next_id
            conn.next_id += 1
            conn.inputs[rid] = _InputRecipe(rid, names, types, _packer(types))
            conn.owned.update(names)
        self._send(conn, ord("I"), bytes([rid]) + ",".join(types).encode())

    def _input_package(self, conn: _Conn, payload: bytes) -> None:
        if not payload:
            return
        recipe = conn.inputs.get(payload[0])
        if recipe is None:
            self._message(conn, f"data package with input recipe id {payload[0]}, which is not set up")
            return
        if len(payload) != recipe.packer.size:
            self._message(conn, f"data package for input recipe {recipe.rid} has {len(payload)} bytes, "
                                f"the recipe {recipe.packer.size}")
            return
        values = recipe.packer.unpack(payload)[1:]
        i = 0
        for name, typ in zip(recipe.names, recipe.types, strict=True):
            n = 6 if typ == _V6 else 1
            value = values[i] if n == 1 else tuple(values[i:i + n])
            i += n
            self._apply_input(name, value)

    def _apply_input(self, name: str, value: Any) -> None:
        if name.startswith("input_int_register_"):
            self._in_int[int(name[19:])] = int(value)
        elif name.startswith("input_double_register_"):
            self._in_double[int(name[22:])] = float(value)
        elif name == "input_bit_registers0_to_31":
            self._in_bits = (self._in_bits & ~0xFFFFFFFF) | int(value)
        elif name == "input_bit_registers32_to_63":
            self._in_bits = (self._in_bits & ~(0xFFFFFFFF << 32)) | (int(value) << 32)
        elif name.startswith("input_bit_register_"):
            bit = 1 << int(name[19:])
            self._in_bits = (self._in_bits | bit) if value else (self._in_bits & ~bit)
        else:
            self._inputs[name] = value
            if name.startswith("standard_digital_output"):
                mask, val = self._inputs["standard_digital_output_mask"], self._inputs["standard_digital_output"]
                self._std_out = (self._std_out & ~mask) | (val & mask)
            elif name.startswith("configurable_digital_output"):
                mask = self._inputs["configurable_digital_output_mask"]
                val = self._inputs["configurable_digital_output"]
                self._conf_out = (self._conf_out & ~mask) | (val & mask)
            elif name.startswith("tool_digital_output"):
                mask = self._inputs["tool_digital_output_mask"] & 0x3
                val = self._inputs["tool_digital_output"]
                self._tool_out = (self._tool_out & ~mask) | (val & mask)
            elif name.startswith("speed_slider") and self._inputs["speed_slider_mask"] & 1:
                self.speed_scaling = min(1.0, max(0.0, float(self._inputs["speed_slider_fraction"])))

    def _send_due(self, cycles: int) -> None:
        values: dict[str, tuple[Any, ...]] = dict(self._forced_outputs)  # this cycle's values, forced ones first
        for conn in list(self._conns.values()):
            if conn.kind != "rtde":
                continue
            if not conn.started:
                self._flush(conn)
                continue
            for recipe in conn.outputs.values():
                recipe.phase += recipe.frequency * CYCLE_S * cycles
                if recipe.phase < 1.0 - 1e-9:
                    continue
                recipe.phase = min(recipe.phase - 1.0, 1.0)
                flat: list[Any] = [recipe.rid]
                for name, get in zip(recipe.names, recipe.getters, strict=True):
                    v = values.get(name)
                    if v is None:
                        v = values[name] = get(self)
                    flat.extend(v)
                packed = recipe.packer.pack(*flat)
                body = packed if conn.protocol >= 2 else packed[1:]
                if self._send(conn, ord("U"), body, droppable=True):
                    self.packages_sent += 1
            if not conn.outputs:
                self._flush(conn)

    # --- URScript ------------------------------------------------------------------------------------------
    def _parse_script(self, conn: _Conn) -> None:
        while b"\n" in conn.rx:
            raw, _, rest = bytes(conn.rx).partition(b"\n")
            conn.rx = bytearray(rest)
            line = raw.decode("utf-8", "replace").rstrip("\r")
            word = line.strip()
            if not word or word.startswith("#"):
                if conn.depth:
                    conn.block.append(line)
                continue
            head = word.split("(")[0].split()[0] if word.split() else ""
            opens = head in ("def", "sec", "if", "while", "for", "thread") and word.endswith(":")
            if conn.depth == 0 and not opens:
                self._program_received(line + "\n")
                continue
            conn.block.append(line)
            if opens:
                conn.depth += 1
            elif word == "end":
                conn.depth -= 1
                if conn.depth == 0:
                    self._program_received("\n".join(conn.block) + "\n")
                    conn.block = []

    def _program_received(self, text: str) -> None:
        self.programs_received.append(text)
        if text.lstrip().startswith("sec "):
            return
        self._pending_program = text

    # --- the controller cycle ------------------------------------------------------------------------------
    def _healthy(self) -> bool:
        return self.robot_mode == ROBOT_MODE_RUNNING and self.safety_mode == SAFETY_NORMAL

    def _end_program(self, state: int | None = STATE_NOT_RUNNING) -> None:
        self._servo_running = False
        self.runtime_state = RUNTIME_STOPPED
        if state is not None:
            self._out_int[OUT_STATE] = state

    def _start_pending(self) -> None:
        text, self._pending_program = self._pending_program, None
        if text is None:
            return
        if self._servo_running:
            self._end_program()
        if not self._healthy():
            return
        if text.lstrip().splitlines()[0].startswith(SERVO_PROGRAM_LINE):
            self._servo_running = True
            self.runtime_state = RUNTIME_PLAYING
            self._out_int[OUT_STATE] = STATE_HOLDING
            self._last_seq = None
            self._prev_command = 0
            self._solved_target = None
            self._q_target = self._q.copy()

    def _step(self) -> None:
        """One 2 ms controller cycle: program, motion, safety, tool, wrench."""
        self._time += CYCLE_S
        self._steps += 1
        self._start_pending()
        servo = self._servo_running and self._program_cycle()
        if servo:
            self._servo_motion()
        else:
            self._decelerate()
        self._update_kinematics()
        contact_force = float(np.linalg.norm(self._contact[:3]))
        moving = self._servo_running or bool(np.any(self._qd != 0.0))
        if moving and contact_force > self.force_limit and self.safety_mode == SAFETY_NORMAL:
            self._protective_stop()
        self._tool_step()

    def _program_cycle(self) -> bool:
        """The ftgrasp servo program's cycle; True when it servoes this cycle."""
        command, seq = self._in_int[REG_COMMAND], self._in_int[REG_SEQ]
        watchdog = (self._in_int[REG_WATCHDOG] if self._in_int[REG_WATCHDOG] > 0 else 100) / 1000.0
        if seq != self._last_seq:
            self._last_seq = seq
            self._seq_changed_at = self._time
        if command == 1 and self._prev_command != 1:
            self._seq_changed_at = self._time
        self._prev_command = command
        self._out_int[OUT_SEQ] = seq
        if command != 1:
            self._out_int[OUT_STATE] = STATE_HOLDING
            self._solved_target = None
            return False
        if self._time - self._seq_changed_at > watchdog + 1e-9:
            self._end_program(STATE_WATCHDOG)
            return False
        if self._out_int[OUT_STATE] == STATE_UNREACHABLE:
            return False
        target = tuple(self._in_double[REG_TARGET:REG_TARGET + 6])
        if target != self._solved_target:
            solution = ur5e.inverse_kinematics(ur5e.pose_to_matrix(target), self._q)
            if solution is None:
                self._out_int[OUT_STATE] = STATE_UNREACHABLE
                self._solved_target = None
                return False
            self._q_target = solution
            self._solved_target = target
        self._out_int[OUT_STATE] = STATE_SERVOING
        return True

    def _servo_motion(self) -> None:
        lookahead = self._in_double[REG_LOOKAHEAD] or 0.1
        gain = self._in_double[REG_GAIN] or 300.0
        lookahead = min(0.2, max(0.03, lookahead))
        gain = min(2000.0, max(100.0, gain))
        tau = max(CYCLE_S, lookahead * 300.0 / gain)
        step = (self._q_target - self._q) * (1.0 - math.exp(-CYCLE_S / tau))
        cap = ur5e.QD_MAX * self.speed_scaling * CYCLE_S
        step = np.clip(step, -cap, cap)
        self._move(step)

    def _decelerate(self) -> None:
        if not np.any(self._qd):
            self._q_target = self._q.copy()
            return
        dv = STOP_DECELERATION * CYCLE_S
        speed = np.abs(self._qd)
        qd = np.sign(self._qd) * np.maximum(speed - dv, 0.0)
        if self._move((self._qd + qd) * 0.5 * CYCLE_S):
            self._qd = qd
        self._q_target = self._q.copy()

    def _move(self, step: Array) -> bool:
        """Move the joints by ``step``; a step across a joint limit stops at the limit with a protective stop
        (False)."""
        q = self._q + step
        if not ur5e.within_limits(q):
            self._q = np.clip(q, ur5e.Q_MIN, ur5e.Q_MAX)
            self._protective_stop()
            return False
        self._qd = step / CYCLE_S
        self._q = q
        return True

    def _update_kinematics(self) -> None:
        fs = ur5e.frames(self._q)
        self._frames = fs
        flange = fs[-1]
        self._flange = flange
        self._tcp_pose = flange @ self._tcp
        rot, origin = flange[:3, :3], flange[:3, 3]
        tcp_point = self._tcp_pose[:3, 3]
        pts = origin + self.probes @ rot.T
        depth = (self.plane_point - pts) @ self.plane_normal  # > 0: below the plane
        push = self.stiffness * np.maximum(depth, 0.0)
        forces = push[:, None] * self.plane_normal[None, :]
        contact = np.empty(6)
        contact[:3] = forces.sum(axis=0)
        contact[3:] = np.cross(pts - tcp_point, forces).sum(axis=0)
        if self.source is not None:  # a given wrench at the flange, in the flange frame, in place of the plane
            w = np.asarray(self.source(self._time), dtype=float)
            f = rot @ w[:3]
            contact = np.concatenate([f, rot @ w[3:] + np.cross(origin - tcp_point, f)])
        self._contact = contact
        weight = np.array([0.0, 0.0, -self.payload * GRAVITY])
        cog = origin + rot @ self.payload_cog
        self._gravity_wrench = np.concatenate([weight, np.cross(cog - tcp_point, weight)])
        noise = np.concatenate([self._rng.normal(0.0, self.force_noise, 3),
                                self._rng.normal(0.0, self.torque_noise, 3)])
        self._wrench = contact + noise

    def _tool_step(self) -> None:
        powered = self.robot_mode != ROBOT_MODE_POWER_OFF and self.tool_voltage > 0
        outputs = self._tool_out if powered else 0
        self.wiring.drive(self.cylinder, lambda i: bool(outputs >> i & 1))
        self.cylinder.advance(CYCLE_S)

    def _tool_inputs(self) -> int:
        if self._tool_in_forced is not None:
            return self._tool_in_forced & 0x3
        levels = self.wiring.input_levels(self.cylinder)
        return sum(1 << i for i, on in levels.items() if on and 0 <= i < 2)

    # --- output values -------------------------------------------------------------------------------------
    def _robot_status_bits(self) -> int:
        power = self.robot_mode != ROBOT_MODE_POWER_OFF
        return int(power) | (int(self.runtime_state == RUNTIME_PLAYING) << 1)

    def _tcp_speed(self) -> Array:
        j = ur5e.jacobian(self._q, self._tcp_pose[:3, 3])
        out: Array = j @ self._qd
        return out

    # --- inspection and faults, for tests ---------------------------------------------------------------------
    def joints(self) -> Array:
        """The actual joints (rad)."""
        with self._lock:
            return self._q.copy()

    def flange_pose(self) -> Array:
        """The actual flange pose (4×4) in the base frame."""
        with self._lock:
            return self._flange.copy()

    def tcp_pose(self) -> Array:
        """The actual TCP pose p[x, y, z, rx, ry, rz] (what actual_TCP_pose reports)."""
        with self._lock:
            return ur5e.matrix_to_pose(self._tcp_pose)

    def contact_wrench(self) -> Array:
        """The noiseless contact wrench (base axes, about the TCP), N and N·m."""
        with self._lock:
            return self._contact.copy()

    def tool_outputs(self) -> tuple[bool, bool]:
        """The two tool digital outputs as the client set them."""
        with self._lock:
            return bool(self._tool_out & 1), bool(self._tool_out & 2)

    def tool_inputs(self) -> tuple[bool, bool]:
        """The two tool digital inputs (0: the open switch, 1: the closed switch, unless forced)."""
        with self._lock:
            bits = self._tool_inputs()
            return bool(bits & 1), bool(bits & 2)

    def set_tool_inputs(self, bits: int | None) -> None:
        """Force the two tool inputs to ``bits`` (bit 0 input 0, bit 1 input 1); None gives them back to the
        cylinder's reed switches."""
        with self._lock:
            self._tool_in_forced = None if bits is None else int(bits) & 0x3

    def force_output(self, name: str, value: Sequence[Any] | None) -> None:
        """Fault injection: send output field ``name`` as ``value`` (its values, flattened: a NaN pose, a register
        no program writes) in every data package from now on; None sends the true value again."""
        if name not in OUTPUT_TYPES:
            raise ValueError(f"no RTDE output {name!r}")
        with self._lock:
            if value is None:
                self._forced_outputs.pop(name, None)
            else:
                self._forced_outputs[name] = tuple(value)

    def set_part(self, width: float | None) -> None:
        """A part in the jaws, ``width`` a fraction (0–1 exclusive) of the stroke; None: empty jaws."""
        with self._lock:
            self.cylinder.set_part(None if width is None else width * self.cylinder.stroke)

    def set_digital_inputs(self, standard: int = 0, configurable: int = 0) -> None:
        """The standard and configurable digital inputs (8 bits each)."""
        with self._lock:
            self._std_in, self._conf_in = standard & 0xFF, configurable & 0xFF

    @property
    def program_state(self) -> int:
        """output_int_register_25: the servo program's state (0–4, see the module)."""
        with self._lock:
            return self._out_int[OUT_STATE]

    @property
    def program_running(self) -> bool:
        """True while the servo program runs (runtime_state PLAYING)."""
        with self._lock:
            return self._servo_running

    @property
    def time(self) -> float:
        """The controller's time (s since start), what ``timestamp`` reports."""
        with self._lock:
            return self._time

    def _protective_stop(self) -> None:
        self.safety_mode = SAFETY_PROTECTIVE_STOP
        self.safety_status_bits = SAFETY_BIT_PROTECTIVE | SAFETY_BIT_SAFETY_STOP
        self._halt()

    def _halt(self) -> None:
        self._qd = np.zeros(6)
        self._q_target = self._q.copy()
        self._pending_program = None
        if self._servo_running:
            self._end_program()

    def protective_stop(self) -> None:
        """A protective stop: safety_mode 3, the arm halts, the program stops."""
        with self._lock:
            self._protective_stop()

    def emergency_stop(self) -> None:
        """The robot's emergency stop button: safety_mode 7 (bits 6, 7, 10), the arm halts and powers off
        (robot_mode 3), the program stops, the tool loses its power."""
        with self._lock:
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.safety_status_bits = SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP | SAFETY_BIT_SAFETY_STOP
            self.robot_mode = ROBOT_MODE_POWER_OFF
            self._halt()

    def stop_program(self) -> None:
        """The pendant's Stop button: the program ends (state 0, runtime_state STOPPED), the arm decelerates."""
        with self._lock:
            self._pending_program = None
            self._end_program()

    def reset(self) -> None:
        """Clear the safety faults: NORMAL, powered on and RUNNING (an e-stop released, brakes off)."""
        with self._lock:
            self.safety_mode = SAFETY_NORMAL
            self.safety_status_bits = SAFETY_BIT_NORMAL
            self.robot_mode = ROBOT_MODE_RUNNING

    def drop_connections(self) -> None:
        """Close every client socket (RTDE and script) at once; the listeners stay open."""
        def drop_all() -> None:
            for conn in list(self._conns.values()):
                self._drop(conn)
        self._in_loop(drop_all)

    def stall(self, seconds: float) -> None:
        """Send no data packages for ``seconds``, the connections kept (control replies still go out)."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds

    def set_joints(self, q: Sequence[float]) -> None:
        """Put the arm at ``q`` (rad) at rest, the program's target there too."""
        with self._lock:
            self._q = np.array(q, dtype=float)
            self._qd = np.zeros(6)
            self._q_target = self._q.copy()
            self._solved_target = None
            self._update_kinematics()


class PortInUse(OSError):
    """A port the emulator cannot bind."""

    def __init__(self, kind: str, port: int, cause: OSError) -> None:
        super().__init__(cause.errno, f"port {port} is in use: {cause.strerror or cause}; pass "
                                      f"--{'rtde' if kind == 'rtde' else 'script'}-port")
        self.kind = kind
        self.port = port


def _rot_x(a: float) -> Array:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> Array:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_ZEROS: dict[str, tuple[Any, ...]] = {
    "DOUBLE": (0.0,), "UINT8": (0,), "UINT32": (0,), "UINT64": (0,), "INT32": (0,), "BOOL": (False,),
    "VECTOR3D": (0.0,) * 3, "VECTOR6D": (0.0,) * 6, "VECTOR6INT32": (0,) * 6, "VECTOR6UINT32": (0,) * 6,
}


def _powered(e: UrEmulator) -> bool:
    return e.robot_mode != ROBOT_MODE_POWER_OFF


def _digital_outputs(e: UrEmulator) -> int:
    return e._std_out | e._conf_out << 8 | e._tool_out << 16


def _digital_inputs(e: UrEmulator) -> int:
    return e._std_in | e._conf_in << 8 | e._tool_inputs() << 16


def _t(v: Array) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


_GETTERS: dict[str, Callable[[UrEmulator], tuple[Any, ...]]] = {
    "timestamp": lambda e: (e._time,),
    "control_step": lambda e: (e._steps,),
    "actual_q": lambda e: _t(e._q),
    "actual_qd": lambda e: _t(e._qd),
    "target_q": lambda e: _t(e._q_target),
    "target_qd": lambda e: _t(e._qd),
    "actual_TCP_pose": lambda e: _t(ur5e.matrix_to_pose(e._tcp_pose)),
    "target_TCP_pose": lambda e: _t(ur5e.matrix_to_pose(ur5e.forward_kinematics(e._q_target) @ e._tcp)),
    "actual_TCP_speed": lambda e: _t(e._tcp_speed()),
    "target_TCP_speed": lambda e: _t(e._tcp_speed()),
    "actual_TCP_force": lambda e: _t(e._wrench),
    "ft_raw_wrench": lambda e: _t(e._wrench + e._gravity_wrench),
    "wrench_calc_from_currents": lambda e: _t(e._contact),
    "tcp_force_scalar": lambda e: (float(np.linalg.norm(e._wrench[:3])),),
    "tcp_offset": lambda e: _t(e.tcp_offset),
    "payload": lambda e: (e.payload,),
    "payload_cog": lambda e: _t(e.payload_cog),
    "target_gravity": lambda e: (0.0, 0.0, -GRAVITY),
    "actual_tool_accelerometer": lambda e: _t(e._flange[:3, :3].T @ np.array([0.0, 0.0, GRAVITY])),
    "elbow_position": lambda e: _t(e._frames[2][:3, 3]),
    "actual_digital_input_bits": lambda e: (_digital_inputs(e),),
    "actual_configurable_digital_input_bits": lambda e: (e._conf_in,),
    "actual_digital_output_bits": lambda e: (_digital_outputs(e),),
    "actual_configurable_digital_output_bits": lambda e: (e._conf_out,),
    "robot_mode": lambda e: (e.robot_mode,),
    "safety_mode": lambda e: (e.safety_mode,),
    "safety_status": lambda e: (e.safety_mode,),
    "safety_status_bits": lambda e: (e.safety_status_bits,),
    "runtime_state": lambda e: (e.runtime_state,),
    "robot_status_bits": lambda e: (e._robot_status_bits(),),
    "joint_mode": lambda e: (JOINT_MODE_RUNNING if _powered(e) else JOINT_MODE_POWER_OFF,) * 6,
    "tool_mode": lambda e: (JOINT_MODE_RUNNING if _powered(e) else JOINT_MODE_POWER_OFF,),
    "speed_scaling": lambda e: (e.speed_scaling,),
    "target_speed_fraction": lambda e: (e.speed_scaling,),
    "joint_temperatures": lambda e: (31.5, 33.0, 32.5, 35.0, 36.0, 35.5),
    "actual_execution_time": lambda e: (0.35,),
    "target_execution_time": lambda e: (0.35,),
    "actual_main_voltage": lambda e: (48.2,),
    "actual_robot_voltage": lambda e: (48.0 if _powered(e) else 0.0,),
    "actual_robot_current": lambda e: (0.9 if _powered(e) else 0.0,),
    "actual_joint_voltage": lambda e: (47.8 if _powered(e) else 0.0,) * 6,
    "io_current": lambda e: (0.08,),
    "tool_output_voltage": lambda e: (e.tool_voltage if _powered(e) else 0,),
    "tool_output_current": lambda e: (0.05 * bin(e._tool_out).count("1") if _powered(e) else 0.0,),
    "tool_temperature": lambda e: (34.0,),
    "tool_digital_output0_mode": lambda e: (e.tool_output_modes[0],),
    "tool_digital_output1_mode": lambda e: (e.tool_output_modes[1],),
    "output_bit_registers0_to_31": lambda e: (e._out_bits & 0xFFFFFFFF,),
    "output_bit_registers32_to_63": lambda e: (e._out_bits >> 32 & 0xFFFFFFFF,),
    "input_bit_registers0_to_31": lambda e: (e._in_bits & 0xFFFFFFFF,),
    "input_bit_registers32_to_63": lambda e: (e._in_bits >> 32 & 0xFFFFFFFF,),
    "euromap67_24V_voltage": lambda e: (0.0,),
}


def _getter(name: str) -> Callable[[UrEmulator], tuple[Any, ...]]:
    """How to read output field ``name`` (flattened), resolved once when a recipe is set up: a state getter, a
    register (output or input, readable back as the controller allows), or a plausible constant."""
    getter = _GETTERS.get(name)
    if getter is not None:
        return getter
    for prefix, kind in (("output_int_register_", "_out_int"), ("output_double_register_", "_out_double"),
                         ("input_int_register_", "_in_int"), ("input_double_register_", "_in_double")):
        if name.startswith(prefix):
            return _register(kind, int(name[len(prefix):]))
    for prefix, kind in (("output_bit_register_", "_out_bits"), ("input_bit_register_", "_in_bits")):
        if name.startswith(prefix):
            return _bit_register(kind, int(name[len(prefix):]))
    constant = _ZEROS[OUTPUT_TYPES[name]]

    def get(e: UrEmulator) -> tuple[Any, ...]:
        return constant
    return get


def _register(kind: str, index: int) -> Callable[[UrEmulator], tuple[Any, ...]]:
    def get(e: UrEmulator) -> tuple[Any, ...]:
        return (getattr(e, kind)[index],)
    return get


def _bit_register(kind: str, bit: int) -> Callable[[UrEmulator], tuple[Any, ...]]:
    def get(e: UrEmulator) -> tuple[Any, ...]:
        return (bool(getattr(e, kind) >> bit & 1),)
    return get


# --- command line ------------------------------------------------------------------------------------------
def profile_lines(host: str, rtde_port: int, script_port: int, valve: ValveKind = "single") -> list[str]:
    """The ``drivers:`` section of a profile for the three UR drivers (`profile_line`'s form, one role a line):
    the arm with both ports, the sensor and the gripper with the RTDE port, the gripper wired as the emulated
    valve (single: output 0, rest closed; double: close 0, open 1; open switch on input 0, closed on 1)."""
    rtde = f"host: {host}, rtde_port: {rtde_port}"
    wiring = "valve: double, close_output: 0, open_output: 1" if valve == "double" else "output: 0"
    roles = (("arm", "ur-rtde", f"{rtde}, script_port: {script_port}"), ("ft", "ur-ft", rtde),
             ("gripper", "ur-tool-valve", f"{rtde}, {wiring}, open_input: 0, closed_input: 1"))
    lines = ["  drivers:"]
    for role, driver, options in roles:
        lines.append("    " + profile_line(role, driver, options).strip()[len("drivers: {"):-1])
    return lines


def _parser() -> argparse.ArgumentParser:
    ap = Parser(prog="ftgrasp emulate ur",
                description="a UR5e controller: RTDE and URScript on localhost, a spring plane under the tool, a "
                            "pneumatic gripper on the tool connector")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on")
    ap.add_argument("--rtde-port", type=int, default=30004, help="RTDE port (0: any free one)")
    ap.add_argument("--script-port", type=int, default=30002, help="secondary client (URScript) port")
    ap.add_argument("--surface-below", type=positive, default=20.0, metavar="MM",
                    help="the plane under the tool plate at the start pose, mm")
    ap.add_argument("--tilt-x", type=finite, default=0.0, metavar="DEG", help="the plane's tilt about base x")
    ap.add_argument("--tilt-y", type=finite, default=0.0, metavar="DEG", help="the plane's tilt about base y")
    ap.add_argument("--stiffness", type=positive, default=2e4, help="spring per probe point, N/m")
    ap.add_argument("--force-limit", type=positive, default=150.0, help="protective stop above this force, N")
    ap.add_argument("--valve", choices=["single", "double"], default="single", help="gripper valve")
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    ap.add_argument("--seed", type=int, help="noise seed")
    return ap


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr)


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """``ftgrasp emulate ur [--rtde-port 30004] [--script-port 30002] [--surface-below MM] [--for S] ...``"""
    a = _parser().parse_args(argv)
    emulator = UrEmulator(host=a.host, rtde_port=a.rtde_port, script_port=a.script_port,
                          surface_below=a.surface_below / 1000.0, tilt_x=math.radians(a.tilt_x),
                          tilt_y=math.radians(a.tilt_y), stiffness=a.stiffness, force_limit=a.force_limit,
                          seed=a.seed, valve=a.valve)
    fail = echo if echo is not print else _to_stderr
    try:
        emulator.start()
    except PortInUse as exc:
        fail(f"error: {exc.strerror}")
        return 2
    except OSError as exc:
        fail(f"error: cannot listen on {a.host}: {exc}")
        return 2
    stop = threading.Event()
    previous: Any = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    timer: threading.Timer | None = None
    if a.duration is not None:
        timer = threading.Timer(a.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        q = np.degrees(emulator.joints())
        z = emulator.plane_point[2]
        echo(f"UR5e emulator: RTDE on {a.host}:{emulator.rtde_port}, URScript on {a.host}:{emulator.script_port}; "
             f"joints ({', '.join(f'{x:.0f}' for x in q)}) deg, a spring plane at z = {z:.4f} m "
             f"({a.surface_below:g} mm under the tool), {a.valve} solenoid valve on tool output 0")
        echo("point a profile at it with:")
        for line in profile_lines(a.host, emulator.rtde_port, emulator.script_port, a.valve):
            echo(line)
        echo("Ctrl-C to stop")
        serve_until_stopped(emulator, stop=stop, label="UR emulator", poll_s=0.1)
    finally:
        if timer is not None:
            timer.cancel()
        emulator.stop()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


__all__ = ["INPUT_TYPES", "OUTPUT_TYPES", "START_JOINTS", "PortInUse", "UrEmulator", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
