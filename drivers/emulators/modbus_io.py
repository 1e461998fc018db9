"""A pneumatic gripper behind a Modbus RTU digital I/O module on a pseudo-terminal, for the ``modbus-valve`` driver.

The driver opens `ModbusIOEmulator.port` (the pty's slave, e.g. ``/dev/pts/7``) as it would ``/dev/ttyUSB0``.
The module has ``n_coils`` coils from ``coil_base`` and ``n_inputs`` discrete inputs from ``input_base``
(addresses are vendor-specific, so both are parameters), plus ``n_registers`` plain holding registers. It
answers functions 01 (read coils), 02 (read discrete inputs), 03 (read holding registers), 04 (read input
registers: ``n_input_registers`` from 0, register ``opening_register`` the cylinder's opening through
``opening_scaling``, an `AnalogScaling` of 0–65535 counts; the others read 0), 05 (write single
coil: FF00 on, 0000 off), 06 (write single register) and 15 (write multiple coils), with exception 01 for any
other function, 02 for an address outside the module and 03 for a bad value or count. The coils drive the
`PneumaticCylinder`'s valve through a `Wiring`; the switches come back on the discrete inputs.

There is no baud-rate pacing: bytes move as fast as the pty takes them. Requests with a valid CRC are kept in
`requests` (any slave id), so a test can check the driver's bytes, and every coil write with the time it took
effect in `coil_writes`, so a test can check how long a coil was on without sleeping. Faults: `silence` (stop
answering), a different slave id (`set_slave_id`), `lose_power` (coils off, silent), and the cylinder's faults.
"""

from __future__ import annotations

import contextlib
import os
import select
import struct
import time
from collections.abc import Callable, Sequence

from drivers.emulators.base import Parser, PtyEmulator, non_negative, positive, profile_line, serve_until_stopped
from drivers.emulators.cylinder import AnalogScaling, CylinderRig, PneumaticCylinder, Position, ValveKind, Wiring
from drivers.serial_link import crc16_modbus as crc16_modbus
from drivers.serial_link import with_crc as with_crc

_GAP_S = 0.05  # a partial request older than this is dropped (RTU frames end with a silence)
_TICK_S = 0.002
ILLEGAL_FUNCTION, ILLEGAL_ADDRESS, ILLEGAL_VALUE = 1, 2, 3


