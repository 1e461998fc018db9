"""Gravity compensation of the payload on the wrist sensor, and its identification (thesis chapter 7).

The payload is everything the sensor carries: gripper, fingers, a held part. In the sensor frame, with R_s the
sensor's orientation in the base and g gravity in the base (m/s²), its weight reads

    f = m · R_sᵀ g,          t = c × f                                            (1)

(c: centre of mass in the sensor frame, m), and the sensor adds constant offsets f0 (N), t0 (N·m). The thesis
biased the sensor once (6.4.3), so the gravity wrench at the bias orientation vanished but every later
orientation change showed up as a false contact — the levelling drift of 6.5.4. Chapter 7 asks for exactly
this: the gravity wrench transformed to the sensor frame and subtracted.

Identification (`identify_payload`): (1) is linear in (m, m·c, f0, t0). For each static pose i, with
u_i = R_iᵀ g,

    f_i = m u_i + f0,        t_i = (m c) × u_i + t0 = −[u_i]× (m c) + t0          (2)

six equations, ten unknowns; three or more poses whose gravity directions spread in two directions determine
them by least squares. The mass and f0 are separated only by the change of u_i, so what matters is how far the
gravity direction swings in the sensor frame, not how many poses there are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from ftgrasp import spatial
from ftgrasp.errors import FtgraspError

if TYPE_CHECKING:
    from ftgrasp.profile import GravitySettings, PayloadSettings

Array = NDArray[np.float64]

__all__ = [
    "STANDARD_GRAVITY",
    "GravityCompensator",
    "IdentificationError",
    "Payload",
    "PayloadFit",
    "generate_poses",
    "gravity_wrench",
    "identify_payload",
    "load_payload",
    "save_payload",
]

#: Gravity in the base frame (m/s²): standard gravity along −Z.
STANDARD_GRAVITY = (0.0, 0.0, -9.80665)


class IdentificationError(FtgraspError):
    """The payload cannot be identified from the poses given: too few, or not spread enough.

    Examples: two poses; five poses that all tilt about the sensor's Y axis (the gravity direction never moves
    along Y, so the centre of mass along X is lost); poses that only rotate about the gravity direction. The
    message names the rotation to add.
    """

    exit_code = 1


def _vec3(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got {a.shape[0]}")
    return a


@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class Payload:
    """Mass (kg), centre of mass ``com`` (m, sensor frame), and the sensor's offsets (N, N·m, sensor frame)."""

    mass: float
    com: Array = field(default_factory=lambda: np.zeros(3))
    force_offset: Array = field(default_factory=lambda: np.zeros(3))
    torque_offset: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if not (self.mass >= 0 and math.isfinite(self.mass)):
            raise ValueError(f"payload mass must be a finite non-negative number (kg), got {self.mass}")
        for name in ("com", "force_offset", "torque_offset"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))

    @classmethod
    def from_settings(cls, settings: PayloadSettings) -> Payload:
        """The payload of a profile's ``payload:`` section (already SI)."""
        return cls(settings.mass, np.array(settings.com), np.array(settings.force_offset),
                   np.array(settings.torque_offset))


def gravity_wrench(payload: Payload, R_sensor: ArrayLike, g: ArrayLike = STANDARD_GRAVITY) -> Array:
    """The payload's weight as the sensor feels it, (6,) in the sensor frame (N, N·m): eq. (1).

    f = m·R_sᵀ g, t = c × f. ``R_sensor``: the sensor's orientation in the base (3×3); ``g`` in the base
    (m/s²). The offsets are not part of it.
    """
    R = np.asarray(R_sensor, dtype=np.float64)
    f = payload.mass * (R.T @ _vec3(g, "g"))
    return np.concatenate([f, np.cross(payload.com, f)])


