"""Parameter profiles: the YAML schema, ``extends:`` layering, ``--set`` overrides and error messages.

A profile is a YAML mapping validated by `Profile`. Every physical value may be written with units
(``50 FTU``, ``3.6 mm/s``, ``28 ms``, ``11.1 deg``) or as a plain number in its SI unit; inside the program
everything is SI. Unknown keys are errors, so a typo never falls back to a default silently.

Layering: ``extends: NAME`` loads NAME first (a path relative to this file, or a profile shipped in
``profiles/``) and merges this file over it key by key (mappings merge, everything else replaces).
Overrides ``key.path=value`` from the command line are applied last; the value is read as YAML (``[0, 0, 1]``,
``true``, ``3.6 mm/s``).
"""

from __future__ import annotations

import copy
import difflib
import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ftgrasp.errors import ProfileError
from ftgrasp.quantities import (
    Angle,
    AngularSpeed,
    Force,
    ForceGain,
    Frequency,
    Length,
    Mass,
    Number,
    PoseError,
    Speed,
    Time,
    Torque,
    TorqueGain,
    Vec3,
    Vec3Angle,
    Vec3Length,
)

#: Where the profiles shipped with ftgrasp live (a source checkout or an editable install).
SHIPPED = Path(__file__).resolve().parent.parent / "profiles"
DEFAULT_PROFILE = "twin"


