"""The twin's lug scene and the grasp on it: geometry, what the sensor feels, the steps and their failures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from drivers.twin import puma_urdf
from drivers.twin.drivers import TwinForceTorqueSensor
from drivers.twin.lug import LugOptions, finger_geometry, lug_pieces
from drivers.twin.options import TwinSensorOptions
from drivers.twin.physics import COLLISION_MARGIN
from ftgrasp import registry
from ftgrasp.cli import cli
from ftgrasp.control.move import PositionMove
from ftgrasp.hal import GripperCommand
from ftgrasp.profile import load_profile
from ftgrasp.report import seat_error
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.grasp import check_contact, check_height, grasp, open_for_approach, release
from ftgrasp.strategy.level import level
from tests.fixtures import world_of
from tests.fixtures.twin import contact_wrench, lug_cell

IDEAL = ["drivers.ft.options.model=ideal"]


def test_the_fingers_seat_with_the_fit_on_each_side_and_open_clear_of_the_lug() -> None:
    o = LugOptions()
    f = finger_geometry(o, 0.080)
    assert f.q_seat == pytest.approx(o.half_width + o.fit)
    assert f.opening(f.q_open) == pytest.approx(0.080)
    # Open, the wedges stand x_clearance outside the lug's faces: case I's tolerance (a lug nearer to a finger
    # takes its wedge on its top). The deeper ridge then stands less far out, but comes down into its notch.
    wedge, ridge = o.groove_half_height + o.fit, o.notch_half_width + o.fit
    assert f.q_open - wedge - o.half_width == pytest.approx(o.x_clearance)
    # At case I's limit the ridge's apex is inside the face line, in the notch, which holds it to half its width.
    inside = o.x_clearance - (f.q_open - ridge - o.half_width)
    assert 0.0 < inside < 0.5 * o.notch_half_width
    # The twin profile's window holds the seated opening and excludes a wedge or ridge resting on a face.
    lo, hi = load_profile("twin").strategy.opening_window
    assert lo < f.opening(f.q_seat) < hi
    for on_face in (o.half_width + o.groove_half_height + o.fit, o.half_width + ridge):
        assert f.opening(on_face) > hi + 0.005


def test_the_lug_pieces_fill_its_outline() -> None:
    o = LugOptions()
    boxes, prisms = lug_pieces(o)
    lo = np.min([c - h for c, h in boxes] + [p.min(axis=0) for p in prisms], axis=0)
    hi = np.max([c + h for c, h in boxes] + [p.max(axis=0) for p in prisms], axis=0)
    assert lo == pytest.approx([-o.half_width, -o.half_depth, -o.height])
    assert hi == pytest.approx([o.half_width, o.half_depth, 0.0])
    volume = sum(8 * float(np.prod(h)) for _, h in boxes)
    # Each prism is a right triangle of legs (h or n) extruded: two grooves and two notches per face.
    a, b, h, n = o.half_width, o.half_depth, o.groove_half_height, o.notch_half_width
    notch_height = o.groove_depth_z - h
    volume += 2 * (2 * (0.5 * h * h) * 2 * b + 2 * (0.5 * n * n) * notch_height)
    cut = 2 * (h * h * 2 * b + n * n * notch_height)  # what the grooves and notches take out
    assert volume == pytest.approx(2 * a * 2 * b * o.height - cut, rel=1e-9)


def test_the_sensor_feels_the_gripper_weight_and_not_its_internal_forces(tmp_path: Path) -> None:
    with Session(load_profile("twin", IDEAL), "t", out=tmp_path) as s:
        world = world_of(s)
        s.run(Hold(10))
        assert world.wrench[:3] == pytest.approx([0.0, 0.0, 9.80665], abs=0.098)  # 1 % of the weight
        s.gripper_command(GripperCommand.CLOSE)
        s.run(Hold(10))  # the fingers are closing: the rack and motors are internal forces
        assert np.linalg.norm(world.wrench[:3] - [0.0, 0.0, 9.80665]) < 0.1


def test_a_clamped_lug_reads_as_the_contact_forces_on_the_fingers(tmp_path: Path) -> None:
    """The clamp's reading is the lug's push on tool and fingers: the rack and the cylinder do not leak."""
    profile = load_profile("twin", [*IDEAL, "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"])
    with Session(profile, "t", out=tmp_path) as s:
        world = world_of(s)
        # Seated: the tool at the lug's true seat (within the grasp's own seated criterion, 0.5 mm and 0.5°).
        ft = next(d for d in s.drivers if isinstance(d, TwinForceTorqueSensor))
        seated = ft.true_seat_error(world.link_pose(puma_urdf.TOOL_LINK))
        assert seated is not None and seated[0] < 0.5 and seated[1] < 0.5
        # The geometry's seated opening: 2 (q_seat − q_closed), q_seat = a + fit = 57.15 mm, q_closed = q_open −
        # stroke / 2 = (a + h + fit + x_clearance) − 40 mm = 32.9 mm: 48.5 mm.
        assert ft.ground_truth()["seated_opening"] == pytest.approx(0.0485, abs=1e-9)
        # Push the clamped lug 0.3 mm sideways and down: the arm's servos load it through the fingers.
        s.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (0.0, 3e-4, 3e-4)))
        s.run(Hold(30))
        contact = contact_wrench(world)
        R = world.link_pose(puma_urdf.SENSOR_LINK)[:3, :3]
        weight = R.T @ np.array([0.0, 0.0, -9.80665]) * world.tool_body.mass
        com = np.asarray(world.tool_body.com)
        assert np.linalg.norm(contact[:3]) > 5.0  # the lug does push back
        # What the tool exerts on the sensor: its weight plus what the lug exerts on it, nothing else (torques to
        # 2 % of the contact force times the 0.16 m from the sensor to the finger bottoms).
        scale = np.linalg.norm(contact[:3])
        assert world.wrench[:3] == pytest.approx(weight + contact[:3], abs=0.02 * scale + 0.2)
        assert world.wrench[3:] == pytest.approx(np.cross(com, weight) + contact[3:], abs=0.02 * scale * 0.16 + 0.05)


@pytest.mark.figures
def test_grasp_from_zero_error_on_the_command_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["grasp", "--out", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["ok"] is True
    assert [s["step"] for s in data["steps"]][-3:] == ["inward finger motion", "center", "verify"]
    assert data["seat_error"]["position_mm"] < 0.5 and data["seat_error"]["rotation_deg"] < 0.5
    assert data["loop"]["ticks"] > 0 and data["loop"]["overruns"] == 0
    folder = Path(data["folder"])
    assert {Path(f).name for f in data["figures"]} >= {"force.png", "path.png"}
    assert json.loads((folder / "summary.json").read_text())["ok"] is True


@pytest.mark.long
@pytest.mark.parametrize(("error", "seated_dy_mm"), [("drivers.ft.options.scene.error.dy=4 mm", 4.0),
                                                     ("drivers.ft.options.scene.error.rz=4 deg", 0.0)])
def test_the_grasp_takes_up_a_y_or_z_turn_error_and_seats_within_half_a_millimetre(
        tmp_path: Path, error: str, seated_dy_mm: float) -> None:
    with Session(load_profile("twin", [error]), "grasp", out=tmp_path) as s:
        steps = grasp(s)
        seat = seat_error(s)
    assert [x.ok for x in steps] == [True] * len(steps) and steps[-1].step == "verify", steps[-1]
    assert seat is not None and seat["position_mm"] < 0.5 and seat["rotation_deg"] < 0.5
    change = steps[-1].evidence["pose_change"]
    # The lug's estimated error in the nominal lug frame, the frame the scene's error is given in.
    assert change["dy_mm"] == pytest.approx(seated_dy_mm, abs=0.3)
    assert steps[-1].evidence["decided_by"] == ["switches", "opening window", "wrench settled", "pose change"]


def test_a_ridge_beside_its_notch_is_a_failed_grasp_not_a_seated_one(tmp_path: Path) -> None:
    """1.5 × Table 3.1's Y bound: the ridges land on the faces, the fingers stop 19 mm too wide."""
    with Session(load_profile("twin", ["drivers.ft.options.scene.error.dy=12.9 mm"]), "grasp", out=tmp_path) as s:
        steps = grasp(s)
    last = steps[-1]
    assert last.step == "verify" and not last.ok
    assert "wider than a seated lug gives" in last.reason
    assert last.evidence["opening_mm"] > 55.0