class GravityCompensator:
    """The pipeline's gravity stage: subtracts the payload's weight for the current sensor orientation.

    Order matters. The pipeline subtracts the bias *before* it calls `compensate`, and a bias taken at rest at
    orientation R_bias already contains the offsets and the weight at R_bias: raw − bias = contact +
    w_g(R) − w_g(R_bias). So with a bias orientation set, `compensate` subtracts the *change* of the weight,

        w ← w − (w_g(R) − w_g(R_bias)),

    and neither the offsets nor any error in them matter (only m and c do). With ``R_bias=None`` (no bias
    taken: the pipeline's bias is zero) it subtracts the offsets and the whole weight, w ← w − f0/t0 −
    w_g(R); this relies on the offsets not having drifted since calibration. Call `rebias` with the sensor's
    orientation whenever the pipeline takes a new bias.

    ``compensate`` allocates nothing: w_g = M·(gᵀR) with M = m·[I; [c]×] precomputed; two `np.dot` into
    preallocated arrays, a subtract and an add: ~1.5 µs median on the development machine.
    """

    def __init__(self, payload: Payload, g: ArrayLike = STANDARD_GRAVITY, R_bias: ArrayLike | None = None) -> None:
        self.payload = payload
        self.g = _vec3(g, "g").copy()
        self._M = np.zeros((6, 3))
        self._M[:3] = payload.mass * np.eye(3)
        self._M[3:] = payload.mass * spatial.skew(payload.com)
        self._u = np.zeros(3)
        self._wg = np.zeros(6)
        self._d = np.zeros(6)  # added back after subtracting M·u: +w_g(R_bias), or −offsets
        self.R_bias: Array | None = None
        self.rebias(R_bias)

    @classmethod
    def from_settings(cls, payload: PayloadSettings, gravity: GravitySettings,
                      R_bias: ArrayLike | None = None) -> GravityCompensator | None:
        """The compensator a profile asks for, or None when ``gravity.compensate`` is off."""
        if not gravity.compensate:
            return None
        return cls(Payload.from_settings(payload), gravity.g, R_bias)

    @property
    def identified(self) -> bool:
        """Whether there is a payload to predict readings from: a non-zero mass (a profile's mass 0 is none)."""
        return self.payload.mass > 0.0

    def rebias(self, R_bias: ArrayLike | None) -> None:
        """Set the orientation (3×3, base) the pipeline's bias was taken at; None: no bias (see the class)."""
        if R_bias is None:
            self.R_bias = None
            self._d[:3] = -self.payload.force_offset
            self._d[3:] = -self.payload.torque_offset
        else:
            self.R_bias = np.array(R_bias, dtype=np.float64)
            self._d[:] = gravity_wrench(self.payload, self.R_bias, self.g)

    def compensate(self, w: Array, R_sensor: Array) -> None:
        """Subtract, in place, the payload's weight at orientation ``R_sensor`` (3×3, base) from ``w`` (6,)."""
        np.dot(self.g, R_sensor, out=self._u)  # gᵀR = (Rᵀg)ᵀ: gravity in the sensor frame
        np.dot(self._M, self._u, out=self._wg)
        np.subtract(w, self._wg, out=w)
        np.add(w, self._d, out=w)


# --- identification ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class PayloadFit:
    """The result of `identify_payload`.

    ``force_rms`` (N) and ``torque_rms`` (N·m): RMS residual per component, about the sensor's noise for a good
    fit. ``condition``: condition number of the column-scaled regressor (≈ 6 for 6 poses in a 30° cone; it
    grows as 1/tilt). ``mass_std`` (kg) and ``com_std`` (m, per axis): standard errors from the residuals.
    """

    mass: float
    com: Array
    force_offset: Array
    torque_offset: Array
    force_rms: float
    torque_rms: float
    condition: float
    n_poses: int
    mass_std: float
    com_std: Array

    @property
    def payload(self) -> Payload:
        return Payload(self.mass, self.com, self.force_offset, self.torque_offset)


_AXES = "XYZ"
_ROTATION_NAMES = ("roll", "pitch", "yaw")


def _axis_name(v: Array) -> tuple[str, str]:
    """("X", " (roll)") for a vector within 25° of a sensor axis, else ("the axis (a, b, c)", "")."""
    v = v / np.linalg.norm(v)
    k = int(np.argmax(np.abs(v)))
    v = v if v[k] > 0 else -v  # an axis of rotation has no sign worth showing
    if abs(v[k]) >= math.cos(math.radians(25.0)):
        return _AXES[k], f" ({_ROTATION_NAMES[k]})"
    return f"the axis ({v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f})", ""


