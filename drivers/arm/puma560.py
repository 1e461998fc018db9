"""Kinematics of the Unimation PUMA 560: forward kinematics, Jacobian and closed-form inverse kinematics.

Standard Denavit-Hartenberg convention, A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), with the parameters, joint
limits and named poses of roboticstoolbox-python's ``models.DH.Puma560`` (Corke & Armstrong-Helouvry 1994), so
poses agree with it to rounding. SI units: metres and radians; poses are 4x4 homogeneous float64 arrays in the
base frame (the mounting surface below joint 1; d1 is the shoulder height above it). The flange (frame 6) is
at the wrist centre, since d5 = d6 = a4 = a5 = a6 = 0; a tool is the caller's: solve for T_tool @ inv(E).

Inverse kinematics is the closed form of R. P. Paul and H. Zhang, "Inverse kinematics for a PUMA 560",
IJRR 5(2):32-44, 1986, as coded in roboticstoolbox's ``ikine_a``, with its configuration letters:
left/right arm, elbow up/down, wrist flip/noflip. Conventions (geometric, in this DH model):

- right arm: the wrist centre is in front of the shoulder, u = a2 cos q2 + a3 cos q23 - d4 sin q23 >= 0;
- elbow up: the elbow lies above the shoulder-to-wrist-centre line;
- noflip: sin q5 <= 0. This model's alpha4 = +90 deg, alpha5 = -90 deg negate q5 relative to Paul's frames,
  so e.g. the nominal pose QN (q5 = +45 deg) is a *flip* pose, exactly as rtb labels it ('ruf').
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ftgrasp.errors import DriverError

FloatArray = NDArray[np.float64]
Arm = Literal["left", "right"]
Elbow = Literal["up", "down"]
Wrist = Literal["flip", "noflip"]
ErrorKind = Literal["reach", "joint_limit", "wrist_singularity", "shoulder_singularity", "elbow_singularity"]

__all__ = [
    "A2", "A3", "CONFIGURATIONS", "D1", "D3", "D4", "DH", "GEAR_RATIOS", "JOINT_LIMITS", "QN", "QR", "QZ",
    "REACH", "Configuration", "DHLink", "KinematicsError", "configuration_of", "fkine", "fkine_all", "ikine",
    "ikine_all", "jacobian", "manipulability",
]


class KinematicsError(DriverError):
    """A pose the PUMA 560 cannot take: out of reach, past a joint limit, or too close to a singularity.

    ``kind`` says which (one of `ErrorKind`), ``joint`` the 1-based joint at fault for a joint limit. The message
    says by how much and what to change. A runtime fault like any driver error (exit code 1).
    """

    def __init__(self, message: str, kind: ErrorKind, joint: int | None = None) -> None:
        super().__init__(message)
        self.kind: ErrorKind = kind
        self.joint = joint


@dataclass(frozen=True)
class DHLink:
    """One row of the standard DH table: offset ``d`` (m), length ``a`` (m), twist ``alpha`` (rad)."""

    d: float
    a: float
    alpha: float


D1 = 26.45 * 0.0254  # shoulder height above the mounting surface, 0.67183 m (docs/protocols.md rounds to 0.6718)
A2 = 0.4318  # upper arm length (m)
D3 = 0.15005  # lateral shoulder offset (m)
A3 = 0.0203  # forearm offset at the elbow (m)
D4 = 0.4318  # forearm length, elbow to wrist centre (m)
_HALF_PI = 0.5 * math.pi
DH: tuple[DHLink, ...] = (DHLink(D1, 0.0, _HALF_PI), DHLink(0.0, A2, 0.0), DHLink(D3, A3, -_HALF_PI),
                          DHLink(D4, 0.0, _HALF_PI), DHLink(0.0, 0.0, -_HALF_PI), DHLink(0.0, 0.0, 0.0))


def _frozen(values: ArrayLike) -> FloatArray:
    a = np.array(values, dtype=np.float64)
    a.setflags(write=False)
    return a


#: (lower, upper) limit of each joint (rad), rows 0..5 for joints 1..6 (Wang & Chen 1991 via rtb).
JOINT_LIMITS = _frozen(np.radians([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100], [-266, 266]]))
#: Motor-to-joint gear ratios as in docs/protocols.md (rtb has one more digit on joints 1, 3 and 4).
GEAR_RATIOS = _frozen([-62.611, 107.815, -53.706, 76.036, 71.923, 76.686])
#: Zero pose: upper arm horizontal, forearm vertical ('L' shape). Elbow singular-free, but q5 = 0 (wrist).
QZ = _frozen(np.zeros(6))
#: Ready pose: arm straight up (0, 90 deg, -90 deg, 0, 0, 0).
QR = _frozen([0.0, _HALF_PI, -_HALF_PI, 0.0, 0.0, 0.0])
#: Nominal table-top pose (0, 45 deg, -180 deg, 0, 45 deg, 0). docs/protocols.md writes q3 = 180 deg: the same angle,
#: but outside joint 3's range (-225..45 deg), so rtb's -180 deg is used.
QN = _frozen([0.0, 0.25 * math.pi, -math.pi, 0.0, 0.25 * math.pi, 0.0])

_L = math.hypot(A3, D4)  # elbow axis to wrist centre (m)
_BETA = math.atan2(D4, A3)  # angle of the elbow-to-wrist line from link 3's x axis (rad); stretched at q3 = -_BETA
#: Largest distance (m) of the wrist centre from the shoulder, in the arm plane: 0.8641 m.
REACH = A2 + _L
_MIN_REACH = abs(A2 - _L)
_LIMIT_SLACK = 1e-9  # rad: a solution this close past a limit (rounding) is clipped onto it, not refused


@dataclass(frozen=True)
class Configuration:
    """Which of the (up to) eight IK solutions: ``arm`` left/right, ``elbow`` up/down, ``wrist`` flip/noflip."""

    arm: Arm
    elbow: Elbow
    wrist: Wrist

    def __post_init__(self) -> None:
        for field, allowed in (("arm", Arm), ("elbow", Elbow), ("wrist", Wrist)):
            if getattr(self, field) not in get_args(allowed):
                raise ValueError(f"{field} must be one of {get_args(allowed)}, got {getattr(self, field)!r}")

    @property
    def code(self) -> str:
        """rtb's three-letter code, e.g. ``'run'`` = right arm, elbow up, no flip."""
        return self.arm[0] + self.elbow[0] + ("f" if self.wrist == "flip" else "n")

    @classmethod
    def parse(cls, code: str) -> Configuration:
        """The configuration of an rtb code such as ``'lun'`` or ``'rdf'`` (one letter of each pair)."""
        c = code.lower()
        if len(c) != 3 or c[0] not in "lr" or c[1] not in "ud" or c[2] not in "fn":
            raise ValueError(f"configuration code must be [l|r][u|d][f|n], e.g. 'run', got {code!r}")
        return cls("left" if c[0] == "l" else "right", "up" if c[1] == "u" else "down",
                   "flip" if c[2] == "f" else "noflip")

    def __str__(self) -> str:
        return f"{self.arm} arm, elbow {self.elbow}, {'flip' if self.wrist == 'flip' else 'no flip'}"