@pytest.mark.long
def test_check_contact_reports_the_lug_error_per_axis_and_passes_one_within_its_bounds(tmp_path: Path) -> None:
    """dz, rx, ry at 0.8 × Table 3.1 (5.08 mm, 8.88°, 5.04°), the lug also off by half the bounds on dx, dy and rz
    (4.7 mm, 4.3 mm, 4.3°): the check reports the lug's own dz, rx, ry (not the tool's displacement) and passes."""
    e = "drivers.ft.options.scene.error"
    profile = load_profile("twin", [f"{e}.dx=4.7 mm", f"{e}.dy=4.3 mm", f"{e}.dz=5.08 mm", f"{e}.rx=8.88 deg",
                                    f"{e}.ry=5.04 deg", f"{e}.rz=4.3 deg"])
    with Session(profile, "grasp", out=tmp_path) as s:  # the grasp's steps up to the check, nothing after it
        steps = open_for_approach(s) + level(s, after_contact=check_height)
        assert all(x.ok for x in steps), steps
        check = check_contact(s)
    assert check.ok, check.reason
    ev = check.evidence
    assert "nominal lug frame" in ev["frame"] and ev["unobserved"] == ["dx", "dy", "rz"]
    # dz is the top's height on the lug's nominal axis: the lug's dx, dy tilted by ry, rx add dx·tan ry + dy·tan rx
    # (0.41 + 0.67 mm), the other sign of which lowers it.
    assert ev["dz_mm"] == pytest.approx(5.08, abs=4.7 * math.tan(math.radians(5.04)) + 4.3 * math.tan(math.radians(
        8.88)))
    # The tilt is read from the top's normal with rz taken as 0: rz turns the tilt's axis, so each estimate is off
    # by at most the other tilt × sin rz (plus the tilt × (1 − cos rz)).
    spill = math.sin(math.radians(4.3))
    assert ev["rx_deg"] == pytest.approx(8.88, abs=5.04 * spill + 8.88 * (1 - math.cos(math.radians(4.3))) + 0.1)
    assert ev["ry_deg"] == pytest.approx(5.04, abs=8.88 * spill + 5.04 * (1 - math.cos(math.radians(4.3))) + 0.1)


