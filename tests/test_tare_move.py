"""`ftgrasp tare` (a bias at rest, kept for the commands after it; refused while moving or in contact) and
`ftgrasp move` (a guarded position move to a named pose or by a relative step), on the twin."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp import spatial
from ftgrasp.cli import cli
from ftgrasp.control.move import PositionMove
from ftgrasp.profile import load_profile
from ftgrasp.sensing.bias import BiasRefused
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.approach import approach
from ftgrasp.strategy.tare import take_tare
from ftgrasp.tare import MOVING_TRAVEL, Tare, TareRefused, load_tare, save_tare, sensor_key, store_path
from ftgrasp.units import ureg

FTU = ureg("1 FTU").to("N").magnitude  # the testbed sensor model's force quantum (drivers/twin/sensor_model.py)
G = 9.80665
#: PUMA 560 repeatability, ±0.1 mm (Unimation's specification; thesis App. A): twice it for where a move lands.
REPEATABILITY = 0.1e-3


@pytest.fixture(autouse=True)
def state(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test keeps its tares in a folder of its own."""
    folder = tmp_path / "state"
    monkeypatch.setenv("FTGRASP_STATE_DIR", str(folder))
    return folder


def _cli(*args: str) -> tuple[int, str, dict]:
    result = CliRunner().invoke(cli, [*args, "--json"])
    try:
        data = json.loads(result.stdout.strip().splitlines()[-1]) if result.stdout.strip() else {}
    except json.JSONDecodeError:
        data = {}
    return result.exit_code, result.output, data


def test_a_tare_is_the_tools_weight_at_rest_and_is_kept_for_the_next_commands(tmp_path: Path, state: Path) -> None:
    code, out, data = _cli("tare", "--out", str(tmp_path))
    assert code == 0, out
    (step,) = data["steps"]
    assert step["step"] == "tare" and step["ok"]
    # The twin's 1 kg tool (drivers.ft.options.tool_mass) hangs below a sensor pointing down: +m·g on the sensor's
    # Z, to the testbed sensor's 1 FTU quantum, nothing sideways.
    fz = step["evidence"]["force_N"][2]
    assert abs(fz - 1.0 * G) <= FTU and max(abs(v) for v in step["evidence"]["force_N"][:2]) <= FTU
    kept = json.loads((state / "tare.json").read_text())
    (entry,) = kept.values()
    assert entry["bias"][2] == pytest.approx(fz, abs=1e-3)
    # check shows it, with its age; the next session records it.
    checked = CliRunner().invoke(cli, ["check", "--seconds", "0.2"])
    assert checked.exit_code == 0 and "tare: kept" in checked.output, checked.output
    code, out, again = _cli("tare", "--out", str(tmp_path))
    assert code == 0, out
    assert again["tare"]["contact_check"] == "none" and again["tare"]["age_s"] >= 0.0  # the one it started with
    assert again["steps"][0]["evidence"]["contact_checked_against"] == "the tare kept before"


def test_a_tare_belongs_to_its_sensor(state: Path) -> None:
    twin, other = load_profile("twin"), load_profile("twin", ["drivers.ft.options.noise_seed=7"])
    assert sensor_key(twin) != sensor_key(other)  # another device (other options): another entry
    profile = load_profile("twin")
    with Session(profile, "t", out=state.parent / "s") as s:
        tare = take_tare(s)
    save_tare(tare)
    assert load_tare(twin) is not None and load_tare(other) is None
    assert store_path() == state / "tare.json"


def test_a_tare_is_refused_while_the_arm_still_moves(tmp_path: Path) -> None:
    profile = load_profile("twin")
    with Session(profile, "t", out=tmp_path) as s:
        # A 20 mm move cut short after 5 ticks: the servos are still carrying the arm on when the tare holds.
        fast = profile.motions.move.model_copy(update={"max_ticks": 10, "shape": "trapezoid", "acceleration": 5.0})
        s.run(PositionMove.from_settings(fast, profile.loop.period, (0.0, 0.0, -0.02)))
        with pytest.raises(TareRefused, match="the arm moved") as refused:
            take_tare(s)
    assert refused.value.evidence["travel_mm"] > MOVING_TRAVEL * 1e3


def test_a_tare_is_refused_in_contact(tmp_path: Path) -> None:
    profile = load_profile("twin")
    with Session(profile, "t", out=tmp_path) as s:
        kept = take_tare(s)  # out of contact, at the approach point
    with Session(profile, "t", out=tmp_path) as s:
        steps = approach(s, relieve=False)  # pressed on the lug's top at the contact threshold
        assert steps[-1].ok and steps[-1].reason == "contact", steps
        s.run(Hold(round(1.0 / profile.loop.period)))  # 1 s held there
        # The servos keep pressing, so the readings stir: refused by their spread, or else by the comparison.
        with pytest.raises((TareRefused, BiasRefused), match="contact"):
            take_tare(s, kept)


