"""The twin's wrist wrench in static holds on the lug with friction: the sensor's reading (through a Session, ideal
sensor model), the processed wrench and PyBullet's joint reaction, against the contact forces on the tool and
fingers plus the payload's weight. The joint reaction is wrong below the prismatic fingers (`TwinWorld.joint_reaction`);
the twin reports the payload's Newton-Euler balance there (`world.PayloadBalance`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.twin import puma_urdf
from drivers.twin.drivers import TwinForceTorqueSensor
from drivers.twin.world import PayloadBalance
from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.grasp import open_for_approach
from tests.fixtures import world_of
from tests.fixtures.twin import contact_wrench

G = 9.80665  # standard gravity, as drivers/twin/physics.py
IDEAL = ["drivers.ft.options.model=ideal"]


def weight_wrench(world: object) -> np.ndarray:
    """The payload's weight (the profile's tool mass at its COM: palm and fingers, symmetric about S's Z axis, so
    the COM stays put as the fingers move), sensor frame about its origin."""
    R = world.link_pose(puma_urdf.SENSOR_LINK)[:3, :3]  # type: ignore[attr-defined]
    body = world.tool_body  # type: ignore[attr-defined]
    w = R.T @ np.array([0.0, 0.0, -G]) * body.mass
    return np.concatenate([w, np.cross(np.asarray(body.com), w)])


def assert_within_requirement(got: np.ndarray, want: np.ndarray, what: str) -> None:
    """2 % of the wrench, or 0.5 N and 0.05 N·m, whichever is larger (the twin's wrist requirement)."""
    f_tol = max(0.02 * float(np.linalg.norm(want[:3])), 0.5)
    t_tol = max(0.02 * float(np.linalg.norm(want[3:])), 0.05)
    assert got[:3] == pytest.approx(want[:3], abs=f_tol), (what, got, want)
    assert got[3:] == pytest.approx(want[3:], abs=t_tol), (what, got, want)


def three_wrenches(s: Session) -> dict[str, np.ndarray]:
    world = world_of(s)
    ft = next(d for d in s.drivers if isinstance(d, TwinForceTorqueSensor))
    return {"sensor": ft.read().wrench.copy(), "joint": world.joint_reaction(),
            "truth": contact_wrench(world) + weight_wrench(world)}


def test_feet_pressed_on_the_lug_top_read_as_the_contact_forces(tmp_path: Path) -> None:
    """Fingers open, the feet on the lug's top after an approach (friction 0.4, the scene's default), held."""
    profile = load_profile("twin", IDEAL)
    with Session(profile, "t", out=tmp_path) as s:
        world = world_of(s)
        steps = open_for_approach(s)
        assert all(x.ok for x in steps), steps
        s.take_bias()
        # Down the lug's approach height and 0.3 mm on (the strategy's approach is a guarded move to the same
        # place): the feet land on the top and press on it through the servos' stiffness.
        down = profile.strategy.approach_height + 3e-4
        s.run(PositionMove((0.0, 0.0, down), (0.0, 0.0, 0.0), 0.01, 0.1, 0.1, profile.loop.period))
        s.run(Hold(20))
        w = three_wrenches(s)
        assert np.linalg.norm(contact_wrench(world)[:3]) > 20.0  # the lug does push
        assert_within_requirement(w["sensor"], w["truth"], "sensor")
        # The processed wrench (bias at the approach's start, tool frame S) is the contact wrench in S.
        S = spatial.inverse(world.link_pose(puma_urdf.SENSOR_LINK)) @ world.link_pose(puma_urdf.TOOL_LINK)
        contact_S = spatial.adjoint(S).T @ contact_wrench(world)
        assert_within_requirement(s.pipeline.tool, contact_S, f"processed (joint reaction {w['joint']})")


def test_a_clamped_lug_pushed_along_the_finger_axis_reads_as_the_contact_forces(tmp_path: Path) -> None:
    """Seated and clamped, the arm pushes the lug 0.3 mm along the fingers' axis (X) and down: each finger's load
    along its prismatic joint, which the joint reaction misreads, must show."""
    profile = load_profile("twin", [*IDEAL, "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"])
    with Session(profile, "t", out=tmp_path) as s:
        s.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (3e-4, 0.0, 3e-4)))
        s.run(Hold(30))
        w = three_wrenches(s)
        assert_within_requirement(w["sensor"], w["truth"], f"sensor (joint reaction {w['joint']})")


def test_the_payload_balance_equals_the_joint_reaction_where_that_is_right(tmp_path: Path) -> None:
    """On the block scene (no prismatic joint below the sensor, where the reaction was measured right: see
    `TwinWorld.joint_reaction`) the Newton-Euler balance of the tool equals the reaction, at rest and through a
    move that accelerates the tool: its inertial terms and PyBullet's COM velocities are the ones it uses."""
    profile = load_profile("twin", [*IDEAL, "drivers.ft.options.scene.name=block"])
    with Session(profile, "t", out=tmp_path) as s:
        world = world_of(s)
        balance = PayloadBalance(world.p, world.client, world.robot, (puma_urdf.TOOL_LINK,), lambda: world.steps)
        worst = np.zeros(6)

        def watch() -> None:
            balance.after_step()

        def compare() -> None:
            worst[:] = np.maximum(worst, np.abs(balance.wrench() - world.joint_reaction()))

        world.post_step.insert(0, compare)
        world.post_step.append(watch)
        try:
            s.run(PositionMove((0.0, 0.0, -0.01), (0.0, 0.0, 0.0), 0.05, 1.0, 1.0, profile.loop.period))
        finally:
            world.post_step.remove(compare)
            world.post_step.remove(watch)
        # 1 % of the 1 kg tool's weight, and that force at the 0.09 m COM: m·a of a 1 m/s² move is 1 N.
        assert np.all(worst[:3] < 0.1) and np.all(worst[3:] < 0.01), worst