#: All eight configurations, in rtb code order lun, luf, ldn, ldf, run, ruf, rdn, rdf.
_ARMS: tuple[Arm, ...] = ("left", "right")
_ELBOWS: tuple[Elbow, ...] = ("up", "down")
_WRISTS: tuple[Wrist, ...] = ("noflip", "flip")
CONFIGURATIONS: tuple[Configuration, ...] = tuple(Configuration(*c) for c in product(_ARMS, _ELBOWS, _WRISTS))


def _joints(q: ArrayLike, name: str = "q") -> FloatArray:
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (6,) or not math.isfinite(float(a.sum())):
        raise ValueError(f"{name} must be 6 finite joint angles (rad), got shape {a.shape}")
    return a


def _pose(T: ArrayLike) -> FloatArray:
    a = np.asarray(T, dtype=np.float64)
    rows = a.tolist()
    # finite: a NaN or an infinity makes the sum one (a sum of finite entries that overflows is no rigid pose either)
    if a.shape != (4, 4) or not math.isfinite(sum(rows[0]) + sum(rows[1]) + sum(rows[2]) + sum(rows[3])):
        raise ValueError(f"T must be a finite 4x4 pose, got shape {a.shape}")
    (r00, r01, r02, _), (r10, r11, r12, _), (r20, r21, r22, _), bottom = rows
    # RᵀR − I and det R, on floats (numpy's per-call cost on a 3x3 was most of the IK's time)
    gram = (r00 * r00 + r10 * r10 + r20 * r20 - 1.0, r01 * r01 + r11 * r11 + r21 * r21 - 1.0,
            r02 * r02 + r12 * r12 + r22 * r22 - 1.0, r00 * r01 + r10 * r11 + r20 * r21,
            r00 * r02 + r10 * r12 + r20 * r22, r01 * r02 + r11 * r12 + r21 * r22)
    det = r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20) + r02 * (r10 * r21 - r11 * r20)
    if max(abs(g) for g in gram) > 1e-6 or det < 0.0 or bottom != [0.0, 0.0, 0.0, 1.0]:
        raise ValueError("T is not a rigid transform (rotation not orthonormal or bottom row not 0 0 0 1)")
    return a


