"""The twin-backed cell's physics in a process of its own (`drivers.emulators.twin_process.PhysicsProcess`): the
same numbers as the in-thread `TwinPhysics` gives the emulators, commands applied at the physics time they were
stamped with, the truth over the pipe, a clean stop, and no child left behind when the emulator dies."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.arm import puma560
from drivers.emulators.twin_cell import TwinPhysics
from drivers.emulators.twin_process import PhysicsProcess, PhysicsProcessError
from ftgrasp.hal import GripperCommand
from tests.fixtures.waiting import wait_until

# Building the world in the child takes 2-5 s here (imports, the URDF, a second of settling): one for the module.
START_S = 60.0


@pytest.fixture(scope="module")
def physics() -> Iterator[PhysicsProcess]:
    proxy = PhysicsProcess(TwinPhysics, {"name": "lug", "lug": {"approach_height": "50 mm"}},
                           gripper={"rest": "closed"}, solver_iterations=10)
    proxy.start()
    yield proxy
    proxy.close()


def test_the_child_reports_the_arm_at_its_start_pose(physics: PhysicsProcess) -> None:
    """The joints published are the twin's start joints, where the tool sits 50 mm above the lug (the start pose
    comes from the arm's inverse kinematics, so its forward kinematics must give back the tool's start)."""
    q = physics.joints()
    assert q.shape == (6,) and np.all(np.isfinite(q))
    # The servos hold the arm where it settled: within 1 mrad of the start joints (the twin's servo settles to
    # well under that in its second of settling; the drives' following-error window is 0.2 rad).
    assert np.max(np.abs(q - physics.q_start)) < 1e-3
    tool = puma560.fkine(q) @ physics.tool
    start = puma560.fkine(physics.q_start) @ physics.tool
    assert np.linalg.norm(tool[:3, 3] - start[:3, 3]) < 1e-3


def test_the_wrench_is_the_tools_weight_at_rest(physics: PhysicsProcess) -> None:
    """In free space the wrist reads the tool's weight: 1 kg (the emulated cell's tool), 9.81 N, within the
    testbed sensor model's noise and its 1 FTU (1.39 N) resolution."""
    f = physics.wrench()[:3]
    assert math.isclose(float(np.linalg.norm(f)), 9.81, abs_tol=1.5)


def test_a_joint_target_moves_the_twins_arm(physics: PhysicsProcess) -> None:
    """A 5 mrad step on the waist, ramped over 28 ms, is followed: the measured waist gets within 0.5 mrad of it
    (the twin's servo settles in about 0.2 s; the deadline is the fixture's), and the command is counted."""
    before = physics.truth()["arm_commands"]
    target = physics.joints()
    target[0] += 5e-3
    physics.command(target, 0.028)
    wait_until(lambda: abs(physics.joints()[0] - target[0]) < 5e-4, "the waist at its new target")
    assert physics.truth()["arm_commands"] == before + 1
    physics.command(target - np.array([5e-3, 0, 0, 0, 0, 0]), 0.028)  # back where it was


def test_the_valve_opens_the_fingers(physics: PhysicsProcess) -> None:
    """The valve switched open: the gripper model leaves its closed switch and reaches the open one (a 2 s stroke
    by default)."""
    assert physics.gripper_state()["valve"] is GripperCommand.CLOSE
    physics.command_gripper(GripperCommand.OPEN)
    wait_until(lambda: physics.gripper_state()["open_switch"], "the open switch", timeout=10.0)
    state = physics.gripper_state()
    assert state["valve"] is GripperCommand.OPEN and not state["closed_switch"]
    assert state["opening"] == pytest.approx(float(physics.gripper_options.stroke), abs=2e-3)


def test_the_truth_comes_over_the_pipe_and_time_runs_with_the_wall_clock(physics: PhysicsProcess) -> None:
    first = physics.truth()
    wait_until(lambda: physics.truth()["physics_time"] > first["physics_time"] + 0.05, "50 ms of physics")
    truth = physics.truth()
    assert truth["scene"] == "lug" and truth["slips"] == 0
    assert physics.error is None


def test_a_bad_scene_is_a_value_error_naming_the_field() -> None:
    with pytest.raises(ValueError, match="approach_height"):
        PhysicsProcess(TwinPhysics, {"name": "lug", "lug": {"approach_height": "fifty"}})


def test_the_child_stops_with_its_emulator_and_close_keeps_the_last_truth() -> None:
    """An emulator killed outright (SIGKILL: no clean-up runs) leaves no physics process behind: the child sees
    its pipe close and exits."""
    code = ("import sys\n"
            "from drivers.emulators.twin_cell import TwinPhysics\n"
            "from drivers.emulators.twin_process import PhysicsProcess\n"
            "p = PhysicsProcess(TwinPhysics, {'name': 'pin'})\n"
            "p.start()\n"
            "print(p.pid, flush=True)\n"
            "sys.stdin.read()\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        assert proc.stdout is not None
        child = int(proc.stdout.readline())
        assert _alive(child)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        wait_until(lambda: not _alive(child), "the physics process to exit after its emulator", timeout=START_S)
    finally:
        proc.kill()
        proc.wait(timeout=10)

    proxy = PhysicsProcess(TwinPhysics, {"name": "pin"})
    proxy.start()
    wait_until(lambda: proxy.truth()["physics_time"] > 0.0, "the physics to run")
    proxy.close()
    assert not _alive(proxy.pid)
    final = proxy.truth()
    assert final["scene"] == "pin" and final["physics_time"] > 0.0
    proxy.close()  # twice is safe
    assert proxy.error is None


def test_a_dead_child_is_an_error_not_a_hang() -> None:
    """The physics process killed: the cell's `error` names it, the truth says so, and close returns."""
    proxy = PhysicsProcess(TwinPhysics, {"name": "pin"})
    proxy.start()
    os.kill(proxy.pid, signal.SIGKILL)
    wait_until(lambda: proxy.error is not None, "the dead physics process to be noticed")
    assert isinstance(proxy.error, PhysicsProcessError) and "exited" in str(proxy.error)
    proxy.command(proxy.q_start, 0.028)  # a command to a dead child is dropped, not raised into a bus thread
    proxy.close()
    assert "error" in proxy.truth()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False
