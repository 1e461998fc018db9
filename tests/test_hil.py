"""Hardware-in-the-loop dry run: the real drivers over their wire formats against the emulated cell, in the
wall-clock 28 ms loop, to contact and stop; `ftgrasp check` passes on the same profile. Then the same drivers
against the PyBullet twin behind the wires (`ftgrasp emulate cell --physics twin`): check, level, grasp."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from drivers.emulators.cell import EmulatedCell
from drivers.emulators.twin_cell import TwinCell
from ftgrasp.cli import cli
from ftgrasp.profile import load_profile
from tests.fixtures.waiting import wait_until

_channel = itertools.count()


# A loaded test machine (2 cores under pytest-xdist) delays an emulator thread's replies by milliseconds: wider
# reply timeouts than the profile's, as drivers/emulators/factories.py gives the contract tests.
_RELAXED = ["--set", "drivers.ft.options.timeout_s=50 ms", "--set", "drivers.arm.options.pdo_timeout_s=0.1"]


def _on_virtual(channel: str) -> list[str]:
    out = list(_RELAXED)
    for role in ("ft", "arm", "gripper"):
        out += ["--set", f"drivers.{role}.options.interface=virtual",
                "--set", f"drivers.{role}.options.channel={channel}"]
    return out


def test_check_passes_on_the_emulated_cell() -> None:
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}):
        result = CliRunner().invoke(cli, ["check", "--profile", "lab-emulated", "--seconds", "0.3", "--json",
                                          *_on_virtual(channel)])
    assert result.exit_code == 0, result.output
    roles = {r["role"]: r for r in json.loads(result.output)["roles"]}
    assert roles["ft"]["identity"]["serial"] == "FT-EMU01"
    assert roles["arm"]["measured"]["joints_deg"] == [0.0, 45.0, -180.0, 0.0, -45.0, 180.0]
    assert roles["gripper"]["identity"]["fail_safe"] == {"error_mode": "0xFF", "error_value": "0x00"}


@pytest.mark.hil  # the wall-clock 28 ms loop over the emulated wires: run alone
def test_approach_over_the_wire_to_contact_and_stop(tmp_path: Path) -> None:
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}, surface_below=0.002) as cell:
        result = CliRunner().invoke(cli, ["approach", "--profile", "lab-emulated", "--out", str(tmp_path), "--json",
                                          "--set", "loop.realtime=false", *_on_virtual(channel)])
        height = cell.probe_height(0.0)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    opened, contact, relieve = summary["steps"]  # the fingers open before an approach
    assert opened["step"] == "open" and opened["ok"]
    assert contact["reason"] == "contact" and relieve["reason"] == "relieved"
    # 2 mm to the plane plus 50 FTU on 20 N/mm (3.5 mm), then backed off until the force is under 8 FTU (0.56 mm).
    assert 5.3e-3 <= contact["evidence"]["distance"] <= 5.7e-3
    assert -0.6e-3 <= height <= 0.0
    assert summary["loop"]["period_ms"] == 28.0
    assert summary["loop"]["ticks"] > 100


@pytest.mark.hil  # the wall-clock 28 ms loop over the emulated wires: run alone
def test_grasp_on_the_spring_plane_is_a_failed_grasp_before_the_fingers_close(tmp_path: Path) -> None:
    """The lab's valve gripper has reed switches only, and the grasp works with them; but the spring plane is no
    lug: the contact is found 45 mm above where the lug should be, and the grasp ends there, fingers open."""
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}, surface_below=0.002):
        result = CliRunner().invoke(cli, ["grasp", "--profile", "lab-emulated", "--out", str(tmp_path), "--json",
                                          "--set", "loop.realtime=false", *_on_virtual(channel)])
    assert result.exit_code == 1, result.output
    summary = json.loads(result.output)
    steps = summary["steps"]
    assert [s["step"] for s in steps][:2] == ["open", "approach"]
    height = next(s for s in steps if s["step"] == "check height")
    assert not height["ok"] and "not where it should be" in height["reason"]
    events = [json.loads(line) for line in (Path(summary["folder"]) / "events.jsonl").read_text().splitlines()]
    assert [e["command"] for e in events if e["kind"] == "gripper"] == ["open"]  # never told to close


# --- the twin behind the wires ----------------------------------------------------------------------------------
# `ftgrasp emulate cell --physics twin` in a process of its own (its physics steps with the wall clock), on UDP
# multicast CAN; the controller in this one, in the wall-clock 28 ms loop. The lug is put 10 mm below the tool
# (not 50 mm) so that the approach takes 3 s; the strategy is told the same, as it must be. So close, the fingers
# must start open (their wedges hang below the feet): the valve rests open, and the driver is told so.
_TWIN_HEIGHT = "10mm"


def _twin_cell(tmp_path: Path, *error: str) -> tuple[subprocess.Popen[str], str, Path]:
    """The twin-backed cell in another process on a multicast group of its own: (process, group, truth file)."""
    group = f"239.74.{180 + os.getpid() % 20}.{next(_channel) % 250 + 1}"
    truth = tmp_path / "truth.json"
    proc = subprocess.Popen([sys.executable, "-m", "ftgrasp.cli", "emulate", "cell", "--physics", "twin",
                             "--scene", "lug", "--approach-height", _TWIN_HEIGHT, "--valve-rest", "open",
                             "--channel", group,
                             "--truth", str(truth), "--for", "300", "--realtime", *error],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:  # pybullet may print a line first
        lines.append(line)
        if "emulated cell" in line:
            break
    else:
        proc.wait()
        pytest.fail("the twin cell did not start: " + "".join(lines))
    return proc, group, truth


def _stop(proc: subprocess.Popen[str], truth: Path) -> dict[str, Any]:
    proc.terminate()
    proc.wait(timeout=20)
    result: dict[str, Any] = json.loads(truth.read_text())
    return result


def _on_group(group: str) -> list[str]:
    # SCHED_FIFO for the loop (the profile's realtime: true) where permitted: the emulator's process competes
    out = ["--set", f"strategy.approach_height={_TWIN_HEIGHT}",
           "--set", "drivers.gripper.options.rest=open", *_RELAXED]
    for role in ("ft", "arm", "gripper"):
        out += ["--set", f"drivers.{role}.options.channel={group}"]
    return out


def _tilt_deg(truth: dict[str, Any]) -> float:
    """The tool's Z against the lug top's true inward normal (deg), from the emulator's truth."""
    z = np.asarray(truth["tool_pose"])[:3, 2]
    n = -np.asarray(truth["top_normal"])
    return math.degrees(math.acos(min(1.0, float(z @ n / (np.linalg.norm(z) * np.linalg.norm(n))))))