_LIMITS = tuple((float(lo), float(hi)) for lo, hi in JOINT_LIMITS)
_TWISTS = tuple((math.cos(link.alpha), math.sin(link.alpha), link.a, link.d) for link in DH)


def _link(q: float, link: DHLink) -> FloatArray:
    ct, st = math.cos(q), math.sin(q)
    ca, sa = math.cos(link.alpha), math.sin(link.alpha)
    return np.array([[ct, -st * ca, st * sa, link.a * ct], [st, ct * ca, -ct * sa, link.a * st],
                     [0.0, sa, ca, link.d], [0.0, 0.0, 0.0, 1.0]], dtype=np.float64)


def _chain(q: Sequence[float], n: int) -> list[list[float]]:
    """The frames 0 … n in the base frame, each the top 3 rows of its pose flattened row-major (12 floats):
    A_1(q1) ⋯ A_i(qi) multiplied out on floats."""
    frames = [[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]]
    m = frames[0]
    for i in range(n):
        ca, sa, a, d = _TWISTS[i]
        ct, st = math.cos(q[i]), math.sin(q[i])
        # A = [[ct, -st ca, st sa, a ct], [st, ct ca, -ct sa, a st], [0, sa, ca, d]]
        b01, b02, b11, b12 = -st * ca, st * sa, ct * ca, -ct * sa
        m00, m01, m02, m03, m10, m11, m12, m13, m20, m21, m22, m23 = m
        m = [m00 * ct + m01 * st, m00 * b01 + m01 * b11 + m02 * sa, m00 * b02 + m01 * b12 + m02 * ca,
             a * (m00 * ct + m01 * st) + m02 * d + m03,
             m10 * ct + m11 * st, m10 * b01 + m11 * b11 + m12 * sa, m10 * b02 + m11 * b12 + m12 * ca,
             a * (m10 * ct + m11 * st) + m12 * d + m13,
             m20 * ct + m21 * st, m20 * b01 + m21 * b11 + m22 * sa, m20 * b02 + m21 * b12 + m22 * ca,
             a * (m20 * ct + m21 * st) + m22 * d + m23]
        frames.append(m)
    return frames


def _matrix(m: list[float]) -> FloatArray:
    return np.array([m[0:4], m[4:8], m[8:12], (0.0, 0.0, 0.0, 1.0)], dtype=np.float64)


