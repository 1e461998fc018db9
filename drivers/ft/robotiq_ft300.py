"""Robotiq FT 300 over RS-485: Modbus RTU to identify the sensor and start it, then its 100 Hz binary stream.

Wire format (``docs/protocols.md``, "Robotiq FT 300"): 19200 baud 8N1, Modbus slave 9. Function 03 reads
the firmware (registers 500–502: three ASCII letters starting with 'F', then three version bytes) and the
serial number (510–513); function 16 writing 0x0200 to register 410 starts the stream. A stream frame is 16
bytes: ``20 4E``, six little-endian int16 (Fx, Fy, Fz in 0.01 N; Mx, My, Mz in 0.001 N·m) and the
CRC-16/MODBUS of the first 14 bytes, low byte first. About 50 bytes of 0xFF stop the stream; the sensor speaks
Modbus again ~100 ms later. A sensor streams from power-up, so `configure` stops a running stream first.

Two things Robotiq's own driver (``rq_sensor_com``, in Robotiq's ROS packages) does, and this one does too:
it sends the jam again until the line is silent (``rq_com_stop_stream_after_boot``), since one jam does not
always stop a sensor that is still booting; here at most `JAM_TRIES` jams, then a `DriverError` naming the
port. And a stream start whose echo is lost or garbled counts as started when stream frames follow
(``rq_com_start_stream``); here they must pass their CRC, so line noise is not taken for a stream.

A reader thread parses the stream and keeps the newest sample, so `read` never waits on the port. It is a
fault (read raises) when no valid frame arrived for ``stale_after`` or more than ``max_bad_crc_per_s`` CRCs
failed within one second; faults latch until the driver is closed.
"""

from __future__ import annotations

import os
import struct
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, TypeVar

import minimalmodbus
import numpy as np
import serial
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers import serial_link
from drivers.serial_link import crc16_modbus as crc16_modbus
from drivers.serial_link import with_crc
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.hal import DriverContext, ForceTorqueSensor, WrenchSample
from ftgrasp.quantities import Frequency, Time

Array = NDArray[np.float64]
T = TypeVar("T")

NOMINAL_RATE_HZ = 100.0
HEADER = b"\x20\x4e"
FRAME_LEN = 16
JAM = b"\xff" * 50
JAM_SETTLE_S = 0.1  # the sensor needs this long after the jam before it answers Modbus
JAM_TRIES = 5  # jams sent before a sensor that keeps streaming is refused: the 5 tries Robotiq's driver gives
SILENCE_S = 0.05  # a line quiet this long has stopped streaming: 5 frame periods at 100 Hz, past the FTDI
#                   adapter's default 16 ms latency timer
REG_WRENCH, REG_FIRMWARE, REG_SERIAL, REG_OUTPUT = 180, 500, 510, 410
OUTPUT_STREAM = 0x0200
#: Counts per N (forces) and per N·m (torques).
SCALE = np.array([100.0, 100.0, 100.0, 1000.0, 1000.0, 1000.0])
_WRENCH = struct.Struct("<6h")
_BAD_CRC_WINDOW_S = 1.0
#: The window over which a running stream's rate is judged (s): ten frames at the 10 Hz a stream slowed tenfold
#: keeps, against the 100 it should hold.
_RATE_WINDOW_S = 1.0
_READ_POLL_S = 0.02  # the reader thread's longest block, so close() never waits longer than this


def encode_frame(wrench: Array | list[float] | tuple[float, ...]) -> bytes:
    """One 16-byte stream frame for ``wrench`` (fx, fy, fz in N, tx, ty, tz in N·m), clipped to int16."""
    raw = np.clip(np.rint(np.asarray(wrench, dtype=float) * SCALE), -32768, 32767).astype(int)
    return with_crc(HEADER + _WRENCH.pack(*(int(v) for v in raw)))


def _decode(frame: bytes | bytearray) -> Array:
    wrench: Array = np.array(_WRENCH.unpack_from(frame, 2), dtype=float) / SCALE
    return wrench


