"""ftgrasp's one door to the driver registry in the ``drivers`` package.

The controller never imports device code by name: it asks the registry (``drivers/__init__.py``) for a
driver class by the name a profile gives. The registry module is imported lazily here, so importing ftgrasp,
``--help`` and profile checks never pull in device code or vendor packages.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from pydantic import BaseModel, ValidationError

from ftgrasp.errors import DriverError, FtgraspError, ProfileError
from ftgrasp.hal import Driver, DriverContext

REGISTRY_MODULE = "drivers"


def _registry() -> ModuleType:
    try:
        return importlib.import_module(REGISTRY_MODULE)
    except ImportError as exc:
        raise DriverError(f"the driver registry ({REGISTRY_MODULE}) is not installed: {exc}; "
                          "reinstall ftgrasp with `pip install -e .`") from exc


def driver_class(name: str, role: str | None = None) -> type[Driver]:
    cls: type[Driver] = _registry().load(name, role)
    return cls


def describe() -> list[Any]:
    """`drivers.DriverInfo` for every registered driver."""
    infos: list[Any] = _registry().describe()
    return infos


def emulator_main(name: str) -> Any:
    """The ``main(argv) -> int`` of the device emulator ``name`` (``ftgrasp emulate``)."""
    return _registry().emulator_main(name)


def validate_options(cls: type[Driver], options: dict[str, Any], where: str) -> BaseModel:
    """Validate a driver's options from the profile with the driver's own schema."""
    from ftgrasp.profile import format_validation_error
    from ftgrasp.quantities import boolean_count

    flag = boolean_count(cls.Options, options)  # pydantic reads node_id: true as 1, output: true as output 1
    if flag is not None:
        raise ProfileError(f"{where}: {flag}: expected a whole number, not a boolean (got {options[flag]!r})")
    try:
        return cls.Options.model_validate(options)
    except ValidationError as exc:
        raise ProfileError(format_validation_error(where, exc, model=cls.Options)) from None


ROLES = ("ft", "arm", "gripper")


def driver_context(profile: Any, gui: bool = False) -> DriverContext:
    """The context the drivers of one session share: the profile sections a driver may need, as SI dicts."""
    return DriverContext(settings={"tool": profile.tool.model_dump(), "payload": profile.payload.model_dump(),
                                   "loop": profile.loop.model_dump()},
                         gui=gui)


def build(role: str, name: str, options: dict[str, Any], context: DriverContext, where: str) -> Driver:
    """Load, validate and construct the driver ``name`` for ``role`` (nothing is opened yet)."""
    cls = driver_class(name, role)
    return cls(validate_options(cls, options, where), context, name=name)


@dataclass
class Cell:
    """A profile's drivers, built (constructed, nothing opened) around one shared context."""

    context: DriverContext
    drivers: dict[str, Driver] = field(default_factory=dict)  # by role, in ROLES order
    errors: dict[str, FtgraspError] = field(default_factory=dict)  # by role: what kept a driver from being built


def profile_problems(profile: Any, where: str | None = None) -> list[str]:
    """Every driver's `Driver.profile_problems` for ``profile``, each line prefixed with ``where`` (the profile's
    name by default). Raises `ProfileError` for an unknown driver or options its schema refuses."""
    where = where or profile.name
    classes: dict[str, type[Driver]] = {}
    options: dict[str, BaseModel] = {}
    for role in ROLES:
        settings = getattr(profile.drivers, role)
        if settings is None:
            continue
        try:
            classes[role] = driver_class(settings.driver, role)
        except FtgraspError as exc:
            raise ProfileError(f"{where}: drivers.{role}.driver: {exc}") from None
        options[role] = validate_options(classes[role], settings.options, f"{where}: drivers.{role}.options")
    problems: list[str] = []
    if profile.loop.clock == "sim" and not any(getattr(cls, "simulated", False) for cls in classes.values()):
        # The sim clock advances a simulated world instead of sleeping: with real devices only, the session
        # would find out after opening them.
        problems.append(f"{where}: loop.clock is 'sim' but no driver simulates its device; use loop.clock: wall")
    seen: set[type[Driver]] = set()
    for cls in classes.values():
        if cls in seen:
            continue
        seen.add(cls)
        problems += [f"{where}: {line}" for line in cls.profile_problems(profile, options)]
    return list(dict.fromkeys(problems))  # a problem several drivers see is one problem


def driver_options(profile: Any, where: str) -> list[tuple[str, str, BaseModel]]:
    """(role, driver name, its options as its schema reads them) for each configured driver of ``profile``
    (nothing is opened): `ProfileError` naming ``where`` for a driver not found or options it refuses."""
    found = []
    for role in ("ft", "arm", "gripper"):
        settings = getattr(profile.drivers, role)
        if settings is None:
            continue
        try:
            cls = driver_class(settings.driver, role)
        except FtgraspError as exc:
            raise ProfileError(f"{where}: drivers.{role}.driver: {exc}") from None
        options = validate_options(cls, settings.options, f"{where}: drivers.{role}.options")
        found.append((role, settings.driver, options))
    return found


def check_drivers(profile: Any, where: str) -> list[tuple[str, str]]:
    """Each configured driver of ``profile`` found and its options valid for it (`driver_options`), and the
    drivers consistent with each other, as `ftgrasp profile check` checks them: (role, driver name) for each."""
    found = [(role, name) for role, name, _ in driver_options(profile, where)]
    require_consistent(profile, where)
    return found


def require_consistent(profile: Any, where: str | None = None) -> None:
    """Raise `ProfileError` with every line of `profile_problems` (none: return)."""
    problems = profile_problems(profile, where)
    if problems:
        raise ProfileError(problems[0] if len(problems) == 1 else
                           f"{len(problems)} problems: " + "; ".join(problems))


def build_cell(profile: Any, gui: bool = False, roles: tuple[str, ...] = ROLES, keep_going: bool = False) -> Cell:
    """Build the drivers of ``profile`` for ``roles`` (constructed, nothing opened) in one shared context.

    A profile whose drivers find problems in it (`profile_problems`) is refused with `ProfileError` first. With
    ``keep_going`` a role whose driver cannot be built is left out and its error kept in ``Cell.errors`` (``ftgrasp
    check`` reports every role); otherwise the first error is raised.
    """
    if not keep_going:
        require_consistent(profile)
    cell = Cell(driver_context(profile, gui))
    for role in roles:
        settings = getattr(profile.drivers, role)
        if settings is None:
            continue
        try:
            cell.drivers[role] = build(role, settings.driver, settings.options, cell.context,
                                       where=f"{profile.name}: drivers.{role}.options")
        except FtgraspError as exc:
            if not keep_going:
                raise
            cell.errors[role] = exc
    return cell
