"""Poses, rotations, wrench transforms and the differential transform Δ.

Units are SI throughout: metres, radians, newtons, newton-metres. A pose is a 4x4 homogeneous float64 array
``T_ab`` = the pose of frame b expressed in frame a (columns n, o, a of its rotation are b's axes seen from a,
its last column p is b's origin in a). A wrench is a (6,) array ordered (fx, fy, fz, tx, ty, tz), the order
the wrist sensor delivers (thesis appendix A, ``forceValues[0..5]``); a twist is ordered
(vx, vy, vz, wx, wy, wz).

Thesis references (Greiner, MIT; docs/thesis-numbers.md): eq. 4.1 (first-order Δ), eq. 5.1-5.3 (torque of a
contact force), eq. 6.1 (RCCL position equation), eq. 6.2/6.3 (the Jacobian force transform).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "adjoint",
    "delta_exact",
    "delta_first_order",
    "exp_so3",
    "inverse",
    "log_so3",
    "pose_error",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_angle",
    "rpy",
    "setpoint",
    "shift_wrench",
    "skew",
    "tilt",
    "transform",
    "wrench_jacobian",
    "wrench_transform",
    "wrench_via_jacobian",
]

# Below this angle (rad) the closed forms divide small by small; their Taylor series are exact to float64
# there (the first dropped term is ~θ⁶/5040 ≈ 2e-22 relative at θ = 1e-3).
_SMALL_ANGLE = 1e-3
# Above this angle (rad) log_so3 takes the axis from the symmetric part of R: sin θ is then so small that
# dividing the skew part by it would amplify rounding.
_NEAR_PI = math.pi - 1e-3


def _vec(x: ArrayLike, n: int, name: str) -> FloatArray:
    """``x`` as a float64 array of shape (n,), or ValueError naming the argument."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def _mat(x: ArrayLike, n: int, name: str) -> FloatArray:
    """``x`` as a float64 array of shape (n, n), or ValueError naming the argument."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {a.shape}")
    return a


def _vee(m: FloatArray) -> FloatArray:
    """The vector w with skew(w) = (m - mᵀ)/2 · 2, i.e. (m32 - m23, m13 - m31, m21 - m12)."""
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]], dtype=np.float64)


def skew(v: ArrayLike) -> FloatArray:
    """The 3x3 cross-product matrix of ``v``: ``skew(v) @ u == np.cross(v, u)`` (units of v)."""
    x, y, z = _vec(v, 3, "v")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=np.float64)


def transform(R: ArrayLike | None = None, p: ArrayLike | None = None) -> FloatArray:
    """The 4x4 pose with rotation ``R`` (3x3, default identity) and translation ``p`` (m, default zero)."""
    T = np.eye(4, dtype=np.float64)
    if R is not None:
        T[:3, :3] = _mat(R, 3, "R")
    if p is not None:
        T[:3, 3] = _vec(p, 3, "p")
    return T


def inverse(T: ArrayLike) -> FloatArray:
    """The inverse pose, in closed form [[Rᵀ, −Rᵀp], [0, 1]] (exact for rigid T, cheaper than a solve)."""
    T = _mat(T, 4, "T")
    out = np.eye(4, dtype=np.float64)
    Rt = T[:3, :3].T
    out[:3, :3] = Rt
    out[:3, 3] = -(Rt @ T[:3, 3])
    return out


def rot_x(a: float) -> FloatArray:
    """Rotation by ``a`` (rad) about the x axis."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=np.float64)


def rot_y(a: float) -> FloatArray:
    """Rotation by ``a`` (rad) about the y axis."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=np.float64)


def rot_z(a: float) -> FloatArray:
    """Rotation by ``a`` (rad) about the z axis."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float64)


def rpy(rx: float, ry: float, rz: float) -> FloatArray:
    """Fixed-axis roll-pitch-yaw (rad): rotate about x, then the fixed y, then the fixed z.

    Equals ``rot_z(rz) @ rot_y(ry) @ rot_x(rx)``.
    """
    return rot_z(rz) @ rot_y(ry) @ rot_x(rx)


def exp_so3(r: ArrayLike) -> FloatArray:
    """Rotation matrix of the rotation vector ``r`` (axis · angle, rad), by Rodrigues' formula.

    R = I + (sin θ/θ) K + ((1 − cos θ)/θ²) K², K = skew(r), θ = |r|. Both coefficients use their Taylor
    series below 1e-3 rad so that r → 0 gives I + K + K²/2 smoothly instead of 0/0.
    """
    x, y, z = _vec(r, 3, "r")
    t2 = x * x + y * y + z * z
    t = math.sqrt(t2)
    if t < _SMALL_ANGLE:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        a = math.sin(t) / t
        # 2 sin²(θ/2) instead of 1 − cos θ: no cancellation for moderate θ.
        b = 2.0 * math.sin(0.5 * t) ** 2 / t2
    # I + a K + b K², written out: this runs every control tick, and one array build beats five.
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array([[1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y],
                     [bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x],
                     [bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)]], dtype=np.float64)


