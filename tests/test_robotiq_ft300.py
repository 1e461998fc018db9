"""Robotiq FT 300: the bytes of reference/protocols.md, stream resynchronisation, and the driver against its
pty emulator (identity, wrench, rate and latency, faults, the stop jam)."""

from __future__ import annotations

import os
import random
import select
import socket
import threading
import time
import tty
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

import drivers
from drivers.emulators.ft300 import FT300Emulator, run_cli
from drivers.emulators.sources import ConstantWrench
from drivers.ft.robotiq_ft300 import (
    FT300Modbus,
    FT300RateWarning,
    RobotiqFT300,
    RobotiqFT300Options,
    crc16_modbus,
    encode_frame,
    measure_stream,
    open_port,
    parse_frames,
    send_jam,
)
from ftgrasp.errors import DeviceTimeout, DriverError

# A wrench whose frame holds no 20 4E pair, so bad-CRC counts are exact.
W = np.array([1.23, -4.56, 78.9, 0.123, -0.456, 1.789])
HALF_COUNT = np.array([0.005, 0.005, 0.005, 0.0005, 0.0005, 0.0005]) + 1e-9


def reference_crc(data: bytes) -> int:
    """CRC-16/MODBUS bit by bit, straight from its definition (reflected 0xA001, init 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def with_crc(body: bytes) -> bytes:
    return body + reference_crc(body).to_bytes(2, "little")


def wait_until(condition: Callable[[], bool], timeout: float = 1.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


@pytest.fixture
def emulator() -> Iterator[FT300Emulator]:
    with FT300Emulator(ConstantWrench(W)) as emu:
        yield emu


def ft300(port: str, **options: object) -> RobotiqFT300:
    options.setdefault("rate_check_s", 0)  # the rate check has its own tests; it costs 0.5 s per configure
    return RobotiqFT300(RobotiqFT300Options(port=port, **options), name="robotiq-ft300")


@pytest.fixture
def sensor(emulator: FT300Emulator) -> Iterator[RobotiqFT300]:
    with ft300(emulator.port) as d:
        yield d


# --- bytes --------------------------------------------------------------------------------------------------
def test_crc_check_value_and_the_documented_requests() -> None:
    assert crc16_modbus(b"123456789") == 0x4B37
    assert with_crc(bytes.fromhex("09 03 00 B4 00 06")) == bytes.fromhex("09 03 00 B4 00 06 84 A6")
    assert with_crc(bytes.fromhex("09 10 01 9A 00 01 02 02 00")) == bytes.fromhex("09 10 01 9A 00 01 02 02 00 CD CA")
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
        assert crc16_modbus(data) == reference_crc(data)


def test_poll_and_start_go_on_the_wire_as_documented(emulator: FT300Emulator) -> None:
    port = open_port(emulator.port)
    try:
        link = FT300Modbus(port, 9)
        wrench = link.read_wrench()
        assert emulator.requests[-1] == bytes.fromhex("09 03 00 B4 00 06 84 A6")
        assert np.all(np.abs(wrench - W) <= HALF_COUNT)
        link.start_stream()  # raises unless the echo `09 10 01 9A 00 01` + CRC came back
        assert emulator.requests[-1] == bytes.fromhex("09 10 01 9A 00 01 02 02 00 CD CA")
        assert wait_until(lambda: emulator.frames_sent > 0)
        send_jam(port)
        assert wait_until(lambda: not emulator.streaming)
    finally:
        port.close()


def test_stream_frame_with_known_values() -> None:
    w = [200.0, -2.25, 300.0, 0.125, -0.001, 32.0]
    body = bytes.fromhex("20 4E" "20 4E" "1F FF" "30 75" "7D 00" "FF FF" "00 7D")
    frame = encode_frame(w)
    assert frame == with_crc(body)
    buffer = bytearray(frame)
    parsed = parse_frames(buffer)
    assert (len(parsed.wrenches), parsed.bad_crc, parsed.discarded, len(buffer)) == (1, 0, 0, 0)
    np.testing.assert_allclose(parsed.wrenches[0], w, atol=1e-12)


def test_resync_yields_exactly_the_valid_frames_and_counts_the_bad_crc() -> None:
    w1 = np.array([200.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # Fx = 200 N is `20 4E`: a header pair inside valid data
    w2, w3 = W, -W
    corrupted = bytearray(encode_frame([5.0, 6.0, 7.0, 0.008, 0.009, 0.01]))
    corrupted[5] ^= 0x01
    third = encode_frame(w3)
    noise = b"\x01\x20\x4e\x02\x03"  # a fake header whose 16 bytes run into the next frame
    buffer = bytearray(noise + encode_frame(w1) + corrupted + encode_frame(w2) + third[:7])
    parsed = parse_frames(buffer)
    assert len(parsed.wrenches) == 2
    np.testing.assert_allclose(parsed.wrenches[0], w1)
    np.testing.assert_allclose(parsed.wrenches[1], w2)
    assert parsed.bad_crc == 2  # the fake header and the corrupted frame
    assert parsed.discarded == len(noise) + len(corrupted)
    assert bytes(buffer) == third[:7]  # the incomplete tail waits for the rest
    buffer += third[7:]
    rest = parse_frames(buffer)
    assert len(rest.wrenches) == 1 and rest.bad_crc == 0 and not buffer
    np.testing.assert_allclose(rest.wrenches[0], w3)


def test_noise_without_a_header_is_dropped_but_a_trailing_0x20_is_kept() -> None:
    buffer = bytearray(b"\x00\x11\x4e\x20")
    parsed = parse_frames(buffer)
    assert (parsed.wrenches, parsed.bad_crc, parsed.discarded, bytes(buffer)) == ([], 0, 3, b"\x20")


# --- the driver against the emulator ----------------------------------------------------------------------
def test_identity_and_the_configure_requests(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    ident = sensor.identity()
    assert ident["model"] == "Robotiq FT 300"
    assert ident["firmware"] == "FTS-3.0.5" and ident["firmware"].startswith("F")
    assert ident["serial"] == "RFT-2718"
    assert [r[:6].hex(" ") for r in emulator.requests] == [
        "09 03 01 f4 00 03", "09 03 01 fe 00 04", "09 10 01 9a 00 01"]


def test_wrench_is_the_sources_to_the_quantisation_and_seq_advances(sensor: RobotiqFT300) -> None:
    first = sensor.read()
    assert np.all(np.abs(first.wrench - W) <= HALF_COUNT)
    assert not first.saturated and first.status == 0
    time.sleep(0.05)
    later = sensor.read()
    assert later.seq >= first.seq + 3 and later.stamp > first.stamp
    assert 0.0 <= time.monotonic() - later.stamp < 0.05


@pytest.mark.slow  # a timing statistic: it holds on an idle machine, a saturated CPU can stall a thread ~90 ms
def test_rate_and_sample_age_against_the_emulator(emulator: FT300Emulator) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", FT300RateWarning)
        with ft300(emulator.port, rate_check_s=0.3) as d:
            m = measure_stream(d, 1.0)
            start = d.stats().start_rate_hz
    assert start is not None and start >= 95.0
    assert m["rate_hz"] >= 95.0, m
    assert m["age_ms_p99"] <= 15.0, m


def test_a_clipped_gauge_is_flagged_saturated() -> None:
    with FT300Emulator(ConstantWrench(np.array([400.0, 0, 0, 0, 0, 0]))) as emu, ft300(emu.port) as d:
        s = d.read()
    assert s.saturated and s.wrench[0] == pytest.approx(327.67)


def test_a_socket_url_reaches_the_sensor_through_a_serial_server(emulator: FT300Emulator) -> None:
    # A ser2net-style TCP server in front of the sensor: the driver takes `socket://host:port` like a device.
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve() -> None:
        conn, _ = server.accept()
        fd = os.open(emulator.port, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        with conn:
            while not stop.is_set():
                ready, _, _ = select.select([conn.fileno(), fd], [], [], 0.05)
                if conn.fileno() in ready:
                    data = conn.recv(4096)
                    if not data:
                        break
                    os.write(fd, data)
                if fd in ready:
                    conn.sendall(os.read(fd, 4096))
        os.close(fd)

    bridge = threading.Thread(target=serve, daemon=True)
    bridge.start()
    try:
        with ft300(f"socket://127.0.0.1:{server.getsockname()[1]}") as d:
            assert np.all(np.abs(d.read().wrench - W) <= HALF_COUNT)
        assert wait_until(lambda: emulator.jams == 1)
    finally:
        stop.set()
        bridge.join(timeout=1.0)
        server.close()


# --- faults ---------------------------------------------------------------------------------------------
def test_a_bad_crc_burst_is_counted_and_survived(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    before = sensor.read().seq
    emulator.inject_bad_crc(5)
    time.sleep(0.2)
    assert sensor.stats().bad_crc == 5
    assert sensor.read().seq > before + 5


def test_garbage_between_frames_loses_no_frame(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    sent0, got0 = emulator.frames_sent, sensor.stats().frames
    emulator.garble(10)
    time.sleep(0.3)
    sent, stats = emulator.frames_sent - sent0, sensor.stats()
    assert stats.bad_crc >= 10 and stats.discarded_bytes >= 40
    assert abs((stats.frames - got0) - sent) <= 1  # one frame may be in flight
    sensor.read()


def test_silence_longer_than_stale_after_is_a_stall(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    emulator.silence(0.3)
    time.sleep(0.22)
    with pytest.raises(DeviceTimeout, match=r"robotiq-ft300: the stream stalled: no valid frame for \d+ ms "
                                            r"\(limit 160 ms\)"):
        sensor.read()
    time.sleep(0.15)  # the stream is back, but the fault holds: the controller must not carry on unnoticed
    with pytest.raises(DeviceTimeout, match="stalled"):
        sensor.read()


def test_too_many_bad_crcs_is_a_fault(emulator: FT300Emulator) -> None:
    with ft300(emulator.port, max_bad_crc_per_s=5) as d:
        emulator.inject_bad_crc(10)
        time.sleep(0.15)
        with pytest.raises(DriverError, match=r"bad CRCs within 1 s \(max 5\).*check the RS-485 wiring"):
            d.read()


def test_a_vanished_port_is_a_fault_and_close_still_works(emulator: FT300Emulator) -> None:
    d = ft300(emulator.port)
    d.configure()
    emulator.stop()  # the adapter is unplugged
    time.sleep(0.2)
    with pytest.raises(DriverError, match=r"failed while streaming|stalled"):
        d.read()
    d.close()


def test_a_missing_port_says_to_check_the_adapter(tmp_path: Path) -> None:
    port = str(tmp_path / "ttyUSB0")
    with pytest.raises(DriverError, match=rf"no such port {port}: is the adapter plugged in\? "
                                          r"ls /dev/serial/by-id") as info:
        ft300(port).configure()
    assert info.value.__cause__ is not None


def test_a_wrong_slave_id_says_no_answer_quickly(emulator: FT300Emulator) -> None:
    emulator.set_slave_id(10)
    d = ft300(emulator.port, timeout_s=0.05)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"no answer from slave 9 at 19200 baud on .*: check the slave id, "
                                            r"the baud rate and the RS-485 wiring"):
        d.configure()
    assert time.monotonic() - t0 < 0.5
    emulator.set_slave_id(9)  # the failed configure released the port
    with ft300(emulator.port) as again:
        again.read()


def test_a_62_hz_stream_gets_the_latency_timer_hint(emulator: FT300Emulator) -> None:
    emulator.set_rate(62.0)
    hint = (r"stream at 6[0-4] Hz, expected 100 Hz: set the FTDI latency timer to 1 ms "
            r"\(echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer\)")
    with pytest.warns(FT300RateWarning, match=hint), ft300(emulator.port, rate_check_s=0.5) as d:
        d.read()
    assert emulator.jams == 1
    with pytest.raises(DriverError, match=hint + r".*below min_rate_hz 80"):
        ft300(emulator.port, rate_check_s=0.5, min_rate_hz=80).configure()
    assert wait_until(lambda: emulator.jams == 2 and not emulator.streaming)  # the failed configure stopped it


def test_close_twice_sends_the_jam_and_a_second_driver_configures(emulator: FT300Emulator) -> None:
    d = ft300(emulator.port)
    d.configure()
    assert emulator.streaming
    d.close()
    d.close()
    assert (emulator.jams, emulator.streaming) == (1, False)
    with pytest.raises(DriverError, match="read while closed"):
        d.read()
    with ft300(emulator.port) as second:
        assert np.all(np.abs(second.read().wrench - W) <= HALF_COUNT)
    assert emulator.jams == 2


def test_a_sensor_streaming_since_power_up_is_stopped_then_configured() -> None:
    with FT300Emulator(ConstantWrench(W), streaming_at_boot=True) as emu:
        assert wait_until(lambda: emu.frames_sent > 3)
        with ft300(emu.port) as d:
            assert emu.jams == 1  # configure stopped the boot stream before speaking Modbus
            assert d.identity()["firmware"] == "FTS-3.0.5"
            d.read()


# --- registry, options, CLI -----------------------------------------------------------------------------
def test_registered_as_an_ft_driver() -> None:
    assert drivers.load("robotiq-ft300", "ft") is RobotiqFT300


def test_options_take_units_and_reject_typos() -> None:
    o = RobotiqFT300Options(port="socket://localhost:4001", stale_after="200 ms", timeout_s="0.1 s")
    assert o.stale_after == pytest.approx(0.2)
    assert (o.timeout_s, o.slave_id, o.baudrate) == (0.1, 9, 19200)
    with pytest.raises(ValidationError):
        RobotiqFT300Options(port="/dev/ttyUSB0", slaveid=9)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        RobotiqFT300Options()  # type: ignore[call-arg]


def test_run_cli_prints_how_to_point_a_profile_at_it() -> None:
    lines: list[str] = []
    assert run_cli(duration_s=0.1, echo=lines.append) == 0
    assert "drivers: {ft: {driver: robotiq-ft300, options: {port: /dev/pts/" in lines[1]
    assert lines[-1].startswith("stopped after ")
