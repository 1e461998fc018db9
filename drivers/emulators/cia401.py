"""A pneumatic gripper behind a CiA 401 digital I/O node on a python-can bus, for the ``cia401-valve`` driver.

The gripper model both I/O emulators wrap (`PneumaticCylinder`, `Wiring`, `CylinderRig`) is in
`drivers.emulators.cylinder` and importable from here; the Modbus one is in `drivers.emulators.modbus_io`.

The node is a canopen `LocalNode` serving the objects of `drivers.gripper.cia401_valve.object_dictionary`:
SDO, NMT (boot-up, then pre-operational), the producer heartbeat (0x1017), RPDO1 → outputs 0x6200 and inputs
0x6000 → TPDO1 with the mapping and transmission type found in 0x1400/0x1600/0x1800/0x1A00 (255/254: on
change and on the event timer, and once on entering operational; 1–240: every n-th SYNC; inhibit times are
ignored), CiA 401's output path from 0x6200 to the valve (the filter mask 0x6208 sub 1: an output whose bit is 0
keeps its value whatever is written; the change polarity 0x6202 sub 1: an output whose bit is 1 is driven
inverted; defaults 0xFF and 0x00), the analog input 0x6401 sub 1 (INTEGER16: the cylinder's opening through
``opening_scaling``, an `AnalogScaling`; mappable into TPDO1 after the input byte), the consumer heartbeat
(0x1016: monitoring starts at the first heartbeat heard) and the error behaviour (0x1029 sub 1: 0 → pre-operational,
1 → no change, 2 → stopped). On a communication fault — the consumer heartbeat times out, or `lose_bus` — the
outputs whose bit is set in 0x6206 take their value from 0x6207, and the valve follows. Use python-can's
``virtual`` bus inside one process (tests) or ``udp_multicast`` across processes
(``python -m drivers.emulators.cia401``; python-can needs ``msgpack``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import canopen

from drivers.can_link import connect_network, open_bus
from drivers.emulators.base import Parser, point_profile, positive, serve_until_stopped
from drivers.emulators.cylinder import AnalogScaling as AnalogScaling
from drivers.emulators.cylinder import CylinderRig as CylinderRig
from drivers.emulators.cylinder import PneumaticCylinder as PneumaticCylinder
from drivers.emulators.cylinder import Position as Position
from drivers.emulators.cylinder import ValveKind as ValveKind
from drivers.emulators.cylinder import Wiring as Wiring
from drivers.gripper.cia401_valve import object_dictionary

DEFAULT_UDP_GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
_TICK_S = 0.002


def _bits(levels: Mapping[int, bool]) -> int:
    return sum(1 << b for b, on in levels.items() if on and 0 <= b < 8)


# --- the CAN node --------------------------------------------------------------------------------------
class _NodeNetwork(canopen.Network):
    """A canopen network that goes deaf and mute while the emulated node is off the bus, and lets the
    emulator see every frame after canopen has handled it."""

    def __init__(self, bus: can.BusABC, emulator: Cia401ValveEmulator) -> None:
        super().__init__(bus)
        self._emulator = emulator

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        emulator = self._emulator
        if emulator.off_bus:
            return
        before = emulator.nmt_state
        super().notify(can_id, data, timestamp)
        emulator._after_frame(can_id, bytes(data), before)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self._emulator.off_bus:
            super().send_message(can_id, data, remote)


@dataclass
class _Monitor:
    """The consumer heartbeat being watched (0x1016 sub 1)."""

    node_id: int = 0
    timeout_s: float = 0.0
    last: float | None = None
    tripped: bool = False


@dataclass
class _Tpdo:
    """TPDO1's transmission bookkeeping."""

    last_sent: float = -math.inf
    last_inputs: bytes | None = None
    syncs: int = 0


