"""Profiles: the shipped ones, ``extends:``, ``--set``, payload files, the round trip, and malformed files.

Every malformed profile is checked for the parts of the message a user needs to fix it: the file, the key
path, the value that was wrong and the form that was expected (or a hint). They run through the command line
(``ftgrasp profile check``: exit 2, one clean message, no traceback) and through `load_profile`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.errors import ProfileError
from ftgrasp.profile import DEFAULT_PROFILE, SHIPPED, load_profile
from ftgrasp.units import to_si
from tests.fixtures import MINIMAL, assert_same_si

WriteProfile = Callable[..., Path]
INCH = 0.0254


# --- shipped profiles ---------------------------------------------------------------------------------------
SHIPPED_NAMES = sorted(p.stem for p in SHIPPED.glob("*.yaml"))
SHIPPED_LIST = f"shipped profiles: {', '.join(SHIPPED_NAMES)}"


def test_the_three_profiles_are_shipped() -> None:
    assert {"lab-example", "thesis", "twin"} <= set(SHIPPED_NAMES)
    assert DEFAULT_PROFILE == "twin"


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_shipped_profile_loads(name: str) -> None:
    profile = load_profile(name)
    assert profile.name == name
    assert profile.description  # shown by `profile show`; every shipped profile says what it is for
    assert profile.drivers.ft.driver and profile.drivers.arm.driver


def test_no_name_means_the_twin() -> None:
    assert load_profile().name == "twin"
    assert load_profile(None).drivers.arm.driver == "twin-arm"


def test_thesis_numbers() -> None:
    p = load_profile("thesis")
    approach, level, backdrive = p.motions.approach, p.motions.level, p.motions.backdrive
    assert approach.force_threshold == pytest.approx(69.50, abs=0.01)  # 50 FTU
    assert backdrive.force_threshold == pytest.approx(-11.12, abs=0.01)  # -8 FTU
    assert level.torque_threshold == pytest.approx(1.766, abs=1e-3)  # 200 LTU
    assert approach.speed == pytest.approx(3.6e-3, rel=1e-12)  # "3.6 mm/sec" (0.1 mm per 28 ms sample)
    assert approach.max_ticks == 536
    assert p.tool.flange_to_tool.xyz == pytest.approx((0.0, 0.0, 0.1624), abs=1e-12)
    assert p.limits.max_payload == pytest.approx(2.268, abs=1e-3)  # 5 lb
    assert p.strategy.approach_height == pytest.approx(0.05)
    assert p.loop.clock == "auto"


def test_twin_extends_thesis() -> None:
    twin, thesis = load_profile("twin"), load_profile("thesis")
    # Inherited from thesis.yaml:
    assert twin.loop.period == pytest.approx(0.028, rel=1e-12)
    assert twin.motions.approach.force_threshold == pytest.approx(69.5, abs=0.01)
    assert twin.motions.level.torque_threshold == pytest.approx(1.766, abs=1e-3)
    assert twin.bias.samples == thesis.bias.samples == 4  # thesis 4, built-in default 20
    assert twin.tool.flange_to_tool.xyz[2] == pytest.approx(0.1624)
    # Table 3.1 tolerances, written in inches and degrees, stored in m and rad:
    bounds = twin.strategy.tolerances
    assert (bounds.dx, bounds.dy, bounds.dz) == pytest.approx(
        (0.37 * INCH, 0.34 * INCH, 0.25 * INCH), rel=1e-12)
    assert (bounds.rx, bounds.ry, bounds.rz) == pytest.approx(
        (math.radians(11.1), math.radians(6.3), math.radians(8.6)), rel=1e-12)
    # Set by twin.yaml over thesis.yaml, key by key:
    assert twin.loop.clock == "sim"
    assert twin.motions.backdrive.speed == pytest.approx(0.0018)  # inherited from thesis.yaml
    # thesis.yaml: the appendix's back_drive (0.0001 mm per 28 ms sample) backs off 0.054 mm in its 536 samples,
    # which relieves nothing on the twin's stiff lug; both profiles run the twin's 1.8 mm/s
    assert thesis.motions.backdrive.speed == pytest.approx(0.0018)
    assert twin.motions.backdrive.force_threshold == thesis.motions.backdrive.force_threshold
    assert twin.motions.level.angular_speed == pytest.approx(math.radians(1.0))
    assert (twin.motions.approach.max_ticks, thesis.motions.approach.max_ticks) == (20000, 536)


def test_lab_example_keeps_the_thesis_parameters_with_real_drivers() -> None:
    lab = load_profile("lab-example")
    assert lab.drivers.ft.driver == "robotiq-ft300"
    assert lab.drivers.ft.options == {"port": "/dev/ttyUSB0", "slave_id": 9}
    assert lab.drivers.arm.options["node_ids"] == [1, 2, 3, 4, 5, 6]
    assert lab.loop.clock == "wall" and lab.loop.realtime is True
    assert lab.payload.mass == pytest.approx(0.9)
    assert lab.payload.com == pytest.approx((0.0, 0.0, 0.06))
    assert lab.limits.max_speed == pytest.approx(0.02)
    assert lab.motions.approach.force_threshold == pytest.approx(69.5, abs=0.01)


def test_a_file_path_loads_too() -> None:
    assert load_profile(SHIPPED / "thesis.yaml").name == "thesis"
    assert load_profile(str(SHIPPED / "twin.yaml")).loop.clock == "sim"


# --- --set overrides ----------------------------------------------------------------------------------------
def test_set_quantity_strings_and_plain_numbers() -> None:
    p = load_profile("twin", ["loop.period=14 ms", "motions.approach.speed=3.6 mm/s",
                              "motions.approach.force_threshold=10 FTU", "limits.max_force=250"])
    assert p.loop.period == pytest.approx(0.014)
    assert p.motions.approach.speed == pytest.approx(0.0036)
    assert p.motions.approach.force_threshold == pytest.approx(13.901, abs=1e-3)
    assert p.limits.max_force == 250.0
    assert p.motions.level.torque_threshold == pytest.approx(1.766, abs=1e-3)  # untouched


def test_set_lists_booleans_integers_and_new_option_keys() -> None:
    p = load_profile("twin", ["motions.approach.direction=[0,0,-1]", "tool.flange_to_tool.xyz=[0, 0, 100 mm]",
                              "loop.realtime=true", "drivers.ft.options.scene.seed=7",
                              "drivers.ft.options.port=/dev/ttyUSB1",
                              "name=my-run"])
    assert p.motions.approach.direction == (0.0, 0.0, -1.0)
    assert p.tool.flange_to_tool.xyz == pytest.approx((0.0, 0.0, 0.1))
    assert p.loop.realtime is True
    assert p.drivers.ft.options["scene"]["seed"] == 7  # a driver's option: kept as given, the driver validates it
    assert p.drivers.ft.options["port"] == "/dev/ttyUSB1"
    assert p.name == "my-run"


def test_later_set_wins_and_the_file_is_untouched() -> None:
    assert load_profile("twin", ["loop.period=10 ms", "loop.period=20 ms"]).loop.period == pytest.approx(0.02)
    assert load_profile("twin").loop.period == pytest.approx(0.028)


def test_set_a_quoted_plain_number() -> None:
    assert load_profile("twin", ["loop.period='0.014'"]).loop.period == pytest.approx(0.014)


# --- extends ------------------------------------------------------------------------------------------------
def test_extends_a_relative_path_from_the_file_not_the_cwd(
        write_profile: WriteProfile, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_profile(MINIMAL + "loop: {period: 10 ms, stale_ticks: 9}\n"
                  "motions: {approach: {direction: [0, 0, 1], speed: 2 mm/s}}\n", "base/common.yaml")
    child = write_profile("extends: ../base/common.yaml\nloop: {period: 20 ms}\n"
                          "motions: {approach: {direction: [1, 0, 0]}}\n", "cells/a.yaml")
    # A same-named file in the working directory must not be picked up instead.
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "base").mkdir(parents=True)
    (elsewhere / "base" / "common.yaml").write_text("drivers: {ft: {driver: wrong}, arm: {driver: wrong}}\n")
    monkeypatch.chdir(elsewhere)
    p = load_profile(str(child))
    assert p.name == "a"  # the file's stem, not the parent's
    assert p.loop.period == pytest.approx(0.02)  # child over parent
    assert p.loop.stale_ticks == 9  # parent's key kept: mappings merge
    assert p.motions.approach.speed == pytest.approx(0.002)
    assert p.motions.approach.direction == (1.0, 0.0, 0.0)  # lists replace
    assert p.drivers.ft.driver == "fake-ft"


def test_extends_without_suffix_and_a_shipped_name(write_profile: WriteProfile) -> None:
    write_profile("extends: thesis\nname: mid\nloop: {period: 14 ms}\n", "mid.yaml")
    p = load_profile(str(write_profile("extends: mid\nloop: {clock: wall}\n", "top.yaml")))
    assert (p.name, p.loop.clock) == ("mid", "wall")  # a name set in a parent is kept
    assert p.loop.period == pytest.approx(0.014)
    assert p.motions.approach.force_threshold == pytest.approx(69.5, abs=0.01)


def test_extends_cycle_is_detected(write_profile: WriteProfile) -> None:
    write_profile("extends: b.yaml\n" + MINIMAL, "a.yaml")
    b = write_profile("extends: a.yaml\n", "b.yaml")
    with pytest.raises(ProfileError) as info:
        load_profile(str(b))
    message = str(info.value)
    assert "extends: forms a cycle (b.yaml → a.yaml → b.yaml)" in message
    assert message.startswith(str(b.parent / "a.yaml"))


def test_extends_itself(write_profile: WriteProfile) -> None:
    path = write_profile("extends: p.yaml\n" + MINIMAL)
    with pytest.raises(ProfileError, match=r"forms a cycle \(p\.yaml → p\.yaml\)"):
        load_profile(str(path))


# --- payload files ------------------------------------------------------------------------------------------
def test_payload_file_is_loaded_and_the_profile_overrides_it(write_profile: WriteProfile) -> None:
    payload = write_profile("mass: 1.5 kg\ncom: [0, 0, 40 mm]\nforce_offset: [1 N, 0, 0]\n"
                            "fit: {rms: 0.12, samples: 24}\n", "cal/payload.yaml")
    p = load_profile(str(write_profile(MINIMAL + "payload: {file: cal/payload.yaml, mass: 2 kg}\n")))
    assert p.payload.mass == pytest.approx(2.0)  # the profile's value wins
    assert p.payload.com == pytest.approx((0.0, 0.0, 0.04))  # from the file
    assert p.payload.force_offset == pytest.approx((1.0, 0.0, 0.0))
    assert Path(p.payload.file or "") == payload  # absolute: the resolved profile re-loads from anywhere


# --- round trip ---------------------------------------------------------------------------------------------
AWKWARD = MINIMAL + """\
loop: {period: 0.0123456789}
motions:
  approach: {speed: 0.1 mm / (28 ms), force_threshold: 50 FTU}
  level: {torque_threshold: 200 LTU, angular_speed: 0.0001 rad / (28 ms)}
