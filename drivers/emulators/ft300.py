"""A Robotiq FT 300 on a pseudo-terminal: Modbus RTU until told to stream, then 16-byte frames at 100 Hz.

The driver opens `FT300Emulator.port` (the pty's slave, e.g. ``/dev/pts/7``) exactly as it would open
``/dev/ttyUSB0``. The emulator answers function 03 reads of the wrench (180–185), the acceleration (190–192),
the firmware (500–502) and the serial number (510–513), echoes the function-16 write of 0x0200 to register 410
and then streams frames from a wrench source until it sees a run of 0xFF bytes (the jam), after which it
speaks Modbus again. Faults a real link shows can be injected: bad CRCs, silence, a slow rate (the FTDI latency
timer), garbage between frames, a different slave id, jams that do not stop the stream (`ignore_jams`: a sensor
still booting) and a stream start whose echo is lost or garbled while the stream starts (`drop_start_echo`).
`inject_bad_crc` and `garble` return a `threading.Event` that is set once the last of those frames has been
written, so a test waits for the fault to have happened instead of sleeping. Runs of 0xFF separated by more than
50 ms of silence count as separate jams.

There is no baud-rate pacing: bytes arrive as fast as the pty moves them (19200 baud would take 8.3 ms per
frame). Requests with a valid CRC are kept in `requests`, so a test can check the driver's bytes.
"""

from __future__ import annotations

import os
import random
import select
import struct
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from drivers.emulators.base import (
    Parser,
    PtyEmulator,
    finite,
    non_negative,
    positive,
    profile_line,
    serve_until_stopped,
)
from drivers.emulators.sources import ConstantWrench, ReplayWrench, SpringContact, WrenchSource
from drivers.ft.robotiq_ft300 import OUTPUT_STREAM, REG_OUTPUT, SCALE, encode_frame
from drivers.serial_link import crc16_modbus, with_crc

JAM_RUN = 10  # this many 0xFF bytes in a row stop the stream
_MODBUS_GAP_S = 0.05  # a partial request older than this is dropped (RTU frames end with a silence)
_TICK_S = 0.01