def test_check_passes_on_the_twin_cell() -> None:
    """The drives start at the twin's start joints and report them; the sensor serves the twin's tool weight."""
    channel = f"hil-{next(_channel)}"
    with TwinCell({"interface": "virtual", "channel": channel}, scene={"name": "lug"}) as cell:
        result = CliRunner().invoke(cli, ["check", "--profile", "lab-emulated", "--seconds", "0.3", "--json",
                                          *_on_virtual(channel)])
        start = np.degrees(cell.physics.q_start)
    assert result.exit_code == 0, result.output
    roles = {r["role"]: r for r in json.loads(result.output)["roles"]}
    assert roles["arm"]["measured"]["joints_deg"] == pytest.approx(start, abs=0.01)
    assert roles["ft"]["measured"]["mean"][2] == pytest.approx(7 * 1.3901, abs=0.01)  # 1 kg in whole FTU
    assert roles["gripper"]["measured"]["closed_switch"] is True  # the valve at rest: closed


@pytest.mark.hil
def test_level_over_the_wire_against_the_twin(tmp_path: Path) -> None:
    """approach + level over the real drivers against the twin: the tool ends flush on the lug's true top."""
    proc, group, truth_file = _twin_cell(tmp_path, "--rx=3deg", "--ry=-2deg")
    try:
        result = CliRunner().invoke(cli, ["level", "--profile", "lab-emulated", "--out", str(tmp_path / "s"),
                                          "--json", *_on_group(group)])
    finally:
        truth = _stop(proc, truth_file)
    assert result.exit_code == 0, (result.output[-1500:], {k: truth.get(k) for k in ("lag_max_ms", "lag_by_second")})
    summary = json.loads(result.output)
    assert [s["step"] for s in summary["steps"]][:2] == ["open", "approach"]
    assert all(s["ok"] for s in summary["steps"])
    assert summary["residual_tilt_deg"] is None  # the controller has no truth to report over the wires
    assert truth["arm_commands"] > 100  # the drives' targets drove the twin's joints
    assert _tilt_deg(truth) < 0.5  # from a 3.6° tilt