class ParsedFrames(NamedTuple):
    """What `parse_frames` took out of a buffer."""

    wrenches: list[Array]
    """One (6,) wrench per valid frame, in arrival order (N, N·m)."""
    bad_crc: int
    """Candidate frames (a ``20 4E`` pair and 14 more bytes) whose CRC failed: corrupted frames, or the header
    pair showing up in noise."""
    discarded: int
    """Bytes thrown away while resynchronising."""


def parse_frames(buffer: bytearray) -> ParsedFrames:
    """Take every complete stream frame out of ``buffer`` (consumed in place), keeping an incomplete tail.

    A frame is accepted only when its CRC matches: ``20 4E`` also occurs inside data (Fx = 200.00 N is
    ``20 4E``), so after a CRC failure the scan resumes one byte after the rejected header rather than a frame
    later. After a valid frame it resumes right behind it, so header pairs inside valid data are never tried.
    """
    wrenches: list[Array] = []
    bad = 0
    pos = 0
    n = len(buffer)
    while True:
        start = buffer.find(HEADER, pos)
        if start < 0:
            keep = n - 1 if n > pos and buffer[n - 1] == HEADER[0] else n  # a lone 0x20 may start a header
            break
        if start + FRAME_LEN > n:
            keep = start
            break
        frame = bytes(buffer[start:start + FRAME_LEN])
        if crc16_modbus(frame[:14]) == frame[14] | frame[15] << 8:
            wrenches.append(_decode(frame))
            pos = start + FRAME_LEN
        else:
            bad += 1
            pos = start + 1
    del buffer[:keep]
    return ParsedFrames(wrenches, bad, keep - FRAME_LEN * len(wrenches))


def _saturated(wrench: Array) -> bool:
    # The gauges' rated range (300 N, 30 N·m) is below what int16 holds; a value at the int16 limit is clipped.
    return bool(np.any(np.abs(np.rint(wrench * SCALE)) >= 32767))


def open_port(url: str, baudrate: int = 19200, timeout_s: float = 0.2) -> Any:
    """Open the sensor's port at 8N1 (`drivers.serial_link.open_port`, FT 300 defaults); raise `DriverError`
    saying what to check. Returns the pyserial port object (exclusively locked when it is a local device)."""
    return serial_link.open_port(url, baudrate, timeout_s)


class FT300Modbus:
    """The FT 300's Modbus RTU side on an open pyserial port (minimalmodbus 2.1 takes the port object itself,
    so URLs work). Only usable while the sensor is not streaming. Errors are `DriverError`s naming the slave,
    the baud rate and the port."""

    def __init__(self, port: Any, slave_id: int = 9) -> None:
        self.port = port
        self.slave_id = slave_id
        self.instrument = minimalmodbus.Instrument(port, slave_id, close_port_after_each_call=False)

    def firmware(self) -> str:
        """Registers 500–502: three letters and three version numbers, shown as ``FTS-3.0.1``."""
        raw = self._regs_bytes(REG_FIRMWARE, 3, "the firmware version read")
        return f"{_ascii(raw[:3])}-{raw[3]}.{raw[4]}.{raw[5]}"

    def serial_number(self) -> str:
        """Registers 510–513: three letters, then a 32-bit number (low word first), shown as ``ABC-0042``."""
        raw = self._regs_bytes(REG_SERIAL, 4, "the serial number read")
        number = int.from_bytes(raw[6:8] + raw[4:6], "big")
        return f"{_ascii(raw[:3])}-{number:04d}" if number else "unknown"

    def read_wrench(self) -> Array:
        """Poll registers 180–185 (function 03, ``09 03 00 B4 00 06 84 A6``): the wrench in N, N·m."""
        regs = self._call("the wrench poll", lambda: self.instrument.read_registers(REG_WRENCH, 6))
        signed = [r - 0x10000 if r & 0x8000 else r for r in regs]
        wrench: Array = np.array(signed, dtype=float) / SCALE
        return wrench

    def start_stream(self) -> None:
        """Write 0x0200 to register 410 (function 16, ``09 10 01 9A 00 01 02 02 00 CD CA``); waits for the echo."""
        self._call("the stream start",
                   lambda: self.instrument.write_register(REG_OUTPUT, OUTPUT_STREAM, functioncode=16))

    def _regs_bytes(self, first: int, count: int, what: str) -> bytes:
        regs = self._call(what, lambda: self.instrument.read_registers(first, count))
        return b"".join(int(r).to_bytes(2, "big") for r in regs)

    def _call(self, what: str, request: Callable[[], T]) -> T:
        where = f"slave {self.slave_id} at {self.port.baudrate} baud on {self.port.port}"
        try:
            return request()
        except minimalmodbus.NoResponseError as exc:
            raise DeviceTimeout(f"no answer from {where} ({what}): check the slave id, the baud rate and the "
                                "RS-485 wiring (and the sensor's 24 V supply)") from exc
        except minimalmodbus.InvalidResponseError as exc:
            raise DriverError(f"garbled answer from {where} ({what}: {exc}): check the baud rate, the RS-485 "
                              f"wiring, and that no other device uses slave id {self.slave_id}") from exc
        except minimalmodbus.SlaveReportedException as exc:
            raise DriverError(f"{where} refused {what} ({exc}): is this a Robotiq FT 300?") from exc
        except (minimalmodbus.ModbusException, serial.SerialException, OSError) as exc:
            raise DriverError(f"{what} failed on {self.port.port}: {exc}: check the USB adapter and cable") from exc


