"""The PyBullet twin: its PUMA 560 against the DH kinematics and rtb's dynamics, the wrist sensor against the
tool's known weight and a known push, the servos' lag, contact with the block, the world's lifetime, and what the
drivers offer the CLI and the reporting layer (scenarios, profile problems, the ground truth).

One world per module where the tests can share it (moving the arm between orientations is cheap, building a
world is not); every test leaves the arm back at its start pose.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("pybullet")

import drivers
from drivers.arm import puma560
from drivers.twin import puma_urdf
from drivers.twin.drivers import TwinArm, TwinForceTorqueSensor, TwinGripper
from drivers.twin.options import SceneOptions, TwinArmOptions, TwinSensorOptions
from drivers.twin.physics import AXES
from drivers.twin.world import TwinWorld
from ftgrasp import registry, spatial
from ftgrasp.cli import cli
from ftgrasp.errors import ConfigError, DriverError
from ftgrasp.hal import DriverContext, GripperCommand, GroundTruth, Scenario
from ftgrasp.profile import load_profile
from ftgrasp.report import Report
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach
from tests.fixtures import world_of
from tests.fixtures.twin import lug_cell

G = np.array([0.0, 0.0, -9.80665])
PERIOD = 0.028
TOOL_MASS = 1.0
TOOL_COM = (0.012, -0.006, 0.09)  # sensor frame, off the axis so that every torque component is exercised
E = spatial.transform(None, (0.0, 0.0, 0.1624))
DOWN = spatial.rot_x(math.pi)  # the tool pointing straight down


class Cell:
    """The three twin drivers on one context, configured and active, over the block scene (``scene`` adds to the
    sensor's scene options)."""

    def __init__(self, settings: dict[str, Any] | None = None, ft: dict[str, Any] | None = None,
                 arm: dict[str, Any] | None = None, scene: dict[str, Any] | None = None) -> None:
        self.context = DriverContext(settings=settings or {})
        # The physics tests read PyBullet's reaction itself: the ideal sensor model, no testbed noise.
        # the block 20 mm below (its clearance), nearer than the profile default: these tests move the tool there
        options = {"model": "ideal", "scene": {"name": "block", "clearance": 0.020, **(scene or {})}, **(ft or {})}
        self.ft = TwinForceTorqueSensor(TwinForceTorqueSensor.Options(**options), self.context)
        self.arm = TwinArm(TwinArm.Options(**(arm or {})), self.context)
        self.gripper = TwinGripper(None, self.context)
        for d in (self.ft, self.arm, self.gripper):
            d.configure()
        for d in (self.ft, self.arm, self.gripper):
            d.activate()
        self.world: TwinWorld = self.arm.world
        self.E = self.world.E
        self.start_tool = self.arm.read().flange @ self.E

    def tick(self, tool_setpoint: np.ndarray | None = None) -> None:
        if tool_setpoint is not None:
            self.arm.write(tool_setpoint @ spatial.inverse(self.E))
        self.world.advance(PERIOD)

    def move_tool(self, target: np.ndarray, seconds: float = 1.2, settle: float = 1.0) -> None:
        """Stream setpoints from the measured tool pose to ``target`` (screw-free: linear + geodesic), then
        hold it for ``settle`` s."""
        start = self.arm.read().flange @ self.E
        r = spatial.log_so3(start[:3, :3].T @ target[:3, :3])
        n = max(1, round(seconds / PERIOD))
        for k in range(1, n + 1):
            s = 0.5 - 0.5 * math.cos(math.pi * k / n)
            T = spatial.transform(start[:3, :3] @ spatial.exp_so3(s * r), start[:3, 3] + s * (target[:3, 3]
                                                                                              - start[:3, 3]))
            self.tick(T)
        for _ in range(round(settle / PERIOD)):
            self.tick(target)

    def sensor_pose(self) -> np.ndarray:
        T: np.ndarray = self.arm.read().flange @ self.world.flange_to_sensor
        return T

    def close(self) -> None:
        for d in (self.gripper, self.arm, self.ft):
            d.close()


@pytest.fixture(scope="module")
def cell() -> Iterator[Cell]:
    c = Cell(ft={"tool_mass": TOOL_MASS, "tool_com": TOOL_COM})
    yield c
    c.close()


def weight_wrench(R_sensor: np.ndarray, mass: float, com: np.ndarray) -> np.ndarray:
    """What a sensor reports for a resting tool: m·g and c × m·g, in the sensor frame."""
    f = R_sensor.T @ (mass * G)
    return np.concatenate([f, np.cross(com, f)])


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --- the model ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bare_client() -> Iterator[tuple[Any, int, int]]:
    """A bare PyBullet client with the twin's URDF (massless tool) and no servos, for kinematics and dynamics."""
    import pybullet as p

    cid = p.connect(p.DIRECT)
    text = puma_urdf.puma_urdf(np.eye(4), E, puma_urdf.ToolBody(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
        f.write(text)
    try:
        robot = p.loadURDF(f.name, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    finally:
        os.unlink(f.name)
    p.setGravity(0.0, 0.0, -9.80665, physicsClientId=cid)
    yield p, cid, robot
    p.disconnect(physicsClientId=cid)


def test_urdf_flange_link_is_the_dh_flange_for_random_joint_angles(bare_client: tuple[Any, int, int]) -> None:
    p, cid, robot = bare_client
    rng = np.random.default_rng(560)
    worst_p = worst_r = 0.0
    for _ in range(50):
        q = rng.uniform(puma560.JOINT_LIMITS[:, 0], puma560.JOINT_LIMITS[:, 1])
        for j in puma_urdf.ARM_JOINTS:
            p.resetJointState(robot, j, float(q[j]), physicsClientId=cid)
        s = p.getLinkState(robot, puma_urdf.FLANGE_LINK, computeForwardKinematics=True, physicsClientId=cid)
        R = np.reshape(p.getMatrixFromQuaternion(s[5]), (3, 3))
        T = puma560.fkine(q)
        worst_p = max(worst_p, float(np.abs(np.asarray(s[4]) - T[:3, 3]).max()))
        worst_r = max(worst_r, float(np.linalg.norm(spatial.log_so3(T[:3, :3].T @ R))))
    # PyBullet stores link poses in float32-like precision: ~2e-7 m is the floor.
    assert worst_p < 1e-6 and worst_r < 1e-6


def test_link_masses_and_centres_of_mass_give_rtbs_gravity_torques(bare_client: tuple[Any, int, int]) -> None:
    rtb = pytest.importorskip("roboticstoolbox")
    ref = rtb.models.DH.Puma560()
    p, cid, robot = bare_client
    for i, link in enumerate(ref.links[1:], start=1):  # link 1: rtb's mass is 0, the twin's 13 kg
        assert puma_urdf.LINK_MASS[i] == pytest.approx(link.m)
        assert np.allclose(puma_urdf.LINK_COM[i], link.r)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(puma560.JOINT_LIMITS[:, 0], puma560.JOINT_LIMITS[:, 1])
        ours = p.calculateInverseDynamics(robot, q.tolist(), [0.0] * 6, [0.0] * 6, physicsClientId=cid)
        theirs = ref.gravload(q, gravity=[0.0, 0.0, -9.80665])
        assert np.allclose(ours, theirs, atol=1e-3), (ours, theirs)


def test_start_pose_points_the_tool_down_at_start_xyz(cell: Cell) -> None:
    tool = cell.start_tool
    assert np.allclose(tool[:3, 3], TwinArmOptions().start_xyz, atol=1e-4)  # servo settled before time 0
    assert np.degrees(spatial.rotation_angle(DOWN.T @ tool[:3, :3])) < 0.01
    q = cell.arm.read().joints
    assert q is not None and abs(q[4]) > math.radians(40)  # well clear of the wrist singularity


# --- the wrist sensor --------------------------------------------------------------------------------------------

ORIENTATIONS = {
    "down": np.eye(3),
    "rx +30°": spatial.rot_x(math.radians(30)),
    "rx -30°": spatial.rot_x(math.radians(-30)),
    "ry -30°": spatial.rot_y(math.radians(-30)),
    "rz 90°, rx 20°, ry 15°": spatial.rot_z(math.pi / 2) @ spatial.rot_x(math.radians(20))
    @ spatial.rot_y(math.radians(15)),
}


def test_static_readings_are_the_tools_weight_and_com_torque_in_every_orientation(cell: Cell) -> None:
    errors = {}
    com = np.asarray(TOOL_COM)
    for name, tilt in ORIENTATIONS.items():
        target = cell.start_tool.copy()
        target[2, 3] += 0.08  # clear of the block 20 mm below when the 160 mm plate tilts (its end drops 40 mm)
        target[:3, :3] = DOWN @ tilt
        cell.move_tool(target)
        sample = cell.ft.read()
        expected = weight_wrench(cell.sensor_pose()[:3, :3], TOOL_MASS, com)
        errors[name] = (rel_err(sample.wrench[:3], expected[:3]), rel_err(sample.wrench[3:], expected[3:]))
        # The tool hangs below the sensor: the reading's force points along gravity.
        assert float((cell.sensor_pose()[:3, :3] @ sample.wrench[:3]) @ G) > 0
    cell.move_tool(cell.start_tool)
    assert max(max(e) for e in errors.values()) < 0.01, errors


def test_static_reading_with_a_rotated_and_offset_sensor_frame() -> None:
    settings = {"tool": {"flange_to_sensor": {"xyz": (0.0, 0.0, 0.035), "rpy": (0.0, 0.0, math.radians(45))},
                         "flange_to_tool": {"xyz": (0.0, 0.0, 0.1624)}}}
    c = Cell(settings, ft={"tool_mass": 1.5, "tool_com": (0.02, 0.0, 0.06)})
    try:
        target = c.start_tool.copy()
        target[2, 3] += 0.05
        target[:3, :3] = DOWN @ spatial.rot_x(math.radians(25))
        c.move_tool(target)
        expected = weight_wrench(c.sensor_pose()[:3, :3], 1.5, np.array([0.02, 0.0, 0.06]))
        w = c.ft.read().wrench
        assert rel_err(w[:3], expected[:3]) < 0.01 and rel_err(w[3:], expected[3:]) < 0.01, (w, expected)
    finally:
        c.close()


def test_a_known_push_on_the_tool_changes_the_reading_by_that_wrench(cell: Cell) -> None:
    world, p = cell.world, cell.world.p
    force = np.array([6.0, -4.0, 40.0])  # N, base frame: mostly up, as a surface pushes
    point_S = np.array([0.05, 0.025, 0.0])  # m, a corner region of the plate's bottom face
    cell.move_tool(cell.start_tool, seconds=0.1, settle=0.5)
    before = cell.ft.read().wrench.copy()

    def push() -> None:
        S = world.link_pose(puma_urdf.TOOL_LINK)
        at = (S @ np.append(point_S, 1.0))[:3]
        p.applyExternalForce(world.robot, puma_urdf.TOOL_LINK, force.tolist(), at.tolist(), p.WORLD_FRAME,
                             physicsClientId=world.client)

    world.pre_step.append(push)
    try:
        for _ in range(round(1.0 / PERIOD)):
            cell.tick(cell.start_tool)
        after = cell.ft.read().wrench.copy()
        sensor = world.link_pose(puma_urdf.SENSOR_LINK)
        at = (world.link_pose(puma_urdf.TOOL_LINK) @ np.append(point_S, 1.0))[:3]
    finally:
        world.pre_step.remove(push)
    R, ps = sensor[:3, :3], sensor[:3, 3]
    expected = np.concatenate([R.T @ force, R.T @ np.cross(at - ps, force)])
    change = after - before
    assert rel_err(change[:3], expected[:3]) < 0.02 and rel_err(change[3:], expected[3:]) < 0.02, (change, expected)
    assert np.allclose(world.tool_contact_force(), 0.0)  # the push, not the block
    cell.move_tool(cell.start_tool, seconds=0.1, settle=0.5)


def test_while_moving_the_reading_includes_the_tools_inertial_force(cell: Cell) -> None:
    """bullet3 #4451 (velocity terms in the reaction) and #2966 (doubled reactions under torque control): in
    motion the reading must be m·(g − a) of the tool's COM, in the sensor frame."""
    world, p = cell.world, cell.world.p
    start = cell.start_tool.copy()
    start[2, 3] += 0.03
    cell.move_tool(start, seconds=0.3, settle=0.2)
    worst = peak = 0.0
    for k in range(80):
        T = start.copy()
        T[0, 3] += 0.02 * math.sin(2 * math.pi * 1.5 * k * PERIOD)
        T[2, 3] += 0.01 * math.sin(2 * math.pi * 1.0 * k * PERIOD)
        cell.arm.write(T @ spatial.inverse(cell.E))
        world.advance(PERIOD - 0.001)
        v0 = np.asarray(p.getLinkState(world.robot, puma_urdf.TOOL_LINK, computeLinkVelocity=True,
                                       physicsClientId=world.client)[6])
        world.advance(0.001)
        v1 = np.asarray(p.getLinkState(world.robot, puma_urdf.TOOL_LINK, computeLinkVelocity=True,
                                       physicsClientId=world.client)[6])
        a = (v1 - v0) / 0.001
        R = world.link_pose(puma_urdf.SENSOR_LINK)[:3, :3]
        expected = R.T @ (TOOL_MASS * (G - a))
        worst = max(worst, float(np.abs(cell.ft.read().wrench[:3] - expected).max()))
        peak = max(peak, float(np.linalg.norm(TOOL_MASS * a)))
    assert peak > 1.0  # the motion really accelerates the tool
    assert worst < 0.1, worst  # N; the finite-difference acceleration is the main error
    cell.move_tool(cell.start_tool, seconds=0.5, settle=0.5)


def test_samples_are_stamped_with_world_time_and_numbered_per_advance(cell: Cell) -> None:
    a = cell.ft.read()
    cell.tick()
    b = cell.ft.read()
    assert b.seq == a.seq + 1 and b.stamp == pytest.approx(a.stamp + PERIOD)
    assert b.stamp == cell.world.time and cell.arm.read().stamp == cell.world.time
    assert TwinForceTorqueSensor.simulated and TwinArm.simulated and TwinGripper.simulated


# --- the servos --------------------------------------------------------------------------------------------------

def test_a_5mm_step_shows_servo_lag_and_inertia_within_the_torque_limits(cell: Cell) -> None:
    world = cell.world
    cell.move_tool(cell.start_tool, seconds=0.1, settle=0.3)
    z0 = (cell.arm.read().flange @ cell.E)[2, 3]
    f0 = cell.ft.read().wrench.copy()
    torque_ratio = [0.0]
    force_dev = [0.0]

    def watch() -> None:
        torque_ratio[0] = max(torque_ratio[0], float(np.max(np.abs(world.joint_torques())
                                                            / puma_urdf.TORQUE_LIMITS)))
        force_dev[0] = max(force_dev[0], float(np.abs(world.read_reaction() - f0)[:3].max()))

    target = cell.start_tool.copy()
    target[2, 3] -= 0.005
    world.post_step.append(watch)
    fractions = []
    try:
        for _ in range(20):
            cell.tick(target)
            fractions.append((z0 - (cell.arm.read().flange @ cell.E)[2, 3]) / 0.005)
    finally:
        world.post_step.remove(watch)
    reached = next(i + 1 for i, f in enumerate(fractions) if f >= 0.9)
    assert reached >= 2, fractions  # lag: not at 90 % after one 28 ms tick
    assert reached <= 4, fractions  # but a servo, not a sluggish one
    assert abs(fractions[-1] - 1.0) < 0.03 and max(fractions) < 1.05, fractions
    assert torque_ratio[0] <= 1.0 + 1e-6
    assert force_dev[0] > 0.1  # the tool's inertia shows at the sensor: m·a of the step
    cell.move_tool(cell.start_tool, seconds=0.1, settle=0.5)


def test_the_wrist_is_stiff_and_the_integral_term_holds_a_steady_load(cell: Cell) -> None:
    world, p = cell.world, cell.world.p
    cell.move_tool(cell.start_tool, seconds=0.1, settle=0.3)
    R0 = world.link_pose(puma_urdf.TOOL_LINK)[:3, :3]
    x0 = world.link_pose(puma_urdf.TOOL_LINK)[:3, 3]

    def load() -> None:  # 1 N·m about the tool axis and 30 N down at S
        S = world.link_pose(puma_urdf.TOOL_LINK)
        p.applyExternalTorque(world.robot, puma_urdf.TOOL_LINK, [0.0, 0.0, -1.0], p.WORLD_FRAME,
                              physicsClientId=world.client)
        p.applyExternalForce(world.robot, puma_urdf.TOOL_LINK, [0.0, 0.0, -30.0], S[:3, 3].tolist(), p.WORLD_FRAME,
                             physicsClientId=world.client)

    def twist_and_sag() -> tuple[float, float]:
        T = world.link_pose(puma_urdf.TOOL_LINK)
        return (math.degrees(float(np.linalg.norm(spatial.log_so3(R0.T @ T[:3, :3])))),
                float(np.linalg.norm(T[:3, 3] - x0)))

    world.pre_step.append(load)
    try:
        for _ in range(4):
            cell.tick(cell.start_tool)
        early = twist_and_sag()
        for _ in range(round(2.0 / PERIOD)):
            cell.tick(cell.start_tool)
        late = twist_and_sag()
    finally:
        world.pre_step.remove(load)
    assert early[0] < 0.15 and early[1] < 0.003, early  # stiff before the integral acts: > 10 N/mm
    assert late[0] < 0.3 * early[0] and late[1] < 0.3 * early[1], (early, late)
    cell.move_tool(cell.start_tool, seconds=0.1, settle=2.0)  # the integral unwinds in about a second


def test_unreachable_setpoint_raises_a_kinematics_error_and_keeps_the_arm(cell: Cell) -> None:
    far = cell.start_tool.copy()
    far[0, 3] = 2.0
    q = cell.world.servo.target
    with pytest.raises(puma560.KinematicsError):
        cell.arm.write(far @ spatial.inverse(cell.E))
    cell.tick()
    assert np.array_equal(cell.world.servo.target, q)  # the servos keep the last good target


# --- the block scene and a session -------------------------------------------------------------------------------

def test_block_top_is_20mm_below_the_tool_with_the_pose_error_applied() -> None:
    error = {"dx": 0.004, "dy": -0.003, "dz": 0.002, "rx": 0.05, "ry": -0.03, "rz": 0.1}
    c = Cell(scene={"error": error})
    try:
        truth = c.world.ground_truth()
        top = np.asarray(truth["top_pose"])
        nominal = np.asarray(truth["nominal_top_pose"])
        assert np.allclose(nominal[:3, 3], c.start_tool[:3, 3] - [0.0, 0.0, 0.020], atol=1e-4)
        assert np.allclose(np.linalg.inv(nominal) @ top,
                           spatial.transform(spatial.rpy(0.05, -0.03, 0.1), (0.004, -0.003, 0.002)))
        assert truth["pose_error"] == error
    finally:
        c.close()


def test_pressing_on_the_block_reads_weight_plus_contact_wrench_and_the_block_is_200_N_per_mm(cell: Cell) -> None:
    world, p = cell.world, cell.world.p
    target = cell.start_tool.copy()
    target[2, 3] -= 0.0204  # 0.4 mm into the block's top face, 20 mm below
    cell.move_tool(target, seconds=1.5, settle=1.5)
    reading = cell.ft.read().wrench
    sensor = world.link_pose(puma_urdf.SENSOR_LINK)
    R, ps = sensor[:3, :3], sensor[:3, 3]
    contact = np.zeros(6)
    contacts = p.getContactPoints(bodyA=world.robot, linkIndexA=puma_urdf.TOOL_LINK, physicsClientId=world.client)
    for c in contacts:
        f = c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        contact += np.concatenate([R.T @ f, R.T @ np.cross(np.asarray(c[5]) - ps, f)])
    expected = weight_wrench(R, TOOL_MASS, np.asarray(TOOL_COM)) + contact
    assert len(contacts) == 4  # a flat face: four contact points
    assert rel_err(reading[:3], expected[:3]) < 0.01 and rel_err(reading[3:], expected[3:]) < 0.02
    # The surface pushes up: in base coordinates the contact part points up, against the weight.
    assert float((R @ contact[:3])[2]) > 50.0
    depth = float(np.asarray(world.ground_truth()["top_pose"])[2, 3] - world.link_pose(puma_urdf.TOOL_LINK)[2, 3])
    normal = float(world.tool_contact_force()[2])
    assert normal / depth == pytest.approx(2.0e5, rel=0.05)
    # The true contact centre is the centre of pressure of the contact wrench: in S, where the plate's face (z = 0)
    # carries it, x = −τy/Fz and y = τx/Fz of the contact forces' wrench about S's origin.
    S = world.link_pose(puma_urdf.TOOL_LINK)
    f_S, t_S = np.zeros(3), np.zeros(3)
    for c in contacts:
        f = c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        f_S += S[:3, :3].T @ f
        t_S += S[:3, :3].T @ np.cross(np.asarray(c[5]) - S[:3, 3], f)
    centre = cell.ft.true_contact_centre()
    assert centre is not None and abs(centre[2]) < 1e-4  # on the plate's face
    assert centre[:2] == pytest.approx([-t_S[1] / f_S[2], t_S[0] / f_S[2]], abs=5e-4)
    cell.move_tool(cell.start_tool, seconds=0.5, settle=2.0)
    assert np.allclose(world.tool_contact_force(), 0.0)


INCH = 0.0254  # m, exactly


def test_the_seeded_error_bounds_are_table_3_1_in_the_thesis_units() -> None:
    """Thesis Table 3.1: 0.37, 0.34, 0.25 in; 11.1, 6.3, 8.6 deg (what the profiles gave before the twin's
    settings became its drivers' options)."""
    bounds = SceneOptions().error_bounds
    assert (bounds.dx, bounds.dy, bounds.dz) == (0.37 * INCH, 0.34 * INCH, 0.25 * INCH)
    assert (bounds.rx, bounds.ry, bounds.rz) == (math.radians(11.1), math.radians(6.3), math.radians(8.6))
    assert SceneOptions().error_fraction == 0.5 and SceneOptions().name == "lug"


def test_seeded_pose_error_is_reproducible_and_within_the_bounds() -> None:
    seeded = SceneOptions(seed=3)
    with pytest.raises(ValueError, match="seed draws the whole pose error"):
        SceneOptions(seed=3, error={"dx": "1 mm"})  # two sources of one error: refused, not one silently dropped
    a, b = seeded.pose_error(), seeded.pose_error()
    assert a == b and a != SceneOptions(seed=4).pose_error()
    bounds = seeded.error_bounds.model_dump()
    assert all(abs(a[k]) <= 0.5 * bounds[k] for k in AXES)
    # The draw: numpy's default generator seeded with the seed, one uniform(−1, 1) per axis in dx … rz order,
    # scaled by error_fraction × the bound, so a seed draws the same error as it always has.
    rng = np.random.default_rng(3)
    assert a == {k: rng.uniform(-1.0, 1.0) * 0.5 * bounds[k] for k in AXES}
    assert SceneOptions(error={"dz": "6 mm", "rx": "2 deg"}).pose_error() == {
        "dx": 0.0, "dy": 0.0, "dz": 0.006, "rx": math.radians(2.0), "ry": 0.0, "rz": 0.0}


#: The block 20 mm below the tool and the thesis's approach law (3.6 mm/s to 50 FTU, a frozen setpoint on contact
#: aside, which the contact hold replaces).
BLOCK_20 = ("drivers.ft.options.scene.name=block", "drivers.ft.options.scene.clearance=20 mm",
            "strategy.approach_height=20 mm", "motions.approach.schedule=constant",
            "motions.approach.rate_detection=false")


def twin_block(*overrides: str) -> Any:
    return load_profile("twin", [*BLOCK_20, *overrides])


def test_session_approach_finds_the_block_and_relieves(tmp_path: Path) -> None:
    session = Session(twin_block(), "approach", out=tmp_path)
    report = Report(session)  # the reporting layer adds the drivers' ground truth to the summary
    with session as s:
        steps = approach(s)
        world = world_of(s)
        assert isinstance(world, TwinWorld)
        relieved_force = float(np.linalg.norm(world.tool_contact_force()))
    assert [st.step for st in steps] == ["approach", "relieve"] and all(st.ok for st in steps), steps
    contact = steps[0].evidence
    threshold = s.profile.motions.approach.force_threshold
    assert 0.020 <= contact["distance"] <= 0.0215  # the block is 20 mm below; the arm and block yield a little
    assert -contact["delta_force"] >= 0.99 * threshold
    assert relieved_force <= 8 * 1.3900668 + 1.0
    assert "ground_truth" not in s.summary()  # the session itself knows nothing of the truth
    summary = report.summary()
    assert summary["ground_truth"]["scene"] == "block" and world.closed


def test_a_raised_block_is_met_earlier(tmp_path: Path) -> None:
    with Session(twin_block("drivers.ft.options.scene.error.dz=6 mm"), "approach", out=tmp_path) as s:
        steps = approach(s, relieve=False)
    assert steps[0].ok and 0.014 <= steps[0].evidence["distance"] <= 0.0155


def test_cli_approach_on_the_twin_block(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "twin", *(x for kv in BLOCK_20 for x in ("--set", kv)),
                                      "--out", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["ok"] is True and data["steps"][1]["reason"] == "contact"  # after the fingers opened
    assert data["ground_truth"]["top_pose"][2][3] == pytest.approx(0.28)


def test_an_unknown_scene_is_a_configuration_error_naming_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"choose lug, pin or block"):
        TwinForceTorqueSensor.scenario_overrides(Scenario(scene="moon"))
    with pytest.raises(ValueError, match=r"'lug', 'pin' or 'block'"):  # the schema refuses it too
        TwinSensorOptions.model_validate({"scene": {"name": "moon"}})


# --- scenarios, profile problems, the truth ----------------------------------------------------------------------

def test_each_driver_stages_its_part_of_a_scenario_in_its_own_options() -> None:
    scenario = Scenario(scene="pin", error={"rz": "2deg", "dx": " 3 mm "})
    assert TwinForceTorqueSensor.scenario_overrides(scenario) == [
        "drivers.ft.options.scene.name=pin", "drivers.ft.options.scene.error.dx=3 mm",
        "drivers.ft.options.scene.error.rz=2deg"]
    assert TwinArm.scenario_overrides(scenario) == [] and TwinGripper.scenario_overrides(scenario) == []
    assert TwinForceTorqueSensor.scenario_overrides(Scenario(seed=7)) == ["drivers.ft.options.scene.seed=7"]
    seated = Scenario(seated=True)
    assert TwinForceTorqueSensor.scenario_overrides(seated) == []
    assert TwinArm.scenario_overrides(seated) == ["drivers.arm.options.start=seated"]
    assert TwinGripper.scenario_overrides(seated) == ["drivers.gripper.options.rest=closed"]
    assert TwinForceTorqueSensor.has_gui and TwinArm.has_gui and TwinGripper.has_gui
    # What the overrides stage is what the options read.
    profile = load_profile("twin", TwinForceTorqueSensor.scenario_overrides(scenario))
    options = TwinSensorOptions.model_validate(profile.drivers.ft.options)
    assert options.scene.name == "pin" and options.scene.error.dx == pytest.approx(0.003)
    assert options.scene.error.rz == pytest.approx(math.radians(2.0))


def test_a_scenario_the_twin_cannot_stage_is_a_configuration_error() -> None:
    with pytest.raises(ConfigError, match=r"--dx 3: give a unit, e.g. --dx 3mm"):
        TwinForceTorqueSensor.scenario_overrides(Scenario(error={"dx": "3"}))
    with pytest.raises(ConfigError, match=r"--rx 2e0: give a unit, e.g. --rx 2e0deg"):
        TwinForceTorqueSensor.scenario_overrides(Scenario(error={"rx": "2e0"}))
    with pytest.raises(ConfigError, match=r"--seed draws the whole pose error; drop --dx --rz or --seed"):
        TwinForceTorqueSensor.scenario_overrides(Scenario(error={"rz": "1 deg", "dx": "1 mm"}, seed=3))


def test_a_seated_start_needs_the_lug_scene() -> None:
    profile = load_profile("twin", ["drivers.arm.options.start=seated", "drivers.ft.options.scene.name=block"])
    problems = registry.profile_problems(profile)
    assert problems == ["twin: drivers.arm.options.start: seated needs the lug scene (drivers.ft.options.scene.name: "
                        "lug, or --scene lug); the scene is block"]
    assert registry.profile_problems(load_profile("twin", ["drivers.arm.options.start=seated"])) == []
    assert registry.profile_problems(load_profile("twin", ["drivers.ft.options.scene.name=block"])) == []


def test_the_drivers_are_the_ground_truth_of_the_world(cell: Cell) -> None:
    assert all(isinstance(d, GroundTruth) for d in (cell.ft, cell.arm, cell.gripper))
    truth = cell.ft.ground_truth()
    assert {"tool_pose", "flange_pose", "top_pose", "top_normal", "pose_error", "time", "wrench"} <= set(truth)
    assert truth == cell.world.ground_truth()
    assert truth["top_normal"] == pytest.approx([0.0, 0.0, 1.0])  # no pose error: the block's top is level
    assert cell.arm.true_seat_error(cell.start_tool) is None  # a block has no seat
    assert cell.gripper.true_contact_centre() is None  # 20 mm above the block


# --- lifetime and isolation --------------------------------------------------------------------------------------

def test_close_twice_keeps_the_ground_truth_and_refuses_to_advance() -> None:
    c = Cell()
    c.gripper.write(GripperCommand.CLOSE)
    assert c.gripper.read().closed_switch
    c.tick()
    c.close()
    c.close()
    world = c.world
    assert world.closed
    world.close()
    assert world.ground_truth()["scene"] == "block"
    with pytest.raises(DriverError):
        world.advance(PERIOD)
    # The drivers keep the last state seen; what needs the live world is gone.
    assert c.ft.ground_truth()["time"] == pytest.approx(PERIOD) and c.arm.ground_truth() == world.ground_truth()
    assert c.gripper.true_contact_centre() is None


def test_two_worlds_in_one_process_do_not_interfere() -> None:
    a = Cell(ft={"tool_mass": 1.0})
    b = Cell(ft={"tool_mass": 2.0}, arm={"start_xyz": (0.65, 0.1, 0.35)})
    try:
        assert a.world.client != b.world.client
        for _ in range(20):
            a.tick(a.start_tool @ spatial.transform(None, (0.0, 0.0, 0.004)))
        assert b.world.time == 0.0 and a.world.time == pytest.approx(20 * PERIOD)
        assert np.linalg.norm(b.ft.read().wrench[:3]) == pytest.approx(2.0 * 9.80665, rel=1e-3)
        assert np.linalg.norm(a.ft.read().wrench[:3]) == pytest.approx(1.0 * 9.80665, rel=2e-2)
        assert np.allclose(b.arm.read().flange @ b.E, b.start_tool, atol=1e-6)
        a.close()
        b.tick()
        assert b.world.time == pytest.approx(PERIOD) and not b.world.closed
    finally:
        a.close()
        b.close()


def test_registry_finds_the_twin_drivers_and_ftgrasp_never_imports_pybullet() -> None:
    assert drivers.load("twin-ft", "ft") is TwinForceTorqueSensor
    assert drivers.load("twin-arm", "arm") is TwinArm
    assert drivers.load("twin-gripper", "gripper") is TwinGripper
    code = ("import sys, ftgrasp.cli, ftgrasp.session, drivers, drivers.twin.drivers; "
            "sys.exit('pybullet' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_options_reject_typos() -> None:
    with pytest.raises(ValueError):
        TwinSensorOptions.model_validate({"tool_mas": 1.0})
    with pytest.raises(ValueError):
        TwinArmOptions.model_validate({"start": (0.6, 0.0, 0.3)})
    with pytest.raises(ValueError):
        TwinSensorOptions.model_validate({"scene": {"error": {"dw": "1 mm"}}})


@pytest.mark.parametrize(("integral_hz", "period_ms", "ramp_steps"), [
    (0.2, 28, 28), (2.0, 28, 28), (0.2, 100, 100), (0.2, 28, 56), (0.2, 2, 2)])
def test_the_servo_integral_takes_up_a_steady_load_while_commands_stream(
        integral_hz: float, period_ms: int, ramp_steps: int) -> None:
    """A steady 30/20/−30 N push on the tool while the same joints are commanded every period (with a 1 µrad
    nudge): the servos' integral term removes the sag it causes. After 4 s the joints are within 0.05 mrad of the
    command (0.01 mm at the tool's 0.2 m lever), for an integral updated at the commands (0.2 Hz at 28 ms), per
    step (2 Hz, whose gain over a period is too large to take at once), over 100 ms periods, with ramps longer than
    the period (56 steps in 28), and on a 2 ms loop."""
    with lug_cell(arm={"servo_integral_frequency": integral_hz}) as (_, arm, _):
        world, servo = arm.world, arm.world.servo
        p = world.p

        def push() -> None:
            p.applyExternalForce(world.robot, puma_urdf.TOOL_LINK, [30.0, 20.0, -30.0], [0.0, 0.0, 0.0],
                                 p.LINK_FRAME, physicsClientId=world.client)

        world.pre_step.append(push)
        q0 = np.array(servo.target)
        for k in range(round(4.0 / (period_ms / 1000))):
            servo.command(q0 + 1e-6 * (k % 2), ramp_steps)
            world.advance(period_ms / 1000)
        error = np.abs(np.array(servo.target) - world.joint_positions()).max()
    assert error < 0.05e-3
