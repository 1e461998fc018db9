"""A PUMA 560 retrofitted with six CiA 402 servo drives on CAN (canopen on python-can): the ``cia402-puma`` driver.

Wire (``reference/protocols.md``, "CiA 402"): one drive per joint in cyclic synchronous position mode (CSP,
0x6060 = 8). Every `write()` solves the closed-form inverse kinematics (`puma560.ikine`, keeping one
configuration, nearest the last command), converts the joint targets to motor counts, sends each drive its
RPDO1 (controlword 0x6040 u16 + target position 0x607A i32) and then one SYNC; the drives apply the targets on
that SYNC and answer with TPDO1 (statusword 0x6041 u16 + position actual 0x6064 i32). `read()` waits up to
``pdo_timeout_s`` for the six TPDOs that answer the last SYNC and returns the flange pose by `puma560.fkine`.

Configure: open the bus; per node (never broadcast: other devices, e.g. a gripper's I/O node, share the bus)
NMT reset communication and wait for the boot-up (no boot-up within ``sdo_timeout_s`` names the node and what
to check); check the device type 0x1000 (profile 402); read the identity 0x1018; set the heartbeat producer
0x1017 and, with ``master_node_id``, the consumer 0x1016:01 so that each drive stops on its own when this
process stops sending its heartbeat; map RPDO1/TPDO1 (synchronous, transmission type 1) and disable PDOs 2-4;
set the interpolation period 0x60C2 to ``sync_period`` when the drive has it; NMT start, and wait for one
heartbeat of each drive in the operational state.

Activate: 0x6060 = 8 (checked through 0x6061), then walk every drive's state machine in lock step, one SYNC per
step at the loop period: switch on disabled → ready to switch on → switched on → operation enabled, sending the
drive's own actual position as its target in every frame, so that nothing moves when the power stage comes on.
A drive in fault is reset (controlword bit 7 edge) only with ``fault_reset: true``; otherwise activate stops
with the drive's error code.

Faults: every read and write checks the heartbeats, the EMCYs received, the statuswords (fault bit, and any drive
that left operation enabled), the following error at the joint (|target − actual| > ``following_error_limit``),
TPDOs missing for 3 SYNCs, and the IK (reach, joint limits, singularities, and a step faster than
``max_joint_speed``). Each quick-stops all drives (controlword 0x0002 on the RPDOs plus a SYNC, so that it takes
effect at once) and then raises `DriverError` naming the joint, the node and the cause; the session turns that
into its safety stop. After a fault, `write()` refuses until the driver is deactivated and activated again
(a write would send "enable operation" and leave quick stop). The drive's quick stop option 0x605A decides
whether it holds in "quick stop active" (5-8) or drops to switch on disabled (0-4); it is the commissioning
engineer's setting, so the driver leaves it alone.

Deactivate chooses **quick stop, then switch on disabled** (controlword 0x0002, then 0x0000), not "switched on":
the quick stop stops motion at the drive whatever the target stream does (one path for a normal stop and a
fault), and switch on disabled takes the power stage off, so the joints' holding brakes hold the arm (the drive's
brake control must close the brake before it drops the torque: joints 2 and 3 carry gravity). Activate then
always starts from switch on disabled (or fault). "Switched on" would save one step at the next activate, at the
price of a live power stage while nothing is commanded.

Close: disable the heartbeat consumers (so the drives do not fault when this process stops its heartbeat),
NMT pre-operational (PDOs stop, SDO stays reachable for a commissioning tool), stop the heartbeat, shut the bus.

Counts: ``counts = direction · gear · counts_per_rev / (2π) · (q − joint_offset)``, rounded; ``joint_offset`` is
the joint angle (rad) at which the drive reads 0 counts. Gear ratios are signed (`puma560.GEAR_RATIOS`).
"""

from __future__ import annotations

import functools
import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, cast

import can
import canopen
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.arm import puma560
from drivers.arm.cia402_protocol import (
    ABSENT,
    COB_EMCY,
    COB_HEARTBEAT,
    COB_RPDO1,
    COB_SYNC,
    COB_TPDO1,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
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
)

