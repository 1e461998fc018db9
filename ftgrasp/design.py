"""The grasp's mechanics from a design file: engagement tolerances, the seated grasp's closure and the slip of the
flanks the fingers ride, computed from the lug's and fingers' geometry alone (no physics, no controller).

Frames and errors are those of the twin (`drivers.twin.lug`): the lug frame L has its origin at the centre of the
flat top (feature C), Z out of the lug, X across the two grooved faces (the fingers close along it), Y along the
grooves. A pose error moves the lug from its nominal pose by Trans(dx, dy, dz) · Rz(rz) Ry(ry) Rx(rx), about L's
origin, as the twin applies it.

The design (`Design`, a YAML file with units) describes, in the terms of the lug's three features:

- **A**, a V-groove along Y in each grooved face, its centre line ``depth_below_top`` below the top, mouth ± h
  (``half_height``) in Z, included angle ``angle`` (90° in the twin: 45° flanks). Its half-angle β_A is the angle
  of each flank from X, so the groove is h / tan β_A deep. The finger's wedge has the same angle.
- **B**, a triangular cutout at y = 0 in each grooved face, from the top down to the groove's upper edge, mouth
  ± n (``half_width``) in Y, included angle 2β_B, n / tan β_B deep; the finger's ridge has the same angle. Like
  the twin's fingers, the ridge runs from 1 mm below the top to h + 0.5 mm above the cutout's floor.
- **C**, the flat top (the lug's width × depth) and a flat foot on each finger; seated, the feet float
  ``seat_gap`` above it, so they carry nothing unless the gap is 0.

``fit``: seated, each finger's face stands this far from its lug face; wedge and ridge are larger than groove and
cutout by fit · tan β (the fit itself at 45°), so both pairs of flanks lie on each other at once. Open, the
wedges' apexes stand ``open_clearance`` outside the faces; the gripper's ``stroke`` must close them to the seat.

What is computed, and the model behind each:

- `tolerances`: the largest error on one axis (both signs, the smaller reported) for which every feature still
  engages as the fingers close from the nominal pre-grasp pose, the lug fixed: each wedge apex (at both ends of the
  finger) and each ridge apex (at both ends of the ridge) moves along the closing direction until it meets its
  lug face, where it must lie inside the groove's (|z − z_c| < h) or cutout's (|y| < n) mouth; open, the wedge's
  apex must be outside the lug (case I), and a ridge apex already inside the face line must be inside the
  cutout's section; the ridge's lower end must be above the cutout's floor. Table 3.1's cases are those of A and B
  alone (the feet are not part of the check, as in ``bench/twin_tolerance.py``). The first-order formulas
  (``formula``): Δx = clearance, Δy = n, Δz = h, Δθx = asin(2h / w_f), Δθy = asin(h / a), Δθz = atan(n / a)
  (a the lug's half-width, w_f the finger width); the exact values differ from them by the pivot's offset (the
  rotations are about the top's centre, not the groove line). The tool is held still until each apex reaches its
  face: what the fingers' geometry allows, not what a controller then does with the contacts. The twin's
  ``bench/twin_tolerance.py`` closes from the pre-grasp pose without levelling, the arm giving way on X, Y, Z and
  about Z, and judges each feature as its apex reaches its face, this criterion, with the tool wherever the arm
  has taken it by then. Judged when the fingers first stop instead, about Z it takes more (10.1-10.8° against
  9.0°): past the limit the ridges land on the flat faces, and the arm's turn about Z slides them into their
  notches over the next seconds, which this model does not. Judged at the end of the inward step, about Y can take
  less: turned by ry about the top's centre, one groove stands 2d·sin ry further out along the closing direction
  than the other (d the grooves' depth below the top), so its wedge meets it first; the two
  wedges then jam on opposite flanks with a couple about Y the arm does not turn to, and the Z force feedback walks
  the tool along its Z until the near wedge is centred, which carries the far one 2a·tan ry above its groove
  (10.9 mm at 5.5°). With the levelling of the whole grasp the twin seated at 5.5°.
- `capture`: for a pair of axes, the region of the pair's plane where all features still engage, as a polygon:
  the boundary is found along 48 rays from the origin, so the region is taken to be star-shaped about it.
- `closure`: the seated contacts, each flank-on-flank contact a line along the flank's middle (where a uniform
  pressure's resultant acts), sampled at its two ends: wedge flanks on groove flanks along Y over the finger's
  width, ridge flanks on cutout flanks along Z over the ridge's length. Coulomb friction, each cone linearised by
  8 edges inscribed in it. Force closure and the Ferrari–Canny quality ε: the radius of the largest ball about the
  origin inside the convex hull of the contact wrenches with unit normal force (the L1 grasp wrench space);
  torques about the contacts' centroid, divided by the largest distance of a contact from it (so a unit force at
  the farthest contact makes at most a unit torque).
- `resisted`: the largest external force or torque along each axis that the contacts hold, at the gripper's
  closing force F: the fingers are rigid but for their common closing travel (a rack keeps them symmetric), on
  which each finger presses with F, so the contacts' pushes along X sum to 2F; a linear programme over the cone
  edges. ``inf`` where friction wedges the flanks (a cone reaching past the closing direction holds any load).
- `slip`: Nguyen's and Fearing's two-finger condition for the flank pairs the closing fingers ride: ψ, the angle
  between the two contacted faces, against twice the friction angle φ = atan μ. Two contacts hold the part only
  when the line through them lies inside both friction cones; a pair whose line makes an angle α > φ with a
  contact's normal slides, which draws the part into the seat. For the pairs a translation offset puts in
  contact (both wedges on their upper flanks, both ridges on the same-side flanks) α = ψ / 2, so the part slides
  in while ψ > 2φ, i.e. μ < tan(ψ / 2); for the pair a turn about Z puts in contact the faces are parallel (ψ = 0)
  and α is that of the line through the two offset contacts.

Units SI throughout (m, rad, N, N·m); the result's ``to_json`` names the units it converts to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ftgrasp import spatial
from ftgrasp.errors import ConfigError, ProfileError
from ftgrasp.profile import format_validation_error, read_limited, safe_load
from ftgrasp.quantities import Angle, Force, Length, Mass, Number, Pressure

Array = NDArray[np.float64]

AXES = ("dx", "dy", "dz", "rx", "ry", "rz")
#: Each axis's name, unit and the factor from SI to it.
UNITS = {"dx": ("mm", 1e3), "dy": ("mm", 1e3), "dz": ("mm", 1e3), "rx": ("deg", math.degrees(1.0)),
         "ry": ("deg", math.degrees(1.0)), "rz": ("deg", math.degrees(1.0))}
INCH = 0.0254
#: Thesis Table 3.1, in its own units (in, deg): the single-axis tolerances "computed through geometrical analysis".
TABLE_3_1 = {"dx": 0.37 * INCH, "dy": 0.34 * INCH, "dz": 0.25 * INCH, "rx": math.radians(11.1),
             "ry": math.radians(6.3), "rz": math.radians(8.6)}
#: The pairs of axes whose capture region is mapped by default.
PAIRS = (("dx", "rz"), ("dy", "rz"), ("dz", "rx"), ("dz", "ry"), ("dx", "ry"))
#: The ridge, as the twin's fingers have it: from this far below the top ...
RIDGE_TOP = 0.001
#: ... to a groove half-height plus this above the cutout's floor.
RIDGE_FLOOR = 0.0005
#: The edges of each linearised friction cone.
CONE_EDGES = 8
#: Rays along which a capture polygon's boundary is found.
RAYS = 48
#: The feature each engagement check belongs to.
FEATURES = {"A open": "A: open wedge apex on the lug face (open clearance)",
            "A mouth": "A: wedge apex outside the groove's mouth (h)",
            "B mouth": "B: ridge apex outside the cutout's mouth (n)",
            "B floor": "B: ridge end on the cutout's floor"}


class DesignError(ConfigError):
    """A design file that cannot be read, does not validate, or describes fingers that cannot seat on the lug."""


# --- the file ----------------------------------------------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LugBody(_Model):
    """The lug's body; its flat top (feature C) is width × depth."""

    width: Length = Field(description="2a: between the two grooved faces (X)")
    depth: Length = Field(description="along the grooves (Y)")
    height: Length = Field(description="above the ORU")


