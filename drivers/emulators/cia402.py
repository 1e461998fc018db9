"""Six CiA 402 servo drives of a PUMA 560 on a python-can bus, for tests and dry runs of the ``cia402-puma`` driver.

Each drive is a canopen `LocalNode` (SDO server, NMT slave, heartbeat producer, EMCY producer) with the object
dictionary of `drivers.emulators.cia402_od`; this module adds what canopen leaves to the application:

- PDOs as the object dictionary maps them (whatever the master wrote to 0x1400/0x1600/0x1800/0x1A00): a
  synchronous RPDO (transmission type 0-240) is applied at the next SYNC, an asynchronous one at once; a
  synchronous TPDO is sent on every n-th SYNC. PDOs run only in NMT operational. Mapping a PDO that is still
  valid, or an object that is not mappable, is refused with the SDO abort a drive would send.
- The CiA 402 state machine, driven by the controlword (transitions 2-12, 15, 16; 3+4 at once), with the quick
  stop option code 0x605A (0-4: end in switch on disabled, 5-8: stay in quick stop active).
- Cyclic synchronous position (0x6060 = 8; other modes are refused): on each SYNC in operation enabled the
  actual position follows the target with a first-order lag, actual += (target − actual)(1 − e^(−dt/τ)), dt the
  interpolation period 0x60C2 (28 ms unless the master sets it). |target − actual| above the following error
  window 0x6065 trips a fault (EMCY 0x8611, statusword bit 13). Quick stop holds the position where it is.
- NMT reset node / reset communication restore the object dictionary (communication area only for the latter),
  send the boot-up message and enter pre-operational. Leaving operational while enabled quick-stops the drive.
- Heartbeat consumer 0x1016: after the first heartbeat of the watched node, a gap longer than its time sends
  EMCY 0x8130 and faults a drive that is enabled (operation enabled or quick stop active). `lose_master_heartbeat`
  makes the drives stop hearing it, as when the controller hangs.

A ``plant`` (`JointPlant`: ``command(q, period_s)`` and ``joints()``, e.g. the PyBullet twin's servoed joints)
replaces the first-order lag: on each SYNC the targets of the drives in operation enabled (CSP) are handed to
it (a drive not enabled keeps its last target there), and every drive's actual position is the plant's measured
joint, so the drives report what the physics did.

Joints are converted with the driver's `JointScaling`, so `joints()` is in the driver's radians. The default
start pose `START_JOINTS` is (0, 45°, −180°, 0, −45°, 180°): the nominal pose QN with the wrist turned so that
the flange's z axis points straight down (QN's points forward, along base x). It is 45° from the wrist
singularity (q5 = 0), the wrist centre 0.60 m in front of the shoulder axis (far from the shoulder singularity)
and the elbow bent 93° from stretched, in configuration 'run'; the flange is at (0.596, −0.150, 0.658) m with
the orientation rot_x(180°).

Use python-can's ``virtual`` bus in one process (tests) or ``udp_multicast`` across processes (``run_cli``;
python-can needs ``msgpack`` for it).
"""

from __future__ import annotations

import functools
import math
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import canopen
import numpy as np
from canopen import SdoAbortedError
from numpy.typing import NDArray

from drivers.arm import puma560
from drivers.arm.cia402_protocol import CW_FAULT_RESET, MODE_CSP, SW_FOLLOWING_ERROR, DriveState, JointScaling
from drivers.can_link import connect_network, open_bus
from drivers.emulators.base import Parser, ThreadedEmulator, non_negative, point_profile, serve_until_stopped
from drivers.emulators.cia402_od import MAPPABLE, PDO_INVALID, build_drive_od

