"""Hostile profiles and arguments: each is one `ftgrasp: error:` line and exit 2, fast, with no traceback, and
what it echoes of the input is cut short. A small property-based fuzz of `--set` values and profile YAML holds
`ftgrasp profile check` to exit 0 or 2 and never accepts a value outside the envelope."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner, Result
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ftgrasp.cli import cli
from ftgrasp.profile import load_profile

Write = Callable[..., Path]


def run(*args: str) -> Result:
    return CliRunner().invoke(cli, list(args))


def assert_one_line_error(result: Result, limit: int = 300) -> str:
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    lines = result.output.splitlines()
    assert len(lines) == 1, result.output[:2000]
    assert lines[0].startswith("ftgrasp: error:"), lines[0]
    assert len(lines[0]) <= limit, lines[0]
    return lines[0]


# --- YAML: size, aliases, depth ------------------------------------------------------------------------------
BOMB = """\
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
"""


def test_an_alias_bomb_is_refused_fast(write_profile: Write) -> None:
    path = write_profile(BOMB)  # 9⁹ strings once expanded: gigabytes
    start = time.monotonic()
    line = assert_one_line_error(run("profile", "check", str(path)))
    assert time.monotonic() - start < 5.0 and "alias" in line


def test_a_small_alias_bomb_in_one_value_echoes_little(write_profile: Write) -> None:
    # Few aliases, 8⁴ values once expanded, all in one key that does not validate: the error quotes a little of it.
    path = write_profile("extends: sim\nloop:\n  period: [&a [x, x, x, x, x, x, x, x], &b [*a, *a, *a, *a, *a, *a,"
                         " *a, *a], &c [*b, *b, *b, *b, *b, *b, *b, *b], [*c, *c, *c, *c, *c, *c, *c, *c]]\n")
    line = assert_one_line_error(run("profile", "check", str(path)))
    assert "loop.period" in line


@pytest.mark.parametrize("text", [
    "extends: sim\nloop: {period: " + "[" * 500 + "]" * 500 + "}\n",      # a 500-deep list
    "extends: sim\ndrivers: {ft: {options: " + "{a: " * 500 + "1" + "}" * 500 + "}}\n",   # 500-deep mappings
    "- " * 500 + "x\n",                                                   # a 500-deep block list
])
def test_deep_nesting_is_refused(write_profile: Write, text: str) -> None:
    assert "nested" in assert_one_line_error(run("profile", "check", str(write_profile(text))))


def test_a_huge_file_is_refused_before_it_is_parsed(write_profile: Write) -> None:
    path = write_profile("extends: sim\n" + "# padding\n" * 100_000)  # 1 MB of comments
    assert "bytes" in assert_one_line_error(run("profile", "check", str(path)))


def test_nested_driver_options_within_the_depth_show_and_beyond_it_are_refused(write_profile: Write) -> None:
    ok = write_profile("extends: sim\ndrivers: {ft: {options: {stiffness: 20 N/mm}}}\n", "ok.yaml")
    assert run("profile", "show", str(ok), "--drivers").exit_code == 0
    deep = write_profile("extends: sim\ndrivers: {ft: {options: {x: " + "[" * 30 + "]" * 30 + "}}}\n", "deep.yaml")
    assert_one_line_error(run("profile", "show", str(deep), "--drivers"))
    key = "drivers.ft.options." + ".".join(["a"] * 500)
    assert_one_line_error(run("profile", "show", "sim", "--set", f"{key}=1"))


# --- numbers, names, paths ----------------------------------------------------------------------------------
@pytest.mark.parametrize("override", [
    "limits.max_force=" + "9" * 400,             # a float field: beyond any double
    "bias.samples=" + "9" * 400,                 # an integer field
    "limits.max_force='" + "9" * 400 + " N'",    # a quantity string
    "limits.max_force=1e400",                    # YAML reads it as inf
    "limits.max_force=.nan",
    "loop.period=" + "1" * 5000 + " ms",
    "limits.max_force=" + "x" * 100_000,         # longer than any override
    "name=" + "n" * 300,
    "drivers.ft.driver=" + "d" * 300,
    "limits.workspace.x=[&a [1, 1], [*a, *a]]",  # aliases in a --set value
])
def test_overflowing_and_over_long_values(override: str) -> None:
    line = assert_one_line_error(run("profile", "check", "sim", "--set", override))
    assert "9" * 100 not in line and "x" * 100 not in line and "n" * 100 not in line


def test_a_long_name_in_a_profile(write_profile: Write) -> None:
    line = assert_one_line_error(run("profile", "check", str(write_profile("extends: sim\nname: " + "x" * 300 + "\n"))))
    assert "name" in line


@pytest.mark.parametrize("name", [".", "..", "/", "x" * 300, "a/" * 200 + "p.yaml", "bad\x00name", " "])
def test_unusable_profile_paths(name: str) -> None:
    assert_one_line_error(run("profile", "check", name))
    assert_one_line_error(run("check", "--profile", name))


@pytest.mark.parametrize("parent", ["/", ".", "''", "x" * 300, "[a, b]"])
def test_unusable_extends(write_profile: Write, parent: str) -> None:
    assert "extends" in assert_one_line_error(run("profile", "check", str(write_profile(f"extends: {parent}\n"))))


def test_a_long_extends_chain_is_refused(write_profile: Write) -> None:
    for i in range(40):
        write_profile(f"extends: p{i + 1}.yaml\n" if i < 39 else "extends: sim\n", f"p{i}.yaml")
    first = Path(write_profile("extends: p0.yaml\n", "top.yaml"))
    assert "layers" in assert_one_line_error(run("profile", "check", str(first)))


def test_a_long_quantity_in_a_file_is_echoed_short(write_profile: Write) -> None:
    path = write_profile("extends: sim\nloop: {period: '" + "28 ms + " * 2000 + "1 ms'}\n")
    assert "loop.period" in assert_one_line_error(run("profile", "check", str(path)))


# --- command-line values and click's own usage errors -----------------------------------------------------
@pytest.mark.parametrize("args", [
    ["approach", "--profile", "sim", "--seed", "-1"],
    ["approach", "--profile", "twin", "--seed", "-1"],
    ["approach", "--profile", "twin", "--seed", str(2**64)],
    ["approach", "--profile", "twin", "--dx", "9" * 400 + " mm"],
    ["approach", "--profile", "twin", "--scene", "s" * 300],
    ["check", "--profile", "sim", "--seconds", "-1"],
    ["check", "--profile", "sim", "--seconds", "9" * 400],
])
def test_out_of_range_command_line_values(args: list[str], tmp_path: Path) -> None:
    assert_one_line_error(run(*args, "--out", str(tmp_path)) if args[0] != "check" else run(*args))


@pytest.mark.parametrize("args", [
    ["--bogus"],
    ["approach", "--bogus"],
    ["profile", "check"],                 # a missing argument
    ["profile", "show", "--nope"],
    ["profile", "nope"],                  # an unknown subcommand
    ["nope"],
    ["check", "--seconds", "soon"],
])
def test_click_usage_errors_are_one_line(args: list[str]) -> None:
    line = assert_one_line_error(run(*args))
    assert "--help" in line


# --- driver options checked at `profile check`, not first at run time ---------------------------------------
@pytest.mark.parametrize(("override", "message"), [
    # A flow build-up lag as long as the stroke leaves the fingers no speed (PneumaticGripperModel).
    ("drivers.gripper.options.flow_lag=3 s", "flow_lag"),
    # thesis.yaml's 2 s stroke: a part wider than the open fingers.
    ("drivers.gripper.options.part_width=90 mm", "part_width"),
    # Reed switches within half the 80 mm stroke of both end stops are both made at once.
    ("drivers.gripper.options.switch_band=40 mm", "switch_band"),
    # Shop air is about 6 bar; pneumatic components are rated to 10 bar.
    ("drivers.gripper.options.pressure=50 bar", "pressure"),
    ("drivers.gripper.options.stroke_time=1 ms", "stroke_time"),
    ("drivers.ft.options.scene.seed=-1", "seed"),
])
def test_twin_options_are_checked_at_profile_check(override: str, message: str) -> None:
    assert message in assert_one_line_error(run("profile", "check", "twin", "--set", override))


@pytest.mark.parametrize(("override", "message"), [
    # numpy's default_rng takes a non-negative seed, and normal() a non-negative deviation: both would fail only
    # when the cell opens or first reads.
    ("drivers.ft.options.seed=-1", "seed"),
    ("drivers.ft.options.noise_force=-1 N", "noise_force"),
    ("drivers.ft.options.stiffness=-20 N/mm", "stiffness"),
    # The PUMA 560 carries 2.5 kg (datasheet).
    ("drivers.ft.options.payload_mass=3 kg", "payload_mass"),
])
def test_sim_options_are_checked_at_profile_check(override: str, message: str) -> None:
    assert message in assert_one_line_error(run("profile", "check", "sim", "--set", override))


@pytest.mark.parametrize(("override", "message"), [
    ("drivers.arm.options.servo_frequency=0 Hz", "servo_frequency"),   # a servo with no bandwidth holds nothing
    ("drivers.arm.options.servo_damping=-1", "servo_damping"),
    ("drivers.ft.options.scene.stiffness=-1", "stiffness"),
    ("drivers.ft.options.scene.friction=-1", "friction"),              # physics: μ ≥ 0
    ("drivers.ft.options.scene.clearance=-1 mm", "clearance"),         # the fixture would start in the tool
    ("drivers.ft.options.scene.block_size=[0, 0, 0]", "block_size"),
    ("drivers.ft.options.tool_mass=100 kg", "tool_mass"),              # PUMA 560 datasheet: 2.5 kg payload
])
def test_twin_scene_and_arm_options_are_checked_at_profile_check(override: str, message: str) -> None:
    assert message in assert_one_line_error(run("profile", "check", "twin", "--set", override))


def test_an_unusable_payload_file_is_one_line() -> None:
    assert_one_line_error(run("profile", "check", "sim", "--set", "payload.file=" + "x" * 300))
    assert_one_line_error(run("profile", "check", "sim", "--set", "payload.file=/"))


# --- a small fuzz of --set values and profile YAML ---------------------------------------------------------
KEYS = ["limits.max_speed", "limits.max_force", "limits.max_torque", "limits.tilt_cone", "limits.max_payload",
        "limits.workspace.z", "loop.period", "loop.stale_ticks", "loop.max_sample_age", "bias.samples",
        "gravity.g", "motions.approach.speed", "motions.approach.force_threshold", "motions.approach.stall_fraction",
        "motions.backdrive.force_threshold", "motions.level.min_force", "motions.grasp.force_gain",
        "motions.force_feedback.force_gain", "motions.move.speed", "payload.mass", "name", "envelope.widen",
        "drivers.ft.options.stiffness", "drivers.gripper.driver"]
UNITS = ["", " m", " mm", " m/s", " mm/s", " N", " FTU", " N*m", " deg", " rad", " kg", " lb", " ms", " s", " h",
         " m/N", " N/mm"]
numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-(10**400),
                                                                               max_value=10**400))
scalars = st.one_of(numbers.map(str), st.builds(lambda n, u: f"'{n}{u}'", numbers, st.sampled_from(UNITS)),
                    st.text(max_size=40).map(repr), st.sampled_from(["true", "null", "[]", "{}", "~", "*x", "&a 1"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4).map(lambda v: "[" + ", ".join(v) + "]"),
                      max_leaves=8)

# Bounds an accepted profile must hold, from their sources (see tests/test_envelope.py): the PUMA 560's 0.5 m/s
# and 2.5 kg (datasheet), 2 × 250 FTU (§6.5.2), 4 × 11.1° (Table 3.1), |g| 9.764-9.834 m/s² (physics),
# 10 ticks blind (3.6 mm/s into 200 N/mm), stall fraction in [0, 1), gains ≥ 0 and ≤ 50 FTU in 0.5 m/s × 28 ms.
FTU = 1.3901


def assert_inside_the_envelope(overrides: list[str]) -> None:
    p = load_profile("sim", overrides)
    assert p.limits.max_speed <= 0.5 and p.motions.approach.speed <= p.limits.max_speed
    assert p.limits.max_force <= 2 * 250 * FTU + 1e-9 and p.motions.approach.force_threshold < p.limits.max_force
    assert p.limits.tilt_cone <= math.radians(4 * 11.1) + 1e-12
    assert 0 <= p.limits.max_payload <= 2.5 and 0 <= p.payload.mass <= p.limits.max_payload
    assert 9.764 - 0.01 <= math.sqrt(sum(c * c for c in p.gravity.g)) <= 9.834 + 0.01
    assert p.loop.stale_ticks <= 10 and p.bias.samples <= 1000 and p.loop.max_sample_age <= 0.3
    assert 0 <= p.motions.approach.stall_fraction < 1
    for gain in (*p.motions.grasp.force_gain, *p.motions.force_feedback.force_gain):
        assert 0 <= gain <= 0.5 * 0.028 / (50 * FTU) + 1e-12
    assert all(abs(v) <= 0.5 for v in p.limits.workspace.z)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(KEYS), values), min_size=1, max_size=3))
def test_fuzz_set_values(pairs: list[tuple[str, str]]) -> None:
    overrides = [f"{k}={v}" for k, v in pairs]
    args = ["profile", "check", "sim"]
    for o in overrides:
        args += ["--set", o]
    result = run(*args)
    assert result.exit_code in (0, 2), (overrides, result.output, result.exception)
    assert result.exception is None or isinstance(result.exception, SystemExit), (overrides, repr(result.exception))
    if result.exit_code == 2:
        lines = result.output.splitlines()
        assert len(lines) == 1 and lines[0].startswith("ftgrasp: error:") and len(lines[0]) <= 1000, result.output
    elif "envelope.widen" not in " ".join(overrides):
        assert_inside_the_envelope(overrides)


yaml_docs = st.recursive(
    st.one_of(scalars, st.just("*a"), st.just("&a [1, 2]")),
    lambda inner: st.one_of(st.lists(inner, max_size=4).map(lambda v: "[" + ", ".join(v) + "]"),
                            st.dictionaries(st.sampled_from(["loop", "limits", "period", "max_speed", "x", "drivers",
                                                             "extends", "name", "payload", "mass"]),
                                            inner, max_size=3)
                            .map(lambda d: "{" + ", ".join(f"{k}: {v}" for k, v in d.items()) + "}")),
    max_leaves=12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(body=yaml_docs)
def test_fuzz_profile_yaml(tmp_path: Path, body: str) -> None:
    path = tmp_path / "fuzz.yaml"
    path.write_text("extends: sim\nlimits: " + body + "\n", encoding="utf-8")
    result = run("profile", "check", str(path))
    assert result.exit_code in (0, 2), (body, result.output, result.exception)
    assert result.exception is None or isinstance(result.exception, SystemExit), (body, repr(result.exception))
    if result.exit_code == 2:
        lines = result.output.splitlines()
        assert len(lines) == 1 and lines[0].startswith("ftgrasp: error:") and len(lines[0]) <= 1000, result.output
    else:
        p = load_profile(str(path))
        assert p.limits.max_speed <= 0.5 and p.limits.max_force <= 2 * 250 * FTU + 1e-9


def test_nan_seconds_and_an_empty_profile_name_are_usage_errors() -> None:
    # NaN compares false with both of a range's bounds, so a plain float range lets it through.
    for args in (["check", "--profile", "sim", "--seconds", "nan"], ["approach", "--profile", ""]):
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == 2, result.output
        lines = result.output.splitlines()
        assert len(lines) == 1 and lines[0].startswith("ftgrasp: error:")


# --- files that are no file, and keys given twice --------------------------------------------------------------
def _not_files(tmp_path: Path) -> list[Path]:
    import os

    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)  # a named pipe with no writer: opening it to read would wait for ever
    folder = tmp_path / "folder.yaml"
    folder.mkdir()
    return [Path("/dev/zero"), fifo, folder]  # /dev/zero: a read_text() never ends, memory runs out


@pytest.mark.parametrize("command", [["profile", "check"], ["design"], ["sweep", "run"]])
def test_a_device_a_pipe_or_a_folder_is_refused_without_reading_it(command: list[str], tmp_path: Path) -> None:
    for path in _not_files(tmp_path):
        start = time.monotonic()
        line = assert_one_line_error(run(*command, str(path)))
        assert time.monotonic() - start < 5.0, line
        assert str(path) in line and ("not a regular file" in line or "folder" in line or "directory" in line), line


@pytest.mark.parametrize(("command", "text", "key", "at"), [
    (["profile", "check"], "extends: sim\nloop: {period: 28 ms}\nloop: {period: 5 ms}\n", "loop", 3),
    (["profile", "check"], "extends: sim\nlimits:\n  max_force: 400 N\n  max_force: 4000 N\n", "max_force", 4),
    (["sweep", "run"], "name: a\nname: b\ndesign: {kind: points, points: [{dx: 1 mm}]}\n", "name", 2),
])
def test_a_key_given_twice_is_refused_not_silently_replaced(command: list[str], text: str, key: str, at: int,
                                                           write_profile: Write) -> None:
    """PyYAML keeps the last of two equal keys: a second `loop:` would replace the first without a word."""
    line = assert_one_line_error(run(*command, str(write_profile(text))))
    assert f"duplicate key '{key}'" in line and f"line {at}" in line, line


def test_a_design_with_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    from ftgrasp.design import shipped_design

    path = tmp_path / "d.yaml"
    path.write_text(shipped_design().read_text(encoding="utf-8") + "friction: 0.9\n", encoding="utf-8")
    assert "duplicate key 'friction'" in assert_one_line_error(run("design", str(path)))


def test_a_deeply_nested_sweep_spec_is_one_line(write_profile: Write, tmp_path: Path) -> None:
    path = write_profile("name: a\nset: " + "[" * 3000 + "]" * 3000 + "\n", "spec.yaml")
    assert "nested" in assert_one_line_error(run("sweep", "run", str(path), "--out", str(tmp_path / "s")))


def test_an_empty_record_folder_is_refused_and_an_override_is_named_as_such() -> None:
    """record.out '' would put the session folders into the current directory, among whatever is there; and the
    bad value came from the command line, which the line says, not from the profile file."""
    line = assert_one_line_error(run("approach", "--set", "record.out=''"))
    assert "twin.yaml + override: record.out: names no folder" in line, line
    line = assert_one_line_error(run("profile", "check", "twin", "--set", "loop.period=3 furlong"))
    assert "twin.yaml + override: loop.period: '3 furlong' has units of [length]" in line, line


def test_a_start_the_arm_cannot_reach_is_a_profile_error(tmp_path: Path) -> None:
    """The PUMA 560's shoulder is offset 0.15 m from its joint-1 axis (App. A): no configuration puts the tool on
    that axis. A value of the profile found before anything moved: exit 2, as every profile error."""
    line = assert_one_line_error(run("approach", "--set", "drivers.arm.options.start_xyz=[0, 0, 0]",
                                     "--out", str(tmp_path)))
    assert "start_xyz (0.0, 0.0, 0.0) m: PUMA 560 IK" in line and "drivers.arm.options.start_xyz" in line, line


@pytest.mark.parametrize("override", ["strategy.retries=true", "bias.samples=yes", "loop.stale_ticks=false"])
def test_a_boolean_is_no_count(override: str) -> None:
    """YAML reads true, yes and false as booleans, and pydantic would take them as 1 and 0: a count given a flag
    is a slip (retries: true would mean one retry), refused in one line."""
    line = assert_one_line_error(run("profile", "check", "sim", "--set", override))
    assert "expected a whole number, not a boolean" in line, line


def test_a_sweep_spec_count_that_is_a_boolean_is_refused(write_profile: Write, tmp_path: Path) -> None:
    path = write_profile("name: a\ndesign: {kind: uniform, n: true}\n", "spec.yaml")
    line = assert_one_line_error(run("sweep", "run", str(path), "--out", str(tmp_path / "s")))
    assert "design.n: expected a whole number, not a boolean" in line, line


def test_a_merge_that_overrides_a_key_is_no_duplicate_and_equal_keys_written_apart_are(write_profile: Write) -> None:
    """YAML's merge (<<) adds keys that the mapping may then override, as YAML means; 1 and 0x1, or yes and
    true, are the same key once read, and a duplicate."""
    merged = write_profile("extends: sim\nstrategy:\n  tolerances: &t {<<: {dx: 1 mm, dy: 1 mm}, dx: 2 mm}\n"
                           "  tolerance_allowance: {<<: *t, dx: 0.1 mm, dy: 0.1 mm}\n", "merged.yaml")
    result = run("profile", "check", str(merged))
    assert result.exit_code == 0, result.output
    for text, key in (("{1: a, 0x1: b}", "0x1"), ("{yes: a, true: b}", "true")):
        line = assert_one_line_error(run("profile", "check", str(write_profile(f"extends: sim\nloop: {text}\n"))))
        assert f"duplicate key '{key}'" in line, line


@pytest.mark.parametrize(("profile", "override"), [
    ("ur5e-emulated", "drivers.gripper.options.output=true"),   # tool output 1 instead of 0
    ("lab-example", "drivers.arm.options.node_ids=[true, 2, 3, 4, 5, 6]"),   # CAN node 1
])
def test_a_boolean_is_no_driver_count_either(profile: str, override: str) -> None:
    line = assert_one_line_error(run("profile", "check", profile, "--set", override))
    assert "expected a whole number, not a boolean" in line, line