class Groove(_Model):
    """Feature A: a V-groove along Y in each grooved face."""

    angle: Angle = Field(description="the V's included angle (twice the flanks' angle from X)")
    half_height: Length = Field(description="h: half the mouth, along Z")
    depth_below_top: Length = Field(description="the groove's centre line below the top")


class Cutout(_Model):
    """Feature B: a triangular cutout at y = 0 in each grooved face, from the top down to the groove."""

    angle: Angle = Field(description="the triangle's included angle")
    half_width: Length = Field(description="n: half the mouth, along Y")


class Mate(_Model):
    """A finger's wedge (mates with A) or ridge (mates with B)."""

    angle: Angle = Field(description="included angle; equal to the groove's or cutout's")


class Foot(_Model):
    """Feature C's mate: the flat foot at the top of each finger."""

    length: Length = Field(description="how far the foot reaches inward over the top")
    thickness: Length


class Fingers(_Model):
    """The two fingers."""

    width: Length = Field(description="w_f: along Y")
    thickness: Length = Field(description="the finger plate's thickness (X)")
    mass: Mass
    wedge: Mate
    ridge: Mate
    fit: Length = Field(description="seated, each finger face this far from its lug face")
    foot: Foot
    seat_gap: Length = Field(description="seated, the feet this far above the top")
    open_clearance: Length = Field(description="open, the wedges' apexes this far outside the lug faces")


class Gripper(_Model):
    """The gripper: its stroke and its closing force, given or as pressure × piston area."""

    stroke: Length = Field(description="opening between the fingers when fully open")
    force: Force | None = Field(None, description="each finger's closing force")
    pressure: Pressure | None = Field(None, description="supply pressure (with bore: force = p·π·bore²/4)")
    bore: Length | None = None

    def closing_force(self) -> float:
        """Each finger's closing force (N)."""
        if self.force is not None:
            return float(self.force)
        assert self.pressure is not None and self.bore is not None
        return float(self.pressure) * math.pi * float(self.bore) ** 2 / 4.0