def fkine_all(q: ArrayLike) -> FloatArray:
    """Poses of all frames in the base frame, shape (7, 4, 4): [0] the base (identity), [i] link frame i.

    Frame i is on joint i+1's axis (its z axis); [6] is the flange, equal to `fkine`. Joint limits are not
    checked. For a URDF, the joint origins are inv([i-1]) @ [i] = A_i(0) and the axes z.
    """
    frames = _chain(_joints(q).tolist(), 6)
    out = np.zeros((7, 4, 4), dtype=np.float64)
    out[:, :3] = np.reshape(frames, (7, 3, 4))
    out[:, 3, 3] = 1.0
    return out


def fkine(q: ArrayLike) -> FloatArray:
    """Flange pose T06 (4x4, metres) in the base frame for joint angles ``q`` (rad); the same as rtb's fkine."""
    return _matrix(_chain(_joints(q).tolist(), 6)[6])


def jacobian(q: ArrayLike) -> FloatArray:
    """Geometric Jacobian (6x6) in the base frame, rows (vx, vy, vz, wx, wy, wz): twist = J @ qdot.

    v (m/s) is the velocity of the flange origin, w (rad/s) the angular velocity, for qdot in rad/s.
    Column i is (z_i x (p_6 - p_i), z_i) with z_i, p_i the axis and origin of frame i (rtb's jacob0).
    """
    frames = fkine_all(q)
    pe = frames[6, :3, 3]
    J = np.empty((6, 6), dtype=np.float64)
    for i in range(6):
        z = frames[i, :3, 2]
        J[:3, i] = np.cross(z, pe - frames[i, :3, 3])
        J[3:, i] = z
    return J


def manipulability(q: ArrayLike) -> float:
    """Yoshikawa's manipulability sqrt(det(J Jᵀ)) = |det J| of `jacobian` (m³ per rad⁶; 0 at a singularity)."""
    return abs(float(np.linalg.det(jacobian(q))))


def configuration_of(q: ArrayLike) -> Configuration:
    """The configuration of joint vector ``q``, so a controller can ask `ikine` to keep it.

    ``ikine(fkine(q), configuration_of(q))`` returns q (mod 2π) away from singularities. On a singularity
    (u = 0, q3 = -β or π-β, sin q5 = 0) the two merging configurations are equal and either is returned.
    """
    qa = _joints(q)
    q23 = qa[1] + qa[2]
    u = A2 * math.cos(qa[1]) + A3 * math.cos(q23) - D4 * math.sin(q23)
    right = u >= 0.0
    s_elbow = math.sin(qa[2] + _BETA)  # < 0: forearm turns clockwise from the upper arm in the arm plane
    up = (s_elbow < 0.0) if right else (s_elbow > 0.0)
    return Configuration("right" if right else "left", "up" if up else "down",
                         "flip" if math.sin(qa[4]) > 0.0 else "noflip")


def _deg(x: float) -> str:
    return f"{math.degrees(x):.1f}°"


def _fit(j: int, theta: float, near: float | None, cfg: Configuration) -> float:
    """``theta`` + 2πk within joint j's limits: the one nearest ``near``, else the one of smallest magnitude."""
    lo, hi = _LIMITS[j]
    base = math.remainder(theta, 2.0 * math.pi)
    best, gap = 0.0, math.inf  # the first candidate nearest ``near`` (or 0), as min() picks it
    for c in (base - 2.0 * math.pi, base, base + 2.0 * math.pi):
        if lo - _LIMIT_SLACK <= c <= hi + _LIMIT_SLACK:
            d = abs(c - near) if near is not None else abs(c)
            if d < gap:
                best, gap = c, d
    if gap == math.inf:
        shown = min((base - 2.0 * math.pi, base, base + 2.0 * math.pi), key=lambda c: max(lo - c, c - hi))
        limit = (f"beyond its limit of ±{math.degrees(hi):g}°" if lo == -hi
                 else f"outside its range {math.degrees(lo):g}° to {math.degrees(hi):g}°")
        raise KinematicsError(f"PUMA 560 IK ({cfg}): joint {j + 1} would be {_deg(shown)}, {limit}; try another "
                              "configuration (ikine_all lists those that fit) or move the target",
                              "joint_limit", j + 1)
    return min(max(best, lo), hi)