def _ascii(raw: bytes) -> str:
    return raw.decode("ascii", errors="replace").strip("\x00 ")


class RobotiqFT300Options(BaseModel):
    """Options of ``robotiq-ft300``; times accept units (``"160 ms"``), plain numbers are seconds / Hz."""

    model_config = ConfigDict(extra="forbid")

    port: str = Field(description="pyserial URL: /dev/ttyUSB0, /dev/serial/by-id/..., socket://host:port, "
                                  "rfc2217://host:port")
    slave_id: int = Field(9, ge=1, le=247, description="Modbus slave address")
    baudrate: int = Field(19200, gt=0, description="bit/s")
    timeout_s: Time = Field(0.2, gt=0, description="Modbus answer timeout (s)")
    stale_after: Time = Field(0.16, gt=0, description="no valid frame for this long is a fault (s)")
    max_bad_crc_per_s: int = Field(20, ge=0, description="more bad CRCs than this within 1 s is a fault")
    min_rate_hz: Frequency = Field(20.0, ge=0, description="a start-up stream rate below this fails configure")
    rate_check_s: Time = Field(0.5, ge=0, description="how long configure measures the stream rate (s); 0: skip")


class FT300RateWarning(RuntimeWarning):
    """The stream runs well under 100 Hz: on Linux, almost always the FTDI adapter's 16 ms latency timer."""


@dataclass(frozen=True)
class StreamStats:
    """Link health since configure: valid ``frames``, failed CRCs, bytes dropped resynchronising, and the
    rate measured at start-up (Hz, None when not measured)."""

    frames: int
    bad_crc: int
    discarded_bytes: int
    start_rate_hz: float | None