Array = NDArray[np.float64]
DEFAULT_UDP_GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
START_JOINTS: tuple[float, ...] = tuple(float(x) for x in np.radians([0.0, 45.0, -180.0, 0.0, -45.0, 180.0]))
ABORT_STATE, ABORT_RANGE = 0x0800_0022, 0x0609_0030  # SDO aborts: "present device state", "value range"
ABORT_NOT_MAPPABLE, ABORT_PDO_LENGTH = 0x0604_0041, 0x0604_0042
EMCY_FOLLOWING_ERROR, EMCY_HEARTBEAT = 0x8611, 0x8130
_POLL_S = 0.005  # how often the consumer thread looks at the heartbeats
S = DriveState
Entry = tuple[int, int, int]  # mapped (index, subindex, bits)


class JointPlant(Protocol):
    """What moves the joints when the emulated drives do not: ``command`` the six joint targets (rad, the
    driver's convention = `drivers.arm.puma560`'s) to reach over ``period_s``, ``joints`` the measured angles."""

    def command(self, q: Array, period_s: float) -> None: ...

    def joints(self) -> Array: ...


def _error_register(code: int) -> int:
    """0x1001 for an EMCY code: bit 0 generic plus the class bit (current, voltage, temperature, communication)."""
    bit = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(code >> 12, 0x80)
    return 0x01 | bit


class _Drive:
    """One emulated drive: its node and CiA 402 state. Changed only with the emulator's lock held."""

    def __init__(self, joint: int, node: Any, actual: float, window: int) -> None:
        self.joint, self.node = joint, node
        self.state = S.SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = 0
        self.actual = actual  # counts, unrounded: the physical joint
        self.target = round(actual)
        self.window = window
        self.dt = 0.028
        self.error_code = 0
        self.error_register = 0
        self.following_error = False
        self.stalled = False
        self.heartbeat_lost = False
        self.pdo_dirty = True
        self.rpdo_cobs: list[int] = []
        self.tpdos: list[tuple[int, int, list[Entry]]] = []  # (COB-ID, transmission type, entries)
        self.pending: dict[int, bytes] = {}
        self.consumer: tuple[int, float] | None = None  # (watched node id, s)
        self.consumer_last: float | None = None
        self.consumer_tripped = False

    @property
    def operational(self) -> bool:
        return bool(self.node.nmt.state == "OPERATIONAL")

    def u32(self, index: int, sub: int) -> int:
        value: int = struct.unpack("<I", self.node.get_data(index, sub))[0]
        return value

    def statusword(self) -> int:
        sw = self.state.bits | 0x0010 | 0x0200  # + voltage enabled, remote
        if self.state is S.OPERATION_ENABLED and self.mode == MODE_CSP:
            sw |= 0x1000  # drive follows the target
        if self.following_error:
            sw |= SW_FOLLOWING_ERROR
        return sw