def ikine(T: ArrayLike, config: Configuration | str, q_near: ArrayLike | None = None, *,
          wrist_tol: float = math.radians(0.5), shoulder_tol: float = 0.005,
          elbow_tol: float = math.radians(0.5)) -> FloatArray:
    """Joint angles (6,) (rad) that put the flange at pose ``T`` (4x4, m) in configuration ``config``.

    Closed form (Paul & Zhang 1986): joint 1 from the wrist centre and the shoulder offset d3, joints 2-3 from
    the arm-plane triangle shoulder-elbow-wrist centre, joints 4-6 as ZYZ Euler angles of R03ᵀ R. ``config`` is
    a `Configuration` or an rtb code ('run'). Each angle is moved by ±2π to fit its joint limits; with
    ``q_near`` to the equivalent nearest q_near (joint 6's ±266° often admits two), else the smallest one.

    Raises `KinematicsError` when the wrist centre is out of reach, a joint would pass its limit, or the pose is
    near a singularity (thresholds are parameters):

    - shoulder: the wrist centre within ``shoulder_tol`` (m) of the joint-1 axis, allowing for the offset d3
      (u = 0; left and right arm merge and joint 1's rate is unbounded);
    - elbow: the arm within ``elbow_tol`` (rad) of fully stretched (q3 = -β = -87.3°) or folded;
    - wrist: |q5| < ``wrist_tol`` (rad): only q4 + q6 is determined. With ``q_near`` given, the pose is solved
      instead with q4 held at q_near[3] and q5, q6 fitted: a controller streaming small steps through q5 ≈ 0
      (passing ``configuration_of(q_near)``) then moves smoothly. The wrist flag of ``config`` is ignored there
      (q5 may change sign); the position is exact and the orientation error is about |q5|·|sin(q4 - q4*)|
      < wrist_tol, q4* being the exact solution's q4: zero when the target came from a pose with that q4.
    """
    Ta = _pose(T)
    cfg = Configuration.parse(config) if isinstance(config, str) else config
    near = None if q_near is None else _joints(q_near, "q_near")
    px, py, pz = (float(x) for x in Ta[:3, 3])
    r2 = px * px + py * py
    v = pz - D1
    if r2 < D3 * D3:
        raise KinematicsError(f"PUMA 560 IK: target {math.sqrt(r2):.3f} m from the joint-1 axis, inside the "
                              f"shoulder offset of {D3:.3f} m: no configuration reaches it", "reach")
    u_abs = math.sqrt(r2 - D3 * D3)
    dist = math.hypot(u_abs, v)
    if dist > REACH + 1e-12 or dist < _MIN_REACH - 1e-12:  # slack: a stretched arm's own pose is in reach
        where = (f"beyond the arm's reach of {REACH:.2f} m (by {(dist - REACH) * 1000:.1f} mm)" if dist > REACH
                 else f"inside the arm's minimum reach of {_MIN_REACH * 1000:.1f} mm")
        raise KinematicsError(f"PUMA 560 IK: target {dist:.2f} m from the shoulder, {where}", "reach")
    if u_abs < shoulder_tol:
        raise KinematicsError(
            f"PUMA 560 IK: wrist centre {u_abs * 1000:.1f} mm from the shoulder singularity (over the joint-1 "
            f"axis, threshold {shoulder_tol * 1000:g} mm): left and right arm merge and joint 1 is ill-defined; "
            "move the target away from the base axis", "shoulder_singularity")
    c3 = max(-1.0, min(1.0, (dist * dist - A2 * A2 - _L * _L) / (2.0 * A2 * _L)))
    s3_abs = math.sqrt((1.0 - c3) * (1.0 + c3))
    bend = math.atan2(s3_abs, c3)  # elbow bend from straight, in [0, π]
    if min(bend, math.pi - bend) < elbow_tol:
        shape = "fully stretched, q3 ≈ -87.3°" if bend < 0.5 * math.pi else "fully folded, q3 ≈ 92.7°"
        raise KinematicsError(
            f"PUMA 560 IK: within {_deg(elbow_tol)} of the elbow singularity (arm {shape}): elbow up and down "
            "merge; bring the target closer to the shoulder", "elbow_singularity")
    arm = 1.0 if cfg.arm == "right" else -1.0
    u = arm * u_abs
    s3 = -arm * (1.0 if cfg.elbow == "up" else -1.0) * s3_abs
    q1 = math.atan2(py, px) - math.atan2(-D3, u)
    q2 = math.atan2(v, u) - math.atan2(_L * s3, A2 + _L * c3)
    q3 = math.atan2(s3, c3) - _BETA
    T03 = _chain((q1, q2, q3), 3)[3]
    R = Ta[:3, :3].tolist()
    # M = R03ᵀ R = R36 = Rz(q4) Ry(-q5) Rz(q6)
    M = [[T03[r] * R[0][c] + T03[4 + r] * R[1][c] + T03[8 + r] * R[2][c] for c in range(3)] for r in range(3)]
    s5_abs = math.hypot(M[0][2], M[1][2])
    if math.atan2(s5_abs, M[2][2]) < wrist_tol:
        if near is None:
            raise KinematicsError(
                f"PUMA 560 IK: within {_deg(wrist_tol)} of the wrist singularity (q5 ≈ 0): joints 4 and 6 are "
                "not unique; tilt the tool or pass q_near", "wrist_singularity")
        q4 = float(near[3])
        c4, s4 = math.cos(q4), math.sin(q4)
        # N = Rz(q4)ᵀ M ≈ Ry(-q5) Rz(q6): its rows 0 and 1, and row 2 = M's
        q5 = -math.atan2(c4 * M[0][2] + s4 * M[1][2], M[2][2])
        q6 = math.atan2(-s4 * M[0][0] + c4 * M[1][0], -s4 * M[0][1] + c4 * M[1][1])
    else:
        w = 1.0 if cfg.wrist == "flip" else -1.0  # the sign of sin q5
        q4 = math.atan2(-w * M[1][2], -w * M[0][2])
        q5 = math.atan2(w * s5_abs, M[2][2])
        q6 = math.atan2(-w * M[2][1], w * M[2][0])
    raw = (q1, q2, q3, q4, q5, q6)
    close = None if near is None else near.tolist()
    return np.array([_fit(j, raw[j], None if close is None else close[j], cfg) for j in range(6)])


