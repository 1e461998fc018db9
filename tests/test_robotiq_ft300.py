"""Robotiq FT 300: the bytes of docs/protocols.md, stream resynchronisation, and the driver against its
pty emulator (identity, wrench, rate and latency, faults, the stop jam).

No test sleeps for a fault to have happened: each waits (`wait_until`, or an event the emulator sets once the
injected frames are written) for what it then asserts, and fails with a message only after a deadline meant
for a loaded machine.
"""

from __future__ import annotations

import os
import random
import select
import socket
import threading
import time
import tty
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

import drivers
from drivers.emulators.ft300 import FT300Emulator, run_cli
from drivers.emulators.sources import ConstantWrench
from drivers.ft.robotiq_ft300 import (
    JAM_TRIES,
    SCALE,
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
from tests.fixtures.waiting import DEADLINE_S, wait_until

# A wrench whose frame holds no 20 4E pair, so bad-CRC counts are exact.
W = np.array([1.23, -4.56, 78.9, 0.123, -0.456, 1.789])
HALF_COUNT = 0.5 / SCALE + 1e-9  # half a count of the stream: 0.01 N and 0.001 N·m counts (protocols.md)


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




def wait_set(event: threading.Event, what: str, timeout: float = DEADLINE_S) -> None:
    """Wait for an emulator's event; fail naming ``what`` when it is not set after ``timeout`` s."""
    if not event.wait(timeout):
        pytest.fail(f"still waiting after {timeout:g} s for {what}")


def read_until_it_fails(d: RobotiqFT300, timeout: float = DEADLINE_S) -> None:
    """Read until the driver raises (the exception propagates); fail the test if it never does."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        d.read()
        time.sleep(0.002)
    pytest.fail(f"read() kept working for {timeout:g} s")


def frames_in_flight(emulator: FT300Emulator, sensor: RobotiqFT300) -> int:
    """Valid frames the emulator wrote that the driver has not taken yet: read from the driver first, so never
    negative; a frame lost for good keeps it above 0."""
    got = sensor.stats().frames
    return emulator.frames_sent - got


def wait_for_marker(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    """Switch the emulated wrench to -W and wait until the driver reads it: every frame written before the
    switch has then been parsed (the pty keeps them in order)."""
    emulator.source = ConstantWrench(-W)
    wait_until(lambda: np.all(np.abs(sensor.read().wrench + W) <= HALF_COUNT), "the -W frames to be read")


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
    assert crc16_modbus(b"123456789") == 0x4B37  # CRC-16/MODBUS's catalogued check value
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
        wait_until(lambda: emulator.frames_sent > 0, "the first stream frame")
        send_jam(port)
        wait_until(lambda: not emulator.streaming, "the jam to stop the stream")
    finally:
        port.close()


def test_stream_frame_with_known_values() -> None:
    w = [200.0, -2.25, 300.0, 0.125, -0.001, 32.0]
    # header, then little-endian int16 of w × SCALE: 20000, −225, 30000 counts of 0.01 N; 125, −1, 32000 of 1 mN·m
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
    wait_until(lambda: sensor.read().seq >= first.seq + 3, "three more frames")
    before = time.monotonic()
    later = sensor.read()
    after = time.monotonic()
    assert later.seq >= first.seq + 3 and later.stamp > first.stamp
    # stamp is the arrival time on time.monotonic(), and a sample older than stale_after is never returned
    assert before - sensor.opts.stale_after <= later.stamp <= after


@pytest.mark.slow  # a timing statistic: it holds on an idle machine, a saturated CPU can stall a thread ~90 ms
def test_rate_and_sample_age_against_the_emulator(emulator: FT300Emulator) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", FT300RateWarning)
        with ft300(emulator.port, rate_check_s=0.3) as d:
            m = measure_stream(d, 1.0)
            start = d.stats().start_rate_hz
    # 95 Hz: the nominal 100 Hz less 5 %, half of what the driver tolerates before it warns (0.9 × 100 Hz)
    assert start is not None and start >= 95.0
    assert m["rate_hz"] >= 95.0, m
    # a sample is at most one frame period (10 ms at 100 Hz) old when read, plus 5 ms for the reader thread
    assert m["age_ms_p99"] <= 15.0, m


def test_a_clipped_gauge_is_flagged_saturated() -> None:
    with FT300Emulator(ConstantWrench(np.array([400.0, 0, 0, 0, 0, 0]))) as emu, ft300(emu.port) as d:
        s = d.read()
    assert s.saturated and s.wrench[0] == pytest.approx(32767 / SCALE[0])  # int16's largest count, 327.67 N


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
        wait_until(lambda: emulator.jams == 1, "the jam through the serial server")
    finally:
        stop.set()
        bridge.join(timeout=1.0)
        server.close()


# --- faults ---------------------------------------------------------------------------------------------
def test_a_bad_crc_burst_is_counted_and_survived(emulator: FT300Emulator) -> None:
    # stale_after 1 s: the burst leaves a 50 ms gap in the valid frames, which must not count as a stall here
    with ft300(emulator.port, stale_after=1.0) as sensor:
        before = sensor.read().seq
        wait_set(emulator.inject_bad_crc(5), "the five bad-CRC frames to be written")
        wait_for_marker(emulator, sensor)  # frames written after the burst arrived: the burst has been parsed
        assert sensor.stats().bad_crc == 5
        assert sensor.read().seq > before  # the stream goes on


def test_garbage_between_frames_loses_no_frame(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    wait_set(emulator.garble(10), "the ten garbled frames to be written")
    # Every frame the emulator wrote arrives, garbled or not: the driver catches up with it exactly (a frame
    # lost for good would keep it one behind for ever).
    wait_until(lambda: frames_in_flight(emulator, sensor) == 0, "the driver to have every frame written")
    stats = sensor.stats()
    # each garbage run holds a fake header (a bad CRC) and is 4–12 bytes long (FT300Emulator.garble)
    assert stats.bad_crc >= 10 and stats.discarded_bytes >= 10 * 4
    sensor.read()


def test_silence_longer_than_stale_after_is_a_stall(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    emulator.silence(3600.0)  # silent until told otherwise: the stall comes from the driver's stale_after alone
    with pytest.raises(DeviceTimeout, match=r"robotiq-ft300: the stream stalled: no valid frame for \d+ ms "
                                            r"\(limit 160 ms\)"):  # the default stale_after
        read_until_it_fails(sensor)
    emulator.silence(0.0)  # the stream is back...
    frames = sensor.stats().frames
    wait_until(lambda: sensor.stats().frames > frames, "frames after the silence")
    with pytest.raises(DeviceTimeout, match="stalled"):  # ...but the fault holds: no carrying on unnoticed
        sensor.read()


def test_a_stream_that_slows_while_it_runs_is_a_fault(emulator: FT300Emulator, sensor: RobotiqFT300) -> None:
    """The FT 300 streams 100 frames/s (docs/protocols.md); slowed to 10 (a frame every 100 ms, inside the 160 ms
    stale_after, so no stall) it is under min_rate_hz's 20 within a second: the fault configure gives at start."""
    sensor.read()
    emulator.set_rate(10.0)
    with pytest.raises(DeviceTimeout, match=r"robotiq-ft300: the stream slowed to \d+ frames/s over the last 1 s "
                                            r"\(min_rate_hz 20; it streams 100\)"):
        read_until_it_fails(sensor)


def test_too_many_bad_crcs_is_a_fault(emulator: FT300Emulator) -> None:
    # stale_after 1 s: the 100 ms without a valid frame must show as bad CRCs, not as a stall
    with ft300(emulator.port, max_bad_crc_per_s=5, stale_after=1.0) as d:
        wait_set(emulator.inject_bad_crc(10), "the ten bad-CRC frames to be written")  # 10 in 0.1 s: > 5 per s
        with pytest.raises(DriverError, match=r"bad CRCs within 1 s \(max 5\).*check the RS-485 wiring"):
            read_until_it_fails(d)


def test_a_vanished_port_is_a_fault_and_close_still_works(emulator: FT300Emulator) -> None:
    d = ft300(emulator.port)
    d.configure()
    emulator.stop()  # the adapter is unplugged
    with pytest.raises(DriverError, match=r"failed while streaming|stalled"):
        read_until_it_fails(d)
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
    # configure listens 50 ms for a running stream, then waits one timeout_s (50 ms) for the firmware read:
    # 0.1 s, with five times that for a loaded machine; the 0.2 s default timeout alone would be 0.25 s
    assert time.monotonic() - t0 < 5 * (0.05 + 0.05)
    emulator.set_slave_id(9)  # the failed configure released the port
    with ft300(emulator.port) as again:
        again.read()


def test_a_62_hz_stream_gets_the_latency_timer_hint(emulator: FT300Emulator) -> None:
    emulator.set_rate(62.0)
    # 62 Hz measured over rate_check_s = 0.5 s: ±1 frame in that window is ±2 Hz
    hint = (r"stream at 6[0-4] Hz, expected 100 Hz: set the FTDI latency timer to 1 ms "
            r"\(echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer\)")
    with pytest.warns(FT300RateWarning, match=hint), ft300(emulator.port, rate_check_s=0.5) as d:
        d.read()
    wait_until(lambda: emulator.jams == 1, "close's jam")
    with pytest.raises(DriverError, match=hint + r".*below min_rate_hz 80"):
        ft300(emulator.port, rate_check_s=0.5, min_rate_hz=80).configure()
    wait_until(lambda: emulator.jams == 2 and not emulator.streaming, "the failed configure to stop the stream")


def test_close_twice_sends_the_jam_and_a_second_driver_configures(emulator: FT300Emulator) -> None:
    d = ft300(emulator.port)
    d.configure()
    assert emulator.streaming
    d.close()
    d.close()
    # the jam is on the wire when close returns; the emulator may still be counting it
    wait_until(lambda: (emulator.jams, emulator.streaming) == (1, False), "one jam, stream stopped")
    with pytest.raises(DriverError, match="read while closed"):
        d.read()
    with ft300(emulator.port) as second:
        assert np.all(np.abs(second.read().wrench - W) <= HALF_COUNT)
    wait_until(lambda: emulator.jams == 2, "the second driver's jam")
    assert emulator.jams == 2  # and only one per driver: close twice sent one


def test_a_sensor_streaming_since_power_up_is_stopped_then_configured() -> None:
    with FT300Emulator(ConstantWrench(W), streaming_at_boot=True) as emu:
        wait_until(lambda: emu.frames_sent > 3, "the boot stream")
        with ft300(emu.port) as d:
            # configure stopped the boot stream before speaking Modbus: the emulator answers Modbus only once
            # it has counted the jam, so this holds as soon as configure has returned
            assert emu.jams == 1
            assert d.identity()["firmware"] == "FTS-3.0.5"
            d.read()


def test_a_sensor_that_needs_several_jams_is_jammed_until_the_line_is_silent() -> None:
    # Robotiq's own driver re-sends the jam until the line is silent (rq_com_stop_stream_after_boot): here the
    # sensor streams from power-up and lets the first two jams pass
    with FT300Emulator(ConstantWrench(W), streaming_at_boot=True) as emu:
        emu.ignore_jams(2)
        wait_until(lambda: emu.frames_sent > 3, "the boot stream")
        with ft300(emu.port) as d:
            # the emulator answers Modbus only once its stream has stopped, which took the third jam
            assert emu.jams == 3 and d.identity()["jams_at_start"] == 3
            assert d.identity()["firmware"] == "FTS-3.0.5"
            assert np.all(np.abs(d.read().wrench - W) <= HALF_COUNT)


def test_a_sensor_that_never_goes_silent_is_refused_naming_the_port() -> None:
    with FT300Emulator(ConstantWrench(W), streaming_at_boot=True) as emu:
        emu.ignore_jams(1000)
        wait_until(lambda: emu.frames_sent > 3, "the boot stream")
        d = ft300(emu.port)
        with pytest.raises(DriverError) as info:
            d.configure()
        message = str(info.value)
        assert message.startswith(f"robotiq-ft300: {emu.port} kept sending after {JAM_TRIES} stop jams (50 bytes "
                                  "of 0xFF each, 100 ms apart): power-cycle the sensor")
        assert "\n" not in message
        # bounded: 5 jams (the tries Robotiq's driver gives its stream detection), not one more
        wait_until(lambda: emu.jams >= JAM_TRIES, "the jams to be counted")
        assert emu.jams == JAM_TRIES and emu.streaming
        assert not any(r[1] == 3 for r in emu.requests)  # no Modbus request went out over the stream
        d.close()


@pytest.mark.parametrize("garbled", [False, True])
def test_a_lost_or_garbled_start_echo_is_accepted_when_crc_valid_frames_follow(emulator: FT300Emulator,
                                                                              garbled: bool) -> None:
    # Robotiq's driver takes a stream start whose echo failed as started when the stream follows
    # (rq_com_start_stream); here the frames that follow must also pass their CRC-16/MODBUS
    emulator.drop_start_echo(garbled)
    with ft300(emulator.port) as d:
        assert d.identity()["stream_start"] == "echo lost or garbled; stream frames passed their CRC"
        first = d.read()
        assert np.all(np.abs(first.wrench - W) <= HALF_COUNT)
        wait_until(lambda: d.read().seq >= first.seq + 3, "three more frames")
    wait_until(lambda: emulator.jams == 1, "close's jam")


def test_a_lost_start_echo_with_no_stream_after_it_fails_configure(emulator: FT300Emulator) -> None:
    emulator.silence(3600.0)  # the sensor takes the start but sends nothing
    emulator.drop_start_echo()
    with pytest.raises(DeviceTimeout, match=r"no answer from slave 9 .*\(the stream start\).*; no valid stream "
                                            r"frame followed within 480 ms either"):  # 3 × stale_after 160 ms
        ft300(emulator.port).configure()
    wait_until(lambda: emulator.jams == 1, "the failed configure's jam")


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
