"""An ATI Net CAN OEM node on a python-can bus, for tests and dry runs of the ``ati-netcanoem`` driver.

The emulator answers the sensor's requests in a thread: strain gauges (opcode 0), calibration matrix rows (2),
serial number (5), set active calibration (6, echoed), counts per unit (7), unit codes (8), firmware (0xF),
reset (0xC, no reply) and set base id (0xD, no reply). Use python-can's ``virtual`` bus inside one process
(tests) or ``udp_multicast`` across processes (``ftgrasp emulate atican``; python-can needs ``msgpack``).

Scaling (chosen to look like a Mini45-class sensor on 16-bit gauges): 1,000,000 counts per N and per N·m
(ATI's usual Net F/T values), and a diagonal-dominant calibration matrix whose force rows carry 11,000
counts per gauge count and torque rows 400, so one gauge count is about 0.011 N or 0.0004 N·m and the
int16 gauges span about ±330 N and ±12 N·m per axis (±300 N with the cross-coupling). Calibration 1 has twice
the range (and half the resolution); any other index sets "bad active calibration" (status bit 6).

Gauges are sg = C⁻¹ · (w · counts) + offset, rounded and clipped to int16, so a wrench out of range reads as
saturated, as on the real sensor. C is the float32 matrix the sensor sends, so the driver's C · sg gives the
source's wrench back to within half a gauge count through each row.
"""

from __future__ import annotations

import collections
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from drivers.can_link import open_bus, standard_frame
from drivers.emulators.base import Parser, ThreadedEmulator, finite, non_negative, point_profile, serve_until_stopped
from drivers.emulators.sources import ConstantWrench, ReplayWrench, SpringContact, WrenchSource
from ftgrasp.errors import ConfigError

Array = NDArray[np.float64]

DEFAULT_UDP_GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
COUNTS_PER_FORCE = 1_000_000
COUNTS_PER_TORQUE = 1_000_000
#: Request opcode → payload length the emulator accepts (anything else is not a request, e.g. a reply).
REQUEST_LENGTH = {0x0: 0, 0x2: 1, 0x5: 0, 0x6: 1, 0x7: 0, 0x8: 0, 0xC: 0, 0xD: 1, 0xF: 0}
_POLL_S = 0.02  # how often the thread looks at its stop flag
#: The poll timeout (``timeout_s``) of the profile line `run_cli` prints, for the driver in another process. The
#: driver's default, 5 ms, is a real sensor's budget; this emulator is a Python thread that the scheduler delays.
#: Measured on a 2-core machine, the driver polling ``ftgrasp emulate atican`` over udp_multicast from another
#: process, 3000 polls each: p99 3.3 ms and the worst 7.3 ms with no added load (5 polls already over 5 ms);
#: p99 10 ms, worst 18 ms with a Python busy loop per core; p99 25 ms, worst 45 ms with three per core.
#: 100 ms is twice the worst of those.
PROFILE_TIMEOUT = "100 ms"


def default_matrix(force_gain: float = 11_000.0, torque_gain: float = 400.0, coupling: float = 0.03) -> Array:
    """A realistic-looking invertible 6×6 calibration matrix (counts per gauge count), rounded to float32.

    Diagonal gains per row (force rows ``force_gain``, torque rows ``torque_gain``) times (I + E), with E a
    fixed off-diagonal cross-coupling of at most ``coupling`` (so every row is diagonal-dominant).
    """
    i, j = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    cross = coupling * np.sin(1.7 * i + 2.3 * j + 0.5)
    np.fill_diagonal(cross, 0.0)
    gains = np.array([force_gain] * 3 + [torque_gain] * 3)
    matrix: Array = (gains[:, None] * (np.eye(6) + cross)).astype(np.float32).astype(np.float64)
    return matrix


def quantisation_tolerance(matrix: Array, counts_per_force: float = COUNTS_PER_FORCE,
                           counts_per_torque: float = COUNTS_PER_TORQUE) -> Array:
    """The largest wrench error (6,) in N, N·m that rounding every gauge to an integer can cause."""
    tolerance: Array = 0.5 * np.abs(matrix).sum(axis=1) / np.array([counts_per_force] * 3 + [counts_per_torque] * 3)
    return tolerance


