"""The three hardware roles and their data types.

Modelled on ros2_control's split: a sensor can only be read, actuators are read and written. Every driver has
the lifecycle

    unconfigured --configure()--> inactive --activate()--> active --deactivate()--> inactive --close()--> closed

``configure()`` opens the link and makes the device readable, ``activate()`` allows commands, ``close()`` is
safe to call any number of times from any state, and every driver is a context manager (``with`` configures on
entry if needed and closes on exit). Subclasses implement the ``_on_*`` hooks; the base class enforces the order
and turns misuse into a `DriverError` that names the driver.

All values are SI: metres, radians, newtons, newton-metres, seconds. Poses are 4x4 homogeneous matrices.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict

from ftgrasp.errors import ConfigError, DriverError

Array = NDArray[np.float64]


@dataclass(slots=True)
class WrenchSample:
    """One reading of a wrist force/torque sensor, in the sensor frame, after the device's calibration.

    ``wrench`` is (fx, fy, fz, tx, ty, tz) in N and N·m; ``stamp`` the time (s) at which the sample arrived:
    ``time.monotonic()`` for a real device, the simulation's time for a simulated one (``Driver.simulated``);
    ``seq`` a number that increases by at least one for each new sample from the device (a sequence that does
    not advance means the sensor stopped); ``saturated`` is true when any gauge was at its
    limit (the wrench is then unusable); ``status`` is the device's status word, 0 when healthy.
    """

    wrench: Array
    stamp: float
    seq: int
    saturated: bool = False
    status: int = 0


@dataclass(slots=True)
class ArmState:
    """Where the arm is: ``flange`` pose (4x4, base frame, m), ``joints`` (rad) when known, ``stamp`` (s)."""

    flange: Array
    joints: Array | None
    stamp: float


class GripperCommand(enum.Enum):
    """What a gripper can be told to do."""

    OPEN = "open"
    CLOSE = "close"


@dataclass(slots=True)
class GripperState:
    """What a gripper reports.

    ``opening`` is the distance between the fingers (m) when the gripper can measure it, else None;
    ``open_switch``/``closed_switch`` are the end-stop switches; ``pressure_ok`` false means supply pressure
    was lost; ``commanded`` is the last command written (None before the first).
    """

    opening: float | None
    open_switch: bool
    closed_switch: bool
    pressure_ok: bool
    stamp: float
    commanded: GripperCommand | None = None


@dataclass(frozen=True)
class GripperCapabilities:
    """What a gripper measures, so the strategy uses the evidence that exists and never needs what does not.

    ``end_switches``: reed switches at the open and closed end of the stroke (most pneumatic grippers: a closed
    switch not reached on a close means the fingers stopped on a part); ``opening``: an analog finger opening
    (a position sensor on the cylinder: `GripperState.opening` is then a number, else None); ``opening_source``:
    where the opening comes from, for people (e.g. "CiA 401 analog input 0x6401 sub 1, two-point calibration").
    """

    end_switches: bool = True
    opening: bool = False
    opening_source: str = ""
    #: the longest a full close takes (s), when the gripper knows it (its valve and flow settings): with end
    #: switches only, a close whose closed switch is not made by then stopped on a part
    stroke_time: float | None = None

    def describe(self) -> str:
        """One line for ``ftgrasp check``."""
        parts = ["end switches" if self.end_switches else "no end switches"]
        parts.append(f"finger opening ({self.opening_source})" if self.opening and self.opening_source
                     else "finger opening" if self.opening else "no opening readout")
        if self.stroke_time is not None:
            parts.append(f"full stroke within {self.stroke_time:g} s")
        return ", ".join(parts)


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


@runtime_checkable
class Simulation(Protocol):
    """A simulated world that the sim clock advances by one loop period instead of sleeping."""

    @property
    def time(self) -> float:
        """Simulated time in s."""
        ...

    def advance(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds."""
        ...


