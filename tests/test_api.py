"""The Python API (`ftgrasp.api`): the shipped example script runs, the API takes the steps the command line takes
(the fingers opened before an approach), returns results and records, and a fault reaches the caller recorded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from ftgrasp.api import open_cell
from ftgrasp.cli import cli
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import ConfigError, SafetyFault
from ftgrasp.profile import load_profile

ROOT = Path(__file__).resolve().parent.parent


def test_the_example_script_runs_its_sequence_and_leaves_a_record(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "custom_sequence.py"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr == ""  # no banner, no warning
    lines = proc.stdout.splitlines()
    assert lines[:4] == ["open: ok (open)", "approach: ok (contact)", "relieve: ok (relieved)", "move: ok (arrived)"]
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["ok"] and [s["step"] for s in summary["steps"]] == ["open", "approach", "relieve", "move"]
    assert (folder / "session.mcap").is_file() and (folder / "ticks.csv").is_file()


def test_the_api_opens_the_fingers_before_an_approach_as_the_command_does(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--out", str(tmp_path / "cli"), "--json"])
    assert result.exit_code == 0, result.output
    by_cli = [s["step"] for s in json.loads(result.stdout)["steps"]]
    with open_cell("twin", out=tmp_path / "api") as cell:
        steps = cell.approach()
    assert [s.step for s in steps] == by_cli == ["open", "approach", "relieve"]
    # Open is the fingers' full stroke: the twin gripper's 80 mm (drivers/twin/gripper.py, `stroke`).
    assert steps[0].evidence["opening"] == pytest.approx(0.080, abs=1e-3)
    assert cell.summary["ok"] and cell.summary["steps"][1]["step"] == "approach"
    log = cell.record()
    assert len(log) > 0 and log.summary is not None and log.summary["ok"]


def test_a_single_motion_runs_through_the_loop(tmp_path: Path) -> None:
    profile = load_profile("sim")
    with open_cell(profile, out=tmp_path) as cell:
        end = cell.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (0.0, 0.0, -0.005)))
    assert end.ok and end.reason == "arrived"
    assert end.data["error_p"] < 1e-9  # PositionMove lands exactly on its target (ftgrasp/control/move.py)


def test_a_fault_reaches_the_script_recorded_with_the_drivers_closed(tmp_path: Path) -> None:
    # The sim sensor sends NaN after 1 s (tests/test_session.py): the motion stops with a fault.
    cell = open_cell("sim", ["drivers.ft.options.ft_nan_after=1.0"], out=tmp_path)
    with pytest.raises(SafetyFault, match="NaN"), cell:
        cell.approach()
    assert cell.summary["ok"] is False and "NaN" in cell.summary["fault"]["message"]
    assert all(d.state.value == "closed" for d in cell.session.drivers)
    assert json.loads((cell.folder / "summary.json").read_text())["fault"]["message"] == cell.summary["fault"][
        "message"]


def test_a_cell_is_opened_once_and_the_scripts_own_errors_stay_its_own(tmp_path: Path) -> None:
    cell = open_cell("sim", out=tmp_path)
    with pytest.raises(ConfigError, match="open the cell first"):
        cell.approach()
    with pytest.raises(ValueError, match="the script's own"), cell:
        with pytest.raises(ConfigError, match="open already"):
            cell.__enter__()
        raise ValueError("the script's own")
    # Closed for it: every driver, and the record holds the fault.
    assert all(d.state.value == "closed" for d in cell.session.drivers)
    assert "the script's own" in cell.summary["fault"]["message"]
    with pytest.raises(ConfigError, match="closed"), cell:
        pass
    cell.close()
    cell.close()
