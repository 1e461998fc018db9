"""Parameter profiles: the YAML schema, ``extends:`` layering, ``--set`` overrides and error messages.

A profile is a YAML mapping validated by `Profile`. Every physical value may be written with units
(``50 FTU``, ``3.6 mm/s``, ``28 ms``, ``11.1 deg``) or as a plain number in its SI unit; inside the program
everything is SI. Unknown keys are errors, so a typo never falls back to a default silently.

Layering: ``extends: NAME`` loads NAME first (a path relative to this file, or a profile shipped in
``profiles/``) and merges this file over it key by key (mappings merge, everything else replaces).
Overrides ``key.path=value`` from the command line are applied last; the value is read as YAML (``[0, 0, 1]``,
``true``, ``3.6 mm/s``).

Beyond the schema a profile is held to a plausibility envelope for a PUMA-class cell (`ENVELOPE`, widened only
key by key with ``envelope.widen``) and to the laws between its keys (`cross_problems`); files and overrides are
read within size, depth and alias limits (`safe_load`). docs/envelope.md lists every bound with its source.
"""

from __future__ import annotations

import contextlib
import copy
import difflib
import math
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from ftgrasp.errors import ProfileError
from ftgrasp.quantities import (
    Angle,
    AngularSpeed,
    CountsAreNumbers,
    Force,
    ForceGain,
    Frequency,
    Length,
    Mass,
    Number,
    PoseError,
    Speed,
    Stiffness,
    Time,
    Torque,
    TorqueGain,
    Vec3,
    Vec3Angle,
    Vec3Length,
)
from ftgrasp.units import clip, shown, to_si

#: Where the profiles shipped with ftgrasp live (a source checkout or an editable install).
SHIPPED = Path(__file__).resolve().parent.parent / "profiles"
DEFAULT_PROFILE = "twin"

# --- what a profile may be at all ------------------------------------------------------------------------
# Profiles are small hand-written files (thesis.yaml, the largest shipped, is 5 kB, 4 levels deep, no anchors).
# These caps are far above any real one and far below what hurts: a 448-byte alias bomb expands to gigabytes,
# a 500-deep list overflows the YAML composer's recursion.
MAX_PROFILE_BYTES = 256 * 1024
MAX_YAML_DEPTH = 24          # mappings and lists nested at most this deep (after --set, too)
MAX_YAML_ALIASES = 64        # *alias references per document
MAX_YAML_NODES = 20_000      # values in the document with every alias expanded
MAX_EXTENDS = 16             # layers in an extends: chain
MAX_NAME = 80                # a profile's name, a driver's name, a --set key's part
MAX_OVERRIDE = 4096          # characters of one --set
#: Counts a profile sizes buffers or loops with (samples averaged, settle windows): beyond this the program
#: would allocate or wait without bound, whatever a lab knows; not part of the widenable envelope.
MAX_COUNT = 100_000
#: Every motion's tick budget: 10⁶ ticks are 7.8 h at the testbed's 28 ms.
MAX_TICKS = 1_000_000


class _LimitedLoader(yaml.SafeLoader):
    """PyYAML's safe loader with a depth, an alias and a node budget, checked while composing (before anything
    is built), so a hostile file fails fast with one line instead of exhausting memory or the stack."""

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._aliases = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                raise _YamlLimit(f"more than {MAX_YAML_ALIASES} aliases (*name); a profile needs none")
        self._nodes += 1
        if self._nodes > MAX_YAML_NODES:
            raise _YamlLimit(f"more than {MAX_YAML_NODES} values")
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _YamlLimit(f"nested deeper than {MAX_YAML_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


    def compose_mapping_node(self, anchor: Any) -> Any:
        # PyYAML keeps the last of two equal keys: a profile's second `loop:` would silently replace the first.
        # Checked as composed, on the keys as written: a merge (<<) adds its keys to the node later, which may
        # then be overridden there, as YAML means.
        node = super().compose_mapping_node(anchor)
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key: Any = (key_node.tag, key_node.value)
            with contextlib.suppress(Exception):  # 1 and 0x1, yes and true, 1 and 1.0, ~ and null: one key once read
                built = self.construct_object(key_node)
                hash(built)
                key = ("value", built)
            if key in seen:
                first = seen[key].start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {clip(repr(key_node.value), 60)} (first at line {first.line + 1}): "
                    "the later would silently replace the first", key_node.start_mark)
            seen[key] = key_node
        return node


class _YamlLimit(Exception):
    """A YAML document beyond `_LimitedLoader`'s budget."""


def read_limited(path: Path, kind: str = "profile") -> str:
    """The text of the ``kind`` file ``path``, read at most `MAX_PROFILE_BYTES` at a time whatever its size says:
    `ProfileError` for a missing file, a folder, anything not a regular file (a device such as /dev/zero, which
    never ends; a pipe, which waits for a writer), one too large, or not UTF-8."""
    import stat

    try:
        info = path.stat()
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such {kind} file") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read the {kind} ({exc.strerror or exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise ProfileError(f"{path}: is a folder, not a {kind} file")
    if not stat.S_ISREG(info.st_mode):
        raise ProfileError(f"{path}: not a regular file (a device, a pipe or a socket); a {kind} is a YAML file")
    too_large = f"{path}: more than a {kind} may have ({MAX_PROFILE_BYTES} bytes)"
    if info.st_size > MAX_PROFILE_BYTES:
        raise ProfileError(too_large)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_PROFILE_BYTES + 1)
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read the {kind} ({exc.strerror or exc})") from None
    if len(data) > MAX_PROFILE_BYTES:
        raise ProfileError(too_large)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not UTF-8 text; a {kind} is a YAML file") from None


def safe_load(text: str, where: str, kind: str = "profile") -> Any:
    """Parse YAML ``text`` (a ``kind`` of file: a profile, a design) within the size, depth, alias and node budget;
    `ProfileError` naming ``where``."""
    if len(text) > MAX_PROFILE_BYTES:
        raise ProfileError(f"{where}: {len(text)} characters, more than a {kind} may have ({MAX_PROFILE_BYTES})")
    try:
        data = yaml.load(text, Loader=_LimitedLoader)  # a SafeLoader subclass
    except _YamlLimit as exc:
        raise ProfileError(f"{where}: refused: {exc}") from None
    except RecursionError:
        raise ProfileError(f"{where}: refused: nested too deeply") from None
    check_shape(data, where)
    return data


def check_shape(data: Any, where: str) -> None:
    """Refuse data nested deeper than `MAX_YAML_DEPTH` or with more than `MAX_YAML_NODES` values once aliases
    are expanded (the loader counts an alias once; what it points to may be shared many times over)."""
    budget = MAX_YAML_NODES
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        budget -= 1
        if budget < 0:
            raise ProfileError(f"{where}: refused: more than {MAX_YAML_NODES} values (aliases expanded)")
        if depth > MAX_YAML_DEPTH:
            raise ProfileError(f"{where}: refused: nested deeper than {MAX_YAML_DEPTH} levels")
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values())
            stack.extend((k, depth + 1) for k in node if not isinstance(k, str | int | float | bool))
        elif isinstance(node, list | tuple):
            stack.extend((v, depth + 1) for v in node)


