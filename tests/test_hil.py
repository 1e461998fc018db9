"""Hardware-in-the-loop dry run: the real drivers over their wire formats against the emulated cell, in the
wall-clock 28 ms loop, to contact and stop; `ftgrasp check` passes on the same profile."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from drivers.emulators.cell import EmulatedCell
from ftgrasp.cli import cli

_channel = itertools.count()


def _on_virtual(channel: str) -> list[str]:
    out = []
    for role in ("ft", "arm", "gripper"):
        out += ["--set", f"drivers.{role}.options.interface=virtual",
                "--set", f"drivers.{role}.options.channel={channel}"]
    return out


def test_check_passes_on_the_emulated_cell() -> None:
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}):
        result = CliRunner().invoke(cli, ["check", "--profile", "lab-emulated", "--seconds", "0.3", "--json",
                                          *_on_virtual(channel)])
    assert result.exit_code == 0, result.output
    roles = {r["role"]: r for r in json.loads(result.output)["roles"]}
    assert roles["ft"]["identity"]["serial"] == "FT-EMU01"
    assert roles["arm"]["measured"]["joints_deg"] == [0.0, 45.0, -180.0, 0.0, -45.0, 180.0]
    assert roles["gripper"]["identity"]["fail_safe"] == {"error_mode": "0xFF", "error_value": "0x00"}


def test_approach_over_the_wire_to_contact_and_stop(tmp_path: Path) -> None:
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}, surface_below=0.002) as cell:
        result = CliRunner().invoke(cli, ["approach", "--profile", "lab-emulated", "--out", str(tmp_path), "--json",
                                          "--set", "loop.realtime=false", *_on_virtual(channel)])
        height = cell.probe_height(0.0)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    opened, contact, relieve = summary["steps"]  # the fingers open before an approach
    assert opened["step"] == "open" and opened["ok"]
    assert contact["reason"] == "contact" and relieve["reason"] == "relieved"
    # 2 mm to the plane plus 50 FTU on 20 N/mm (3.5 mm), then backed off until the force is under 8 FTU (0.56 mm).
    assert 5.3e-3 <= contact["evidence"]["distance"] <= 5.7e-3
    assert -0.6e-3 <= height <= 0.0
    assert summary["loop"]["period_ms"] == 28.0
    assert summary["loop"]["ticks"] > 100


def test_grasp_is_refused_before_anything_moves_without_an_opening_readout(tmp_path: Path) -> None:
    """The lab's valve gripper has reed switches but no opening: the grasp cannot follow or verify the fingers."""
    channel = f"hil-{next(_channel)}"
    with EmulatedCell({"interface": "virtual", "channel": channel}, surface_below=0.002) as cell:
        before = cell.probe_height(0.0)
        result = CliRunner().invoke(cli, ["grasp", "--profile", "lab-emulated", "--out", str(tmp_path), "--json",
                                          "--set", "loop.realtime=false", *_on_virtual(channel)])
        after = cell.probe_height(0.0)
    assert result.exit_code == 1, result.output
    steps = json.loads(result.output)["steps"]
    assert [s["step"] for s in steps] == ["prepare"] and "no finger opening" in steps[0]["reason"]
    assert after == pytest.approx(before, abs=1e-5)  # nothing moved (an approach would travel millimetres)