class Design(_Model):
    """A lug, its fingers and the gripper that closes them (see the module doc)."""

    name: str = ""
    lug: LugBody
    groove: Groove
    cutout: Cutout
    fingers: Fingers
    gripper: Gripper
    friction: Number = Field(description="Coulomb friction coefficient of finger on lug")
    approach_height: Length = Field(0.050, description="lug top below the tool frame at the approach point")


def _lengths(model: BaseModel, prefix: str = "") -> list[tuple[str, float]]:
    out: list[tuple[str, float]] = []
    for key, value in model:
        if isinstance(value, BaseModel):
            out += _lengths(value, f"{prefix}{key}.")
        elif isinstance(value, float) and key not in ("friction",):
            out.append((f"{prefix}{key}", value))
    return out


def _mm(v: float) -> str:
    return f"{v * 1e3:.4g} mm"


def check(d: Design) -> None:
    """Refuse a design the fingers cannot seat on: `DesignError`, one line naming what to change."""
    for key, value in _lengths(d):
        if key.endswith("angle"):
            if not 0.0 < value < math.pi:
                raise DesignError(f"{key} is {math.degrees(value):g} deg: an included angle is between 0 and 180 deg")
        elif key in ("fingers.fit", "fingers.seat_gap"):
            if value < 0.0:
                raise DesignError(f"{key} is {_mm(value)}: a length cannot be negative")
        elif value <= 0.0:
            raise DesignError(f"{key} is {value:g} (SI): a length, mass or pressure must be positive")
    g = d.gripper
    given_force, given_cylinder = g.force is not None, (g.pressure is not None, g.bore is not None)
    if not ((given_force and given_cylinder == (False, False)) or (not given_force and all(given_cylinder))):
        raise DesignError("gripper: give either force or both pressure and bore")
    mu = float(d.friction)
    if not 0.0 < mu <= 2.0:
        raise DesignError(f"friction is {mu:g}: a friction coefficient must be above 0 and at most 2")
    for mate, feature, what in ((d.fingers.wedge, d.groove, "groove"), (d.fingers.ridge, d.cutout, "cutout")):
        name = "wedge" if what == "groove" else "ridge"
        m, f = math.degrees(mate.angle), math.degrees(feature.angle)
        if m > f + 1e-9:
            raise DesignError(f"the {name} ({m:g} deg) is larger than its {what} ({f:g} deg): it would ride the "
                              f"{what}'s mouth edges instead of seating on its flanks")
        if m < f - 1e-9:
            raise DesignError(f"the {name} ({m:g} deg) is sharper than its {what} ({f:g} deg): its apex would "
                              f"bottom in the {what} instead of seating on its flanks")
    geo = Geometry.of(d)
    bottom = d.groove.depth_below_top + d.groove.half_height
    if bottom >= d.lug.height:
        raise DesignError(f"the groove reaches {_mm(bottom)} below the top (its centre {_mm(d.groove.depth_below_top)}"
                          f" + its half-height {_mm(d.groove.half_height)}), past the lug's {_mm(d.lug.height)} "
                          "height: raise the groove or make the lug taller")
    if d.groove.depth_below_top <= geo.h_w:
        raise DesignError(f"the groove's centre ({_mm(d.groove.depth_below_top)} below the top) leaves no room "
                          f"above it for the wedge ({_mm(geo.h_w)} half-height): lower the groove")
    if geo.n >= geo.b:
        raise DesignError(f"the cutout's mouth (± {_mm(geo.n)}) is as wide as the lug's depth (± {_mm(geo.b)})")
    if geo.d_a >= geo.a or geo.d_b >= geo.a:
        raise DesignError("groove or cutout deeper than half the lug's width")
    if geo.z_top - geo.z_bottom < 0.003 - 1e-12:
        raise DesignError(f"the cutout ({_mm(d.groove.depth_below_top - geo.h)} deep) leaves no room for a ridge; "
                          "lower the groove")
    if max(geo.h_w / math.tan(geo.beta_a), geo.n_r / math.tan(geo.beta_b)) >= d.fingers.thickness:
        raise DesignError(f"wedge and ridge stand out more than the finger plate is thick "
                          f"({_mm(d.fingers.thickness)})")
    need = 2.0 * (geo.q_open - geo.q_seat)
    if g.stroke < need:
        raise DesignError(f"a {_mm(g.stroke)} stroke cannot reach the seat: from open to seated the fingers close "
                          f"{_mm(need)} (2 × (open clearance + groove depth))")
    if geo.q_closed <= d.fingers.foot.length + 1e-3:
        raise DesignError(f"a {_mm(g.stroke)} stroke closes the feet ({_mm(d.fingers.foot.length)}) into each "
                          "other; shorten the stroke or the feet")


def parse_design(data: Any, where: str) -> Design:
    """A `Design` from parsed YAML ``data``, checked (`check`); `DesignError` naming ``where``."""
    if not isinstance(data, dict):
        raise DesignError(f"{where}: a design is a mapping of sections, got {type(data).__name__}")
    try:
        design = Design.model_validate(data)
    except ValidationError as exc:  # the first problem, as a profile's are told
        raise DesignError(format_validation_error(where, exc, limit=1, model=Design)) from None
    try:
        check(design)
    except DesignError as exc:
        raise DesignError(f"{where}: {exc}") from None
    return design