class AtiCanEmulator(ThreadedEmulator):
    """A Net CAN OEM node: ``AtiCanEmulator({"interface": "virtual", "channel": "t1"}, base_id=0x0A, source)``.

    ``source(t)`` gives the wrench (N, N·m, t in s since `start`); default zero. Fault injection:
    `set_status`, `saturate`, `silence`, `drop_second_frame`, `delay_reply`. ``requests`` counts the
    requests answered per opcode (counted before a delayed reply goes out), ``replies`` the answers sent per
    opcode (counted once all of a request's reply frames are on the bus), so a test can wait for a late reply
    to have arrived instead of sleeping. `start`/`stop` or ``with``.
    """

    def __init__(self, bus_config: Mapping[str, Any], base_id: int = 0x0A, source: WrenchSource | None = None, *,
                 serial: str = "FT-EMU01", firmware: tuple[int, int, int] = (1, 2, 37),
                 counts_per_force: int = COUNTS_PER_FORCE, counts_per_torque: int = COUNTS_PER_TORQUE,
                 matrix: Array | None = None, gauge_offset: Sequence[int] = (0, 0, 0, 0, 0, 0),
                 unit_codes: tuple[int, int] = (2, 3)) -> None:
        if not 0 <= base_id <= 0x7F:
            raise ValueError(f"base id 0x{base_id:X} out of range 0–0x7F")
        super().__init__()
        self.bus_config = dict(bus_config)
        self.base_id = base_id
        self.source: WrenchSource = source if source is not None else ConstantWrench()
        self.serial = serial.encode("ascii")[:8].ljust(8, b" ")
        self.firmware = firmware
        self.counts = (counts_per_force, counts_per_torque)
        self.unit_codes = unit_codes
        base = default_matrix() if matrix is None else np.asarray(matrix, dtype=np.float32).astype(np.float64)
        self.calibrations: list[Array] = [base, (2 * base).astype(np.float32).astype(np.float64)]
        self.offset = np.asarray(gauge_offset, dtype=np.float64)
        self.requests: collections.Counter[int] = collections.Counter()
        self.replies: collections.Counter[int] = collections.Counter()
        self._active = 0
        self._status = 0
        self._status_next: tuple[int, int] | None = None  # (polls still answered with the old word, new word)
        self._polls = 0  # strain-gauge polls answered (under the lock, unlike ``requests``)
        self._saturated: int | None = None
        self._silent_until = 0.0
        self._drop_second = 0
        self._delay_s = 0.0
        self._lock = threading.Lock()
        self._delay_changed = threading.Condition()  # wakes a reply waiting out its delay
        self._bus: can.BusABC | None = None
        self._t0 = 0.0
        # udp_multicast hands our own replies back; the set-calibration echo looks like a request
        self._loopback = self.bus_config.get("interface") == "udp_multicast"
        self._echoes: collections.Counter[tuple[int, bytes]] = collections.Counter()

    # --- fault injection -----------------------------------------------------------------------------
    def set_status(self, word: int, after_polls: int = 0) -> int:
        """Report status ``word`` (u16, e.g. 0x8040 = bad active calibration + any error) in every poll, from the
        next one on, or once ``after_polls`` more polls have been answered with the status reported now.

        Returns the number of the first strain-gauge poll (counted in ``requests[0]``) that carries ``word``.
        """
        with self._lock:
            if after_polls <= 0:
                self._status, self._status_next = word & 0xFFFF, None
            else:
                self._status_next = (after_polls, word & 0xFFFF)
            return self._polls + max(after_polls, 0) + 1

    def saturate(self, gauge: int | None) -> None:
        """Hold gauge ``gauge`` (0–5) at 32767 (saturated); None releases it."""
        with self._lock:
            self._saturated = gauge

    def silence(self, seconds: float) -> None:
        """Answer nothing for ``seconds`` from now (requests in that window are lost)."""
        with self._lock:
            self._silent_until = time.monotonic() + seconds

    def drop_second_frame(self, n: int = 1) -> None:
        """Answer the next ``n`` strain-gauge polls with the first frame only."""
        with self._lock:
            self._drop_second = n

    def delay_reply(self, seconds: float) -> None:
        """Wait ``seconds`` before every reply from now on (0 restores prompt replies). A reply already waiting
        is timed anew: it goes out ``seconds`` after its request came, or at once when that is past, so
        ``delay_reply(3600)`` holds the replies back until ``delay_reply(0)`` releases them."""
        with self._delay_changed:
            with self._lock:
                self._delay_s = seconds
            self._delay_changed.notify_all()

    # --- what the sensor measures --------------------------------------------------------------------
    @property
    def matrix(self) -> Array:
        """The active calibration matrix as sent (float32 values), zeros for an invalid calibration."""
        return self.calibrations[self._active] if self._active < len(self.calibrations) else np.zeros((6, 6))

    def gauges(self, t: float) -> NDArray[np.int64]:
        """SG0..SG5 (int16 counts) for the source's wrench at ``t`` (s): C⁻¹ · (w · counts) + offset."""
        wrench = np.asarray(self.source(t), dtype=np.float64)
        cpf, cpt = self.counts
        counts = np.concatenate([wrench[:3] * cpf, wrench[3:] * cpt])
        matrix = self.calibrations[self._active] if self._active < len(self.calibrations) else self.calibrations[0]
        sg = np.linalg.solve(matrix, counts) + self.offset
        out = np.clip(np.rint(sg), -32768, 32767).astype(np.int64)
        if self._saturated is not None:
            out[self._saturated] = 32767
        return out

    # --- thread --------------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return f"atican-0x{self.base_id:02X}"

    def _open(self) -> None:
        """Open the bus (`start` then answers requests in a thread); `DriverError` if the bus won't open."""
        self._bus = open_bus(self.bus_config, "ATI CAN emulator", hint=False, msgpack_hint=True)
        self._t0 = time.monotonic()

    def _close(self) -> None:
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def _run(self) -> None:
        assert self._bus is not None
        while not self._stop.is_set():
            msg = self._bus.recv(_POLL_S)
            if msg is not None:
                self._handle(msg)

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.arbitration_id >> 4 != self.base_id:
            return
        opcode, data = msg.arbitration_id & 0xF, bytes(msg.data)
        key = (msg.arbitration_id, data)
        if self._echoes[key] > 0:
            self._echoes[key] -= 1
            return
        if REQUEST_LENGTH.get(opcode) != len(data):
            return  # a reply (ours looped back, or another sensor's), not a request
        received = time.monotonic()
        with self._lock:
            if received < self._silent_until:
                return
            replies = self._answer(opcode, data)
        self.requests[opcode] += 1
        self._wait_delay(received)
        assert self._bus is not None
        for reply_op, payload in replies:
            reply = standard_frame((self.base_id << 4) | reply_op, payload)
            if self._loopback:
                self._echoes[(reply.arbitration_id, payload)] += 1
            self._bus.send(reply)
        if replies:
            self.replies[opcode] += 1

    def _wait_delay(self, received: float) -> None:
        """Hold a reply until `delay_reply`'s delay has passed since ``received`` (re-read when it changes)."""
        with self._delay_changed:
            while not self._stop.is_set():
                with self._lock:
                    left = received + self._delay_s - time.monotonic()
                if left <= 0:
                    return
                self._delay_changed.wait(min(left, _POLL_S))  # _POLL_S: stop() must not wait on a held reply

    def _answer(self, opcode: int, data: bytes) -> list[tuple[int, bytes]]:
        """The reply frames (opcode, payload) to one request; called with the lock held."""
        if opcode == 0x0:
            self._polls += 1
            if self._status_next is not None:
                left, word = self._status_next
                if left <= 0:
                    self._status, self._status_next = word, None
                else:
                    self._status_next = (left - 1, word)
            status = self._status | (0x8040 if self._active >= len(self.calibrations) else 0)
            sg = [int(v) for v in self.gauges(time.monotonic() - self._t0)]
            frames = [(0x0, struct.pack(">Hhhh", status, sg[0], sg[2], sg[4]))]
            if self._drop_second > 0:
                self._drop_second -= 1
            else:
                frames.append((0x1, struct.pack(">hhh", sg[1], sg[3], sg[5])))
            return frames
        if opcode == 0x2:
            row = self.matrix[data[0] % 6]
            return [(op, struct.pack(">ff", row[2 * k], row[2 * k + 1])) for k, op in enumerate((0x2, 0x3, 0x4))]
        if opcode == 0x5:
            return [(0x5, self.serial)]
        if opcode == 0x6:
            self._active = data[0]
            return [(0x6, data)]
        if opcode == 0x7:
            return [(0x7, struct.pack(">II", *self.counts))]
        if opcode == 0x8:
            return [(0x8, bytes(self.unit_codes))]
        if opcode == 0xF:
            return [(0xF, struct.pack(">BBH", *self.firmware))]
        if opcode == 0xC:  # reset: device state back to power-on, no reply
            self._active, self._status, self._status_next, self._saturated = 0, 0, None, None
        elif opcode == 0xD:  # new base id, effective at once, no reply
            self.base_id = data[0] & 0x7F
        return []


