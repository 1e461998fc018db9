"""Units at the edge: the testbed's FTU/LTU, quantity strings, plain SI numbers, errors a user can act on."""

from __future__ import annotations

import math
import re
from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

from ftgrasp.errors import ConfigError, UnitError
from ftgrasp.quantities import Angle, Force, Speed, Time
from ftgrasp.units import KINDS, format_si, to_si

#: 1 FTU = 5 ounce-force (thesis §6.1.3): the avoirdupois ounce is 28.349523125 g and the inch 0.0254 m exactly
#: (international yard and pound, 1959), standard gravity 9.80665 m/s² (3rd CGPM, 1901).
FTU = 5 * 0.028349523125 * 9.80665  # N, 1.3901
INCH = 0.0254  # m


# --- the thesis's own units --------------------------------------------------------------------------------
def test_ftu_is_five_ounce_force() -> None:
    assert to_si("1 FTU", "force") == pytest.approx(FTU, rel=1e-12)
    assert to_si("1 FTU", "force") == pytest.approx(1.3901, abs=5e-5)  # as thesis-numbers.md rounds it
    assert to_si("50 FTU", "force") == pytest.approx(50 * FTU, rel=1e-12)  # FOR_THRESHOLD, 69.50 N
    assert to_si("-8 FTU", "force") == pytest.approx(-8 * FTU, rel=1e-12)  # BACK_THRESHOLD, −11.12 N


@pytest.mark.parametrize("text", ["5 mm!", "∞ mm", "2 5 mm", "5 mm/s 3", "28 ms=3", "5 cm = 3", "5 mm §", "5 mm 😀",
                                  "1 mm/(28 29 ms)", "1 mm (2)", "mm", "5 mm;", "1,5 mm", "5 mm/", "5 (mm",
                                  "5 mm**02", "5 m**01", "0.2 mm**0", "5 (3) mm", "5 (3)", "1 (2 mm)", "5 mm*(3)",
                                  "5 mm/(2)", "0.005 (1)"])
def test_a_quantity_is_one_number_and_its_unit_and_nothing_else(text: str) -> None:
    """pint drops what it cannot read and multiplies numbers written side by side ("5 mm!" is 5 mm, "∞ mm" 1 mm,
    "2 5 mm" 10 mm, "28 ms=3" 84 ms, "5 (3) mm" 15 mm, "5 mm**02" mm**0 times 2: 10): for a step the arm is sent
    by, a misread number is a wrong move."""
    with pytest.raises(UnitError, match="cannot read"):
        to_si(text, "length")


@pytest.mark.parametrize(("text", "kind", "why"), [
    ("5 mm/mm", "length", "units that cancel"),          # pint: the bare number 5, which would count as 5 m
    ("5 m/mm", "angle", "units that cancel"),            # 5000, as an angle 5000 rad
    ("5 mm*(3 s/s)", "length", "whose units cancel"),    # 15 mm
    ("100 N*(1 mm/m)", "force", "whose units cancel"),   # 0.1 N
    ("5 mm%", "length", "a unit without dimension"),     # 0.05 mm
    ("5 mm/deg", "length", "a unit without dimension"),  # 286 mm: a degree is pi/180
    ("5 mm pi", "length", "a unit without dimension"),   # 15.7 mm
    ("1 mm/(2 %)", "length", "a unit without dimension"),  # 50 mm
    ("10 %", "angle", "a unit without dimension"),       # 0.1 rad
    ("5 rad/deg", "angle", "angle units"),               # 286 rad
    ("0.5 deg/deg", "angle", "angle units"),             # 0.5 rad
])
def test_a_factor_no_one_reads_as_the_unit_is_refused(text: str, kind: str, why: str) -> None:
    """pint takes a unit without a dimension (%, pi, an angle) as a factor and lets units cancel: each of these is
    a number other than the one written, in the unit written."""
    with pytest.raises(UnitError, match=re.escape(why)):
        to_si(text, kind)


def test_angles_and_percentages_are_read_where_they_belong() -> None:
    assert to_si("11.1°", "angle") == to_si("11.1 deg", "angle") == pytest.approx(math.radians(11.1), rel=1e-12)
    assert to_si("1 deg/s", "angular_speed") == pytest.approx(math.radians(1.0), rel=1e-12)
    assert to_si("50 N*m/rad", "rotational_stiffness") == pytest.approx(50.0, rel=1e-12)
    assert to_si("5 %", "dimensionless") == pytest.approx(0.05, rel=1e-12)