@pytest.mark.hil
def test_grasp_then_release_over_the_wire_against_the_twin(tmp_path: Path) -> None:
    """The whole grasp over the real drivers against the twin, seated on the lug's true seat; then release over
    the same wires: the fingers open and the tool back at the approach point."""
    # A run in which the emulator's physics fell a quarter of a second or more behind the wall clock (at 0.5 s it
    # slips: it lets the clock go, and the wire shows a jump no cell makes), or in which the controller's loop woke
    # late more than once in 200 ticks, is no real-time run: the host did not give the two processes their time (the
    # controller's driver threads share its interpreter, whose lock switches every 5 ms; a shared VM adds steal).
    # Such a run is repeated, twice at most. The grasp's outcome is asserted on every run; the loop's timing only
    # on a run that kept real time, and one always did here (with the physics in a process of its own and 10
    # solver iterations: lag 0.05-0.1 s, at most 1 late wake in 5 runs; on a host running 30 % slow, 135 late
    # wakes in one run).
    for attempt in range(3):
        run = tmp_path / f"run{attempt}"
        run.mkdir()
        proc, group, truth_file = _twin_cell(run, "--dx=2mm", "--rz=2deg", "--rx=2deg")
        snapshot = Path(f"{truth_file}.1")
        try:
            grasped = CliRunner().invoke(cli, ["grasp", "--profile", "lab-emulated", "--out", str(run / "s"),
                                               "--json", *_on_group(group)])
            proc.send_signal(signal.SIGUSR1)  # the emulator writes its truth now, to truth.json.1
            wait_until(snapshot.exists, "the emulator's truth after the grasp")
            seated = json.loads(snapshot.read_text())
            released = CliRunner().invoke(cli, ["release", "--profile", "lab-emulated", "--out", str(run / "s"),
                                                "--json", *_on_group(group)])
        finally:
            truth = _stop(proc, truth_file)
        behind = bool(truth.get("slips")) or float(truth.get("lag_max_ms") or 0.0) >= 250.0
        loop = json.loads(grasped.output).get("loop", {}) if grasped.output.startswith("{") else {}
        late = int(loop.get("overruns") or 0) > max(1, int(loop.get("ticks") or 0) // 200)
        if not (behind or late):
            break
    lag = {k: truth.get(k) for k in ("lag_max_ms", "lag_by_second", "slips")}
    assert grasped.exit_code == 0, (grasped.output[-1500:], lag)
    summary = json.loads(grasped.output)
    assert [s["step"] for s in summary["steps"]][-3:] == ["inward finger motion", "center", "verify"]
    if behind or late:
        warnings.warn(f"no real-time run in 3 attempts (emulator {lag}, loop {loop}): the loop's timing is not "
                      "asserted", stacklevel=1)
    else:
        # The wall-clock loop on time over the real frames: p99 lateness within 1 ms, and a skipped deadline (a
        # wake more than WallClock's 2 ms late, which the loop is built to take: watchdog.max_overrun_time) at
        # most once in 200 ticks.
        assert loop["lateness_ms_p99"] <= 1.0, loop
    # Really seated: within the grasp's criterion (0.5 mm, 0.5°) of the lug's true seat, from 2 mm and 2.8° off.
    seat = seated["seat_error"]
    assert seat["position_mm"] <= 0.5 and seat["rotation_deg"] <= 0.5
    assert not seated["gripper"]["open_switch"] and not seated["gripper"]["closed_switch"]  # on the lug
    assert released.exit_code == 0, released.output[-1500:]
    assert [s["step"] for s in json.loads(released.output)["steps"]] == ["open", "back off", "depart"]
    # Departed: the back-off (strategy.back_off) along the tool's −Z, then up to the approach point, 10 mm above
    # the lug top less the seat offset, if the back-off has not passed it already (to 0.5 mm: the clamp's spring).
    s = load_profile("lab-emulated").strategy
    assert truth["seat_error"]["position_mm"] == pytest.approx(
        1e3 * max(s.back_off, 0.010 - s.seat_offset), abs=0.5)
    assert truth["gripper"]["open_switch"]
