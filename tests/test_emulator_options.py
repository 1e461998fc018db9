"""The emulators' command lines refuse what no device has — a NaN or infinite number, a rate, stiffness or limit
at or below 0, a duration below 0 — naming the option, before any device is opened: through ``ftgrasp emulate``
and run on their own, one line pointing at ``--help``, exit 2."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from click.testing import CliRunner

from drivers.emulators import atican, cell, cia401, cia402, ft300, modbus_io, ur
from drivers.emulators.base import OptionError
from ftgrasp.cli import cli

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
def test_a_value_no_device_has_is_refused_naming_the_option(main: Callable[[list[str]], int], argv: list[str],
                                                            option: str, why: str) -> None:
    with pytest.raises(OptionError) as refused:
        main(argv)
    assert option in str(refused.value) and why in str(refused.value)


@pytest.mark.parametrize("args", [["ft300", "--rate", "nan"], ["ur", "--stiffness", "-20000"],
                                  ["atican", "--wrench", "nan", "0", "0", "0", "0", "0"], ["cell", "--for", "-1"]])
def test_through_ftgrasp_emulate_it_is_one_line_and_exit_2(args: list[str]) -> None:
    result = CliRunner().invoke(cli, ["emulate", *args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ftgrasp: error: emulate {args[0]}: argument {args[1]}: ")
    assert lines[0].endswith(f"see `ftgrasp emulate {args[0]} --help`")


def test_run_on_its_own_it_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """``python -m drivers.emulators.ft300 --rate 0``: argparse's usage block is replaced by one line."""
    monkeypatch.setattr("sys.argv", ["ft300", "--rate", "0"])
    with pytest.raises(SystemExit) as stop:
        ft300.main()
    assert stop.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "argument --rate: '0' is not above 0; see `" in err


def test_the_twin_cells_refused_pose_error_is_one_line() -> None:
    lines: list[str] = []
    assert cell.main(["--physics", "twin", "--dx", "nan"], echo=lines.append) == 2
    assert len(lines) == 1 and "scene.error.dx" in lines[0] and "finite" in lines[0] and "\n" not in lines[0]