def test_the_quantities_people_write_are_read() -> None:
    assert to_si("0.1 mm/(28 ms)", "speed") == pytest.approx(1e-4 / 0.028, rel=1e-12)  # the appendix's for_drive
    assert to_si("1e-4 rad / (N*m)", "torque_gain") == pytest.approx(1e-4, rel=1e-12)
    assert to_si("0.5 m/s**2", "acceleration") == to_si("0.5 m/s^2", "acceleration") == pytest.approx(0.5)
    assert to_si("3.1 cm²", "area") == pytest.approx(3.1e-4, rel=1e-12)
    assert to_si("1.766 N·m", "torque") == to_si("1.766 N m", "torque") == pytest.approx(1.766, rel=1e-12)
    assert to_si("11.1°", "angle") == pytest.approx(math.radians(11.1), rel=1e-12)
    assert to_si("9 µm", "length") == pytest.approx(9e-6, rel=1e-12)
    assert to_si(".5e1 mm", "length") == pytest.approx(5e-3, rel=1e-12)
    assert to_si("1.7 N⋅m", "torque") == pytest.approx(1.7, rel=1e-12)  # U+22C5, the dot operator
    assert to_si("5 s⁻¹", "frequency") == to_si("5 s**-1", "frequency") == pytest.approx(5.0, rel=1e-12)


def test_ltu_is_a_quarter_ftu_inch() -> None:
    assert to_si("1 LTU", "torque") == pytest.approx(FTU * INCH / 4, rel=1e-12)  # x = −(Ty·4)/Fz in inches
    assert to_si("200 LTU", "torque") == pytest.approx(200 * FTU * INCH / 4, rel=1e-12)  # ROT_THRESHOLD, 1.765 N·m
    assert to_si("200 LTU", "torque") == pytest.approx(to_si("50 FTU", "force") * INCH, rel=1e-12)


# --- quantity strings ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "kind", "si"),
    [
        ("3.6 mm/s", "speed", 0.0036),
        ("11.1 deg", "angle", math.radians(11.1)),
        ("28 ms", "time", 0.028),
        ("0.37 in", "length", 0.37 * INCH),  # Table 3.1 case I
        ("5 lb", "mass", 5 * 0.45359237),     # the PUMA's payload (§3.2); 1 lb = 0.45359237 kg exactly
        ("20 N/mm", "stiffness", 20_000.0),
        ("104 Hz", "frequency", 104.0),
        ("5 bar", "pressure", 5e5),            # 1 bar = 1e5 Pa
        ("1 deg/s", "angular_speed", math.radians(1.0)),
        ("  28 ms  ", "time", 0.028),
    ],
)
def test_quantity_strings_become_si(text: str, kind: str, si: float) -> None:
    assert to_si(text, kind) == pytest.approx(si, rel=1e-9)


def test_per_sample_speed_of_the_appendix() -> None:
    # for_drive moves 0.1 mm per 28 ms sample. The thesis calls that 3.6 mm/s; it is 3.571 mm/s (0.8 % less).
    per_sample = to_si("0.1 mm/(28 ms)", "speed")
    assert per_sample == pytest.approx(0.1e-3 / 0.028, rel=1e-12)
    assert per_sample == to_si("0.1 mm / (28 ms)", "speed")  # spaces do not matter
    assert per_sample == pytest.approx(to_si("3.6 mm/s", "speed"), rel=0.01)
    assert per_sample != pytest.approx(to_si("3.6 mm/s", "speed"), rel=1e-3)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_example_in_error_messages_is_accepted(kind: str) -> None:
    # Each error message offers KINDS[kind][1] as the form to write: it must load, to a non-zero SI value.
    example = KINDS[kind][1]
    value = to_si(example, kind)
    assert math.isfinite(value) and value != 0.0


# --- plain numbers are SI -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("value", "kind", "si"),
    [
        (0.028, "time", 0.028),
        (50, "force", 50.0),
        (-11.12, "force", -11.12),
        (0, "length", 0.0),
        ("0.028", "time", 0.028),  # a quoted number, e.g. from a command-line option
        ("-0.5", "length", -0.5),
        ("0.5", "dimensionless", 0.5),
        ("50 %", "dimensionless", 0.5),
    ],
)
def test_plain_numbers_are_si(value: Any, kind: str, si: float) -> None:
    result = to_si(value, kind)
    assert isinstance(result, float)
    assert result == pytest.approx(si, rel=1e-12, abs=0.0)


