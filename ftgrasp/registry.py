"""ftgrasp's one door to the driver registry in the ``drivers`` package.

The controller never imports device code by name: it asks the registry (``drivers/__init__.py``) for a
driver class by the name a profile gives. The registry module is imported lazily here, so importing ftgrasp,
``--help`` and profile checks never pull in device code or vendor packages.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from pydantic import BaseModel, ValidationError

from ftgrasp.errors import DriverError, ProfileError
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


def emulator_names() -> list[str]:
    names: list[str] = sorted(_registry().EMULATORS)
    return names


def validate_options(cls: type[Driver], options: dict[str, Any], where: str) -> BaseModel:
    """Validate a driver's options from the profile with the driver's own schema."""
    from ftgrasp.profile import format_validation_error

    try:
        return cls.Options.model_validate(options)
    except ValidationError as exc:
        raise ProfileError(format_validation_error(where, exc, model=cls.Options)) from None


def driver_context(profile: Any, gui: bool = False) -> DriverContext:
    """The context the drivers of one session share: the profile sections a driver may need, as SI dicts."""
    return DriverContext(settings={"tool": profile.tool.model_dump(), "twin": profile.twin.model_dump(),
                                   "payload": profile.payload.model_dump(), "loop": profile.loop.model_dump()},
                         gui=gui)


def build(role: str, name: str, options: dict[str, Any], context: DriverContext, where: str) -> Driver:
    """Load, validate and construct the driver ``name`` for ``role`` (nothing is opened yet)."""
    cls = driver_class(name, role)
    return cls(validate_options(cls, options, where), context, name=name)