class Section(BaseModel):
    """Base of every profile section: unknown keys are errors, values are validated on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


# --- loop and drivers ----------------------------------------------------------------------------------
class LoopSettings(Section):
    period: Time = Field(0.028, description="control period; the testbed's RCCL/MOPER ran at 28 ms")
    clock: Literal["auto", "sim", "wall"] = Field(
        "auto", description="sim when a driver simulates its device, else wall")
    realtime: bool = Field(False, description="ask for SCHED_FIFO and freeze the GC (wall clock)")
    spin: Time | None = Field(None, description="the last part of each wait is spent spinning, not sleeping;"
                                                " default 0.1·period within 0.5–2.5 ms")
    stale_ticks: int = Field(4, ge=1, description="F/T sequence number may stand still this many ticks")
    stale_time: Time = Field(0.05, description="... and at least this long (a 100 Hz sensor at a 2 ms period)")
    max_sample_age: Time = Field(0.15, description="an F/T sample older than this is stale")

    @field_validator("period")
    @classmethod
    def _period(cls, v: float) -> float:
        if v < 0.001:
            raise ValueError("period must be at least 1 ms")
        return v

    @model_validator(mode="after")
    def _spin_within_period(self) -> LoopSettings:
        if self.spin is not None and self.spin > self.period:
            raise ValueError(f"loop.spin ({self.spin * 1e3:g} ms) must not exceed loop.period "
                             f"({self.period * 1e3:g} ms)")
        return self

    @field_validator("spin", "max_sample_age")
    @classmethod
    def _non_negative(cls, v: float | None) -> float | None:
        if v is not None and v < 0:
            raise ValueError("must not be negative")
        return v


class DriverSettings(Section):
    driver: str = Field(description="a name from `ftgrasp drivers`")
    options: dict[str, Any] = Field(default_factory=dict, description="validated by the driver itself")

    @field_validator("driver")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("driver name is empty; run `ftgrasp drivers` for the list")
        return v.strip()


class DriversSettings(Section):
    ft: DriverSettings
    arm: DriverSettings
    gripper: DriverSettings | None = None


# --- frames, payload, processing -----------------------------------------------------------------------
class FrameSettings(Section):
    """A rigid transform: translation ``xyz`` then fixed-axis rotations ``rpy`` (X, then Y, then Z)."""

    xyz: Vec3Length = (0.0, 0.0, 0.0)
    rpy: Vec3Angle = (0.0, 0.0, 0.0)


class SurfaceSettings(Section):
    """The tool surface contact points are sought on, in the tool frame S."""

    shape: Literal["plane", "sphere", "cylinder"] = "plane"
    radius: Length = 0.0
    center: Vec3Length = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)


class ToolSettings(Section):
    flange_to_sensor: FrameSettings = Field(default_factory=FrameSettings,
                                            description="the sensor frame in the flange frame T6")
    flange_to_tool: FrameSettings = Field(
        default_factory=lambda: FrameSettings(xyz=(0.0, 0.0, 0.1624)),
        description="E: the tool frame S (centre of the finger bottoms) in the flange frame")
    surface: SurfaceSettings = Field(default_factory=SurfaceSettings)


class PayloadSettings(Section):
    """What hangs on the sensor: mass and centre of mass in the sensor frame, and the sensor's own offsets.

    ``file`` names a payload file written by ``ftgrasp calibrate`` (relative to the profile); values given
    here override the file's.
    """

    file: str | None = None
    mass: Mass = 0.0
    com: Vec3Length = (0.0, 0.0, 0.0)
    force_offset: tuple[Force, Force, Force] = (0.0, 0.0, 0.0)
    torque_offset: tuple[Torque, Torque, Torque] = (0.0, 0.0, 0.0)

    @field_validator("mass")
    @classmethod
    def _mass(cls, v: float) -> float:
        if v < 0:
            raise ValueError("a mass cannot be negative")
        return v


class BiasSettings(Section):
    samples: int = Field(20, ge=1)
    max_force_spread: Force = Field(2.0, description="refuse to bias when the samples' std exceeds this")
    max_torque_spread: Torque = 0.05


class KalmanSettings(Section):
    model: Literal["constant", "rate"] = "constant"
    process_noise: float = Field(1.0, gt=0, description="per-axis process noise density (SI units)")
    measurement_noise: float = Field(1.0, gt=0, description="per-axis measurement noise std (SI units)")


class FilterSettings(Section):
    kind: Literal["none", "window", "lowpass", "kalman"] = "window"
    window: int = Field(4, ge=1, description="samples averaged by the window filter (LORD: 4)")
    cutoff: Frequency = Field(5.0, gt=0, description="first-order low-pass cutoff")
    kalman: KalmanSettings = Field(default_factory=KalmanSettings)


class GravitySettings(Section):
    compensate: bool = True
    g: tuple[Number, Number, Number] = Field((0.0, 0.0, -9.80665), description="gravity in the base frame, m/s²")


# --- safety --------------------------------------------------------------------------------------------
class WorkspaceSettings(Section):
    """A box around the start pose of the tool frame, in the start tool frame (m)."""

    x: tuple[Length, Length] = (-0.05, 0.05)
    y: tuple[Length, Length] = (-0.05, 0.05)
    z: tuple[Length, Length] = (-0.10, 0.35)

    @field_validator("x", "y", "z")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        # A field validator, so the error names the axis (limits.workspace.x) and shows what was written.
        if v[0] >= v[1]:
            raise ValueError("the lower bound must be below the upper bound")
        return v


class LimitSettings(Section):
    max_force: Force = Field(400.0, gt=0, description="force ceiling, independent of any threshold")
    max_torque: Torque = Field(30.0, gt=0, description="torque ceiling about the tool frame")
    max_speed: Speed = Field(0.05, gt=0, description="largest setpoint translation per second")
    max_angular_speed: AngularSpeed = Field(0.35, gt=0, description="largest setpoint rotation per second")
    workspace: WorkspaceSettings = Field(default_factory=WorkspaceSettings)
    tilt_cone: Angle = Field(0.35, gt=0, description="largest tilt of the tool Z axis from the start")
    max_payload: Mass = Field(2.27, description="the PUMA's payload in motion: 5 lb with gripper and ORU")
    sensor_force_range: Force = Field(1000.0, gt=0, description="a raw force component beyond this is out of range")
    sensor_torque_range: Torque = Field(100.0, gt=0, description="a raw torque component beyond this is out of range")


# --- motions -------------------------------------------------------------------------------------------
class Bounded(Section):
    max_ticks: int = Field(10_000, ge=1, description="every motion has a tick budget")


class ApproachSettings(Bounded):
    """Translational position accommodation (thesis 4.2; appendix FOR_DRIVE_MODE)."""

    @field_validator("direction")
    @classmethod
    def _direction(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if sum(c * c for c in v) < 1e-12:
            raise ValueError("the approach direction must not be zero, e.g. [0, 0, 1] (tool Z)")
        return v

    direction: Vec3 = (0.0, 0.0, 1.0)
    speed: Speed = Field(0.0036, gt=0, description="ΔP per period = speed × period (appendix for_drive 0.1 mm)")
    force_threshold: Force = Field(69.5, gt=0, description="FOR_THRESHOLD, 50 FTU")
    max_distance: Length = Field(0.3, gt=0)
    position_tolerance: Length = Field(1e-5, gt=0)
    stall_fraction: Number = Field(
        0.01, description="contact is also declared at (1 − this)·threshold: the law slows to zero exactly at the"
                          " threshold, so without overshoot it would only approach it")
    # 50 FTU, FOR_THRESHOLD itself: until contact the force along the approach stays below 50 FTU, so a sideways
    # force of 50 FTU means a contact normal more than 45° off the approach axis (a side face, not the part ahead).
    # The top tilted by Table 3.1's largest bound, 11.1°, leans only tan 11.1° = 0.2 of the axial force sideways.
    max_lateral_force: Force = Field(
        69.5, gt=0, description="a force across the approach direction at which the approach fails (a face met"
                                " sideways). 50 FTU, FOR_THRESHOLD: below contact the axial force is under 50 FTU,"
                                " so this much sideways is a contact normal over 45° off the axis, where Table 3.1's"
                                " largest tilt (11.1°) leans only 0.2 of the axial force sideways")


class BackdriveSettings(Bounded):
    """Relieve contact forces by backing along the approach direction (thesis 4.4)."""

    speed: Speed = Field(0.0036, gt=0, description="back_drive per period = speed × period")
    force_threshold: Force = Field(-11.12, le=0, description="BACK_THRESHOLD, −8 FTU: stop when δF relieves to this")
    max_distance: Length = Field(0.01, gt=0)
    # 100 FTU, twice FOR_THRESHOLD: the backdrive starts from the contact's overshoot, about 500 % of 50 FTU on the
    # testbed (6.5.2); on a top tilted by Table 3.1's 11.1° that leans 250·tan 11.1° = 49 FTU sideways. Twice
    # that margin lets a relieving contact pass and stops a finger dragged along a face as the tool backs off.
    max_lateral_force: Force = Field(
        139.0, gt=0, description="a force across the approach direction at which the backdrive fails (a finger"
                                 " dragged along a face). 100 FTU: the testbed's 500 % overshoot of 50 FTU on a top"
                                 " tilted by Table 3.1's 11.1° leans 49 FTU sideways; this is about twice that")
    # The relieve step's fallback (ftgrasp.strategy.approach.relieve_contact): a backdrive that ends without relief
    # leaves the tool pressing; a position move then backs it off along −approach until the force is below
    # |force_threshold|. 10 mm, the backdrive's own max_distance default: at the twin's 200 N/mm contact stiffness
    # the 400 N force ceiling (limits.max_force) is 2 mm deep, so 10 mm clears any contact the limits allow.
    back_off_distance: Length = Field(
        0.01, gt=0, description="relieve: a backdrive that ends without relief is followed by a position move back"
                                " along −approach (motions.move speed) up to this far, until the force is at most"
                                " |force_threshold|")


class LevelSettings(Bounded):
    """Rotational position accommodation about the contact point (thesis 4.3, 5.3.2)."""

    angular_speed: AngularSpeed = Field(0.0175, gt=0, description="ΔR per period = angular speed × period")
    torque_threshold: Torque = Field(1.766, gt=0, description="ROT_THRESHOLD, 200 torque units")
    max_angle: Angle = Field(0.35, gt=0)
    min_force: Force = Field(5.0, description="contact force below which no contact point is identified")
    samples: int = Field(40, ge=1, description="static samples averaged for contact identification")
    max_friction: Number | None = Field(
        None, gt=0, description="refuse a contact whose force leans from the finger-bottom plane's normal by more "
                                "than atan(max_friction): a contact off the plane (a 45° finger flank) leans at "
                                "least 45° − atan(μ); null (the default): no such check, because on the twin a "
                                "corner of the plate on a block tilted 10° already leans 24° (the arm yields "
                                "sideways and friction takes the load), inside a flank's range for steel's μ 0.4")
    flush_window: int = Field(
        10, ge=1, description="ticks over which the settle stage averages the torques before it calls the face flush"
                              " (0.28 s at 28 ms: force readings come in whole FTU, 0.23 N·m about the face at the"
                              " tool's 162 mm length, so one reading cannot tell)")
    flush_band: Number = Field(
        1.0 / 16.0, gt=0, lt=1, description="the flush band as a fraction of torque_threshold (1/16: 0.11 N·m for"
                                           " the thesis's 1.766 N·m); it sets how close to flush the settle stage"
                                           " ends, not where: its fixed point is the flush face")
    turn_stall: Number = Field(
        0.05, gt=0, lt=1, description="the turn also ends once the axes still turning have slowed to this fraction"
                                      " of ΔR: the law slows to zero at the threshold, so without overshoot it only"
                                      " approaches it, and an axis with a tiny share of the turn would crawl")


class ForceFeedbackSettings(Bounded):
    """Direct force feedback (thesis 4.5): p += K_f·f, r += K_t·t on the selected axes."""

    force_gain: tuple[ForceGain, ForceGain, ForceGain] = (2e-5, 2e-5, 2e-5)
    torque_gain: tuple[TorqueGain, TorqueGain, TorqueGain] = (2e-3, 2e-3, 2e-3)
    select: tuple[bool, bool, bool, bool, bool, bool] = (True, True, True, True, True, True)
    settle_force: Force = Field(2.0, gt=0)
    settle_torque: Torque = Field(0.05, gt=0)
    settle_ticks: int = Field(10, ge=1)


class GraspSettings(Bounded):
    """Inward finger motion (thesis 5.4; `ftgrasp.control.grasp.FingerClose`): direct force feedback while the
    gripper closes, Z tracking the fingers on the grooves' 45° flanks.

    Gains per tick. A pneumatic jaw on a 45° flank pushes with its whole force whatever the offset, so the arm
    sees a force that does not shrink as it aligns until its own compliance (about 30 N/mm on the twin's PUMA)
    takes it up; the gains keep K·F_jaw within a fraction of a millimetre per tick, where the servo's lag cannot
    overshoot the seat: 5e-6 m/N moves 0.4 mm per tick under a 78 N jaw and gives a loop gain K·k_arm = 0.15."""

    force_gain: tuple[ForceGain, ForceGain, ForceGain] = (5e-6, 5e-6, 5e-6)
    torque_gain: tuple[TorqueGain, TorqueGain, TorqueGain] = (5e-5, 5e-5, 5e-5)
    select: tuple[bool, bool, bool, bool, bool, bool] = (True, True, True, True, True, True)
    follow: Number = Field(1.0, ge=0, description="Z tracking: Z moves this × each finger's X travel on a flank")
    engage_force: Force = Field(5.0, ge=0, description="a Z residual beyond this means a wedge rides a flank")
    settle_force: Force = Field(15.0, gt=0, description="closed once the residual force is within this")
    settle_torque: Torque = Field(0.5, gt=0, description="and the residual torque within this")
    settle_ticks: int = Field(10, ge=1, description="for this many ticks, with the fingers stopped")
    stopped_speed: Speed = Field(7e-4, gt=0, description="the fingers have stopped below this opening rate")
    max_speed: Speed = Field(0.01, gt=0, description="largest setpoint translation per second while closing")
    max_angular_speed: AngularSpeed = Field(0.1, gt=0, description="largest setpoint rotation per second")


class MoveSettings(Bounded):
    """Position moves: interpolated setpoint streams through the same loop and limits."""

    speed: Speed = Field(0.02, gt=0)
    angular_speed: AngularSpeed = Field(0.2, gt=0)
    acceleration: float = Field(0.1, gt=0, description="m/s² (and rad/s² for rotations)")
    shape: Literal["trapezoid", "minimum_jerk"] = "minimum_jerk"


class MotionSettings(Section):
    approach: ApproachSettings = Field(default_factory=ApproachSettings)
    backdrive: BackdriveSettings = Field(default_factory=BackdriveSettings)
    level: LevelSettings = Field(default_factory=LevelSettings)
    force_feedback: ForceFeedbackSettings = Field(default_factory=ForceFeedbackSettings)
    grasp: GraspSettings = Field(default_factory=GraspSettings)
    move: MoveSettings = Field(default_factory=MoveSettings)


# --- the strategy --------------------------------------------------------------------------------------
class PoseErrorSettings(PoseError, Section):
    """A pose error of the fixture on each axis: dx, dy, dz (m) and rx, ry, rz (rad)."""


def _table_3_1() -> PoseErrorSettings:
    # Thesis Table 3.1: the largest single-axis error the finger/lug design tolerates.
    return PoseErrorSettings(dx=0.0094, dy=0.0086, dz=0.00635, rx=0.19373, ry=0.10996, rz=0.15010)


class StrategySettings(Section):
    """The grasp's steps and checks (thesis chapter 5, 3.3).

    ``tolerances`` are the finger/lug design's single-axis error bounds (Table 3.1) in the lug frame: a contact
    further than ``dz`` from where the lug should be, a levelling turn beyond ``rx``/``ry``, or a seated pose
    beyond any bound fails the grasp, because beyond them the design guarantees no grasp and the wrench of a
    failed grasp can look like a good one's (3.3). ``opening_window`` is the finger opening a seated lug gives."""

    approach_height: Length = Field(0.05, description="approach point above the lug frame (thesis 5.2)")
    opening_window: tuple[Length, Length] = Field(
        (0.0, 1.0), description="finger opening a seated lug gives; outside it the grasp failed (3.3)")
    tolerances: PoseErrorSettings = Field(default_factory=_table_3_1,
                                          description="Table 3.1: beyond these the grasp is reported failed")
    seat_offset: Length = Field(0.0, description="seated finger bottoms above the lug top (the grooves set it)")
    seat_lift_tolerance: Length = Field(
        0.15e-3, gt=0, description="with end switches only, verify wants the tool lifted seat_offset ± this off the "
                                   "lug top by the closing jaws (at most half seat_offset): the lug's 0.15 mm fit "
                                   "of wedges and ridges in their grooves; a jaw further than the fit from its seat "
                                   "has a 45° flank off the lug's, as much in Z")
    contact_reach: tuple[Length, Length] = Field(
        (0.057, 0.033), description="how far along X and Y from S's axis the finger bottoms meet the lug top: a "
                                    "lug tilted within rx, ry is met up to this far out, higher or lower")
    gripper_timeout: Time = Field(5.0, gt=0, description="longest wait for the fingers to open or close")
    back_off: Length = Field(0.02, ge=0, description="release: back off along −Z of the tool before departing")


class CalibrateSettings(Section):
    """`ftgrasp calibrate`: payload identification from static readings in several orientations."""

    poses: int = Field(6, ge=3, description="orientations, the start included")
    cone: Angle = Field(0.34, gt=0, le=math.pi / 2,
                        description="largest tilt from the start (must fit inside limits.tilt_cone)")
    samples: int = Field(150, ge=1, description="readings averaged per pose (6 poses × 150 meet 1 % mass)")
    settle: Time = Field(0.5, description="wait after each move before sampling")
    lift: Length = Field(0.03, description="back off along −Z of the tool first, so a tilted tool clears the part")


class RecordSettings(Section):
    out: str = "sessions"
    figures: bool = True


class Profile(Section):
    """A whole parameter profile."""

    name: str = "unnamed"
    description: str = ""
    loop: LoopSettings = Field(default_factory=LoopSettings)
    drivers: DriversSettings
    tool: ToolSettings = Field(default_factory=ToolSettings)
    payload: PayloadSettings = Field(default_factory=PayloadSettings)
    bias: BiasSettings = Field(default_factory=BiasSettings)
    filter: FilterSettings = Field(default_factory=FilterSettings)
    gravity: GravitySettings = Field(default_factory=GravitySettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    motions: MotionSettings = Field(default_factory=MotionSettings)
    strategy: StrategySettings = Field(default_factory=StrategySettings)
    calibrate: CalibrateSettings = Field(default_factory=CalibrateSettings)
    record: RecordSettings = Field(default_factory=RecordSettings)

    def dump(self, units: bool = True) -> dict[str, Any]:
        """The resolved profile as plain data; with ``units`` every quantity is a string with its unit."""
        return self.model_dump(mode="json", context={"units": units})


# --- loading -------------------------------------------------------------------------------------------
def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such profile file") from None
    except IsADirectoryError:
        raise ProfileError(f"{path}: is a folder, not a profile file") from None
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not UTF-8 text; a profile is a YAML file") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read the profile ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ProfileError(f"{path}:{where}: YAML syntax error: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a profile must be a mapping of sections, got {type(data).__name__}")
    return data


def find_profile(name: str, relative_to: Path | None = None) -> Path:
    """Resolve a profile name or path: an existing file, a file next to ``relative_to``, or a shipped one."""
    candidates: list[Path] = []
    raw = Path(name).expanduser()
    names = [raw] if raw.suffix in (".yaml", ".yml") else [raw, raw.with_name(raw.name + ".yaml")]
    for n in names:
        if relative_to is not None and not n.is_absolute():
            candidates.append(relative_to / n)
        candidates.append(n)
        if not n.is_absolute():
            candidates.append(SHIPPED / n)
    for c in candidates:
        if c.is_file():
            return c.resolve()
    shipped = ", ".join(sorted(p.stem for p in SHIPPED.glob("*.yaml"))) or "none"
    raise ProfileError(f"profile {name!r} not found (looked for {', '.join(str(c) for c in candidates[:3])}); "
                       f"shipped profiles: {shipped}")


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` onto ``base``: mappings merge key by key, anything else replaces."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _drop_options_of_replaced_drivers(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """A layer that names a different driver for a role starts that role afresh: the options of the parent's
    driver mean nothing to the new one (a Robotiq port is not an option of the spring cell)."""
    base_drivers, over_drivers = base.get("drivers"), over.get("drivers")
    if not isinstance(base_drivers, dict) or not isinstance(over_drivers, dict):
        return base
    out = copy.deepcopy(base)
    for role, settings in over_drivers.items():
        old = base_drivers.get(role)
        if (isinstance(settings, dict) and isinstance(old, dict) and "driver" in settings
                and settings["driver"] != old.get("driver")):
            out["drivers"][role] = {}
    return out


def _load_layers(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    if path in chain:
        cycle = " → ".join(p.name for p in (*chain, path))
        raise ProfileError(f"{chain[-1]}: extends: forms a cycle ({cycle})")
    data = _read_yaml(path)
    payload = data.get("payload")
    if isinstance(payload, dict) and isinstance(payload.get("file"), str) and payload["file"].strip():
        # A payload file is relative to the profile that names it, not to whichever profile extends it.
        file = Path(payload["file"]).expanduser()
        payload["file"] = str(file if file.is_absolute() else (path.parent / file))
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or not parent.strip():
        raise ProfileError(f"{path}: extends: expected the name or path of another profile, got {parent!r}")
    try:
        parent_path = find_profile(parent, relative_to=path.parent)
    except ProfileError as exc:
        raise ProfileError(f"{path}: extends: {exc}") from None
    parent_data = _load_layers(parent_path, (*chain, path))
    return merge(_drop_options_of_replaced_drivers(parent_data, data), data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``key.path=value`` into its path and its YAML-read value."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ProfileError(f"--set {text!r}: expected key.path=value, e.g. --set motions.approach.speed='3.6 mm/s'")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError:
        parsed = value
    return key.split("."), parsed


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    out = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        if len(path) == 3 and path[0] == "drivers" and path[2] == "driver":
            out = _drop_options_of_replaced_drivers(out, {"drivers": {path[1]: {"driver": value}}})
        node = out
        for i, part in enumerate(path[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                where = ".".join(path[: i + 1])
                raise ProfileError(f"--set {text!r}: {where} is a value ({nxt!r}), not a section")
            node = nxt
        node[path[-1]] = value
    return out


def _model_at(loc: tuple[int | str, ...], root: type[BaseModel] | None = None) -> type[BaseModel] | None:
    """The section model that owns the key at ``loc`` under ``root`` (for "did you mean" hints)."""
    model: type[BaseModel] | None = root or Profile
    for part in loc[:-1]:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        candidates = [ann, *getattr(ann, "__args__", ())]
        model = next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)), None)
    return model


def format_validation_error(source: str, exc: ValidationError, limit: int = 3,
                            model: type[BaseModel] | None = None) -> str:
    """One line per problem (at most ``limit``): file, key path, bad value, expected form.

    ``model`` is the schema that was validated (default `Profile`), where "did you mean" looks for keys.
    """
    lines = []
    errors = exc.errors(include_url=False)
    for err in errors[:limit]:
        loc = tuple(err["loc"])
        key = ".".join(str(p) for p in loc) or "(top level)"
        kind = err["type"]
        value = err.get("input")
        if kind == "extra_forbidden":
            owner = _model_at(loc, model)
            known = list(owner.model_fields) if owner is not None else []
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else (
                f"; known keys here: {', '.join(known)}" if known else "")
            lines.append(f"{source}: {key}: unknown key{hint}")
        elif kind == "missing":
            lines.append(f"{source}: {key}: required but missing")
        else:
            msg = err["msg"].removeprefix("Value error, ")
            # A quantity error already quotes the value it could not use.
            shown = "" if isinstance(value, dict) or kind == "quantity" else f" (got {value!r})"
            lines.append(f"{source}: {key}: {msg}{shown}")
    if len(errors) > limit:
        lines.append(f"{source}: ... and {len(errors) - limit} more")
    return "\n".join(lines)


def _resolve_payload_file(data: dict[str, Any], base_dir: Path, source: str) -> dict[str, Any]:
    payload = data.get("payload")
    if not isinstance(payload, dict) or not payload.get("file"):
        return data
    file = Path(str(payload["file"])).expanduser()
    if not file.is_absolute():
        file = base_dir / file
    loaded = _read_yaml(file) if file.is_file() else None
    if loaded is None:
        raise ProfileError(f"{source}: payload.file: {file} not found; run `ftgrasp calibrate` to write it")
    loaded.pop("file", None)
    allowed = set(PayloadSettings.model_fields) - {"file"}
    extra = set(loaded) - allowed - {"fit"}
    if extra:
        raise ProfileError(f"{file}: unknown payload keys {sorted(extra)}; expected {sorted(allowed)}")
    loaded.pop("fit", None)
    out = dict(data)
    out["payload"] = {**loaded, **payload, "file": str(file)}
    return out


def load_profile(name_or_path: str | Path | None = None, overrides: list[str] | None = None) -> Profile:
    """Load, layer, override and validate a profile. Raises `ProfileError` with a one- or two-line message."""
    path = find_profile(str(name_or_path or DEFAULT_PROFILE))
    data = _load_layers(path, ())
    data = apply_overrides(data, list(overrides or []))
    data = _resolve_payload_file(data, path.parent, str(path))
    data.setdefault("name", path.stem)
    if "twin" in data:
        raise ProfileError(f"{path}: twin: the twin's settings are its drivers' options now: the scene, its pose "
                           "error and seed under drivers.ft.options.scene (name, error, seed, error_fraction, "
                           "pin_position), the seated start as drivers.arm.options.start (`ftgrasp profile show "
                           "--drivers` lists them)")
    try:
        return Profile.model_validate(data)
    except ValidationError as exc:
        raise ProfileError(format_validation_error(str(path), exc)) from None