def _across(mean: Array) -> str:
    """The two sensor axes most perpendicular to the gravity direction ``mean``: tilts about them move it."""
    k1, k2 = sorted(int(k) for k in np.argsort(np.abs(mean))[:2])
    return f"{_AXES[k1]} ({_ROTATION_NAMES[k1]}) and {_AXES[k2]} ({_ROTATION_NAMES[k2]})"


def _check_spread(u: Array, min_spread: float) -> Array:
    """Refuse pose sets whose gravity directions (rows of ``u``, sensor frame) do not spread in two directions.

    Rotating the sensor about an axis a moves the gravity direction ĝ along a × ĝ. Project the directions on
    the plane normal to their mean and take the two principal spreads (rad, RMS). If both are ~0 every pose
    sees gravity from the same side; if only one is, all poses rotate about one axis, ĝ moves along one line
    v, and the missing rotation is the one about v (it would move ĝ across that line). Returns the mean
    gravity direction.
    """
    d = u / np.linalg.norm(u, axis=1, keepdims=True)
    mean: Array = d.mean(axis=0)
    mean /= np.linalg.norm(mean)
    # An orthonormal basis (e1, e2) of the plane across the mean gravity direction.
    e1 = np.eye(3)[int(np.argmin(np.abs(mean)))]
    e1 = e1 - (e1 @ mean) * mean
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(mean, e1)], axis=1)  # 3×2
    t = d @ basis
    t -= t.mean(axis=0)
    lam, vec = np.linalg.eigh(t.T @ t / len(d))  # ascending
    big = basis @ vec[:, 1]
    small = np.cross(mean, big)
    s_big, s_small = math.sqrt(max(lam[1], 0.0)), math.sqrt(max(lam[0], 0.0))
    n = len(d)
    if s_big < min_spread:
        along, _ = _axis_name(mean)
        raise IdentificationError(
            f"all {n} poses see gravity from the same direction in the sensor frame (spread "
            f"{math.degrees(s_big):.2f}°, need {math.degrees(min_spread):.1f}°): rotating about {along}, along "
            f"gravity, does not help; add poses tilted about {_across(mean)}")
    if s_small < min_spread:
        about, _ = _axis_name(small)  # the tilts' common axis: ĝ moves along `big` = small × ĝ
        missing, label = _axis_name(big)
        where = f"the sensor's {about} axis" if len(about) == 1 else f"{about} of the sensor frame"
        along = about if len(about) == 1 else "it"
        raise IdentificationError(
            f"all {n} poses tilt about {where} only (the gravity direction never moves along {along}: spread "
            f"{math.degrees(s_small):.2f}°, need {math.degrees(min_spread):.1f}°); add a pose tilted about "
            f"{missing}{label}")
    return mean


def _regressor(u: Array) -> Array:
    """The (6N × 10) matrix of eq. (2) for unknowns (m, m·c, f0, t0)."""
    n = len(u)
    A = np.zeros((n, 6, 10))
    A[:, :3, 0] = u
    A[:, :3, 4:7] = np.eye(3)
    A[:, 3:, 7:10] = np.eye(3)
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    # −[u]× ; (m c) × u = −u × (m c)
    A[:, 3, 2], A[:, 3, 3] = z, -y
    A[:, 4, 1], A[:, 4, 3] = -z, x
    A[:, 5, 1], A[:, 5, 2] = y, -x
    return A.reshape(6 * n, 10)


