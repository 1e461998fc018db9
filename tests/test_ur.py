"""The UR e-Series drivers (ur-rtde, ur-ft, ur-tool-valve) against the emulated UR5e over RTDE on localhost:
`ftgrasp check`, an approach and a levelling in the wall-clock loop, the servo program's watchdog, and every
fault the controller can show (a protective stop, an emergency stop, the program stopped, a dropped connection,
a stale data package), each a named fault that leaves the arm stopped.

Sources of the numbers: the RTDE guide (500 Hz on the e-Series, status codes), the emulator's documented model
(`drivers.emulators.ur`: a spring plane of five probe points at 2e4 N/m each, 20 mm plate half-width), and the
profile's values (`profiles/ur5e-example.yaml`).
"""

from __future__ import annotations

import json
import math
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from drivers.emulators.ur import UrEmulator
from drivers.ur import program as prog
from drivers.ur.drivers import UrRtdeArm, UrRtdeArmOptions, UrToolValve, UrToolValveOptions
from ftgrasp import spatial
from ftgrasp.cli import cli
from ftgrasp.errors import DeviceTimeout, DriverError, FtgraspError
from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session
from tests.fixtures.waiting import wait_until

RTDE_RATE_HZ = 500.0  # RTDE guide: the e-Series controller's cycle, its highest output rate
WATCHDOG_S = 0.1  # ur5e-example.yaml: drivers.arm.options.watchdog
PROBE_STIFFNESS = 2e4  # N/m per probe point (the emulator's default)
HALF_WIDTH = 0.02  # m: the emulator's plate, 40 mm square, probes at its corners
TORQUE_THRESHOLD = 0.6  # N·m, ur5e-example.yaml's motions.level.torque_threshold


def ports(emu: UrEmulator) -> list[str]:
    """``--set`` overrides pointing ur5e-emulated at ``emu``'s ephemeral ports, out of real time (a test
    machine may not grant SCHED_FIFO)."""
    out = ["loop.realtime=false", f"drivers.arm.options.script_port={emu.script_port}"]
    return out + [f"drivers.{role}.options.rtde_port={emu.rtde_port}" for role in ("ft", "arm", "gripper")]


def cli_set(emu: UrEmulator) -> list[str]:
    return [arg for o in ports(emu) for arg in ("--set", o)]


@pytest.fixture
def emu() -> Iterator[UrEmulator]:
    with UrEmulator(rtde_port=0, script_port=0, surface_below=0.005, seed=1) as e:
        yield e


def arm_options(emu: UrEmulator, **extra: Any) -> UrRtdeArmOptions:
    return UrRtdeArmOptions(host="127.0.0.1", rtde_port=emu.rtde_port, script_port=emu.script_port, **extra)


def tool_z_tilt(emu: UrEmulator) -> float:
    """The angle (deg) between the plate's normal (the flange's z axis) and the plane's normal."""
    z = emu.flange_pose()[:3, 2]
    return math.degrees(math.acos(min(1.0, abs(float(z @ emu.plane_normal)))))


# --- check ---------------------------------------------------------------------------------------------------
def _check_roles(emu: UrEmulator) -> dict[str, Any]:
    result = CliRunner().invoke(cli, ["check", "--profile", "ur5e-emulated", "--seconds", "0.5", "--json",
                                      *cli_set(emu)])
    assert result.exit_code == 0, result.output
    return {r["role"]: r for r in json.loads(result.output)["roles"]}


def test_check_reads_all_three_over_rtde(emu: UrEmulator) -> None:
    roles = _check_roles(emu)
    assert roles["ft"]["driver"] == "ur-ft"
    # New samples came (check fails a role without), and never more than the controller's cycle sends.
    assert 0.0 < roles["ft"]["measured"]["rate_hz"] <= 1.02 * RTDE_RATE_HZ
    assert np.allclose(roles["arm"]["measured"]["joints_deg"], [0, -90, 90, -90, -90, 0], atol=1e-6)
    assert roles["gripper"]["measured"]["closed_switch"] is True  # rest closed, unpowered at start


