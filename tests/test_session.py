"""Sessions on the kinematic spring cell: approach to contact, faults stop safely, records survive SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.control.base import Finished, Motion, Step, Tick
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import Interrupted, SafetyFault
from ftgrasp.hal import GripperCommand, Lifecycle
from ftgrasp.profile import load_profile
from ftgrasp.record import COLUMNS, read_session
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach
from tests.fixtures import world_of
from tests.fixtures.waiting import wait_until

FTU = 1.3900668  # N


def sim_profile(*overrides: str):
    return load_profile("sim", ["drivers.ft.options.noise_force=0", "drivers.ft.options.noise_torque=0",
                                *overrides])


def test_approach_stops_at_contact_with_the_spring_and_relieves(tmp_path: Path) -> None:
    profile = sim_profile()
    with Session(profile, "approach", out=tmp_path) as s:
        steps = approach(s)
        world = world_of(s)
    assert [st.step for st in steps] == ["approach", "relieve"]
    assert all(st.ok for st in steps)
    contact = steps[0].evidence
    # The plane is 20 mm below the tool; 50 FTU on a 20 N/mm spring is 3.475 mm of penetration, reached within one
    # 0.1 mm increment (the law slows the step to zero at the threshold).
    assert 20.0 + 50 * FTU / 20.0 - 0.1 <= contact["distance"] * 1e3 <= 20.0 + 50 * FTU / 20.0 + 0.1
    assert abs(contact["delta_force"]) >= 0.99 * 50 * FTU  # approach.stall_fraction = 1 %
    # Relieved: the contact force is at most 8 FTU once backdrive has finished.
    assert world is not None
    assert np.linalg.norm(world.contact_force) <= 8 * FTU + 1e-6
    log = read_session(s.folder)
    summary = json.loads((s.folder / "summary.json").read_text())
    assert summary["ok"] is True and summary["fault"] is None
    assert len(log) == sum(r["ticks"] for r in summary["motions"])
    assert set(log.motion) == {"hold", "approach", "contact hold", "backdrive"}
    assert summary["loop"]["overruns"] == 0


def _run_until_fault(tmp_path: Path, *overrides: str) -> tuple[Session, SafetyFault]:
    s = Session(sim_profile(*overrides), "approach", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        approach(s)
    return s, info.value


def _move_into_the_plane(s: Session) -> None:
    """A plain position move 45 mm along the tool's Z, through the sim's 20 N/mm plane 20 mm below the tool: an
    obstacle the move does not stop for (only a guarded approach does), so the force grows 20 N per mm until the
    400 N ceiling (sim.yaml's limits.max_force) stops it, 20 mm in."""
    p = s.profile
    s.run(PositionMove.from_settings(p.motions.move, p.loop.period, (0.0, 0.0, 0.045)))


def test_force_ceiling_stops_the_motion_where_it_is(tmp_path: Path) -> None:
    s = Session(sim_profile(), "move", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        _move_into_the_plane(s)
    fault = info.value
    assert "exceeds the ceiling limits.max_force" in str(fault)
    assert fault.evidence["force_N"] > 400.0
    log = read_session(s.folder)
    world = world_of(s)
    # Nothing was written after the fault: the arm's last command is the last logged setpoint.
    last_sp_z = log.columns["sp_z"][-1]
    assert world is not None
    tool_z = (world.command @ s.E)[2, 3]
    assert tool_z == pytest.approx(0.02 - last_sp_z, abs=1e-9)
    assert all(d.state is Lifecycle.CLOSED for d in s.drivers)
    summary = json.loads((s.folder / "summary.json").read_text())
    assert summary["fault"]["type"] == "SafetyFault"
    assert any(e["kind"] == "fault" for e in log.events)


def test_workspace_box_stops_a_motion_that_finds_nothing(tmp_path: Path) -> None:
    # Surface far below: approach would travel 300 mm; the box allows 100 mm down.
    _, fault = _run_until_fault(tmp_path, "drivers.arm.options.start_xyz=[0.5, 0, 0.3]",
                                "limits.workspace.z=[-10 mm, 100 mm]", "motions.approach.max_ticks=5000")
    assert "leaves the workspace box along z" in str(fault)


def test_a_sensor_that_stops_is_a_fault(tmp_path: Path) -> None:
    _, fault = _run_until_fault(tmp_path, "drivers.ft.options.ft_freeze_after=1.0")
    assert "has not advanced for 4 ticks" in str(fault)


def test_a_nan_sample_is_a_fault(tmp_path: Path) -> None:
    _, fault = _run_until_fault(tmp_path, "drivers.ft.options.ft_nan_after=1.0")
    assert "NaN" in str(fault)
    assert fault.evidence["seq"] > 0


def test_a_fault_keeps_the_gripper_closed(tmp_path: Path) -> None:
    s = Session(sim_profile(), "move", out=tmp_path)
    with pytest.raises(SafetyFault), s:
        s.gripper_command(GripperCommand.CLOSE)
        _move_into_the_plane(s)
    world = world_of(s)
    assert world is not None and world.gripper_closed is True


class _InterruptAt(Motion):
    name = "interrupt"

    def __init__(self, at: int) -> None:
        super().__init__(max_ticks=1000)
        self.at = at

    def _step(self, tick: Tick) -> Step | Finished:
        if tick.index == self.at:
            raise KeyboardInterrupt
        return Step(np.array([0.0, 0.0, 1e-5]), np.zeros(3))


def test_ctrl_c_is_a_fault_recorded_with_the_ticks_before_it(tmp_path: Path) -> None:
    s = Session(sim_profile(), "approach", out=tmp_path)
    with pytest.raises(Interrupted), s:
        s.run(_InterruptAt(7))
    log = read_session(s.folder)
    assert len(log) == 7
    assert log.columns["sp_z"][-1] == pytest.approx(7e-5, abs=1e-12)
    assert json.loads((s.folder / "summary.json").read_text())["fault"]["type"] == "Interrupted"


def test_cli_approach_json_and_exit_codes(tmp_path: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path), "--json"])
    assert ok.exit_code == 0, ok.output
    data = json.loads(ok.output)
    assert data["ok"] is True and [s["step"] for s in data["steps"]] == ["open", "approach", "relieve"]
    assert data["steps"][1]["reason"] == "contact"
    # A ceiling below the approach's own threshold (69.5 N) could never let an approach end: refused at load.
    refused = runner.invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path),
                                  "--set", "limits.max_force=30 N"])
    assert refused.exit_code == 2 and "limits.max_force" in refused.output
    bad = runner.invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path),
                              "--set", "drivers.ft.options.ft_nan_after=1.0"])
    assert bad.exit_code == 1
    assert "fault: the F/T sensor sent a sample with NaN" in bad.output and "Traceback" not in bad.output
    usage = runner.invoke(cli, ["approach", "--profile", "sim", "--set", "loop.period=0.1 ms"])
    assert usage.exit_code == 2 and "at least 1 ms" in usage.output