def load_design(path: str | Path) -> Design:
    """Read and check the design file ``path``."""
    p = Path(path)
    try:
        # the profiles' budget: a regular file, its size read bounded, depth, aliases, nodes, no duplicate key
        data = safe_load(read_limited(p, "design"), str(p), kind="design")
    except ProfileError as exc:
        raise DesignError(str(exc)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" line {mark.line + 1}" if mark is not None else ""
        raise DesignError(f"{p}:{at}: YAML syntax error: {getattr(exc, 'problem', None) or exc}") from None
    return parse_design(data, str(p))


def shipped_design(name: str = "twin-lug") -> Path:
    """The path of a design shipped with ftgrasp (``designs/NAME.yaml`` of the checkout)."""
    return Path(__file__).resolve().parent.parent / "designs" / f"{name}.yaml"


# --- geometry ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Geometry:
    """The lengths the analysis uses (SI), in L: half-width a, half-depth b, groove centre z_c, mouths h and n,
    flank half-angles β, depths D = mouth / tan β, wedge and ridge half-sizes, the fingers' half gaps."""

    a: float
    b: float
    zc: float
    h: float
    n: float
    beta_a: float
    beta_b: float
    fit: float
    w_f: float
    clearance: float
    seat_gap: float
    stroke: float
    foot_length: float
    force: float
    mu: float

    @classmethod
    def of(cls, d: Design, mu: float | None = None) -> Geometry:
        """From a design; ``mu`` replaces its friction coefficient."""
        return cls(a=d.lug.width / 2.0, b=d.lug.depth / 2.0, zc=-d.groove.depth_below_top, h=d.groove.half_height,
                   n=d.cutout.half_width, beta_a=d.groove.angle / 2.0, beta_b=d.cutout.angle / 2.0, fit=d.fingers.fit,
                   w_f=d.fingers.width, clearance=d.fingers.open_clearance, seat_gap=d.fingers.seat_gap,
                   stroke=d.gripper.stroke, foot_length=d.fingers.foot.length, force=d.gripper.closing_force(),
                   mu=float(d.friction if mu is None else mu))

    @property
    def d_a(self) -> float:
        """The groove's depth into the face."""
        return self.h / math.tan(self.beta_a)

    @property
    def d_b(self) -> float:
        """The cutout's depth into the face."""
        return self.n / math.tan(self.beta_b)

    @property
    def h_w(self) -> float:
        """The wedge's half-height at the finger face."""
        return self.h + self.fit * math.tan(self.beta_a)

    @property
    def n_r(self) -> float:
        """The ridge's half-width at the finger face."""
        return self.n + self.fit * math.tan(self.beta_b)

    @property
    def q_seat(self) -> float:
        """Each finger face's distance from the centre when seated."""
        return self.a + self.fit

    @property
    def q_open(self) -> float:
        """... when open: the wedge's apex ``clearance`` outside the face."""
        return self.a + self.clearance + self.h_w / math.tan(self.beta_a)

    @property
    def q_closed(self) -> float:
        """... when fully closed with nothing between the fingers."""
        return self.q_open - 0.5 * self.stroke

    @property
    def ridge_apex(self) -> float:
        """The ridge apex's distance from the centre when open."""
        return self.q_open - self.n_r / math.tan(self.beta_b)

    @property
    def z_top(self) -> float:
        """The ridge's upper end (L z)."""
        return -RIDGE_TOP

    @property
    def z_bottom(self) -> float:
        """The ridge's lower end (L z): h + `RIDGE_FLOOR` above the cutout's floor (the groove's upper edge)."""
        return self.zc + 2.0 * self.h + RIDGE_FLOOR


# --- engagement --------------------------------------------------------------------------------------------
def margins(g: Geometry, error: dict[str, float]) -> dict[str, float]:
    """Each engagement check's smallest slack (m; negative: the feature misses) for the lug displaced by
    ``error`` (SI, keys of `AXES`, missing ones 0) while the fingers close from the nominal pre-grasp pose."""
    e = {k: float(error.get(k, 0.0)) for k in AXES}
    E = spatial.transform(spatial.rpy(e["rx"], e["ry"], e["rz"]), (e["dx"], e["dy"], e["dz"]))
    inv = spatial.inverse(E)
    R, t = inv[:3, :3], inv[:3, 3]
    out = dict.fromkeys(FEATURES, math.inf)
    tan_b = math.tan(g.beta_b)

    def put(key: str, value: float) -> None:
        out[key] = min(out[key], value)

    for s in (1.0, -1.0):
        move = R @ np.array([-s, 0.0, 0.0])  # the closing direction, in the true lug frame
        along = s * float(move[0])  # < 0: the apex approaches its face
        for y in (-0.5 * g.w_f, 0.5 * g.w_f):
            p = R @ np.array([s * (g.a + g.clearance), y, g.zc]) + t
            put("A open", s * float(p[0]) - g.a)
            lam = max(0.0, (g.a - s * float(p[0])) / along) if along < 0.0 else 0.0
            q = p + lam * move
            put("A mouth", g.h - abs(float(q[2]) - g.zc))
        for z in (g.z_top, g.z_bottom):
            p = R @ np.array([s * g.ridge_apex, 0.0, z]) + t
            if s * float(p[0]) >= g.a:
                lam = (g.a - s * float(p[0])) / along if along < 0.0 else 0.0
                q = p + lam * move
                put("B mouth", g.n - abs(float(q[1])))
            else:  # already inside the face line: it came down into the cutout from above, inside its section
                q = p
                put("B mouth", (s * float(q[0]) - (g.a - g.d_b)) * tan_b - abs(float(q[1])))
            if z == g.z_bottom:
                put("B floor", float(q[2]) - (g.zc + g.h))
    return out


def _margin(g: Geometry, error: dict[str, float]) -> tuple[float, str]:
    m = margins(g, error)
    key = min(m, key=lambda k: m[k])
    return m[key], key


def _boundary(g: Geometry, direction: dict[str, float], reach: float) -> tuple[float, str]:
    """The largest step s along ``direction`` (from 0) with every feature engaged, and the check that then
    fails: a scan in 64 steps up to ``reach``, then bisection."""
    m0, _ = _margin(g, {})
    if m0 <= 0.0:
        raise DesignError("the fingers do not engage the lug even at its nominal pose")
    lo, hi = 0.0, None
    n_steps = 64
    for i in range(1, n_steps + 1):
        s = reach * i / n_steps
        if _margin(g, {k: v * s for k, v in direction.items()})[0] <= 0.0:
            hi = s
            break
        lo = s
    if hi is None:
        return reach, "none within reach"
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _margin(g, {k: v * mid for k, v in direction.items()})[0] > 0.0:
            lo = mid
        else:
            hi = mid
    return lo, _margin(g, {k: v * hi for k, v in direction.items()})[1]


def _reach(axis: str) -> float:
    return 0.1 if axis.startswith("d") else math.radians(60.0)


def formulas(g: Geometry) -> dict[str, tuple[float, str]]:
    """The first-order single-axis tolerances and the feature each is set by (see the module doc)."""
    return {"dx": (g.clearance, "A open"), "dy": (g.n, "B mouth"), "dz": (g.h, "A mouth"),
            "rx": (math.asin(min(1.0, 2.0 * g.h / g.w_f)), "A mouth"),
            "ry": (math.asin(min(1.0, g.h / g.a)), "A mouth"),
            "rz": (math.atan(g.n / g.a), "B mouth")}


@dataclass(frozen=True)
class Tolerance:
    """One axis's tolerance: the smaller sign's value (SI), both signs, the check that limits it, the formula."""

    axis: str
    value: float
    plus: float
    minus: float
    limit: str
    formula: float
    formula_limit: str

    @property
    def feature(self) -> str:
        """The limiting check, in words."""
        return FEATURES.get(self.limit, self.limit)


def tolerances(g: Geometry) -> dict[str, Tolerance]:
    """The six single-axis tolerances (see the module doc)."""
    out: dict[str, Tolerance] = {}
    form = formulas(g)
    for axis in AXES:
        plus, lim_p = _boundary(g, {axis: 1.0}, _reach(axis))
        minus, lim_m = _boundary(g, {axis: -1.0}, _reach(axis))
        value, limit = (plus, lim_p) if plus <= minus else (minus, lim_m)
        out[axis] = Tolerance(axis, value, plus, minus, limit, *form[axis])
    return out


def capture(g: Geometry, pair: tuple[str, str], scale: dict[str, float] | None = None,
            rays: int = RAYS) -> list[tuple[float, float]]:
    """The capture region of the pair of axes ``pair`` as a polygon (SI, counter-clockwise): along each of
    ``rays`` rays from the origin, evenly spaced once each axis is divided by ``scale`` (its single-axis
    tolerance by default), the boundary beyond which a feature no longer engages."""
    u, v = pair
    if u not in AXES or v not in AXES or u == v:
        raise DesignError(f"{u}:{v}: a pair is two different axes of {', '.join(AXES)}")
    if scale is None:
        tol = tolerances(g)
        scale = {u: tol[u].value, v: tol[v].value}
    poly: list[tuple[float, float]] = []
    for i in range(rays):
        th = 2.0 * math.pi * i / rays
        direction = {u: math.cos(th) * scale[u], v: math.sin(th) * scale[v]}
        s, _ = _boundary(g, direction, 4.0)
        poly.append((direction[u] * s, direction[v] * s))
    return poly


def inside(poly: list[tuple[float, float]], point: tuple[float, float]) -> bool:
    """Whether ``point`` lies inside the polygon ``poly`` (even-odd rule: a ray from it crosses the boundary an
    odd number of times)."""
    x, y = point
    odd = False
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            odd = not odd
    return odd


def polygon_area(poly: list[tuple[float, float]]) -> float:
    """The shoelace area of a polygon."""
    return 0.5 * abs(sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True)))


