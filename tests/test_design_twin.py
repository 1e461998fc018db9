"""The design's closure and slip verdicts against the twin (bench/design_twin_checks.py): the free lug, one closure
case each way, one slip case each side of the flip."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.twin import puma_urdf
from drivers.twin.options import SceneOptions
from ftgrasp import spatial
from ftgrasp.design import Geometry, contacts, load_design, resisted, shipped_design
from ftgrasp.errors import ProfileError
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


def _seated_opening(tmp_path: Path, extra: list[str]) -> float:
    """The opening (m) the fingers rest at after 1 s pressing on the lug, seated, with ``extra`` overrides."""
    design = load_design(shipped_design())
    with Session(load_profile("twin", [*SEATED, *checks.design_overrides(design), *extra]), "t", out=tmp_path) as s:
        world = world_of(s)
        world.advance(1.0)
        return float(world.jaws.opening())


@pytest.mark.long  # five seated sessions (about 4 s)
def test_a_free_or_guided_lug_seats_the_fingers_where_the_static_one_does(tmp_path: Path) -> None:
    """The lug's shape is the same however it is built: the fingers rest at the same opening, seated, on the static
    lug, the free one and the guided one. PyBullet keeps a multibody link's convex hulls at its default margin
    (1 mm) whatever `changeDynamics` sets, so a link's prisms are built inset by it; without that the fingers
    stopped 0.6 mm (free) and 2.9 mm (guided) wider. 0.1 mm: under the 0.15 mm fit of each finger face."""
    static = _seated_opening(tmp_path / "s", [])
    assert static == pytest.approx(0.0485, abs=0.5e-3)  # the seated opening of the twin's geometry, 48.5 mm
    free = _seated_opening(tmp_path / "f", ["drivers.ft.options.scene.free_part=true"])
    assert free == pytest.approx(static, abs=0.1e-3)
    for guide in ("dz", "dy", "rz"):
        guided = _seated_opening(tmp_path / guide, ["drivers.ft.options.scene.free_part=true",
                                                     f"drivers.ft.options.scene.guide={guide}"])
        assert guided == pytest.approx(static, abs=0.1e-3), guide


def _shoved(folder: Path, guide: str) -> list[float]:
    """How far a guided free lug moves in 0.2 s pushed along and about every axis of L (down along Z: the feet are
    0.5 mm above its top), the fingers open around it: the translation (m) and the small-angle turns about X, Y and
    Z (rad), in L at the start."""
    profile = load_profile("twin", [*SEATED[:2], "drivers.gripper.options.rest=open",  # the fingers clear of it
                                    "drivers.ft.options.scene.free_part=true",
                                    f"drivers.ft.options.scene.guide={guide}"])
    with Session(profile, "t", out=folder) as s:
        world = world_of(s)
        scene, p, cid = world.scene, world.p, world.client
        start = scene.part_pose()
        body = scene.bodies[0]

        def shove() -> None:
            L = scene.part_pose()
            com = (L @ np.array([0.0, 0.0, -0.025, 1.0]))[:3].tolist()
            p.applyExternalForce(body, 0, (L[:3, :3] @ [3.0, 2.0, -1.0]).tolist(), com, p.WORLD_FRAME,
                                 physicsClientId=cid)
            p.applyExternalTorque(body, 0, (L[:3, :3] @ [0.3, 0.2, 0.01]).tolist(), p.WORLD_FRAME, physicsClientId=cid)

        scene.loads.append(shove)
        world.advance(0.2)
        d = spatial.inverse(start) @ scene.part_pose()
    return [*d[:3, 3], d[2, 1], d[0, 2], d[1, 0]]


def test_the_guide_leaves_the_lug_its_one_degree_of_freedom(tmp_path: Path) -> None:
    """Pushed along and about every axis, a lug on the slide along L's Z moves along L's Z only, and one on the
    pivot about L's Z only turns about it (a joint of the multibody: exact, not a correction)."""
    for guide, free_axis in (("dz", 2), ("dy", 1), ("rz", 5)):
        moved = _shoved(tmp_path / guide, guide)
        # 1-2 N on 4 kg for 0.2 s: 5-10 mm; 0.01 N·m on its 0.007 kg·m² about Z: 1.6° (at least 40 % of it)
        assert abs(moved[free_axis]) > (2e-3 if free_axis < 3 else 0.011), (guide, moved)
        assert max(abs(v) for k, v in enumerate(moved) if k != free_axis) < 1e-6, (guide, moved)


def test_a_guide_needs_a_free_lug(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match=re.escape("guide: dz holds a free lug on its guide: it needs scene.name "
                                                     "lug and scene.free_part true")):
        Session(load_profile("twin", ["drivers.ft.options.scene.guide=dz"]), "t", out=tmp_path).open()


