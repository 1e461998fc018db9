"""Commissioning of the ``cia402-puma`` driver's six CiA 402 servo drives (canopen on python-can): everything the
driver does to them outside its cyclic loop (`drivers.arm.cia402`), and the PDO1 exchange that loop runs on.

Configure (`Cia402Drives.configure`): open the bus; per node (never broadcast: other devices, e.g. a gripper's I/O
node, share the bus) NMT reset communication and wait for the boot-up (no boot-up within ``sdo_timeout_s`` names
the node and what to check); check the device type 0x1000 (profile 402); read the identity 0x1018; set the
heartbeat producer 0x1017 and, with ``master_node_id``, the consumer 0x1016:01 so that each drive stops on its
own when this process stops sending its heartbeat; map RPDO1/TPDO1 (synchronous, transmission type 1) and
disable PDOs 2-4; set the interpolation period 0x60C2 to ``sync_period`` when the drive has it; start this
controller's heartbeat; NMT start, and wait for one heartbeat of each drive in the operational state.

Activate (`Cia402Drives.enable`): 0x6060 = 8 (checked through 0x6061), then walk every drive's state machine in
lock step, one SYNC per step at the loop period: switch on disabled → ready to switch on → switched on →
operation enabled, sending the drive's own actual position as its target in every frame, so that nothing moves
when the power stage comes on. A drive in fault is reset (controlword bit 7 edge) only with ``fault_reset:
true``; otherwise activate stops with the drive's error code.

Deactivate (`Cia402Drives.disable`) chooses **quick stop, then switch on disabled** (controlword 0x0002, then
0x0000), not "switched on": the quick stop stops motion at the drive whatever the target stream does (one path for
a normal stop and a fault), and switch on disabled takes the power stage off, so the joints' holding brakes hold
the arm (the drive's brake control must close the brake before it drops the torque: joints 2 and 3 carry
gravity). Activate then always starts from switch on disabled (or fault). "Switched on" would save one step at
the next activate, at the price of a live power stage while nothing is commanded.

Close (`Cia402Drives.close`): disable the heartbeat consumers (so the drives do not fault when this process stops
its heartbeat), NMT pre-operational (PDOs stop, SDO stays reachable for a commissioning tool), stop the
heartbeat, shut the bus.

Process data (`Cia402Drives.exchange`): RPDO1 (controlword 0x6040 u16 + target position 0x607A i32) to each drive,
then one SYNC; the drives answer with TPDO1 (statusword 0x6041 u16 + position actual 0x6064 i32). What the
notifier thread receives (TPDOs, heartbeats, EMCYs) is kept for `Cia402Drives.snapshot`. This module knows
nothing of kinematics, joint angles or the loop's fault checks.
"""

from __future__ import annotations

import functools
import logging
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

import can
import canopen
import numpy as np
from numpy.typing import NDArray

from drivers.arm.cia402_protocol import (
    ABSENT,
    COB_EMCY,
    COB_HEARTBEAT,
    COB_RPDO1,
    COB_SYNC,
    COB_TPDO1,
    CW_DISABLE_VOLTAGE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    DEVICE_PROFILE_402,
    FAULTED,
    MODE_CSP,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_START,
    NMT_STATES,
    PDO1,
    PDO_INVALID,
    PDO_NO_RTR,
    RPDO1_MAP,
    SYNCHRONOUS,
    TOWARD_ENABLED,
    TPDO1_MAP,
    DriveState,
    describe_emcy,
)
from drivers.can_link import bus_config, connect_network, open_bus
from ftgrasp.errors import DeviceTimeout, DriverError

log = logging.getLogger(__name__)

MISSED_TPDO_LIMIT = 3  # SYNCs without a drive's TPDO before it is a fault


class CommissioningOptions(Protocol):
    """The driver options commissioning reads; `drivers.arm.cia402.Cia402PumaArmOptions` documents each."""

    @property
    def interface(self) -> str: ...

    @property
    def channel(self) -> str | int: ...

    @property
    def bitrate(self) -> int | None: ...

    @property
    def node_ids(self) -> tuple[int, ...]: ...

    @property
    def heartbeat_period_s(self) -> float: ...

    @property
    def heartbeat_timeout_s(self) -> float: ...

    @property
    def master_node_id(self) -> int | None: ...

    @property
    def sdo_timeout_s(self) -> float: ...

    @property
    def pdo_timeout_s(self) -> float: ...

    @property
    def enable_timeout_s(self) -> float: ...

    @property
    def fault_reset(self) -> bool: ...