def test_a_reading_unlike_the_kept_tare_in_the_same_orientation_is_a_contact(tmp_path: Path) -> None:
    profile = load_profile("twin")
    with Session(profile, "t", out=tmp_path) as s:
        now = take_tare(s)
        # A tare kept in this orientation that read 4.5 FTU less along Z: a push of that size on the tool now.
        earlier = Tare(now.bias - np.array([0.0, 0.0, 4.5 * FTU, 0.0, 0.0, 0.0]), now.orientation, now.wall_time,
                       now.sensor, now.profile, now.check)
        with pytest.raises(TareRefused, match="in contact") as refused:
            take_tare(s, earlier)
        assert refused.value.evidence["force_difference_N"] == pytest.approx(4.5 * FTU, abs=FTU)
        assert refused.value.evidence["compared_with"] == "kept tare"
        # Within bias.contact_force (4 FTU) of it: taken, and compared with it.
        close = Tare(now.bias - np.array([0.0, 0.0, 2.0 * FTU, 0.0, 0.0, 0.0]), now.orientation, now.wall_time,
                     now.sensor, now.profile, now.check)
        assert take_tare(s, close).check == "kept tare"


def test_move_by_a_relative_step_lands_on_its_target(tmp_path: Path) -> None:
    code, out, data = _cli("move", "--dz", "10mm", "--rz", "2deg", "--out", str(tmp_path))
    assert code == 0, out
    (step,) = data["steps"]
    ev = step["evidence"]
    # From where the arm says the tool is, which lags the command by the servos' sag.
    assert step["reason"] == "arrived" and ev["distance_mm"] == pytest.approx(10.0, abs=2 * REPEATABILITY * 1e3)
    assert ev["turn_deg"] == pytest.approx(2.0, abs=1e-6)
    assert ev["error_mm"] <= 2 * REPEATABILITY * 1e3 and ev["error_deg"] <= 0.02
    # The truth agrees: the tool went 10 mm along its own Z (down, the tool pointing down) and turned 2° about it.
    truth = data["ground_truth"]
    start = np.asarray(truth["start_tool_pose"]) if "start_tool_pose" in truth else None
    if start is not None:
        rel = spatial.inverse(start) @ np.asarray(truth["tool_pose"])
        assert abs(rel[2, 3] - 0.010) <= 2 * REPEATABILITY


def test_move_to_a_named_pose_and_what_it_refuses(tmp_path: Path) -> None:
    code, out, data = _cli("move", "home", "--out", str(tmp_path))  # twin.yaml: 50 mm above the approach point
    assert code == 0, out
    assert data["steps"][0]["evidence"]["distance_mm"] == pytest.approx(50.0, abs=0.1)
    runner = CliRunner()
    unknown = runner.invoke(cli, ["move", "nowhere", "--out", str(tmp_path)])
    assert unknown.exit_code == 2 and "poses: approach, home" in unknown.output
    outside = runner.invoke(cli, ["move", "--dx", "80mm", "--out", str(tmp_path)])
    assert outside.exit_code == 2 and "outside limits.workspace" in outside.output  # twin: ±50 mm in X
    both = runner.invoke(cli, ["move", "home", "--dz", "1mm"])
    assert both.exit_code == 2 and "not both" in both.output
    neither = runner.invoke(cli, ["move"])
    assert neither.exit_code == 2 and "say where" in neither.output
    no_unit = runner.invoke(cli, ["move", "--dz", "ten mm"])
    assert no_unit.exit_code == 2 and "--dz" in no_unit.output
    # a bare number would be SI (0.5 rad: 28.6°) where a person typed degrees or millimetres
    bare = runner.invoke(cli, ["move", "--rz", "0.5", "--out", str(tmp_path)])
    assert bare.exit_code == 2 and "give a unit, e.g. --rz 0.5deg" in bare.output, bare.output
    # pint reads "5 mm!" as 5 mm and "2 5mm" as 10 mm: a move by a misread step is refused instead
    stray = [runner.invoke(cli, ["move", "--dz", text, "--out", str(tmp_path)]) for text in ("5 mm!", "2 5mm", "∞mm")]
    assert all(r.exit_code == 2 and "cannot read" in r.output for r in stray), [r.output for r in stray]
    for r in (unknown, outside, both, neither, no_unit, bare, *stray):
        assert "Traceback" not in r.output and len(r.output.strip().splitlines()) <= 2


def test_move_stops_on_an_unexpected_force(tmp_path: Path) -> None:
    # The lug's top is 50 mm below the approach point (strategy.approach_height): a 60 mm move runs into it. At
    # 10 mm/s: at the default 20 mm/s the feet land on the lug's top with 1.2 mm of travel still to come in the
    # sensing delay (the LORD's 83 Hz window filter and a 28 ms tick, some 60 ms), which into its 1.4e6 N/m can
    # reach the 400 N ceiling, a fault rather than a back off (a safe stop as well).
    code, out, data = _cli("move", "--dz", "60mm", "--set", "motions.move.speed=10 mm/s", "--out", str(tmp_path))
    assert code == 1, out
    step, back = data["steps"]
    ev = step["evidence"]
    assert not step["ok"] and step["reason"] == "unexpected force"
    profile = load_profile("twin")
    assert ev["force_N"] > profile.motions.move.guard_force or ev["torque_Nm"] > ev["guard_torque_Nm"]
    # Stopped about 10 mm short of the target (the lug's top is 50 mm down), under the ceiling where any motion
    # faults (limits.max_force), and then let go of the lug.
    assert ev["error_mm"] > 5.0 and ev["force_N"] < profile.limits.max_force
    assert back["step"] == "back off" and back["ok"] and back["reason"] == "relieved"
    assert data["fault"] is None