class FT300Emulator(PtyEmulator):
    """An FT 300 played on a pty, in a thread. ``source(t)`` gives the wrench (N, N·m) at t s after `start`.

    ``firmware`` is three letters, a dash and three numbers (registers 500–502); ``serial_number`` three
    letters, a dash and a number (510–513). ``streaming_at_boot`` starts in stream mode, as a powered-up
    sensor does.
    """

    record_errors = False  # an exception in the device loop ends the thread, printed by Python

    def __init__(self, source: WrenchSource | None = None, slave_id: int = 9, rate_hz: float = 100.0,
                 firmware: str = "FTS-3.0.5", serial_number: str = "RFT-2718", streaming_at_boot: bool = False,
                 seed: int = 0) -> None:
        super().__init__()
        self.source: WrenchSource = source if source is not None else ConstantWrench()
        self._lock = threading.Lock()
        self._slave_id = slave_id
        self._period = 1.0 / rate_hz
        self._streaming = streaming_at_boot
        self._rng = random.Random(seed)
        self._registers = self._static_registers(firmware, serial_number)
        self._bad_crc_left = 0
        self._garble_left = 0
        self._bad_crc_sent = 0
        self._garbled_sent = 0
        # (count of bad-CRC / garbled frames sent by then, event): set when the count is reached
        self._bad_crc_waiters: list[tuple[int, threading.Event]] = []
        self._garble_waiters: list[tuple[int, threading.Event]] = []
        self._silent_until = 0.0
        self._requests: list[bytes] = []
        self._jams = 0
        self._jams_to_ignore = 0
        self._echo_fault: str | None = None  # "lost" or "garbled": the next stream start's echo
        self._frames_sent = 0
        self._dropped = 0
        self._t0 = time.monotonic()

    @staticmethod
    def _static_registers(firmware: str, serial_number: str) -> dict[int, int]:
        letters, _, version = firmware.partition("-")
        fw = letters[:3].encode("ascii").ljust(3, b"\0") + bytes(int(v) for v in version.split(".")[:3])
        letters, _, number = serial_number.partition("-")
        n = int(number)
        sn = letters[:3].encode("ascii").ljust(4, b"\0") + (n & 0xFFFF).to_bytes(2, "big") + (n >> 16).to_bytes(
            2, "big")
        regs = {500 + i: int.from_bytes(fw[2 * i:2 * i + 2], "big") for i in range(3)}
        regs.update({510 + i: int.from_bytes(sn[2 * i:2 * i + 2], "big") for i in range(4)})
        regs.update({190: 0, 191: 0, 192: 0, REG_OUTPUT: 0})
        return regs

    # --- public API --------------------------------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        with self._lock:
            return self._streaming

    @property
    def requests(self) -> list[bytes]:
        """Every Modbus request with a valid CRC received so far (any slave id), raw bytes."""
        with self._lock:
            return list(self._requests)

    @property
    def jams(self) -> int:
        """How many runs of 0xFF (the stop-stream jam) were received."""
        with self._lock:
            return self._jams

    @property
    def frames_sent(self) -> int:
        with self._lock:
            return self._frames_sent

    def inject_bad_crc(self, n: int) -> threading.Event:
        """The next ``n`` stream frames carry a wrong CRC. The event returned is set once the last of them (and
        of any still pending from an earlier call) has been written to the port."""
        with self._lock:
            self._bad_crc_left += n
            return self._waiter(self._bad_crc_waiters, self._bad_crc_sent + self._bad_crc_left)

    def garble(self, n: int) -> threading.Event:
        """Put 4–12 random bytes, always holding a fake ``20 4E`` pair, before each of the next ``n`` frames. The
        event returned is set once the last of those frames (and of any still pending) has been written."""
        with self._lock:
            self._garble_left += n
            return self._waiter(self._garble_waiters, self._garbled_sent + self._garble_left)

    @staticmethod
    def _waiter(waiters: list[tuple[int, threading.Event]], target: int) -> threading.Event:
        event = threading.Event()
        waiters.append((target, event))
        return event

    @staticmethod
    def _notify(waiters: list[tuple[int, threading.Event]], count: int) -> None:
        """Set (and drop) the events whose count has been reached; call with the lock held."""
        for target, event in [w for w in waiters if w[0] <= count]:
            event.set()
            waiters.remove((target, event))

    def silence(self, seconds: float) -> None:
        """Send no frames for ``seconds`` (the stream then resumes without catching up)."""
        with self._lock:
            self._silent_until = time.monotonic() + seconds

    def set_rate(self, hz: float) -> None:
        """Stream at ``hz`` (62 Hz imitates an FTDI adapter with its 16 ms latency timer)."""
        with self._lock:
            self._period = 1.0 / hz

    def ignore_jams(self, n: int) -> None:
        """The next ``n`` jams are counted in `jams` but do not stop the stream (a sensor that needs the jam
        again, as one still booting does)."""
        with self._lock:
            self._jams_to_ignore = n

    def drop_start_echo(self, garbled: bool = False) -> None:
        """The next stream start (function 16, 0x0200 to register 410) starts the stream without its echo, or,
        with ``garbled``, with an echo whose CRC is wrong."""
        with self._lock:
            self._echo_fault = "garbled" if garbled else "lost"

    def set_slave_id(self, slave_id: int) -> None:
        """Answer only requests to ``slave_id`` (ignore the driver by giving it another id)."""
        with self._lock:
            self._slave_id = slave_id

    # --- the device --------------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return "ft300-emulator"

    def _open(self) -> None:
        self._t0 = time.monotonic()

    def _run(self) -> None:
        rx = bytearray()
        last_rx = time.monotonic()
        next_frame = time.monotonic()
        ff_run = 0
        while not self._stop.is_set():
            now = time.monotonic()
            wait = min(_TICK_S, max(0.0, next_frame - now)) if self.streaming else _TICK_S
            readable, _, _ = select.select([self._master], [], [], wait)
            if readable:
                try:
                    data = os.read(self._master, 4096)
                except (BlockingIOError, OSError):
                    data = b""
                if time.monotonic() - last_rx > _MODBUS_GAP_S:
                    ff_run = 0  # a pause on the line ends a run of 0xFF: jams sent one after another count apart
                last_rx = time.monotonic()
                streaming = self.streaming
                for b in data:
                    ff_run = ff_run + 1 if b == 0xFF else 0
                    if ff_run == JAM_RUN:
                        with self._lock:
                            self._jams += 1
                            if self._jams_to_ignore > 0:
                                self._jams_to_ignore -= 1
                            else:
                                self._streaming = streaming = False
                    if not streaming:  # while streaming, only the jam is listened for
                        rx.append(b)
                if not streaming:
                    self._serve_modbus(rx)
            now = time.monotonic()
            if rx and now - last_rx > _MODBUS_GAP_S:
                rx.clear()
            with self._lock:
                streaming, period, silent = self._streaming, self._period, now < self._silent_until
            if not streaming:
                next_frame = now
            elif now >= next_frame:
                if not silent:
                    self._send_frame(now)
                next_frame += period
                if now - next_frame > period:  # late by more than a period: skip, never burst
                    next_frame = now + period

    def _serve_modbus(self, rx: bytearray) -> None:
        while len(rx) >= 8:
            func = rx[1]
            if func in (3, 4, 6):
                need = 8
            elif func == 16:
                need = 9 + rx[6]
            else:
                del rx[0]
                continue
            if len(rx) < need:
                return
            frame = bytes(rx[:need])
            if crc16_modbus(frame[:-2]) != int.from_bytes(frame[-2:], "little"):
                del rx[0]  # not a request boundary: slide on
                continue
            del rx[:need]
            with self._lock:
                self._requests.append(frame)
                mine = frame[0] == self._slave_id
            if mine and (answer := self._answer(frame)):
                self._write(answer)

    def _answer(self, frame: bytes) -> bytes:
        addr, func = frame[0], frame[1]
        first, count = struct.unpack(">HH", frame[2:6])
        if func in (3, 4):
            regs = self._registers_now()
            wanted = range(first, first + count)
            if not 1 <= count <= 125 or any(r not in regs for r in wanted):
                return with_crc(bytes([addr, func | 0x80, 2]))
            data = b"".join(regs[r].to_bytes(2, "big") for r in wanted)
            return with_crc(bytes([addr, func, len(data)]) + data)
        if func == 16 and first == REG_OUTPUT and count == 1:
            value = int.from_bytes(frame[7:9], "big")
            with self._lock:
                self._registers[REG_OUTPUT] = value
                self._streaming = value == OUTPUT_STREAM
                fault, self._echo_fault = (self._echo_fault, None) if self._streaming else (None, self._echo_fault)
            echo = with_crc(frame[:6])
            if fault == "lost":
                return b""
            if fault == "garbled":
                return echo[:-1] + bytes([echo[-1] ^ 0x5A])
            return echo
        return with_crc(bytes([addr, func | 0x80, 2 if func == 16 else 1]))

    def _registers_now(self) -> dict[int, int]:
        raw = np.clip(np.rint(self.source(time.monotonic() - self._t0) * SCALE), -32768, 32767).astype(int)
        with self._lock:
            regs = dict(self._registers)
        regs.update({180 + i: int(v) & 0xFFFF for i, v in enumerate(raw)})
        return regs

    def _send_frame(self, now: float) -> None:
        frame = bytearray(encode_frame(self.source(now - self._t0)))
        with self._lock:
            bad = self._bad_crc_left > 0
            if bad:
                self._bad_crc_left -= 1
                frame[14] ^= 0x5A
            garble = self._garble_left > 0
            self._garble_left -= int(garble)
        out = self._garbage() + bytes(frame) if garble else bytes(frame)
        written = self._write(out)
        with self._lock:
            self._frames_sent += int(written)
            # a frame dropped on a full port still counts as injected: the fault happened, nobody heard it
            self._bad_crc_sent += int(bad)
            self._garbled_sent += int(garble)
            self._notify(self._bad_crc_waiters, self._bad_crc_sent)
            self._notify(self._garble_waiters, self._garbled_sent)

    def _garbage(self) -> bytes:
        junk = bytearray(self._rng.randrange(256) for _ in range(self._rng.randint(4, 12)))
        at = self._rng.randrange(len(junk) - 1)
        junk[at:at + 2] = b"\x20\x4e"
        return bytes(junk)

    def _write(self, data: bytes) -> bool:
        try:
            return os.write(self._master, data) == len(data)
        except (BlockingIOError, OSError):
            with self._lock:
                self._dropped += 1
            return False