@dataclass(frozen=True)
class Snapshot:
    """What the drives last reported, copied at one instant (host time ``now``, s, monotonic).

    ``status`` and ``counts`` are the statuswords and position actuals of the latest TPDO1s, received at
    ``stamp``; ``sync`` counts the SYNCs sent and ``seen[j]`` is the SYNC drive j last answered. ``emcy`` holds
    (joint index, code, error register) of the EMCYs since `Cia402Drives.enable`, newest last; ``heartbeat_at``
    the host time of each drive's last heartbeat and ``nmt_state`` the NMT state it announced (None before one).
    """

    now: float
    status: list[int]
    counts: NDArray[np.int64]
    stamp: float
    sync: int
    seen: list[int]
    emcy: list[tuple[int, int, int]]
    heartbeat_at: list[float | None]
    nmt_state: list[int | None]


class Cia402Drives:
    """The six drives of the arm on their canopen network: commissioning (see the module docstring) and the PDO1
    exchange it leaves running.

    ``sync_period`` (s) goes to 0x60C2 and paces the state machine walk; ``name`` starts every message. Joints
    are indexed 0-5 here; `who` names one as the messages do ("joint 1 (node 1)"). Raises `DriverError`, or
    `DeviceTimeout` for a drive that does not answer, with what to check.
    """

    def __init__(self, opts: CommissioningOptions, name: str, sync_period: float) -> None:
        self.opts, self.name, self.sync_period = opts, name, sync_period
        #: Per drive, from configure: joint, node, device type 0x1000 and identity 0x1018 (None where absent).
        self.identity: list[dict[str, Any]] = []
        self._net: Any = None  # canopen.Network
        self._nodes: list[Any] = []  # canopen.RemoteNode per joint
        self._master_heartbeat: Any = None
        self._cond = threading.Condition()
        self._sync_seq = 0
        self._tpdo_seq = [0] * 6
        self._status = [0] * 6
        self._counts = np.zeros(6, dtype=np.int64)
        self._stamp = 0.0
        self._heartbeat_at: list[float | None] = [None] * 6
        self._nmt_state: list[int | None] = [None] * 6
        self._emcy: list[tuple[int, int, int]] = []  # (joint index, code, error register), newest last

    @property
    def connected(self) -> bool:
        """True from `configure` opening the bus until `close`."""
        return self._net is not None

    def who(self, j: int) -> str:
        return f"joint {j + 1} (node {self.opts.node_ids[j]})"

    # --- configure, enable, disable, close -----------------------------------------------------------------
    def configure(self) -> None:
        """Commission the six drives and check that each answers a SYNC; after a failure everything is closed."""
        self._open_network()
        self.identity = []
        try:
            self._reset_and_boot()
            for j in range(6):
                self._identify(j)
                self._setup_heartbeat(j)
                self._map_pdos(j)
                self._set_interpolation_period(j)
            self._start_master_heartbeat()
            for j in range(6):
                self._nmt(j, NMT_START)
            self._wait_operational()
            self.exchange(None)
            self.raise_if_silent()
        except BaseException:
            self.close()
            raise

    def enable(self) -> None:
        """CSP, then every drive walked to operation enabled, holding its position; forgets the EMCYs received."""
        for j in range(6):
            self._sdo_write(j, 0x6060, 0, "b", MODE_CSP, "modes of operation")
        for j in range(6):
            mode = self._sdo_read(j, 0x6061, 0, "b", "modes of operation display")
            if mode != MODE_CSP:
                raise DriverError(f"{self.name}: {self.who(j)} reports mode {mode} after 0x6060 = 8: it does not "
                                  "support cyclic synchronous position; enable CSP in the drive's setup")
        with self._cond:
            self._emcy.clear()
        self._walk(lambda s: s is DriveState.OPERATION_ENABLED, "operation enabled", toward_enabled=True)

    def disable(self) -> None:
        """Quick stop, then switch on disabled (the module docstring says why); nothing once closed."""
        if self._net is None:
            return
        self._walk(lambda s: s in (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED, *FAULTED),
                   "quick stop", command=CW_QUICK_STOP)
        self._walk(lambda s: s in (DriveState.SWITCH_ON_DISABLED, *FAULTED), "switch on disabled",
                   command=CW_DISABLE_VOLTAGE)

    def close(self) -> None:
        """Leave the drives pre-operational, not watching this controller, and shut the bus; safe to call twice."""
        net, self._net = self._net, None
        if net is None:
            return
        try:
            if self.opts.master_node_id is not None and self._master_heartbeat is not None:
                failed: list[str] = []
                said = ""
                for node in self._nodes:  # stop watching us before we stop the heartbeat
                    try:
                        node.sdo.download(0x1016, 1, struct.pack("<I", 0))
                    except Exception as exc:  # a dead drive must not stop the others' cleanup
                        failed.append(str(node.id) if str(exc) == said else f"{node.id} ({exc})")
                        said = str(exc)
                if failed:
                    log.warning("%s: could not disable the heartbeat consumer of node%s %s", self.name,
                                "s" if len(failed) > 1 else "", ", ".join(failed))
            for n in self.opts.node_ids:
                net.send_message(0, bytes([NMT_PRE_OPERATIONAL, n]))
        except Exception as exc:
            log.warning("%s: closing: %s", self.name, exc)
        finally:
            if self._master_heartbeat is not None:
                self._master_heartbeat.stop()
                self._master_heartbeat = None
            try:
                net.disconnect()
            except Exception as exc:
                log.warning("%s: closing the bus: %s", self.name, exc)

    # --- process data --------------------------------------------------------------------------------------
    def exchange(self, controlwords: Sequence[int] | None, targets: NDArray[np.int64] | None = None, *,
                 wait: bool = True) -> bool:
        """Send each drive its RPDO1, ``controlwords[j]`` and ``targets[j]`` (counts; None: the drive's actual
        position, so that it holds), unless ``controlwords`` is None; then one SYNC.

        With ``wait``, wait up to ``pdo_timeout_s`` for all six TPDOs answering it; True when they all came.
        """
        net = self._net
        try:
            if controlwords is not None:
                if targets is None:
                    with self._cond:
                        targets = self._counts.copy()
                for j, node in enumerate(self.opts.node_ids):
                    net.send_message(COB_RPDO1 + node, PDO1.pack(controlwords[j], int(targets[j])))
            with self._cond:
                self._sync_seq += 1
            net.send_message(COB_SYNC, b"")
        except (can.CanError, OSError) as exc:  # bus-off, a full transmit queue, an unplugged adapter
            raise DriverError(f"{self.name}: CAN send failed on {self.opts.interface}:{self.opts.channel}: {exc}; "
                              "check the cable, the 120 Ω termination and the bitrate") from exc
        return self.wait_tpdos(self.opts.pdo_timeout_s) if wait else True

    def wait_tpdos(self, timeout: float) -> bool:
        """Wait up to ``timeout`` (s) for every drive's TPDO answering the last SYNC; True when they all came."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while min(self._tpdo_seq) < self._sync_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._cond.wait(remaining)
        return True

    def snapshot(self) -> Snapshot:
        """Everything the drives last reported, copied under one lock (see `Snapshot`)."""
        with self._cond:
            return Snapshot(time.monotonic(), list(self._status), self._counts.copy(), self._stamp, self._sync_seq,
                            list(self._tpdo_seq), list(self._emcy), list(self._heartbeat_at),
                            list(self._nmt_state))

    def raise_if_silent(self, stale_only: bool = False) -> None:
        """`DeviceTimeout` naming the drives that did not answer the last SYNC (``stale_only``: the last
        `MISSED_TPDO_LIMIT` SYNCs)."""
        behind = MISSED_TPDO_LIMIT if stale_only else 1
        silent = [j for j in range(6) if self._sync_seq - self._tpdo_seq[j] >= behind]
        if silent:
            raise DeviceTimeout(f"{self.name}: no TPDO1 after SYNC from {', '.join(self.who(j) for j in silent)}; "
                                "check the drive's PDO mapping (0x1A00) and that it is operational")

    def _on_tpdo(self, j: int, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < PDO1.size:
            return
        statusword, position = PDO1.unpack_from(data)
        with self._cond:
            self._status[j] = statusword
            self._counts[j] = position
            self._stamp = time.monotonic()
            self._tpdo_seq[j] = self._sync_seq
            if min(self._tpdo_seq) == self._sync_seq:
                self._cond.notify_all()

    def _on_heartbeat(self, j: int, can_id: int, data: bytearray, timestamp: float) -> None:
        if data:
            self._heartbeat_at[j] = time.monotonic()
            self._nmt_state[j] = data[0] & 0x7F

    def _on_emcy(self, j: int, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) >= 3:
            code, register = struct.unpack_from("<HB", data)
            if code & 0xFF00:  # 0x00xx: error reset / no error
                with self._cond:
                    self._emcy.append((j, code, register))
                    del self._emcy[:-32]

    # --- the state machine ---------------------------------------------------------------------------------
    def _walk(self, done: Callable[[DriveState], bool], goal: str, *, toward_enabled: bool = False,
              command: int = CW_QUICK_STOP) -> None:
        """One SYNC per loop period until ``done(state)`` holds for every drive that still answers.

        ``toward_enabled`` picks each drive's controlword from its state (`TOWARD_ENABLED`; a fault is reset by
        a rising edge of bit 7 when ``fault_reset``), always with its actual position as the target; otherwise
        ``command`` goes to every drive. A drive that sent no TPDO for `MISSED_TPDO_LIMIT` SYNCs is waited for
        only when enabling (deactivating must not hang on a dead drive).
        """
        deadline = time.monotonic() + self.opts.enable_timeout_s
        words = [CW_DISABLE_VOLTAGE] * 6
        while True:
            with self._cond:
                status, seen = list(self._status), list(self._tpdo_seq)
            states = [DriveState.of(s) for s in status]
            alive = [toward_enabled or self._sync_seq - seen[j] < MISSED_TPDO_LIMIT for j in range(6)]
            if all(done(s) or not alive[j] for j, s in enumerate(states)):
                silent = [self.who(j) for j in range(6) if not alive[j]]
                if silent:  # one line for all of them: a dead bus silences every drive at once
                    log.warning("%s: %s send%s no TPDO; could not confirm %s", self.name, ", ".join(silent),
                                "s" if len(silent) == 1 else "", goal)
                return
            if time.monotonic() > deadline:
                stuck = [f"{self.who(j)} {s.label} (statusword 0x{status[j]:04X})"
                         for j, s in enumerate(states) if not done(s)]
                raise DeviceTimeout(f"{self.name}: drives did not reach {goal} within "
                                    f"{self.opts.enable_timeout_s:g} s: {', '.join(stuck)}")
            if toward_enabled:
                for j, s in enumerate(states):
                    if s is DriveState.FAULT and self.opts.fault_reset:
                        words[j] = CW_FAULT_RESET if words[j] != CW_FAULT_RESET else CW_DISABLE_VOLTAGE
                    elif s in FAULTED and not self.opts.fault_reset:
                        raise DriverError(f"{self.name}: {self.who(j)} is in fault (statusword 0x{status[j]:04X}"
                                          f"{self._error_code(j)}): remove the cause and reset the drive, or set "
                                          "fault_reset: true to reset faults on activate")
                    else:
                        words[j] = TOWARD_ENABLED[s]
            else:
                words = [command] * 6
            started = time.monotonic()
            self.exchange(words)
            time.sleep(max(0.0, self.sync_period - (time.monotonic() - started)))

    def _error_code(self, j: int) -> str:
        try:
            code = self._sdo_read(j, 0x603F, 0, "H", "error code")
        except DriverError:
            return ""
        return f", error code 0x{code:04X} {describe_emcy(code)}" if code else ""

    # --- configure steps -----------------------------------------------------------------------------------
    def _open_network(self) -> None:
        o = self.opts
        # on socketcan the kernel drops other nodes' traffic
        config = bus_config(o.interface, o.channel, o.bitrate, socketcan_filters=[
            (base + n, 0x7FF) for n in o.node_ids for base in (COB_EMCY, COB_TPDO1, 0x580, COB_HEARTBEAT)])
        # the notifier's recv timeout bounds how long close() waits for its thread
        net: Any = connect_network(canopen.Network(open_bus(config, self.name)), 0.02)
        self._net = net
        self._nodes = []
        for j, n in enumerate(o.node_ids):
            node: Any = canopen.RemoteNode(n, cast(Any, canopen.ObjectDictionary)())  # raw SDO: no EDS needed
            node.sdo.RESPONSE_TIMEOUT = o.sdo_timeout_s
            net.add_node(node)
            self._nodes.append(node)
            net.subscribe(COB_TPDO1 + n, functools.partial(self._on_tpdo, j))
            net.subscribe(COB_HEARTBEAT + n, functools.partial(self._on_heartbeat, j))
            net.subscribe(COB_EMCY + n, functools.partial(self._on_emcy, j))

    def _nmt(self, j: int, command: int) -> None:
        self._net.send_message(0, bytes([command, self.opts.node_ids[j]]))

    def _reset_and_boot(self) -> None:
        for j in range(6):
            self._nmt_state[j] = None
            self._nmt(j, NMT_RESET_COMMUNICATION)
        deadline = time.monotonic() + self.opts.sdo_timeout_s
        while time.monotonic() < deadline and any(s is None for s in self._nmt_state):
            time.sleep(0.001)
        missing = [j for j in range(6) if self._nmt_state[j] is None]
        if missing:
            who = ", ".join(self.who(j) for j in missing)
            raise DeviceTimeout(f"{self.name}: no answer from {who}: no boot-up within "
                                f"{self.opts.sdo_timeout_s:g} s of NMT reset communication; check node_ids "
                                f"(the drive's address), the bitrate, the drive's power and the CAN cable "
                                f"({self.opts.interface}:{self.opts.channel})")

    def _identify(self, j: int) -> None:
        device_type = self._sdo_read(j, 0x1000, 0, "I", "device type")
        if device_type & 0xFFFF != DEVICE_PROFILE_402:
            raise DriverError(f"{self.name}: {self.who(j)} is not a CiA 402 drive (device type 0x{device_type:08X}, "
                              f"profile {device_type & 0xFFFF}); check node_ids")
        info: dict[str, Any] = {"joint": j + 1, "node": self.opts.node_ids[j], "device_type": f"0x{device_type:08X}"}
        for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
            value = self._sdo_read(j, 0x1018, sub, "I", "identity", optional=True)
            info[key] = None if value is None else f"0x{value:08X}"
        modes = self._sdo_read(j, 0x6502, 0, "I", "supported drive modes", optional=True)
        if modes is not None and not modes & (1 << (MODE_CSP - 1)):
            raise DriverError(f"{self.name}: {self.who(j)} does not support cyclic synchronous position "
                              f"(0x6502 = 0x{modes:08X})")
        self.identity.append(info)

    def _setup_heartbeat(self, j: int) -> None:
        o = self.opts
        self._sdo_write(j, 0x1017, 0, "H", round(o.heartbeat_period_s * 1000), "heartbeat producer time")
        if o.master_node_id is not None:
            try:
                self._sdo_write(j, 0x1016, 1, "I", (o.master_node_id << 16) | round(o.heartbeat_timeout_s * 1000),
                                "heartbeat consumer time")
            except DeviceTimeout:
                raise
            except DriverError as exc:
                raise DriverError(f"{exc}; a drive without a heartbeat consumer cannot watch this controller: "
                                  "set master_node_id: null to run without") from exc

    def _map_pdos(self, j: int) -> None:
        n = self.opts.node_ids[j]
        for comm, mapping, cob, entries in ((0x1400, 0x1600, COB_RPDO1 + n, RPDO1_MAP),
                                            (0x1800, 0x1A00, COB_TPDO1 + n, TPDO1_MAP)):
            self._sdo_write(j, comm, 1, "I", PDO_INVALID | PDO_NO_RTR | cob, "PDO COB-ID (disable)")
            self._sdo_write(j, comm, 2, "B", SYNCHRONOUS, "PDO transmission type")
            self._sdo_write(j, mapping, 0, "B", 0, "PDO mapping count")
            for sub, entry in enumerate(entries, start=1):
                self._sdo_write(j, mapping, sub, "I", entry, "PDO mapping entry")
            self._sdo_write(j, mapping, 0, "B", len(entries), "PDO mapping count")
            self._sdo_write(j, comm, 1, "I", PDO_NO_RTR | cob, "PDO COB-ID (enable)")
            for k in (1, 2, 3):  # PDOs 2-4: off, so the bus carries only what the loop reads
                self._sdo_write(j, comm + k, 1, "I", PDO_INVALID | PDO_NO_RTR | (cob + 0x100 * k),
                                "PDO COB-ID (disable)", optional=True)

    def _set_interpolation_period(self, j: int) -> None:
        """0x60C2 = ``sync_period`` as u8 value × 10^(i8 index) s, in the coarsest exact unit (28 ms: 28, -3)."""
        best = (255, 0)
        for exponent in range(0, -7, -1):
            value = self.sync_period * 10.0 ** -exponent
            if value > 255.5:
                break
            best = (round(value), exponent)
            if abs(value - round(value)) < 1e-6:
                break
        if self._sdo_write(j, 0x60C2, 1, "B", max(1, best[0]), "interpolation period", optional=True):
            self._sdo_write(j, 0x60C2, 2, "b", best[1], "interpolation period index")

    def _start_master_heartbeat(self) -> None:
        o = self.opts
        if o.master_node_id is not None:
            self._master_heartbeat = self._net.send_periodic(COB_HEARTBEAT + o.master_node_id, [5],
                                                             o.heartbeat_period_s)

    def _wait_operational(self) -> None:
        for j in range(6):
            self._nmt_state[j] = None
        limit = max(self.opts.sdo_timeout_s, 2.0 * self.opts.heartbeat_period_s) + self.opts.heartbeat_period_s
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and any(s != 5 for s in self._nmt_state):
            time.sleep(0.002)
        late = [j for j in range(6) if self._nmt_state[j] != 5]
        if late:
            who = ", ".join(f"{self.who(j)} ({NMT_STATES.get(self._nmt_state[j] or -1, 'silent')})" for j in late)
            raise DeviceTimeout(f"{self.name}: no operational heartbeat within {limit:.2f} s after NMT start from "
                                f"{who}; check that the drive accepted 0x1017 and NMT commands")

    # --- SDO -----------------------------------------------------------------------------------------------
    def _sdo_read(self, j: int, index: int, sub: int, fmt: str, what: str, optional: bool = False) -> Any:
        try:
            data = self._nodes[j].sdo.upload(index, sub)
            return struct.unpack_from("<" + fmt, data.ljust(struct.calcsize(fmt), b"\0"))[0]
        except canopen.SdoAbortedError as exc:
            if optional and exc.code in ABSENT:
                return None
            raise DriverError(f"{self.name}: {self.who(j)} refused reading {what} 0x{index:04X}:{sub:02X}: "
                              f"{exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise self._no_answer(j, f"reading {what} 0x{index:04X}:{sub:02X}") from exc

    def _sdo_write(self, j: int, index: int, sub: int, fmt: str, value: int, what: str,
                   optional: bool = False) -> bool:
        try:
            self._nodes[j].sdo.download(index, sub, struct.pack("<" + fmt, value))
            return True
        except canopen.SdoAbortedError as exc:
            if optional and exc.code in ABSENT:
                return False
            raise DriverError(f"{self.name}: {self.who(j)} refused {what} 0x{index:04X}:{sub:02X} = {value}: "
                              f"{exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise self._no_answer(j, f"writing {what} 0x{index:04X}:{sub:02X}") from exc

    def _no_answer(self, j: int, doing: str) -> DeviceTimeout:
        return DeviceTimeout(f"{self.name}: {self.who(j)} did not answer {doing} within "
                             f"{self.opts.sdo_timeout_s:g} s; check node_ids, the bitrate, the drive's power and "
                             "the CAN cable")