# --- the seated grasp ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Contact:
    """A contact point on the lug (L, m), the unit direction the finger pushes there (the lug's inward normal),
    the finger's side (+1: the finger at +X) and the flank it is on."""

    point: tuple[float, float, float]
    push: tuple[float, float, float]
    side: int
    flank: str


def contacts(g: Geometry, features: str = "AB") -> list[Contact]:
    """The seated contacts of ``features`` (``"A"``, ``"B"``, ``"C"``; C only touches when the seat gap is 0)."""
    out: list[Contact] = []
    sa, ca, sb, cb = math.sin(g.beta_a), math.cos(g.beta_a), math.sin(g.beta_b), math.cos(g.beta_b)
    for s in (1, -1):
        side = "+X" if s > 0 else "-X"
        if "A" in features:
            y_a = min(0.5 * g.w_f, g.b)
            for f, name in ((1, "upper"), (-1, "lower")):
                x, z = s * (g.a - 0.5 * g.d_a), g.zc + f * 0.5 * g.h
                push = (-s * sa, 0.0, f * ca)
                out += [Contact((x, y, z), push, s, f"A {side} {name}") for y in (-y_a, y_a)]
        if "B" in features:
            z0, z1 = max(g.z_bottom, g.zc + g.h), min(g.z_top, 0.0)
            for f, name in ((1, "+y"), (-1, "-y")):
                x, y = s * (g.a - 0.5 * g.d_b), f * 0.5 * g.n
                push = (-s * sb, f * cb, 0.0)
                out += [Contact((x, y, z), push, s, f"B {side} {name}") for z in (z0, z1)]
        if "C" in features and g.seat_gap == 0.0:
            y_c = min(0.5 * g.w_f, g.b)
            for x in (s * g.q_seat, s * max(g.q_seat - g.foot_length, 0.0)):
                out += [Contact((min(max(x, -g.a), g.a), y, 0.0), (0.0, 0.0, -1.0), s, f"C {side}")
                        for y in (-y_c, y_c)]
    return out