class Section(CountsAreNumbers):
    """Base of every profile section: unknown keys are errors, values are validated on assignment too, and a
    count is a whole number, not a boolean (`CountsAreNumbers`)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


# --- loop and drivers ----------------------------------------------------------------------------------
class LoopSettings(Section):
    period: Time = Field(0.028, description="control period; the testbed's RCCL/MOPER ran at 28 ms")
    clock: Literal["auto", "sim", "wall"] = Field(
        "auto", description="sim when a driver simulates its device, else wall")
    realtime: bool = Field(False, description="ask for SCHED_FIFO and freeze the GC (wall clock)")
    spin: Time | None = Field(None, description="the last part of each wait is spent spinning, not sleeping;"
                                                " default 0.1·period within 0.5–2.5 ms")
    stale_ticks: int = Field(4, ge=1, le=MAX_COUNT, description="F/T sequence number may stand still this many ticks")
    stale_time: Time = Field(0.05, description="... and at least this long (a 100 Hz sensor at a 2 ms period)")
    max_sample_age: Time = Field(0.15, gt=0, description="an F/T sample older than this is stale (above 0: no sample "
                                                         "is younger than its own read, so 0 would stop every run "
                                                         "on its first tick)")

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

    @field_validator("spin")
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
        if len(v.strip()) > MAX_NAME or not v.strip().isprintable():
            raise ValueError(f"a driver name is at most {MAX_NAME} printable characters; run `ftgrasp drivers` "
                             "for the list")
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

    @model_validator(mode="after")
    def _curved_has_a_radius(self) -> SurfaceSettings:
        # A sphere or cylinder of no radius, or a cylinder about no axis, is no surface (sensing.contact refuses it
        # when levelling begins; here it is refused at load).
        if self.shape != "plane" and not self.radius > 0:
            raise ValueError(f"a {self.shape} needs a radius above 0 (tool.surface.radius)")
        if self.shape == "cylinder" and sum(c * c for c in self.axis) < 1e-12:
            raise ValueError("a cylinder needs an axis that is not zero (tool.surface.axis)")
        return self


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
    samples: int = Field(20, ge=1, le=MAX_COUNT)
    max_force_spread: Force = Field(2.0, gt=0, description="refuse to bias when the samples' std exceeds this")
    max_torque_spread: Torque = Field(0.05, gt=0)
    # ftgrasp tare: a reading this far from what the payload model or the kept tare says it should be is a contact.
    # 4 FTU is half the thesis's smallest force threshold (BACK_THRESHOLD, 8 FTU), so a contact the backdrive would
    # answer is never tared away; the torque is a tenth of ROT_THRESHOLD (200 LTU, 1.766 N·m).
    contact_force: Force = Field(5.56, gt=0, description="tare: refused as in contact beyond this force difference")
    contact_torque: Torque = Field(0.177, gt=0, description="tare: refused as in contact beyond this torque difference")


class KalmanSettings(Section):
    model: Literal["constant", "rate"] = "constant"
    process_noise: float = Field(1.0, gt=0, description="per-axis process noise density (SI units)")
    measurement_noise: float = Field(1.0, gt=0, description="per-axis measurement noise std (SI units)")


class FilterSettings(Section):
    kind: Literal["none", "window", "lowpass", "kalman"] = "window"
    window: int = Field(4, ge=1, le=MAX_COUNT, description="samples averaged by the window filter (LORD: 4)")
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


class WatchdogSettings(Section):
    """The per-tick watchdog's thresholds (`ftgrasp.watchdog`), beside ``loop.stale_*`` and ``max_sample_age``."""

    # 10: a moving testbed sensor's counts carry ±1 count of noise on each axis (bench/twin_fidelity.py: 2-3 FTU
    # peak at 3.6 mm/s); six axes exactly repeated ten times running is then vanishingly rare, while at rest, with
    # under a count of noise, whole counts do repeat (hence frozen_travel): over the twin's long grasps (tests/
    # test_lug.py -m long, measured) all six repeat up to 13 times at rest, and no run of repeats spans 0.5 mm of
    # travel. 10 ticks at 28 ms is 0.28 s, 1 mm of the thesis's 3.6 mm/s approach: 0.2 mm into the twin's 200 N/mm
    # contact, 40 N.
    frozen_samples: int = Field(
        10, ge=2, description="new F/T samples with all six axes exactly identical, while the tool moves, that make"
                              " the wrench frozen: a moving sensor's ±1 count noise makes ten such repeats"
                              " vanishingly rare")
    # 0.5 mm: half of what the thesis's approach (0.1 mm per 28 ms tick) travels over frozen_samples; slower
    # than that the twin's vibration noise (1100 N per m/s of tool speed, sensor_model.py) is under a count.
    frozen_travel: Length = Field(
        0.0005, gt=0, description="how far the tool must move over those samples for the check to apply (at rest a"
                                  " sensor's whole counts may repeat): half the thesis approach's 0.1 mm a tick over"
                                  " ten ticks")
    # Stamps and the controller's clock share one time base (hal.WrenchSample: time.monotonic() for a device, the
    # simulation's time for a simulated one), so a good sample is never ahead; 1 ms allows rounding of simulated
    # times and is 1/28 of the testbed's period.
    max_stamp_lead: Time = Field(
        0.001, ge=0, description="an F/T stamp further ahead of the clock than this is from another clock (stamps"
                                 " and the clock share one time base: a good sample is never ahead)")
    # 10 mm: three ticks of the setpoint at limits.max_speed (3 × 1.4 mm), the twin's servo lag at that speed
    # (2ζv/ω ≈ 1.1 mm at 9 Hz), and about seven times the largest error measured on the twin: 1.44 mm (a 50 mm/s
    # move, tests/test_lug.py), 0.26 mm over the long grasps (-m long).
    max_following_error: Length = Field(
        0.010, gt=0, description="the measured tool frame further than this from the last setpoint is an arm not"
                                 " following: three ticks at limits.max_speed, the servo's lag and margin")
    # 3 deg: three ticks at limits.max_angular_speed (3 × 0.56°) and margin; the twin's largest measured: 0.10°.
    max_following_angle: Angle = Field(
        math.radians(3.0), gt=0, description="the measured tool frame turned further than this from the last"
                                             " setpoint is an arm not following: three ticks at"
                                             " limits.max_angular_speed and margin")
    # On top of limits.max_speed over the tick, for the servo catching up a following error or a contact letting
    # go; on the twin the measured tool never moved faster than limits.max_speed over a tick (largest 1.30 mm in
    # 28 ms, tests/test_lug.py), so 2 mm is margin, and 0.5 m in a tick is far beyond it.
    max_pose_jump: Length = Field(
        0.002, gt=0, description="the measured tool may move limits.max_speed × the time since the last reading plus"
                                 " this between two ticks; more is a jump of the reading, not the arm")
    max_turn_jump: Angle = Field(
        math.radians(1.0), gt=0, description="the same for rotation: limits.max_angular_speed × the time plus this")
    # 250 ms: above what the drivers' own reply timeouts add up to on a loaded machine (tests/test_hil.py relaxes
    # them to 50 ms for the F/T poll and 100 ms for the arm's PDOs, and its reads took up to 103 ms beside another
    # test process, measured), and half the 0.5 s of a stalled read, which then faults on its own tick.
    max_read_time: Time = Field(
        0.25, gt=0, description="a tick whose reads (F/T, arm, gripper) take longer than this acts on stale readings"
                                " and keeps the loop from its rate: above the drivers' own reply timeouts")
    # 0.5 s: late wakes come in runs where driver threads share the interpreter (its lock switches every 5 ms,
    # beyond WallClock's 2 ms tolerance): measured up to 8 deadlines in a row (224 ms at 28 ms) in tests/test_hil.py's
    # wire-format dry run with its emulators in the process and another test process beside it; this is about
    # twice that. A stall of the whole process for longer (swap, a stopped VM) faults on the tick after it.
    max_overrun_time: Time = Field(
        0.5, gt=0, description="deadlines skipped in a row (no tick run between them) for longer than this are a"
                               " fault: about twice the runs of late wakes measured with driver threads sharing the"
                               " interpreter under load")
    gripper_pressure: bool = Field(
        True, description="a supply pressure loss on any tick of any motion is a fault (false: only the steps' own"
                          " checks between motions see it)")


# --- motions -------------------------------------------------------------------------------------------
class Bounded(Section):
    max_ticks: int = Field(10_000, ge=1, le=MAX_TICKS, description="every motion has a tick budget")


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
        0.01, ge=0, lt=1,
        description="contact is also declared at (1 − this)·threshold: the law slows to zero exactly at the"
                    " threshold, so without overshoot it would only approach it")
    # 50 FTU, FOR_THRESHOLD itself: until contact the force along the approach stays below 50 FTU, so a sideways
    # force of 50 FTU means a contact normal more than 45° off the approach axis (a side face, not the part ahead).
    # The top tilted by Table 3.1's largest bound, 11.1°, leans only tan 11.1° = 0.2 of the axial force sideways.
    max_lateral_force: Force = Field(
        69.5, gt=0, description="a force across the approach direction at which the approach fails (a face met"
                                " sideways). 50 FTU, FOR_THRESHOLD: below contact the axial force is under 50 FTU,"
                                " so this much sideways is a contact normal over 45° off the axis, where Table 3.1's"
                                " largest tilt (11.1°) leans only 0.2 of the axial force sideways")
    # ftgrasp's approach (ftgrasp.control.contact): fast where the part cannot be, then a contact speed from a peak
    # budget, the cell's delays and the contact stiffness. "constant" is the thesis's law: `speed` all the way.
    schedule: Literal["budget", "constant"] = Field(
        "budget", description="budget: free_speed short of the fixture's uncertainty band (strategy.approach_height −"
                              " the Z tolerance), then the contact speed the peak budget allows; constant: the"
                              " thesis's law, `speed` all the way")
    free_speed: Speed = Field(0.02, gt=0, description="budget schedule: the speed where the part cannot be")
    peak_force: Force | None = Field(
        None, gt=0, description="budget schedule: the worst-case contact peak the contact speed is chosen for"
                                " (null: 1.75 × force_threshold)")
    contact_stiffness: Stiffness = Field(
        3e6, gt=0, description="budget schedule: the contact stiffness assumed until a contact has shown its own"
                               " (the stiffest of metal on metal through a PUMA-class wrist, 3e6 N/m)")
    min_speed: Speed = Field(0.0002, gt=0, description="budget schedule: the slowest contact speed")
    contact_damping: float = Field(0.0, ge=0, description="budget schedule: the contact's damping (N·s/m): while"
                                                          " the tool still moves at v it adds damping × v")
    sensing_delay: Time | None = Field(
        None, ge=0, description="budget schedule: the time from a force at the tool to the sample showing it (null:"
                                " the samples' measured age + the filtering's ramp lag; `ftgrasp check` measures it)")
    arm_lag: Time = Field(0.0, ge=0, description="budget schedule: the arm's stop lag assumed until the approach has"
                                                 " measured it braking from free_speed (its overtravel over the speed)")
    # A 10 Hz servo's time constant, 1 / (2π · 10 Hz): how long an arm runs on at its speed once its setpoint
    # reverses. The twin's PUMA runs on for about 4 ms (twin.yaml).
    run_on: Time = Field(0.016, ge=0, description="budget schedule: how long the arm runs on at its speed after the"
                                                  " brake (its servo's response), which the contact's peak keeps")
    rate_detection: bool = Field(True, description="declare contact on a rise of the force along the approach beyond"
                                                   " rate_sigmas × the free-space noise (and rate_floor)")
    rate_sigmas: Number = Field(6.0, gt=0, description="the rise that declares contact, in free-space standard"
                                                       " deviations")
    rate_floor: Force = Field(5.0, gt=0, description="the least rise that declares contact")
    rate_window: int = Field(32, ge=8, le=MAX_COUNT, description="free-space samples the noise is measured over")