def rotation_angle(R: ArrayLike) -> float:
    """The angle (rad, in [0, π]) of the rotation matrix ``R``.

    atan2(sin θ, cos θ) with sin θ from the skew part and cos θ from the trace: accurate at every angle,
    where arccos of the trace alone loses half the digits near 0 and π.
    """
    R = _mat(R, 3, "R")
    wx, wy, wz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return math.atan2(s, c)


def log_so3(R: ArrayLike) -> FloatArray:
    """Rotation vector (rad, |r| ≤ π) of the rotation matrix ``R``; the inverse of :func:`exp_so3`.

    Three regimes: near 0 a series for θ/sin θ; in the middle the closed form; near π the axis comes from the
    symmetric part (R + Rᵀ)/2 − cos θ·I = (1 − cos θ) u uᵀ, with its sign taken from the skew part. At θ = π
    exactly, r and −r are the same rotation and either may be returned.
    """
    R = _mat(R, 3, "R")
    w = _vee(R)  # = 2 sin θ · u
    theta = rotation_angle(R)
    if theta < _SMALL_ANGLE:
        t2 = theta * theta
        return 0.5 * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0) * w
    if theta < _NEAR_PI:
        return (theta / (2.0 * math.sin(theta))) * w
    c = math.cos(theta)
    B = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))  # the largest diagonal is ≥ (1 − cos θ)/3: a well-conditioned column
    u = B[:, k] / math.sqrt(B[k, k] * (1.0 - c))
    u /= np.linalg.norm(u)
    if float(u @ w) < 0.0:
        u = -u
    return theta * u


def delta_exact(p: ArrayLike, r: ArrayLike) -> FloatArray:
    """The differential transform Δ of accumulated translation ``p`` (m) and rotation vector ``r`` (rad).

    Rotation exp_so3(r), translation p: the exact transform that the thesis's eq. 4.1 approximates. It stays a
    proper rotation however large r grows, so repeated accommodation steps never shear the tool frame.
    """
    return transform(exp_so3(r), _vec(p, 3, "p"))


def delta_first_order(p: ArrayLike, r: ArrayLike) -> FloatArray:
    """Thesis eq. 4.1: Δ = I + δ with δ the differential transform of (p, r), second-order terms dropped.

    Eq. 4.1 as printed has zeros on the diagonal: that is δ, the differential part. The transform RCCL
    concatenates is I + δ, as the appendix code shows (it writes only the off-diagonal n, o, a entries of a
    transform that starts as the identity):

        [[1, −rz,  ry, px],
         [rz,  1, −rx, py],
         [−ry, rx,  1, pz],
         [0,   0,   0,  1]]

    Its 3x3 block is not orthonormal (error O(|r|²)); kept as the thesis's form and as a tested special case.
    """
    p = _vec(p, 3, "p")
    D = np.eye(4, dtype=np.float64)
    D[:3, :3] += skew(r)
    D[:3, 3] = p
    return D


def setpoint(T6_init: ArrayLike, E: ArrayLike, delta: ArrayLike) -> FloatArray:
    """Flange setpoint T6 from RCCL's position equation (thesis eq. 6.1).

    Eq. 6.1 is B·T6init·E·Δ = B·T6·E; B cancels, so T6 = T6init · E · Δ · E⁻¹. ``E`` is the flange → tool
    transform; Δ acts in the initial tool frame, so a rotation Δ turns the tool about its own origin.
    """
    T6_init = _mat(T6_init, 4, "T6_init")
    E = _mat(E, 4, "E")
    delta = _mat(delta, 4, "delta")
    return T6_init @ E @ delta @ inverse(E)


def adjoint(T: ArrayLike) -> FloatArray:
    """The 6x6 twist adjoint of ``T_ab`` for twists ordered (v, ω): [[R, skew(p) R], [0, R]].

    Maps a twist expressed in b (about b's origin) to the same twist expressed in a (about a's origin).
    """
    T = _mat(T, 4, "T")
    R, p = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6), dtype=np.float64)
    A[:3, :3] = R
    A[:3, 3:] = skew(p) @ R
    A[3:, 3:] = R
    return A