def make_source(kind: str, wrench: Sequence[float] | None = None, replay: str | Path | None = None) -> WrenchSource:
    """A wrench source by name: ``constant`` (``wrench``, default zero), ``spring`` (a probe descending
    3.6 mm/s onto a 20 N/mm surface from 10 mm) or ``replay`` (CSV t, fx..tz, looped)."""
    if kind == "constant":
        return ConstantWrench(None if wrench is None else np.asarray(wrench, dtype=float))
    if kind == "spring":
        return SpringContact()
    if kind == "replay":
        if replay is None:
            raise ConfigError("the replay source needs a CSV file (columns t, fx, fy, fz, tx, ty, tz)")
        return ReplayWrench.from_csv(replay, loop=True)
    raise ConfigError(f"unknown source {kind!r}; use constant, spring or replay")


def run_cli(interface: str = "udp_multicast", channel: str = DEFAULT_UDP_GROUP, base_id: int = 0x0A,
            source_kind: str = "spring", *, wrench: Sequence[float] | None = None,
            replay: str | Path | None = None, echo: Callable[[str], None] = print,
            stop: threading.Event | None = None) -> None:
    """Run an emulator until Ctrl-C (or ``stop`` is set), after printing how to point a profile at it.

    For ``ftgrasp emulate atican``. Raises `ConfigError` for a bad source, `DriverError` when the bus does
    not open or the emulator thread fails.
    """
    emulator = AtiCanEmulator({"interface": interface, "channel": channel}, base_id,
                              make_source(source_kind, wrench, replay))
    stop = stop if stop is not None else threading.Event()
    with emulator:
        echo(f"ATI Net CAN OEM emulator: base id 0x{base_id:02X} on {interface} channel {channel}, "
             f"source {source_kind}; serial {emulator.serial.decode().strip()}, "
             f"{COUNTS_PER_FORCE} counts/N, {COUNTS_PER_TORQUE} counts/N·m")
        point_profile(echo, "ft", "ati-netcanoem", f"interface: {interface}, channel: {channel}, base_id: {base_id}, "
                      f"timeout_s: {PROFILE_TIMEOUT}")
        serve_until_stopped(emulator, stop=stop, label="ATI CAN emulator")


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """``ftgrasp emulate atican [--interface udp_multicast] [--channel GROUP] [--base-id 10] [--source spring]``"""

    ap = Parser(prog="ftgrasp emulate atican", description="an ATI Net CAN OEM node on a CAN bus")
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface (udp_multicast, virtual, ...)")
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP, help="python-can channel (a multicast group for UDP)")
    ap.add_argument("--base-id", type=lambda s: int(s, 0), default=0x0A, help="the node's base id, 0-0x7F")
    ap.add_argument("--source", choices=["constant", "replay", "spring"], default="spring")
    ap.add_argument("--wrench", type=finite, nargs=6, metavar=("FX", "FY", "FZ", "TX", "TY", "TZ"))
    ap.add_argument("--replay", metavar="CSV", help="t, fx, fy, fz, tx, ty, tz per line")
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    a = ap.parse_args(argv)
    stop = threading.Event()
    timer = threading.Timer(a.duration, stop.set) if a.duration is not None else None
    if timer is not None:
        timer.daemon = True  # stopped early (Ctrl-C, SIGTERM), the process must not wait for the rest of --for
        timer.start()
    try:
        run_cli(a.interface, a.channel, a.base_id, a.source, wrench=a.wrench, replay=a.replay, echo=echo, stop=stop)
    finally:
        if timer is not None:
            timer.cancel()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
