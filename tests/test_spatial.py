"""Tests of ftgrasp.spatial: hand-worked numbers from the thesis geometry, properties over random poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from ftgrasp import spatial as sp
from ftgrasp.spatial import (
    adjoint,
    delta_exact,
    delta_first_order,
    exp_so3,
    inverse,
    log_so3,
    pose_error,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    rpy,
    setpoint,
    shift_wrench,
    skew,
    tilt,
    transform,
    wrench_jacobian,
    wrench_transform,
    wrench_via_jacobian,
)

F64 = NDArray[np.float64]
FAST = settings(max_examples=200, deadline=None)
POSES = settings(max_examples=100, deadline=None)  # two random poses per example: half the count, same time
# Tolerances are float64 round-off (ε = 2.2e-16): 1e-15…1e-12 on a few products of O(1) numbers, 1e-9 where
# wrenches of up to 200 N go through 0.5 m levers and two or three transforms (200·0.5·ε·10³ ≈ 2e-11), 1e-6 on
# the power, a sum of six products of up to 200 × 200.
E_TOOL = transform(p=[0.0, 0.0, 0.1624])  # flange → finger-bottom frame S of the testbed (m)


def _quat_to_matrix(q: F64) -> F64:
    """Rotation matrix of a unit quaternion (w, x, y, z): an independent construction to check Rodrigues."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


unit = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(unit, unit, unit).map(lambda t: np.array(t, dtype=np.float64))
wrench = st.tuples(*[st.floats(-200.0, 200.0, allow_nan=False)] * 6).map(lambda t: np.array(t))
quat = st.tuples(unit, unit, unit, unit).map(np.array).filter(lambda q: float(np.linalg.norm(q)) > 0.1)
rotation = quat.map(_quat_to_matrix)
position = vec3.map(lambda v: 0.5 * v)  # within half a metre: the arm's reach scale
pose = st.tuples(rotation, position).map(lambda rp: transform(rp[0], rp[1]))
# A rotation vector with |r| < π - 1e-6, so that log_so3 must give exactly it back.
axis = vec3.filter(lambda v: float(np.linalg.norm(v)) > 0.1).map(lambda v: v / np.linalg.norm(v))
rotvec = st.tuples(axis, st.floats(0.0, math.pi - 1e-6)).map(lambda at: at[0] * at[1])


# ---- hand-worked cases -------------------------------------------------------------------------------------