class Cia401ValveEmulator(CylinderRig):
    """A CiA 401 node driving a `PneumaticCylinder`: ``Cia401ValveEmulator({"interface": "virtual",
    "channel": "g1"}, node_id=1)``.

    Fault injection: `set_part`, `stick_switch`, `lose_pressure`, `lose_bus`/`restore_bus` (the node drops off
    the bus and applies its error values), `lose_heartbeat`/`restore_heartbeat` (it stops its heartbeat and
    works on), `lose_power`/`restore_power` (all outputs off, the valve springs to rest; back with the volatile
    objects at their defaults). `start`/`stop` or ``with``.
    """

    def __init__(self, bus_config: Mapping[str, Any], node_id: int = 1, cylinder: PneumaticCylinder | None = None,
                 wiring: Wiring | None = None, *, vendor_id: int = 0x00F7_6A00, product_code: int = 0x0401_0808,
                 revision: int = 0x0001_0000, serial: int = 2718,
                 opening_scaling: AnalogScaling | None = None) -> None:
        super().__init__(cylinder, wiring)
        #: How the cylinder's opening shows on the analog input 0x6401 sub 1.
        self.opening_scaling = opening_scaling if opening_scaling is not None else AnalogScaling()
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id {node_id} out of range 1–127")
        self.bus_config = dict(bus_config)
        self.node_id = node_id
        self.comm_faults = 0
        self.fault_reason: str | None = None
        self.off_bus = False
        self._powered = True
        self._identity = {1: vendor_id, 2: product_code, 3: revision, 4: serial}
        self._outputs = 0  # power-on value: every output off
        self._heartbeat_lost = False
        self._monitor = _Monitor()
        self._tpdo = _Tpdo()
        self._node: Any = self._make_node()
        self._network: _NodeNetwork | None = None
        self.wiring.drive(self.cylinder, self._output)

    def _make_node(self) -> Any:
        """The canopen `LocalNode` (typed Any: several of canopen's methods carry no annotations)."""
        od = object_dictionary(self.node_id)
        for sub, value in self._identity.items():
            od[0x1018][sub].default = value  # type: ignore[index]
        node: Any = canopen.LocalNode(self.node_id, od)
        node.add_read_callback(self._on_read)
        node.add_write_callback(self._on_write)
        return node

    # --- public state --------------------------------------------------------------------------------
    @property
    def outputs(self) -> int:
        """The output byte at the terminals now (what drives the valve): 0x6200 sub 1 through the filter mask
        0x6208 and the polarity 0x6202, or the error values 0x6207 after a communication fault."""
        with self._lock:
            return self._outputs

    @property
    def inputs(self) -> int:
        """The input byte (0x6000 sub 1) now."""
        with self._lock:
            self._step()
            return self._input_byte()

    @property
    def analog(self) -> int:
        """The analog input (0x6401 sub 1, counts) now: the opening through `opening_scaling`."""
        with self._lock:
            self._step()
            return self.opening_scaling.counts_of(self.cylinder.opening)

    @property
    def nmt_state(self) -> str:
        """``"PRE-OPERATIONAL"``, ``"OPERATIONAL"``, ``"STOPPED"`` or ``"INITIALISING"``."""
        return str(self._node.nmt.state)

    def od_value(self, index: int, subindex: int = 0) -> int:
        """An unsigned object's value as the node holds it (e.g. 0x6206 sub 1)."""
        with self._lock:
            return int.from_bytes(self._node.get_data(index, subindex), "little")

    # --- fault injection -----------------------------------------------------------------------------
    def lose_bus(self) -> None:
        """Drop off the bus (a cut cable, bus-off): silent and deaf, and the outputs take their error values."""
        with self._lock:
            self.off_bus = True
            self._node.nmt.stop_heartbeat()
            self._communication_fault("bus lost")

    def restore_bus(self) -> None:
        """Back on the bus, in the NMT state the fault left (pre-operational by default), heartbeat running."""
        with self._lock:
            self.off_bus = False
            self._monitor.last, self._monitor.tripped = None, False
            self._restart_heartbeat()

    def lose_heartbeat(self) -> None:
        """Stop sending heartbeats (the node otherwise works on)."""
        with self._lock:
            self._heartbeat_lost = True
            self._node.nmt.stop_heartbeat()

    def restore_heartbeat(self) -> None:
        with self._lock:
            self._heartbeat_lost = False
            self._restart_heartbeat()

    def lose_power(self) -> None:
        """The module's supply fails: every output off (the valve follows its spring or holds), off the bus."""
        with self._lock:
            self._step()
            self.off_bus, self._powered = True, False
            self._node.nmt.stop_heartbeat()
            self._set_outputs(0)

    def restore_power(self) -> None:
        """The supply is back: the node boots with every object at its default (outputs off, no heartbeat,
        default PDOs and error values), sends its boot-up message and goes pre-operational."""
        with self._lock:
            self._node.data_store.clear()
            self._monitor, self._tpdo = _Monitor(), _Tpdo()
            self.off_bus, self._powered = False, True
            self._boot()

    # --- thread --------------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return f"cia401-node-{self.node_id}"

    def _open(self) -> None:
        """Open the bus and boot the node (`start` then runs it in a thread); `DriverError` if the bus won't open."""
        network = _NodeNetwork(open_bus(self.bus_config, "CiA 401 emulator", hint=False), self)
        network[self.node_id] = self._node
        # canopen's default notifier cycle (1 s) would make stop() wait up to a second
        self._network = connect_network(network, 0.05)
        self._boot()

    def _close(self) -> None:
        """Stop the heartbeat and close the bus."""
        network, self._network = self._network, None
        if network is not None:
            self._node.nmt.stop_heartbeat()
            network.disconnect()

    def _run(self) -> None:
        while not self._stop.wait(_TICK_S):
            self._tick()

    # --- the node's behaviour ------------------------------------------------------------------------
    def _boot(self) -> None:
        nmt = self._node.nmt
        nmt.send_command(0x81)  # reset node: state INITIALISING, boot-up message
        nmt.send_command(0x80)  # → PRE-OPERATIONAL; starts the heartbeat if 0x1017 is set

    def _output(self, bit: int) -> bool:
        return bool(self._outputs >> bit & 1)

    def _input_byte(self) -> int:
        return _bits(self.wiring.input_levels(self.cylinder))

    def _set_outputs(self, byte: int) -> None:
        self._step()
        self._outputs = byte & 0xFF
        self.wiring.drive(self.cylinder, self._output)

    def _write_outputs(self, written: int) -> None:
        """0x6200 written: outputs whose filter mask bit (0x6208) is 0 keep their value, the others take the one
        written, each driven inverted where its polarity bit (0x6202) is 1 (CiA 401's output path)."""
        polarity, mask = self._u(0x6202, 1), self._u(0x6208, 1)
        logical = ((self._outputs ^ polarity) & ~mask) | (written & mask)
        self._set_outputs((logical ^ polarity) & 0xFF)

    def _u(self, index: int, subindex: int) -> int:
        return int.from_bytes(self._node.get_data(index, subindex), "little")

    def _restart_heartbeat(self) -> None:
        if not (self.off_bus or self._heartbeat_lost):
            self._node.nmt.start_heartbeat(self._u(0x1017, 0))

    def _communication_fault(self, reason: str) -> None:
        """Outputs in 0x6206 take their 0x6207 value; the NMT state follows 0x1029 sub 1."""
        self.comm_faults += 1
        self.fault_reason = reason
        mode, value = self._u(0x6206, 1), self._u(0x6207, 1)
        self._set_outputs((self._outputs & ~mode) | (value & mode))
        behaviour = self._u(0x1029, 1)
        if behaviour == 0 and self.nmt_state == "OPERATIONAL":
            self._node.nmt.state = "PRE-OPERATIONAL"
        elif behaviour == 2:
            self._node.nmt.state = "STOPPED"

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            if (index, subindex) == (0x6000, 1):
                self._step()
                return self._input_byte()
            if (index, subindex) == (0x6200, 1):
                return self._outputs ^ self._u(0x6202, 1)  # the terminals' levels, as written (before polarity)
            if (index, subindex) == (0x6401, 1):
                self._step()
                return self.opening_scaling.counts_of(self.cylinder.opening)
            return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self._lock:
            if (index, subindex) == (0x6200, 1):
                self._write_outputs(data[0])
            elif index == 0x1017 and (self.off_bus or self._heartbeat_lost):
                self._node.nmt.stop_heartbeat()  # canopen has just started it
            elif (index, subindex) == (0x1016, 1):
                value = int.from_bytes(data, "little")
                self._monitor = _Monitor((value >> 16) & 0x7F, (value & 0xFFFF) / 1000)

    def _after_frame(self, can_id: int, data: bytes, state_before: str) -> None:
        with self._lock:
            state = self.nmt_state
            if can_id == 0 and state != state_before:
                self._node.nmt.update_heartbeat()
                if state == "OPERATIONAL" and self._tpdo_type() >= 254:
                    self._send_tpdo()  # event-driven inputs go out on entering operational
            elif state == "OPERATIONAL" and can_id == self._pdo_cob(0x1400):
                self._apply_rpdo(data)
            elif state == "OPERATIONAL" and can_id == 0x80:
                tt = self._tpdo_type()
                if 1 <= tt <= 240:
                    self._tpdo.syncs += 1
                    if self._tpdo.syncs % tt == 0:
                        self._send_tpdo()
            m = self._monitor
            if m.node_id and can_id == 0x700 + m.node_id:
                m.last, m.tripped = time.monotonic(), False

    def _pdo_cob(self, com_index: int) -> int | None:
        cob = self._u(com_index, 1)
        return None if cob & 0x8000_0000 else cob & 0x7FF

    def _tpdo_type(self) -> int:
        return self._u(0x1800, 2) if self._pdo_cob(0x1800) is not None else 0

    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        entries = []
        for sub in range(1, self._u(map_index, 0) + 1):
            value = self._u(map_index, sub)
            entries.append((value >> 16, (value >> 8) & 0xFF, value & 0xFF))
        return entries

    def _apply_rpdo(self, data: bytes) -> None:
        offset = 0
        for index, subindex, n_bits in self._mapping(0x1600):
            size = n_bits // 8
            if n_bits % 8 or offset + size > len(data):
                return  # a mapping this node does not support, or a short frame: ignored, as a node does
            self._node.set_data(index, subindex, data[offset:offset + size])
            offset += size

    def _send_tpdo(self) -> None:
        cob = self._pdo_cob(0x1800)
        if cob is None or self._network is None:
            return
        self._step()
        data = self._tpdo_data()
        self._network.send_message(cob, data)
        self._tpdo.last_sent, self._tpdo.last_inputs = time.monotonic(), data

    def _tpdo_data(self) -> bytes:
        """TPDO1's payload now, as mapped in 0x1A00 (call with the lock held)."""
        return b"".join(self._node.get_data(index, sub)[:n_bits // 8] for index, sub, n_bits in self._mapping(0x1A00))

    def _tick(self) -> None:
        with self._lock:
            self._step()
            if self.off_bus or not self._powered:  # off the bus the node has already faulted; unpowered it is dead
                return
            now = time.monotonic()
            m = self._monitor
            if m.timeout_s > 0 and m.last is not None and not m.tripped and now - m.last > m.timeout_s:
                m.tripped = True
                self._communication_fault(f"heartbeat of node {m.node_id} lost")
            if self.nmt_state != "OPERATIONAL" or self._tpdo_type() < 254:
                return
            timer_s = self._u(0x1800, 5) / 1000
            due = timer_s > 0 and now - self._tpdo.last_sent >= timer_s
            if due or self._tpdo_data() != self._tpdo.last_inputs:
                self._send_tpdo()


def run_cli(interface: str = "udp_multicast", channel: str = DEFAULT_UDP_GROUP, node_id: int = 1,
            valve: ValveKind = "single", rest: Position = "closed", part_mm: float | None = None, *,
            echo: Callable[[str], None] = print, stop: threading.Event | None = None) -> None:
    """Run a CiA 401 gripper node until Ctrl-C (or ``stop`` is set), after printing how to point a profile at it.

    The wiring is the `Wiring` default: solenoid(s) on outputs 0 (and 1), open switch on input 0, closed on 1,
    pressure on 2. Raises `DriverError` when the bus does not open or the node's thread fails.
    """
    cylinder = PneumaticCylinder(valve=valve, rest=rest)
    emulator = Cia401ValveEmulator({"interface": interface, "channel": channel}, node_id, cylinder)
    stop = stop if stop is not None else threading.Event()
    with emulator:
        if part_mm is not None:
            emulator.set_part(part_mm / 1000)
        echo(f"CiA 401 gripper node {node_id} on {interface} channel {channel}: {valve}-solenoid valve"
             + (f" (rest {rest})" if valve == "single" else "") + ", 80 mm stroke in 0.2 s"
             + (f", a {part_mm:g} mm part between the fingers" if part_mm is not None else ""))
        outputs = "output: 0" if valve == "single" else "close_output: 0, open_output: 1"
        point_profile(echo, "gripper", "cia401-valve", f"interface: {interface}, channel: {channel}, "
                      f"node_id: {node_id}, valve: {valve}, {outputs}, open_input: 0, closed_input: 1, "
                      "pressure_input: 2")
        serve_until_stopped(emulator, stop=stop, label="CiA 401 emulator")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.emulators.cia401 [--channel GROUP] [--node-id 1] [--valve double] [--part-mm 40]``"""
    ap = Parser(prog="python -m drivers.emulators.cia401", description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP)
    ap.add_argument("--node-id", type=int, default=1)
    ap.add_argument("--valve", choices=["single", "double"], default="single")
    ap.add_argument("--rest", choices=["closed", "open"], default="closed")
    ap.add_argument("--part-mm", type=positive, help="put a part this wide between the fingers")
    a = ap.parse_args(argv)
    run_cli(a.interface, a.channel, a.node_id, a.valve, a.rest, a.part_mm)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