class RobotiqFT300(ForceTorqueSensor):
    """Robotiq FT 300 on RS-485 (``robotiq-ft300``): the streamed wrench, newest sample first.

    ``configure`` opens the port, stops a stream left running, identifies the sensor, starts the stream and
    measures its rate (warning with `FT300RateWarning` below 90 Hz, failing below ``min_rate_hz``). ``read``
    returns the newest frame: ``stamp`` is its arrival (``time.monotonic()``, s), ``seq`` counts valid frames.
    ``close`` stops the stream with the 0xFF jam.
    """

    Options: ClassVar[type[BaseModel]] = RobotiqFT300Options

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name)
        if not isinstance(self.options, RobotiqFT300Options):
            raise DriverError(f"{self.name}: options must be RobotiqFT300Options, not {type(self.options).__name__}")
        self.opts: RobotiqFT300Options = self.options
        self._port: Any = None
        self._streaming = False
        self._firmware: str | None = None
        self._serial_number: str | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: WrenchSample | None = None
        self._seq = 0
        self._bad_crc = 0
        self._discarded = 0
        self._bad_times: deque[float] = deque()
        self._frame_times: deque[float] = deque()  # valid frames' arrivals over the last `_RATE_WINDOW_S`
        self._first_frame: float | None = None
        self._fault: tuple[type[DriverError], str, BaseException | None] | None = None
        self._start_rate: float | None = None
        self._stream_start: str | None = None
        self._jams_at_start = 0

    # --- lifecycle ---------------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        o = self.opts
        self._port = self._err(lambda: open_port(o.port, o.baudrate, o.timeout_s))
        try:
            self._stop_running_stream()
            link = FT300Modbus(self._port, o.slave_id)
            firmware = self._err(link.firmware)
            if not firmware.startswith("F"):
                raise DriverError(f"{self.name}: slave {o.slave_id} on {o.port} reports firmware {firmware!r}, "
                                  "not an FT 300's ('F...'): check the slave id and that this is the sensor's port")
            self._firmware = firmware
            self._serial_number = self._err(link.serial_number)
            self._streaming = True  # from here on, close with the jam even if the echo gets lost
            echo_error: DriverError | None = None
            try:
                self._err(link.start_stream)
            except DriverError as exc:  # the echo was lost or garbled: the stream may have started all the same
                echo_error = exc
            self._port.timeout = _READ_POLL_S
            self._thread = threading.Thread(target=self._reader, name=f"{self.name} reader", daemon=True)
            self._thread.start()
            self._wait_first_frame(echo_error)
            if o.rate_check_s > 0:
                self._check_rate(o.rate_check_s)
        except BaseException:
            self._shutdown()
            raise

    def _on_close(self) -> None:
        self._shutdown()

    def identity(self) -> dict[str, Any]:
        """Model, firmware and serial number as the sensor reports them, how its stream started and how many
        jams it took to stop the one it was sending at configure (None before configure)."""
        return {"driver": self.name, "model": "Robotiq FT 300", "firmware": self._firmware,
                "serial": self._serial_number, "port": self.opts.port, "slave_id": self.opts.slave_id,
                "stream_start": self._stream_start, "jams_at_start": self._jams_at_start}

    def stats(self) -> StreamStats:
        """Counters of the link since configure."""
        with self._lock:
            return StreamStats(self._seq, self._bad_crc, self._discarded, self._start_rate)

    # --- reading -----------------------------------------------------------------------------------------
    def _read(self) -> WrenchSample:
        now = time.monotonic()
        with self._lock:
            if self._fault is None:
                age = now - self._latest.stamp if self._latest is not None else float("inf")
                if age > self.opts.stale_after:
                    self._fault = (DeviceTimeout, self._stall_message(age), None)
            if self._fault is not None:
                cls, msg, cause = self._fault
                raise cls(msg) from cause
            s = self._latest
            assert s is not None
            return WrenchSample(s.wrench.copy(), s.stamp, s.seq, s.saturated, s.status)

    def _reader(self) -> None:
        buffer = bytearray()
        port = self._port
        try:
            while not self._stop.is_set():
                chunk = port.read(max(1, port.in_waiting))
                if not chunk:
                    continue
                now = time.monotonic()
                buffer += chunk
                self._ingest(parse_frames(buffer), now)
        except Exception as exc:  # the adapter was unplugged, the server went away, ...
            with self._lock:
                if self._fault is None:
                    self._fault = (DriverError, f"{self.name}: the link to {self.opts.port} failed while "
                                   f"streaming ({exc}): check the USB adapter and cable", exc)

    def _ingest(self, parsed: ParsedFrames, now: float) -> None:
        with self._lock:
            self._discarded += parsed.discarded
            if parsed.bad_crc:
                self._bad_crc += parsed.bad_crc
                self._bad_times.extend([now] * parsed.bad_crc)
            while self._bad_times and self._bad_times[0] < now - _BAD_CRC_WINDOW_S:
                self._bad_times.popleft()
            if len(self._bad_times) > self.opts.max_bad_crc_per_s and self._fault is None:
                self._fault = (DriverError, f"{self.name}: {len(self._bad_times)} bad CRCs within 1 s (max "
                               f"{self.opts.max_bad_crc_per_s}): the stream is corrupted; check the RS-485 wiring "
                               f"and termination, the baud rate ({self.opts.baudrate}) and noise near the cable",
                               None)
            for wrench in parsed.wrenches:
                if self._latest is not None and now - self._latest.stamp > self.opts.stale_after \
                        and self._fault is None:
                    self._fault = (DeviceTimeout, self._stall_message(now - self._latest.stamp), None)
                self._seq += 1
                self._latest = WrenchSample(wrench, now, self._seq, _saturated(wrench))
                self._frame_times.append(now)
            if parsed.wrenches:
                self._check_running_rate(now)

    def _check_running_rate(self, now: float) -> None:
        """A stream that slows down while it runs (frames still arriving within ``stale_after``, so the stall
        check does not see it): fewer than ``min_rate_hz`` valid frames over the last `_RATE_WINDOW_S` is the
        fault configure refuses at start-up. Caller holds the lock."""
        if self._first_frame is None:
            self._first_frame = now
        while self._frame_times and self._frame_times[0] <= now - _RATE_WINDOW_S:
            self._frame_times.popleft()
        rate = len(self._frame_times) / _RATE_WINDOW_S
        if (self.opts.min_rate_hz > 0 and now - self._first_frame >= _RATE_WINDOW_S and rate < self.opts.min_rate_hz
                and self._fault is None):
            self._fault = (DeviceTimeout, f"{self.name}: the stream slowed to {rate:g} frames/s over the last "
                           f"{_RATE_WINDOW_S:g} s (min_rate_hz {self.opts.min_rate_hz:g}; it streams 100) on "
                           f"{self.opts.port}: check the cable and the baud rate, and that nothing else shares the "
                           "port", None)

    def _stall_message(self, age: float) -> str:
        bad = f"; {len(self._bad_times)} bad CRCs in the last second" if self._bad_times else ""
        return (f"{self.name}: the stream stalled: no valid frame for {age * 1e3:.0f} ms (limit "
                f"{self.opts.stale_after * 1e3:.0f} ms) on {self.opts.port}{bad}: check the cable, the sensor's "
                "24 V supply, and that no other program stopped the stream")

    # --- helpers -----------------------------------------------------------------------------------------
    def _err(self, call: Callable[[], T]) -> T:
        try:
            return call()
        except DriverError as exc:
            raise type(exc)(f"{self.name}: {exc}") from exc.__cause__

    def _stop_running_stream(self) -> None:
        """A sensor streams from power-up (and after a crashed client): while bytes arrive, jam and listen again,
        up to `JAM_TRIES` jams; `DriverError` naming the port when the line never goes silent."""
        port = self._port
        port.reset_input_buffer()
        timeout = port.timeout
        port.timeout = SILENCE_S
        jams = 0
        try:
            while port.read(64):
                if jams == JAM_TRIES:
                    raise DriverError(
                        f"{self.name}: {self.opts.port} kept sending after {JAM_TRIES} stop jams (50 bytes of 0xFF "
                        f"each, {JAM_SETTLE_S * 1e3:.0f} ms apart): power-cycle the sensor, and check that no other "
                        "device talks on this RS-485 line")
                send_jam(port)
                jams += 1
                port.reset_input_buffer()  # what was on its way before the sensor stopped
        except (serial.SerialException, OSError) as exc:
            raise DriverError(f"{self.name}: stopping the stream failed on {self.opts.port}: {exc}: check the USB "
                              "adapter and cable") from exc
        finally:
            port.timeout = timeout
        self._jams_at_start = jams

    def _wait_first_frame(self, echo_error: DriverError | None = None) -> None:
        """Wait for the first valid frame. With ``echo_error`` (the stream start's echo was lost or garbled) a
        frame that passes its CRC still proves the stream started; none is ``echo_error`` itself."""
        wait_s = max(self.opts.timeout_s, 3 * self.opts.stale_after)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._latest is not None or self._fault is not None:
                    break
            time.sleep(0.002)
        with self._lock:
            started = self._latest is not None
        if not started:
            if echo_error is not None:
                raise type(echo_error)(f"{echo_error}; no valid stream frame followed within "
                                       f"{wait_s * 1e3:.0f} ms either") from echo_error.__cause__
            raise DeviceTimeout(f"{self.name}: the sensor acknowledged the stream start but sent no valid frame "
                                f"on {self.opts.port}: check the baud rate and the RS-485 wiring")
        self._stream_start = ("acknowledged" if echo_error is None
                              else "echo lost or garbled; stream frames passed their CRC")
        self._read()  # raises a fault found meanwhile

    def _check_rate(self, window_s: float) -> None:
        first = self._read()
        time.sleep(window_s)
        last = self._read()
        if last.stamp <= first.stamp:
            return
        rate = (last.seq - first.seq) / (last.stamp - first.stamp)
        with self._lock:
            self._start_rate = rate
        if rate >= 0.9 * NOMINAL_RATE_HZ:
            return
        dev = os.path.basename(os.path.realpath(self.opts.port)) if "://" not in self.opts.port else ""
        dev = dev if dev.startswith("ttyUSB") else "ttyUSB0"
        now = _latency_timer_ms(dev)
        msg = (f"{self.name}: stream at {rate:.0f} Hz, expected {NOMINAL_RATE_HZ:.0f} Hz: set the FTDI latency "
               f"timer to 1 ms (echo 1 > /sys/bus/usb-serial/devices/{dev}/latency_timer)"
               + (f"; it is {now} ms now" if now is not None else ""))
        if rate < self.opts.min_rate_hz:
            raise DriverError(f"{msg} (below min_rate_hz {self.opts.min_rate_hz:g})")
        warnings.warn(msg, FT300RateWarning, stacklevel=4)

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        port, self._port = self._port, None
        if port is None:
            return
        try:
            if self._streaming:
                send_jam(port)
        except (serial.SerialException, OSError):
            pass  # the port is gone; there is nothing left to stop
        finally:
            self._streaming = False
            port.close()