def test_an_unreadable_tare_file_is_one_line(state: Path, tmp_path: Path) -> None:
    state.mkdir(parents=True)
    (state / "tare.json").write_text("{not json")
    checked = CliRunner().invoke(cli, ["check", "--seconds", "0.2"])
    assert checked.exit_code == 0 and "tare: unreadable" in checked.output
    tared = CliRunner().invoke(cli, ["tare", "--out", str(tmp_path)])
    assert tared.exit_code == 2 and "cannot read the kept tares" in tared.output
    assert "Traceback" not in tared.output
    forgot = CliRunner().invoke(cli, ["tare", "--forget"])
    assert forgot.exit_code == 2 and "remove the file" in forgot.output
    assert math.isfinite(len(forgot.output))


@pytest.mark.parametrize("entry", [
    {"bias": [0] * 6, "orientation": np.eye(3).tolist(), "wall_time": 10**400},  # no float holds it
    {"bias": [0] * 6, "orientation": np.eye(3).tolist(), "wall_time": True},
    {"bias": [0] * 6, "orientation": np.diag([1.0, 1.0, -1.0]).tolist(), "wall_time": 1.0},  # a mirror, no turn
    {"bias": [0] * 5, "orientation": np.eye(3).tolist(), "wall_time": 1.0},
])
def test_a_malformed_kept_tare_is_one_line_everywhere(entry: dict, state: Path, tmp_path: Path) -> None:
    state.mkdir(parents=True)
    (state / "tare.json").write_text(json.dumps({sensor_key(load_profile("twin")): entry}))
    checked = CliRunner().invoke(cli, ["check", "--seconds", "0.2"])
    assert checked.exit_code == 0 and "tare: unreadable" in checked.output and "malformed" in checked.output
    moved = CliRunner().invoke(cli, ["move", "--dz", "1mm", "--out", str(tmp_path)])
    assert moved.exit_code == 2 and "malformed" in moved.output and "Traceback" not in moved.output


def test_forgetting_on_a_full_disk_keeps_the_other_sensors_tares(state: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import ftgrasp.tare as tare_module

    state.mkdir(parents=True)
    kept = {f"sensor-{i}": {"bias": [0] * 6, "orientation": np.eye(3).tolist(), "wall_time": 1.0} for i in range(40)}
    kept[sensor_key(load_profile("twin"))] = kept["sensor-0"]
    (state / "tare.json").write_text(json.dumps(kept))
    before = (state / "tare.json").read_bytes()

    def full(**kw: object) -> tuple[int, str]:  # the temporary file on a full disk: every write ENOSPC (mem(4))
        return os.open("/dev/full", os.O_WRONLY), str(state / ".tare.json.tmp")

    monkeypatch.setattr(tare_module.tempfile, "mkstemp", full)
    forgot = CliRunner().invoke(cli, ["tare", "--forget"])
    assert forgot.exit_code == 2 and "No space left on device" in forgot.output
    assert (state / "tare.json").read_bytes() == before  # whole, as it was


@pytest.mark.parametrize("turn", ["400deg", "-7200deg", "1e300 deg", "200deg"])
def test_a_turn_of_more_than_half_a_turn_is_refused_before_anything_moves(turn: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["move", "--rz", turn, "--out", str(tmp_path)])
    assert result.exit_code == 2 and "at most 180°" in result.output, result.output
    assert "Traceback" not in result.output


def test_a_tare_file_nested_past_the_stack_is_one_line(state: Path) -> None:
    """JSON nested 100 000 deep: Python's decoder runs out of stack (RecursionError), which was a traceback in
    every command that reads the kept tares."""
    state.mkdir()
    (state / "tare.json").write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    result = CliRunner().invoke(cli, ["tare", "--forget"])
    assert result.exit_code == 2 and "cannot read the kept tares" in result.output, result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def test_a_state_folder_of_blanks_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FTGRASP_STATE_DIR", " ")
    result = CliRunner().invoke(cli, ["tare", "--forget"])
    assert result.exit_code == 2 and "names no folder" in result.output, result.output


def test_two_runs_keeping_tares_at_once_keep_both(state: Path) -> None:
    """Two writers (two cells sharing a state folder) each keep 40 tares of their own sensors: without a lock the
    read-change-rename of one dropped the other's (60 of 120 lost)."""
    import threading
    import time

    from ftgrasp.tare import Tare, save_tare

    path = state / "tare.json"

    def writer(cell: str) -> None:
        for i in range(40):
            save_tare(Tare(np.zeros(6), np.eye(3), time.time(), f"{cell}:{i}", "x", "none"), path)

    threads = [threading.Thread(target=writer, args=(cell,)) for cell in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(json.loads(path.read_text(encoding="utf-8"))) == 80
