"""Units: one pint registry for the whole program.

Inside ftgrasp every number is SI (m, rad, N, N·m, s, kg, Pa). At the edges — profiles and ``--set`` overrides —
a value may be a quantity string with units, or a plain number taken to be in the documented SI unit.

Two units of the original testbed are defined here (``docs/thesis-numbers.md``):

- ``FTU``: the LORD wrist sensor's force unit, 5 ounce-force = 1.3901 N.
- ``LTU``: the torque unit of the thesis's appendix code, where contact points are computed as
  ``x = -(Ty * 4) / Fz`` in inches; one unit is FTU·in / 4 = 8.8270e-3 N·m, so ``ROT_THRESHOLD 200`` is
  ``200 LTU`` = 1.7654 N·m (the profiles' 1.766 N·m rounds it up).
"""

from __future__ import annotations

import math
import reprlib
from functools import lru_cache
from typing import Any

import pint

from ftgrasp.errors import UnitError

ureg: Any = pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
ureg.define("FTU = 5 * force_ounce")
ureg.define("LTU = 0.25 * FTU * inch")
Quantity = ureg.Quantity

#: Longest echo of a value a user wrote that an error message carries: a hostile profile (a megabyte string, an
#: alias bomb expanded into a nested list) must not turn into a megabyte error line.
ECHO_LIMIT = 80
#: Longest quantity string read at all: ``"0.1 mm / (28 ms)"`` is 16 characters; pint's parser is not meant for
#: kilobytes of expression.
MAX_QUANTITY_TEXT = 200

_echo = reprlib.Repr()
_echo.maxlevel = 3
_echo.maxlist = _echo.maxtuple = _echo.maxdict = _echo.maxset = 6
_echo.maxstring = _echo.maxother = ECHO_LIMIT
_echo.maxlong = 40


def clip(text: str, limit: int = ECHO_LIMIT) -> str:
    """``text`` cut to at most ``limit`` characters."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def shown(value: Any, limit: int = ECHO_LIMIT) -> str:
    """``repr(value)`` cut to at most ``limit`` characters (nested data, long strings and huge integers included),
    for echoing what a user wrote back in a one-line error."""
    text = _echo.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."

#: The SI unit each kind of profile value is stored in, with an example for error messages.
KINDS: dict[str, tuple[str, str]] = {
    "length": ("m", "0.1 mm"),
    "speed": ("m/s", "3.6 mm/s"),
    "acceleration": ("m/s**2", "0.5 m/s**2"),
    "angle": ("rad", "11.1 deg"),
    "angular_speed": ("rad/s", "0.2 deg/s"),
    "force": ("N", "50 FTU"),
    "torque": ("N*m", "1.766 N*m"),
    "time": ("s", "28 ms"),
    "frequency": ("Hz", "104 Hz"),
    "mass": ("kg", "1.2 kg"),
    "pressure": ("Pa", "5 bar"),
    "area": ("m**2", "3.1 cm**2"),
    "stiffness": ("N/m", "20 N/mm"),
    "rotational_stiffness": ("N*m/rad", "50 N*m/rad"),
    "force_gain": ("m/N", "0.02 mm/N"),
    "torque_gain": ("rad/(N*m)", "0.01 rad/(N*m)"),
    "dimensionless": ("", "0.5"),
}


@lru_cache(maxsize=64)
def _unit(kind: str) -> Any:
    return ureg.Unit(KINDS[kind][0])


def to_si(value: Any, kind: str, key: str = "value") -> float:
    """Return ``value`` as a float in the SI unit of ``kind``.

    ``value`` may be an int or float (already SI), a numeric string (``"0.028"``, SI) or a quantity string
    (``"28 ms"``). Raises `UnitError` naming ``key`` when the string does not parse, the dimension is wrong,
    or the result is not finite.
    """
    si_unit, example = KINDS[kind]
    what = kind.replace("_", " ")
    article = "an" if what[0] in "aeiou" else "a"
    expected = f"{article} {what} such as '{example}'" + (f" or a number in {si_unit}" if si_unit else "")
    if isinstance(value, bool):
        raise UnitError(f"{key}: got {shown(value)}; expected {expected}")
    try:
        number = _number(value, kind, key, expected)
    except OverflowError:  # a 400-digit integer, or a quantity whose conversion leaves the float range
        raise UnitError(f"{key}: {shown(value)} is too large to be a number; expected {expected}") from None
    if not math.isfinite(number):
        raise UnitError(f"{key}: {shown(value)} is not a finite number; expected {expected}")
    return number


def _number(value: Any, kind: str, key: str, expected: str) -> float:
    if isinstance(value, int | float):
        return float(value)
    if not isinstance(value, str):
        raise UnitError(f"{key}: got {shown(value)} ({type(value).__name__}); expected {expected}")
    text = value.strip()
    if not text:  # pint reads "" as the number 1
        raise UnitError(f"{key}: got an empty string; expected {expected}")
    if len(text) > MAX_QUANTITY_TEXT:
        raise UnitError(f"{key}: {shown(value)} is {len(text)} characters, longer than any quantity "
                        f"({MAX_QUANTITY_TEXT} at most); expected {expected}")
    try:
        parsed: Any = ureg.parse_expression(text)
    except OverflowError:
        raise
    except Exception as exc:  # pint raises several unrelated types for garbage input
        raise UnitError(f"{key}: cannot read {shown(value)} as a quantity; expected {expected}") from exc
    if isinstance(parsed, int | float):
        return float(parsed)
    if not hasattr(parsed, "units"):  # pint evaluates some inputs to other objects
        raise UnitError(f"{key}: cannot read {shown(value)} as a quantity; expected {expected}")
    if parsed.units == ureg.dimensionless:  # a bare number such as "0.028" (pint wraps it): SI
        return float(parsed.magnitude)
    try:
        return float(parsed.to(_unit(kind)).magnitude)
    except pint.DimensionalityError as exc:
        raise UnitError(f"{key}: {shown(value)} has units of {parsed.dimensionality}; expected {expected}") from exc
    except (TypeError, ValueError) as exc:  # a magnitude pint cannot convert (a complex number, ...)
        raise UnitError(f"{key}: cannot read {shown(value)} as a quantity; expected {expected}") from exc


def format_si(value: float, kind: str, display: str | None = None) -> str:
    """Format an SI value for people, optionally converted to ``display`` units (e.g. ``"mm/s"``)."""
    unit = KINDS[kind][0]
    if display is None or not unit:
        return f"{value:.6g} {unit}".strip()
    q = Quantity(value, unit).to(display)
    return f"{q.magnitude:.6g} {display}"