def pack_bits(values: Sequence[bool]) -> bytes:
    """Bits packed as Modbus sends them: the first value in bit 0 of the first byte."""
    out = bytearray((len(values) + 7) // 8)
    for i, on in enumerate(values):
        if on:
            out[i // 8] |= 1 << (i % 8)
    return bytes(out)


class ModbusIOEmulator(CylinderRig, PtyEmulator):
    """A Modbus RTU I/O module (``slave_id``, default 1) driving a `PneumaticCylinder`, on a pty, in a thread.

    ``coils`` (list of bool, index = address - ``coil_base``) are the outputs, all off at power-up.
    """

    def __init__(self, slave_id: int = 1, cylinder: PneumaticCylinder | None = None, wiring: Wiring | None = None,
                 *, n_coils: int = 8, n_inputs: int = 8, n_registers: int = 8, coil_base: int = 0,
                 input_base: int = 0, n_input_registers: int = 8, opening_register: int = 0,
                 opening_scaling: AnalogScaling | None = None) -> None:
        super().__init__(cylinder, wiring)
        if not 0 <= opening_register < n_input_registers:
            raise ValueError(f"opening_register {opening_register} is outside the {n_input_registers} input registers")
        self.n_input_registers, self.opening_register = n_input_registers, opening_register
        #: How the cylinder's opening shows on the input register ``opening_register``.
        self.opening_scaling = (opening_scaling if opening_scaling is not None
                                else AnalogScaling(counts=(0, 16000), limits=(0, 0xFFFF)))
        self._slave_id = slave_id
        self.n_coils, self.n_inputs, self.n_registers = n_coils, n_inputs, n_registers
        self.coil_base, self.input_base = coil_base, input_base
        self._coils = [False] * n_coils
        self._registers = [0] * n_registers
        self._requests: list[bytes] = []
        self._coil_writes: list[tuple[float, list[bool]]] = []
        self._silent = False
        self._silent_until = 0.0
        self.wiring.drive(self.cylinder, self._coil)

    # --- public API ----------------------------------------------------------------------------------
    @property
    def slave_id(self) -> int:
        return self._slave_id

    @property
    def requests(self) -> list[bytes]:
        """Every request with a valid CRC received so far (any slave id), raw bytes."""
        with self._lock:
            return list(self._requests)

    @property
    def coil_writes(self) -> list[tuple[float, list[bool]]]:
        """Every coil write the module carried out (functions 05 and 15), in order: the ``time.monotonic()`` at
        which it took effect and the coils after it (as `coils`)."""
        with self._lock:
            return [(t, list(c)) for t, c in self._coil_writes]

    @property
    def coils(self) -> list[bool]:
        """The coils now (index = address − ``coil_base``)."""
        with self._lock:
            return list(self._coils)

    def silence(self, seconds: float | None = None) -> None:
        """Stop answering, for ``seconds`` or until `speak` (requests are still recorded, not acted on)."""
        with self._lock:
            self._silent = seconds is None
            self._silent_until = time.monotonic() + (seconds or 0.0)

    def speak(self) -> None:
        """Answer again after `silence`."""
        with self._lock:
            self._silent, self._silent_until = False, 0.0

    def set_slave_id(self, slave_id: int) -> None:
        """Answer only requests to ``slave_id``."""
        with self._lock:
            self._slave_id = slave_id

    def lose_power(self) -> None:
        """The module's supply fails: every coil off (the valve follows its spring or holds), no answers."""
        with self._lock:
            self._step()
            self._coils = [False] * self.n_coils
            self.wiring.drive(self.cylinder, self._coil)
            self._silent = True

    def restore_power(self) -> None:
        """The supply is back: coils off (their power-up state), answering again."""
        with self._lock:
            self._silent = False

    # --- the module ----------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return "modbus-io-emulator"

    def _coil(self, address: int) -> bool:
        i = address - self.coil_base
        return 0 <= i < self.n_coils and self._coils[i]

    def _run(self) -> None:
        rx = bytearray()
        last_rx = time.monotonic()
        while not self._stop.is_set():
            readable, _, _ = select.select([self._master], [], [], _TICK_S)
            if readable:
                with contextlib.suppress(BlockingIOError, OSError):
                    rx += os.read(self._master, 4096)
                last_rx = time.monotonic()
                self._serve(rx)
            elif rx and time.monotonic() - last_rx > _GAP_S:
                rx.clear()
            with self._lock:
                self._step()

    def _serve(self, rx: bytearray) -> None:
        while len(rx) >= 8:
            need = 9 + rx[6] if rx[1] in (15, 16) else 8
            if len(rx) < need:
                return
            frame = bytes(rx[:need])
            if crc16_modbus(frame[:-2]) != int.from_bytes(frame[-2:], "little"):
                del rx[0]  # not a request boundary: slide on
                continue
            del rx[:need]
            with self._lock:
                self._requests.append(frame)
                answer = frame[0] == self._slave_id and not (self._silent or time.monotonic() < self._silent_until)
                reply = self._answer(frame) if answer else None
            if reply is not None:
                with contextlib.suppress(BlockingIOError, OSError):
                    os.write(self._master, reply)

    def _answer(self, frame: bytes) -> bytes:
        """The reply to one request (called with the lock held)."""
        addr, func = frame[0], frame[1]
        first, count = struct.unpack(">HH", frame[2:6])

        def error(code: int) -> bytes:
            return with_crc(bytes([addr, func | 0x80, code]))

        self._step()
        if func in (1, 2):
            base, size = (self.coil_base, self.n_coils) if func == 1 else (self.input_base, self.n_inputs)
            if not 1 <= count <= 2000:
                return error(ILLEGAL_VALUE)
            if first < base or first + count > base + size:
                return error(ILLEGAL_ADDRESS)
            if func == 1:
                values = [self._coils[a - base] for a in range(first, first + count)]
            else:
                levels = self.wiring.input_levels(self.cylinder)
                values = [levels.get(a, False) for a in range(first, first + count)]
            data = pack_bits(values)
            return with_crc(bytes([addr, func, len(data)]) + data)
        if func == 3:
            if not 1 <= count <= 125:
                return error(ILLEGAL_VALUE)
            if first + count > self.n_registers:
                return error(ILLEGAL_ADDRESS)
            data = b"".join(r.to_bytes(2, "big") for r in self._registers[first:first + count])
            return with_crc(bytes([addr, func, len(data)]) + data)
        if func == 4:
            if not 1 <= count <= 125:
                return error(ILLEGAL_VALUE)
            if first + count > self.n_input_registers:
                return error(ILLEGAL_ADDRESS)
            counts = self.opening_scaling.counts_of(self.cylinder.opening) & 0xFFFF
            registers = [counts if a == self.opening_register else 0 for a in range(first, first + count)]
            data = b"".join(v.to_bytes(2, "big") for v in registers)
            return with_crc(bytes([addr, func, len(data)]) + data)
        if func == 5:
            if count not in (0xFF00, 0x0000):
                return error(ILLEGAL_VALUE)
            if not self.coil_base <= first < self.coil_base + self.n_coils:
                return error(ILLEGAL_ADDRESS)
            self._coils[first - self.coil_base] = count == 0xFF00
            self._coils_written()
            return with_crc(frame[:6])
        if func == 6:
            if first >= self.n_registers:
                return error(ILLEGAL_ADDRESS)
            self._registers[first] = count
            return with_crc(frame[:6])
        if func == 15:
            if not 1 <= count <= 1968 or frame[6] != (count + 7) // 8:
                return error(ILLEGAL_VALUE)
            if first < self.coil_base or first + count > self.coil_base + self.n_coils:
                return error(ILLEGAL_ADDRESS)
            data = frame[7:7 + frame[6]]
            for i in range(count):
                self._coils[first - self.coil_base + i] = bool(data[i // 8] >> (i % 8) & 1)
            self._coils_written()
            return with_crc(frame[:6])
        return error(ILLEGAL_FUNCTION)

    def _coils_written(self) -> None:
        """The valve follows the coils just written, and the write is logged (call with the lock held)."""
        self.wiring.drive(self.cylinder, self._coil)
        self._coil_writes.append((time.monotonic(), list(self._coils)))


def run_cli(slave_id: int = 1, valve: ValveKind = "single", rest: Position = "closed",
            part_mm: float | None = None, duration_s: float | None = None,
            echo: Callable[[str], None] = print) -> int:
    """Run a Modbus gripper I/O module until Ctrl-C (or for ``duration_s``), printing how to point a profile
    at it. The wiring is the `Wiring` default (solenoid(s) on coils 0 (and 1), open switch on input 0, closed
    on 1, pressure on 2). ``echo`` prints one line. Returns the exit code (0)."""
    emulator = ModbusIOEmulator(slave_id, PneumaticCylinder(valve=valve, rest=rest))
    with emulator:
        if part_mm is not None:
            emulator.set_part(part_mm / 1000)
        outputs = "output: 0" if valve == "single" else "close_output: 0, open_output: 1"
        echo(f"Modbus RTU gripper I/O module on {emulator.port} (slave {slave_id}, {valve}-solenoid valve"
             + (f", rest {rest}" if valve == "single" else "") + "); Ctrl-C stops it. Point a profile at it with:")
        echo(profile_line("gripper", "modbus-valve", f"port: {emulator.port}, slave_id: {slave_id}, valve: {valve}, "
                          f"{outputs}, open_input: 0, closed_input: 1, pressure_input: 2"))
        serve_until_stopped(emulator, duration_s=duration_s, poll_s=0.1)
        echo(f"stopped after {len(emulator.requests)} Modbus requests")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.emulators.modbus_io [--slave-id 1] [--valve double] [--part-mm 40]``"""
    ap = Parser(prog="python -m drivers.emulators.modbus_io", description=__doc__.splitlines()[0])
    ap.add_argument("--slave-id", type=int, default=1)
    ap.add_argument("--valve", choices=["single", "double"], default="single")
    ap.add_argument("--rest", choices=["closed", "open"], default="closed")
    ap.add_argument("--part-mm", type=positive, help="put a part this wide between the fingers")
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    a = ap.parse_args(argv)
    return run_cli(a.slave_id, a.valve, a.rest, a.part_mm, a.duration)


if __name__ == "__main__":
    raise SystemExit(main())
