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

import contextlib
import math
import re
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


#: A number as Python writes one (nan and inf included: `to_si` then says they are not finite).
_NUMBER = re.compile(r"[+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|nan|inf(?:inity)?)", re.IGNORECASE)
_NAMES = re.compile(r"[^\W\d]+|[°%]")
#: What a unit expression is made of: unit names (letters of any script: mm, µm, Ω), °, %, the operators
#: pint reads (* / · ⋅ and a space between names), powers (** or ^ with a whole number, no leading zero: pint
#: reads mm**02 as mm**0 times 2; superscripts ² ³ ⁻¹), parentheses, and a number opening a parenthesised
#: quantity after an operator ("/(28 ms)").
_UNIT_TOKEN = re.compile(r"\s*(?:(?P<name>[^\W\d]+|[°%])|(?P<pow>(?:\*\*|\^)\s*[+-]?[1-9]\d*)(?![\d.eE])"
                         r"|(?P<op>[*/·⋅])|(?P<open>\()|(?P<close>\))|(?P<sup>⁻?[¹²³⁴⁵⁶⁷⁸⁹])(?![⁰¹²³⁴⁵⁶⁷⁸⁹])"
                         r"|(?P<num>(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?))")


@lru_cache(maxsize=4096)  # a profile's quantities are read again at every load
def well_formed(text: str) -> bool:
    """Whether ``text`` is one number followed by at most a unit expression, and nothing else: pint reads more
    (it drops what it cannot read, ``"5 mm!"`` is 5 mm, ``"∞ mm"`` 1 mm; it multiplies numbers written side
    by side, ``"2 5 mm"`` is 10 mm, ``"5 (3) mm"`` 15 mm, ``"5 mm**02"`` 10), which for a length an arm is sent
    by is a wrong move, not a guess."""
    m = _NUMBER.match(text.strip())
    if m is None:
        return False
    rest = text.strip()[m.end():]
    tokens: list[tuple[str, str]] = []
    pos = 0
    while pos < len(rest):
        t = _UNIT_TOKEN.match(rest, pos)
        if t is None or t.end() == pos:
            return False
        kind = t.lastgroup or ""
        tokens.append((kind, t.group(kind)))
        pos = t.end()
    return _unit_expression(tokens)


def _unit_expression(tokens: list[tuple[str, str]]) -> bool:
    """Whether ``tokens`` form a unit expression: factors (a name or a parenthesised expression, each with an
    optional power) joined by * · ⋅ / or by nothing (a space), optionally led by a /; or nothing at all. A
    parenthesised group that follows an operator may open with a number if it then names a unit
    ("0.1 mm/(28 ms)"); a number anywhere else is one more number multiplied in, and refused."""
    groups: list[list[bool]] = []  # per open parenthesis: [opened with a number, has named a unit]
    expect_factor = True  # at the start, after an operator or an opening parenthesis
    start = 1 if tokens and tokens[0] == ("op", "/") else 0
    for i in range(start, len(tokens)):
        kind, _ = tokens[i]
        before = tokens[i - 1][0] if i > 0 else ""
        if kind == "name":
            expect_factor = False
            if groups:
                groups[-1][1] = True
        elif kind == "open":
            if not expect_factor and before not in ("close", "name", "pow", "sup"):
                return False
            groups.append([False, False])
            expect_factor = True
        elif kind == "close":
            if expect_factor or not groups:
                return False
            opened_with_number, named = groups.pop()
            if opened_with_number and not named:
                return False  # "(3)": a bare number multiplied in
            if groups:
                groups[-1][1] = groups[-1][1] or named
        elif kind in ("pow", "sup"):
            if expect_factor:
                return False
        elif kind == "op":
            if expect_factor:
                return False
            expect_factor = True
        elif kind == "num" and before == "open" and i >= 2 and tokens[i - 2][0] == "op":
            groups[-1][0] = True  # a parenthesised quantity after an operator: "/(28 ms)"
            expect_factor = False
        else:  # a number where a unit goes
            return False
    return not groups and (not expect_factor or len(tokens) == start == 0)


#: Units without a dimension that are angles: read only where an angle goes (a kind whose SI unit has rad).
ANGLE_UNITS = frozenset({"rad", "radian", "radians", "mrad", "µrad", "urad", "deg", "degree", "degrees", "°",
                         "turn", "turns", "revolution", "revolutions", "arcmin", "arcminute", "arcsec", "arcsecond",
                         "grad", "gon"})
#: A parenthesised quantity that opens with a number: "(28 ms)" in "0.1 mm/(28 ms)".
_GROUP = re.compile(r"\(\s*(?:\d|\.\d)[^()]*\)")


@lru_cache(maxsize=4096)
def _multiplied_in(text: str, kind: str) -> str | None:
    """What, in a well-formed quantity, multiplies its number by a factor a person does not read as its unit;
    None when nothing does. pint takes a unit without a dimension as a factor: "5 mm%" is 0.05 mm, "5 mm/deg"
    286 mm, "5 mm pi" 15.7 mm; and units that cancel leave a number: "5 m/mm" is 5000 (as an angle, rad), "5
    mm*(3 s/s)" 15 mm."""
    numeric = _NUMBER.match(text.strip())
    unit_text = text.strip()[numeric.end():] if numeric is not None else text
    angle_kind = "rad" in KINDS[kind][0]
    dimensioned = False
    names = _NAMES.findall(unit_text)
    angles = [name for name in names if name in ANGLE_UNITS]
    if angle_kind and len(angles) > 1:  # "5 rad/deg" is 286 rad, "0.5 deg/deg" 0.5 rad: one angle unit at most
        return f"has {len(angles)} angle units ({', '.join(angles)}); an angle is one"
    for name in names:
        try:
            unit = ureg.parse_units(name)
        except Exception:  # a name pint reads only in context (m², a prefix it joins): the whole parse judges it
            continue
        if not unit.dimensionless:
            dimensioned = True
        elif kind != "dimensionless" and not (angle_kind and name in ANGLE_UNITS):
            return f"multiplies in {name!r}, a unit without dimension (pint would take it as a factor)"
    for group in _GROUP.findall(unit_text):
        with contextlib.suppress(Exception):
            if ureg.parse_expression(group[1:-1]).dimensionless:
                return f"holds {group}, whose units cancel: a bare factor"
    if dimensioned and kind != "dimensionless":
        with contextlib.suppress(Exception):
            if ureg.parse_expression(text).dimensionless:
                return "has units that cancel, leaving a bare number"
    return None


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
    if not well_formed(text):
        raise UnitError(f"{key}: cannot read {shown(value)} as a quantity; expected {expected}")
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
    why = _multiplied_in(text, kind)
    if why is not None:
        raise UnitError(f"{key}: {shown(value)} {why}; expected {expected}")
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
