"""`ftgrasp check`, `monitor` and `emulate` against the kinematic cell and the F/T emulators."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from drivers.emulators.atican import AtiCanEmulator
from drivers.emulators.ft300 import FT300Emulator
from drivers.emulators.sources import ConstantWrench
from ftgrasp.cli import cli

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
    ft = "{driver: ati-netcanoem, options: {interface: virtual, channel: check-ati, timeout_s: 0.05}}"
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
    assert "samples in" in result.output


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