def identify_payload(R_list: ArrayLike, wrenches: ArrayLike, g: ArrayLike = STANDARD_GRAVITY, *,
                     min_spread: float = math.radians(3.0), max_condition: float = 1e3) -> PayloadFit:
    """Mass, centre of mass and sensor offsets from static readings at several orientations: eq. (2).

    ``R_list``: N×3×3 sensor orientations in the base; ``wrenches``: N×6 readings (N, N·m, sensor frame), each
    the average of many samples at rest (raw or biased: a constant bias goes into the offsets); ``g``: gravity
    in the base (m/s²).

    Linear least squares in (m, m·c, f0, t0); the force and torque rows are decoupled, so weighting them
    changes nothing. Raises `IdentificationError` for fewer than 3 poses, for gravity directions whose spread
    in the sensor frame is below ``min_spread`` (rad, RMS) in either direction across gravity — the message
    says which tilt to add — and for a column-scaled regressor condition number above ``max_condition``.

    Accuracy: with 6 poses from ``generate_poses(6, 30°)`` the standard errors are σ_m ≈ 0.092·σ_f kg/N and
    σ_(m·c) ≈ 0.13·σ_t kg·m/(N·m) per axis, σ_f, σ_t the noise of each (averaged) reading; they grow as
    1/tilt for smaller cones.
    """
    R = np.asarray(R_list, dtype=np.float64)
    W = np.asarray(wrenches, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R_list must be N×3×3, got shape {R.shape}")
    if W.shape != (len(R), 6):
        raise ValueError(f"wrenches must be N×6 with N = {len(R)} poses, got shape {W.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(W))):
        raise ValueError("R_list and wrenches must be finite")
    n = len(R)
    if n < 3:
        raise IdentificationError(f"need at least 3 poses to identify the payload, got {n}; use generate_poses")
    u = np.einsum("nji,j->ni", R, _vec3(g, "g"))  # R_iᵀ g
    mean = _check_spread(u, min_spread)
    A = _regressor(u)
    b = W.reshape(-1)
    scale = np.linalg.norm(A, axis=0)
    As = A / scale
    sv = np.linalg.svd(As, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if condition > max_condition:
        raise IdentificationError(
            f"the poses do not determine the payload (condition number {condition:.3g}, limit "
            f"{max_condition:.3g}); tilt further about {_across(mean)}")
    theta = np.linalg.lstsq(As, b, rcond=None)[0] / scale
    r = (b - A @ theta).reshape(n, 6)
    rss_f, rss_t = float(np.sum(r[:, :3] ** 2)), float(np.sum(r[:, 3:] ** 2))
    # Standard errors per block: the force rows see (m, f0), the torque rows (m·c, t0).
    rows = A.reshape(n, 6, 10)
    Af, At = rows[:, :3][:, :, [0, 4, 5, 6]].reshape(-1, 4), rows[:, 3:][:, :, [1, 2, 3, 7, 8, 9]].reshape(-1, 6)
    cov_f = np.linalg.inv(Af.T @ Af) * rss_f / max(3 * n - 4, 1)
    cov_t = np.linalg.inv(At.T @ At)[:3, :3] * rss_t / max(3 * n - 6, 1)
    m, mc = float(theta[0]), theta[1:4]
    var_m = float(cov_f[0, 0])
    if m <= 3.0 * math.sqrt(max(var_m, 0.0)):
        raise IdentificationError(
            f"the fitted mass {m:.4g} kg is not above its noise ({math.sqrt(max(var_m, 0.0)):.2g} kg): nothing on "
            "the sensor, or g has the wrong sign (gravity points down: g = (0, 0, -9.81) m/s² in the base)")
    com = mc / m
    # Delta method for c = (m·c)/m; m and m·c come from separate rows, so they are uncorrelated.
    com_var = (np.diag(cov_t) + com**2 * var_m) / (m * m)
    return PayloadFit(mass=m, com=com, force_offset=theta[4:7].copy(), torque_offset=theta[7:10].copy(),
                      force_rms=math.sqrt(rss_f / (3 * n)), torque_rms=math.sqrt(rss_t / (3 * n)),
                      condition=condition, n_poses=n, mass_std=math.sqrt(max(var_m, 0.0)),
                      com_std=np.sqrt(np.maximum(com_var, 0.0)))


def generate_poses(n: int, cone_rad: float, base_R: ArrayLike | None = None,
                   g: ArrayLike = STANDARD_GRAVITY) -> Array:
    """``n`` orientations (n×3×3, base) for payload calibration, all within ``cone_rad`` of ``base_R``.

    ``base_R``: the start orientation of the sensor (or of any frame fixed to it, e.g. the tool); the result
    is that frame's orientations. Pose 0 is the start; the others are base_R · exp(θ·a) with a unit axis a in
    the plane normal to gravity (seen from the start frame) and θ ≤ cone_rad, so every axis fixed to the tool
    tilts by at most cone_rad. Axes: first the two across gravity that are nearest the frame's own axes, both
    ways (for a tool pointing down: roll ±X, pitch ±Y), then the diagonals; beyond 9 poses further rings at
    smaller angles, turned by 22.5°. With the tool horizontal the axes include the tool's own Z, so rotations
    about the tool Z are used exactly when they move gravity. Rotations about the gravity direction are never
    generated: they leave the reading unchanged.
    """
    if n < 3:
        raise ValueError(f"payload calibration needs at least 3 poses, got {n}")
    if not (0 < cone_rad <= math.pi / 2):
        raise ValueError(f"cone must be in (0, 90°], got {math.degrees(cone_rad):.3g}°")
    R0 = np.eye(3) if base_R is None else np.asarray(base_R, dtype=np.float64)
    gh = R0.T @ _vec3(g, "g")
    gh /= np.linalg.norm(gh)
    k = int(np.argmin(np.abs(gh)))  # the frame axis most perpendicular to gravity
    e1 = np.eye(3)[k] - gh[k] * gh
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(gh, e1)  # tool down (ĝ = −Z): e1 = X, e2 = −Y
    out = [R0.copy()]
    azimuths = (0, 90, 180, 270, 45, 225, 135, 315)
    rings = math.ceil((n - 1) / len(azimuths))
    for ring in range(rings):
        angle = cone_rad * (rings - ring) / rings
        for az in azimuths:
            if len(out) == n:
                break
            a = math.radians(az + 22.5 * (ring % 2))
            out.append(R0 @ spatial.exp_so3(angle * (math.cos(a) * e1 + math.sin(a) * e2)))
    return np.array(out)


# --- the payload file --------------------------------------------------------------------------------------
def _q(value: float, unit: str, scale: float = 1.0) -> str:
    return f"{value * scale:.6g} {unit}"


def save_payload(path: str | Path, fit: PayloadFit | Payload) -> Path:
    """Write a payload file that a profile loads with ``payload: {file: PATH}``.

    Keys ``mass``, ``com``, ``force_offset``, ``torque_offset`` as quantity strings ("1.2345 kg",
    "[12.3 mm, ...]"), six significant digits (well below any fit's standard error), and for a `PayloadFit` a
    ``fit:`` block with the residuals, condition number and standard errors (the profile loader ignores it).
    """
    payload = fit.payload if isinstance(fit, PayloadFit) else fit
    data: dict[str, object] = {
        "mass": _q(payload.mass, "kg"),
        "com": [_q(float(c), "mm", 1e3) for c in payload.com],
        "force_offset": [_q(float(f), "N") for f in payload.force_offset],
        "torque_offset": [_q(float(t), "N*m") for t in payload.torque_offset],
    }
    if isinstance(fit, PayloadFit):
        data["fit"] = {
            "poses": fit.n_poses,
            "force_rms": _q(fit.force_rms, "N"),
            "torque_rms": _q(fit.torque_rms, "N*m"),
            "condition": float(f"{fit.condition:.4g}"),
            "mass_std": _q(fit.mass_std, "kg"),
            "com_std": [_q(float(s), "mm", 1e3) for s in fit.com_std],
        }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = "# payload on the wrist sensor (sensor frame), written by ftgrasp calibrate\n"
    body = yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None)
    out.write_text(text + body, encoding="utf-8")
    return out


def load_payload(path: str | Path) -> Payload:
    """Read a payload file written by `save_payload` (the ``fit:`` block is ignored)."""
    from pydantic import ValidationError

    from ftgrasp.errors import ProfileError
    from ftgrasp.profile import PayloadSettings, format_validation_error, read_limited, safe_load

    try:  # as a profile is read: a regular file, bounded, the loader's budget, no key given twice
        data = safe_load(read_limited(Path(path), "payload"), str(path), kind="payload") or {}
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: cannot read the payload file ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a payload file must be a mapping of mass, com, force_offset, torque_offset")
    data.pop("fit", None)
    try:
        return Payload.from_settings(PayloadSettings.model_validate(data))
    except ValidationError as exc:
        raise ProfileError(format_validation_error(str(path), exc, model=PayloadSettings)) from None