def test_the_fingers_friction_is_one_so_a_lug_faces_mu_is_the_pairs(tmp_path: Path) -> None:
    """Bullet multiplies the two bodies' coefficients: the design file's μ (0.4) is set on the lug's faces and
    acts as the pair's only with the fingers at 1 (PyBullet's URDF default is 0.5)."""
    with Session(load_profile("twin", SEATED), "t", out=tmp_path) as s:
        world = world_of(s)
        for link in (puma_urdf.TOOL_LINK, *puma_urdf.FINGER_LINKS):
            assert world.p.getDynamicsInfo(world.robot, link, physicsClientId=world.client)[1] == 1.0


def test_pressed_with_the_cylinders_force_the_grasp_holds_what_the_design_says(tmp_path: Path) -> None:
    """Jaws pressed with p·A (5 bar × π (20 mm)² / 4 = 157 N), the contacts the finger plate's stiffness: at 0.8 ×
    the computed resisted load the lug stays within the grasp's seated 0.5 mm and 0.5° along Y and about X (where
    the twin's own jaws, pressing 62-64 N, let it go 1-3 mm or 1-3°); pushed towards the palm at 1.5 × its flanks'
    limit it rises by the 0.5 mm seat gap onto the feet and stays there."""
    design = load_design(shipped_design())
    limits = resisted(Geometry.of(design))
    for axis in ("Fy", "Tx"):
        case = checks.closure_case(design, axis, 1.0, 0.8, limits[axis]["+"], _centroid(), str(tmp_path / axis))
        assert case["twin_squeeze_N"] == pytest.approx(5e5 * np.pi * 0.020**2 / 4, rel=0.03)
        assert case["moved_mm"] < 0.5 and case["moved_deg"] < 0.5 and case["agree"] is True, case
    feet = checks.closure_case(design, "Fz", 1.0, 1.5, limits["Fz"]["+"], _centroid(), str(tmp_path / "feet"))
    assert 0.4 < feet["moved_mm"] < 1.0 and feet["arrested"] and feet["agree"] is True, feet
    # A lug that never left its flanks is no evidence of the feet: 1.5 × a made-up 10 N moves it 0.01 mm.
    flanks = checks.closure_case(design, "Fz", 1.0, 1.5, 10.0, _centroid(), str(tmp_path / "flanks"))
    assert flanks["moved_mm"] < 0.25 and flanks["agree"] is False, flanks


def test_pushed_past_its_resisted_fx_the_lug_slips_out(tmp_path: Path) -> None:
    """1.5 × the design's resisted Fx (2F, F = 5 bar × π (20 mm)² / 4 per jaw): the part leaves the clamp."""
    design = load_design(shipped_design())
    fx = resisted(Geometry.of(design))["Fx"]["+"]
    assert fx == pytest.approx(2 * 5e5 * np.pi * 0.020**2 / 4, abs=1e-3)  # 314.159 N (ftgrasp design --json)
    beyond = checks.closure_case(design, "Fx", 1.0, 1.5, fx, _centroid(), str(tmp_path))
    # It moves 15-16 mm along X, far past the grasp's 0.5 mm.
    assert beyond["moved_mm"] > 5.0 and beyond["agree"] is True