class SimulationClock:
    """The face a simulated world shows the controller (``DriverContext.simulation``): its `time` and `advance`,
    nothing else. A driver of a simulated cell registers its world through it, so no code given the context can
    reach the world by duck typing (its scene, its truth); the drivers keep the world in ``DriverContext.shared``.
    """

    __slots__ = ("_advance", "_time")

    def __init__(self, world: Simulation) -> None:
        self._time: Callable[[], float] = lambda: world.time
        self._advance: Callable[[float], None] = world.advance

    @property
    def time(self) -> float:
        """Simulated time in s."""
        return self._time()

    def advance(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds."""
        self._advance(dt)


@runtime_checkable
class GroundTruth(Protocol):
    """What really happened in a simulated cell: an optional protocol that only simulated drivers implement.

    Only the reporting layer (`ftgrasp.report`: summaries, JSON, the figures' truth lines, sweep judgements)
    reads it. The controller (laws, sensing, the strategy, the session, the loop) never does: a decision taken on
    simulator data passes on the twin and fails on the cell. All values are SI in the base frame unless said.
    """

    def ground_truth(self) -> dict[str, Any]:
        """A JSON-ready snapshot: ``tool_pose`` (4x4), the fixture's true pose and its ``top_normal``, and what
        else the scene knows (``seat_pose``, ``pin_contact_tool``, ...). After close: the last state seen."""
        ...

    def true_contact_centre(self) -> Array | None:
        """Where the fixture really touches the tool now: the normal-force-weighted centre of the contact points,
        in the tool frame S (m); None without contact."""
        ...

    def true_seat_error(self, tool_pose: Array) -> tuple[float, float] | None:
        """How far ``tool_pose`` (S, 4x4, base frame) is from the true seat on the fixture: (mm, deg); None when
        the scene has no seat."""
        ...


def require_unit(axis: str, text: str) -> None:
    """Refuse (`ConfigError`) a pose error or step ``--axis`` typed as a bare number: SI in a profile, but mm or
    deg far more often than m or rad where a person types it."""
    text = text.strip()
    try:
        float(text)
    except ValueError:
        return
    raise ConfigError(f"--{axis} {text}: give a unit, e.g. --{axis} {text}{'mm' if axis[0] == 'd' else 'deg'}")


@dataclass(frozen=True)
class Scenario:
    """What a run asks of a simulated cell, from the CLI: ``scene`` (its name), the fixture's pose ``error`` (axis
    ``dx dy dz rx ry rz`` → a quantity with its unit, e.g. ``"3 mm"``), ``seed`` (draw the error at random), and
    ``seated`` (start with the tool seated on the fixture, fingers closed: what `release` needs)."""

    scene: str | None = None
    error: Mapping[str, str] = field(default_factory=dict)
    seed: int | None = None
    seated: bool = False

    AXES: ClassVar[tuple[str, ...]] = ("dx", "dy", "dz", "rx", "ry", "rz")

    def __post_init__(self) -> None:
        """Refuse, with `ConfigError`, what no cell could stage: an axis not in `AXES`, a pose error without its
        unit (a bare number: mm or deg?), a seed beside an explicit error (the seed draws the whole error)."""
        if self.scene is not None and not self.scene.strip():
            raise ConfigError("--scene '' names no scene; give one the cell stages (the twin: lug, pin, block)")
        object.__setattr__(self, "error", {axis: str(text).strip() for axis, text in self.error.items()})
        unknown = sorted(set(self.error) - set(self.AXES))
        if unknown:
            raise ConfigError(f"--{unknown[0]}: not a pose error axis; choose {', '.join(self.AXES)}")
        for axis in self.AXES:
            require_unit(axis, str(self.error.get(axis, "")))
        if self.seed is not None and self.seed < 0:
            raise ConfigError(f"--seed {self.seed}: a seed is a whole number from 0 up")
        if self.seed is not None and self.error:
            given = " ".join(f"--{a}" for a in self.AXES if a in self.error)
            raise ConfigError(f"--seed draws the whole pose error; drop {given} or --seed")

    def __bool__(self) -> bool:
        return self.scene is not None or bool(self.error) or self.seed is not None or self.seated


@dataclass
class DriverContext:
    """What the session gives every driver it builds.

    ``shared`` lets drivers of one session share a resource (e.g. the twin's one physics world, one CAN bus)
    through `get_or_create`; a driver that simulates its device registers the world in ``simulation`` so the
    session can drive it with the sim clock. ``settings`` carries the profile sections a driver may need (the tool
    geometry, the payload, the loop), as plain dicts of SI values.
    """

    settings: Mapping[str, Any] = field(default_factory=dict)
    shared: dict[str, Any] = field(default_factory=dict)
    simulation: Simulation | None = None
    gui: bool = False

    def get_or_create(self, key: str, factory: Callable[[], Any]) -> Any:
        if key not in self.shared:
            self.shared[key] = factory()
        return self.shared[key]


class NoOptions(BaseModel):
    """Options of a driver that takes none."""

    model_config = ConfigDict(extra="forbid")


class Driver(ABC):  # noqa: B024 - abstract through its role subclasses
    """Base of every driver: the lifecycle, the context manager, and the name used in messages.

    A subclass sets ``role`` and ``Options`` (a pydantic model, ``extra="forbid"``, validated from the
    profile's ``drivers.<role>.options``) and implements the ``_on_*`` hooks it needs.
    """

    role: ClassVar[str] = ""
    Options: ClassVar[type[BaseModel]] = NoOptions
    #: True for a driver of a simulated device: its stamps are the simulation's time, not time.monotonic().
    simulated: ClassVar[bool] = False
    #: True for a driver that can show its simulated world in a window (the CLI's ``--gui``).
    has_gui: ClassVar[bool] = False

    @classmethod
    def scenario_overrides(cls, scenario: Scenario) -> list[str] | None:
        """The profile overrides (``KEY.PATH=VALUE``, in this driver's own options) that stage ``scenario``, or
        None when this driver stages none (a real device). A capability of simulated drivers: the CLI's
        ``--scene``, ``--dx`` … ``--rz``, ``--seed`` and the seated start of ``release`` go through it. Raises
        `ConfigError` for a scenario the driver cannot stage (an unknown scene, a quantity without a unit)."""
        return None

    @classmethod
    def profile_problems(cls, profile: Any, options: Mapping[str, BaseModel]) -> list[str]:
        """What in ``profile`` contradicts this driver's configuration: one line each, empty when nothing does.
        ``options`` holds every role's validated driver options, by role. `ftgrasp profile check` and every run
        refuse a profile with a problem (exit 2) before any device is opened."""
        return []

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        self.options = options if options is not None else self.Options()
        self.context = context if context is not None else DriverContext()
        self.name = name or type(self).__name__
        self.state = Lifecycle.UNCONFIGURED

    # --- lifecycle -------------------------------------------------------------------------------------
    def configure(self) -> None:
        """Open the link; afterwards ``read()`` works. Raises `DriverError` with what to check."""
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._on_configure()
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Allow commands (actuators) or start streaming (sensors)."""
        self._require(Lifecycle.INACTIVE, "activate")
        self._on_activate()
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Stop accepting commands and leave the device in its safe state."""
        self._require(Lifecycle.ACTIVE, "deactivate")
        try:
            self._on_deactivate()
        finally:
            self.state = Lifecycle.INACTIVE

    def close(self) -> None:
        """Release the device. Safe to call twice and from any state; deactivates first when active."""
        if self.state is Lifecycle.CLOSED:
            return
        try:
            if self.state is Lifecycle.ACTIVE:
                self.deactivate()
        finally:
            try:
                if self.state is not Lifecycle.UNCONFIGURED:
                    self._on_close()
            finally:
                self.state = Lifecycle.CLOSED

    def identity(self) -> dict[str, Any]:
        """What the device says it is (model, serial, firmware); shown by ``ftgrasp check``."""
        return {"driver": self.name}

    def _require(self, expected: Lifecycle, action: str) -> None:
        if self.state is not expected:
            raise DriverError(f"{self.name}: cannot {action} while {self.state.value} "
                              f"(expected {expected.value})")

    def _require_readable(self) -> None:
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise DriverError(f"{self.name}: read while {self.state.value}; call configure() first")

    def _require_active(self) -> None:
        if self.state is not Lifecycle.ACTIVE:
            raise DriverError(f"{self.name}: command while {self.state.value}; call activate() first")

    def _on_configure(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_close(self) -> None:  # noqa: B027 - optional hook
        pass

    # --- context manager -------------------------------------------------------------------------------
    def __enter__(self) -> Self:
        if self.state is Lifecycle.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} {self.state.value}>"


class ForceTorqueSensor(Driver):
    """A wrist force/torque sensor: read-only. It applies the device's calibration and nothing else."""

    role: ClassVar[str] = "ft"

    @property
    def filter_delay(self) -> float:
        """How far (s) the device's own filtering makes its samples trail a steadily rising force (its ramp lag;
        a sample's age, stamp to now, is not part of it). 0 when the device does not filter or the driver cannot
        tell; `ftgrasp check` prints it, and the approach's contact speed allows for it."""
        return 0.0

    def read(self) -> WrenchSample:
        """The newest sample: a streaming device's latest, or one poll's round trip (bounded by the driver's
        timeout) for a device that only answers polls. Raises `DriverError` on a link failure."""
        self._require_readable()
        return self._read()

    @abstractmethod
    def _read(self) -> WrenchSample: ...


class Arm(Driver):
    """A Cartesian-commanded arm: the driver does its own kinematics."""

    role: ClassVar[str] = "arm"

    def read(self) -> ArmState:
        self._require_readable()
        return self._read()

    def write(self, flange_setpoint: Array) -> None:
        """Command the flange pose (4x4, base frame) for the next control period."""
        self._require_active()
        self._write(flange_setpoint)

    @abstractmethod
    def _read(self) -> ArmState: ...

    @abstractmethod
    def _write(self, flange_setpoint: Array) -> None: ...


class Gripper(Driver):
    """A gripper commanded open or closed."""

    role: ClassVar[str] = "gripper"

    def capabilities(self) -> GripperCapabilities:
        """What this gripper measures (from its options: an opening readout is configured or not). The default is
        a valve gripper with end switches and no opening readout; a driver that measures more says so."""
        return GripperCapabilities()

    def read(self) -> GripperState:
        self._require_readable()
        return self._read()

    def write(self, command: GripperCommand) -> None:
        self._require_active()
        self._write(command)

    @abstractmethod
    def _read(self) -> GripperState: ...

    @abstractmethod
    def _write(self, command: GripperCommand) -> None: ...


ROLES: dict[str, type[Driver]] = {"ft": ForceTorqueSensor, "arm": Arm, "gripper": Gripper}