class HoldSettings(Section):
    """After contact: the force-regulated hold (ftgrasp.control.contact.ContactHold) instead of a frozen setpoint."""

    force: Force | None = Field(None, gt=0, description="the force held (null: motions.approach.force_threshold)")
    tolerance: Number = Field(0.1, gt=0, lt=1, description="settled within this fraction of the held force")
    max_time: Time = Field(3.0, gt=0, description="the hold fails when the force has not settled by then")
    learn_stiffness: bool = Field(True, description="the stiffness a hold measures replaces"
                                                    " motions.approach.contact_stiffness for the session's later"
                                                    " approaches")


class BackdriveSettings(Bounded):
    """Relieve contact forces by backing along the approach direction (thesis 4.4)."""

    speed: Speed = Field(0.0036, gt=0, description="back_drive per period = speed × period")
    force_threshold: Force = Field(-11.12, lt=0, description="BACK_THRESHOLD, −8 FTU: stop when δF relieves to this;"
                                    " below 0: relief to no force at all never ends on noise")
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
    min_force: Force = Field(5.0, ge=0, description="contact force below which no contact point is identified")
    samples: int = Field(40, ge=3, le=MAX_COUNT,
                         description="static samples held for contact identification; the first two, still "
                                     "settling, are dropped")
    max_friction: Number | None = Field(
        None, gt=0, description="refuse a contact whose force leans from the finger-bottom plane's normal by more "
                                "than atan(max_friction): a contact off the plane (a 45° finger flank) leans at "
                                "least 45° − atan(μ); null (the default): no such check, because on the twin a "
                                "corner of the plate on a block tilted 10° already leans 24° (the arm yields "
                                "sideways and friction takes the load), inside a flank's range for steel's μ 0.4")
    flush_window: int = Field(
        10, ge=1, le=MAX_COUNT,
        description="ticks over which the settle stage averages the torques before it calls the face flush"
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


def _non_negative_gains(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if any(g < 0 for g in v):
        raise ValueError("a gain must be ≥ 0: a negative one moves the tool into the force that pushes it")
    return v


class ForceFeedbackSettings(Bounded):
    """Direct force feedback (thesis 4.5): p += K_f·f, r += K_t·t on the selected axes."""

    force_gain: tuple[ForceGain, ForceGain, ForceGain] = (2e-5, 2e-5, 2e-5)
    torque_gain: tuple[TorqueGain, TorqueGain, TorqueGain] = (2e-3, 2e-3, 2e-3)
    select: tuple[bool, bool, bool, bool, bool, bool] = (True, True, True, True, True, True)
    settle_force: Force = Field(2.0, gt=0)
    settle_torque: Torque = Field(0.05, gt=0)
    settle_ticks: int = Field(10, ge=1, le=MAX_COUNT)

    @field_validator("force_gain", "torque_gain")
    @classmethod
    def _gains(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _non_negative_gains(v)


class GraspSettings(Bounded):
    """Inward finger motion (thesis 5.4; `ftgrasp.control.grasp.FingerClose`): direct force feedback while the
    gripper closes, Z tracking the fingers on the grooves' 45° flanks.

    Gains per tick. A pneumatic jaw on a 45° flank pushes with its whole force whatever the offset, so the arm
    sees a force that does not shrink as it aligns until its own compliance (about 30 N/mm on the twin's PUMA)
    takes it up; the gains keep K·F_jaw within a fraction of a millimetre per tick, where the servo's lag cannot
    overshoot the seat: 5e-6 m/N moves 0.4 mm per tick under a 78 N jaw and gives a loop gain K·k_arm = 0.15."""

    force_gain: tuple[ForceGain, ForceGain, ForceGain] = (5e-6, 5e-6, 5e-6)
    torque_gain: tuple[TorqueGain, TorqueGain, TorqueGain] = (5e-5, 5e-5, 5e-5)

    @field_validator("force_gain", "torque_gain")
    @classmethod
    def _gains(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _non_negative_gains(v)

    select: tuple[bool, bool, bool, bool, bool, bool] = (True, True, True, True, True, True)
    follow: Number = Field(1.0, ge=0, description="Z tracking: Z moves this × each finger's X travel on a flank")
    engage_force: Force = Field(5.0, ge=0, description="a Z residual beyond this means a wedge rides a flank")
    settle_force: Force = Field(15.0, gt=0, description="closed once the residual force is within this")
    settle_torque: Torque = Field(0.5, gt=0, description="and the residual torque within this")
    settle_ticks: int = Field(10, ge=1, le=MAX_COUNT, description="for this many ticks, with the fingers stopped")
    stopped_speed: Speed = Field(7e-4, gt=0, description="the fingers have stopped below this opening rate")
    max_speed: Speed = Field(0.01, gt=0, description="largest setpoint translation per second while closing")
    max_angular_speed: AngularSpeed = Field(0.1, gt=0, description="largest setpoint rotation per second")


class MoveSettings(Bounded):
    """Position moves: interpolated setpoint streams through the same loop and limits."""

    speed: Speed = Field(0.02, gt=0)
    angular_speed: AngularSpeed = Field(0.2, gt=0)
    acceleration: float = Field(0.1, gt=0, description="m/s² (and rad/s² for rotations)")
    shape: Literal["trapezoid", "minimum_jerk"] = "minimum_jerk"
    # ftgrasp move: a free move stops on a processed force or torque beyond these. The testbed's sensor read up to
    # 9 FTU (12.5 N) moving freely at 18 mm/s with its filter on (thesis 6.5.1, Fig. 6-6): the guard is twice that,
    # and well under the approach's contact threshold (50 FTU, 69.5 N); a 2.27 kg payload (limits.max_payload)
    # tilted 10° without a payload model adds m·g·sin 10° = 3.9 N.
    guard_force: Force = Field(25.0, gt=0, description="ftgrasp move: stop on a force beyond this")
    # Torques are about the tool frame's origin, 162.4 mm from the flange (thesis App. A): the force guard there.
    guard_torque: Torque = Field(4.06, gt=0, description="ftgrasp move: stop on a torque beyond this")


class NamedPose(Section):
    """A pose of the tool frame S in the base frame, for ``ftgrasp move NAME``: position (m) and fixed-axis
    roll-pitch-yaw (rad; `ftgrasp.spatial.rpy`: about x, then the fixed y, then the fixed z)."""

    xyz: Vec3Length
    rpy: Vec3Angle = (0.0, 0.0, 0.0)


class MotionSettings(Section):
    approach: ApproachSettings = Field(default_factory=ApproachSettings)
    hold: HoldSettings = Field(default_factory=HoldSettings)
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
    failed grasp can look like a good one's (3.3). Each reading is compared with its tolerance plus
    ``tolerance_allowance``, the reading's own uncertainty: a lug exactly on a bound reads a few hundredths of a
    millimetre or degree either side of it, and without the allowance each such axis would refuse it half the
    time. ``opening_window`` is the finger opening a seated lug gives."""

    approach_height: Length = Field(0.05, description="approach point above the lug frame (thesis 5.2)")
    opening_window: tuple[Length, Length] = Field(
        (0.0, 1.0), description="finger opening a seated lug gives; outside it the grasp failed (3.3)")
    tolerances: PoseErrorSettings = Field(default_factory=_table_3_1,
                                          description="Table 3.1: beyond these the grasp is reported failed")
    tolerance_allowance: PoseErrorSettings = Field(
        default_factory=PoseErrorSettings,
        description="how far past a tolerance a reading may lie and still count as within it: what the readings "
                    "themselves are uncertain by, so that a lug on a bound is not refused by a coin flip of its "
                    "readings (0: none; thesis.yaml: the lug's 0.15 mm fit, and the 0.15 deg that fit each side "
                    "turns it by across its 114 mm)")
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
    retries: int = Field(0, ge=0, le=10, description="recovery: how many times a capture that failed in a way its "
                                                     "evidence explains is tried again from a re-positioned "
                                                     "approach point (0: never)")
    recloses: int = Field(0, ge=0, le=10, description="recovery: how many times fingers that stopped wider than a "
                                                      "seated lug gives are opened and closed again where the arm "
                                                      "has complied to, before a retry (0: never)")
    retry_shift: Length = Field(0.003, ge=0, description="recovery: the sideways re-position after a wedge met the "
                                                         "lug sideways, along the side force it felt")
    retry_clearance: Length = Field(0.01, gt=0, description="recovery: how far the open fingers rise above where "
                                                            "they met the lug before moving sideways")

    @field_validator("tolerance_allowance")
    @classmethod
    def _allowance(cls, v: PoseErrorSettings) -> PoseErrorSettings:
        bad = [a for a, x in v.model_dump().items() if not (math.isfinite(x) and x >= 0.0)]
        if bad:
            a = bad[0]
            raise ValueError(f"{a} must be finite and at least 0 (a reading's uncertainty), got "
                             f"{getattr(v, a)!r} {'m' if a[0] == 'd' else 'rad'}")
        return v


class CalibrateSettings(Section):
    """`ftgrasp calibrate`: payload identification from static readings in several orientations."""

    poses: int = Field(6, ge=3, le=1000, description="orientations, the start included")
    cone: Angle = Field(0.34, gt=0, le=math.pi / 2,
                        description="largest tilt from the start (must fit inside limits.tilt_cone)")
    samples: int = Field(150, ge=1, le=MAX_COUNT,
                         description="readings averaged per pose (6 poses × 150 meet 1 % mass)")
    # At most a minute: a static reading taken later is the sensor's drift, not the pose's settling.
    settle: Time = Field(0.5, ge=0, le=60, description="wait after each move before sampling")
    lift: Length = Field(0.03, ge=0, description="back off along −Z of the tool first, so a tilted tool clears the "
                                                "part (0: none)")


class RecordSettings(Section):
    out: str = Field("sessions", description="folder the session records go under (--out gives it per run)")
    figures: bool = True

    @field_validator("out")
    @classmethod
    def _out(cls, v: str) -> str:
        if not v.strip():  # Path("") is the current folder: the records would land among whatever is there
            raise ValueError("names no folder; give a folder for the session records (default sessions)")
        return v


# --- the plausibility envelope ---------------------------------------------------------------------------
# The schema's own constraints (a speed > 0, a fraction in [0, 1), a gain ≥ 0) say what a value can mean. The
# envelope says what is plausible on a PUMA-class cell with a wrist F/T sensor: beyond it a value is a typo or a
# unit slip (20 m/s for 20 mm/s) far more often than a lab's intent. A lab that knows better names the keys it
# widens (``envelope: {widen: [limits.max_speed]}``); `ftgrasp check` and `ftgrasp profile check` then say so.
# Sources: docs/thesis-numbers.md for the testbed's numbers (§ are the thesis's), the PUMA 560's datasheet, and
# physics; "F" marks ftgrasp's own choice. docs/envelope.md lists them.
FTU = 5 * 0.27801385095378  # N: 5 ounce-force, the LORD sensor's unit (§6.1.3)
#: The testbed's worst contact: about 500 % overshoot of FOR_THRESHOLD 50 FTU (§6.5.2).
TESTBED_PEAK_FORCE = 250 * FTU   # 347.5 N
#: Free-space noise of the testbed's sensor, filter on, at 18 mm/s: up to 9 FTU (§6.5.1, Fig. 6-6).
TESTBED_NOISE = 9 * FTU          # 12.5 N
#: PUMA 560 (Unimation datasheet): largest tool speed about 0.5 m/s, rated payload 2.5 kg, reach about 0.86 m.
PUMA_TOOL_SPEED = 0.5
PUMA_PAYLOAD = 2.5
#: App. A tool_length: flange to the finger bottoms.
TOOL_LENGTH = 0.1624
#: A contact force is read two ticks after the setpoint that caused it: one tick to reach the sensor and the
#: control computer (one sample per period, §6.5.1), one for the new setpoint to act.
LAG_TICKS = 2
#: ... and never less than that lag at the testbed's 28 ms, 56 ms: at a shorter period the arm's servo, not the
#: sensor, sets the lag (the twin's servo lags 10-30 ms, ftgrasp.control.translational), so two ticks of 2 ms would
#: let a gain act 14 times faster than the 28 ms loop it was judged stable at.
LAG_TIME = LAG_TICKS * 0.028


class Bound(BaseModel):
    """One envelope entry: the key (a dotted path into `Profile`), its plausible range in SI (None: open), the kind
    of quantity (for messages), and where the numbers come from. A tuple value is bounded per component, or by
    its length with ``norm``."""

    model_config = ConfigDict(frozen=True)

    key: str
    lo: float | None
    hi: float | None
    kind: str
    source: str
    norm: bool = False


def _b(key: str, lo: float | None, hi: float | None, kind: str, source: str, norm: bool = False) -> Bound:
    return Bound(key=key, lo=lo, hi=hi, kind=kind, source=source, norm=norm)


_STEP_GAIN = PUMA_TOOL_SPEED * 0.028 / (50 * FTU)          # 2.0e-4 m/N
_TURN_SPEED = PUMA_TOOL_SPEED / TOOL_LENGTH                   # 3.08 rad/s
_TURN_GAIN = _TURN_SPEED * 0.028 / 1.766                      # 0.049 rad/(N·m)
ENVELOPE: tuple[Bound, ...] = (
    # 28 ms on the testbed (§6.1.1); at 100 ms one period of the approach's 3.6 mm/s into the twin's 200 N/mm
    # contact adds 72 N, FOR_THRESHOLD itself, before the loop sees it.
    _b("loop.period", None, 0.1, "time", "one 100 ms tick at 3.6 mm/s into 200 N/mm is 72 N, 50 FTU; testbed 28 ms"),
    # Blind for 10 ticks of 28 ms, the 3.6 mm/s approach (§6.5.1) presses 1 mm: 200 N at the twin's 200 N/mm.
    _b("loop.stale_ticks", None, 10, "count", "10 ticks blind at 3.6 mm/s into 200 N/mm press 200 N unseen"),
    _b("loop.stale_time", None, 0.3, "time", "0.3 s blind at 3.6 mm/s into 200 N/mm press 216 N unseen"),
    _b("loop.max_sample_age", None, 0.3, "time", "as stale_time; the testbed read a sample every 28 ms (§6.5.1)"),
    _b("limits.max_speed", None, PUMA_TOOL_SPEED, "speed", "PUMA 560 datasheet: tool speed about 0.5 m/s"),
    # The tool frame S is 162.4 mm from the flange (App. A tool_length): a turn about the flange faster than this
    # moves the finger bottoms faster than the PUMA's 0.5 m/s.
    _b("limits.max_angular_speed", None, _TURN_SPEED, "angular_speed", "0.5 m/s (PUMA 560) at 162.4 mm (App. A)"),
    _b("limits.max_force", None, 2 * TESTBED_PEAK_FORCE, "force",
       "2 × the testbed's worst contact, 250 FTU (§6.5.2)"),
    _b("limits.max_torque", None, 2 * TESTBED_PEAK_FORCE * TOOL_LENGTH, "torque",
       "the max_force bound at the 162.4 mm tool length (App. A)"),
    # The PUMA 560 reaches about 0.86 m (datasheet): a box reaching over 0.5 m from the start leaves its reach.
    _b("limits.workspace.x", -0.5, 0.5, "length", "PUMA 560 datasheet: reach about 0.86 m"),
    _b("limits.workspace.y", -0.5, 0.5, "length", "PUMA 560 datasheet: reach about 0.86 m"),
    _b("limits.workspace.z", -0.5, 0.5, "length", "PUMA 560 datasheet: reach about 0.86 m"),
    # Table 3.1's largest tilt is 11.1° (§3.3); the twin stages at most 20° (drivers/twin/options.py MAX_TILT).
    _b("limits.tilt_cone", None, math.radians(4 * 11.1), "angle", "4 × Table 3.1's largest tilt, 11.1°"),
    _b("limits.max_payload", 0.0, PUMA_PAYLOAD, "mass", "PUMA 560 datasheet: 2.5 kg; thesis 5 lb (§3.2)"),
    # ftgrasp's own: wrist sensors on PUMA-class arms read a few hundred newtons (the Robotiq FT 300's datasheet:
    # ± 300 N, ± 30 N·m); 2.5 × the defaults, 1000 N and 100 N·m.
    _b("limits.sensor_force_range", None, 2500.0, "force", "F: 2.5 × the 1000 N default"),
    _b("limits.sensor_torque_range", None, 250.0, "torque", "F: 2.5 × the 100 N*m default"),
    _b("payload.mass", 0.0, PUMA_PAYLOAD, "mass", "PUMA 560 datasheet: 2.5 kg payload"),
    # The testbed biased on one filtered reading, 4 samples (§6.4.3, initforce); 1000 are 28 s at rest.
    _b("bias.samples", None, 1000, "count", "28 s at 28 ms; the testbed used 4 (§6.4.3)"),
    _b("bias.max_force_spread", None, TESTBED_NOISE, "force", "9 FTU, the testbed's noise moving (§6.5.1)"),
    # Whole 1 FTU counts make 0.23 N·m about the face at the 162.4 mm tool length (LevelSettings.flush_window).
    _b("bias.max_torque_spread", None, 2 * FTU * TOOL_LENGTH, "torque", "two 1 FTU counts at the 162.4 mm tool length"),
    # Physics: the Earth's surface gravity lies between 9.764 m/s² (summit of Nevado Huascarán) and 9.834 m/s²
    # (the Arctic Ocean); standard gravity is 9.80665 m/s².
    _b("gravity.g", 9.76, 9.84, "acceleration", "physics: |g| at the Earth's surface is 9.764 to 9.834 m/s²",
       norm=True),
    # The thesis approached at 3.6 mm/s and measured noise at 18 mm/s (§6.5.1); 50 mm/s is limits.max_speed's
    # default (F).
    _b("motions.approach.speed", None, 0.05, "speed", "F: the thesis moved at 3.6 and 18 mm/s (§6.5.1)"),
    _b("motions.approach.force_threshold", TESTBED_NOISE, TESTBED_PEAK_FORCE, "force",
       "above the 9 FTU noise (§6.5.1), below the 250 FTU worst contact (§6.5.2)"),
    _b("motions.approach.max_distance", None, 0.5, "length", "App. A maxdist 300 mm; PUMA reach 0.86 m"),
    _b("motions.approach.position_tolerance", None, 1e-3, "length", "100 × App. A POS_THRESHOLD 0.01 mm"),
    _b("motions.approach.stall_fraction", None, 0.2, "dimensionless", "F: contact within 20 % of the threshold"),
    _b("motions.approach.max_lateral_force", TESTBED_NOISE, None, "force", "above the 9 FTU noise (§6.5.1)"),
    _b("motions.approach.free_speed", None, 0.05, "speed", "F: limits.max_speed's 50 mm/s default"),
    _b("motions.approach.peak_force", None, 2 * TESTBED_PEAK_FORCE, "force", "F: within limits.max_force's bound"),
    # Metal on metal through a stiff wrist is some 1e6-1e7 N/m; the twin's contacts are 2e5-3e6 N/m. Below 1e4 N/m
    # (10 N/mm) a contact is a spring, not a fixture; above 1e8 N/m the arm itself is the softer part.
    _b("motions.approach.contact_stiffness", 1e4, 1e8, "stiffness", "F: 10 N/mm to 100 kN/mm"),
    _b("motions.approach.min_speed", 1e-5, None, "speed", "F: 0.01 mm/s crosses a 12.7 mm band in 21 min"),
    # At the 50 mm/s free-speed bound, 1e5 N·s/m is 5 kN: a dashpot, not a contact (the twin's faces: 2e3 N·s/m).
    _b("motions.approach.contact_damping", None, 1e5, "dimensionless", "F: 5 kN at 50 mm/s"),
    _b("motions.approach.sensing_delay", None, 0.3, "time", "as loop.max_sample_age"),
    _b("motions.approach.arm_lag", None, 0.3, "time", "F: a 0.5 Hz servo; the twin's is about 25 ms"),
    _b("motions.approach.run_on", None, 0.3, "time", "F: a 0.5 Hz servo; the twin's is about 4 ms"),
    # Six standard deviations of Gaussian noise are crossed once in 1e9 samples; fewer than three is every few
    # hundred samples (a false contact each few seconds at 28 ms).
    _b("motions.approach.rate_sigmas", 3.0, None, "dimensionless", "physics: 3 σ is crossed every ~700 samples"),
    _b("motions.approach.rate_floor", FTU, None, "force", "one 1 FTU count (§6.1.3)"),
    _b("motions.hold.max_time", None, 30.0, "time", "F: 10 × the 3 s default"),
    _b("motions.hold.force", TESTBED_NOISE, TESTBED_PEAK_FORCE, "force",
       "as motions.approach.force_threshold: above the 9 FTU noise, below the 250 FTU worst contact"),
    # 5 % of 50 FTU is 3.5 N: two and a half of the LORD sensor's counts (§6.1.3) each side
    _b("motions.hold.tolerance", 0.05, None, "dimensionless", "F: 5 % of 50 FTU is 2.5 counts each side"),
    _b("motions.backdrive.speed", None, 0.05, "speed", "F: the thesis moved at 3.6 and 18 mm/s (§6.5.1)"),
    # At least one whole count of relief (the sensor reads whole FTU, §6.1.3), at most the worst contact.
    _b("motions.backdrive.force_threshold", -TESTBED_PEAK_FORCE, -FTU, "force",
       "1 to 250 FTU of relief (§6.1.3, §6.5.2)"),
    _b("motions.backdrive.max_distance", None, 0.05, "length", "F: 5 × the 10 mm default"),
    _b("motions.backdrive.back_off_distance", None, 0.05, "length", "F: 5 × the 10 mm default"),
    _b("motions.backdrive.max_lateral_force", TESTBED_NOISE, None, "force", "above the 9 FTU noise (§6.5.1)"),
    # About a contact 60 mm out (Table 6.1's point C) 0.2 rad/s moves the tool 12 mm/s, under the 18 mm/s the
    # thesis moved at (§6.5.1).
    _b("motions.level.angular_speed", None, 0.2, "angular_speed", "12 mm/s at Table 6.1's 60 mm point"),
    _b("motions.level.torque_threshold", FTU * TOOL_LENGTH, None, "torque",
       "one 1 FTU count at the 162.4 mm tool length"),
    # At FOR_THRESHOLD (50 FTU) a larger gain steps further in one 28 ms tick than the PUMA's 0.5 m/s allows; at
    # ROT_THRESHOLD (1.766 N·m) a larger torque gain turns further than limits.max_angular_speed's bound.
    _b("motions.force_feedback.force_gain", 0.0, _STEP_GAIN, "force_gain", "50 FTU × K within 0.5 m/s × 28 ms"),
    _b("motions.force_feedback.torque_gain", 0.0, _TURN_GAIN, "torque_gain", "1.766 N*m × K within 3.08 rad/s × 28 ms"),
    _b("motions.grasp.force_gain", 0.0, _STEP_GAIN, "force_gain", "50 FTU × K within 0.5 m/s × 28 ms"),
    _b("motions.grasp.torque_gain", 0.0, _TURN_GAIN, "torque_gain", "1.766 N*m × K within 3.08 rad/s × 28 ms"),
    # On the lug's 45° flanks Z moves 1 × the fingers' X travel (§5.4); 2 would be a 63° flank.
    _b("motions.grasp.follow", None, 2.0, "dimensionless", "physics: 1 on the lug's 45° flanks (§5.4)"),
    _b("motions.grasp.max_speed", None, 0.05, "speed", "F: the thesis moved at 3.6 and 18 mm/s (§6.5.1)"),
    _b("motions.move.speed", None, PUMA_TOOL_SPEED, "speed", "PUMA 560 datasheet: tool speed about 0.5 m/s"),
    _b("motions.move.angular_speed", None, _TURN_SPEED, "angular_speed", "0.5 m/s (PUMA 560) at 162.4 mm (App. A)"),
    _b("motions.move.acceleration", None, 9.81, "acceleration", "F: 1 g"),
    _b("strategy.approach_height", 0.0, 0.2, "length", "4 × the thesis's 5 cm approach point (§5.2)"),
    _b("strategy.gripper_timeout", None, 30.0, "time", "F: 15 × the twin's 2 s stroke (thesis.yaml)"),
    _b("strategy.retries", None, 3, "count", "F: each retry is a whole approach, level and close again"),
    _b("strategy.retry_shift", None, 0.0094, "length", "Table 3.1's X tolerance, 0.37 in: a larger step leaves it"),
    # An allowance is a reading's uncertainty, not a wider design: past a tenth of the smallest tolerance (Table
    # 3.1's 6.35 mm in Z, 6.3 deg about Y) it is a second tolerance.
    *(_b(f"strategy.tolerance_allowance.{a}", 0.0, 0.635e-3, "length", "a tenth of Table 3.1's ΔZ, 0.25 in")
      for a in ("dx", "dy", "dz")),
    *(_b(f"strategy.tolerance_allowance.{a}", 0.0, math.radians(0.63), "angle", "a tenth of Table 3.1's ΔΘY, 6.3°")
      for a in ("rx", "ry", "rz")),
    _b("strategy.retry_clearance", None, 0.05, "length", "the thesis's 5 cm approach point (§5.2)"),
    # The speed limits hold at the tool frame S: a longer lever moves the flange faster than they say when the
    # tool turns, and a payload's COM or a sensor mounted far out is a model error, not a tool a PUMA carries.
    _b("tool.flange_to_tool.xyz", None, 0.5, "length", "F: 3 × App. A's 162.4 mm tool length", norm=True),
    _b("tool.flange_to_sensor.xyz", None, 0.2, "length", "F: a wrist sensor sits at the flange (App. A: 0)",
       norm=True),
    _b("payload.com", None, 0.5, "length", "F: within the 0.5 m tool bound", norm=True),
    _b("payload.force_offset", None, 2 * TESTBED_PEAK_FORCE, "force", "F: within limits.max_force's bound",
       norm=True),
    # The watchdog's thresholds: at their bound it still stops a fault before the tool has moved a few mm or
    # degrees more than a healthy cell would (`ftgrasp.watchdog`); beyond, the check is off in all but name.
    _b("watchdog.frozen_samples", None, 100, "count", "F: 2.8 s of frozen values at 28 ms"),
    _b("watchdog.frozen_travel", None, 0.01, "length", "F: 10 mm of travel on a frozen wrench"),
    _b("watchdog.max_stamp_lead", None, 0.1, "time", "F: stamps and clock share a time base; 0.1 s is 3.6 ticks"),
    _b("watchdog.max_following_error", None, 0.05, "length", "F: 5 × the 10 mm default"),
    _b("watchdog.max_following_angle", None, math.radians(10.0), "angle", "F: 3 × the 3° default"),
    _b("watchdog.max_pose_jump", None, 0.02, "length", "F: 10 × the 2 mm default"),
    _b("watchdog.max_turn_jump", None, math.radians(5.0), "angle", "F: 5 × the 1° default"),
    _b("watchdog.max_read_time", None, 1.0, "time", "F: 36 ticks of 28 ms blind"),
    _b("watchdog.max_overrun_time", None, 2.0, "time", "F: 4 × the 0.5 s default"),
)
ENVELOPE_KEYS = {b.key: b for b in ENVELOPE}


def _value_at(model: BaseModel, key: str) -> Any:
    node: Any = model
    for part in key.split("."):
        node = getattr(node, part)
    return node


def _show_si(value: float, kind: str) -> str:
    if kind == "count":
        return f"{value:g}"
    from ftgrasp.quantities import DISPLAY
    from ftgrasp.units import format_si

    display = DISPLAY.get(kind) or None
    return format_si(value, kind, display if display and kind != "acceleration" else None)


def _outside(bound: Bound, value: Any) -> str | None:
    """How ``value`` lies outside ``bound`` ("above 0.5 m/s"), or None when inside (or null: the key's default rule)."""
    if value is None:
        return None
    values = [float(v) for v in value] if isinstance(value, tuple | list) else [float(value)]
    if bound.norm:
        values = [math.sqrt(sum(v * v for v in values))]
    for v in values:
        if bound.lo is not None and v < bound.lo:
            return f"{_show_si(v, bound.kind)} is below {_show_si(bound.lo, bound.kind)}"
        if bound.hi is not None and v > bound.hi:
            return f"{_show_si(v, bound.kind)} is above {_show_si(bound.hi, bound.kind)}"
    return None


class EnvelopeSettings(Section):
    """Which plausibility bounds (`ENVELOPE`, docs/envelope.md) this profile widens: a value of a key named
    here may lie outside its bound; `ftgrasp check` and `ftgrasp profile check` print a warning for each."""

    widen: list[str] = Field(default_factory=list, max_length=len(ENVELOPE),
                             description="envelope keys whose bound this cell's profile knows to be too narrow")

    @field_validator("widen", mode="before")
    @classmethod
    def _one_key(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v  # `--set envelope.widen=limits.max_speed` names one key

    @field_validator("widen")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        for key in v:
            if key not in ENVELOPE_KEYS:
                close = difflib.get_close_matches(str(key), list(ENVELOPE_KEYS), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else "; docs/envelope.md lists the keys"
                raise ValueError(f"{shown(key)} has no envelope to widen{hint}")
        return list(dict.fromkeys(v))


# --- cross-checks between keys -----------------------------------------------------------------------------
def _stiffness(options: dict[str, Any]) -> tuple[str, float] | None:
    """The contact stiffness a profile gives its simulated sensor (``drivers.ft.options.stiffness`` or
    ``.scene.stiffness``), with its key; None when it gives none or one that does not parse (the driver's own
    schema then says why)."""
    candidates = [("stiffness", options.get("stiffness"))]
    scene = options.get("scene")
    if isinstance(scene, dict):
        candidates.append(("scene.stiffness", scene.get("stiffness")))
    for key, value in candidates:
        if value is None:
            continue
        try:
            k = to_si(value, "stiffness")
        except Exception:
            continue
        if k > 0:
            return f"drivers.ft.options.{key}", k
    return None


def cross_problems(p: Profile) -> list[str]:
    """What one key says about another that a run would find out only once moving: each line names the keys.

    Every line is a law a motion or the safety limits enforce at run time (a step beyond limits.max_speed is a
    fault on the first tick, a hold force above the flush stage's ceiling a refused motion)."""
    m, lim, out = p.motions, p.limits, []

    def si(v: float, kind: str) -> str:
        return _show_si(v, kind)

    speeds = [("motions.approach.speed", m.approach.speed), ("motions.backdrive.speed", m.backdrive.speed),
              ("motions.move.speed", m.move.speed)]
    if m.approach.schedule == "budget":
        speeds.append(("motions.approach.free_speed", m.approach.free_speed))
        if m.approach.min_speed > m.approach.speed:
            out.append(f"motions.approach.min_speed ({si(m.approach.min_speed, 'speed')}) is above "
                       f"motions.approach.speed ({si(m.approach.speed, 'speed')}), the fastest contact speed")
        peak = m.approach.peak_force
        if peak is not None and peak <= m.approach.force_threshold:
            out.append(f"motions.approach.peak_force ({si(peak, 'force')}) is not above motions.approach."
                       f"force_threshold ({si(m.approach.force_threshold, 'force')}): no contact speed keeps a"
                       " contact declared at the threshold within it")
        if peak is not None and peak >= lim.max_force:
            out.append(f"motions.approach.peak_force ({si(peak, 'force')}) is not below its ceiling limits.max_force"
                       f" ({si(lim.max_force, 'force')}): a contact at the budget would fault")
    hold_force = m.hold.force if m.hold.force is not None else m.approach.force_threshold
    if m.hold.force is not None and hold_force > 0.5 * lim.max_force:
        out.append(f"motions.hold.force ({si(hold_force, 'force')}) is above half its ceiling limits.max_force "
                   f"({si(lim.max_force, 'force')}): the hold's steps toward it would reach the ceiling")
    if m.hold.force is not None and hold_force < 2.0 * m.level.min_force:  # else the check above says it
        out.append(f"the held force ({si(hold_force, 'force')}, motions.hold.force or the approach threshold) is"
                   f" under twice motions.level.min_force ({si(m.level.min_force, 'force')}): its probe at half"
                   " the force would read no contact")
    if m.approach.max_distance < p.strategy.approach_height + p.strategy.tolerances.dz:
        out.append(f"motions.approach.max_distance ({si(m.approach.max_distance, 'length')}) is short of "
                   f"strategy.approach_height + its Z tolerance "
                   f"({si(p.strategy.approach_height + p.strategy.tolerances.dz, 'length')}): the approach would"
                   " end before the part can be met")
    for key, speed in speeds:
        if speed > lim.max_speed:
            out.append(f"{key} ({si(speed, 'speed')}) is above limits.max_speed ({si(lim.max_speed, 'speed')}): "
                       "its first step would be a fault")
    for key, speed in (("motions.level.angular_speed", m.level.angular_speed),
                       ("motions.move.angular_speed", m.move.angular_speed)):
        if speed > lim.max_angular_speed:
            out.append(f"{key} ({si(speed, 'angular_speed')}) is above limits.max_angular_speed "
                       f"({si(lim.max_angular_speed, 'angular_speed')}): its first step would be a fault")
    for key, force in (("motions.approach.force_threshold", m.approach.force_threshold),
                       ("motions.approach.max_lateral_force", m.approach.max_lateral_force),
                       ("motions.backdrive.max_lateral_force", m.backdrive.max_lateral_force),
                       ("motions.force_feedback.settle_force", m.force_feedback.settle_force),
                       ("motions.grasp.settle_force", m.grasp.settle_force)):
        if force >= lim.max_force:
            out.append(f"{key} ({si(force, 'force')}) is not below its ceiling limits.max_force "
                       f"({si(lim.max_force, 'force')}): the ceiling would fault first")
    for key, torque in (("motions.level.torque_threshold", m.level.torque_threshold),
                        ("motions.force_feedback.settle_torque", m.force_feedback.settle_torque),
                        ("motions.grasp.settle_torque", m.grasp.settle_torque)):
        if torque >= lim.max_torque:
            out.append(f"{key} ({si(torque, 'torque')}) is not below its ceiling limits.max_torque "
                       f"({si(lim.max_torque, 'torque')}): the ceiling would fault first")
    relief = abs(m.backdrive.force_threshold)
    hold = max(relief, 2.0 * m.level.min_force)
    if relief >= m.approach.force_threshold:
        out.append(f"motions.backdrive.force_threshold ({si(m.backdrive.force_threshold, 'force')}) relieves to "
                   f"no less than the contact it starts from, motions.approach.force_threshold "
                   f"({si(m.approach.force_threshold, 'force')})")
    elif hold > m.approach.force_threshold:
        out.append(f"2 × motions.level.min_force ({si(2 * m.level.min_force, 'force')}), the levelling's hold force, "
                   f"is above motions.approach.force_threshold ({si(m.approach.force_threshold, 'force')}), "
                   "where the settle stage backs off")
    # The calibration refuses a cone as wide as the tilt cone (its last pose would sit on the limit); the level turn
    # stops at max_angle, which the tilt check allows.
    for key, angle, wide in (("motions.level.max_angle", m.level.max_angle, m.level.max_angle > lim.tilt_cone),
                             ("calibrate.cone", p.calibrate.cone, p.calibrate.cone >= lim.tilt_cone)):
        if wide:
            out.append(f"{key} ({si(angle, 'angle')}) is wider than limits.tilt_cone ({si(lim.tilt_cone, 'angle')}): "
                       "the tilt cone would fault first")
    ws = lim.workspace
    for axis, (lo, hi) in zip("xyz", (ws.x, ws.y, ws.z), strict=True):
        if not lo <= 0.0 <= hi:
            out.append(f"limits.workspace.{axis} ({si(lo, 'length')}, {si(hi, 'length')}) does not contain the "
                       "start pose (0)")
    s = p.strategy
    if p.payload.mass > lim.max_payload:
        out.append(f"payload.mass ({si(p.payload.mass, 'mass')}) is above limits.max_payload "
                   f"({si(lim.max_payload, 'mass')})")
    if p.filter.kind == "lowpass" and p.filter.cutoff >= 0.5 / p.loop.period:
        out.append(f"filter.cutoff ({p.filter.cutoff:g} Hz) is not below the loop's Nyquist frequency, "
                   f"0.5 / loop.period = {0.5 / p.loop.period:g} Hz")
    lo_w, hi_w = s.opening_window
    if lo_w >= hi_w:
        out.append(f"strategy.opening_window ({si(lo_w, 'length')}, {si(hi_w, 'length')}): the lower bound must be "
                   "below the upper")
    stiff = _stiffness(p.drivers.ft.options)
    if stiff is not None:
        key, k = stiff
        # The closing motion's force feedback is a loop (the arm moves by K times the force it reads); the guarded
        # approach is not: it stops at the first reading past its threshold, so a stiff surface makes it overshoot
        # (by about speed · lag · k; limits.max_force stops a large one), never oscillate.
        # A cell that never closes on that surface (a block scene, a fidelity bench) may say so: the loop gain is
        # then not checked, as with any widened bound.
        lag = max(LAG_TICKS, LAG_TIME / p.loop.period)
        for what, gain in (("motions.grasp.force_gain", max(m.grasp.force_gain)),):
            loop_gain = gain * k * lag
            if loop_gain >= 1.0 and what not in p.envelope.widen:
                out.append(f"{what} ({gain:.3g} m/N per tick) against {key} ({k * 1e-3:g} N/mm), "
                           f"{lag:.3g} ticks late, is a loop gain K·k·lag = {loop_gain:.3g} ≥ 1: unstable "
                           f"(a cell that never closes on it lists {what} in envelope.widen)")
    return out


class Profile(Section):
    """A whole parameter profile.

    Beyond each section's own schema it is held to the plausibility envelope (`ENVELOPE`, except the keys
    ``envelope.widen`` names) and to the laws between keys (`cross_problems`), so that what a run would find out
    only once moving is refused at load."""

    _written: dict[tuple[str | int, ...], str] = PrivateAttr(default_factory=dict)

    @field_validator("poses")
    @classmethod
    def _pose_names(cls, v: dict[str, NamedPose]) -> dict[str, NamedPose]:
        for name in v:
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_-]{0,39}", name):
                raise ValueError(f"pose name {name!r}: a letter, then letters, digits, - or _ (40 at most)")
        return v

    name: str = Field("unnamed", min_length=1, max_length=MAX_NAME)
    description: str = Field("", max_length=2000)
    envelope: EnvelopeSettings = Field(default_factory=EnvelopeSettings)
    loop: LoopSettings = Field(default_factory=LoopSettings)
    drivers: DriversSettings
    tool: ToolSettings = Field(default_factory=ToolSettings)
    payload: PayloadSettings = Field(default_factory=PayloadSettings)
    bias: BiasSettings = Field(default_factory=BiasSettings)
    filter: FilterSettings = Field(default_factory=FilterSettings)
    gravity: GravitySettings = Field(default_factory=GravitySettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    watchdog: WatchdogSettings = Field(default_factory=WatchdogSettings)
    motions: MotionSettings = Field(default_factory=MotionSettings)
    strategy: StrategySettings = Field(default_factory=StrategySettings)
    calibrate: CalibrateSettings = Field(default_factory=CalibrateSettings)
    poses: dict[str, NamedPose] = Field(default_factory=dict, max_length=64,
                                        description="named tool poses (base frame) for ftgrasp move NAME")
    record: RecordSettings = Field(default_factory=RecordSettings)

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        if not v.isprintable():
            raise ValueError("a profile name is one line of printable characters")
        return v

    @model_validator(mode="after")
    def _plausible(self) -> Profile:
        widened = set(self.envelope.widen)
        for bound in ENVELOPE:
            if bound.key in widened:
                continue
            why = _outside(bound, _value_at(self, bound.key))
            if why is not None:
                raise PydanticCustomError(
                    "envelope", "{key}: {why}, beyond the envelope of a PUMA-class cell ({source}); a cell that "
                    "needs it lists the key in envelope.widen",
                    {"key": bound.key, "why": why, "source": bound.source})
        problems = cross_problems(self)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise PydanticCustomError("cross_check", "{problem}{more}", {"problem": problems[0], "more": more})
        return self

    def widened(self) -> list[str]:
        """One warning line per key ``envelope.widen`` names: its value, and whether it lies outside the bound."""
        lines = []
        for key in self.envelope.widen:
            bound = ENVELOPE_KEYS[key]
            why = _outside(bound, _value_at(self, key))
            lines.append(f"{key}: {why}, outside the envelope ({bound.source}): widened by envelope.widen"
                         if why else f"{key}: widened by envelope.widen, though its value is inside the envelope")
        if not self.watchdog.gripper_pressure:
            lines.append("watchdog.gripper_pressure: false: a loss of the gripper's supply pressure is not a fault")
        return lines

    def dump(self, units: bool = True) -> dict[str, Any]:
        """The resolved profile as plain data; with ``units`` every quantity is a string with its unit: the unit
        its file or ``--set`` wrote it in (``50 FTU`` stays ``50 FTU``; a plain number, SI, is shown in its SI
        unit), else the unit ``ftgrasp.quantities.DISPLAY`` gives its kind."""
        shown = self.model_dump(mode="json", context={"units": units})
        if units:
            as_written(shown, self.model_dump(mode="json"), self._written)
        return shown

    @property
    def written_units(self) -> dict[tuple[str | int, ...], str]:
        """Key path → the unit a value was written in ("" for a plain number), for the values the profile's files
        and overrides set with a number."""
        return dict(self._written)


# --- loading -------------------------------------------------------------------------------------------
def _read_yaml(path: Path) -> dict[str, Any]:
    text = read_limited(path)
    try:
        data = safe_load(text, str(path))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ProfileError(f"{path}:{where}: YAML syntax error: {clip(str(problem), 120)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ProfileError(f"{path}: a profile must be a mapping of sections, got {type(data).__name__}")
    return data


def find_profile(name: str, relative_to: Path | None = None) -> Path:
    """Resolve a profile name or path: an existing file, a file next to ``relative_to``, or a shipped one."""
    candidates: list[Path] = []
    if not name.strip() or "\0" in name or not name.isprintable():
        raise ProfileError(f"profile {shown(name)}: expected a profile name or the path of a YAML file")
    if len(name) > 1024 or any(len(part) > 255 for part in Path(name).parts):
        raise ProfileError(f"profile {shown(name)}: the name is too long for a file ({len(name)} characters)")
    raw = Path(name).expanduser()
    if not raw.name or raw.name in (".", ".."):
        raise ProfileError(f"profile {shown(name)}: a folder, not a profile file; give a YAML file or a shipped "
                           "name")
    names = [raw] if raw.suffix in (".yaml", ".yml") else [raw, raw.with_name(raw.name + ".yaml")]
    for n in names:
        if relative_to is not None and not n.is_absolute():
            candidates.append(relative_to / n)
        candidates.append(n)
        if not n.is_absolute():
            candidates.append(SHIPPED / n)
    for c in candidates:
        try:
            if c.is_file():
                return c.resolve()
        except (OSError, RuntimeError):  # a name the file system refuses, a symlink loop: not this candidate
            continue
    with contextlib.suppress(OSError, RuntimeError):
        if raw.exists():  # the path itself names something that is no file: say what it is
            read_limited(raw)
    shipped = ", ".join(sorted(p.stem for p in SHIPPED.glob("*.yaml"))) or "none"
    looked = clip(", ".join(str(c) for c in candidates[:3]), 60)
    # the shipped names first: when a long name makes the line too long, the cut falls on the paths looked at
    raise ProfileError(f"profile {shown(name)} not found; shipped profiles: {shipped} (looked for {looked})")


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
        raise ProfileError(f"{chain[-1]}: extends: forms a cycle ({clip(cycle, 200)})")
    if len(chain) >= MAX_EXTENDS:
        raise ProfileError(f"{chain[-1]}: extends: more than {MAX_EXTENDS} layers")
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
        raise ProfileError(f"{path}: extends: expected the name or path of another profile, got {shown(parent)}")
    try:
        parent_path = find_profile(parent, relative_to=path.parent)
    except ProfileError as exc:
        raise ProfileError(f"{path}: extends: {exc}") from None
    parent_data = _load_layers(parent_path, (*chain, path))
    return merge(_drop_options_of_replaced_drivers(parent_data, data), data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``key.path=value`` into its path and its YAML-read value."""
    if len(text) > MAX_OVERRIDE:
        raise ProfileError(f"--set {shown(text)}: {len(text)} characters, more than one override may have "
                           f"({MAX_OVERRIDE})")
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ProfileError(f"--set {shown(text)}: expected key.path=value, "
                           "e.g. --set motions.approach.speed='3.6 mm/s'")
    parts = key.split(".")
    if len(parts) > MAX_YAML_DEPTH or any(len(part) > MAX_NAME or not part.isprintable() for part in parts):
        raise ProfileError(f"--set {shown(text)}: a key path is at most {MAX_YAML_DEPTH} names of at most "
                           f"{MAX_NAME} printable characters")
    try:
        parsed = safe_load(value, f"--set {shown(key)}") if value.strip() else ""
    except yaml.YAMLError:
        parsed = value
    return parts, parsed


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
                raise ProfileError(f"--set {shown(text)}: {where} is a value ({shown(nxt)}), not a section")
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


def ordered_errors(exc: ValidationError) -> list[Any]:
    """``exc``'s errors, an unknown key first: a misspelt key is also a required one missing, and the misspelling
    is the news."""
    return sorted(exc.errors(include_url=False), key=lambda e: e["type"] != "extra_forbidden")


def format_validation_error(source: str, exc: ValidationError, limit: int = 3,
                            model: type[BaseModel] | None = None, max_chars: int = 260) -> str:
    """One line per problem — file, key path, bad value, expected form — at most ``limit`` of them and no more
    than ``max_chars`` in all (they are shown joined on one line, after the 16 of "ftgrasp: error: "), then how
    many more there are.

    ``model`` is the schema that was validated (default `Profile`), where "did you mean" looks for keys.
    """
    lines = []
    errors = ordered_errors(exc)
    for err in errors[:limit]:
        loc = tuple(err["loc"])
        key = clip(".".join(str(p) for p in loc), 120)
        kind = err["type"]
        value = err.get("input")
        if kind == "extra_forbidden":
            owner = _model_at(loc, model)
            known = list(owner.model_fields) if owner is not None else []
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            listed = ", ".join(known[:8]) + (", ..." if len(known) > 8 else "")
            hint = f"; did you mean {close[0]!r}?" if close else (f"; known keys here: {listed}" if known else "")
            lines.append(f"{source}: {key}: unknown key{hint}")
        elif kind == "missing":
            lines.append(f"{source}: {key}: required but missing")
        else:
            msg = err["msg"].removeprefix("Value error, ")
            # A quantity error already quotes the value it could not use; a whole-profile check names its keys.
            got = "" if isinstance(value, dict) or kind in ("quantity", "envelope", "cross_check") else \
                f" (got {shown(value)})"
            lines.append(f"{source}: {key}: {msg}{got}" if loc else f"{source}: {msg}{got}")
    kept = lines[:1]
    for line in lines[1:]:
        if sum(len(x) + 2 for x in kept) + len(line) + len(" (and 99 more)") > max_chars:
            break
        kept.append(line)
    if len(errors) > len(kept) and kept:
        kept[-1] += f" (and {len(errors) - len(kept)} more)"
    return "\n".join(kept)


def _resolve_payload_file(data: dict[str, Any], base_dir: Path, source: str) -> dict[str, Any]:
    payload = data.get("payload")
    if not isinstance(payload, dict) or not payload.get("file"):
        return data
    file = Path(str(payload["file"])).expanduser()
    if not file.is_absolute():
        file = base_dir / file
    try:
        found = file.is_file()
    except (OSError, ValueError):  # a name the file system refuses (too long, a NUL)
        found = False
    loaded = _read_yaml(file) if found else None
    if loaded is None:
        raise ProfileError(f"{source}: payload.file: {clip(str(file), 120)} not found; run `ftgrasp calibrate` to "
                           "write it")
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
    if name_or_path is not None and not str(name_or_path).strip():
        raise ProfileError("--profile '' names no profile; give a shipped name (e.g. twin, sim) or a YAML file")
    path = find_profile(str(name_or_path or DEFAULT_PROFILE))
    data = _load_layers(path, ())
    data = apply_overrides(data, list(overrides or []))
    check_shape(data, str(path))
    data = _resolve_payload_file(data, path.parent, str(path))
    data.setdefault("name", path.stem)
    if "twin" in data:
        raise ProfileError(f"{path}: twin: the twin's settings are its drivers' options now: the scene, its pose "
                           "error and seed under drivers.ft.options.scene, the seated start as "
                           "drivers.arm.options.start (`ftgrasp profile show --drivers`)")
    try:
        profile = Profile.model_validate(data)
    except ValidationError as exc:
        # a value an override gave (--set, a sweep's set) is the override's, not the file's
        keys = [o.split("=", 1)[0].strip() for o in overrides or []]
        errors = ordered_errors(exc)  # the first as format_validation_error shows it
        loc = ".".join(str(part) for part in errors[0]["loc"]) if errors else ""
        if loc:
            given = next((k for k in reversed(keys) if loc == k or loc.startswith(k + ".") or k.startswith(loc + ".")),
                         None)
        else:  # a whole-profile check (the envelope, a cross-check) names its keys in its message
            msg = str(errors[0].get("msg", "")) if errors else ""
            given = next((k for k in reversed(keys) if re.search(rf"(?<![\w.]){re.escape(k)}(?![\w])", msg)), None)
        where = f"{path.name} + override" if given else str(path)  # the message names the key
        raise ProfileError(format_validation_error(where, exc)) from None
    profile._written = written_units(data)
    return profile


# --- units as written --------------------------------------------------------------------------------------
def written_units(data: Any, path: tuple[str | int, ...] = ()) -> dict[tuple[str | int, ...], str]:
    """Key path → the unit each number in raw profile ``data`` was written in: a quantity string's unit as it was
    spelled (``"50 FTU"`` → ``"FTU"``), "" for a plain number."""
    found: dict[tuple[str | int, ...], str] = {}
    if isinstance(data, dict):
        for k, v in data.items():
            if isinstance(k, str):
                found.update(written_units(v, (*path, k)))
    elif isinstance(data, list | tuple):
        for i, v in enumerate(data):
            found.update(written_units(v, (*path, i)))
    elif isinstance(data, int | float) and not isinstance(data, bool):
        found[path] = ""
    elif isinstance(data, str) and len(data) <= 200:
        unit = _unit_written(data)
        if unit is not None:
            found[path] = unit
    return found


_LEADING_NUMBER = re.compile(r"^\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _unit_written(text: str) -> str | None:
    """The unit of a quantity string as it was written (``"3.6 mm/s"`` → ``"mm/s"``), "" for a bare number, None
    for text that is no quantity."""
    from ftgrasp.units import ureg

    try:
        q = ureg.parse_expression(text.strip())
    except Exception:  # pint raises several unrelated types for text that is no quantity
        return None
    if isinstance(q, int | float):
        return ""
    if not hasattr(q, "units"):
        return None
    if q.units == ureg.dimensionless:
        return ""
    match = _LEADING_NUMBER.match(text)
    unit = text[match.end():].strip() if match else ""
    # The text after the number is the unit only when the number times it is the value ("27 ms + 1 ms" is no
    # number and a unit); otherwise pint's own unit of the value.
    if unit and match:
        try:
            again = float(text[:match.end()]) * ureg.parse_expression(f"1 {unit}")
            if math.isclose(float(again.to_base_units().magnitude), float(q.to_base_units().magnitude),
                            rel_tol=1e-12, abs_tol=0.0) and again.dimensionality == q.dimensionality:
                return unit
        except Exception:  # pint raises several unrelated types for what is no unit
            pass
    return f"{q.units:~}"


def as_written(shown: Any, si: Any, written: dict[tuple[str | int, ...], str],
               path: tuple[str | int, ...] = ()) -> None:
    """Rewrite, in place, each quantity string of ``shown`` (a dump with units) whose path ``written`` names in
    the unit written there, from the SI value at the same path of ``si`` (a dump without)."""
    if isinstance(shown, dict) and isinstance(si, dict):
        keys: list[Any] = [k for k in shown if k in si]
    elif isinstance(shown, list) and isinstance(si, list):
        keys = list(range(min(len(shown), len(si))))
    else:
        return
    for k in keys:
        here = (*path, k)
        if isinstance(shown[k], str) and isinstance(si[k], int | float) and here in written:
            shown[k] = _in_unit(shown[k], float(si[k]), written[here])
        else:
            as_written(shown[k], si[k], written, here)


def _in_unit(display: str, value: float, unit: str) -> str:
    """``value`` (SI) as a quantity string in ``unit`` ("": the SI unit of the kind ``display``'s unit is shown
    for); ``display`` unchanged when pint cannot convert it."""
    from ftgrasp.quantities import DISPLAY, SI, magnitude_text
    from ftgrasp.units import ureg

    parts = display.split(" ", 1)
    if len(parts) != 2:
        return display
    if not unit:
        kinds = [k for k, shown in DISPLAY.items() if shown == parts[1]]
        if not kinds:
            return display
        unit = SI[kinds[0]]
    try:
        factor = float(ureg.parse_expression(f"1 {unit}").to_base_units().magnitude)
    except Exception:  # a unit pint cannot convert: leave the display unit
        return display
    if factor == 0.0 or not math.isfinite(factor):
        return display
    return f"{magnitude_text(value / factor)} {unit}"
