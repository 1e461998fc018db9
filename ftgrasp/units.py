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
from functools import lru_cache
from typing import Any

import pint

from ftgrasp.errors import UnitError

ureg: Any = pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
ureg.define("FTU = 5 * force_ounce")
ureg.define("LTU = 0.25 * FTU * inch")
Quantity = ureg.Quantity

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
        raise UnitError(f"{key}: got {value!r}; expected {expected}")
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        text = value.strip()
        if not text:  # pint reads "" as the number 1
            raise UnitError(f"{key}: got an empty string; expected {expected}")
        try:
            parsed: Any = ureg.parse_expression(text)
        except Exception as exc:  # pint raises several unrelated types for garbage input
            raise UnitError(f"{key}: cannot read {value!r} as a quantity; expected {expected}") from exc
        if isinstance(parsed, int | float):
            number = float(parsed)
        elif parsed.units == ureg.dimensionless:  # a bare number such as "0.028" (pint wraps it): SI
            number = float(parsed.magnitude)
        else:
            try:
                number = float(parsed.to(_unit(kind)).magnitude)
            except pint.DimensionalityError as exc:
                raise UnitError(
                    f"{key}: {value!r} has units of {parsed.dimensionality}; expected {expected}"
                ) from exc
    else:
        raise UnitError(f"{key}: got {value!r} ({type(value).__name__}); expected {expected}")
    if not math.isfinite(number):
        raise UnitError(f"{key}: {value!r} is not a finite number; expected {expected}")
    return number


def format_si(value: float, kind: str, display: str | None = None) -> str:
    """Format an SI value for people, optionally converted to ``display`` units (e.g. ``"mm/s"``)."""
    unit = KINDS[kind][0]
    if display is None or not unit:
        return f"{value:.6g} {unit}".strip()
    q = Quantity(value, unit).to(display)
    return f"{q.magnitude:.6g} {display}"
