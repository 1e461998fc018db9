"""Contact-point identification from wrist force/torque data (thesis 5.3.1, 6.5.3; Bicchi, Salisbury & Brock).

All wrenches here are the force *on the tool* and the torque about the origin of the tool frame S, expressed in
S (the pipeline's ``tool`` wrench), N and N·m; points are in S, m. A point force f at p gives t = p × f
(thesis eq. 5.1).

Three levels:

- `planar_contact`: the thesis's eq. 5.2/5.3 for the flat face z = 0 of S, p = (−t_y/f_z, t_x/f_z, 0), from
  one reading.
- `axis_contact`: the general form (Bicchi, Salisbury & Brock, "Contact sensing from force measurements",
  IJRR 12(3), 1993). A wrench is a force along its central axis c(λ) = (f × t)/|f|² + λ f plus a couple
  h·f of pitch h = (f·t)/|f|²; a single point force has h = 0 and lies on that axis, so the contact is where the
  axis meets the tool's surface — a plane, sphere or cylinder — at the root where the force pushes *into* the
  surface (f · outward normal < 0). On the plane it equals `planar_contact`.
- `estimate_contact`: least squares over many static samples, Σ|t_i − p × f_i|² minimised over p on the surface,
  with its uncertainty and the checks below. This is what levelling should use; raw or filtered samples both
  work (the uncertainty allows for the correlation a filter puts between samples).

What the wrench can and cannot tell (the thesis: "the readings for a line or a plane contact will be
ambiguous"). A wrench is six numbers; a point force on a known surface uses five (three force, two for the
point), leaving one check:

- CAN detect a couple about the force axis (non-zero pitch): a single point force never has one, so a line or
  patch contact being twisted (friction moments across the contact), or a soft finger's torsional friction,
  shows up as t·f ≠ 0 beyond the noise → rejected, ``reason`` "couple".
- CAN detect, over many samples, a centre of pressure that moves (a line contact rocking, the load shifting
  along it, the tool sliding): the samples do not fit one point → rejected, ``reason`` "moves". Only movement
  slow compared with ``noise_lag`` samples is told apart from noise.
- CAN detect a point outside the face (``Plane.extent``): a contact at the edge or on another part of the tool.
- CANNOT detect a line or area contact with only normal pressure (or friction that makes no couple) and a
  steady load: its net wrench is exactly that of one point force at the centre of pressure, so it is accepted
  and the point returned is that centre. Rotating about it (levelling) then rocks the tool on the line; the
  torque threshold of rotational accommodation, not this check, has to stop that.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from ftgrasp.profile import SurfaceSettings

Array = NDArray[np.float64]

__all__ = [
    "ContactEstimate",
    "ContactKind",
    "Cylinder",
    "Plane",
    "Sphere",
    "Surface",
    "axis_contact",
    "estimate_contact",
    "planar_contact",
    "surface_from_settings",
    "wrench_axis",
]


def _vec3(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {np.asarray(x).tolist()}")
    return a


def _unit(x: ArrayLike, name: str) -> Array:
    a = _vec3(x, name)
    n = float(np.linalg.norm(a))
    if n == 0.0:
        raise ValueError(f"{name} must not be zero")
    return a / n


def _tangent_basis(n: Array) -> Array:
    """A 3×2 orthonormal basis of the plane normal to the unit vector ``n``."""
    e = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = e - (e @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)], axis=1)


# --- surfaces ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class Plane:
    """The tool's flat face: ``point`` on it (m), outward unit ``normal`` (out of the tool, towards what it
    touches), and optionally its ``extent``: the radius (m) about ``point`` that the face covers.

    The default is the thesis's frame S: the face z = 0 facing +z, the approach direction.
    """

    point: Array = field(default_factory=lambda: np.zeros(3))
    normal: Array = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    extent: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vec3(self.point, "plane point"))
        object.__setattr__(self, "normal", _unit(self.normal, "plane normal"))

    def normal_at(self, p: Array) -> Array:
        return self.normal

    def project(self, x: Array) -> Array:
        result: Array = x - ((x - self.point) @ self.normal) * self.normal
        return result

    def roots(self, c0: Array, f: Array) -> list[float]:
        """λ where c0 + λ f meets the surface, ascending."""
        fn = float(f @ self.normal)
        return [] if fn == 0.0 else [float((self.point - c0) @ self.normal) / fn]

    def outside(self, p: Array) -> str:
        """Why ``p`` (on the surface) is off the face, or "" when it is on it."""
        if self.extent is None:
            return ""
        r = float(np.linalg.norm(p - self.point))
        if r <= self.extent:
            return ""
        return f"{r * 1e3:.1f} mm from the face centre, the face reaches {self.extent * 1e3:.1f} mm"


@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class Sphere:
    """A spherical tool surface (a ball tip): ``center`` (m), ``radius`` (m); the outward normal is radial."""

    center: Array
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "sphere center"))
        if not self.radius > 0:
            raise ValueError(f"sphere radius must be positive (m), got {self.radius}")

    def normal_at(self, p: Array) -> Array:
        d = p - self.center
        result: Array = d / np.linalg.norm(d)
        return result

    def project(self, x: Array) -> Array:
        d = x - self.center
        n = float(np.linalg.norm(d))
        result: Array = self.center + self.radius * (d / n if n > 0 else np.array([0.0, 0.0, 1.0]))
        return result

    def roots(self, c0: Array, f: Array) -> list[float]:
        d = c0 - self.center
        a, b, c = float(f @ f), 2.0 * float(f @ d), float(d @ d) - self.radius**2
        return _quadratic(a, b, c)

    def outside(self, p: Array) -> str:
        return ""


@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class Cylinder:
    """A cylindrical tool surface (a finger's round edge, a peg): a ``point`` on its axis (m), the axis
    direction ``axis``, ``radius`` (m), and optionally ``half_length`` (m): how far along the axis from
    ``point`` it reaches. The outward normal is radial."""

    point: Array
    axis: Array
    radius: float
    half_length: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vec3(self.point, "cylinder point"))
        object.__setattr__(self, "axis", _unit(self.axis, "cylinder axis"))
        if not self.radius > 0:
            raise ValueError(f"cylinder radius must be positive (m), got {self.radius}")

    def _radial(self, x: Array) -> Array:
        d = x - self.point
        result: Array = d - (d @ self.axis) * self.axis
        return result

    def normal_at(self, p: Array) -> Array:
        r = self._radial(p)
        result: Array = r / np.linalg.norm(r)
        return result

    def project(self, x: Array) -> Array:
        r = self._radial(x)
        n = float(np.linalg.norm(r))
        if n == 0.0:
            r, n = _tangent_basis(self.axis)[:, 0], 1.0
        result: Array = x - r + self.radius * r / n
        return result

    def roots(self, c0: Array, f: Array) -> list[float]:
        w0 = self._radial(c0)
        fp = f - (f @ self.axis) * self.axis
        return _quadratic(float(fp @ fp), 2.0 * float(fp @ w0), float(w0 @ w0) - self.radius**2)

    def outside(self, p: Array) -> str:
        if self.half_length is None:
            return ""
        s = float((p - self.point) @ self.axis)
        if abs(s) <= self.half_length:
            return ""
        return f"{abs(s) * 1e3:.1f} mm along the cylinder axis, it reaches {self.half_length * 1e3:.1f} mm"


Surface = Plane | Sphere | Cylinder


def _quadratic(a: float, b: float, c: float) -> list[float]:
    """Real roots of a λ² + b λ + c, ascending (no roots for a ≈ 0: the line runs along the surface)."""
    if a <= 0.0:
        return []
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return []
    s = math.sqrt(disc)
    q = -0.5 * (b + math.copysign(s, b))  # the stable form: no cancellation between b and s
    r1 = q / a
    r2 = c / q if q != 0.0 else r1
    return sorted([r1, r2])


def surface_from_settings(settings: SurfaceSettings) -> Surface:
    """The surface of a profile's ``tool.surface``: plane (``center`` = a point on it, ``axis`` = outward normal,
    ``radius`` = face extent, 0 for unbounded), sphere (``center``, ``radius``) or cylinder (``center`` = a point
    on the axis, ``axis``, ``radius``)."""
    if settings.shape == "plane":
        return Plane(np.array(settings.center), np.array(settings.axis), settings.radius or None)
    if settings.shape == "sphere":
        return Sphere(np.array(settings.center), settings.radius)
    return Cylinder(np.array(settings.center), np.array(settings.axis), settings.radius)


# --- single readings ---------------------------------------------------------------------------------------
def planar_contact(w: ArrayLike) -> Array:
    """Thesis eq. 5.2/5.3: the contact point (m) on the face z = 0 of S from one wrench (N, N·m).

    From t = p × f with p = (p_x, p_y, 0): t_x = p_y f_z and t_y = −p_x f_z, so

        p_x = −t_y / f_z,      p_y = t_x / f_z

    (the appendix code's ``x = -(Ty * 4) / Fz``; eq. 5.3 as printed has lost the sign). Uses only f_z, t_x and
    t_y, so a couple about the normal does not disturb it. Raises ValueError for f_z = 0.
    """
    fz, tx, ty = float(np.asarray(w)[2]), float(np.asarray(w)[3]), float(np.asarray(w)[4])
    if fz == 0.0 or not math.isfinite(fz):
        raise ValueError("planar_contact needs a force along the face normal (f_z = 0)")
    return np.array([-ty / fz, tx / fz, 0.0])


def wrench_axis(w: ArrayLike) -> tuple[Array, Array, float]:
    """(c0, f, h): the wrench's central axis c(λ) = c0 + λ f with c0 = (f × t)/|f|² its point nearest the origin
    (m), and its pitch h = (f·t)/|f|² (m; 0 for a single point force). Raises ValueError for f = 0."""
    a = np.asarray(w, dtype=np.float64)
    f, t = a[:3], a[3:]
    f2 = float(f @ f)
    if f2 == 0.0:
        raise ValueError("a wrench with zero force has no axis")
    return np.cross(f, t) / f2, f.copy(), float(f @ t) / f2


def _pushing_root(surface: Surface, c0: Array, f: Array) -> Array | None:
    """The point where the axis meets ``surface`` with f pushing into it (f · n < 0), or None."""
    for lam in surface.roots(c0, f):  # ascending: along +f the line enters a convex surface first
        p = c0 + lam * f
        if float(f @ surface.normal_at(p)) < 0.0:
            return p
    return None


def axis_contact(w: ArrayLike, surface: Surface) -> Array | None:
    """The general form: where the wrench axis meets the tool surface with the force pushing into it (m, S).

    None when the axis misses the surface or meets it only where the force would pull. The wrench's pitch is
    ignored (use `estimate_contact` to check it).
    """
    c0, f, _ = wrench_axis(w)
    return _pushing_root(surface, c0, f)


# --- many samples ------------------------------------------------------------------------------------------
class ContactKind(enum.Enum):
    """What the samples say the contact is; the value is the word that starts `ContactEstimate.reason`.

    A point fits the torques (``POINT``). A line or area contact cannot give a point (5.3.1); it shows as a couple
    about the force axis (``LINE_COUPLE``: friction twisting the edge) or as a centre of pressure that moved while
    the load settled (``LINE_MOVES``); either way the fitted point is its centre of pressure. The others are
    refusals with no usable point: the force too small (``TOO_SMALL``), pulling away (``PULLS``), its axis missing
    the surface (``MISSES``), leaning outside the surface's friction cone (``LEANS``: the contact is elsewhere),
    the point off the face (``OUTSIDE``). Whether a line contact is in fact the whole
    face (a plane contact) is for the caller to judge from the torque it leaves.
    """

    POINT = "point"
    LINE_COUPLE = "couple"
    LINE_MOVES = "moves"
    TOO_SMALL = "too small"
    PULLS = "pulls"
    MISSES = "misses"
    LEANS = "leans"
    OUTSIDE = "outside"

    @property
    def line(self) -> bool:
        """A line (or area) contact: its centre of pressure is the point, not a point contact."""
        return self in (ContactKind.LINE_COUPLE, ContactKind.LINE_MOVES)


@dataclass(frozen=True, eq=False)  # array fields: compare values explicitly
class ContactEstimate:
    """The contact point from many static samples.

    ``point`` (3,) m in S (NaN when no point could be formed); ``covariance`` (3×3, m², in the surface's
    tangent plane): the repeatability of the fit, from its residuals. Uncertainties, mm, RMS radial (over the
    tangent plane's two axes; a 2-D error is within 3 of them with ≥ 99 % probability for a Gaussian one):

    - ``repeatability_mm``: √trace(covariance), what the noise of the samples leaves: another hold on the same
      contact lands within it. It says nothing about whether the one-point-force model holds.
    - ``model_mm``: the model-consistency term, √(``spread_mm``² + ``couple_mm``²): ``spread_mm`` is the spread of
      the points fitted to consecutive sub-windows of the samples (their standard deviation: a centre of
      pressure that drifts within the "moves" threshold, or a settling load, was at none of them for the whole
      hold); ``couple_mm`` is √2·|couple| /
      normal force, the shift in the tangent plane that an unmodelled couple as large as the one seen about the
      force axis would cause across it (a couple across the force is indistinguishable from a moved point, so
      the visible component stands in for the invisible two: friction couples of a patch contact, a sensor
      torque offset that also twists). The couple term counts only its excess over the couple's standard
      error; the spread is kept whole, so under noise alone it is about √`SUBWINDOWS` = 2 × the repeatability
      and ``std_mm`` about √5 ≈ 2.2 × it (conservative: a drift of that size could not be told from noise).
    - ``std_mm``: the accuracy to report, √(``repeatability_mm``² + ``model_mm``²). A systematic torque error
      of the sensor that has no component along the force (a bias or calibration error across it) shifts the
      point by |error| / normal force and shows in none of these: no wrench-only check can see it.

    ``residual``: RMS torque
    residual of the point fit per component (N·m); ``ok``/``reason``: accepted, or why not, for people;
    ``kind``: what the contact is (`ContactKind`), for code to branch on; ``normal_force``: the mean force pressing
    into the surface (N); ``couple``: the mean torque about the force axis (N·m, 0 for a point force);
    ``checked``: whether the couple and movement checks ran (they need a noise level: given, or enough samples
    to estimate it).
    """

    point: Array
    covariance: Array
    std_mm: float
    n_samples: int
    residual: float
    ok: bool
    reason: str
    kind: ContactKind = ContactKind.POINT
    normal_force: float = math.nan
    couple: float = math.nan
    checked: bool = False
    repeatability_mm: float = math.nan
    model_mm: float = math.nan
    spread_mm: float = math.nan
    couple_mm: float = math.nan


#: Consecutive sub-windows the samples are split into for the spread term (``spread_mm``), when there are at least
#: `SUBWINDOW_MIN` samples in each.
SUBWINDOWS = 4
SUBWINDOW_MIN = 3


def _rejected(kind: ContactKind, reason: str, n: int, point: Array | None = None, **extra: float) -> ContactEstimate:
    nan3 = np.full(3, math.nan)
    return ContactEstimate(point=nan3 if point is None else point, covariance=np.full((3, 3), math.nan),
                           std_mm=math.nan, n_samples=n, residual=math.nan, ok=False, reason=reason, kind=kind,
                           normal_force=extra.get("normal_force", math.nan), couple=extra.get("couple", math.nan))


def _lag_sigma(x: Array, lag: int) -> float:
    """Noise std per component of the series ``x`` (N×k) from differences ``lag`` samples apart.

    Var(x_{i+L} − x_i) = 2σ² for noise uncorrelated over L samples; slow drift barely enters.
    """
    d = x[lag:] - x[:-lag]
    return math.sqrt(float(np.mean(d * d)) / 2.0)


def _inflation(x: Array, lag: int) -> float:
    """Variance inflation 1 + 2 Σ_{k≤lag} ρ_k of a mean over the samples (rows of ``x``, N×k) versus N
    independent ones; ρ_k is pooled over the columns, each scaled to unit variance.

    A filter correlates successive samples (a window of 4: ρ = 0.75, 0.5, 0.25, inflation 4), so N filtered
    samples carry about N/inflation samples' worth of information. Clipped to [1, 2·lag + 1].
    """
    d = x - x.mean(axis=0)
    var = np.sum(d * d, axis=0)
    live = var > 0
    if len(d) < 2 * lag + 4 or not np.any(live):
        return 1.0
    d = d[:, live] / np.sqrt(var[live])
    rho = sum(float(np.sum(d[k:] * d[:-k])) / d.shape[1] for k in range(1, lag + 1))
    return float(min(max(1.0 + 2.0 * rho, 1.0), 2.0 * lag + 1.0))


def estimate_contact(wrenches: ArrayLike, surface: Surface | None = None, *, min_force: float = 5.0,
                     noise: tuple[float, float] | None = None, k_sigma: float = 5.0,
                     min_couple: float = 0.02, residual_ratio: float = 2.0, noise_lag: int = 5,
                     max_friction: float | None = None) -> ContactEstimate:
    """The contact point on ``surface`` (default: the face z = 0 of S) from N static samples (N×6, time order).

    Fit: minimise Σ|t_i − p × f_i|² over p on the surface — linear for the plane (p = q + B s, s ∈ R²: the
    stacked eq. 5.1 with p's normal component fixed), Gauss-Newton in the tangent plane otherwise, started at
    the wrench axis's pushing root. Covariance: σ̂²(BᵀMB)⁻¹, M = Σ[f_i]×ᵀ[f_i]×, σ̂² the residual variance
    times the variance inflation of correlated samples (1 + 2Σρ_k over ``noise_lag`` lags).

    Rejected (``ok`` False), in this order, when
      - the mean force pressing into the surface is below ``min_force`` (N) — "too small", or "pulls" when it
        pulls away;
      - the wrench axis misses the surface — "misses";
      - (``max_friction`` given) the force leans further from the surface's normal than friction allows a force
        on the surface to lean, |f_t| > ``max_friction`` · f_n — "leans": the contact is not on the surface (a
        finger's flank, the side of an edge), and the point where the force's line meets it means nothing;
      - the point lies off the face extent — "outside";
      - the mean couple about the force axis exceeds both ``k_sigma`` standard errors and ``min_couple`` (N·m)
        — "couple". The floor (about two of the thesis's torque units) leaves alone couples too small to matter:
        a couple along the force barely moves the fitted point;
      - the residual across the force exceeds ``residual_ratio`` × the noise — "moves".
    ``noise`` = (σ_f N, σ_t N·m) of one raw sensor sample; without it the noise is estimated from the samples,
    from differences ``noise_lag`` samples apart (2·noise_lag + 4 samples needed, 14 by default; ``noise_lag``
    must be at least the length over which a filter correlates the samples: 4 for the window average, about
    ln(0.01)/ln(1 − α) for a low-pass); without either, the couple and movement checks are skipped. See the
    module docstring for what these checks can and cannot detect.
    """
    W = np.asarray(wrenches, dtype=np.float64).reshape(-1, 6)
    if not np.all(np.isfinite(W)):
        raise ValueError("estimate_contact: the samples contain NaN or inf")
    surf = Plane() if surface is None else surface
    n = len(W)
    if n == 0:
        raise ValueError("estimate_contact needs at least one sample")
    F, T = W[:, :3], W[:, 3:]
    f_mean, t_mean = F.mean(axis=0), T.mean(axis=0)
    f_norm = float(np.linalg.norm(f_mean))
    if f_norm < min_force:
        return _rejected(ContactKind.TOO_SMALL,
                         f"too small: contact force {f_norm:.3g} N, below min_force {min_force:.3g} N", n,
                         normal_force=f_norm)
    c0, _, _ = wrench_axis(np.concatenate([f_mean, t_mean]))
    p = _pushing_root(surf, c0, f_mean)
    if p is None:
        roots = surf.roots(c0, f_mean)
        if roots:
            return _rejected(ContactKind.PULLS,
                             "pulls: the force pulls the tool away from the surface where its axis meets it "
                             "(no contact, or the wrench sign is wrong: it must be the force on the tool)", n)
        return _rejected(ContactKind.MISSES, f"misses: {_miss(surf, c0, f_mean)}", n)
    normal = surf.normal_at(p)
    f_n = -float(f_mean @ normal)
    if f_n < min_force:
        return _rejected(ContactKind.TOO_SMALL,
                         f"too small: normal force {f_n:.3g} N, below min_force {min_force:.3g} N", n, p,
                         normal_force=f_n)
    f_t = float(np.linalg.norm(f_mean + f_n * normal))  # the force's part along the surface
    if max_friction is not None and f_t > max_friction * f_n:
        lean = math.degrees(math.atan2(f_t, f_n))
        return _rejected(ContactKind.LEANS,
                         f"leans: the force leans {lean:.1f} deg from the surface's normal, beyond the friction "
                         f"cone of a contact on it ({math.degrees(math.atan(max_friction)):.1f} deg, max_friction "
                         f"{max_friction:g}): the tool touches elsewhere (a finger's flank, an edge side-on)", n,
                         p, normal_force=f_n)

    # Least squares on the surface: J(p) = pᵀMp − 2bᵀp + const with t_i = −[f_i]× p.
    M, b = _normal_equations(F, T)
    for _ in range(50):
        B = _tangent_basis(surf.normal_at(p))
        step = B @ np.linalg.solve(B.T @ M @ B, B.T @ (b - M @ p))
        p = surf.project(p + step)
        if float(np.linalg.norm(step)) < 1e-13:
            break
    B = _tangent_basis(surf.normal_at(p))
    r = T - np.cross(p, F)  # residual torques, N×3
    fhat = F / np.maximum(np.linalg.norm(F, axis=1, keepdims=True), 1e-300)
    c = np.einsum("ij,ij->i", r, fhat)  # couple about each sample's force axis (= t_i·f̂_i: p drops out)
    r_perp = r - c[:, None] * fhat
    dof = max(3 * n - 2, 1)
    inflation = _inflation(r, noise_lag)
    sigma2 = float(np.sum(r * r)) / dof * inflation
    cov = B @ np.linalg.inv(B.T @ M @ B) @ B.T * sigma2
    residual = math.sqrt(float(np.sum(r * r)) / (3 * n))
    couple = float(c.mean())
    base = {"normal_force": f_n, "couple": couple}

    repeatability_mm = math.sqrt(max(float(np.trace(cov)), 0.0)) * 1e3
    # The couple term counts only what the noise does not explain (the mean couple's standard error: σ̂ per
    # component, inflated for correlation, over √N). The spread is kept whole: from four sub-windows its noise
    # share (√4 × the repeatability) cannot be told from a drift of the same size.
    spread_mm = _spread(F, T, p, B) * 1e3
    se_couple = math.sqrt(sigma2 / n)
    couple_mm = math.sqrt(2.0 * max(0.0, couple * couple - se_couple * se_couple)) / f_n * 1e3
    model_mm = math.hypot(spread_mm, couple_mm)
    std_mm = math.hypot(repeatability_mm, model_mm)

    def result(ok: bool, reason: str, checked: bool, kind: ContactKind = ContactKind.POINT) -> ContactEstimate:
        return ContactEstimate(point=p, covariance=cov, std_mm=std_mm, n_samples=n, residual=residual, ok=ok,
                               reason=reason, kind=kind, checked=checked, repeatability_mm=repeatability_mm,
                               model_mm=model_mm, spread_mm=spread_mm, couple_mm=couple_mm, **base)

    off = surf.outside(p)
    if off:
        return result(False, f"outside: the point is {off} (a contact at the edge or elsewhere on the tool)", False,
                      ContactKind.OUTSIDE)

    # Noise of the couple and of the residual across the force, per sample: the torque noise plus the force
    # noise times the lever arm (t_i·f̂_i picks up |p × f|·σ_f/|f| from a force error).
    lever = float(np.linalg.norm(p))
    if noise is not None:
        sf, st = noise
        infl_c = 1.0  # a mean of filtered samples has about the raw samples' variance: σ_raw²/N
    elif n >= 2 * noise_lag + 4:
        sf, st = _lag_sigma(F, noise_lag), _lag_sigma(T, noise_lag)
        infl_c = _inflation(W, noise_lag)
    else:
        return result(True, f"accepted unchecked: {n} samples and no noise level given", False)
    sigma_c = math.sqrt(st * st + (sf * lever) ** 2)
    sigma_perp = math.sqrt(st * st + 0.5 * (sf * lever) ** 2)
    se_c = sigma_c * math.sqrt(infl_c / n)
    # Rounding floor, so noiseless data (tests, the twin without noise) are judged at float precision.
    tiny = 1e-12 * max(1.0, f_norm * max(lever, 1e-3))
    se_c, sigma_perp = max(se_c, tiny), max(sigma_perp, tiny)
    if abs(couple) > max(k_sigma * se_c, min_couple):
        return result(False, f"couple: {couple:.3g} N·m about the force axis ({abs(couple) / se_c:.1f} standard "
                             "errors; a single point force has none): a line or area contact being twisted, or "
                             "torsional friction", True, ContactKind.LINE_COUPLE)
    rms_perp = math.sqrt(float(np.sum(r_perp * r_perp)) / max(2 * n - 2, 1))
    if n > 1 and rms_perp > residual_ratio * sigma_perp:
        return result(False, f"moves: the torques do not fit one point (residual {rms_perp:.3g} N·m against "
                             f"noise {sigma_perp:.3g} N·m): the centre of pressure moved — a line or area "
                             "contact, or the tool slid", True, ContactKind.LINE_MOVES)
    return result(True, "", True)


def _normal_equations(F: Array, T: Array) -> tuple[Array, Array]:
    """M = Σ SᵢᵀSᵢ and b = −Σ Sᵢᵀtᵢ with Sᵢ = [fᵢ]×: the point p minimising Σ |tᵢ + [fᵢ]× p|² solves M p = b."""
    M = np.zeros((3, 3))
    b = np.zeros(3)
    for f, t in zip(F, T, strict=True):
        S = np.array([[0.0, -f[2], f[1]], [f[2], 0.0, -f[0]], [-f[1], f[0], 0.0]])
        M += S.T @ S
        b -= S.T @ t
    return M, b


def _spread(F: Array, T: Array, p: Array, B: Array) -> float:
    """Spread (m, RMS radial, sample standard deviation) of the points fitted to `SUBWINDOWS` consecutive
    sub-windows of the samples, each one Gauss-Newton step from the whole fit's point ``p`` in its tangent plane
    (exact on a plane); 0 with too few samples to split."""
    n = len(F)
    k = SUBWINDOWS
    if n < k * SUBWINDOW_MIN:
        return 0.0
    points = []
    for idx in np.array_split(np.arange(n), k):
        Mk, bk = _normal_equations(F[idx], T[idx])
        A = B.T @ Mk @ B
        if abs(float(np.linalg.det(A))) < 1e-300:
            return 0.0
        points.append(p + B @ np.linalg.solve(A, B.T @ (bk - Mk @ p)))
    P = np.array(points)
    d = P - P.mean(axis=0)
    return math.sqrt(float(np.sum(d * d)) / (k - 1))


def _miss(surface: Surface, c0: Array, f: Array) -> str:
    """Why the line c0 + λf meets no point of the surface, for the "misses" message."""
    fh = f / np.linalg.norm(f)
    if isinstance(surface, Plane):
        return "the force runs along the face: it does not press on it"
    if isinstance(surface, Sphere):
        d = c0 - surface.center
        gap = float(np.linalg.norm(d - (d @ fh) * fh)) - surface.radius
        return f"the force axis passes {gap * 1e3:.1f} mm outside the sphere"
    cr = np.cross(fh, surface.axis)
    if float(np.linalg.norm(cr)) < 1e-9:
        return "the force runs along the cylinder's axis: it does not press on its side"
    gap = abs(float((c0 - surface.point) @ cr)) / float(np.linalg.norm(cr)) - surface.radius
    return f"the force axis passes {gap * 1e3:.1f} mm outside the cylinder"