@pytest.mark.hil  # the emulator's 500 Hz is wall-clock: beside other test workers a loaded host dropped 44 %
def test_check_reads_the_ft_at_the_rtde_rate(emu: UrEmulator) -> None:
    roles = _check_roles(emu)
    # the measured rate: the controller's 500 Hz, less what a loaded machine drops
    assert 0.8 * RTDE_RATE_HZ <= roles["ft"]["measured"]["rate_hz"] <= 1.02 * RTDE_RATE_HZ


# --- the servo program's watchdog ----------------------------------------------------------------------------
def test_setpoints_that_stop_coming_stop_the_arm_on_the_controller(emu: UrEmulator) -> None:
    arm = UrRtdeArm(arm_options(emu, watchdog=WATCHDOG_S))
    with arm:
        arm.activate()
        start = arm.read().flange
        target = start @ spatial.transform(p=[0.0, 0.0, 0.001])
        arm.write(target)
        last_write = time.monotonic()
        # no more writes: a hung loop. The program ends itself once the watchdog has passed.
        wait_until(lambda: emu.program_state == prog.ProgramState.WATCHDOG, "the watchdog to stop the program")
        noticed = time.monotonic() - last_write
        assert noticed >= WATCHDOG_S
        deadline = time.monotonic() + 1.0
        with pytest.raises(DriverError, match=r"the control program stopped on the controller .* stopped by its "
                                              r"watchdog"):
            while time.monotonic() < deadline:  # the next data package says so
                arm.read()
        q = emu.joints()
        wait_until(lambda: not emu.program_running, "the program to end")
    assert np.allclose(emu.joints(), q, atol=1e-3)  # stopped where it was, well short of 1 mm further on


def test_a_servo_target_is_reached_and_held(emu: UrEmulator) -> None:
    with UrRtdeArm(arm_options(emu)) as arm:
        arm.activate()
        start = arm.read().flange
        target = start @ spatial.transform(p=[0.002, 0.0, 0.0])
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            arm.write(target)
            if np.linalg.norm(arm.read().flange[:3, 3] - target[:3, 3]) < 1e-5:  # POS_THRESHOLD, 0.01 mm
                break
            t0 = emu.time  # the next setpoint one 8 ms loop period of controller time later
            wait_until(lambda t0=t0: emu.time >= t0 + 0.008, "a loop period of controller time")
        else:
            pytest.fail("the target was not reached")
        arm.deactivate()
        wait_until(lambda: not emu.program_running, "the program to end after deactivate")
    assert emu.programs_received[-1].startswith("def ftgrasp_stop():")


# --- refusals before anything moves --------------------------------------------------------------------------
def test_a_powered_off_arm_is_refused_at_configure(emu: UrEmulator) -> None:
    emu.emergency_stop()
    with pytest.raises(DriverError, match=r"emergency stop \(safety mode 7 ROBOT_EMERGENCY_STOP\): .*release it"):
        UrRtdeArm(arm_options(emu)).configure()


def test_a_speed_slider_under_full_speed_is_refused_at_activate(emu: UrEmulator) -> None:
    emu.speed_scaling = 0.5
    with UrRtdeArm(arm_options(emu)) as arm, pytest.raises(DriverError, match=r"speed slider is at 50 %"):
        arm.activate()
    assert not emu.programs_received  # nothing was sent


def test_a_setpoint_jump_is_refused_and_nothing_is_sent(emu: UrEmulator) -> None:
    with UrRtdeArm(arm_options(emu)) as arm:
        arm.activate()
        here = arm.read().flange
        with pytest.raises(DriverError, match=r"50.0 mm and 0.00 deg from the last \(max_step 10 mm"):
            arm.write(here @ spatial.transform(p=[0.05, 0.0, 0.0]))
        with pytest.raises(DriverError, match="not a finite 4x4"):
            arm.write(np.full((4, 4), np.nan))


