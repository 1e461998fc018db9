"""The design's closure and slip verdicts against the twin (bench/design_twin_checks.py): the free lug, one closure
case each way, one slip case each side of the flip."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.twin import puma_urdf
from ftgrasp import spatial
from ftgrasp.design import Geometry, contacts, load_design, resisted, shipped_design
from ftgrasp.profile import load_profile
from ftgrasp.session import Session
from tests.fixtures import world_of

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import design_twin_checks as checks

SEATED = ["drivers.ft.options.model=ideal", "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"]


def _centroid() -> list[float]:
    g = Geometry.of(load_design(shipped_design()))
    return np.array([c.point for c in contacts(g, "AB")]).mean(axis=0).tolist()


def test_the_lug_is_static_unless_asked_and_a_free_one_stays_in_the_clamp(tmp_path: Path) -> None:
    with Session(load_profile("twin", SEATED), "t", out=tmp_path / "static") as s:
        world = world_of(s)
        assert len(world.scene.bodies) == 2  # the two static compounds of 16 and 1 pieces
        assert world.p.getDynamicsInfo(world.scene.bodies[0], -1, physicsClientId=world.client)[0] == 0.0
        assert "free_part" not in world.ground_truth()
    free = [*SEATED, "drivers.ft.options.scene.free_part=true"]
    with Session(load_profile("twin", free), "t", out=tmp_path / "free") as s:
        world = world_of(s)
        body = world.scene.bodies[0]
        p, cid = world.p, world.client
        total = sum(p.getDynamicsInfo(body, k, physicsClientId=cid)[0] for k in range(-1, p.getNumJoints(body)))
        assert total == pytest.approx(4.0)  # scene.part_mass's default: steel of the 114 x 90 x 50 mm outline
        S = world.link_pose(puma_urdf.TOOL_LINK)
        before = spatial.inverse(S) @ world.scene.part_pose()
        world.advance(1.0)
        after = spatial.inverse(world.link_pose(puma_urdf.TOOL_LINK)) @ world.scene.part_pose()
        # Weight cancelled, clamped: it stays within the grasp's seated criterion (0.5 mm) of its seated start.
        assert np.linalg.norm(after[:3, 3] - before[:3, 3]) < 0.5e-3
        truth = world.ground_truth()
        assert truth["free_part"] is True
        assert np.allclose(truth["lug_pose"], world.scene.part_pose())


def test_the_fingers_friction_is_one_so_a_lug_faces_mu_is_the_pairs(tmp_path: Path) -> None:
    """Bullet multiplies the two bodies' coefficients: the design file's μ (0.4) is set on the lug's faces and
    acts as the pair's only with the fingers at 1 (PyBullet's URDF default is 0.5)."""
    with Session(load_profile("twin", SEATED), "t", out=tmp_path) as s:
        world = world_of(s)
        for link in (puma_urdf.TOOL_LINK, *puma_urdf.FINGER_LINKS):
            assert world.p.getDynamicsInfo(world.robot, link, physicsClientId=world.client)[1] == 1.0


def test_pushed_past_its_resisted_fx_the_lug_slips_out(tmp_path: Path) -> None:
    """1.5 × the design's resisted Fx (2F, F = 5 bar × π (20 mm)² / 4 per jaw): the part leaves the clamp."""
    design = load_design(shipped_design())
    fx = resisted(Geometry.of(design))["Fx"]["+"]
    assert fx == pytest.approx(2 * 5e5 * np.pi * 0.020**2 / 4, abs=1e-3)  # 314.159 N (ftgrasp design --json)
    beyond = checks.closure_case(design, "Fx", 1.0, 1.5, fx, _centroid(), str(tmp_path))
    assert beyond["moved_mm"] > 5.0 and beyond["slipped_at_full_load"] and beyond["agree"] is True


def test_the_groove_pair_slides_in_below_the_flip_and_jams_well_above_it(tmp_path: Path) -> None:
    design = load_design(shipped_design())
    below = checks.slip_case(design, "dz", 0.8, str(tmp_path / "a"))
    assert below["computed_slides"] and below["twin_slides"]  # mu 0.8: drawn into the seat, 48.5 mm opening
    # At 1.25 x the flip it jams on the flanks some 5 mm open (two wedges 3 mm up 45 deg flanks).
    above = checks.slip_case(design, "dz", 1.25, str(tmp_path / "b"))
    assert not above["computed_slides"] and not above["twin_slides"]
    assert above["opening_mm"] > 52.0
