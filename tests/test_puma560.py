"""PUMA 560 kinematics against roboticstoolbox-python's models.DH.Puma560 and against finite differences.

rtb is imported lazily (pytest.importorskip in a fixture): without it, only the comparisons skip.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest

from drivers.arm import puma560 as P
from ftgrasp.errors import DriverError
from ftgrasp.spatial import log_so3

N_RANDOM = 240
# Agreement of float64 kinematics (ε = 2.2e-16 on lengths under 1 m and a few dozen trigonometric operations)
# away from singularities; 1e-9 m is also five orders below the PUMA 560's ±0.1 mm repeatability.
TOL = 1e-9
LO, HI = P.JOINT_LIMITS[:, 0], P.JOINT_LIMITS[:, 1]
BETA = math.atan2(P.D4, P.A3)


@pytest.fixture(scope="module")
def rtb_puma() -> Any:
    rtb = pytest.importorskip("roboticstoolbox")
    return rtb.models.DH.Puma560()


def wrap(x: np.ndarray) -> np.ndarray:
    """Angles (rad) into [-π, π): for comparing joint vectors mod 2π."""
    return np.asarray(np.remainder(x + np.pi, 2 * np.pi) - np.pi)


def regular(q: np.ndarray) -> bool:
    """Clear of all three singularities (margins well above ikine's default thresholds)."""
    q23 = q[1] + q[2]
    u = P.A2 * math.cos(q[1]) + P.A3 * math.cos(q23) - P.D4 * math.sin(q23)
    return abs(u) > 0.02 and abs(math.sin(q[2] + BETA)) > math.sin(math.radians(2)) \
        and abs(q[4]) > math.radians(2)


def random_q(n: int, seed: int, only_regular: bool = False) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(LO, HI)
        if not only_regular or regular(q):
            out.append(q)
    return out


def pose_err(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.abs(A - B).max())


def det_jacobian(q: np.ndarray) -> float:
    """|det J| of the PUMA 560 in closed form. The spherical wrist makes J block-triangular about the wrist
    centre, so det J = det J_arm · sin q5, and the arm's 3×3 block gives a2 · L·sin(q3 + β) · u, L = √(a3² + d4²):
    one factor per singularity, elbow (stretched or folded), shoulder (u, the wrist centre's distance from the
    joint-1 axis in the arm plane, as in `regular`) and wrist."""
    u = P.A2 * math.cos(q[1]) + P.A3 * math.cos(q[1] + q[2]) - P.D4 * math.sin(q[1] + q[2])
    return P.A2 * math.hypot(P.A3, P.D4) * abs(math.sin(q[2] + BETA)) * abs(u) * abs(math.sin(q[4]))


# --- tables and named poses ------------------------------------------------------------------------------------

def test_dh_table_and_limits_match_rtb(rtb_puma: Any) -> None:
    for link, ref in zip(P.DH, rtb_puma.links, strict=True):
        assert (link.d, link.a, link.alpha) == pytest.approx((ref.d, ref.a, ref.alpha), abs=1e-15)
    np.testing.assert_allclose(P.JOINT_LIMITS, rtb_puma.qlim.T, rtol=0, atol=1e-15)
    # docs/protocols.md gives three decimals, rtb one more on joints 1, 3 and 4: half a unit of the third decimal
    np.testing.assert_allclose(P.GEAR_RATIOS, [ref.G for ref in rtb_puma.links], rtol=0, atol=5e-4)
    assert abs(P.D1 - 0.6718) < 1e-4  # protocols.md's rounding of 26.45 in


def test_named_poses_match_rtb(rtb_puma: Any) -> None:
    np.testing.assert_array_equal(P.QZ, rtb_puma.qz)
    np.testing.assert_array_equal(P.QR, rtb_puma.qr)
    np.testing.assert_array_equal(P.QN, rtb_puma.qn)
    for q in (P.QZ, P.QR, P.QN):
        assert np.all((q >= LO) & (q <= HI))
        assert pose_err(P.fkine(q), rtb_puma.fkine(q).A) < TOL
    with pytest.raises(ValueError):
        P.QN[0] = 1.0  # read-only constants


def test_named_pose_geometry() -> None:
    np.testing.assert_allclose(P.fkine(P.QZ)[:3, 3], [P.A2 + P.A3, -P.D3, P.D1 + P.D4], atol=1e-15)
    assert P.configuration_of(P.QN).code == "ruf"
    # the stretched arm, shoulder to wrist centre: a2 + √(a3² + d4²) = 0.4318 + 0.43228 m (protocols.md's table)
    assert abs(P.REACH - 0.8641) < 1e-4


# --- forward kinematics, Jacobian ------------------------------------------------------------------------------

def test_fkine_matches_rtb(rtb_puma: Any) -> None:
    worst = max(pose_err(P.fkine(q), rtb_puma.fkine(q).A) for q in random_q(N_RANDOM, 1))
    assert worst < TOL


def test_fkine_all_matches_rtb(rtb_puma: Any) -> None:
    for q in random_q(10, 2):
        frames = P.fkine_all(q)
        ref = rtb_puma.fkine_all(q)
        assert frames.shape == (7, 4, 4) and len(ref) == 7
        for mine, theirs in zip(frames, ref, strict=True):
            assert pose_err(mine, theirs.A) < TOL
        np.testing.assert_array_equal(frames[6], P.fkine(q))


def test_jacobian_matches_finite_differences() -> None:
    h = 1e-6
    # central differences: truncation h²·|f‴|/6 ≈ 2e-13 (lengths under 1 m), round-off ≈ ε·|f|/h ≈ 2e-10
    atol = 10 * np.finfo(float).eps / h
    for q in random_q(40, 3):
        J = P.jacobian(q)
        T0 = P.fkine(q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Tp, Tm = P.fkine(q + dq), P.fkine(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            w = (log_so3(Tp[:3, :3] @ T0[:3, :3].T) - log_so3(Tm[:3, :3] @ T0[:3, :3].T)) / (2 * h)
            np.testing.assert_allclose(J[:, i], np.concatenate([v, w]), rtol=0, atol=atol)


def test_jacobian_and_manipulability_match_rtb(rtb_puma: Any) -> None:
    for q in random_q(20, 4):
        np.testing.assert_allclose(P.jacobian(q), rtb_puma.jacob0(q), rtol=0, atol=1e-12)
        assert P.manipulability(q) == pytest.approx(rtb_puma.manipulability(q), rel=1e-9, abs=1e-15)
        assert P.manipulability(q) == pytest.approx(det_jacobian(q), rel=1e-9)  # Yoshikawa's = |det J| for 6×6
    assert P.manipulability(P.QZ) == pytest.approx(0.0, abs=1e-15)  # q5 = 0: wrist singular
    assert P.manipulability(P.QN) == pytest.approx(det_jacobian(P.QN), rel=1e-9) and det_jacobian(P.QN) > 0


def test_bad_inputs_raise_value_error() -> None:
    with pytest.raises(ValueError, match="6 finite joint angles"):
        P.fkine([0.0, 1.0])
    with pytest.raises(ValueError, match="not a rigid transform"):
        P.ikine(np.diag([2.0, 1.0, 1.0, 1.0]), "run")
    with pytest.raises(ValueError, match="configuration code"):
        P.ikine(P.fkine(P.QN), "rux")
    with pytest.raises(ValueError, match="arm must be"):
        P.Configuration("middle", "up", "flip")  # type: ignore[arg-type]


# --- inverse kinematics ----------------------------------------------------------------------------------------

def test_configuration_codes() -> None:
    assert [c.code for c in P.CONFIGURATIONS] == ["lun", "luf", "ldn", "ldf", "run", "ruf", "rdn", "rdf"]
    for c in P.CONFIGURATIONS:
        assert P.Configuration.parse(c.code) == c
    assert str(P.Configuration.parse("RDF")) == "right arm, elbow down, flip"


def test_ikine_round_trip() -> None:
    worst_q = worst_T = 0.0
    for q in random_q(N_RANDOM, 5, only_regular=True):
        T = P.fkine(q)
        cfg = P.configuration_of(q)
        qs = P.ikine(T, cfg)
        assert np.all((qs >= LO) & (qs <= HI))
        assert P.configuration_of(qs) == cfg
        worst_q = max(worst_q, float(np.abs(wrap(qs - q)).max()))
        worst_T = max(worst_T, pose_err(P.fkine(qs), T))
        # with q_near = q the exact joint values come back, not just equivalents mod 2π
        np.testing.assert_allclose(P.ikine(T, cfg.code, q_near=q), q, rtol=0, atol=TOL)
    assert worst_q < TOL and worst_T < TOL


def test_ikine_agrees_with_rtb_ikine_a(rtb_puma: Any) -> None:
    """Same configuration letters, same joint values (mod 2π): the conventions agree."""
    for q in random_q(N_RANDOM, 6, only_regular=True):
        T = P.fkine(q)
        code = P.configuration_of(q).code
        sol = rtb_puma.ikine_a(T, code)
        assert sol.success, sol.reason
        assert np.abs(wrap(sol.q - q)).max() < TOL
        assert np.abs(wrap(P.ikine(T, code) - sol.q)).max() < TOL


def test_ikine_all_solutions_reproduce_the_pose(rtb_puma: Any) -> None:
    counts = set()
    for q in random_q(60, 7, only_regular=True):
        T = P.fkine(q)
        sols = P.ikine_all(T)
        counts.add(len(sols))
        assert len(sols) in range(1, 9)  # at least the configuration of q, at most all eight
        assert len({c for c, _ in sols}) == len(sols)
        assert P.configuration_of(q) in [c for c, _ in sols]
        for cfg, qs in sols:
            assert pose_err(P.fkine(qs), T) < TOL
            assert P.configuration_of(qs) == cfg
            assert np.all((qs >= LO) & (qs <= HI))
            assert np.abs(wrap(rtb_puma.ikine_a(T, cfg.code).q - qs)).max() < TOL
    assert max(counts) == 8 and min(counts) < 8  # some poses have all 8 in limits, some fewer


def test_q_near_picks_the_nearest_equivalent_of_joint_6() -> None:
    q = np.array([0.3, 0.6, -2.5, 0.4, 0.7, math.radians(200)])
    T = P.fkine(q)
    assert P.ikine(T, "ruf")[5] == pytest.approx(math.radians(-160), abs=TOL)  # smallest magnitude by default
    assert P.ikine(T, "ruf", q_near=q)[5] == pytest.approx(math.radians(200), abs=TOL)


def test_out_of_reach() -> None:
    T = np.eye(4)
    T[:3, 3] = [1.02, -P.D3, P.D1]  # 1.02 m straight out from the shoulder, in the arm plane
    # the reach, a2 + √(a3² + d4²) = 0.8641 m, to two decimals
    with pytest.raises(P.KinematicsError, match=r"target 1\.02 m from the shoulder, beyond the arm's reach "
                                                r"of 0\.86 m") as info:
        P.ikine(T, "run")
    assert info.value.kind == "reach"
    assert isinstance(info.value, DriverError) and info.value.exit_code == 1
    T[:3, 3] = [0.05, 0.0, 1.0]
    with pytest.raises(P.KinematicsError, match=r"inside the shoulder offset of 0\.150 m"):  # d3 = 0.15005 m
        P.ikine_all(T)


def test_joint_limit() -> None:
    # the limits are rtb's qlim (Wang & Chen 1991; test_dh_table_and_limits_match_rtb): q5 ±100°, q2 −45° to 225°
    q = np.array([0.2, 0.5, -2.0, 0.3, math.radians(104.2), 0.1])
    T = P.fkine(q)
    with pytest.raises(P.KinematicsError, match=r"joint 5 would be 104\.2°, beyond its limit of ±100°") as info:
        P.ikine(T, P.configuration_of(q))
    assert info.value.kind == "joint_limit" and info.value.joint == 5
    q2 = np.array([0.2, math.radians(-60), -1.0, 0.3, 0.5, 0.1])
    with pytest.raises(P.KinematicsError, match=r"joint 2 would be -60\.0°, outside its range -45° to 225°"):
        P.ikine(P.fkine(q2), P.configuration_of(q2))


def test_ikine_all_reports_when_no_configuration_fits() -> None:
    q = np.radians([34.0, -58.0, -39.0, 140.0, -98.0, 44.0])  # q2 past its limit, every other solution too
    # The left arm reaches the same wrist centre p (the flange: d6 = 0) with joint 1 turned the other way round
    # the shoulder offset: p_xy = R_z(q1)·(±s, −d3), s = √(|p_xy|² − d3²), so q1 = atan2(p_y, p_x) + atan2(d3, ±s);
    # the right arm's + gives back 34°, the left arm's −, past joint 1's ±160° (rtb's qlim).
    p = P.fkine(q)[:3, 3]
    s = math.sqrt(p[0] ** 2 + p[1] ** 2 - P.D3**2)
    assert math.degrees(math.atan2(p[1], p[0]) + math.atan2(P.D3, s)) == pytest.approx(34.0)
    q1_left = math.degrees(wrap(np.array(math.atan2(p[1], p[0]) + math.atan2(P.D3, -s))))
    expected = (r"no configuration fits the joint limits: left arm, elbow up, no flip: joint 1 would be "
                + re.escape(f"{q1_left:.1f}°, "))
    with pytest.raises(P.KinematicsError, match=expected + "beyond its limit of ±160°; ") as info:
        P.ikine_all(P.fkine(q))
    assert info.value.kind == "joint_limit"
    assert str(info.value).count("would be") == 8


def test_wrist_singularity() -> None:
    q = np.array([0.2, 0.5, -2.0, 0.7, math.radians(0.2), -0.4])
    T = P.fkine(q)
    # 0.2° is inside ikine's default wrist_tol, 0.5°
    with pytest.raises(P.KinematicsError, match=r"within 0\.5° of the wrist singularity \(q5 ≈ 0\): joints 4 and "
                                                r"6 are not unique; tilt the tool or pass q_near") as info:
        P.ikine(T, P.configuration_of(q))
    assert info.value.kind == "wrist_singularity"
    # a smaller threshold lets the exact solution through
    np.testing.assert_allclose(P.ikine(T, "ruf", wrist_tol=math.radians(0.1)), q, atol=1e-9)
    # with q_near, q4 is held: exact here, since the target came from a pose with that q4
    q_near = q + np.array([0.01, -0.01, 0.01, 0.0, -0.005, 0.2])
    np.testing.assert_allclose(P.ikine(T, "ruf", q_near=q_near), q, atol=1e-9)
    # held q4 off the exact one: position exact, orientation error ≤ |q5|
    q_off = q.copy()
    q_off[3] += 0.5
    qs = P.ikine(T, "ruf", q_near=q_off)
    assert qs[3] == q_off[3]
    Ts = P.fkine(qs)
    assert pose_err(Ts[:3, 3:], T[:3, 3:]) < TOL
    assert np.linalg.norm(log_so3(Ts[:3, :3].T @ T[:3, :3])) <= math.radians(0.2)


def test_streaming_through_the_wrist_singularity() -> None:
    """Small steps with q5 crossing 0 (q4 fixed): every step solves, exactly, continuously."""
    base = np.array([0.2, 0.5, -2.0, 0.7, 0.0, -0.4])
    q_prev = base.copy()
    q_prev[4] = math.radians(2.0)
    step = math.radians(4.0 / 80)  # q5's step along the 81 targets
    for q5 in np.radians(np.linspace(2.0, -2.0, 81)):
        target = base.copy()
        target[4] = q5
        T = P.fkine(target)
        qs = P.ikine(T, P.configuration_of(q_prev), q_near=q_prev)
        assert pose_err(P.fkine(qs), T) < TOL
        assert np.abs(qs - q_prev).max() <= step + TOL  # no joint moves more than the target's own q5 does
        q_prev = qs
    assert P.configuration_of(q_prev).wrist == "noflip"


def test_shoulder_singularity() -> None:
    q2 = math.atan2(P.A2 + P.A3, P.D4)  # q3 = 0: wrist centre at u = 0, over the joint-1 axis
    q = np.array([0.3, q2, 0.0, 0.2, 0.6, 0.1])
    with pytest.raises(P.KinematicsError, match="shoulder singularity") as info:
        P.ikine(P.fkine(q), "run")
    assert info.value.kind == "shoulder_singularity"
    # At q3 = 0, u = (a2 + a3)·cos q2 − d4·sin q2 = L·sin(q2* − q2), L = √((a2 + a3)² + d4²): 4 mm, inside
    # ikine's default shoulder_tol of 5 mm, outside a 1 mm threshold.
    q[1] = q2 - math.asin(0.004 / math.hypot(P.A2 + P.A3, P.D4))
    T = P.fkine(q)
    with pytest.raises(P.KinematicsError, match=r"wrist centre 4\.0 mm from the shoulder singularity"):
        P.ikine(T, "ruf")
    np.testing.assert_allclose(P.ikine(T, P.configuration_of(q), shoulder_tol=0.001), q, atol=1e-9)


def test_elbow_singularity() -> None:
    q = np.array([0.3, 1.2, -BETA, 0.2, 0.6, 0.1])  # fully stretched
    with pytest.raises(P.KinematicsError, match=r"elbow singularity \(arm fully stretched") as info:
        P.ikine(P.fkine(q), "run")
    assert info.value.kind == "elbow_singularity"
    q[2] = -BETA - math.radians(0.3)  # inside ikine's default elbow_tol, 0.5°, outside 0.1°
    T = P.fkine(q)
    with pytest.raises(P.KinematicsError, match=r"within 0\.5° of the elbow singularity"):
        P.ikine(T, P.configuration_of(q))
    np.testing.assert_allclose(P.ikine(T, P.configuration_of(q), elbow_tol=math.radians(0.1)), q, atol=1e-9)
