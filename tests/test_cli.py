"""The command line: every command through click's CliRunner, and the installed console script once."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner, Result

import drivers
import ftgrasp
import ftgrasp.registry
from ftgrasp.cli import cli
from ftgrasp.profile import SHIPPED, load_profile
from tests.fixtures import FAKE_CELL, MINIMAL, assert_same_si, fake_drivers

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> Result:
    return CliRunner().invoke(cli, list(args))


def _project_version() -> str:
    with (ROOT / "pyproject.toml").open("rb") as f:
        project_version: str = tomllib.load(f)["project"]["version"]
    return project_version


# --- --version and --help -----------------------------------------------------------------------------------
def test_version() -> None:
    result = run("--version")
    assert result.exit_code == 0
    assert result.stdout == f"ftgrasp, version {_project_version()}\n"
    assert ftgrasp.__version__ == version("ftgrasp") == _project_version()


def test_help_lists_the_commands() -> None:
    result = run("-h")
    assert result.exit_code == 0
    assert "drivers" in result.stdout and "profile" in result.stdout
    assert "show" in run("profile", "--help").stdout


def test_unknown_command_is_a_usage_error() -> None:
    result = run("grasp-it-now")
    assert result.exit_code == 2
    assert "No such command 'grasp-it-now'" in result.stderr


# --- drivers ------------------------------------------------------------------------------------------------
def _rows(output: str) -> dict[str, list[str]]:
    """``ftgrasp drivers`` output as name → [role, origin, status...]."""
    return {line.split()[0]: line.split(None, 3)[1:] for line in output.splitlines()}


def test_drivers_lists_each_with_its_role(fake_registry: dict[str, str]) -> None:
    result = run("drivers")
    assert result.exit_code == 0
    rows = _rows(result.stdout)
    assert rows == {"fake-arm": ["arm", "built-in", "ok"], "fake-ft": ["ft", "built-in", "ok"],
                    "fake-gripper": ["gripper", "built-in", "ok"]}


def test_drivers_reports_a_driver_that_cannot_load(monkeypatch: pytest.MonkeyPatch,
                                                   fake_registry: dict[str, str]) -> None:
    fake_registry["acme-ft"] = f"{fake_drivers.BROKEN_MODULE}:AcmeFT"
    monkeypatch.setattr(drivers, "_entry_point_targets",
                        lambda: {"plugin-arm": ("tests.fixtures.fake_drivers:FakeArm", "acme-drivers")})
    result = run("drivers")
    assert result.exit_code == 0  # one broken driver does not break the listing
    rows = _rows(result.stdout)
    assert rows["fake-ft"] == ["ft", "built-in", "ok"]
    assert rows["plugin-arm"] == ["arm", "acme-drivers", "ok"]
    role, origin, status = rows["acme-ft"]
    assert (role, origin) == ("?", "built-in")
    assert status == (f"cannot load: cannot import {fake_drivers.BROKEN_MODULE} (ModuleNotFoundError: "
                      f"No module named '{fake_drivers.MISSING_VENDOR_MODULE}')")


def test_drivers_with_none_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(drivers, "BUILTIN", {})
    monkeypatch.setattr(drivers, "_entry_point_targets", lambda: {})
    result = run("drivers")
    assert (result.exit_code, result.stdout) == (0, "no drivers registered\n")


def test_a_runtime_error_exits_1_with_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ftgrasp.registry, "REGISTRY_MODULE", "ftgrasp_test_no_such_registry")
    result = run("drivers")
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    # README, exit codes: "ftgrasp: error:" is exit 2 (usage, profile), "ftgrasp: fault:" exit 1 (at run time)
    assert result.stderr.startswith("ftgrasp: fault: the driver registry (ftgrasp_test_no_such_registry) "
                                    "is not installed")
    assert result.stderr.count("\n") == 1


# --- profile show -------------------------------------------------------------------------------------------
def test_profile_show_default_is_the_twin_with_units(tmp_path: Path) -> None:
    result = run("profile", "show")
    assert result.exit_code == 0
    shown = yaml.safe_load(result.stdout)
    assert shown["name"] == "twin"
    assert shown["loop"]["period"] == "28 ms"
    assert shown["motions"]["approach"]["force_threshold"] == "50 FTU"  # as thesis.yaml writes it
    assert shown["motions"]["backdrive"]["speed"] == "1.8 mm/s"
    assert "xyz: [0 mm, 0 mm, 162.4 mm]" in result.stdout  # short lists stay on one line
    # What `profile show` prints is a profile: it loads again to the same values.
    again = tmp_path / "shown.yaml"
    again.write_text(result.stdout, encoding="utf-8")
    assert_same_si(load_profile(str(again)), load_profile("twin"), rel=1e-9)


def test_profile_show_with_set(tmp_path: Path) -> None:
    result = run("profile", "show", "thesis", "--set", "loop.period=14 ms",
                 "--set", "motions.approach.direction=[0, 0, -1]")
    assert result.exit_code == 0
    shown = yaml.safe_load(result.stdout)
    assert shown["name"] == "thesis"
    assert shown["loop"]["period"] == "14 ms"
    assert shown["motions"]["approach"]["direction"] == [0.0, 0.0, -1.0]
    again = tmp_path / "shown.yaml"
    again.write_text(result.stdout, encoding="utf-8")
    assert load_profile(str(again)).loop.period == pytest.approx(0.014, rel=1e-12)


def test_profile_show_si(tmp_path: Path) -> None:
    result = run("profile", "show", "twin", "--si")
    assert result.exit_code == 0
    shown = yaml.safe_load(result.stdout)
    assert shown["loop"]["period"] == 0.028
    assert shown["motions"]["approach"]["force_threshold"] == pytest.approx(69.5035, abs=1e-4)
    assert shown["motions"]["level"]["torque_threshold"] == pytest.approx(1.7654, abs=1e-4)
    assert shown["tool"]["flange_to_tool"]["xyz"] == pytest.approx([0.0, 0.0, 0.1624])
    again = tmp_path / "si.yaml"
    again.write_text(result.stdout, encoding="utf-8")
    assert_same_si(load_profile(str(again)), load_profile("twin"), rel=1e-15)


def test_profile_show_a_file(tmp_path: Path) -> None:
    path = tmp_path / "cell.yaml"
    path.write_text(MINIMAL + "loop: {period: 5 ms}\n", encoding="utf-8")
    result = run("profile", "show", str(path))
    assert result.exit_code == 0
    shown = yaml.safe_load(result.stdout)
    assert (shown["name"], shown["loop"]["period"]) == ("cell", "5 ms")
    assert shown["drivers"]["ft"]["driver"] == "fake-ft"
    assert shown["drivers"]["gripper"] is None


def test_profile_show_unknown_profile() -> None:
    result = run("profile", "show", "twn")
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    assert "ftgrasp: error: profile 'twn' not found" in result.stderr
    shipped = ", ".join(sorted(p.stem for p in SHIPPED.glob("*.yaml")))
    assert f"shipped profiles: {shipped}" in result.stderr


def test_profile_show_bad_set() -> None:
    result = run("profile", "show", "--set", "motions.approach.speed")
    assert result.exit_code == 2
    assert result.stderr == ("ftgrasp: error: --set 'motions.approach.speed': expected key.path=value, "
                             "e.g. --set motions.approach.speed='3.6 mm/s'\n")


# --- profile check ------------------------------------------------------------------------------------------
@pytest.mark.usefixtures("fake_registry")
def test_profile_check_ok() -> None:
    result = run("profile", "check", str(FAKE_CELL))
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == [
        f"{FAKE_CELL}: ok (fake-cell, period 28 ms)",
        "  ft       fake-ft",
        "  arm      fake-arm",
        "  gripper  fake-gripper",
    ]


@pytest.mark.usefixtures("fake_registry")
def test_profile_check_with_set() -> None:
    result = run("profile", "check", str(FAKE_CELL), "--set", "loop.period=14 ms")
    assert result.exit_code == 0
    assert result.stdout.splitlines()[0] == f"{FAKE_CELL}: ok (fake-cell, period 14 ms)"
    bad = run("profile", "check", str(FAKE_CELL), "--set", "drivers.ft.options.rate=0")
    assert bad.exit_code == 2
    assert "drivers.ft.options: rate: Input should be greater than 0 (got 0)" in bad.stderr


@pytest.mark.usefixtures("fake_registry")
def test_profile_check_without_a_gripper(tmp_path: Path) -> None:
    path = tmp_path / "two.yaml"
    path.write_text(MINIMAL, encoding="utf-8")
    result = run("profile", "check", str(path))
    assert result.exit_code == 0
    assert result.stdout.splitlines()[1:] == ["  ft       fake-ft", "  arm      fake-arm"]


@pytest.mark.usefixtures("fake_registry")
def test_profile_check_a_shipped_profile_with_drivers_not_registered() -> None:
    result = run("profile", "check", "twin")
    assert result.exit_code == 2
    assert result.stderr.startswith("ftgrasp: error: twin: drivers.ft.driver: unknown driver 'twin-ft' "
                                    "for role 'ft'; known: fake-arm, fake-ft, fake-gripper")


@pytest.mark.usefixtures("fake_registry")
def test_profile_check_role_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "swap.yaml"
    path.write_text("drivers:\n  ft: {driver: fake-arm}\n  arm: {driver: fake-arm}\n", encoding="utf-8")
    result = run("profile", "check", str(path))
    assert result.exit_code == 2
    assert (f"{path}: drivers.ft.driver: driver 'fake-arm' is a 'arm' driver, not a 'ft' driver"
            in result.stderr)


def test_profile_check_driver_that_cannot_import(tmp_path: Path, fake_registry: dict[str, str]) -> None:
    fake_registry["acme-ft"] = f"{fake_drivers.BROKEN_MODULE}:AcmeFT"
    path = tmp_path / "acme.yaml"
    path.write_text("drivers:\n  ft: {driver: acme-ft}\n  arm: {driver: fake-arm}\n", encoding="utf-8")
    result = run("profile", "check", str(path))
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    assert (f"drivers.ft.driver: driver 'acme-ft': cannot import {fake_drivers.BROKEN_MODULE} "
            f"(ModuleNotFoundError: No module named '{fake_drivers.MISSING_VENDOR_MODULE}')") in result.stderr


def test_profile_check_needs_a_file() -> None:
    result = run("profile", "check")
    assert result.exit_code == 2
    assert "Missing argument 'FILE'" in result.stderr


# --- the installed program ----------------------------------------------------------------------------------
def test_console_script_version() -> None:
    script = Path(sys.executable).parent / "ftgrasp"
    assert script.is_file(), f"console script not installed next to {sys.executable}; run `pip install -e .`"
    done = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=60, check=False)
    assert (done.returncode, done.stdout, done.stderr) == (0, f"ftgrasp, version {_project_version()}\n", "")


def test_showing_a_profile_imports_no_driver_code() -> None:
    # --help and profile commands must work when a vendor package is missing: no driver module is imported.
    code = ("import sys\n"
            "from ftgrasp.cli import cli\n"
            "cli.main(['profile', 'show', 'lab-example'], standalone_mode=False)\n"
            "loaded = [m for m in sys.modules if m == 'drivers' or m.startswith('drivers.')]\n"
            "print(sorted(loaded), file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert "name: lab-example" in done.stdout
    assert done.stderr.strip() == "[]"


# --- what a simulated cell stages, offered by the drivers that can ---------------------------------------------
@pytest.mark.usefixtures("fake_registry")
@pytest.mark.parametrize("flags", [["--scene", "pin"], ["--dx", "3mm"], ["--seed", "4"]])
def test_scene_options_on_a_cell_that_stages_none_exit_2_before_anything_opens(flags: list[str]) -> None:
    # The fake drivers declare no scenario capability (Driver.scenario_overrides returns None), as real devices.
    result = run("approach", "--profile", str(FAKE_CELL), *flags)
    assert result.exit_code == 2, result.output
    assert result.stderr.strip().splitlines() == [
        "ftgrasp: error: the scene options stage a simulated cell, and profile 'fake-cell' drives fake-ft, "
        "fake-arm, fake-gripper, which stage none; use --profile twin"]


@pytest.mark.usefixtures("fake_registry")
def test_gui_on_a_cell_without_a_window_exits_2() -> None:
    result = run("level", "--profile", str(FAKE_CELL), "--gui")
    assert result.exit_code == 2
    assert "--gui opens a simulated cell's window, and profile 'fake-cell' drives fake-ft, fake-arm, fake-gripper"\
        in result.stderr


def test_a_bare_number_for_a_pose_error_is_refused_whatever_the_cell() -> None:
    result = run("approach", "--profile", str(FAKE_CELL), "--rz", "2")
    assert result.exit_code == 2
    assert "--rz 2: give a unit, e.g. --rz 2deg" in result.stderr


def test_the_old_twin_section_says_where_its_settings_went(tmp_path: Path) -> None:
    path = tmp_path / "old.yaml"
    path.write_text("extends: twin\ntwin: {scene: pin}\n", encoding="utf-8")
    result = run("profile", "check", str(path))
    assert result.exit_code == 2
    assert "drivers.ft.options.scene" in result.stderr and "drivers.arm.options.start" in result.stderr


@pytest.mark.parametrize(("key", "value", "names"), [
    ("strategy.approach_height", "60 mm", ("strategy.approach_height", "drivers.ft.options.scene.lug.approach_height")),
    ("strategy.seat_offset", "1 mm", ("strategy.seat_offset", "drivers.ft.options.scene.lug.seat_gap")),
])
def test_a_strategy_that_disagrees_with_the_twins_lug_is_a_profile_error(key: str, value: str,
                                                                       names: tuple[str, str]) -> None:
    # The twin puts its lug where its own options say; the strategy believes it is where its settings say. The
    # two are one fact about the cell, so a profile that states it twice, differently, is refused before a run.
    checked = run("profile", "check", "twin", "--set", f"{key}={value}")
    assert checked.exit_code == 2, checked.output
    assert all(n in checked.stderr for n in names), checked.stderr
    assert len(checked.stderr.strip().splitlines()) == 1
    ran = run("grasp", "--set", f"{key}={value}", "--json")
    assert ran.exit_code == 2 and ran.stdout == ""  # refused before the session opened: nothing to report
    assert all(n in ran.stderr for n in names)


def test_a_seated_start_needs_the_lug_scene() -> None:
    checked = run("profile", "check", "twin", "--set", "drivers.arm.options.start=seated",
                  "--set", "drivers.ft.options.scene.name=block")
    assert checked.exit_code == 2
    assert "drivers.arm.options.start" in checked.stderr and "lug" in checked.stderr
    released = run("release", "--scene", "pin")
    assert released.exit_code == 2 and "lug" in released.stderr


def test_twin_drivers_beside_another_cells_are_a_profile_error() -> None:
    # A twin arm over the kinematic cell's sensor: two worlds, neither of which feels the other's fixture.
    checked = run("profile", "check", "twin", "--set", "drivers.ft.driver=sim-ft")
    assert checked.exit_code == 2
    assert "the twin's drivers (twin-ft, twin-arm, twin-gripper) make one cell, and drivers.ft: sim-ft" \
        in checked.stderr
    assert len(checked.stderr.strip().splitlines()) == 1  # seen by twin-arm and twin-gripper: reported once
    staged = run("grasp", "--set", "drivers.ft.driver=sim-ft", "--scene", "pin")
    assert staged.exit_code == 2 and "no driver of profile 'twin'" in staged.stderr


@pytest.mark.parametrize(("overrides", "expect"), [
    (["drivers.ft.options.scene.seed=1", "drivers.ft.options.scene.error.dx=3 mm"],
     "seed draws the whole pose error; drop error (dx) or seed"),
    (["drivers.ft.options.scene.seed=-1"], "scene.seed: Input should be greater than or equal to 0"),
    (["drivers.ft.options.scene.name=pin", "drivers.ft.options.scene.pin_position=[30, 0]"],
     "pin_position (30000 mm, 0 mm) is not under the plate's face"),  # 30 m: a plain number is SI
    (["drivers.ft.options.scene.error.dz=50 mm"],  # the lug top is 50 mm below S at the start (thesis 5.2)
     "error.dz 50 mm raises the fixture to or above the tool's face at the start (50 mm below it)"),
    (["drivers.ft.options.scene.error.ry=25 deg"], "error.ry 25 deg is beyond ± 20 deg"),
])
def test_a_scene_the_twin_cannot_stage_is_a_profile_error(overrides: list[str], expect: str) -> None:
    args = [a for o in overrides for a in ("--set", o)]
    checked = run("profile", "check", "twin", *args)
    assert checked.exit_code == 2 and expect in checked.stderr, checked.stderr


def test_a_negative_seed_is_refused_in_one_line() -> None:
    result = run("grasp", "--seed", "-5", "--json")
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.strip() == "ftgrasp: error: --seed -5: a seed is a whole number from 0 up"


def test_check_refuses_a_profile_its_drivers_contradict() -> None:
    result = run("check", "--set", "strategy.approach_height=6 cm", "--seconds", "0.05")
    assert result.exit_code == 2 and "strategy.approach_height 60 mm" in result.stderr


def test_profile_show_with_drivers_lists_every_driver_option_and_reloads(tmp_path: Path) -> None:
    result = run("profile", "show", "twin", "--drivers")
    assert result.exit_code == 0, result.output
    shown = yaml.safe_load(result.stdout)
    scene = shown["drivers"]["ft"]["options"]["scene"]
    assert scene["name"] == "lug" and scene["seed"] is None and scene["error_fraction"] == 0.5
    assert scene["error_bounds"]["rx"] == "11.1 deg"  # thesis Table 3.1, in the thesis's unit
    assert shown["drivers"]["arm"]["options"]["start"] == "approach"
    again = tmp_path / "again.yaml"
    again.write_text(result.stdout, encoding="utf-8")
    assert run("profile", "check", str(again)).exit_code == 0


def test_only_ftgrasps_own_log_lines_reach_stderr() -> None:
    """A library's log lines (canopen's "ERROR: 104", python-can's, Dask's) are the driver's business, which turns
    a failure into its one-line error: around a dead bus's fault line they were a dozen more lines."""
    import logging

    from ftgrasp.cli import _own_records

    def record(name: str) -> logging.LogRecord:
        return logging.LogRecord(name, logging.ERROR, __file__, 1, "104", None, None)

    assert _own_records(record("ftgrasp.loop")) and _own_records(record("drivers.arm.cia402"))
    assert _own_records(record("my_package.sensor"))  # a plug-in driver's own lines are shown
    assert not _own_records(record("canopen.sdo.client")) and not _own_records(record("can.interfaces.socketcan"))
