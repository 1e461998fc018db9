"""Contact-point identification: the thesis's planar form, the wrench-axis form on plane, sphere and cylinder,
the into-the-surface root, the many-sample estimate with its uncertainty, and every rejection reason — including
the line contact that cannot be told from a point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftgrasp.profile import SurfaceSettings
from ftgrasp.sensing.contact import (
    ContactKind,
    Cylinder,
    Plane,
    Sphere,
    axis_contact,
    estimate_contact,
    planar_contact,
    surface_from_settings,
    wrench_axis,
)
from ftgrasp.sensing.filters import WindowAverage

FTU = 1.3901
SIGMA = np.array([1.4] * 3 + [0.06] * 3)  # bench/contact_id.py's noise: Table 6.1's single-reading scatter


def point_wrench(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The wrench about S of the force ``f`` (on the tool) applied at ``p``: t = p × f (eq. 5.1)."""
    return np.concatenate([f, np.cross(p, f)])


def random_plane_contact(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    p = np.array([*rng.uniform(-0.08, 0.08, 2), 0.0])
    f = np.array([*rng.uniform(-14, 14, 2), -rng.uniform(10, 100)])
    return p, point_wrench(p, f)


# --- single readings ---------------------------------------------------------------------------------------
def test_planar_contact_signs_follow_t_equals_p_cross_f() -> None:
    # 50 FTU pushing on the face (along −z, the force on the tool) 30 mm out along +X: t_y = −p_x f_z > 0.
    w = point_wrench(np.array([0.03, 0.0, 0.0]), np.array([0.0, 0.0, -50 * FTU]))
    assert w[4] == pytest.approx(0.03 * 50 * FTU)
    assert planar_contact(w) == pytest.approx([0.03, 0.0, 0.0], abs=1e-15)
    w = point_wrench(np.array([0.0, -0.02, 0.0]), np.array([0.0, 0.0, -20.0]))
    assert planar_contact(w) == pytest.approx([0.0, -0.02, 0.0], abs=1e-15)
    with pytest.raises(ValueError, match="f_z = 0"):
        planar_contact(np.zeros(6))


def test_planar_form_equals_the_general_form_on_the_plane() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        p, w = random_plane_contact(rng)  # tangential friction included
        general = axis_contact(w, Plane())
        assert general is not None
        assert planar_contact(w) == pytest.approx(general, abs=1e-14)
        assert general == pytest.approx(p, abs=1e-14)


def test_wrench_axis_of_a_point_force_has_zero_pitch_and_passes_through_the_point() -> None:
    p, f = np.array([0.01, 0.02, 0.03]), np.array([1.0, -2.0, -5.0])
    c0, direction, pitch = wrench_axis(point_wrench(p, f))
    assert pitch == pytest.approx(0.0, abs=1e-15)
    assert np.cross(p - c0, direction) == pytest.approx(np.zeros(3), abs=1e-15)  # p is on the axis
    assert float(c0 @ f) == pytest.approx(0.0, abs=1e-15)  # c0 is the axis point nearest the origin


def test_exact_recovery_on_sphere_and_cylinder() -> None:
    rng = np.random.default_rng(1)
    sphere = Sphere(np.array([0.0, 0.0, -0.02]), 0.02)
    cylinder = Cylinder(np.array([0.0, 0.01, -0.01]), np.array([1.0, 0.0, 0.0]), 0.01)
    for surface in (sphere, cylinder):
        for _ in range(100):
            n = rng.normal(size=3)
            n[2] = abs(n[2]) + 0.3  # the lower half, that meets what the tool is lowered onto
            p = surface.project(surface.center + n if isinstance(surface, Sphere) else surface.point + n)
            normal = surface.normal_at(p)
            tangent = np.cross(normal, rng.normal(size=3))
            f = -rng.uniform(5, 80) * normal + 0.2 * rng.uniform() * 40 * tangent / np.linalg.norm(tangent)
            w = point_wrench(p, f)
            got = axis_contact(w, surface)
            assert got is not None and got == pytest.approx(p, abs=1e-12)
            est = estimate_contact(np.tile(w, (20, 1)), surface)
            assert est.ok, est.reason
            assert est.point == pytest.approx(p, abs=1e-12)
            assert est.std_mm < 1e-9


def test_the_root_where_the_force_pushes_in_is_chosen() -> None:
    sphere = Sphere(np.zeros(3), 0.03)
    p_near = np.array([0.0, 0.018, 0.024])  # on the sphere
    f = -30.0 * p_near / np.linalg.norm(p_near) + np.array([4.0, 0.0, 0.0])
    w = point_wrench(p_near, f)
    assert axis_contact(w, sphere) == pytest.approx(p_near, abs=1e-12)
    # The same line meets the sphere again on the far side; the reversed force pushes in there.
    p_far = axis_contact(-w, sphere)
    assert p_far is not None and np.linalg.norm(p_far - p_near) > 0.03
    assert float(-f @ sphere.normal_at(p_far)) < 0
    assert np.linalg.norm(p_far) == pytest.approx(0.03)
    # On a plane there is one root: a force that pulls the face away has no contact.
    assert axis_contact(-point_wrench(np.array([0.01, 0, 0]), np.array([0, 0, -10.0])), Plane()) is None


# --- the many-sample estimate ------------------------------------------------------------------------------
def test_many_samples_beat_one_reading_and_report_their_uncertainty() -> None:
    rng = np.random.default_rng(2)
    ratios, single, many = [], [], []
    for _ in range(60):
        p, w = random_plane_contact(rng)
        w[:3] *= 69.5 / abs(w[2])
        w[3:] = np.cross(p, w[:3])
        samples = w + rng.normal(size=(53, 6)) * SIGMA
        est = estimate_contact(samples)
        assert est.ok, est.reason
        assert est.checked and est.n_samples == 53
        assert est.normal_force == pytest.approx(69.5, rel=0.02)
        err = float(np.linalg.norm(est.point - p))
        ratios.append(err / (est.repeatability_mm / 1e3))
        many.append(err)
        single.append(float(np.linalg.norm(planar_contact(samples[0]) - p)))
    assert np.mean(many) < 0.3e-3 < 1.0e-3 < np.mean(single)
    assert 0.5 < float(np.median(ratios)) < 1.2  # radial error / √trace(cov): ~0.83 for a calibrated cov


def test_filtered_samples_are_not_falsely_rejected_and_keep_an_honest_uncertainty() -> None:
    rng = np.random.default_rng(3)
    ratios = []
    for _ in range(40):
        p, w = random_plane_contact(rng)
        window, out = WindowAverage(4), np.zeros(6)
        window.reset(w)
        filtered = []
        for x in w + rng.normal(size=(53, 6)) * SIGMA:
            window.update(x, out)
            filtered.append(out.copy())
        est = estimate_contact(np.array(filtered))
        assert est.ok, est.reason
        ratios.append(float(np.linalg.norm(est.point - p)) / (est.repeatability_mm / 1e3))
    assert 0.5 < float(np.median(ratios)) < 1.3


# --- rejections --------------------------------------------------------------------------------------------
def test_too_small_and_pulling_forces_are_rejected() -> None:
    p = np.array([0.02, 0.0, 0.0])
    est = estimate_contact(np.tile(point_wrench(p, np.array([0, 0, -3.0])), (10, 1)), min_force=5.0)
    assert not est.ok and est.reason.startswith("too small") and "3 N" in est.reason
    assert est.kind is ContactKind.TOO_SMALL
    # 20 N mostly along the face: only 2 N press on it.
    est = estimate_contact(np.tile(point_wrench(p, np.array([19.9, 0, -2.0])), (10, 1)), min_force=5.0)
    assert not est.ok and est.reason.startswith("too small: normal force 2 N")
    est = estimate_contact(np.tile(point_wrench(p, np.array([0, 0, 30.0])), (10, 1)))
    assert not est.ok and est.reason.startswith("pulls") and math.isnan(est.point[0])
    assert est.kind is ContactKind.PULLS and not est.kind.line


def test_an_axis_that_misses_the_surface_is_rejected() -> None:
    sphere = Sphere(np.zeros(3), 0.01)
    est = estimate_contact(point_wrench(np.array([0.05, 0.0, 0.0]), np.array([0, 0, -20.0])), sphere)
    assert not est.ok and est.reason == "misses: the force axis passes 40.0 mm outside the sphere"
    assert est.kind is ContactKind.MISSES
    cylinder = Cylinder(np.zeros(3), np.array([0, 0, 1.0]), 0.01)
    est = estimate_contact(point_wrench(np.array([0.0, 0.0, 0.01]), np.array([0, 0, -20.0])), cylinder)
    assert not est.ok and "along the cylinder's axis" in est.reason


def test_a_point_off_the_face_is_rejected() -> None:
    face = surface_from_settings(SurfaceSettings(shape="plane", radius="50 mm"))
    assert isinstance(face, Plane) and face.extent == pytest.approx(0.05)
    w = point_wrench(np.array([0.06, 0.02, 0.0]), np.array([0, 0, -40.0]))
    est = estimate_contact(np.tile(w, (5, 1)), face)
    assert not est.ok and est.reason.startswith("outside: the point is 63.2 mm from the face centre")
    assert est.kind is ContactKind.OUTSIDE
    assert est.point == pytest.approx([0.06, 0.02, 0.0])  # the estimate is still reported
    assert estimate_contact(np.tile(w, (5, 1)), Plane()).ok  # an unbounded face has no edge


def test_a_twisted_line_contact_is_rejected_by_its_couple() -> None:
    """A line contact along X being twisted: the friction along it makes a couple about the normal."""
    rng = np.random.default_rng(4)
    p, f = np.array([0.03, 0.01, 0.0]), np.array([2.0, 3.0, -69.5])
    w = point_wrench(p, f) + np.array([0, 0, 0, 0, 0, 0.15])  # 0.15 N·m about the normal
    est = estimate_contact(w + rng.normal(size=(53, 6)) * SIGMA)
    assert not est.ok and est.reason.startswith("couple: ")
    assert est.kind is ContactKind.LINE_COUPLE and est.kind.line
    # The couple is signed along the force, which points down (−z): t·f̂ = 0.15·(−69.5)/|f|.
    assert est.couple == pytest.approx(-0.15 * 69.5 / np.linalg.norm(f), abs=0.03)
    # The thesis's planar form ignores t_z, so the same wrench still gives it the centre of pressure.
    assert planar_contact(w) == pytest.approx(p, abs=1e-12)


def test_a_rocking_line_contact_is_rejected_because_its_centre_of_pressure_moves() -> None:
    rng = np.random.default_rng(5)
    n = 53
    f = np.array([0.0, 0.0, -69.5])
    xs = np.linspace(-0.015, 0.015, n)  # the load shifts 30 mm along a line contact during the samples
    samples = np.array([point_wrench(np.array([x, 0.02, 0.0]), f) for x in xs]) + rng.normal(size=(n, 6)) * SIGMA
    est = estimate_contact(samples)
    assert not est.ok and est.reason.startswith("moves: the torques do not fit one point")
    assert est.kind is ContactKind.LINE_MOVES and est.kind.line
    assert est.point[:2] == pytest.approx([0.0, 0.02], abs=2e-3)  # the mean centre of pressure


def test_a_steady_line_contact_reads_as_its_centre_of_pressure() -> None:
    """What cannot be detected: a line contact with only normal pressure is one force at its centre."""
    line = [(np.array([x, 0.02, 0.0]), np.array([0.0, 0.0, -w])) for x, w in
            zip(np.linspace(-0.02, 0.02, 9), [5, 6, 7, 8, 9, 8, 7, 6, 5], strict=True)]
    total = np.sum([point_wrench(p, f) for p, f in line], axis=0)
    cop = np.sum([p * -f[2] for p, f in line], axis=0) / -total[2]
    est = estimate_contact(np.tile(total, (30, 1)))
    assert est.ok and est.point == pytest.approx(cop, abs=1e-12)


def test_noise_level_given_or_missing() -> None:
    rng = np.random.default_rng(6)
    _, w = random_plane_contact(rng)
    samples = w + rng.normal(size=(5, 6)) * SIGMA
    unchecked = estimate_contact(samples)
    assert unchecked.ok and not unchecked.checked and unchecked.reason.startswith("accepted unchecked")
    checked = estimate_contact(samples, noise=(1.4, 0.06))
    assert checked.ok and checked.checked and checked.reason == ""
    assert checked.kind is unchecked.kind is ContactKind.POINT
    twisted = samples + np.array([0, 0, 0, 0, 0, 0.5])
    assert estimate_contact(twisted, noise=(1.4, 0.06)).reason.startswith("couple")


def test_surfaces_from_profile_settings() -> None:
    s = surface_from_settings(SurfaceSettings(shape="sphere", radius="15 mm", center=["0 mm", "0 mm", "-15 mm"]))
    assert isinstance(s, Sphere) and s.radius == pytest.approx(0.015) and s.center == pytest.approx([0, 0, -0.015])
    c = surface_from_settings(SurfaceSettings(shape="cylinder", radius="5 mm", axis=[0, 2, 0]))
    assert isinstance(c, Cylinder) and c.axis == pytest.approx([0, 1, 0])
    plane = surface_from_settings(SurfaceSettings())
    assert isinstance(plane, Plane) and plane.extent is None and plane.normal == pytest.approx([0, 0, 1])


def test_a_force_leaning_beyond_the_friction_cone_is_not_a_contact_on_the_face() -> None:
    # 50 FTU (69.5 N) pressing on the face at (20, 10) mm of S, leaning by `lean` from the face's inward normal. A
    # contact on the face can lean at most its friction angle; with max_friction 0.35 that is atan(0.35) = 19.3°.
    def pressing(lean_deg: float) -> np.ndarray:
        f = 69.5 * np.array([math.sin(math.radians(lean_deg)), 0.0, -math.cos(math.radians(lean_deg))])
        p = np.array([0.020, 0.010, 0.0])
        return np.tile(np.concatenate([f, np.cross(p, f)]), (20, 1))

    on_face = estimate_contact(pressing(12.0), max_friction=0.35)  # a 12° tilted top: Table 3.1's corner tilt
    assert on_face.ok and on_face.kind is ContactKind.POINT
    np.testing.assert_allclose(on_face.point, [0.020, 0.010, 0.0], atol=1e-9)
    flank = estimate_contact(pressing(45.0), max_friction=0.35)  # a 45° wedge flank (the lug's groove A)
    assert not flank.ok and flank.kind is ContactKind.LEANS and not flank.kind.line
    assert flank.reason.startswith("leans: the force leans 45.0 deg from the surface's normal")
    assert "19.3 deg" in flank.reason
    assert estimate_contact(pressing(45.0)).ok  # without max_friction the check does not run