def _edges(c: Contact, mu: float) -> Array:
    """The cone's `CONE_EDGES` edge forces, each with unit normal component."""
    u = np.array(c.push)
    t1 = np.cross(u, [0.0, 1.0, 0.0] if abs(u[1]) < 0.9 else [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(u, t1)
    th = 2.0 * np.pi * np.arange(CONE_EDGES) / CONE_EDGES
    edges: Array = u[None, :] + mu * (np.cos(th)[:, None] * t1[None, :] + np.sin(th)[:, None] * t2[None, :])
    return edges


def wrenches(cs: list[Contact], mu: float) -> tuple[Array, Array, float, Array]:
    """Every cone edge's wrench about the contacts' centroid (rows: Fx Fy Fz Tx Ty Tz, torques in N·m per N),
    each edge's contact index, the characteristic length (the farthest contact from the centroid) and the
    centroid."""
    pts = np.array([c.point for c in cs])
    centre = pts.mean(axis=0)
    length = float(np.max(np.linalg.norm(pts - centre, axis=1)))
    rows, owner = [], []
    for i, c in enumerate(cs):
        for f in _edges(c, mu):
            rows.append(np.concatenate([f, np.cross(np.array(c.point) - centre, f)]))
            owner.append(i)
    return np.array(rows), np.array(owner), length, centre


@dataclass(frozen=True)
class Closure:
    """Force closure of the seated contacts: ``closed``, ε (Ferrari–Canny, unit normal force, torques / length),
    the characteristic length (m), the direction (a unit 6-vector in the scaled wrench space) of the hull's
    nearest facet and the axis it mostly lies along."""

    closed: bool
    epsilon: float
    length: float
    weakest: tuple[float, ...]
    weakest_axis: str
    contacts: int


WRENCH_AXES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


def closure(g: Geometry, features: str = "AB", mu: float | None = None) -> Closure:
    """Force closure and ε of the seated contacts of ``features`` at friction ``mu`` (the design's by default;
    0 is allowed here: frictionless contacts)."""
    from scipy.spatial import ConvexHull, QhullError

    m = g.mu if mu is None else float(mu)
    cs = contacts(g, features)
    W, _, length, _ = wrenches(cs, m)
    W = W.copy()
    W[:, 3:] /= length
    W = np.unique(np.round(W, 12), axis=0)
    zero = tuple([0.0] * 6)
    if W.shape[0] < 7 or np.linalg.matrix_rank(W, tol=1e-9) < 6:
        return Closure(False, 0.0, length, zero, "rank", len(cs))
    try:
        hull = ConvexHull(W)
    except QhullError:
        return Closure(False, 0.0, length, zero, "flat", len(cs))
    offsets = -hull.equations[:, -1]
    k = int(np.argmin(offsets))
    eps = float(offsets[k])
    normal = hull.equations[k, :-1]
    closed = eps > 1e-9
    return Closure(closed, max(eps, 0.0), length, tuple(float(v) for v in normal),
                   WRENCH_AXES[int(np.argmax(np.abs(normal)))], len(cs))


def resisted(g: Geometry, features: str = "AB") -> dict[str, dict[str, float]]:
    """The largest external force (N) or torque (N·m, about the contacts' centroid) along each axis and sign that
    the seated contacts hold at the gripper's closing force (see the module doc); ``inf`` when unbounded."""
    from scipy.optimize import linprog

    cs = contacts(g, features)
    W, owner, _, _ = wrenches(cs, g.mu)
    side = np.array([cs[i].side for i in owner], dtype=float)
    squeeze = -side * W[:, 0]  # each edge's push along its finger's closing direction
    n = W.shape[0]
    out: dict[str, dict[str, float]] = {}
    for k, axis in enumerate(WRENCH_AXES):
        out[axis] = {}
        for sign, name in ((1.0, "+"), (-1.0, "-")):
            e = np.zeros(6)
            e[k] = sign
            # contacts' wrench + t·e = 0, squeeze = 2F; maximise t
            A_eq = np.vstack([np.hstack([W.T, e[:, None]]), np.concatenate([squeeze, [0.0]])[None, :]])
            b_eq = np.concatenate([np.zeros(6), [2.0 * g.force]])
            c = np.zeros(n + 1)
            c[-1] = -1.0
            res = linprog(c, A_eq=A_eq, b_eq=b_eq, bounds=[(0.0, None)] * (n + 1), method="highs")
            if res.status == 3:
                out[axis][name] = math.inf
            elif res.status == 0:
                out[axis][name] = float(res.x[-1])
            else:
                out[axis][name] = 0.0
    return out


def feet_stop(g: Geometry) -> tuple[str, str] | None:
    """The load the feet (feature C) take once it has closed the seat gap: ("Fz", "+"), a force pushing the lug
    towards the palm, lifts it off the flanks by ``seat_gap`` onto the feet, which hold any load; None when the
    feet already touch (a seat gap of 0, and `contacts` has them)."""
    return ("Fz", "+") if g.seat_gap > 0.0 else None


# --- slip ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Slip:
    """One flank pair the closing fingers ride: ψ (between the contacted faces), φ = atan μ, α (between the line
    through the two contacts and a contact's push), whether the pair slides (α > φ: drawn into the seat) or jams,
    and the μ at which it flips (tan α)."""

    pair: str
    offset: str
    faces: tuple[str, str]
    psi: float
    phi: float
    alpha: float
    slides: bool
    flip_mu: float

    @property
    def verdict(self) -> str:
        """In words."""
        if self.slides:
            return "slides into the seat"
        return "jams on the flanks (held by friction off the seat)"


def _angle(u: Array, v: Array) -> float:
    return math.acos(max(-1.0, min(1.0, float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v))))))


