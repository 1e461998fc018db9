"""`ftgrasp check`, `monitor` and `emulate` against the kinematic cell and the F/T emulators."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from rich.console import Console

from drivers.emulators.atican import AtiCanEmulator
from drivers.emulators.ft300 import FT300Emulator
from drivers.emulators.sources import ConstantWrench
from ftgrasp.cli import cli
from ftgrasp.hal import WrenchSample
from ftgrasp.monitor import BAR_CELLS, SampleRate, axis_limits, watch
from ftgrasp.profile import load_profile

WRENCH = [2.0, -1.0, 25.0, 0.1, -0.2, 0.03]
#: FT 300 resolution: 0.01 N per force count, 0.001 N·m per torque count (docs/protocols.md); WRENCH is whole counts
FT300_COUNT = np.array([0.01] * 3 + [0.001] * 3)


def _profile(tmp_path: Path, ft: str) -> str:
    path = tmp_path / "p.yaml"
    path.write_text(f"extends: sim\ndrivers:\n  ft: {ft}\n")
    return str(path)


def test_check_reports_identity_rate_and_noise_of_the_ft300(tmp_path: Path) -> None:
    with FT300Emulator(ConstantWrench(np.array(WRENCH))) as emu:
        profile = _profile(tmp_path, f"{{driver: robotiq-ft300, options: {{port: {emu.port}, rate_check_s: 0.2}}}}")
        result = CliRunner().invoke(cli, ["check", "--profile", profile, "--seconds", "0.6", "--json"])
    assert result.exit_code == 0, result.output
    ft = json.loads(result.output)["roles"][0]
    assert ft["identity"]["firmware"].startswith("F")
    # The stream is 100 Hz (docs/protocols.md); below 90 Hz the driver itself warns (FT300RateWarning, same place).
    # The emulator keeps its frames on a 10 ms grid with at most one catch-up frame (later than a period it skips),
    # so 0.6 s hold at most 100·0.6 + 3 of them: (n − 1) / 0.6 s ≤ 100 + 2 / 0.6 Hz, + 0.05 for check's 0.1 Hz.
    assert 90.0 <= ft["measured"]["rate_hz"] <= 100.0 + 2 / 0.6 + 0.05
    assert np.allclose(ft["measured"]["mean"], WRENCH, rtol=0, atol=FT300_COUNT)  # within one count
    assert np.all(np.array(ft["measured"]["noise_std"]) < FT300_COUNT)  # a constant wrench: not a count of noise


def test_check_on_the_ati_node_and_a_failure_with_its_hint(tmp_path: Path) -> None:
    bus = {"interface": "virtual", "channel": "check-ati"}
    ft = "{driver: ati-netcanoem, options: {interface: virtual, channel: check-ati, timeout_s: 0.5}}"
    with AtiCanEmulator(bus, source=ConstantWrench(np.array(WRENCH))):
        ok = CliRunner().invoke(cli, ["check", "--profile", _profile(tmp_path, ft), "--seconds", "0.3"])
    assert ok.exit_code == 0, ok.output
    assert "serial: FT-EMU01" in ok.output
    # No node on the bus any more: non-zero exit, and the message says what to check.
    bad = CliRunner().invoke(cli, ["check", "--profile", _profile(tmp_path, ft), "--seconds", "0.3"])
    assert bad.exit_code == 1
    assert "did not answer" in bad.output and "check the bus, the base id and the bitrate" in bad.output


def test_monitor_shows_the_wrench_and_stops(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["monitor", "--profile", "sim", "--seconds", "0.3",
                                      "--set", "drivers.ft.options.noise_force=0"])
    assert result.exit_code == 0, result.output
    assert "wrist wrench" in result.output and "Fz" in result.output
    assert "samples in" in result.output and "Hz, redraw" in result.output


def test_emulate_prints_how_to_point_a_profile_at_it() -> None:
    result = CliRunner().invoke(cli, ["emulate", "ft300", "--for", "0.2"])
    assert result.exit_code == 0, result.output
    assert "driver: robotiq-ft300, options: {port: /dev/pts/" in result.output
    unknown = CliRunner().invoke(cli, ["emulate", "nope"])
    assert unknown.exit_code == 2 and "unknown emulator" in unknown.output and "ft300" in unknown.output


def test_check_prints_what_the_gripper_measures(tmp_path: Path) -> None:
    """The twin gripper plays a gripper with an opening readout (its default, `opening_readout: true`) or a valve
    gripper with reed switches only; `ftgrasp check` names which (hal.GripperCapabilities.describe's words)."""
    with_readout = CliRunner().invoke(cli, ["check", "--profile", "twin", "--seconds", "0.1", "--json"])
    assert with_readout.exit_code == 0, with_readout.output
    gripper = json.loads(with_readout.output)["roles"][2]
    # the stroke time is twin.yaml's drivers.gripper.options.stroke_time, 2 s (jaws at 20 mm/s over the stroke)
    assert gripper["measured"]["capabilities"] == ("end switches, finger opening (the twin's jaw joints), "
                                                   "full stroke within 2 s")
    switches = CliRunner().invoke(cli, ["check", "--profile", "twin", "--seconds", "0.1",
                                        "--set", "drivers.gripper.options.opening_readout=false"])
    assert switches.exit_code == 0, switches.output
    assert "capabilities: end switches, no opening readout, full stroke within 2 s" in switches.output
    assert "opening_mm: None" in switches.output


# --- the monitor's rates and bars, on a stand-in sensor and an injected clock ----------------------------------
class Clock:
    """The monitor's clock and sleep: time moves only when the monitor sleeps or a read costs ``read_cost``."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class Sensor:
    """A stand-in streaming sensor making ``rate`` samples a second on ``clock`` (its seq and stamp those of
    the newest), stopping after ``stop_after`` s; each read costs ``read_cost`` s of the clock."""

    def __init__(self, clock: Clock, rate: float, wrench: list[float] | None = None, stop_after: float = 1e9,
                 read_cost: float = 0.0) -> None:
        self.clock, self.rate, self.read_cost = clock, rate, read_cost
        self.t0, self.stop_after = clock(), stop_after
        self.wrench = np.array(wrench if wrench is not None else [0.0, 0.0, -10.0, 0.0, 0.0, 0.0])
        self.reads = 0

    def read(self) -> WrenchSample:
        self.clock.t += self.read_cost
        self.reads += 1
        elapsed = min(self.clock() - self.t0, self.stop_after)
        seq = math.floor(elapsed * self.rate)
        return WrenchSample(self.wrench.copy(), stamp=self.t0 + seq / self.rate, seq=seq)


class Screen:
    """The display stand-in: keeps every frame it is given."""

    def __init__(self) -> None:
        self.frames: list[Any] = []

    def update(self, renderable: Any, refresh: bool = False) -> None:
        assert refresh
        self.frames.append(renderable)

    def text(self, k: int = -1) -> str:
        rec = Console(file=io.StringIO(), record=True, width=80)
        rec.print(self.frames[k])
        return rec.export_text()


#: The thesis's wrist sensor with its window filter on: 83 Hz (§6.5.1; twin testbed.filtered_rate).
THESIS_FILTERED_HZ = 83.0


def test_the_monitor_shows_the_sensors_own_rate_not_its_redraw_rate() -> None:
    """An 83 Hz sensor drawn at 16 Hz: the monitor says 83 Hz for the sensor (from its sequence numbers and
    stamps) and 16 Hz for the redraw, however many samples a redraw skips or a slow read costs."""
    limits = axis_limits(load_profile("twin"))
    for read_cost in (0.0, 0.004):
        clock = Clock()
        sensor = Sensor(clock, THESIS_FILTERED_HZ, read_cost=read_cost)
        screen = Screen()
        out = watch(sensor, limits, screen, seconds=5.0, refresh_hz=16.0, clock=clock, sleep=clock.sleep)
        assert out["rate_hz"] == pytest.approx(THESIS_FILTERED_HZ, abs=2.0)
        assert out["redraw_hz"] == pytest.approx(16.0, abs=0.2)
        assert sensor.reads == pytest.approx(5.0 * 16.0, abs=2)  # one read a redraw: 5 of the 83 a second seen
        assert out["samples"] == pytest.approx(5.0 * THESIS_FILTERED_HZ, rel=0.02)  # by their seq, all counted
        text = screen.text()
        assert "sensor  83.0 Hz" in text and "redraw 16.0 Hz" in text
        assert "sensor  16" not in text


def test_a_sensor_that_stops_is_shown_stalled() -> None:
    clock = Clock()
    screen = Screen()
    watch(Sensor(clock, THESIS_FILTERED_HZ, stop_after=1.0), axis_limits(load_profile("twin")), screen,
          seconds=3.0, refresh_hz=16.0, clock=clock, sleep=clock.sleep)
    # its last sample came at 1 s; the last frame is drawn at 2.94 s (a 16 Hz redraw short of 3 s)
    assert "sensor: no new sample for 1.9 s" in screen.text()
    assert "sensor  83.0 Hz" in screen.text(10)  # while it streamed


def test_a_saturated_reading_is_marked_and_the_mark_goes_with_it() -> None:
    """The FT 300 clips at ±327.67 N (its 16-bit frame, 0.01 N a count) and flags it; the monitor marks those
    readings, which every motion and `check` refuse, and drops the mark once the sensor reads in range."""
    clock = Clock()
    sensor = Sensor(clock, 100.0, wrench=[0.5, -0.3, 327.67, 0.0, 0.0, 0.0])
    real_read = sensor.read

    def read() -> WrenchSample:
        sample = real_read()
        clipped = clock() - sensor.t0 < 0.95  # the first ten readings at the gauge's limit, then back in range
        if not clipped:
            sample.wrench[2] = -10.0
        return WrenchSample(sample.wrench, stamp=sample.stamp, seq=sample.seq, saturated=clipped)

    sensor.read = read  # type: ignore[method-assign]
    screen = Screen()
    out = watch(sensor, axis_limits(load_profile("twin")), screen, seconds=2.0, refresh_hz=10.0, clock=clock,
                sleep=clock.sleep)
    assert out["saturated_reads"] == 10  # 10 redraws a second, each reading once, for the first 0.95 s
    during, after = screen.text(5), screen.text()
    assert "SATURATED" in during and "6 readings in a row" in during and "+327.670 N" in during
    assert "SATURATED" not in after


def test_the_sample_rate_starts_again_when_the_sensor_restarts() -> None:
    rate = SampleRate(window=1.0)
    for k in range(50):
        rate.add(WrenchSample(np.zeros(6), stamp=k / 100.0, seq=1000 + k))
    assert rate.hz == pytest.approx(100.0)
    assert not rate.add(WrenchSample(np.zeros(6), stamp=0.49, seq=1049))  # the same sample again: not new
    rate.add(WrenchSample(np.zeros(6), stamp=0.5, seq=0))  # a restarted sensor: its count from zero
    assert rate.hz is None
    for k in range(1, 21):
        rate.add(WrenchSample(np.zeros(6), stamp=0.5 + k / 50.0, seq=k))
    assert rate.hz == pytest.approx(50.0)


def test_the_bars_are_scaled_to_the_profiles_thresholds() -> None:
    """twin.yaml (thesis.yaml's values): Fz, the approach axis, against FOR_THRESHOLD 50 FTU = 69.5 N; Fx and Fy
    against the approach's side limit (max_lateral_force, 50 FTU); the torques against ROT_THRESHOLD 200 LTU =
    1.765 N·m. A 10 N contact fills 14 % of its half bar; 100 N sideways (144 %) runs past the mark."""
    profile = load_profile("twin")
    limits = axis_limits(profile)
    assert [lim.key for lim in limits[:3]] == ["motions.approach.max_lateral_force"] * 2 + [
        "motions.approach.force_threshold"]
    assert limits[2].threshold == pytest.approx(69.5, abs=0.01)
    assert limits[3].threshold == pytest.approx(1.765, abs=0.001)
    clock = Clock()
    screen = Screen()
    wrench = [100.0, 0.0, -10.0, 0.5, 0.0, 0.0]
    watch(Sensor(clock, THESIS_FILTERED_HZ, wrench), limits, screen, seconds=0.2, clock=clock, sleep=clock.sleep)
    rows = {line.split()[0]: line for line in screen.text().splitlines() if line[:2] in ("Fx", "Fz", "Tx", "Ty")}
    fz = rows["Fz"]
    assert "14 %" in fz and "69.5 N contact" in fz
    left = fz.split("│")[0].split("┃")[1]  # Fz's negative half, from the mark to the centre
    assert len(left) == BAR_CELLS
    assert left.count("█") + 0.5 * left.count("▐") == pytest.approx(0.144 * BAR_CELLS, abs=0.25)
    fx = rows["Fx"]
    assert "144 %" in fx and "69.5 N side" in fx and fx.rstrip().count("▶") == 1
    assert "28 %" in rows["Tx"] and "1.77 N·m level" in rows["Tx"]  # 0.5 of 1.765 N·m
    # at a ceiling (limits.max_force 400 N) the row says so
    screen = Screen()
    watch(Sensor(clock, THESIS_FILTERED_HZ, [0.0, 0.0, 450.0, 0.0, 0.0, 0.0]), limits, screen, seconds=0.2,
          clock=clock, sleep=clock.sleep)
    assert "400 N ceiling" in screen.text()


def test_monitor_on_the_twin_reports_its_sensors_83_hz() -> None:
    """The twin's testbed sensor model (83 Hz inside, filter on) through the command, in real time."""
    result = CliRunner().invoke(cli, ["monitor", "--profile", "twin", "--seconds", "1"])
    assert result.exit_code == 0, result.output
    rate = float(result.output.rsplit("(sensor ", 1)[1].split(" Hz")[0])
    assert rate == pytest.approx(THESIS_FILTERED_HZ, abs=2.0)


def test_check_fails_a_sensor_whose_samples_every_motion_would_refuse_as_stale() -> None:
    """The twin's sensor handing over samples 0.4 s late: older than loop.max_sample_age (150 ms in the twin
    profile), so every motion would stop on its first ticks; check says so instead of "ok"."""
    result = CliRunner().invoke(cli, ["check", "--set", "drivers.ft.options.testbed.latency=0.4 s",
                                      "--seconds", "0.6", "--json"])
    assert result.exit_code == 1, result.output
    ft = json.loads(result.stdout)["roles"][0]
    assert ft["ok"] is False and ft["measured"]["age_ms_p99"] > 400.0
    assert "older than loop.max_sample_age 150 ms" in ft["problem"]


def test_check_fails_a_sensor_that_reports_saturation(tmp_path: Path) -> None:
    """The FT 300 sends forces in 0.01 N counts as int16 (docs/protocols.md): 327.67 N is the count's limit, a
    clipped gauge, which every motion refuses on its first tick (`ftgrasp.watchdog`): check says so."""
    clipped = [0.5, -0.3, 327.67, 0.0, 0.0, 0.0]
    with FT300Emulator(ConstantWrench(np.array(clipped))) as emu:
        profile = _profile(tmp_path, f"{{driver: robotiq-ft300, options: {{port: {emu.port}, rate_check_s: 0.2}}}}")
        result = CliRunner().invoke(cli, ["check", "--profile", profile, "--seconds", "0.4", "--json"])
    assert result.exit_code == 1, result.output
    ft = json.loads(result.stdout)["roles"][0]
    assert ft["ok"] is False and ft["measured"]["saturated_samples"] == ft["measured"]["samples"] > 0
    assert ft["problem"].startswith("the sensor reports a saturated gauge in ")


@pytest.mark.parametrize("args", [["ft300", "--rate", "0"], ["atican", "--base-id", "0x200"],
                                  ["arm", "--nodes", "1", "1", "1", "1", "1", "1"], ["ur", "--rtde-port", "70000"]])
def test_an_emulator_option_it_cannot_take_is_one_line(args: list[str]) -> None:
    """A zero rate, a CAN base id past 0x7F (11-bit ids: CiA 301), six equal node ids, a TCP port past 65535:
    each was a traceback of the emulator's own; now one line naming the emulator, exit 2."""
    result = CliRunner().invoke(cli, ["emulate", *args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ftgrasp: error: emulate {args[0]}: "), result.stderr