@pytest.mark.long  # six closes of the free lug, each held 3 s (about 12 s)
def test_each_flank_pair_slides_in_below_its_flip_and_the_squeeze_stops_it_above(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The free lug on its guide, squeezed with the arm still, then held 3 s, its friction the pyramid. Below the
    flip (tan α: 1 for the 45° flanks along a line through the contacts; 1.188 for the ridges on opposite flanks,
    whose line is turned atan(4.5 / 52.5)) the part is drawn into the seat, within the grasp's 0.5 mm and 0.5°.
    At 1.25 × the squeeze stops it where it touched and it stays there: the wedges 3 mm up their flanks, the
    ridges 4 mm along theirs, the lug turned 4°, at least three quarters of each left at the end."""
    monkeypatch.setattr(checks, "OBSERVE_S", 3.0)
    design = load_design(shipped_design())
    for offset, left in (("dz", "seat_mm"), ("dy", "seat_mm"), ("rz", "seat_deg")):
        below = checks.slip_case(design, offset, 0.8, str(tmp_path / f"{offset}a"))
        assert below["computed_slides"] and below["twin_slides"] and below[left] < 0.5, (offset, below)
    for offset, left, start in (("dz", "seat_mm", 3.0), ("dy", "seat_mm", 4.0), ("rz", "seat_deg", 4.0)):
        above = checks.slip_case(design, offset, 1.25, str(tmp_path / f"{offset}b"))
        assert not above["computed_slides"] and not above["twin_slides"], (offset, above)
        assert above[f"{left}_at_stop"] > 0.75 * start and above[left] > 0.75 * start, (offset, above)
        # Held: it crept less than the grasp's seated 0.5 mm or 0.5° (bench/twin_tolerance.py) in the 3 s.
        assert above[left] > above[f"{left}_at_stop"] - 0.5, (offset, above)


@pytest.mark.long  # two closes of the free lug, each held 5 s (about 12 s)
def test_bullets_cone_lets_a_held_lug_go_and_the_pyramid_keeps_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The lug turned 4° on its pivot, squeezed at 1.25 × the friction that holds it (the design's flip, tan α =
    1.188), then held 5 s: with Bullet's default cone friction it creeps, lets go and slides in (the fingers in the
    seated opening window, under a quarter of the 4° left); with the pyramid it stays where it stopped (at least
    three quarters of the 4° left)."""
    monkeypatch.setattr(checks, "OBSERVE_S", 5.0)
    design = load_design(shipped_design())
    cone = checks.slip_case(design, "rz", 1.25, str(tmp_path / "cone"), friction="cone")
    pyramid = checks.slip_case(design, "rz", 1.25, str(tmp_path / "pyramid"), friction="pyramid")
    assert cone["friction_model"] == "cone" and pyramid["friction_model"] == "pyramid"
    assert cone["seat_deg_at_stop"] > 3.0 and cone["twin_slides"] and cone["seat_deg"] < 1.0, cone
    # Held: it has crept back less than the grasp's seated 0.5° (bench/twin_tolerance.py SEATED_DEG) in the 5 s.
    assert pyramid["seat_deg_at_stop"] > 3.0 and not pyramid["twin_slides"], pyramid
    assert pyramid["seat_deg"] > pyramid["seat_deg_at_stop"] - 0.5, pyramid


def test_the_friction_law_is_bullets_cone_unless_asked(tmp_path: Path) -> None:
    """The twin keeps PyBullet's default friction law; a law it does not have is refused, naming the choices."""
    assert SceneOptions().friction_model == "cone"
    with pytest.raises(ProfileError, match=re.escape("scene.friction_model: Input should be 'cone' or 'pyramid' "
                                                     "(got 'coulomb')")):
        Session(load_profile("twin", ["drivers.ft.options.scene.friction_model=coulomb"]), "t", out=tmp_path).open()


def test_a_hull_is_inset_by_the_margin_bullet_adds_and_one_too_thin_is_left(tmp_path: Path) -> None:
    """A 9 mm right-angled prism (a flank's) comes back with every face 1 mm in; one whose inscribed radius is
    under 1 mm (legs of 3 mm: 0.88 mm) cannot be, and is left as it is."""
    from scipy.spatial import ConvexHull

    from drivers.twin.scenes import LINK_HULL_MARGIN, _inset_hull

    def prism(leg: float) -> str:
        path = str(tmp_path / f"prism{leg}.obj")
        with open(path, "w", encoding="utf-8") as f:
            f.writelines(f"v {x} {y} {z}\n" for z in (0.0, 0.09) for x, y in ((0.0, 0.0), (leg, 0.0), (0.0, leg)))
        return path

    def vertices(path: str) -> np.ndarray:
        with open(path, encoding="utf-8") as f:
            return np.array([[float(v) for v in line.split()[1:4]] for line in f if line.startswith("v ")])

    wide = prism(0.009)
    inset = _inset_hull(wide, LINK_HULL_MARGIN)
    faces = ConvexHull(vertices(wide)).equations
    depth = -(faces[:, :3] @ vertices(inset).T + faces[:, 3:4])  # each inset vertex's depth below each face
    assert depth.min() == pytest.approx(1e-3, abs=1e-9)  # on the faces moved in by 1 mm, none beyond
    thin = prism(0.003)
    assert _inset_hull(thin, LINK_HULL_MARGIN) == thin


@pytest.mark.long  # three seated sessions (about 2 s)
def test_a_lug_with_small_notches_builds_free_and_guided(tmp_path: Path) -> None:
    """A 4 mm notch half-width (its flank prisms' legs about 4 mm, an inscribed radius of 1.2 mm): the free and
    guided lugs build and seat the fingers where the static one does, within 0.1 mm."""
    small = ["drivers.ft.options.scene.lug.notch_half_width=4 mm"]
    static = _seated_opening(tmp_path / "s", small)
    for extra in (["drivers.ft.options.scene.free_part=true"],
                  ["drivers.ft.options.scene.free_part=true", "drivers.ft.options.scene.guide=dy"]):
        assert _seated_opening(tmp_path / extra[-1][-2:], [*small, *extra]) == pytest.approx(static, abs=0.1e-3)