# re-exported: the protocol used to live here, and tests and tools import these names from this module
from drivers.arm.cia402_protocol import CW_SHUTDOWN as CW_SHUTDOWN
from drivers.arm.cia402_protocol import CW_SWITCH_ON as CW_SWITCH_ON
from drivers.arm.cia402_protocol import EMCY_CODES as EMCY_CODES
from drivers.arm.cia402_protocol import SW_FOLLOWING_ERROR as SW_FOLLOWING_ERROR
from drivers.arm.cia402_protocol import DriveState as DriveState
from drivers.arm.cia402_protocol import JointScaling as JointScaling
from drivers.arm.cia402_protocol import describe_emcy as describe_emcy
from drivers.arm.puma560 import Configuration, KinematicsError
from drivers.can_link import bus_config, connect_network, open_bus
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.hal import Arm, ArmState, Lifecycle
from ftgrasp.quantities import Angle, AngularSpeed, Time

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

MISSED_TPDO_LIMIT = 3  # SYNCs without a drive's TPDO before it is a fault


# --- options ------------------------------------------------------------------------------------------------
Six = tuple[float, float, float, float, float, float]
PUMA_GEAR_RATIOS = cast(Six, tuple(float(g) for g in puma560.GEAR_RATIOS))


class Cia402PumaArmOptions(BaseModel):
    """Options of ``cia402-puma``: the bus, the six drives, the conversion to joint angles and the fault limits."""

    model_config = ConfigDict(extra="forbid")

    interface: str = Field("socketcan", description="python-can interface: socketcan, virtual, udp_multicast, ...")
    channel: str | int = Field("can0", description="python-can channel (can0, a virtual name, a multicast group)")
    bitrate: int | None = Field(None, gt=0, description="bit/s; None leaves the interface's own setting")
    node_ids: tuple[int, int, int, int, int, int] = Field((1, 2, 3, 4, 5, 6),
                                                          description="CANopen node id of joints 1..6 (1-127)")
    counts_per_rev: int = Field(16384, gt=0, description="encoder counts per motor revolution (4096 lines × 4)")
    gear_ratios: Six = Field(PUMA_GEAR_RATIOS,
                             description="motor revolutions per joint revolution, signed (PUMA 560's)")
    joint_offsets: tuple[Angle, Angle, Angle, Angle, Angle, Angle] = Field(
        (0.0,) * 6, description="joint angle (rad) at which each drive reads 0 counts")
    directions: tuple[Literal[1, -1], Literal[1, -1], Literal[1, -1], Literal[1, -1], Literal[1, -1],
                      Literal[1, -1]] = Field((1,) * 6, description="+1, or -1 where the motor is wired reversed")
    configuration: str = Field("keep", description="IK configuration code ('run', 'ruf', ...) or 'keep' the one "
                                                   "of the joints read at activate")
    sync_period: Time | None = Field(None, gt=0, description="s, one SYNC per write; default: the profile's loop"
                                                              " period (28 ms without one)")
    heartbeat_period_s: Time = Field(0.1, gt=0, description="s, the drives' heartbeat producer time (0x1017)")
    heartbeat_timeout_s: Time = Field(0.3, gt=0, description="s without a drive's heartbeat before it is a fault")
    master_node_id: int | None = Field(0x7F, ge=1, le=127, description="node id of this controller's own "
                                       "heartbeat, watched by each drive (0x1016); None: the drives don't watch")
    following_error_limit: Angle = Field(0.01, gt=0, description="rad at the joint: |target − actual| limit")
    max_joint_speed: AngularSpeed = Field(1.0, gt=0, description="rad/s: a command stepping a joint faster than "
                                          "this (an IK configuration jump) is refused")
    sdo_timeout_s: Time = Field(0.2, gt=0, description="s to wait for each SDO answer and for the boot-ups")
    pdo_timeout_s: Time = Field(0.01, gt=0, description="s read() waits for the TPDOs answering the last SYNC")
    enable_timeout_s: Time = Field(1.0, gt=0, description="s for the state machine walk on activate/deactivate")
    fault_reset: bool = Field(False, description="reset drive faults on activate (else activate refuses)")

    @field_validator("node_ids")
    @classmethod
    def _distinct(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if len(set(v)) != 6 or not all(1 <= n <= 127 for n in v):
            raise ValueError(f"node_ids must be six distinct ids 1-127, got {list(v)}")
        return v

    @field_validator("configuration")
    @classmethod
    def _configuration(cls, v: str) -> str:
        if v != "keep":
            Configuration.parse(v)  # ValueError names the allowed letters
        return v.lower()

    @model_validator(mode="after")
    def _master_not_a_drive(self) -> Cia402PumaArmOptions:
        if self.master_node_id in self.node_ids:
            raise ValueError(f"master_node_id {self.master_node_id} is also a drive's node id")
        if self.heartbeat_timeout_s <= self.heartbeat_period_s:
            raise ValueError("heartbeat_timeout_s must exceed heartbeat_period_s (3× is usual)")
        return self


# --- the driver ---------------------------------------------------------------------------------------------
class _Fault(Exception):
    """A refused command inside the driver: `Cia402PumaArm._guard` quick-stops and raises ``kind``."""

    def __init__(self, message: str, kind: type[DriverError] = DriverError, stopped: bool = False) -> None:
        super().__init__(message)
        self.kind, self.stopped = kind, stopped


@dataclass(frozen=True)
class _Snapshot:
    """What the drives last reported: host time (s), statuswords, joints (rad), TPDO SYNC numbers, EMCYs."""

    now: float
    status: list[int]
    joints: Array
    seen: list[int]
    emcy: list[tuple[int, int, int]]


class Cia402PumaArm(Arm):
    """A PUMA 560 on six CiA 402 drives in cyclic synchronous position mode; Cartesian flange commands.

    `write()` costs one IK solution and seven CAN frames; `read()` waits at most ``pdo_timeout_s`` for six.
    Both raise `DriverError` (after quick-stopping the drives) on a drive fault, an EMCY, a lost heartbeat, a
    following error or an IK failure (`KinematicsError`), and `DeviceTimeout` when drives stop answering.
    """

    Options: ClassVar[type[BaseModel]] = Cia402PumaArmOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        opts = self.options
        assert isinstance(opts, Cia402PumaArmOptions)
        self.opts: Cia402PumaArmOptions = opts
        # The drives' interpolation period is the controller's loop period unless the profile says otherwise.
        self.sync_period: float = (opts.sync_period if opts.sync_period is not None
                                   else float(self.context.settings.get("loop", {}).get("period", 0.028)))
        self.scaling = JointScaling(opts.counts_per_rev, tuple(opts.gear_ratios), tuple(opts.joint_offsets),
                                    tuple(opts.directions))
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
        self._identity: list[dict[str, Any]] = []
        self._config: Configuration | None = None
        self._q_cmd = np.zeros(6)  # the joint targets of the last SYNC (rad)
        self._target = np.zeros(6, dtype=np.int64)  # the same in counts
        self._fault: str | None = None
        self._max_step = opts.max_joint_speed * self.sync_period

    def _who(self, j: int) -> str:
        return f"joint {j + 1} (node {self.opts.node_ids[j]})"

    # --- lifecycle -----------------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self._open_network()
        self._identity = []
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
            self._exchange(None)
            self._raise_if_silent()
        except BaseException:
            self._shutdown()
            raise

    def _on_activate(self) -> None:
        try:
            self._enable()
        except BaseException:
            try:  # a failed activate leaves the drives where deactivate would: switch on disabled
                self._disable()
            except DriverError as exc:
                log.error("%s: after a failed activate: %s", self.name, exc)
            raise

    def _enable(self) -> None:
        for j in range(6):
            self._sdo_write(j, 0x6060, 0, "b", MODE_CSP, "modes of operation")
        for j in range(6):
            mode = self._sdo_read(j, 0x6061, 0, "b", "modes of operation display")
            if mode != MODE_CSP:
                raise DriverError(f"{self.name}: {self._who(j)} reports mode {mode} after 0x6060 = 8: it does not "
                                  "support cyclic synchronous position; enable CSP in the drive's setup")
        self._fault = None
        with self._cond:
            self._emcy.clear()
        self._walk(lambda s: s is DriveState.OPERATION_ENABLED, "operation enabled", toward_enabled=True)
        q = self.scaling.to_joints(self._counts)
        self._q_cmd, self._target = q, self._counts.copy()
        if self.opts.configuration == "keep":
            self._config = puma560.configuration_of(q)
            return
        self._config = Configuration.parse(self.opts.configuration)
        actual = puma560.configuration_of(q)
        wrist_known = abs(math.sin(q[4])) > math.radians(1.0)  # on the wrist singularity flip is undefined
        if (actual.arm, actual.elbow) != (self._config.arm, self._config.elbow) or (
                wrist_known and actual.wrist != self._config.wrist):
            raise DriverError(f"{self.name}: the arm is in configuration '{actual.code}' ({actual}), the profile "
                              f"asks for '{self._config.code}'; move it there by hand or set configuration: keep")

    def _on_deactivate(self) -> None:
        self._disable()
        self._fault = None

    def _disable(self) -> None:
        """Quick stop, then switch on disabled (the module docstring says why)."""
        if self._net is None:
            return
        self._walk(lambda s: s in (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED, *FAULTED),
                   "quick stop", command=CW_QUICK_STOP)
        self._walk(lambda s: s in (DriveState.SWITCH_ON_DISABLED, *FAULTED), "switch on disabled",
                   command=CW_DISABLE_VOLTAGE)

    def _on_close(self) -> None:
        self._shutdown()

    def identity(self) -> dict[str, Any]:
        """Bus, node ids and per drive the device type 0x1000 and the identity 0x1018 (None where absent)."""
        o = self.opts
        return {"driver": self.name, "model": "PUMA 560 on CiA 402 drives (CSP)",
                "bus": f"{o.interface}:{o.channel}", "node_ids": list(o.node_ids), "drives": self._identity}

    # --- the cycle -----------------------------------------------------------------------------------------
    def _write(self, flange_setpoint: Array) -> None:
        if self._fault is not None:
            raise DriverError(f"{self.name}: not moving after an earlier fault ({self._fault}); deactivate and "
                              "activate again")
        self._guard(self._health)
        self._guard(lambda: self._solve(flange_setpoint))

    def _read(self) -> ArmState:
        if self.state is not Lifecycle.ACTIVE:  # inactive: nobody sends SYNC, so read() does
            if not self._exchange(None):
                self._raise_if_silent(stale_only=True)
        else:
            self._wait_tpdos(self.opts.pdo_timeout_s)
            if self._fault is None:
                self._guard(self._health)
        with self._cond:
            counts, stamp = self._counts.copy(), self._stamp
        q = self.scaling.to_joints(counts)
        return ArmState(puma560.fkine(q), q, stamp)

    def _solve(self, flange_setpoint: Array) -> None:
        assert self._config is not None
        try:
            q = puma560.ikine(flange_setpoint, self._config, q_near=self._q_cmd)
        except KinematicsError as exc:
            raise _Fault(f"{exc}; no command sent") from exc
        except ValueError as exc:  # not a rigid 4x4 transform
            raise _Fault(f"bad flange setpoint: {exc}; no command sent") from exc
        step = np.abs(q - self._q_cmd)
        j = int(np.argmax(step))
        if step[j] > self._max_step:
            raise _Fault(f"{self._who(j)}: IK step {step[j]:.3f} rad in one {self.sync_period * 1e3:g} ms "
                         f"period > {self._max_step:.3f} rad (max_joint_speed {self.opts.max_joint_speed:g} rad/s): "
                         "a configuration change near a singularity or a jump in the setpoint; no command sent")
        counts = self.scaling.to_counts(q)
        if np.any(np.abs(counts) > 2**31 - 1):
            raise _Fault("a joint target overflows the drive's 32-bit position; check counts_per_rev, "
                         "gear_ratios and joint_offsets; no command sent")
        self._q_cmd, self._target = q, counts
        self._exchange(CW_ENABLE_OPERATION, wait=False)

    def _guard(self, action: Callable[[], None]) -> None:
        """Run ``action``; on a fault quick-stop every drive (unless done), remember it, raise a `DriverError`."""
        try:
            action()
        except DriverError as exc:  # the bus failing under us: try to stop the drives anyway
            self._quick_stop()
            self._fault = str(exc)
            raise
        except _Fault as fault:
            if not fault.stopped:
                self._quick_stop()
            self._fault = str(fault)
            cause = fault.__cause__
            if isinstance(cause, KinematicsError):
                raise KinematicsError(f"{self.name}: {fault} (drives quick-stopped)", cause.kind,
                                      cause.joint) from cause
            raise fault.kind(f"{self.name}: {fault} (drives quick-stopped)") from cause

    # --- health --------------------------------------------------------------------------------------------
    def _snapshot(self) -> _Snapshot:
        with self._cond:
            return _Snapshot(time.monotonic(), list(self._status), self.scaling.to_joints(self._counts),
                             list(self._tpdo_seq), list(self._emcy))

    def _health(self) -> None:
        """Raise `_Fault` listing every problem: heartbeat, NMT state, EMCY, drive state, following error, missing
        TPDOs. The drives are quick-stopped first, so that faulted drives are described by their fresh status."""
        first = self._snapshot()
        issues = self._issues(first)
        if not issues:
            return
        self._quick_stop()
        fresh = self._snapshot()
        text = "; ".join(f"{self._who(j)}: " + self._describe(j, kind, fresh if kind == "drive" else first)
                         for j, kind in issues)
        timeout = any(kind in ("heartbeat", "stale") for _, kind in issues)
        raise _Fault(text, DeviceTimeout if timeout else DriverError, stopped=True)

    def _issues(self, snap: _Snapshot) -> list[tuple[int, str]]:
        """(joint index, kind) of every problem in ``snap``; the kinds are those of `_describe`."""
        found: list[tuple[int, str]] = []
        for j in range(6):
            at, nmt = self._heartbeat_at[j], self._nmt_state[j]
            if at is None or snap.now - at > self.opts.heartbeat_timeout_s:
                found.append((j, "heartbeat"))
            elif nmt != 5:
                found.append((j, "nmt"))
            state = DriveState.of(snap.status[j])
            if state in FAULTED or any(i == j for i, _, _ in snap.emcy):
                found.append((j, "drive"))
            elif state is not DriveState.OPERATION_ENABLED:
                found.append((j, "state"))
            if abs(self._q_cmd[j] - snap.joints[j]) > self.opts.following_error_limit:
                found.append((j, "following"))
            if self._sync_seq - snap.seen[j] >= MISSED_TPDO_LIMIT:
                found.append((j, "stale"))
        return found

    def _describe(self, j: int, kind: str, snap: _Snapshot) -> str:
        sw = snap.status[j]
        state = DriveState.of(sw)
        if kind == "heartbeat":
            at = self._heartbeat_at[j]
            return (f"no heartbeat for {'ever' if at is None else f'{snap.now - at:.2f} s'}: check the drive's "
                    "power and the CAN cable")
        if kind == "nmt":
            nmt = self._nmt_state[j]
            if nmt == 0:
                return "the drive rebooted (boot-up message): check its supply"
            return f"NMT state {NMT_STATES.get(nmt or -1, nmt)} (expected operational)"
        if kind == "drive":
            emcy = ", ".join([f"EMCY 0x{c:04X} {describe_emcy(c)}" for i, c, _ in snap.emcy if i == j][-2:])
            if state in FAULTED:
                return f"drive fault (statusword 0x{sw:04X})" + (f", {emcy}" if emcy else "")
            return f"{emcy} (statusword 0x{sw:04X}, {state.label})"
        if kind == "state":
            return f"left operation enabled, now {state.label} (statusword 0x{sw:04X})"
        if kind == "following":
            limit, target, actual = self.opts.following_error_limit, self._q_cmd[j], snap.joints[j]
            return (f"following error {abs(target - actual):.3f} rad > {limit:.3f} rad (target {target:.3f} rad, "
                    f"actual {actual:.3f} rad): check for a collision, the brake and the drive's tuning")
        return (f"no TPDO1 for the last {self._sync_seq - snap.seen[j]} SYNCs: check the drive's NMT state and "
                "PDO setup, and the bus load")

    # --- PDO exchange --------------------------------------------------------------------------------------
    def _exchange(self, controlword: int | None, *, wait: bool = True,
                  controlwords: Sequence[int] | None = None) -> bool:
        """Send RPDO1 to every drive (unless ``controlword`` and ``controlwords`` are None), then a SYNC.

        With ``wait``, wait up to ``pdo_timeout_s`` for all six TPDOs answering it; True when they all came.
        """
        net = self._net
        try:
            if controlword is not None or controlwords is not None:
                for j, node in enumerate(self.opts.node_ids):
                    cw = controlwords[j] if controlwords is not None else controlword
                    assert cw is not None
                    net.send_message(COB_RPDO1 + node, PDO1.pack(cw, int(self._target[j])))
            with self._cond:
                self._sync_seq += 1
            net.send_message(COB_SYNC, b"")
        except (can.CanError, OSError) as exc:  # bus-off, a full transmit queue, an unplugged adapter
            raise DriverError(f"{self.name}: CAN send failed on {self.opts.interface}:{self.opts.channel}: {exc}; "
                              "check the cable, the 120 Ω termination and the bitrate") from exc
        return self._wait_tpdos(self.opts.pdo_timeout_s) if wait else True

    def _wait_tpdos(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while min(self._tpdo_seq) < self._sync_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._cond.wait(remaining)
        return True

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

    def _quick_stop(self) -> None:
        """Controlword quick stop to every drive, effective at the SYNC sent with it; never raises."""
        if self._net is None:
            return
        try:
            with self._cond:
                self._target = self._counts.copy()
            self._exchange(CW_QUICK_STOP)
        except Exception as exc:  # the bus itself failed: nothing more can be sent
            log.error("%s: quick stop could not be sent: %s", self.name, exc)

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
                self._target = self._counts.copy()
            states = [DriveState.of(s) for s in status]
            alive = [toward_enabled or self._sync_seq - seen[j] < MISSED_TPDO_LIMIT for j in range(6)]
            if all(done(s) or not alive[j] for j, s in enumerate(states)):
                for j in (j for j in range(6) if not alive[j]):
                    log.warning("%s: %s sends no TPDO; could not confirm %s", self.name, self._who(j), goal)
                return
            if time.monotonic() > deadline:
                stuck = [f"{self._who(j)} {s.label} (statusword 0x{status[j]:04X})"
                         for j, s in enumerate(states) if not done(s)]
                raise DeviceTimeout(f"{self.name}: drives did not reach {goal} within "
                                    f"{self.opts.enable_timeout_s:g} s: {', '.join(stuck)}")
            if toward_enabled:
                for j, s in enumerate(states):
                    if s is DriveState.FAULT and self.opts.fault_reset:
                        words[j] = CW_FAULT_RESET if words[j] != CW_FAULT_RESET else CW_DISABLE_VOLTAGE
                    elif s in FAULTED and not self.opts.fault_reset:
                        raise DriverError(f"{self.name}: {self._who(j)} is in fault (statusword 0x{status[j]:04X}"
                                          f"{self._error_code(j)}): remove the cause and reset the drive, or set "
                                          "fault_reset: true to reset faults on activate")
                    else:
                        words[j] = TOWARD_ENABLED[s]
            else:
                words = [command] * 6
            started = time.monotonic()
            self._exchange(None, controlwords=words)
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
            who = ", ".join(self._who(j) for j in missing)
            raise DeviceTimeout(f"{self.name}: no answer from {who}: no boot-up within "
                                f"{self.opts.sdo_timeout_s:g} s of NMT reset communication; check node_ids "
                                f"(the drive's address), the bitrate, the drive's power and the CAN cable "
                                f"({self.opts.interface}:{self.opts.channel})")

    def _identify(self, j: int) -> None:
        device_type = self._sdo_read(j, 0x1000, 0, "I", "device type")
        if device_type & 0xFFFF != DEVICE_PROFILE_402:
            raise DriverError(f"{self.name}: {self._who(j)} is not a CiA 402 drive (device type 0x{device_type:08X}, "
                              f"profile {device_type & 0xFFFF}); check node_ids")
        info: dict[str, Any] = {"joint": j + 1, "node": self.opts.node_ids[j], "device_type": f"0x{device_type:08X}"}
        for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
            value = self._sdo_read(j, 0x1018, sub, "I", "identity", optional=True)
            info[key] = None if value is None else f"0x{value:08X}"
        modes = self._sdo_read(j, 0x6502, 0, "I", "supported drive modes", optional=True)
        if modes is not None and not modes & (1 << (MODE_CSP - 1)):
            raise DriverError(f"{self.name}: {self._who(j)} does not support cyclic synchronous position "
                              f"(0x6502 = 0x{modes:08X})")
        self._identity.append(info)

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
            who = ", ".join(f"{self._who(j)} ({NMT_STATES.get(self._nmt_state[j] or -1, 'silent')})" for j in late)
            raise DeviceTimeout(f"{self.name}: no operational heartbeat within {limit:.2f} s after NMT start from "
                                f"{who}; check that the drive accepted 0x1017 and NMT commands")

    def _raise_if_silent(self, stale_only: bool = False) -> None:
        behind = MISSED_TPDO_LIMIT if stale_only else 1
        silent = [j for j in range(6) if self._sync_seq - self._tpdo_seq[j] >= behind]
        if silent:
            raise DeviceTimeout(f"{self.name}: no TPDO1 after SYNC from {', '.join(self._who(j) for j in silent)}; "
                                "check the drive's PDO mapping (0x1A00) and that it is operational")

    # --- SDO -----------------------------------------------------------------------------------------------
    def _sdo_read(self, j: int, index: int, sub: int, fmt: str, what: str, optional: bool = False) -> Any:
        try:
            data = self._nodes[j].sdo.upload(index, sub)
            return struct.unpack_from("<" + fmt, data.ljust(struct.calcsize(fmt), b"\0"))[0]
        except canopen.SdoAbortedError as exc:
            if optional and exc.code in ABSENT:
                return None
            raise DriverError(f"{self.name}: {self._who(j)} refused reading {what} 0x{index:04X}:{sub:02X}: "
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
            raise DriverError(f"{self.name}: {self._who(j)} refused {what} 0x{index:04X}:{sub:02X} = {value}: "
                              f"{exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise self._no_answer(j, f"writing {what} 0x{index:04X}:{sub:02X}") from exc

    def _no_answer(self, j: int, doing: str) -> DeviceTimeout:
        return DeviceTimeout(f"{self.name}: {self._who(j)} did not answer {doing} within "
                             f"{self.opts.sdo_timeout_s:g} s; check node_ids, the bitrate, the drive's power and "
                             "the CAN cable")

    # --- close ---------------------------------------------------------------------------------------------
    def _shutdown(self) -> None:
        net, self._net = self._net, None
        if net is None:
            return
        try:
            if self.opts.master_node_id is not None and self._master_heartbeat is not None:
                for node in self._nodes:  # stop watching us before we stop the heartbeat
                    try:
                        node.sdo.download(0x1016, 1, struct.pack("<I", 0))
                    except Exception as exc:  # a dead drive must not stop the others' cleanup
                        log.warning("%s: node %d: could not disable its heartbeat consumer: %s", self.name,
                                    node.id, exc)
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