def ikine_all(T: ArrayLike, q_near: ArrayLike | None = None, *, wrist_tol: float = math.radians(0.5),
              shoulder_tol: float = 0.005, elbow_tol: float = math.radians(0.5)
              ) -> list[tuple[Configuration, FloatArray]]:
    """Every distinct solution within the joint limits (up to 8), as (configuration_of(q), q), in rtb order.

    Same arguments as `ikine`. Raises `KinematicsError` when none exists: the reach or singularity error
    (those hold for every configuration), or one listing each configuration's joint-limit problem.
    """
    found: list[tuple[Configuration, FloatArray]] = []
    errors: list[KinematicsError] = []
    for cfg in CONFIGURATIONS:
        try:
            q = ikine(T, cfg, q_near, wrist_tol=wrist_tol, shoulder_tol=shoulder_tol, elbow_tol=elbow_tol)
        except KinematicsError as exc:
            if exc.kind != "joint_limit":
                raise
            errors.append(exc)
            continue
        if not any(np.allclose(q, other, rtol=0.0, atol=1e-12) for _, other in found):
            found.append((configuration_of(q), q))
    if not found:
        detail = "; ".join(str(e).removeprefix("PUMA 560 IK (").replace("): ", ": ", 1).split("; try")[0]
                           for e in errors)
        raise KinematicsError(f"PUMA 560 IK: no configuration fits the joint limits: {detail}", "joint_limit")
    return found