def test_a_short_watchdog_is_a_profile_problem() -> None:
    result = CliRunner().invoke(cli, ["profile", "check", "ur5e-example",
                                      "--set", "drivers.arm.options.watchdog=20 ms"])
    assert result.exit_code == 2
    assert "watchdog 20 ms is under three loop periods (24 ms)" in result.output


@pytest.mark.parametrize(("options", "message"), [
    ({"output": 2}, "digital outputs and inputs 0 and 1 only, not 2"),
    ({"pressure_input": 2}, "drop pressure_input"),
    ({"frequency": 1000}, "less than or equal to 500"),
    ({"frequency": 125, "stale_after": 0.01}, r"stale_after 0.01 s is shorter than two data packages"),
])
def test_tool_valve_options_the_connector_cannot_have(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        UrToolValveOptions(host="127.0.0.1", **options)


def test_a_tool_voltage_off_is_refused_naming_the_setting() -> None:
    with UrEmulator(rtde_port=0, script_port=0, tool_voltage=0) as e, pytest.raises(
            DriverError, match=r"output voltage is 0 V, the valve needs 24 V: set it under Installation"):
        UrToolValve(UrToolValveOptions(host="127.0.0.1", rtde_port=e.rtde_port)).configure()


def test_the_valve_opens_and_closes_on_the_tool_connector(emu: UrEmulator) -> None:
    with UrToolValve(UrToolValveOptions(host="127.0.0.1", rtde_port=emu.rtde_port)) as g:
        g.activate()
        assert g.read().closed_switch
        g.write(GripperCommand.OPEN)
        wait_until(lambda: g.read().open_switch, "the open switch")
        assert emu.tool_outputs() == (True, False)  # single solenoid, rest closed: energised opens
        emu.set_part(0.5)
        g.write(GripperCommand.CLOSE)
        wait_until(lambda: g.valve_state().state.value == "closed on a part", "the fingers to stop on the part",
                   timeout=3.0)


# --- faults in the wall-clock loop ---------------------------------------------------------------------------
def _hold_with_fault(emu: UrEmulator, tmp_path: Path, inject: str, after_s: float = 0.3) -> FtgraspError:
    """Hold the arm active in the 8 ms loop and inject ``inject`` (an emulator method; ``stall`` for 0.5 s,
    ten times the drivers' stale_after) ``after_s`` in."""
    profile = load_profile("ur5e-emulated", ports(emu))
    session = Session(profile, "hold", out=tmp_path)
    fault = (lambda: emu.stall(0.5)) if inject == "stall" else getattr(emu, inject)
    timer = threading.Timer(after_s, fault)
    with pytest.raises(FtgraspError) as info, session:
        timer.start()
        session.run(Hold(round(5.0 / profile.loop.period)))  # 5 s: the fault comes long before
    timer.cancel()
    return info.value


@pytest.mark.hil  # the wall-clock 8 ms loop over the RTDE emulator: run alone
@pytest.mark.parametrize(("inject", "named"), [
    ("protective_stop", r"protective stop \(safety mode 3 PROTECTIVE_STOP\)"),
    ("emergency_stop", r"emergency stop \(safety mode 7 ROBOT_EMERGENCY_STOP\)"),
    ("stop_program", r"the control program stopped on the controller \(runtime state 1 STOPPED"),
    ("drop_connections", r"the RTDE connection to 127.0.0.1:\d+ dropped"),
])
def test_each_controller_fault_is_named_and_the_arm_stops(emu: UrEmulator, tmp_path: Path, inject: str,
                                                          named: str) -> None:
    error = _hold_with_fault(emu, tmp_path, inject)
    assert len(str(error).splitlines()) == 1
    assert re.search(named, str(error)), str(error)
    wait_until(lambda: not emu.program_running, "the program to end")
    q, t0 = emu.joints(), emu.time
    wait_until(lambda: emu.time >= t0 + 0.05, "25 controller cycles")  # at rest: then it has not moved
    assert np.allclose(emu.joints(), q, atol=1e-9)


@pytest.mark.hil  # the wall-clock 8 ms loop over the RTDE emulator: run alone
def test_a_stalled_stream_is_a_timeout_naming_the_wait(emu: UrEmulator, tmp_path: Path) -> None:
    error = _hold_with_fault(emu, tmp_path, "stall")
    assert isinstance(error, DeviceTimeout) or "no RTDE data package" in str(error)
    assert "no RTDE data package from 127.0.0.1" in str(error)


# --- approach and level --------------------------------------------------------------------------------------
@pytest.mark.hil  # the wall-clock 8 ms loop over the RTDE emulator: run alone
def test_approach_to_contact_and_relieve(emu: UrEmulator, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "ur5e-emulated", "--out", str(tmp_path), "--json",
                                      *cli_set(emu)])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    opened, contact, relieve = summary["steps"][:3]
    assert opened["ok"] and contact["reason"] == "contact" and relieve["reason"] == "relieved"
    # 5 mm to the plane, then the threshold's 20 N on the plate's 5 × 2e4 N/m: 0.2 mm more (and the run-on)
    assert 5.0e-3 <= contact["evidence"]["distance"] <= 5.6e-3
    assert float(np.linalg.norm(emu.contact_wrench()[:3])) < 20.0  # relieved: under the contact threshold
    assert summary["loop"]["period_ms"] == 8.0