def _rows(folder: Path) -> int:
    with open(folder / "ticks.csv") as f:
        return sum(1 for _ in f)


def test_sigkill_loses_at_most_the_last_tick(tmp_path: Path) -> None:
    """Kill a wall-clock session mid-approach with SIGKILL; the log must hold every tick up to the kill."""
    cmd = [sys.executable, "-m", "ftgrasp.cli", "approach", "--profile", "sim", "--out", str(tmp_path),
           "--set", "loop.clock=wall", "--set", "loop.period=10 ms", "--set", "motions.approach.speed=2 mm/s"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        def logging() -> bool:
            found = [p for p in tmp_path.iterdir() if (p / "ticks.csv").is_file()]
            return bool(found) and _rows(found[0]) > 60

        wait_until(logging, "the session to log 60 ticks", timeout=20.0)
        folder = next(p for p in tmp_path.iterdir() if (p / "ticks.csv").is_file())
        os.kill(proc.pid, signal.SIGKILL)
        killed_at_rows = _rows(folder) - 1
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    log = read_session(folder)
    # Every complete row is readable, at most one torn row is lost, and nothing else is.
    assert len(log) >= killed_at_rows - 1 >= 59
    assert not (folder / "summary.json").exists()
    approach_ticks = log.ticks[np.array(log.motion) == "approach"]
    assert np.array_equal(approach_ticks, np.arange(len(approach_ticks)))
    t = log.columns["t"]
    assert np.all(np.diff(t) > 0)
    assert len(COLUMNS) == len(log.columns) + 3


def test_a_driver_exception_is_a_fault_that_names_the_driver(tmp_path: Path) -> None:
    fail_at = 30
    profile = sim_profile(f"drivers.arm.options.fail_write_at={fail_at}")
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault) as info, s:
        approach(s)
    assert "driver fault: sim-arm: bus off at setpoint 30" in str(info.value)
    summary = json.loads((s.folder / "summary.json").read_text())
    assert summary["fault"]["evidence"]["driver_error"].startswith("sim-arm")
    log = read_session(s.folder)
    world = world_of(s)
    assert world is not None
    # The failed tick is not logged as done: the last logged setpoint is the arm's last accepted command.
    assert (world.command @ s.E)[2, 3] == pytest.approx(0.02 - log.columns["sp_z"][-1], abs=1e-12)
    # Which tick that is, by counting writes: the bias hold writes on all its bias.samples ticks but the last
    # (which finishes it), then the approach writes once a tick from tick 0; the write that fails is not logged.
    bias_writes = profile.bias.samples - 1
    assert log.motion[-1] == "approach" and log.ticks[-1] == fail_at - bias_writes - 2


def test_a_fault_keeps_the_steps_finished_before_it_with_their_evidence(tmp_path: Path) -> None:
    # A clean level on the kinematic cell, then the same with the arm's bus failing in the relieve after identify:
    # the JSON and summary.json still list open, approach and identify with the identified point, then the fault.
    from click.testing import CliRunner

    from ftgrasp.cli import cli

    # The kinematic cell's 20 N/mm plane stops a 20 mm/s approach within its ceilings: the test needs a fault after
    # identify, not the thesis's 3.6 mm/s.
    args = ["level", "--profile", "sim", "--json", "--set", "motions.approach.speed=20 mm/s"]
    clean = json.loads(CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "clean")]).output)
    # A motion writes a setpoint on every tick but its last (which finishes it): count the writes up to the relieve.
    before = sum(m["ticks"] - 1 for m in clean["motions"][:clean["motions"].index(
        next(m for m in clean["motions"] if m["motion"] == "backdrive"))])
    result = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "fault"),
                                      "--set", f"drivers.arm.options.fail_write_at={before + 10}"])
    assert result.exit_code == 1
    faulted = json.loads(result.output)
    assert [s["step"] for s in faulted["steps"]] == ["open", "approach", "identify"]
    assert faulted["fault"]["message"].startswith("driver fault: sim-arm: bus off")
    identify = {s["step"]: s for s in clean["steps"]}["identify"]
    assert faulted["steps"][-1] == identify and faulted["contact_point_mm"] == clean["contact_point_mm"]
    written = json.loads((Path(faulted["folder"]) / "summary.json").read_text())
    assert written["steps"] == faulted["steps"] and written["fault"] == faulted["fault"]