def test_a_lug_beyond_the_z_tolerance_fails_the_contact_check(tmp_path: Path) -> None:
    with Session(load_profile("twin", ["drivers.ft.options.scene.error.dz=-9.5 mm"]), "grasp", out=tmp_path) as s:
        steps = grasp(s)
    last = steps[-1]
    assert last.step == "check contact" and not last.ok
    assert "dz" in last.reason and "6.35 mm" in last.reason
    # The lug's dz in the nominal lug frame (the frame of the scene's error): the 9.5 mm given, lower (−Z)
    assert last.evidence["dz_mm"] == pytest.approx(-9.5, abs=0.5)
    assert last.evidence["unobserved"] == ["dx", "dy", "rz"]


def test_a_finger_landed_on_the_lug_top_fails_before_anything_turns(tmp_path: Path) -> None:
    """1.5 × Table 3.1's X bound: a wedge comes down on the lug's top, 26 mm higher than the feet would. (Without
    recovery: tests/test_recovery.py has what the retries then do.)"""
    with Session(load_profile("twin", ["drivers.ft.options.scene.error.dx=14.1 mm", "strategy.retries=0"]), "grasp",
                 out=tmp_path) as s:
        steps = grasp(s)
    names = [x.step for x in steps]
    assert "turn" not in names and "level" not in names and not all(x.ok for x in steps)
    failed = next(x for x in steps if not x.ok)
    if failed.step == "approach":  # the wedge's flank met sideways: the approach's lateral-force refusal caught it
        assert "lateral force" in failed.reason
        return
    assert names == ["open", "approach", "check height", "relieve"]
    assert not steps[2].ok and steps[2].evidence["dz_mm"] > 20.0  # met 26 mm higher: towards the tool, the lug's +Z
    # backed off: the tool is not left pressing on the lug. The wedge may stay caught sideways on the top's edge
    # after the backdrive (a real load the twin's balance shows), and the back-off then frees it: either way the
    # force at the end is at most BACK_THRESHOLD, 8 FTU (App. A)
    relieve = steps[3]
    assert relieve.ok or relieve.evidence["force_after"] <= 8 * 1.3901


SWITCHES_ONLY = "drivers.gripper.options.opening_readout=false"  # the twin gripper as a reed-switch valve gripper