def wrench_transform(T_ab: ArrayLike, w_b: ArrayLike) -> FloatArray:
    """The wrench ``w_b`` (N, N·m; expressed in b, torque about b's origin) re-expressed in frame a.

    f_a = R f_b, t_a = R t_b + p × (R f_b), i.e. adjoint(inverse(T_ab))ᵀ @ w_b: the transform that keeps the
    power of a twist against the wrench the same in every frame.
    """
    T_ab = _mat(T_ab, 4, "T_ab")
    w_b = _vec(w_b, 6, "w_b")
    R, p = T_ab[:3, :3], T_ab[:3, 3]
    f_a = R @ w_b[:3]
    t_a = R @ w_b[3:] + np.cross(p, f_a)
    return np.concatenate([f_a, t_a])


def wrench_jacobian(T: ArrayLike) -> FloatArray:
    """The 6x6 matrix J of thesis eq. 6.3, built from n, o, a (the columns of T's rotation) and p (m).

        J = [[n  o  a    0 0 0],
             [p×n p×o p×a  n o a]]     (each entry a 3-vector column)  = [[R, 0], [skew(p) R, R]]

    Eq. 6.3 prints the (6, 1) entry as (p×a)_z; the pattern of the other rows says (p×n)_z, used here.
    In the project's (force, torque) order this J is itself the wrench map of T:
    J @ w_b == wrench_transform(T, w_b).
    """
    T = _mat(T, 4, "T")
    R, p = T[:3, :3], T[:3, 3]
    J = np.zeros((6, 6), dtype=np.float64)
    J[:3, :3] = R
    J[3:, :3] = skew(p) @ R  # columns p×n, p×o, p×a
    J[3:, 3:] = R
    return J


def eq62_literal(T: ArrayLike, Q: ArrayLike) -> FloatArray:
    """Eq. 6.2 taken literally with the printed J: solve(Jᵀ, Q).

    Jᵀ⁻¹ = [[R, skew(p) R], [0, R]] = adjoint(T): a twist map. Applied to a (force, torque) vector it adds
    p × torque to the force (m·N·m where N is due), so it is no wrench transform. Kept (not used by
    the controller) so the tests can pin this finding down.
    """
    F = np.linalg.solve(wrench_jacobian(T).T, _vec(Q, 6, "Q"))
    return np.asarray(F, dtype=np.float64)


def wrench_via_jacobian(T: ArrayLike, Q: ArrayLike) -> FloatArray:
    """Thesis eq. 6.2, F = (Jᵀ)⁻¹ Q, read the way that makes it a wrench transform.

    ``T`` = T_ab describes the interaction frame b in the measuring frame a; ``Q`` (N, N·m) is the measured
    wrench in a; the result F is the same wrench expressed in b, about b's origin. Equals
    ``wrench_transform(inverse(T), Q)``.

    Why not solve(Jᵀ, Q) with the printed J: that is adjoint(T) @ Q, dimensionally wrong (see eq62_literal).
    The printed matrix is the transpose of Paul's differential Jacobian (Paul writes n, o, a, p×n, ... as
    rows; eq. 6.3 has them as columns). With Paul's J = wrench_jacobian(T)ᵀ, eq. 6.2 reads
    F = solve(J_Paulᵀ, Q) = solve(wrench_jacobian(T), Q): the virtual-work dual of the twist map a → b.
    """
    F = np.linalg.solve(wrench_jacobian(T), _vec(Q, 6, "Q"))
    return np.asarray(F, dtype=np.float64)


def shift_wrench(w: ArrayLike, r: ArrayLike) -> FloatArray:
    """The wrench ``w`` (N, N·m) with its torque taken about point ``r`` (m) instead of the origin.

    Same axes: f' = f, t' = t − r × f. Used for torques about an identified contact point (frame Pc, oriented
    as S); the thesis's ROTATE_MODE code does this per component.
    """
    w = _vec(w, 6, "w")
    r = _vec(r, 3, "r")
    return np.concatenate([w[:3], w[3:] - np.cross(r, w[:3])])


def tilt(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """The angle (rad, in [0, π]) between the z axes of rotations ``R_a`` and ``R_b``.

    atan2(|za × zb|, za · zb) rather than arccos(za · zb): accurate for tiny tilts, where the tilt cone check
    lives.
    """
    ax, ay, az = _mat(R_a, 3, "R_a")[:, 2]
    bx, by, bz = _mat(R_b, 3, "R_b")[:, 2]
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


def pose_error(T_a: ArrayLike, T_b: ArrayLike) -> tuple[float, float]:
    """(distance between the origins in m, angle of the relative rotation Raᵀ Rb in rad) of two poses."""
    T_a = _mat(T_a, 4, "T_a")
    T_b = _mat(T_b, 4, "T_b")
    dist = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    return dist, rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])