def make_source(kind: str, wrench: Sequence[float] | None = None, replay_csv: str | None = None) -> WrenchSource:
    """``constant`` (``wrench``, default zero), ``replay`` (``replay_csv``: t, fx..tz, looped) or ``spring``
    (a probe pressing into a spring plane at 3.6 mm/s)."""
    if kind == "constant":
        return ConstantWrench(None if wrench is None else np.asarray(wrench, dtype=float))
    if kind == "replay":
        if replay_csv is None:
            raise ValueError("a replay source needs a CSV file (columns t, fx, fy, fz, tx, ty, tz)")
        return ReplayWrench.from_csv(replay_csv, loop=True)
    if kind == "spring":
        return SpringContact()
    raise ValueError(f"unknown source {kind!r}: use constant, replay or spring")


def run_cli(rate_hz: float = 100.0, source_kind: str = "constant", wrench: Sequence[float] | None = None,
            replay_csv: str | None = None, slave_id: int = 9, duration_s: float | None = None,
            echo: Callable[[str], None] = print) -> int:
    """Run an emulator until Ctrl-C (or for ``duration_s``), telling the user how to point a profile at it.

    ``echo`` prints one line (``click.echo`` from the CLI). Returns the exit code (0).
    """
    emulator = FT300Emulator(make_source(source_kind, wrench, replay_csv), slave_id=slave_id, rate_hz=rate_hz)
    with emulator:
        echo(f"Robotiq FT 300 emulator on {emulator.port} (slave {slave_id}, {rate_hz:g} Hz, {source_kind} "
             "source); Ctrl-C stops it. Point a profile at it with:")
        echo(profile_line("ft", "robotiq-ft300", f"port: {emulator.port}, slave_id: {slave_id}"))
        serve_until_stopped(emulator, duration_s=duration_s, poll_s=0.1)
        echo(f"stopped after {emulator.frames_sent} frames, {len(emulator.requests)} Modbus requests, "
             f"{emulator.jams} stream stops")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.emulators.ft300 [--rate 62] [--source spring] ...``"""
    ap = Parser(prog="python -m drivers.emulators.ft300", description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=positive, default=100.0, help="stream rate, Hz")
    ap.add_argument("--source", choices=["constant", "replay", "spring"], default="constant")
    ap.add_argument("--wrench", type=finite, nargs=6, metavar=("FX", "FY", "FZ", "TX", "TY", "TZ"))
    ap.add_argument("--replay", metavar="CSV", help="t, fx, fy, fz, tx, ty, tz per line")
    ap.add_argument("--slave-id", type=int, default=9)
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    a = ap.parse_args(argv)
    return run_cli(a.rate, a.source, a.wrench, a.replay, a.slave_id, a.duration)


if __name__ == "__main__":
    raise SystemExit(main())
