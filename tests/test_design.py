"""The grasp's mechanics from a design file (`ftgrasp.design`, `ftgrasp design`): the shipped design is the
twin's lug, its tolerances follow the lug's geometry and Table 3.1, closure and slip follow the friction model."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from click.testing import CliRunner

from drivers.twin.gripper import TwinGripperOptions
from drivers.twin.lug import LugOptions, options_from_design
from drivers.twin.options import SceneOptions
from ftgrasp.cli import cli
from ftgrasp.design import (
    TABLE_3_1,
    DesignError,
    Geometry,
    analyse,
    closure,
    load_design,
    parse_design,
    resisted,
    shipped_design,
    slip,
    tolerances,
)
from ftgrasp.errors import ConfigError

SHIPPED = shipped_design()
INCH = 0.0254


@pytest.fixture(scope="module")
def raw() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(SHIPPED.read_text())
    return data


@pytest.fixture(scope="module")
def geo() -> Geometry:
    return Geometry.of(load_design(SHIPPED))


@pytest.fixture(scope="module")
def tol(geo: Geometry) -> Any:
    return tolerances(geo)


def variant(raw: dict[str, Any], **changes: Any) -> dict[str, Any]:
    """The shipped design with ``{"a.b": value}`` changes (keys with dots as ``__``)."""
    data = copy.deepcopy(raw)
    for key, value in changes.items():
        *path, last = key.split("__")
        node = data
        for p in path:
            node = node[p]
        node[last] = value
    return data


# --- one source of truth ------------------------------------------------------------------------------------
def test_the_shipped_design_is_the_twins_lug_gripper_and_friction() -> None:
    d = load_design(SHIPPED)
    built, twin = options_from_design(d), LugOptions()
    for key in LugOptions.model_fields:
        assert getattr(built, key) == getattr(twin, key), key
    gripper = TwinGripperOptions()
    assert (d.gripper.stroke, d.gripper.pressure, d.gripper.bore) == (gripper.stroke, gripper.pressure, gripper.bore)
    assert d.friction == SceneOptions().friction
    # F = p·π·d²/4 (drivers/twin/gripper.py): 5 bar on a 20 mm bore
    assert d.gripper.closing_force() == pytest.approx(5e5 * math.pi * 0.02**2 / 4.0)


# --- tolerances ---------------------------------------------------------------------------------------------
def test_translation_tolerances_are_the_lugs_lengths_beside_table_3_1(geo: Geometry, tol: Any) -> None:
    # Case I: open, the wedges' apexes stand the clearance outside the faces; Table 3.1: 0.37 in
    assert tol["dx"].value == pytest.approx(geo.clearance, abs=1e-9)
    assert tol["dx"].value == pytest.approx(0.37 * INCH, abs=1e-5)
    assert tol["dx"].limit == "A open"
    # Case III: the wedge's apex enters the groove's mouth only if |dz| < h; Table 3.1: 0.25 in exactly
    assert tol["dz"].value == pytest.approx(geo.h, abs=1e-9)
    assert tol["dz"].value == pytest.approx(0.25 * INCH, abs=1e-9)
    assert tol["dz"].limit == "A mouth"
    # Case II: the ridge's apex enters the cutout's mouth only if |dy| < n; the twin's cutout is 0.4 mm wider
    # than Table 3.1's 0.34 in (8.636 mm), drivers/twin/lug.py
    assert tol["dy"].value == pytest.approx(geo.n, abs=1e-9)
    assert tol["dy"].value - 0.34 * INCH == pytest.approx(0.364e-3, abs=1e-6)
    assert tol["dy"].limit == "B mouth"


def test_rotation_tolerances_follow_the_formulas_with_the_pivot_at_the_tops_centre(geo: Geometry, tol: Any) -> None:
    a, h, n, w, d = geo.a, geo.h, geo.n, geo.w_f, -geo.zc
    # First order (drivers/twin/lug.py): (w_f/2)·sin rx < h, a·sin ry < h, a·tan rz < n
    assert tol["rx"].formula == pytest.approx(math.asin(2.0 * h / w))
    assert tol["ry"].formula == pytest.approx(math.asin(h / a))
    assert tol["rz"].formula == pytest.approx(math.atan(n / a))
    # ... beside Table 3.1: 11.1 deg, 6.3 deg, 8.6 deg (the twin's wider cutout: atan(9/57) = 8.97 deg)
    assert math.degrees(tol["rx"].formula) == pytest.approx(11.1, abs=0.05)
    assert math.degrees(tol["ry"].formula) == pytest.approx(6.3, abs=0.15)
    assert math.degrees(TABLE_3_1["rz"]) == 8.6
    assert math.degrees(tol["rz"].value) == pytest.approx(math.degrees(math.atan(n / a)), abs=1e-6)
    # Exactly, the lug turns about its top's centre, d above the groove line: turned about X, the groove line's
    # ends move by (w_f/2)·sin rx and the whole line by d·(1 − cos rx); about Y, the face met at x = a puts the
    # apex a·tan ry + d·(sec ry − 1) off the groove's centre. At the tolerance that equals h.
    rx, ry = tol["rx"].value, tol["ry"].value
    assert 0.5 * w * math.sin(rx) + d * (1.0 - math.cos(rx)) == pytest.approx(h, abs=1e-8)
    assert a * math.tan(ry) + d * (1.0 / math.cos(ry) - 1.0) == pytest.approx(h, abs=1e-8)
    assert rx < tol["rx"].formula and ry < tol["ry"].formula
    assert {tol[k].limit for k in ("rx", "ry")} == {"A mouth"} and tol["rz"].limit == "B mouth"


def test_turned_about_y_one_groove_stands_further_out_and_centring_it_lifts_the_other(geo: Geometry) -> None:
    # The module doc's account of bench/twin_tolerance.py's case V: the grooves' lines (x = ±a, z = zc in L), turned
    # by ry about the top's centre, stand a·cos ry ± d·sin ry from the centre along the closing direction (the tool
    # not turned), 2d·sin ry apart; a tool lifted until the near groove's line is at its wedge's height leaves the
    # far one 2a·sin ry below its wedge, 2a·tan ry measured across the far groove (Table 3.1's geometry, thesis 3.3)
    import numpy as np

    from ftgrasp import spatial

    a, d, ry = geo.a, -geo.zc, math.radians(5.5)
    R = spatial.rot_y(ry)
    near, far = R @ np.array([-a, 0.0, geo.zc]), R @ np.array([a, 0.0, geo.zc])
    assert abs(near[0]) - abs(far[0]) == pytest.approx(2.0 * d * math.sin(ry), abs=1e-12)
    assert near[2] - far[2] == pytest.approx(2.0 * a * math.sin(ry), abs=1e-12)
    # across the far groove (along the lug's Z) a height difference h_t in the tool's Z is h_t / cos ry
    assert (near[2] - far[2]) / math.cos(ry) == pytest.approx(2.0 * a * math.tan(ry), abs=1e-12)
    assert 2.0 * a * math.tan(ry) * 1e3 == pytest.approx(10.97, abs=0.01) and 2.0 * a * math.tan(ry) > geo.h


def test_a_coupled_error_tolerates_less_than_either_axis_alone(geo: Geometry, tol: Any) -> None:
    # Table 3.1's values are single-axis upper bounds; combinations tolerate less (thesis 3.3)
    from ftgrasp.design import capture, polygon_area

    poly = capture(geo, ("dx", "rz"), rays=16)
    box = 4.0 * tol["dx"].value * tol["rz"].value
    assert 0.0 < polygon_area(poly) < box
    corner = max(poly, key=lambda p: p[0] / tol["dx"].value + p[1] / tol["rz"].value)
    assert corner[0] < tol["dx"].value and corner[1] < tol["rz"].value


def test_inside_follows_the_even_odd_rule_on_the_capture_polygon(geo: Geometry, tol: Any) -> None:
    from ftgrasp.design import capture, inside

    square = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
    assert inside(square, (0.0, 0.0)) and inside(square, (0.99, -0.99))
    assert not inside(square, (1.01, 0.0)) and not inside(square, (0.0, -1.5))
    # The capture polygon of dz:ry holds the origin and half of each single-axis tolerance on its axis, and not
    # 1.1 times either (the boundary on an axis is the single-axis tolerance)
    poly = capture(geo, ("dz", "ry"), rays=16)
    dz, ry = tol["dz"].value, tol["ry"].value
    assert inside(poly, (0.0, 0.0)) and inside(poly, (0.5 * dz, 0.0)) and inside(poly, (0.0, -0.5 * ry))
    assert not inside(poly, (1.1 * dz, 0.0)) and not inside(poly, (0.0, 1.1 * ry))


# --- closure ------------------------------------------------------------------------------------------------
def test_the_seated_grasp_is_force_closure(geo: Geometry) -> None:
    c = closure(geo)
    assert c.closed and c.epsilon > 0.0 and c.contacts == 16


def test_the_grooves_alone_lose_closure_along_their_free_direction_as_friction_vanishes(geo: Geometry) -> None:
    # The groove flanks' normals have no Y component: only friction holds the lug along the grooves, at most
    # μ × the unit total normal force, so ε ≤ μ and the weakest direction is Fy; at μ = 0 no Fy can be held.
    for mu in (0.4, 0.01, 1e-4):
        c = closure(geo, "A", mu=mu)
        assert c.epsilon <= mu + 1e-9 and c.weakest_axis == "Fy"
    assert not closure(geo, "A", mu=0.0).closed
    # The cutouts' flanks face ±Y (at β_B from X): with them the seat holds every wrench without friction
    assert closure(geo, "AB", mu=0.0).closed


def test_the_resisted_wrench_follows_the_squeeze(geo: Geometry) -> None:
    r = resisted(geo)
    two_f = 2.0 * geo.force
    # The rack holds X: the contacts' pushes sum to 2F, so an X load is held up to all of it on one finger
    assert r["Fx"]["+"] == pytest.approx(two_f, rel=1e-6) and r["Fx"]["-"] == pytest.approx(two_f, rel=1e-6)
    # A flank push tilted by at most the friction angle from the flank's normal (45° from X) gives at most
    # tan(45° + φ) of Z per unit of X push
    bound = two_f * math.tan(geo.beta_a + math.atan(geo.mu))
    assert 0.0 < r["Fz"]["+"] <= bound * (1 + 1e-6)
    assert all(0.0 < v < math.inf for d in r.values() for v in d.values())


# --- slip ---------------------------------------------------------------------------------------------------
def test_the_flank_pairs_slide_in_below_the_flip_and_jam_above(geo: Geometry, raw: dict[str, Any]) -> None:
    # 90° groove and cutout: both wedges on their upper flanks face each other at ψ = 180° − 90° = 90°; the
    # part slides in while ψ > 2·atan μ, i.e. μ < tan(ψ/2) = 1
    for s in slip(geo, mu=0.99)[:2]:
        assert math.degrees(s.psi) == pytest.approx(90.0) and s.slides
    assert not any(s.slides for s in slip(geo, mu=1.01)[:2])
    assert all(s.slides for s in slip(geo))  # the twin's μ = 0.4
    # A 60° groove (30° flanks from X): ψ = 120°, so it flips at μ = tan 60° = √3
    sharp = variant(raw, groove__angle="60 deg", fingers__wedge={"angle": "60 deg"}, fingers__thickness="15 mm")
    g60 = Geometry.of(parse_design(sharp, "sharp"))
    at = math.tan(math.radians(60.0))
    a_pair = next(s for s in slip(g60, mu=at - 0.01) if s.offset == "dz")
    assert math.degrees(a_pair.psi) == pytest.approx(120.0) and a_pair.slides
    assert not next(s for s in slip(g60, mu=at + 0.01) if s.offset == "dz").slides


# --- bad designs --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("changes", "message"), [
    ({"fingers__wedge": {"angle": "100 deg"}}, "the wedge (100 deg) is larger than its groove (90 deg)"),
    ({"fingers__ridge": {"angle": "80 deg"}}, "the ridge (80 deg) is sharper than its cutout (90 deg)"),
    ({"gripper__stroke": "30 mm"}, "a 30 mm stroke cannot reach the seat"),
    ({"friction": 0}, "friction is 0: a friction coefficient must be above 0 and at most 2"),
    ({"friction": 2.5}, "friction is 2.5"),
    ({"fingers__width": "-66 mm"}, "fingers.width is -0.066 (SI): a length, mass or pressure must be positive"),
    ({"fingers__fit": "-0.1 mm"}, "fingers.fit is -0.1 mm: a length cannot be negative"),
    ({"groove__colour": "red"}, "groove.colour: unknown key"),
    ({"groove__half_height": "6 N"}, "groove.half_height"),
    # the twin's lug is 50 mm tall: a groove whose centre is 45 mm down reaches 51.35 mm with its 6.35 mm half-mouth
    ({"groove__depth_below_top": "45 mm"}, "the groove reaches 51.35 mm below the top"),
    ({"groove__depth_below_top": "500 mm"}, "past the lug's 50 mm height"),
])
def test_bad_designs_are_refused_in_one_line(raw: dict[str, Any], changes: dict[str, Any], message: str) -> None:
    with pytest.raises(DesignError) as info:
        parse_design(variant(raw, **changes), "bad.yaml")
    text = str(info.value)
    assert message in text and "\n" not in text and text.startswith("bad.yaml: ")
    assert isinstance(info.value, ConfigError)


# --- the command --------------------------------------------------------------------------------------------
def test_the_command_prints_the_table_and_json(tmp_path: Path) -> None:
    runner = CliRunner()
    out = runner.invoke(cli, ["design", str(SHIPPED)])
    assert out.exit_code == 0, out.output
    lines = out.output.splitlines()
    dz = next(line for line in lines if line.startswith("dz"))
    assert "6.35 mm" in dz and "groove's mouth" in dz
    assert any(line.startswith("closure: force closure") for line in lines)
    assert any("Fx: 314.2 N" in line for line in lines)  # 2 × 157.08 N
    assert sum("slides into the seat" in line for line in lines) == 3
    js = runner.invoke(cli, ["design", str(SHIPPED), "--json", "--plot", "dz:ry", "-o", str(tmp_path)])
    assert js.exit_code == 0, js.output
    doc = json.loads(js.output)
    assert doc["tolerances"]["dz"]["value"] == 6.35 and doc["tolerances"]["dz"]["table_3_1"] == 6.35
    assert doc["closure"]["closed"] and doc["closure"]["epsilon"] > 0
    assert doc["figures"] == [str(tmp_path / "capture-dz-ry.png")] and (tmp_path / "capture-dz-ry.png").stat().st_size
    assert len(doc["capture"]["dz:ry"]["polygon"]) == 48


def test_the_command_refuses_in_one_line_with_exit_2(tmp_path: Path, raw: dict[str, Any]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(variant(raw, gripper__stroke="30 mm")))
    runner = CliRunner()
    for args in (["design", str(bad)], ["design", str(tmp_path / "none.yaml")],
                 ["design", str(SHIPPED), "--plot", "dx-rz"]):
        result = runner.invoke(cli, args)
        assert result.exit_code == 2 and "Traceback" not in result.output
        assert len(result.output.strip().splitlines()) == 1 and result.output.startswith("ftgrasp: error: ")


def test_analyse_returns_the_requested_captures() -> None:
    a = analyse(load_design(SHIPPED), [("dy", "rz")])
    assert set(a.captures) == {"dy:rz"} and len(a.captures["dy:rz"]) == 48


def test_the_feet_take_a_push_towards_the_palm_once_the_seat_gap_closes() -> None:
    """The feet (C) sit the 0.5 mm seat gap above the top: a force along +Z of L (out of the top, towards the palm)
    beyond the flanks' 733 N lifts the lug onto them, and ``design`` says so; with no gap they touch already and
    are in the contact set, and along +Fz nothing is left to slip."""
    from dataclasses import replace

    from ftgrasp.design import contacts, feet_stop

    geo = Geometry.of(load_design(shipped_design()))
    assert feet_stop(geo) == ("Fz", "+")
    assert geo.seat_gap == pytest.approx(0.5e-3)
    touching = replace(geo, seat_gap=0.0)
    assert feet_stop(touching) is None
    assert any(c.flank.startswith("C") for c in contacts(touching, "ABC"))
    assert math.isinf(resisted(touching, "ABC")["Fz"]["+"])
    out = CliRunner().invoke(cli, ["design", str(shipped_design()), "--json"])
    assert json.loads(out.output)["feet_stop"] == {"axis": "Fz", "sign": "+", "after_mm": 0.5}