@pytest.mark.long
def test_switches_only_the_grasp_seats_and_says_what_decided_it(tmp_path: Path) -> None:
    with Session(load_profile("twin", [SWITCHES_ONLY]), "grasp", out=tmp_path) as s:
        assert s.gripper is not None and not s.gripper.capabilities().opening
        steps = grasp(s)
        seat = seat_error(s)
    assert [x.ok for x in steps] == [True] * len(steps) and steps[-1].step == "verify", steps[-1]
    assert seat is not None and seat["position_mm"] < 0.5 and seat["rotation_deg"] < 0.5
    inward = next(x for x in steps if x.step == "inward finger motion")
    assert not inward.evidence["closed_switch"] and not inward.evidence["open_switch"]  # stalled on the lug
    ev = steps[-1].evidence
    assert ev["opening_mm"] is None
    assert ev["decided_by"] == ["switches", "seat lift", "wrench settled", "pose change"]
    # Seated, the grooves hold the feet the lug's seat_gap (0.5 mm, drivers.twin.lug) off the top.
    assert ev["seat_lift_mm"] == pytest.approx(0.5, abs=0.25)


@pytest.mark.long
def test_switches_only_a_ridge_beside_its_notch_is_a_failed_grasp(tmp_path: Path) -> None:
    """1.5 × Table 3.1's Y bound (12.9 mm): the ridges rest on the faces; with no opening to show it, nothing has
    lifted the feet off the top, and verify says so."""
    profile = load_profile("twin", [SWITCHES_ONLY, "drivers.ft.options.scene.error.dy=12.9 mm"])
    with Session(profile, "grasp", out=tmp_path) as s:
        steps = grasp(s)
    last = steps[-1]
    assert last.step == "verify" and not last.ok
    assert "seat lift" in last.reason and "not in its groove" in last.reason
    assert last.evidence["seat_lift_mm"] < 0.25  # half the seat gap: less than a seated lug lifts the feet


def test_release_opens_backs_off_and_departs_to_the_approach_point(tmp_path: Path) -> None:
    profile = load_profile("twin", ["drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed"])
    with Session(profile, "release", out=tmp_path) as s:
        start = s.tool_start.copy()
        assert s.gripper is not None and not s.gripper.read().open_switch
        steps = release(s)
        end = s.arm.read().flange @ s.E
        opened = s.gripper.read().open_switch
    assert [x.step for x in steps] == ["open", "back off", "depart"] and all(x.ok for x in steps)
    assert opened
    lift = (np.linalg.inv(start) @ end)[:3, 3]
    st = profile.strategy
    assert -lift[2] == pytest.approx(st.approach_height - st.seat_offset, abs=0.5e-3)
    assert math.hypot(lift[0], lift[1]) < 0.5e-3