def test_force_at_offset_gives_p_cross_f() -> None:
    # 50 N pushing down on a point 30 mm along x: torque p × F = (0, 0.03·50, 0) = (0, 1.5, 0) N·m.
    w = wrench_transform(transform(p=[0.03, 0.0, 0.0]), [0.0, 0.0, -50.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(w, [0.0, 0.0, -50.0, 0.0, 1.5, 0.0], atol=1e-12)
    # The same physics as shift_wrench: the pure force at p, with torque taken about −p from p.
    shifted = shift_wrench([0.0, 0.0, -50.0, 0.0, 0.0, 0.0], [-0.03, 0.0, 0.0])
    np.testing.assert_allclose(shifted, w, atol=1e-12)


@pytest.mark.parametrize(("x", "y", "fz"), [(0.03, 0.0, -50.0), (0.0, 0.06, -50.0), (0.02, -0.01, 30.0)])
def test_contact_point_torque_signs(x: float, y: float, fz: float) -> None:
    # Thesis 5.3.1: contact at (x, y, 0) in S with normal force Fz. p × F gives Tx = y·Fz, Ty = −x·Fz
    # (eq. 5.3 as printed drops the minus sign).
    w = wrench_transform(transform(p=[x, y, 0.0]), [0.0, 0.0, fz, 0.0, 0.0, 0.0])
    assert w[3] == pytest.approx(y * fz, abs=1e-12)
    assert w[4] == pytest.approx(-x * fz, abs=1e-12)
    assert w[5] == pytest.approx(0.0, abs=1e-12)
    # and the identification inverts it: (x, y) = (−Ty/Fz, Tx/Fz)
    assert (-w[4] / fz, w[3] / fz) == pytest.approx((x, y), abs=1e-12)


def test_pure_couple_has_no_force_andeq62_literal_breaks_that() -> None:
    T = transform(p=[0.1, 0.0, 0.0])
    couple = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # 1 N·m about z, no force
    np.testing.assert_allclose(wrench_via_jacobian(T, couple), couple, atol=1e-12)
    # solve(Jᵀ, Q) with the printed J invents a force p × t = (0, −0.1, 0): it is the twist adjoint.
    np.testing.assert_allclose(sp.eq62_literal(T, couple), [0.0, -0.1, 0.0, 0.0, 0.0, 1.0], atol=1e-12)


def test_wrench_jacobian_entries_follow_eq_6_3() -> None:
    T = transform(rpy(0.3, -0.2, 1.1), [0.05, -0.02, 0.16])
    n, o, a, p = T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3]
    J = wrench_jacobian(T)
    for col, axis_ in enumerate((n, o, a)):
        np.testing.assert_allclose(J[:3, col], axis_)
        np.testing.assert_allclose(J[3:, 3 + col], axis_)
        np.testing.assert_allclose(J[3:, col], np.cross(p, axis_))
        np.testing.assert_allclose(J[:3, 3 + col], 0.0)
    assert J[5, 0] == pytest.approx(np.cross(p, n)[2])  # printed as (p×a)_z, a typo
    assert J[5, 0] != pytest.approx(np.cross(p, a)[2])


def test_delta_first_order_matches_eq_4_1_plus_identity() -> None:
    px, py, pz, rx, ry, rz = 0.001, -0.002, 0.003, 0.01, -0.02, 0.03
    expected = [[1, -rz, ry, px], [rz, 1, -rx, py], [-ry, rx, 1, pz], [0, 0, 0, 1]]
    np.testing.assert_array_equal(delta_first_order([px, py, pz], [rx, ry, rz]), expected)


def test_delta_of_pure_translation_is_a_translation() -> None:
    p = [0.01, -0.02, 0.005]
    for D in (delta_exact(p, [0, 0, 0]), delta_first_order(p, [0, 0, 0])):
        np.testing.assert_array_equal(D, transform(p=p))


def test_setpoint_with_identity_delta_is_the_start() -> None:
    T6 = transform(rpy(0.1, 0.2, 0.3), [0.4, 0.1, 0.3])
    np.testing.assert_allclose(setpoint(T6, E_TOOL, np.eye(4)), T6, atol=1e-15)


def test_setpoint_rotation_turns_tool_about_its_own_origin() -> None:
    T6 = transform(rpy(math.pi, 0.0, 0.4), [0.5, 0.1, 0.3])
    tool0 = T6 @ E_TOOL
    ang = 0.2
    for R, flange_moves in ((rot_z(ang), False), (rot_x(ang), True)):
        T6_new = setpoint(T6, E_TOOL, transform(R))
        tool = T6_new @ E_TOOL
        np.testing.assert_allclose(tool[:3, 3], tool0[:3, 3], atol=1e-12)  # the tool origin stays put
        np.testing.assert_allclose(tool[:3, :3], tool0[:3, :3] @ R, atol=1e-12)  # turned in its own axes
        moved = float(np.linalg.norm(T6_new[:3, 3] - T6[:3, 3]))
        # about x the flange swings on a 0.1624 m arm: chord 2·0.1624·sin(ang/2); about z it is on the axis
        assert moved == pytest.approx(2 * 0.1624 * math.sin(ang / 2) if flange_moves else 0.0, abs=1e-12)


def test_rotation_helpers_hand_cases() -> None:
    np.testing.assert_allclose(rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    # fixed axes x then y: ey → ez (about x) → ex (about y); the other order would give ez
    np.testing.assert_allclose(rpy(math.pi / 2, math.pi / 2, 0.0) @ [0, 1, 0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(exp_so3([0.0, 0.0, math.pi / 2]), rot_z(math.pi / 2), atol=1e-15)
    np.testing.assert_allclose(skew([1, 2, 3]) @ [4, 5, 6], np.cross([1, 2, 3], [4, 5, 6]))


def test_angles_hand_cases() -> None:
    assert rotation_angle(rot_y(2.5)) == pytest.approx(2.5)
    assert rotation_angle(rot_y(-2.5)) == pytest.approx(2.5)
    assert rotation_angle(rot_x(1e-9)) == pytest.approx(1e-9, rel=1e-6)  # arccos(trace) would give 0
    assert tilt(np.eye(3), rot_x(0.2)) == pytest.approx(0.2)
    assert tilt(np.eye(3), rot_z(1.0)) == pytest.approx(0.0, abs=1e-15)  # spinning about z does not tilt
    assert tilt(np.eye(3), rot_y(1e-8)) == pytest.approx(1e-8, rel=1e-6)
    d, a = pose_error(transform(rot_z(0.5), [0.0, 0.0, 0.1]), transform(rot_z(0.8), [0.03, 0.04, 0.1]))
    assert (d, a) == pytest.approx((0.05, 0.3))  # |(0.03, 0.04)| and 0.8 − 0.5


def test_log_so3_at_and_near_pi() -> None:
    for u in ([1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [1 / math.sqrt(3)] * 3):
        for theta in (math.pi, math.pi - 1e-9, math.pi - 1e-4):
            R = exp_so3(theta * np.array(u))
            r = log_so3(R)
            assert float(np.linalg.norm(r)) == pytest.approx(theta, abs=1e-12)
            np.testing.assert_allclose(exp_so3(r), R, atol=1e-12)


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        skew([1.0, 2.0])
    with pytest.raises(ValueError, match=r"shape \(4, 4\)"):
        inverse(np.eye(3))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        wrench_transform(np.eye(4), [1.0, 2.0, 3.0])


# ---- properties --------------------------------------------------------------------------------------------


@FAST
@given(pose)
def test_inverse_is_inverse(T: F64) -> None:
    np.testing.assert_allclose(inverse(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T @ inverse(T), np.eye(4), atol=1e-12)


@FAST
@given(pose, wrench)
def test_wrench_there_and_back(T: F64, w: F64) -> None:
    np.testing.assert_allclose(wrench_transform(inverse(T), wrench_transform(T, w)), w, atol=1e-9)


@POSES
@given(pose, pose, wrench)
def test_wrench_transform_composes(T_ab: F64, T_bc: F64, w: F64) -> None:
    direct = wrench_transform(T_ab @ T_bc, w)
    np.testing.assert_allclose(direct, wrench_transform(T_ab, wrench_transform(T_bc, w)), atol=1e-9)


@FAST
@given(rotation, position, vec3)
def test_torque_is_p_cross_f(R: F64, p: F64, f_b: F64) -> None:
    w_a = wrench_transform(transform(R, p), np.concatenate([f_b, np.zeros(3)]))
    np.testing.assert_allclose(w_a[:3], R @ f_b, atol=1e-12)
    np.testing.assert_allclose(w_a[3:], np.cross(p, R @ f_b), atol=1e-12)


@POSES
@given(pose, wrench, wrench)
def test_power_is_frame_invariant(T: F64, w_b: F64, V_b: F64) -> None:
    V_a = adjoint(T) @ V_b
    w_a = wrench_transform(T, w_b)
    assert float(V_a @ w_a) == pytest.approx(float(V_b @ w_b), abs=1e-6)
    np.testing.assert_allclose(adjoint(inverse(T)).T @ w_b, w_a, atol=1e-9)


@POSES
@given(pose, pose)
def test_adjoint_is_a_homomorphism(A: F64, B: F64) -> None:
    np.testing.assert_allclose(adjoint(A @ B), adjoint(A) @ adjoint(B), atol=1e-12)


@FAST
@given(pose, wrench)
def test_eq_6_2_relationship_to_wrench_transform(T: F64, Q: F64) -> None:
    # The printed J is the wrench map of T; eq. 6.2 read with Paul's J (its transpose) maps the other way.
    np.testing.assert_allclose(wrench_jacobian(T) @ Q, wrench_transform(T, Q), atol=1e-9)
    np.testing.assert_allclose(wrench_via_jacobian(T, Q), wrench_transform(inverse(T), Q), atol=1e-9)
    # solve(Jᵀ, Q) with the printed J is the twist adjoint, not a wrench map
    np.testing.assert_allclose(sp.eq62_literal(T, Q), adjoint(T) @ Q, atol=1e-9)


@FAST
@given(vec3, wrench)
def test_shift_wrench_is_torque_about_the_point(r: F64, w: F64) -> None:
    shifted = shift_wrench(w, r)
    np.testing.assert_array_equal(shifted[:3], w[:3])
    # moment about r of the same force system: t_r = t_0 + (0 − r) × f
    np.testing.assert_allclose(shifted[3:], w[3:] + np.cross(-r, w[:3]), atol=1e-12)
    # a frame at r with the same axes sees the same wrench
    np.testing.assert_allclose(shifted, wrench_transform(inverse(transform(p=r)), w), atol=1e-9)


@FAST
@given(rotvec)
def test_exp_matches_quaternion_and_log_inverts(r: F64) -> None:
    theta = float(np.linalg.norm(r))
    q = np.concatenate([[math.cos(theta / 2)], math.sin(theta / 2) * r / max(theta, 1e-300)])
    R = exp_so3(r)
    np.testing.assert_allclose(R, _quat_to_matrix(q), atol=1e-12)
    np.testing.assert_allclose(log_so3(R), r, atol=1e-9)
    assert rotation_angle(R) == pytest.approx(theta, abs=1e-9)


@FAST
@given(rotation)
def test_log_then_exp_recovers_any_rotation(R: F64) -> None:
    r = log_so3(R)
    assert float(np.linalg.norm(r)) <= math.pi + 1e-12
    np.testing.assert_allclose(exp_so3(r), R, atol=1e-10)


@FAST
@given(axis, st.floats(-12.0, -3.0))
@example(np.array([0.6, 0.0, 0.8]), -3.05)
def test_exp_log_small_angles(u: F64, log10_theta: float) -> None:
    # below 1e-3 rad both use series; dropping their θ² terms would be a 1e-7 relative error at the top end.
    # log-uniform angles, so the top decade (where that error shows) is drawn as often as the bottom one
    theta = 10.0**log10_theta
    r = theta * u
    R = exp_so3(r)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    # error relative to |r|, not per component: a component 1e-10 of |r| carries |r|-sized rounding
    assert float(np.linalg.norm(log_so3(R) - r)) <= 1e-12 * theta


@FAST
@given(pose, rotvec, position)
def test_pose_error_of_a_known_offset(T: F64, r: F64, dp: F64) -> None:
    # move by dp and turn by r in T's own axes: the origin moves |dp|, the frame turns |r|
    d, a = pose_error(T, T @ transform(exp_so3(r), dp))
    assert d == pytest.approx(float(np.linalg.norm(dp)), abs=1e-12)
    assert a == pytest.approx(float(np.linalg.norm(r)), abs=1e-9)


@FAST
@given(vec3, vec3, st.floats(1e-3, 0.1))
def test_first_order_delta_agrees_to_second_order(pu: F64, ru: F64, scale: float) -> None:
    p, r = 0.01 * pu, scale * ru
    size = float(np.linalg.norm(p) + np.linalg.norm(r))
    diff = float(np.linalg.norm(delta_exact(p, r) - delta_first_order(p, r)))
    # the second-order remainder: [r]×²/2 in the rotation (Frobenius norm |r|²/√2) and [r]×·p/2 in the
    # translation (≤ |r||p|/2), together ≤ size²/√2 < size²; + a few ulps of the unit entries
    assert diff <= 1.0 * size**2 + 4e-16
    assume(float(np.linalg.norm(r)) > 1e-4)  # the ratio needs a difference well above rounding
    half = float(np.linalg.norm(delta_exact(p / 2, r / 2) - delta_first_order(p / 2, r / 2)))
    # halving the arguments quarters the error; the third-order terms ([r]×³/6, |r|/3 of the second-order ones)
    # move the ratio by about |r|/24, under 0.01 for |r| ≤ 0.1·√3
    assert half / diff == pytest.approx(0.25, abs=0.01)