class Cia402ArmEmulator(ThreadedEmulator):
    """Six CiA 402 drives of a PUMA 560 on one python-can bus (see the module docstring).

    ``bus_config`` is passed to ``can.Bus`` (e.g. ``{"interface": "virtual", "channel": "t1"}``); the conversion
    parameters are the driver's options of the same names. ``time_constant_s`` is the lag of the position loop,
    ``following_error_limit`` (rad at the joint) sets each drive's window 0x6065. Joints are numbered 1-6 in
    every method, as in the driver's messages.
    """

    def __init__(self, bus_config: Mapping[str, Any], node_ids: Sequence[int] = (1, 2, 3, 4, 5, 6), *,
                 counts_per_rev: int = 16384, gear_ratios: Sequence[float] = tuple(puma560.GEAR_RATIOS),
                 joint_offsets: Sequence[float] = (0.0,) * 6, directions: Sequence[int] = (1,) * 6,
                 start_joints: Sequence[float] = START_JOINTS, time_constant_s: float = 0.015,
                 following_error_limit: float = 0.05, quick_stop_option: int = 6,
                 plant: JointPlant | None = None) -> None:
        if len(node_ids) != 6 or len(set(node_ids)) != 6:
            raise ValueError(f"need six distinct node ids, got {list(node_ids)}")
        super().__init__()
        self.bus_config = dict(bus_config)
        self.node_ids = tuple(node_ids)
        self.scaling = JointScaling(counts_per_rev, tuple(gear_ratios), tuple(joint_offsets), tuple(directions))
        self.time_constant_s = time_constant_s
        self._start = self.scaling.to_counts_float(np.asarray(start_joints, dtype=np.float64))
        self._windows = [round(abs(c) * following_error_limit) for c in self.scaling.counts_per_rad]
        self.quick_stop_option = quick_stop_option
        self.plant = plant
        self._plant_target: Array | None = None  # counts (6,) last handed to the plant
        self.syncs = 0
        self.sync_gap_max_s = 0.0  # the longest time between two SYNCs heard (a starved or lossy bus shows here)
        self._last_sync: float | None = None
        self.drives: list[_Drive] = []
        self._routes: dict[int, tuple[_Drive, int, list[Entry]]] = {}  # RPDO COB-ID → (drive, type, entries)
        self._lock = threading.RLock()
        self._net: Any = None
        self._master_heartbeat_lost = False

    # --- what the drives are doing -------------------------------------------------------------------------
    def joints(self) -> Array:
        """Actual joint angles (6,) (rad), unrounded: where the arm is."""
        with self._lock:
            return self.scaling.to_joints(np.array([d.actual for d in self.drives]))

    def target_joints(self) -> Array:
        """The joint targets (6,) (rad) the drives last applied."""
        with self._lock:
            return self.scaling.to_joints(np.array([d.target for d in self.drives], dtype=np.float64))

    def counts(self) -> list[int]:
        """Position actual 0x6064 of each drive (counts), as the drives report it."""
        with self._lock:
            return [round(d.actual) for d in self.drives]

    def statuswords(self) -> list[int]:
        with self._lock:
            return [d.statusword() for d in self.drives]

    def states(self) -> list[DriveState]:
        with self._lock:
            return [d.state for d in self.drives]

    def modes(self) -> list[int]:
        """Modes of operation display 0x6061 of each drive (8 = CSP)."""
        with self._lock:
            return [d.mode for d in self.drives]

    def nmt_states(self) -> list[str]:
        return [str(d.node.nmt.state) for d in self.drives]

    # --- fault injection -----------------------------------------------------------------------------------
    def drive_fault(self, joint: int, code: int = 0x2310, emcy_length: int = 8) -> None:
        """Fault drive ``joint`` (1-6) with error code ``code`` (default 0x2310 overcurrent): fault state + EMCY
        (its first ``emcy_length`` bytes only, as drives that send short EMCYs do; CiA 301's is 8)."""
        with self._lock:
            d = self.drives[joint - 1]
            self._fault(d, code)
        self._emcy(d, code, d.error_register, emcy_length)

    def send_emcy(self, joint: int, code: int = 0x4210, length: int = 8) -> None:
        """Send an EMCY from drive ``joint`` without a fault (a warning, default 0x4210 drive temperature): the
        first ``length`` bytes (0-8) of CiA 301's 8 (error code u16, error register u8, five zero bytes)."""
        d = self.drives[joint - 1]
        self._emcy(d, code, _error_register(code), length)

    def _emcy(self, d: _Drive, code: int, register: int, length: int) -> None:
        if not 0 <= length <= 8:
            raise ValueError(f"an EMCY frame has 0-8 bytes, not {length}")
        if length == 8:
            d.node.emcy.send(code, register)
        else:
            frame = struct.pack("<HB", code, register) + bytes(5)
            self._net.send_message(0x80 + d.node.id, frame[:length])

    def lose_heartbeat(self, joint: int) -> None:
        """Stop drive ``joint``'s heartbeat (everything else keeps working), as with a flaky connector."""
        with self._lock:
            d = self.drives[joint - 1]
            d.heartbeat_lost = True
            d.node.nmt.stop_heartbeat()

    def restore_heartbeat(self, joint: int) -> None:
        """Start drive ``joint``'s heartbeat again at its 0x1017 period."""
        with self._lock:
            d = self.drives[joint - 1]
            d.heartbeat_lost = False
            d.node.nmt.start_heartbeat(struct.unpack("<H", d.node.get_data(0x1017, 0))[0])

    def lose_master_heartbeat(self, lost: bool = True) -> None:
        """Make every drive stop hearing the heartbeat it consumes (0x1016), as when the controller hangs or its
        frames are lost (or hear it again): each enabled drive faults with EMCY 0x8130 once its consumer time has
        passed since the last heartbeat it heard."""
        with self._lock:
            self._master_heartbeat_lost = lost

    def stall(self, joint: int, stalled: bool = True) -> None:
        """Make joint ``joint``'s actual position stop following its target (a blocked joint), or follow again."""
        with self._lock:
            self.drives[joint - 1].stalled = stalled

    # --- start and stop ------------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return "cia402-emulator"

    def _open(self) -> None:
        """Open the bus and boot the six drives (boot-up, pre-operational); `start` then watches heartbeats in a
        thread. `DriverError` when the bus does not open."""
        # the notifier cycle bounds how long stop() waits for the notifier thread
        net: Any = connect_network(canopen.Network(open_bus(self.bus_config, "CiA 402 emulator", hint=False)), 0.02)
        self._net = net
        self.drives = []
        for j, n in enumerate(self.node_ids):
            od = build_drive_od(n, serial=0x1000 + n, following_error_window=self._windows[j],
                                quick_stop_option=self.quick_stop_option)
            node: Any = canopen.LocalNode(n, od)
            net.add_node(node)
            d = _Drive(j, node, float(self._start[j]), self._windows[j])
            node.add_read_callback(functools.partial(self._on_read, d))
            node.add_write_callback(functools.partial(self._on_write, d))
            self.drives.append(d)
        net.subscribe(0, self._on_nmt)  # after the nodes' own NMT slaves, which set the state first
        net.subscribe(0x080, self._on_sync)
        for d in self.drives:
            d.node.nmt.send_command(0x81)  # power on: boot-up message
            d.node.nmt.send_command(0x80)  # then pre-operational (heartbeat from 0x1017, 0 = off)

    def _close(self) -> None:
        """Stop the heartbeats and close the bus."""
        net, self._net = self._net, None
        if net is not None:
            for d in self.drives:
                d.node.nmt.stop_heartbeat()
            net.disconnect()

    # --- object dictionary callbacks (notifier thread) -----------------------------------------------------
    def _on_read(self, d: _Drive, *, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            if index == 0x6041:
                return d.statusword()
            if index == 0x6064:
                return round(d.actual)
            if index == 0x6061:
                return d.mode
            if index == 0x603F:
                return d.error_code
            if index == 0x1001:
                return d.error_register
        return None

    def _on_write(self, d: _Drive, *, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self._lock:
            if index == 0x6040:
                self._controlword(d, struct.unpack("<H", data)[0])
            elif index == 0x607A:
                d.target = struct.unpack("<i", data)[0]
            elif index == 0x6060:
                mode = struct.unpack("<b", data)[0]
                if mode not in (0, MODE_CSP):
                    raise SdoAbortedError(ABORT_RANGE)
                d.mode = mode
            elif index == 0x6065:
                d.window = struct.unpack("<I", data)[0]
            elif index == 0x60C2 and subindex in (1, 2):
                value = data[0] if subindex == 1 else d.node.get_data(0x60C2, 1)[0]
                exponent = struct.unpack("<b", d.node.get_data(0x60C2, 2) if subindex == 1 else data)[0]
                d.dt = value * 10.0 ** exponent
            elif 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
                self._check_mapping(d, index, subindex, bytes(data))
                d.pdo_dirty = True
            elif 0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF:
                d.pdo_dirty = True
            elif index == 0x1016 and subindex == 1:
                self._set_consumer(d, struct.unpack("<I", data)[0])
            elif index == 0x1017 and d.heartbeat_lost:
                d.node.nmt.stop_heartbeat()  # the NMT slave has just restarted it

    def _check_mapping(self, d: _Drive, index: int, sub: int, data: bytes) -> None:
        """CiA 301: a mapping changes only while its PDO is invalid and (entries) while its count is 0."""
        if not d.u32(index - 0x200, 1) & PDO_INVALID:
            raise SdoAbortedError(ABORT_STATE)
        value = int.from_bytes(data, "little")
        if sub == 0:
            entries = [d.u32(index, k) for k in range(1, value + 1)] if value <= 8 else None
            if entries is None or sum(e & 0xFF for e in entries) > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
        elif d.node.get_data(index, 0)[0] != 0:
            raise SdoAbortedError(ABORT_STATE)
        elif value and MAPPABLE.get((value >> 16, (value >> 8) & 0xFF)) != value & 0xFF:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    def _set_consumer(self, d: _Drive, value: int) -> None:
        producer, ms = (value >> 16) & 0x7F, value & 0xFFFF
        d.consumer = (producer, ms / 1000.0) if producer and ms else None
        d.consumer_last, d.consumer_tripped = None, False
        if d.consumer is not None:
            self._net.subscribe(0x700 + producer, self._on_watched_heartbeat)

    # --- state machine -------------------------------------------------------------------------------------
    def _controlword(self, d: _Drive, cw: int) -> None:
        previous, d.controlword = d.controlword, cw
        s = d.state
        if s in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            if s is S.FAULT and cw & CW_FAULT_RESET and not previous & CW_FAULT_RESET:  # transition 15
                d.state, d.error_code, d.error_register, d.following_error = S.SWITCH_ON_DISABLED, 0, 0, False
                d.node.emcy.reset()
            return
        if cw & CW_FAULT_RESET or s is S.NOT_READY_TO_SWITCH_ON:
            return
        if not cw & 0x02:
            command = "disable voltage"
        elif not cw & 0x04:
            command = "quick stop"
        elif not cw & 0x01:
            command = "shutdown"
        else:
            command = "enable operation" if cw & 0x08 else "switch on"
        d.state = self._next_state(d, s, command)

    def _next_state(self, d: _Drive, s: DriveState, command: str) -> DriveState:
        enabled = (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
        if command == "disable voltage":
            return S.SWITCH_ON_DISABLED if s in enabled else s
        if command == "quick stop":
            if s is S.OPERATION_ENABLED:
                stay = 5 <= struct.unpack("<h", d.node.get_data(0x605A, 0))[0] <= 8
                return S.QUICK_STOP_ACTIVE if stay else S.SWITCH_ON_DISABLED
            return S.SWITCH_ON_DISABLED if s in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON) else s
        if command == "shutdown":
            return S.READY_TO_SWITCH_ON if s in (S.SWITCH_ON_DISABLED, S.SWITCHED_ON, S.OPERATION_ENABLED) else s
        if command == "switch on":
            return S.SWITCHED_ON if s in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED) else s
        if s in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.QUICK_STOP_ACTIVE):  # enable operation: 3+4, 4, 16
            return S.OPERATION_ENABLED
        return s

    def _fault(self, d: _Drive, code: int) -> None:
        d.state, d.error_code = S.FAULT, code  # the fault reaction (stop) is immediate here
        d.error_register = _error_register(code)

    # --- NMT, SYNC and PDOs (notifier thread) --------------------------------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2:
            return
        command, target = data[0], data[1]
        for d in self.drives:
            if target not in (0, d.node.id):
                continue
            with self._lock:
                if command in (0x81, 0x82):
                    keep = range(0x1000, 0x2000) if command == 0x82 else range(0x10000)
                    for index in [i for i in d.node.data_store if i in keep]:
                        del d.node.data_store[index]
                    d.consumer, d.pdo_dirty, d.pending = None, True, {}
                    if command == 0x81:  # the application restarts too: power stage off, faults cleared
                        d.state, d.mode, d.error_code, d.error_register = S.SWITCH_ON_DISABLED, 0, 0, 0
                        d.dt, d.window, d.following_error = 0.028, self._windows[d.joint], False
                elif command in (0x02, 0x80) and d.state is S.OPERATION_ENABLED:
                    d.state = S.QUICK_STOP_ACTIVE  # lost its master's PDOs while enabled: stop and hold
            if command in (0x81, 0x82):
                d.node.nmt.send_command(command)  # boot-up message
                d.node.nmt.send_command(0x80)  # pre-operational, heartbeat restarted from the fresh 0x1017
                if d.heartbeat_lost:
                    d.node.nmt.stop_heartbeat()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        frames: list[tuple[int, bytes]] = []
        emcys: list[_Drive] = []
        now = time.monotonic()
        with self._lock:
            if self._last_sync is not None:
                self.sync_gap_max_s = max(self.sync_gap_max_s, now - self._last_sync)
            self._last_sync = now
            self.syncs += 1
            measured = None if self.plant is None else self.scaling.to_counts_float(self.plant.joints())
            for d in self.drives:
                if measured is not None:
                    d.actual = float(measured[d.joint])  # the physical joint, whatever the drive's state
                if not d.operational:
                    continue
                if d.pdo_dirty:
                    self._refresh_pdos(d)
                for cob, payload in sorted(d.pending.items()):
                    route = self._routes.get(cob)
                    if route is not None:
                        self._apply(d, route[2], payload)
                d.pending.clear()
                if self._follow(d):
                    emcys.append(d)
                frames += [(cob, self._pack(d, entries)) for cob, every, entries in d.tpdos
                           if 1 <= every <= 240 and self.syncs % every == 0]
            if self.plant is not None and self.drives:
                self._command_plant()
        for cob, payload in frames:
            self._net.send_message(cob, payload)
        for d in emcys:
            d.node.emcy.send(d.error_code, d.error_register)

    def _command_plant(self) -> None:
        """Hand the plant the targets of the drives that follow them (the others hold their last); lock held."""
        assert self.plant is not None
        if self._plant_target is None:
            self._plant_target = self.scaling.to_counts_float(self.plant.joints())
        following = [d for d in self.drives if d.state is S.OPERATION_ENABLED and d.mode == MODE_CSP and not d.stalled]
        if not following:
            return
        for d in following:
            self._plant_target[d.joint] = float(d.target)
        self.plant.command(self.scaling.to_joints(self._plant_target), following[0].dt)

    def _follow(self, d: _Drive) -> bool:
        """One SYNC of the position loop; True when the following error window tripped a fault."""
        if d.state is not S.OPERATION_ENABLED or d.mode != MODE_CSP:
            return False
        if self.plant is None and not d.stalled:
            d.actual += (d.target - d.actual) * (1.0 - math.exp(-d.dt / self.time_constant_s))
        if abs(d.target - d.actual) > d.window:
            d.following_error = True
            self._fault(d, EMCY_FOLLOWING_ERROR)
            return True
        return False

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            route = self._routes.get(can_id)
            if route is None or not route[0].operational:
                return
            d, kind, entries = route
            if kind <= 240:
                d.pending[can_id] = bytes(data)
            else:
                self._apply(d, entries, bytes(data))

    def _apply(self, d: _Drive, entries: list[Entry], payload: bytes) -> None:
        if len(payload) * 8 < sum(bits for _, _, bits in entries):
            return  # too short: a drive would send EMCY 0x8210 and ignore it
        offset = 0
        for index, sub, bits in entries:
            d.node.set_data(index, sub, payload[offset:offset + bits // 8])
            offset += bits // 8

    def _pack(self, d: _Drive, entries: list[Entry]) -> bytes:
        return b"".join(d.node.get_data(index, sub)[:bits // 8] for index, sub, bits in entries)

    def _entries(self, d: _Drive, mapping: int) -> list[Entry]:
        count = d.node.get_data(mapping, 0)[0]
        return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in (d.u32(mapping, k) for k in range(1, count + 1))]

    def _refresh_pdos(self, d: _Drive) -> None:
        """Read the PDO setup back from the object dictionary (after the master changed it)."""
        for cob in d.rpdo_cobs:
            self._routes.pop(cob, None)
            self._net.unsubscribe(cob, self._on_rpdo)
        d.rpdo_cobs, d.tpdos = [], []
        od = d.node.object_dictionary
        for k in range(512):
            if 0x1400 + k in od:
                cob = d.u32(0x1400 + k, 1)
                if not cob & PDO_INVALID:
                    cob &= 0x7FF
                    self._routes[cob] = (d, d.node.get_data(0x1400 + k, 2)[0], self._entries(d, 0x1600 + k))
                    self._net.subscribe(cob, self._on_rpdo)
                    d.rpdo_cobs.append(cob)
            if 0x1800 + k in od:
                cob = d.u32(0x1800 + k, 1)
                if not cob & PDO_INVALID:
                    d.tpdos.append((cob & 0x7FF, d.node.get_data(0x1800 + k, 2)[0], self._entries(d, 0x1A00 + k)))
        d.pdo_dirty = False

    # --- heartbeat consumer --------------------------------------------------------------------------------
    def _on_watched_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = time.monotonic()
        with self._lock:
            if self._master_heartbeat_lost:
                return
            for d in self.drives:
                if d.consumer is not None and d.consumer[0] == can_id - 0x700:
                    d.consumer_last, d.consumer_tripped = now, False

    def _run(self) -> None:
        """The thread: watch the heartbeats the drives consume."""
        while not self._stop.wait(_POLL_S):
            now, tripped = time.monotonic(), []
            with self._lock:
                for d in self.drives:
                    if (d.consumer is None or d.consumer_last is None or d.consumer_tripped
                            or now - d.consumer_last <= d.consumer[1]):
                        continue
                    d.consumer_tripped = True
                    d.error_register |= _error_register(EMCY_HEARTBEAT)
                    if d.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
                        self._fault(d, EMCY_HEARTBEAT)
                    tripped.append(d)
            for d in tripped:
                d.node.emcy.send(EMCY_HEARTBEAT, d.error_register)


def run_cli(interface: str = "udp_multicast", channel: str = DEFAULT_UDP_GROUP,
            node_ids: Sequence[int] = (1, 2, 3, 4, 5, 6), *, echo: Callable[[str], None] = print,
            stop: threading.Event | None = None, **options: Any) -> None:
    """Run the six drives until Ctrl-C (or ``stop`` is set), after printing how to point a profile at them.

    For ``ftgrasp emulate cia402``; ``options`` are `Cia402ArmEmulator`'s keywords. Raises `DriverError` when the
    bus does not open or the emulator thread fails.
    """
    emulator = Cia402ArmEmulator({"interface": interface, "channel": channel}, node_ids, **options)
    stop = stop if stop is not None else threading.Event()
    with emulator:
        q = np.degrees(emulator.joints())
        echo(f"CiA 402 PUMA 560 emulator: six drives, nodes {list(node_ids)} on {interface} channel {channel}; "
             f"joints at ({', '.join(f'{x:.1f}' for x in q)}) deg")
        point_profile(echo, "arm", "cia402-puma", f"interface: {interface}, channel: {channel}, "
                      f"node_ids: {list(node_ids)}")
        serve_until_stopped(emulator, stop=stop, label="CiA 402 emulator")


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """``ftgrasp emulate arm [--interface udp_multicast] [--channel GROUP] [--for S]``"""

    ap = Parser(prog="ftgrasp emulate arm", description="six CiA 402 drives of a PUMA 560")
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface")
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP, help="python-can channel")
    ap.add_argument("--nodes", type=int, nargs=6, default=(1, 2, 3, 4, 5, 6), help="the six node ids")
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    a = ap.parse_args(argv)
    stop = threading.Event()
    if a.duration is not None:
        threading.Timer(a.duration, stop.set).start()
    run_cli(a.interface, a.channel, a.nodes, echo=echo, stop=stop)
    return 0