def test_gui_without_a_display_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = CliRunner().invoke(cli, ["approach", "--gui", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "needs a display" in result.output and "Traceback" not in result.output


def test_scene_options_need_units_and_the_twin(tmp_path: Path) -> None:
    runner = CliRunner()
    bare = runner.invoke(cli, ["grasp", "--dx", "3", "--out", str(tmp_path)])
    assert bare.exit_code == 2 and "give a unit, e.g. --dx 3mm" in bare.output
    real = runner.invoke(cli, ["grasp", "--profile", "lab-example", "--dy", "2mm", "--out", str(tmp_path)])
    # A real cell stages no scenario (its drivers' scenario_overrides are None): refused, pointing at the twin.
    assert real.exit_code == 2 and "use --profile twin" in real.output


def test_a_bare_exponent_is_refused_and_seed_excludes_explicit_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    bare = runner.invoke(cli, ["grasp", "--rx", "2e0", "--out", str(tmp_path)])
    assert bare.exit_code == 2 and "give a unit" in bare.output
    both = runner.invoke(cli, ["grasp", "--seed", "3", "--dy", "2mm", "--out", str(tmp_path)])
    assert both.exit_code == 2 and "--seed draws the whole pose error; drop --dy" in both.output


def test_level_reports_the_identified_and_the_true_contact_point(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["level", "--scene", "block", "--rx", "3deg", "--ry", "2deg", "--json",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    found, true = np.array(data["contact_point_mm"][:2]), np.array(data["true_contact_point_mm"][:2])
    assert np.linalg.norm(true - [-80.0, -30.0]) < 0.5  # the plate's corner that the tilted block meets
    assert np.linalg.norm(found - true) < 1.5
    assert data["residual_tilt_deg"] < 0.2


def test_jaws_on_an_end_stop_are_held_there_and_let_go_when_driven(tmp_path: Path) -> None:
    """Jaws pressed on a stop are held by their joint limits (motors off); the valve or a pressure loss frees them."""
    # The pressure loss below is the jaws' physics under test, not a fault: the watchdog's check is off for it.
    with Session(load_profile("twin", [*IDEAL, "watchdog.gripper_pressure=false"]), "t", out=tmp_path) as s:
        world = world_of(s)
        jaws = world.jaws
        f = jaws.geometry
        assert jaws.locked
        # The arm swings the open gripper 20 mm sideways at 50 mm/s (the speed limit), 1 m/s², and back: the jaws
        # stay on the open stop.
        gaps: list[tuple[float, float]] = []
        y0 = world.link_pose(puma_urdf.TOOL_LINK)[1, 3]
        moved = []
        for dy in (0.02, -0.02):
            s.run(PositionMove((0.0, dy, 0.0), (0.0, 0.0, 0.0), 0.045, 1.0, 1.0, 0.028),
                  on_sample=lambda *_: (gaps.append(jaws.half_gaps()),
                                        moved.append(abs(world.link_pose(puma_urdf.TOOL_LINK)[1, 3] - y0))))
        assert max(moved) > 0.018
        assert np.abs(np.array(gaps) - f.q_open).max() < 1e-6
        assert jaws.locked
        s.gripper_command(GripperCommand.CLOSE)
        s.run(Hold(5))
        assert not jaws.locked
        gaps = jaws.half_gaps()
        assert f.q_closed + 1e-3 < gaps[0] < f.q_open - 1e-3  # moving
        s.run(Hold(round(2.6 / 0.028)))  # the 2 s stroke and the flow lag
        assert jaws.locked  # on the closed stop, over the lug's top
        assert jaws.half_gaps() == pytest.approx((f.q_closed, f.q_closed), abs=1e-6)
        assert s.gripper.read().closed_switch
        s.gripper.lose_pressure()
        s.run(Hold(1))
        assert not jaws.locked  # the cylinder no longer presses them on the stop
        assert world.wrench[:3] == pytest.approx([0.0, 0.0, 9.80665], abs=0.098)


def test_the_lug_is_all_its_pieces_and_its_flanks_are_not_padded(tmp_path: Path) -> None:
    """The compound bodies hold every piece, and a groove flank is where the geometry puts it, not 1 mm out."""
    with Session(load_profile("twin", IDEAL), "t", out=tmp_path) as s:
        world = world_of(s)
        p, cid = world.p, world.client
        boxes, prisms = lug_pieces(world.scene.lug)
        held = sum(len(p.getCollisionShapeData(b, -1, physicsClientId=cid)) for b in world.scene.bodies)
        assert held == len(boxes) + len(prisms)
        o = world.scene.lug
        a, h, zc = o.half_width, o.groove_half_height, -o.groove_depth_z
        on_flank = np.array([a - 0.5 * h, 0.0, zc + 0.5 * h])  # the +X groove's upper flank, in L
        normal = np.array([1.0, 0.0, -1.0]) / math.sqrt(2.0)
        probe_at = world.scene.pose @ np.array([*(on_flank + 0.002 * normal), 1.0])
        probe = p.createMultiBody(0.0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.0005, physicsClientId=cid),
                                  basePosition=probe_at[:3].tolist(), physicsClientId=cid)
        gaps = [c[8] for b in world.scene.bodies
                for c in p.getClosestPoints(b, probe, 0.01, physicsClientId=cid)]
        assert min(gaps) == pytest.approx(0.0015 - COLLISION_MARGIN, abs=1e-5)  # sphere radius 0.5 mm


def test_the_strategy_must_believe_the_lug_the_twin_builds() -> None:
    """strategy.approach_height and seat_offset against the lug's approach_height and seat_gap (the twin profile
    sets 5 cm and 0.5 mm, thesis 5.2 and the lug's 0.5 mm float): a profile that disagrees is refused."""
    assert registry.profile_problems(load_profile("twin")) == []
    problems = registry.profile_problems(load_profile("twin", ["strategy.seat_offset=0.3 mm",
                                                               "strategy.approach_height=4 cm"]))
    assert problems == [
        "twin: strategy.approach_height 40 mm and drivers.ft.options.scene.lug.approach_height 50 mm disagree: "
        "the strategy must believe the lug the twin builds; set both",
        "twin: strategy.seat_offset 0.3 mm and drivers.ft.options.scene.lug.seat_gap 0.5 mm disagree: "
        "the strategy must believe the lug the twin builds; set both"]
    both = load_profile("twin", ["strategy.seat_offset=0.3 mm", "drivers.ft.options.scene.lug.seat_gap=0.3 mm"])
    assert registry.profile_problems(both) == []
    # Only the lug has a seat and an approach point to agree on.
    assert registry.profile_problems(load_profile("twin", ["strategy.seat_offset=0.3 mm",
                                                           "drivers.ft.options.scene.name=pin"])) == []
    options = {"ft": TwinSensorOptions()}
    assert TwinForceTorqueSensor.profile_problems(load_profile("twin"), options) == []


# --- the jaws at rest, woken mid-rest ----------------------------------------------------------------------------
def _cylinder_after(event: str, into: int, rest: str) -> tuple[float, float, bool]:
    """The cylinder model's (speed, force) one step after ``event`` (``close`` or ``loss``) ``into`` steps into a
    rest of the jaws locked on their stop, and whether the gripper then reads the supply lost."""
    with lug_cell(gripper={"rest": rest}) as (_, arm, gripper):
        world, model = arm.world, gripper.model
        world.advance(0.056)  # two whole rests of 28 ms
        world.advance(0.001 * into)
        if event == "close":
            gripper.write(GripperCommand.CLOSE)
        else:
            gripper.lose_pressure()
        world.advance(0.001)
        return model.speed, model.force, not gripper.read().pressure_ok


@pytest.mark.parametrize("into", [1, 13, 26])
@pytest.mark.parametrize(("event", "rest"), [("close", "open"), ("loss", "closed")])
def test_the_cylinder_woken_mid_rest_is_the_cylinder_looked_at_every_step(
        into: int, event: str, rest: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Jaws locked on a stop are looked at every 28 ms, an optimisation the physics must not see: a valve switched
    or a supply lost ``into`` steps into such a rest leaves the cylinder's flow speed and force, one step later,
    as a cylinder looked at every step has them (the flow's first-order lag and the pressure's decay run from the
    event, not from the rest's start)."""
    from drivers.twin import gripper as jaws

    rested = _cylinder_after(event, into, rest)
    monkeypatch.setattr(jaws, "LOCKED_REST_STEPS", 0)
    monkeypatch.setattr(jaws, "REST_STEPS", 0)
    every_step = _cylinder_after(event, into, rest)
    assert rested[0] == pytest.approx(every_step[0], rel=1e-9, abs=1e-12)
    assert rested[1] == pytest.approx(every_step[1], rel=1e-9)
    assert rested[2] == every_step[2] == (event == "loss")
    if event == "loss":  # p·A (5 bar × π (20 mm)² / 4 = 157.08 N) one 1 ms step into its decay, τ the flow lag
        assert rested[1] == pytest.approx(5e5 * math.pi * 0.020**2 / 4 * math.exp(-0.001 / 0.02), rel=1e-9)


@pytest.mark.parametrize("command", ["approach", "level"])
def test_fingers_that_did_not_open_stop_the_run_before_anything_moves(command: str, tmp_path: Path) -> None:
    """Fingers resting closed that do not open within the wait (here 50 ms, against the cylinder's 2 s stroke)
    would land on the lug instead of straddling it: the run ends at the failed open, the arm never moved."""
    result = CliRunner().invoke(cli, [command, "--set", "strategy.gripper_timeout=0.05 s", "--set",
                                      "drivers.gripper.options.rest=closed", "--out", str(tmp_path), "--json"])
    assert result.exit_code == 1, result.output
    data = json.loads(result.stdout)
    assert [(s["step"], s["ok"], s["reason"]) for s in data["steps"]] == [("open", False, "timeout")]
    assert {m["motion"] for m in data["motions"]} <= {"hold"}  # waiting for the gripper, not a single move