# --- errors -------------------------------------------------------------------------------------------------
def _error(value: Any, kind: str, key: str = "motions.approach.speed") -> str:
    with pytest.raises(UnitError) as info:
        to_si(value, kind, key)
    assert isinstance(info.value, ConfigError) and info.value.exit_code == 2  # nothing moved: usage error
    message = str(info.value)
    assert message.startswith(f"{key}: "), message
    return message


def test_wrong_dimension_names_key_value_and_expected_form() -> None:
    message = _error("3.6 mm", "speed")
    assert "'3.6 mm' has units of [length]" in message
    assert message.endswith("expected a speed such as '3.6 mm/s' or a number in m/s")


def test_wrong_dimension_for_a_period() -> None:
    message = _error("28 mm", "time", key="loop.period")
    assert message == ("loop.period: '28 mm' has units of [length]; "
                       "expected a time such as '28 ms' or a number in s")


def test_expected_form_reads_as_english() -> None:
    assert "expected an angle such as '11.1 deg' or a number in rad" in _error("3 kg", "angle")
    assert "expected an acceleration such as" in _error("3 kg", "acceleration")


def test_garbage_string_is_rejected() -> None:
    message = _error("fast!!", "speed")
    assert "cannot read 'fast!!' as a quantity" in message
    assert "'3.6 mm/s'" in message


def test_unknown_unit_is_rejected() -> None:
    assert "cannot read '3 parsecs/blink' as a quantity" in _error("3 parsecs/blink", "speed")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), "nan", "inf N", "1e400"])
def test_non_finite_values_are_rejected(value: Any) -> None:
    assert "is not a finite number" in _error(value, "force")


@pytest.mark.parametrize("value", [True, False])
def test_booleans_are_not_numbers(value: bool) -> None:
    # YAML reads `yes`/`no`/`on` as booleans; a bool is an int in Python, so this must be caught explicitly.
    assert f"got {value!r}; expected a force such as '50 FTU'" in _error(value, "force")


@pytest.mark.parametrize(("value", "type_name"), [(None, "NoneType"), ([1, 2], "list"), ({"a": 1}, "dict")])
def test_other_types_are_rejected_with_their_type(value: Any, type_name: str) -> None:
    assert f"({type_name}); expected a force" in _error(value, "force")


@pytest.mark.parametrize("value", ["", "   "])
def test_empty_string_is_not_the_number_one(value: str) -> None:
    # pint reads "" as 1; an empty `--set loop.period=` must not become a 1 s period.
    assert "empty string" in _error(value, "time")


# --- display ------------------------------------------------------------------------------------------------
def test_format_si_for_people() -> None:
    assert format_si(0.0036, "speed", "mm/s") == "3.6 mm/s"
    assert format_si(0.028, "time") == "0.028 s"
    assert format_si(0.5, "dimensionless") == "0.5"


# --- pydantic field types -----------------------------------------------------------------------------------
class _Motion(BaseModel):
    speed: Speed
    threshold: Force
    period: Time = 0.028
    tilt: Angle = 0.0


def test_quantity_fields_store_si_and_dump_with_units() -> None:
    m = _Motion(speed="0.1 mm/(28 ms)", threshold="50 FTU", tilt="11.1 deg")
    assert m.speed == pytest.approx(0.1e-3 / 0.028, rel=1e-12)
    assert m.threshold == pytest.approx(50 * FTU, rel=1e-12)
    shown = m.model_dump(context={"units": True})
    assert shown["period"] == "28 ms"
    assert shown["tilt"] == "11.1 deg"
    assert shown["speed"].endswith(" mm/s")
    assert m.model_dump() == {"speed": m.speed, "threshold": m.threshold, "period": 0.028, "tilt": m.tilt}


def test_quantity_fields_round_trip_through_their_display_units() -> None:
    m = _Motion(speed="0.1 mm/(28 ms)", threshold="50 FTU", period=0.0123456789, tilt=0.35)
    again = _Motion.model_validate(m.model_dump(context={"units": True}))
    for name in ("speed", "threshold", "period", "tilt"):
        assert getattr(again, name) == pytest.approx(getattr(m, name), rel=1e-12), name


def test_quantity_field_error_names_the_expected_form() -> None:
    with pytest.raises(ValidationError) as info:
        _Motion(speed="3.6 mm", threshold=1.0)
    (err,) = info.value.errors()
    assert err["loc"] == ("speed",)
    assert err["msg"] == ("'3.6 mm' has units of [length]; "
                          "expected a speed such as '3.6 mm/s' or a number in m/s")