limits: {max_payload: 5 lb, tilt_cone: 0.35}
strategy: {tolerances: {dx: 0.37 in, rx: 11.1 deg}}
"""


@pytest.mark.parametrize("source", [*SHIPPED_NAMES, "awkward"])
@pytest.mark.parametrize("units", [True, False])
def test_dump_round_trip(source: str, units: bool, write_profile: WriteProfile) -> None:
    original = load_profile(str(write_profile(AWKWARD, "awkward.yaml")) if source == "awkward" else source)
    dumped = original.dump(units=units)
    if units:  # quantity strings, each in the unit it was written in (tests/test_profile_units.py)
        assert to_si(dumped["loop"]["period"], "time") == pytest.approx(original.loop.period, rel=1e-12)
        assert to_si(dumped["motions"]["approach"]["force_threshold"], "force") == pytest.approx(
            original.motions.approach.force_threshold, rel=1e-12)
    again = load_profile(str(write_profile(yaml.safe_dump(dumped, sort_keys=False), "again.yaml")))
    assert_same_si(original, again, rel=1e-9)


def test_dump_with_units_is_readable() -> None:
    dumped = load_profile("twin").dump(units=True)
    assert dumped["loop"]["period"] == "28 ms"
    assert dumped["tool"]["flange_to_tool"]["xyz"] == ["0 mm", "0 mm", "162.4 mm"]
    assert dumped["strategy"]["tolerances"]["rx"] == "11.1 deg"
    assert dumped["motions"]["backdrive"]["speed"] == "1.8 mm/s"


# --- malformed profiles -------------------------------------------------------------------------------------
@dataclass
class Bad:
    """A broken profile ``text`` (in p.yaml), extra files, overrides, and what the message must contain."""

    text: str
    expect: list[str]
    files: dict[str, str] = field(default_factory=dict)
    overrides: list[str] = field(default_factory=list)
    needs_registry: bool = False  # only `profile check` asks the driver registry


M = MINIMAL
BAD: dict[str, Bad] = {
    # --- the file itself
    "yaml-syntax": Bad(
        M + "loop:\n  period: [28 ms\n  clock: sim\n",
        ["line 6, column 8: YAML syntax error: expected ',' or ']'"]),
    "yaml-tab": Bad(
        M + "loop:\n\tperiod: 28 ms\n",
        ["line 5, column 1: YAML syntax error: found character '\\t' that cannot start any token"]),
    "top-level-list": Bad(
        "- drivers\n- loop\n",
        ["a profile must be a mapping of sections, got list"]),
    "section-is-a-value": Bad(
        M + "loop: 28 ms\n",
        ["loop: Input should be a valid dictionary or instance of LoopSettings (got '28 ms')"]),
    # --- typos
    "unknown-section": Bad(
        M + "motoins: {approach: {speed: 3 mm/s}}\n",
        ["motoins: unknown key; did you mean 'motions'?"]),
    "unknown-nested-key": Bad(
        M + "loop: {perod: 28 ms}\n",
        ["loop.perod: unknown key; did you mean 'period'?"]),
    "unknown-key-no-match": Bad(
        M + "loop: {zzz: 1}\n",
        ["loop.zzz: unknown key; known keys here: period, clock, realtime, spin"]),
    "driver-role-typo": Bad(
        M + "  grippr: {driver: fake-gripper}\n",
        ["drivers.grippr: unknown key; did you mean 'gripper'?"]),
    # --- values
    "period-in-mm": Bad(
        M + "loop: {period: 28 mm}\n",
        ["loop.period: '28 mm' has units of [length]; expected a time such as '28 ms' or a number in s"]),
    "negative-period": Bad(
        M + "loop: {period: -28 ms}\n",
        ["loop.period: period must be at least 1 ms (got '-28 ms')"]),
    "period-below-1ms": Bad(
        M + "loop: {period: 0.0005}\n",
        ["loop.period: period must be at least 1 ms (got 0.0005)"]),
    "period-yes": Bad(
        M + "loop: {period: yes}\n",
        ["loop.period: got True; expected a time such as '28 ms'"]),
    "period-nan": Bad(
        M + "loop: {period: .nan}\n",
        ["loop.period: nan is not a finite number"]),
    "speed-garbage": Bad(
        M + "motions: {approach: {speed: fast}}\n",
        ["motions.approach.speed: cannot read 'fast' as a quantity; "
         "expected a speed such as '3.6 mm/s' or a number in m/s"]),
    "stale-ticks-many": Bad(
        M + "loop: {stale_ticks: many}\n",
        ["loop.stale_ticks: Input should be a valid integer", "(got 'many')"]),
    "stale-ticks-zero": Bad(
        M + "loop: {stale_ticks: 0}\n",
        ["loop.stale_ticks: Input should be greater than or equal to 1 (got 0)"]),
    "clock-unknown": Bad(
        M + "loop: {clock: fast}\n",
        ["loop.clock: Input should be 'auto', 'sim' or 'wall' (got 'fast')"]),
    "vector-too-short": Bad(
        M + "motions: {approach: {direction: [0, 1]}}\n",
        ["motions.approach.direction.2: required but missing"]),
    "workspace-reversed": Bad(
        M + "limits: {workspace: {x: [50 mm, -50 mm]}}\n",
        ["limits.workspace.x: the lower bound must be below the upper bound (got ['50 mm', '-50 mm'])"]),
    "workspace-empty": Bad(
        M + "limits: {workspace: {z: [1 cm, 10 mm]}}\n",
        ["limits.workspace.z: the lower bound must be below the upper bound"]),
    "negative-mass": Bad(
        M + "payload: {mass: -1 kg}\n",
        ["payload.mass: a mass cannot be negative (got '-1 kg')"]),
    "several-problems": Bad(
        M + "loop: {period: 28 mm, spin: 1 kg, stale_ticks: x, max_sample_age: 1 m}\n",
        # One line: as many problems as fit in 300 characters, then how many more (four here: never all fit).
        ["loop.period: '28 mm'", "more)"]),
    "old-twin-section": Bad(
        M + "twin: {scene: pin}\n",
        ["twin: the twin's settings are its drivers' options now: the scene, its pose error and seed under "
         "drivers.ft.options.scene"]),
    # --- drivers
    "missing-drivers": Bad(
        "loop: {period: 28 ms}\n",
        ["drivers: required but missing"]),
    "empty-file": Bad(
        "",
        ["drivers: required but missing"]),
    "missing-arm": Bad(
        "drivers:\n  ft: {driver: fake-ft}\n",
        ["drivers.arm: required but missing"]),
    "missing-driver-name": Bad(
        "drivers:\n  ft: {}\n  arm: {driver: fake-arm}\n",
        ["drivers.ft.driver: required but missing"]),
    "empty-driver-name": Bad(
        "drivers:\n  ft: {driver: '  '}\n  arm: {driver: fake-arm}\n",
        ["drivers.ft.driver: driver name is empty; run `ftgrasp drivers` for the list"]),
    "unknown-driver": Bad(
        "drivers:\n  ft: {driver: robotiq-ft300}\n  arm: {driver: fake-arm}\n",
        ["drivers.ft.driver: unknown driver 'robotiq-ft300' for role 'ft'; "
         "known: fake-arm, fake-ft, fake-gripper (see `ftgrasp drivers`)"],
        needs_registry=True),
    "driver-options": Bad(
        "drivers:\n  ft: {driver: fake-ft, options: {rate: -5, prot: /dev/ttyUSB0}}\n"
        "  arm: {driver: fake-arm}\n",
        # The first problem whole, an unknown key first (a misspelt key is also a required one missing); the
        # second is named when the one line has room for it, else counted.
        ["drivers.ft.options: prot: unknown key; did you mean 'port'?"],
        needs_registry=True),
    "options-on-optionless-driver": Bad(
        "drivers:\n  ft: {driver: fake-ft}\n  arm: {driver: fake-arm, options: {speed: 1}}\n",
        ["drivers.arm.options: speed: unknown key"],
        needs_registry=True),
    # --- other files
    "extends-missing": Bad(
        "extends: common.yaml\n" + M,
        ["extends: profile 'common.yaml' not found", SHIPPED_LIST]),
    "extends-not-a-name": Bad(
        "extends: [thesis]\n" + M,
        ["extends: expected the name or path of another profile, got ['thesis']"]),
    "extends-cycle": Bad(
        "extends: q.yaml\n" + M,
        ["extends: forms a cycle (p.yaml → q.yaml → p.yaml)"],
        files={"q.yaml": "extends: p.yaml\n"}),
    "parent-broken": Bad(
        "extends: q.yaml\n" + M,
        ["q.yaml: line 2, column 1: YAML syntax error: expected ',' or '}'"],
        files={"q.yaml": "loop: {period: 28 ms\n"}),
    "payload-file-missing": Bad(
        M + "payload: {file: cal/payload.yaml}\n",
        ["payload.file: {tmp}/cal/payload.yaml not found; run `ftgrasp calibrate`"]),
    "payload-file-typo": Bad(
        M + "payload: {file: payload.yaml}\n",
        ["payload.yaml: unknown payload keys ['mas']; "
         "expected ['com', 'force_offset', 'mass', 'torque_offset']"],
        files={"payload.yaml": "mas: 1.2 kg\n"}),
    # --- the command line
    "set-without-equals": Bad(
        M,
        ["--set 'loop.period': expected key.path=value, e.g. --set motions.approach.speed='3.6 mm/s'"],
        overrides=["loop.period"]),
    "set-empty-key-part": Bad(
        M,
        ["--set 'loop..period=3': expected key.path=value"],
        overrides=["loop..period=3"]),
    "set-through-a-value": Bad(
        M + "loop: {period: 28 ms}\n",
        ["--set 'loop.period.ms=3': loop.period is a value ('28 ms'), not a section"],
        overrides=["loop.period.ms=3"]),
    "set-wrong-unit": Bad(
        M,
        ["loop.period: '3.6 mm/s' has units of [length] / [time]"],
        overrides=["loop.period=3.6 mm/s"]),
    "set-empty-value": Bad(
        M,
        ["loop.period: got an empty string; expected a time such as '28 ms'"],
        overrides=["loop.period="]),
}


def _setup(case: Bad, tmp_path: Path) -> tuple[Path, list[str]]:
    path = tmp_path / "p.yaml"
    path.write_text(case.text, encoding="utf-8")
    for name, text in case.files.items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    expect = [e.replace("{tmp}", str(tmp_path)) for e in case.expect]
    return path, expect


def _file_at_fault(message: str, case: Bad, tmp_path: Path) -> bool:
    """Whether the message starts with the file at fault: p.yaml, or the parent or payload file it names."""
    return message.split(":")[0] in {str(tmp_path / n) for n in ("p.yaml", *case.files)}


def test_at_least_twelve_malformed_profiles() -> None:
    assert len(BAD) >= 12


@pytest.mark.parametrize("case_id", sorted(BAD))
@pytest.mark.usefixtures("fake_registry")
def test_malformed_profile_via_cli(case_id: str, tmp_path: Path) -> None:
    case = BAD[case_id]
    path, expect = _setup(case, tmp_path)
    args = ["profile", "check", str(path)]
    for override in case.overrides:
        args += ["--set", override]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.stdout == ""
    assert result.stderr.startswith("ftgrasp: error: ")
    for fragment in expect:
        assert fragment in result.stderr, f"{fragment!r} not in {result.stderr!r}"
    if not case.overrides:
        assert _file_at_fault(result.stderr.removeprefix("ftgrasp: error: "), case, tmp_path)


@pytest.mark.parametrize("case_id", sorted(k for k, v in BAD.items() if not v.needs_registry))
def test_malformed_profile_via_load_profile(case_id: str, tmp_path: Path) -> None:
    case = BAD[case_id]
    path, expect = _setup(case, tmp_path)
    with pytest.raises(ProfileError) as info:
        load_profile(str(path), case.overrides)
    message = str(info.value)
    for fragment in expect:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    if not case.overrides:
        assert _file_at_fault(message, case, tmp_path)
    assert message.count("\n") <= 3  # at most three problems and a count of the rest


def test_a_missing_profile_lists_the_shipped_ones() -> None:
    with pytest.raises(ProfileError) as info:
        load_profile("twn")
    assert "profile 'twn' not found" in str(info.value)
    assert SHIPPED_LIST in str(info.value)