@pytest.mark.hil  # the wall-clock 8 ms loop over the RTDE emulator: run alone
def test_level_on_a_tilted_plane_leaves_the_plate_flush(tmp_path: Path) -> None:
    tilt = math.radians(3.0)
    with UrEmulator(rtde_port=0, script_port=0, surface_below=0.005, tilt_x=tilt, seed=2) as e:
        before = tool_z_tilt(e)
        result = CliRunner().invoke(cli, ["level", "--profile", "ur5e-emulated", "--out", str(tmp_path), "--json",
                                          *cli_set(e)])
        after = tool_z_tilt(e)
    assert result.exit_code == 0, result.output
    assert before == pytest.approx(3.0, abs=1e-6)
    # A stop on the torque threshold alone would leave the plate T_thr / K past flush, K = 4 k h² the plate's
    # rotational stiffness on its corner springs (0.6 / 32 rad = 1.07°); the settle stage stops within flush_band ×
    # T_thr of zero torque about the face centre (0.07° per axis); what the arm's servo lag (τ 0.1 s) and the
    # window's averaging add is not modelled here (measured: 0.04–0.17° over seeds and machine loads). It must
    # leave under a quarter of what the threshold stop alone would.
    stiffness = 4 * PROBE_STIFFNESS * HALF_WIDTH**2
    assert after < 0.25 * math.degrees(TORQUE_THRESHOLD / stiffness)


def test_the_printed_drivers_lines_make_a_profile_that_checks(tmp_path: Path) -> None:
    from drivers.emulators.ur import main

    lines: list[str] = []
    runner = threading.Thread(target=main, args=(["--rtde-port", "0", "--script-port", "0", "--for", "4"],),
                              kwargs={"echo": lines.append}, daemon=True)
    runner.start()
    wait_until(lambda: "Ctrl-C to stop" in lines, "the emulator's banner")
    block = lines[lines.index("point a profile at it with:") + 1:lines.index("Ctrl-C to stop")]
    profile = tmp_path / "mine.yaml"
    # the printed block, as a user pastes it under their profile's first lines
    profile.write_text("extends: ur5e-example\nloop: {realtime: false}\n" + "\n".join(b[2:] for b in block) + "\n")
    result = CliRunner().invoke(cli, ["check", "--profile", str(profile), "--seconds", "0.3"])
    runner.join(timeout=10)
    assert result.exit_code == 0, result.output
    assert result.output.count(" ok") >= 3