def slip(g: Geometry, mu: float | None = None) -> list[Slip]:
    """The two-finger slip condition for the flank pairs a Z offset (feature A), a Y offset and a turn about Z
    (feature B) put in contact as the fingers close."""
    m = g.mu if mu is None else float(mu)
    phi = math.atan(m)
    by_flank = {c.flank: c for c in contacts(g, "AB")}
    pairs = (("A: both wedges on the upper flanks", "dz", "A +X upper", "A -X upper"),
             ("B: both ridges on the +y flanks", "dy", "B +X +y", "B -X +y"),
             ("B: the ridges on opposite flanks", "rz", "B +X -y", "B -X +y"))
    out = []
    for name, offset, f1, f2 in pairs:
        c1, c2 = by_flank[f1], by_flank[f2]
        u1, u2 = np.array(c1.push), np.array(c2.push)
        psi = math.pi - _angle(u1, u2)
        # contacts at the flanks' middles, at the same height along the line contact
        line = np.array(c2.point) - np.array(c1.point)
        line[1 if offset == "dz" else 2] = 0.0
        alpha = max(_angle(u1, line), _angle(u2, -line))
        out.append(Slip(name, offset, (f1, f2), psi, phi, alpha, alpha > phi, math.tan(alpha)))
    return out


# --- everything ----------------------------------------------------------------------------------------------
@dataclass
class Analysis:
    """Everything `analyse` computes for a design."""

    design: Design
    geometry: Geometry
    tolerances: dict[str, Tolerance]
    closure: Closure
    resisted: dict[str, dict[str, float]]
    slip: list[Slip]
    captures: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """One JSON object: lengths in mm, angles in deg (as the keys say), forces in N, torques in N·m;
        an unbounded resisted load is null."""
        tol: dict[str, Any] = {}
        for axis, t in self.tolerances.items():
            unit, k = UNITS[axis]
            tol[axis] = {"unit": unit, "value": round(t.value * k, 4), "plus": round(t.plus * k, 4),
                         "minus": round(t.minus * k, 4), "limit": t.limit, "feature": t.feature,
                         "formula": round(t.formula * k, 4), "table_3_1": round(TABLE_3_1[axis] * k, 4)}
        c = self.closure
        return {
            "design": self.design.name,
            "friction": self.geometry.mu,
            "closing_force_N": round(self.geometry.force, 3),
            "tolerances": tol,
            "closure": {"closed": c.closed, "epsilon": round(c.epsilon, 6),
                        "torque_length_mm": round(c.length * 1e3, 3),
                        "weakest_axis": c.weakest_axis, "contacts": c.contacts, "cone_edges": CONE_EDGES},
            "resisted": {axis: {s: (None if math.isinf(v) else round(v, 3)) for s, v in d.items()}
                         for axis, d in self.resisted.items()},
            "feet_stop": (None if (stop := feet_stop(self.geometry)) is None else
                          {"axis": stop[0], "sign": stop[1], "after_mm": round(self.geometry.seat_gap * 1e3, 4)}),
            "slip": [{"pair": s.pair, "offset": s.offset, "faces": list(s.faces),
                      "psi_deg": round(math.degrees(s.psi), 3),
                      "two_phi_deg": round(math.degrees(2.0 * s.phi), 3), "alpha_deg": round(math.degrees(s.alpha), 3),
                      "slides": s.slides, "verdict": s.verdict, "flip_mu": round(s.flip_mu, 4)} for s in self.slip],
            "capture": {name: {"area_mm_deg": round(polygon_area(_shown(poly, name)), 3),
                               "polygon": [[round(x, 4), round(y, 4)] for x, y in _shown(poly, name)]}
                        for name, poly in self.captures.items()},
        }


