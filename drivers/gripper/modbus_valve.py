"""A pneumatic valve gripper on a Modbus RTU digital I/O module (RS-485): the ``modbus-valve`` driver.

Wire format (``docs/protocols.md``, "Pneumatic gripper"): 9600 baud 8N1 by default; the solenoid outputs
are coils, written with function 05 (one coil, ``FF00`` on / ``0000`` off) or 15 (adjacent coils in one
request, used for the two coils of a double-solenoid valve); the switches are discrete inputs, read with
function 02 in one request spanning the lowest to the highest input used. Addresses are vendor-specific: they
are options (protocol addresses, counted from 0, not the 1xxxx/0xxxx register numbers of some manuals).
minimalmodbus does the framing on a pyserial URL, so a TCP serial server (``socket://``, ``rfc2217://``) works.

``configure`` opens the port, reads the coils back (function 01) and adopts the command they stand for (so
nothing moves), reads the inputs once, then polls them every ``poll_period`` in a background thread: `read`
returns the newest poll without waiting on the bus (at 9600 baud one poll takes about 20 ms). It raises the
last error when no poll has succeeded for ``stale_after``. ``deactivate`` and ``close`` never write a coil
(except to end a double-solenoid pulse in progress). The module has no fail-safe this driver can set: if the
controller dies, the coils keep their state (many modules have a vendor-specific communication watchdog that
switches them off; with a single-solenoid valve at ``rest: closed`` that still holds the part).

With ``opening`` (its two-point calibration) set, the finger opening is the input register ``opening_register``
(function 04; ``opening_signed`` for a module that sends it as a signed 16-bit value), read in the same poll as
the switches.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Literal, TypeVar

import minimalmodbus
import serial
from pydantic import BaseModel, Field, model_validator

from drivers.gripper.valve import ValveGripper, ValveOptions
from drivers.serial_link import open_port
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.quantities import Time

T = TypeVar("T")


class ModbusValveOptions(ValveOptions):
    """Options of ``modbus-valve``: the serial link, the module's slave id, and the valve (outputs are coil
    addresses, inputs discrete-input addresses, from 0). Times accept units; plain numbers are seconds."""

    port: str = Field(description="pyserial URL: /dev/ttyUSB0, /dev/serial/by-id/..., socket://host:port, "
                                  "rfc2217://host:port")
    slave_id: int = Field(1, ge=1, le=247, description="the module's Modbus slave address")
    baudrate: int = Field(9600, gt=0, description="bit/s")
    parity: Literal["N", "E", "O"] = Field("N", description="N (none), E (even) or O (odd)")
    stopbits: Literal[1, 2] = Field(1, description="1 or 2")
    timeout_s: Time = Field(0.1, gt=0, description="s to wait for each answer")
    poll_period: Time = Field(0.05, gt=0, description="how often the inputs are read in the background (s)")
    stale_after: Time = Field(0.3, gt=0, description="read() fails when no poll has succeeded for this long (s)")
    opening_register: int = Field(0, ge=0, le=0xFFFF, description="with `opening`: the input register (function "
                                                                  "04, protocol address from 0) of the opening")
    opening_signed: bool = Field(False, description="with `opening`: the register is a signed 16-bit value")

    @model_validator(mode="after")
    def _times(self) -> ModbusValveOptions:
        if self.stale_after <= self.poll_period + self.timeout_s:
            raise ValueError(f"stale_after ({self.stale_after:g} s) must exceed poll_period + timeout_s "
                             f"({self.poll_period + self.timeout_s:g} s)")
        return self


class ModbusValveGripper(ValveGripper):
    """A 5/2-valve gripper on a Modbus RTU I/O module (``modbus-valve``); see the module docstring.

    ``read`` returns the newest background poll (``stamp`` its completion, ``time.monotonic()`` s). Raises
    `DeviceTimeout` when the module does not answer (check the slave id, the baud rate, the wiring) and
    `DriverError` for a missing port, a garbled answer or an address the module refuses.
    """

    Options: ClassVar[type[BaseModel]] = ModbusValveOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        opts = self.options
        assert isinstance(opts, ModbusValveOptions)
        self.opts: ModbusValveOptions = opts
        self._port: Any = None
        self._instrument: minimalmodbus.Instrument | None = None
        self._poll_lock = threading.Lock()  # guards the poll results below
        self._inputs: dict[int, bool] = {}
        self._counts: int | None = None
        self._stamp = -math.inf
        self._poll_error: DriverError | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle -----------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        o = self.opts
        try:
            self._port = open_port(o.port, o.baudrate, o.timeout_s, parity=o.parity, stopbits=o.stopbits,
                                   adapter="RS-485 adapter")
        except DriverError as exc:
            raise DriverError(f"{self.name}: {exc}") from exc.__cause__
        try:
            self._instrument = minimalmodbus.Instrument(self._port, o.slave_id, close_port_after_each_call=False)
            outputs = self.valve.outputs
            first = min(outputs)
            coils = self._call("the coil read-back (function 01)",
                               lambda i: i.read_bits(first, max(outputs) - first + 1, functioncode=1))
            self._adopt_outputs({a: bool(coils[a - first]) for a in outputs})
            self._poll()
            if self._poll_error is not None:
                raise self._poll_error
            self._stop.clear()
            self._thread = threading.Thread(target=self._poller, name=f"{self.name} poller", daemon=True)
            self._thread.start()
        except BaseException:
            self._shutdown()
            raise

    def _on_close(self) -> None:
        self._finish_pulse()
        self._shutdown()

    def identity(self) -> dict[str, Any]:
        """Port, slave id, serial settings and the valve's wiring (a Modbus I/O module has no standard identity)."""
        o = self.opts
        return {**super().identity(), "model": "Modbus RTU digital I/O", "port": o.port, "slave_id": o.slave_id,
                "serial": f"{o.baudrate} 8{o.parity}{o.stopbits}"}

    # --- inputs --------------------------------------------------------------------------------------
    def _poll(self) -> None:
        inputs = self.valve.inputs
        first = min(inputs)
        try:
            bits = self._call("the input read (function 02)",
                              lambda i: i.read_bits(first, max(inputs) - first + 1, functioncode=2))
        except DriverError as exc:
            with self._poll_lock:
                self._poll_error = exc
            return
        levels = {a: bool(bits[a - first]) for a in inputs}
        counts = None
        if self.valve.opening is not None:
            o = self.opts
            try:
                counts = self._call(f"the opening's input register {o.opening_register} read (function 04)",
                                    lambda i: int(i.read_register(o.opening_register, 0, functioncode=4,
                                                                  signed=o.opening_signed)))
            except DriverError as exc:
                with self._poll_lock:
                    self._poll_error = exc
                return
        with self._poll_lock:
            self._inputs, self._counts, self._stamp, self._poll_error = levels, counts, time.monotonic(), None

    def _poller(self) -> None:
        next_poll = time.monotonic()
        while not self._stop.is_set():
            next_poll += self.opts.poll_period
            self._poll()
            delay = next_poll - time.monotonic()
            if delay < 0:  # late (a slow answer, a long write): skip, never burst
                next_poll, delay = time.monotonic(), 0.0
            self._stop.wait(delay)

    def _get_inputs(self) -> tuple[Mapping[int, bool], float]:
        with self._poll_lock:
            levels, stamp, error = self._inputs, self._stamp, self._poll_error
        age = time.monotonic() - stamp
        if age > self.opts.stale_after:
            detail = f": {error}" if error is not None else ""
            cls = type(error) if error is not None else DeviceTimeout
            raise cls(f"{self.name}: no input poll succeeded for {age * 1e3:.0f} ms (limit "
                      f"{self.opts.stale_after * 1e3:.0f} ms){detail}") from error
        return levels, stamp

    def _get_opening_counts(self) -> int | None:
        if self.valve.opening is None:
            return None
        with self._poll_lock:
            return self._counts  # as fresh as the inputs, which `_get_inputs` has just checked

    def _opening_source(self) -> str:
        return f"Modbus input register {self.opts.opening_register}, two-point calibration"

    # --- outputs -------------------------------------------------------------------------------------
    def _set_outputs(self, levels: Mapping[int, bool]) -> None:
        addresses = sorted(levels)
        if len(addresses) > 1 and addresses[-1] - addresses[0] == len(addresses) - 1:
            values = [int(levels[a]) for a in addresses]
            self._call("the coil write (function 15)", lambda i: i.write_bits(addresses[0], values))
            return
        for address in sorted(addresses, key=lambda a: levels[a]):  # off before on: never two coils at once
            self._write_coil(address, levels[address])

    def _write_coil(self, address: int, on: bool) -> None:
        self._call(f"the coil {address} write (function 05)",
                   lambda i: i.write_bit(address, int(on), functioncode=5))

    # --- helpers -------------------------------------------------------------------------------------
    def _call(self, what: str, request: Callable[[minimalmodbus.Instrument], T]) -> T:
        o = self.opts
        where = f"slave {o.slave_id} at {o.baudrate} baud 8{o.parity}{o.stopbits} on {o.port}"
        with self._io_lock:
            instrument = self._instrument
            if instrument is None:
                raise DriverError(f"{self.name}: {what} after close")
            try:
                return request(instrument)
            except minimalmodbus.NoResponseError as exc:
                raise DeviceTimeout(f"{self.name}: no answer from {where} ({what}): check the slave id, the baud "
                                    "rate and parity, the RS-485 wiring (A/B swapped?, termination) and the "
                                    "module's supply") from exc
            except minimalmodbus.IllegalRequestError as exc:
                raise DriverError(f"{self.name}: {where} refused {what} as an illegal address or value ({exc}): "
                                  "check the coil and input addresses against the module's manual (protocol "
                                  "addresses count from 0)") from exc
            except minimalmodbus.SlaveReportedException as exc:
                raise DriverError(f"{self.name}: {where} refused {what} ({exc}): does this module support "
                                  "functions 01, 02, 05 and 15?") from exc
            except minimalmodbus.InvalidResponseError as exc:
                raise DriverError(f"{self.name}: garbled answer from {where} ({what}: {exc}): check the baud rate "
                                  f"and parity, the RS-485 wiring, and that no other device uses slave id "
                                  f"{o.slave_id}") from exc
            except (minimalmodbus.ModbusException, serial.SerialException, OSError) as exc:
                raise DriverError(f"{self.name}: {what} failed on {o.port}: {exc}: check the USB adapter and "
                                  "cable") from exc

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._io_lock:
            self._instrument = None
            port, self._port = self._port, None
        if port is not None:
            port.close()
