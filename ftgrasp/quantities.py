"""Pydantic field types that accept quantities with units and store SI floats.

``Length`` accepts ``0.0001``, ``"0.1 mm"`` or ``"0.01 cm"`` and stores 1e-4 (m). When a model is dumped with
``context={"units": True}`` each value is written back as a quantity string in a unit people read
(``"0.1 mm"``), which loads again to the same number.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, PlainSerializer, SerializationInfo, field_validator
from pydantic_core import PydanticCustomError

from ftgrasp.errors import UnitError
from ftgrasp.units import Quantity, to_si

#: The unit each kind is shown in by ``ftgrasp profile show``.
DISPLAY: dict[str, str] = {
    "length": "mm", "speed": "mm/s", "acceleration": "m/s**2", "angle": "deg", "angular_speed": "deg/s",
    "force": "N", "torque": "N*m", "time": "ms", "frequency": "Hz", "mass": "kg", "pressure": "bar",
    "area": "mm**2", "stiffness": "N/mm", "rotational_stiffness": "N*m/rad", "force_gain": "mm/N",
    "torque_gain": "deg/(N*m)", "dimensionless": "",
}
#: The SI unit each kind is stored in.
SI: dict[str, str] = {
    "length": "m", "speed": "m/s", "acceleration": "m/s**2", "angle": "rad", "angular_speed": "rad/s", "force": "N",
    "torque": "N*m", "time": "s", "frequency": "Hz", "mass": "kg", "pressure": "Pa", "area": "m**2",
    "stiffness": "N/m", "rotational_stiffness": "N*m/rad", "force_gain": "m/N", "torque_gain": "rad/(N*m)",
}
_SI = SI


def _parser(kind: str) -> Any:
    def parse(value: Any) -> float:
        # The key path is added by the profile loader from pydantic's error location.
        try:
            return to_si(value, kind, key="")
        except UnitError as exc:
            raise PydanticCustomError("quantity", str(exc).removeprefix(": ")) from None
    return parse


def magnitude_text(value: float) -> str:
    """``value`` in six digits when they load back to it (to 1e-12), else every digit."""
    text = f"{value:.6g}"
    return text if math.isclose(float(text), value, rel_tol=1e-12) else repr(value)


def _serializer(kind: str) -> Any:
    def serialize(value: float, info: SerializationInfo) -> Any:
        context = info.context or {}
        if not context.get("units") or kind == "dimensionless":
            return value
        shown = float(Quantity(value, _SI[kind]).to(DISPLAY[kind]).magnitude)
        # Six digits read well. When they would not load back to the same number, the SI unit (a default is an
        # SI number: 0.35 rad/s, not 20.0535228... deg/s) if six digits of it would, else every digit.
        text = f"{shown:.6g}"
        if math.isclose(float(text), shown, rel_tol=1e-12):
            return f"{text} {DISPLAY[kind]}"
        if math.isclose(float(f"{value:.6g}"), value, rel_tol=1e-12):
            return f"{value:.6g} {_SI[kind]}"
        return f"{shown!r} {DISPLAY[kind]}"
    return serialize


# One Annotated alias per kind, spelled out so that type checkers see real type aliases.
Length = Annotated[float, BeforeValidator(_parser("length")), PlainSerializer(_serializer("length"))]
Speed = Annotated[float, BeforeValidator(_parser("speed")), PlainSerializer(_serializer("speed"))]
Angle = Annotated[float, BeforeValidator(_parser("angle")), PlainSerializer(_serializer("angle"))]
AngularSpeed = Annotated[float, BeforeValidator(_parser("angular_speed")),
                          PlainSerializer(_serializer("angular_speed"))]
Force = Annotated[float, BeforeValidator(_parser("force")), PlainSerializer(_serializer("force"))]
Torque = Annotated[float, BeforeValidator(_parser("torque")), PlainSerializer(_serializer("torque"))]
Time = Annotated[float, BeforeValidator(_parser("time")), PlainSerializer(_serializer("time"))]
Frequency = Annotated[float, BeforeValidator(_parser("frequency")), PlainSerializer(_serializer("frequency"))]
Mass = Annotated[float, BeforeValidator(_parser("mass")), PlainSerializer(_serializer("mass"))]
Pressure = Annotated[float, BeforeValidator(_parser("pressure")), PlainSerializer(_serializer("pressure"))]
Stiffness = Annotated[float, BeforeValidator(_parser("stiffness")), PlainSerializer(_serializer("stiffness"))]
ForceGain = Annotated[float, BeforeValidator(_parser("force_gain")), PlainSerializer(_serializer("force_gain"))]
TorqueGain = Annotated[float, BeforeValidator(_parser("torque_gain")), PlainSerializer(_serializer("torque_gain"))]
Number = Annotated[float, BeforeValidator(_parser("dimensionless")), PlainSerializer(_serializer("dimensionless"))]

Vec3Length = tuple[Length, Length, Length]
Vec3Angle = tuple[Angle, Angle, Angle]
Vec3 = tuple[Number, Number, Number]


class PoseError(BaseModel):
    """A pose error on each axis: translations dx, dy, dz (m), then rotations rx, ry, rz (rad), each accepting a
    quantity with its unit. The strategy's tolerances and a simulated fixture's error are both one."""

    model_config = ConfigDict(extra="forbid")

    dx: Length = 0.0
    dy: Length = 0.0
    dz: Length = 0.0
    rx: Angle = 0.0
    ry: Angle = 0.0
    rz: Angle = 0.0


def _counts(annotation: Any) -> bool:
    """Whether a field of this type holds whole numbers: int, int | None, list[int], tuple[int, ...], ..."""
    import types
    import typing

    if annotation is int:
        return True
    origin = typing.get_origin(annotation)
    if origin in (list, tuple, set, frozenset, typing.Union, types.UnionType):
        return any(_counts(a) for a in typing.get_args(annotation) if a is not Ellipsis and a is not type(None))
    return False


def _boolean_for_a_count(annotation: Any, value: Any) -> bool:
    """Whether ``value`` gives a boolean, in or out of a list, to a field of whole numbers."""
    values = value if isinstance(value, list | tuple) else [value]
    return any(isinstance(v, bool) for v in values) and _counts(annotation)


def boolean_count(model: type[BaseModel], data: Any) -> str | None:
    """The first field of ``model`` whose values are whole numbers and that ``data`` (a mapping of raw values) gives
    a boolean, in or out of a list; None when there is none. For option models that are not `CountsAreNumbers`."""
    if not isinstance(data, dict):
        return None
    for name, field in model.model_fields.items():
        if _boolean_for_a_count(field.annotation, data.get(name, data.get(field.alias) if field.alias else None)):
            return name
    return None


class CountsAreNumbers(BaseModel):
    """A model whose whole-number fields refuse a boolean: pydantic reads ``retries: true`` as 1 and ``n: false``
    as 0, where a person meant a flag or made a slip."""

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_a_count(cls, v: Any, info: Any) -> Any:
        if info.field_name is not None and _boolean_for_a_count(cls.model_fields[info.field_name].annotation, v):
            raise PydanticCustomError("int_type", "expected a whole number, not a boolean")
        return v