def send_jam(port: Any) -> None:
    """Stop the stream: write the 0xFF jam on an open port, drain it, and wait the ~100 ms the sensor needs
    before it answers Modbus again."""
    port.write(JAM)
    port.flush()
    time.sleep(JAM_SETTLE_S)


def _latency_timer_ms(dev: str) -> int | None:
    try:
        with open(f"/sys/bus/usb-serial/devices/{dev}/latency_timer", encoding="ascii") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def measure_stream(driver: ForceTorqueSensor, seconds: float = 1.0, poll_s: float = 0.001) -> dict[str, float]:
    """Read ``driver`` every ``poll_s`` for ``seconds`` and report what a control loop would see.

    ``rate_hz``: new samples per second, from the samples' ``seq`` and ``stamp``; ``age_ms_p50/p99/max``: how
    old the newest sample was at each read (ms; ``stamp`` must be ``time.monotonic()``); ``reads``: polls made.
    """
    ages: list[float] = []
    first: WrenchSample | None = None
    last: WrenchSample | None = None
    end = time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        s = driver.read()
        ages.append(time.monotonic() - s.stamp)
        first = first or s
        last = s
        time.sleep(max(0.0, poll_s - (time.monotonic() - now)))
    if first is None or last is None or last.stamp <= first.stamp:
        return {"rate_hz": 0.0, "age_ms_p50": float("nan"), "age_ms_p99": float("nan"),
                "age_ms_max": float("nan"), "reads": float(len(ages))}
    a = np.asarray(ages) * 1e3
    return {"rate_hz": (last.seq - first.seq) / (last.stamp - first.stamp),
            "age_ms_p50": float(np.percentile(a, 50)), "age_ms_p99": float(np.percentile(a, 99)),
            "age_ms_max": float(a.max()), "reads": float(len(a))}
