"""The emulators' command lines refuse what no device has — a NaN or infinite number, a rate, stiffness, limit or
duration below 0 — with one line naming the option and pointing at ``--help``, exit 2, before any device is
opened."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from drivers.emulators import atican, cell, cia401, cia402, ft300, modbus_io, ur

CASES = [
    (ft300.main, ["--rate", "nan"], "--rate", "not a finite number"),
    (ft300.main, ["--rate", "0"], "--rate", "not above 0"),
    (ft300.main, ["--wrench", "0", "0", "inf", "0", "0", "0"], "--wrench", "not a finite number"),
    (ft300.main, ["--for", "-1"], "--for", "below 0"),
    (atican.main, ["--wrench", "nan", "0", "0", "0", "0", "0"], "--wrench", "not a finite number"),
    (atican.main, ["--for", "nan"], "--for", "not a finite number"),
    (cell.main, ["--surface-below", "-0.02"], "--surface-below", "not above 0"),
    (cell.main, ["--error-fraction", "-0.5"], "--error-fraction", "below 0"),
    (cia401.main, ["--part-mm", "nan"], "--part-mm", "not a finite number"),
    (cia402.main, ["--for", "-1"], "--for", "below 0"),
    (modbus_io.main, ["--part-mm", "-40"], "--part-mm", "not above 0"),
    (ur.main, ["--stiffness", "-20000"], "--stiffness", "not above 0"),
    (ur.main, ["--force-limit", "inf"], "--force-limit", "not a finite number"),
    (ur.main, ["--tilt-x", "nan"], "--tilt-x", "not a finite number"),
    (ur.main, ["--surface-below", "five"], "--surface-below", "not a number"),
]


@pytest.mark.parametrize(("main", "argv", "option", "why"), CASES, ids=[f"{c[0].__module__}{c[1]}" for c in CASES])
def test_a_value_no_device_has_is_one_line_and_exit_2(main: Callable[[list[str]], int], argv: list[str], option: str,
                                                      why: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert option in lines[0] and why in lines[0] and "--help" in lines[0]


def test_the_twin_cells_refused_pose_error_is_one_line() -> None:
    lines: list[str] = []
    assert cell.main(["--physics", "twin", "--dx", "nan"], echo=lines.append) == 2
    assert len(lines) == 1 and "scene.error.dx" in lines[0] and "finite" in lines[0] and "\n" not in lines[0]