def parse_pair(text: str) -> tuple[str, str]:
    """``"dx:rz"`` → ("dx", "rz"); `DesignError` otherwise."""
    parts = text.split(":")
    if len(parts) != 2 or parts[0] not in AXES or parts[1] not in AXES or parts[0] == parts[1]:
        raise DesignError(f"--plot {text!r}: expected two different axes as U:V, each one of {', '.join(AXES)}")
    return parts[0], parts[1]


def _shown(poly: list[tuple[float, float]], name: str) -> list[tuple[float, float]]:
    u, v = parse_pair(name)
    return [(x * UNITS[u][1], y * UNITS[v][1]) for x, y in poly]


def analyse(d: Design, pairs: list[tuple[str, str]] | None = None) -> Analysis:
    """Tolerances, closure, resisted wrench and slip of ``d``; the capture polygons of ``pairs``."""
    g = Geometry.of(d)
    tol = tolerances(g)
    captures = {}
    for u, v in pairs or []:
        captures[f"{u}:{v}"] = capture(g, (u, v), {u: tol[u].value, v: tol[v].value})
    return Analysis(d, g, tol, closure(g), resisted(g), slip(g), captures)


def table_lines(a: Analysis) -> list[str]:
    """The analysis as text lines (the command prints them)."""
    lines = [f"design {a.design.name or '(unnamed)'}: friction {a.geometry.mu:g}, closing force "
             f"{a.geometry.force:.1f} N per finger", "",
             f"{'axis':<5}{'tolerance':>11}{'formula':>10}{'Table 3.1':>11}  limiting feature"]
    for axis, t in a.tolerances.items():
        unit, k = UNITS[axis]
        lines.append(f"{axis:<5}{t.value * k:>8.2f} {unit:<3}{t.formula * k:>7.2f}{TABLE_3_1[axis] * k:>11.2f}  "
                     f"{t.feature}")
    c = a.closure
    lines += ["", f"closure: {'force closure' if c.closed else 'NOT force closure'}, epsilon {c.epsilon:.4f} "
              f"({c.contacts} contacts, {CONE_EDGES}-edge cones, torques / {c.length * 1e3:.1f} mm; weakest "
              f"along {c.weakest_axis})", "", "resisted at the closing force (smaller sign):"]
    for axis, d in a.resisted.items():
        v = min(d.values())
        unit = "N" if axis.startswith("F") else "N*m"
        lines.append(f"  {axis}: {'any load (wedged)' if math.isinf(v) else f'{v:.1f} {unit}'}")
    stop = feet_stop(a.geometry)
    if stop is not None:
        axis, sign = stop
        lines.append(f"  {sign}{axis} past {a.resisted[axis][sign]:.1f} N: the lug rises the "
                     f"{a.geometry.seat_gap * 1e3:g} mm seat gap onto the feet (C), which hold it")
    lines += ["", "slip (two fingers, psi against 2*atan(mu)):"]
    for s in a.slip:
        lines.append(f"  {s.offset}: {s.pair}: psi {math.degrees(s.psi):.1f} deg, 2phi "
                     f"{math.degrees(2.0 * s.phi):.1f} deg, alpha {math.degrees(s.alpha):.1f} deg: {s.verdict} "
                     f"(flips at mu {s.flip_mu:.3f})")
    for name, poly in a.captures.items():
        lines.append(f"capture {name}: area {polygon_area(_shown(poly, name)):.2f} "
                     f"{UNITS[name.split(':')[0]][0]}*{UNITS[name.split(':')[1]][0]}")
    return lines


def plot_capture(a: Analysis, name: str, folder: Path) -> Path:
    """Draw the capture polygon ``name`` (``"dx:rz"``) with the single-axis tolerances and Table 3.1's box into
    ``folder``/capture-U-V.png (matplotlib, Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    u, v = parse_pair(name)
    poly = _shown(a.captures[name], name)
    fig = Figure(figsize=(5.5, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    xs, ys = [p[0] for p in poly] + [poly[0][0]], [p[1] for p in poly] + [poly[0][1]]
    ax.fill(xs, ys, alpha=0.25, label="all features engage")
    ax.plot(xs, ys)
    tu, tv = TABLE_3_1[u] * UNITS[u][1], TABLE_3_1[v] * UNITS[v][1]
    ax.plot([-tu, tu, tu, -tu, -tu], [-tv, -tv, tv, tv, -tv], "k--", lw=0.8, label="Table 3.1 (single-axis)")
    ax.set_xlabel(f"{u} ({UNITS[u][0]})")
    ax.set_ylabel(f"{v} ({UNITS[v][0]})")
    ax.set_title(f"{a.design.name or 'design'}: capture region {u} with {v}")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, lw=0.3)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DesignError(f"{folder}: cannot create the folder ({exc.strerror})") from None
    from ftgrasp.record import write_whole

    return write_whole(folder / f"capture-{u}-{v}.png", lambda tmp: fig.savefig(tmp, dpi=110, format="png"),
                       "the figure")
