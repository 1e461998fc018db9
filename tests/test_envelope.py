"""The plausibility envelope and the cross-checks between keys: refused at `ftgrasp profile check` (exit 2, one
line naming the key), before anything can move; widened only by name, with a warning.

Every bound below is written from its source (the PUMA 560's datasheet, the thesis's testbed numbers in
docs/thesis-numbers.md, physics), not from the code's tables; each case checks a value just outside and just
inside. Units: FTU = 5 oz-force = 1.3901 N (thesis §6.1.3); the tool is 162.4 mm long (App. A tool_length).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from ftgrasp.cli import cli
from ftgrasp.profile import ENVELOPE, load_profile

SHIPPED = sorted((Path(__file__).resolve().parent.parent / "profiles").glob("*.yaml"))


def check(*overrides: str, profile: str = "sim", command: str = "profile") -> Result:
    args = (["profile", "check", profile] if command == "profile"
            else ["check", "--profile", profile, "--seconds", "0.1"])
    for o in overrides:
        args += ["--set", o]
    return CliRunner().invoke(cli, args)


def assert_refused(result: Result, *keys: str) -> None:
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = result.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftgrasp: error:"), result.output
    assert len(lines[0]) <= 300, lines[0]
    for key in keys:
        assert key in lines[0], lines[0]


def assert_accepted(result: Result) -> None:
    assert result.exit_code == 0, result.output
    assert "ftgrasp: error" not in result.output


# (key, just outside, just inside, extra overrides the inside value needs to meet the cross-checks), on sim
# (thesis.yaml's values over the kinematic cell) unless a profile is named.
CASES: list[tuple[str, str, str, tuple[str, ...], str]] = [
    # 50 FTU (69.5 N, FOR_THRESHOLD) is reached in one period of the 3.6 mm/s approach (§6.5.1) into a 200 N/mm
    # contact (the twin's, thesis-numbers F) at 69.5 / (0.0036 · 2e5) = 97 ms: about 100 ms.
    ("loop.period", "105 ms", "95 ms", (), "sim"),
    # 10 ticks of 28 ms blind at 3.6 mm/s into 200 N/mm: 1 mm, 200 N (3 × FOR_THRESHOLD) unseen.
    ("loop.stale_ticks", "11", "10", (), "sim"),
    # 0.3 s blind at 3.6 mm/s into 200 N/mm: 216 N unseen.
    ("loop.stale_time", "310 ms", "290 ms", (), "sim"),
    ("loop.max_sample_age", "310 ms", "290 ms", (), "sim"),
    # PUMA 560 datasheet: largest tool speed about 0.5 m/s.
    ("limits.max_speed", "0.51 m/s", "0.49 m/s", (), "sim"),
    # 0.5 m/s at the tool frame 162.4 mm from the flange: 0.5 / 0.1624 = 3.08 rad/s.
    ("limits.max_angular_speed", "3.2 rad/s", "3.0 rad/s", (), "sim"),
    # Twice the testbed's worst contact, 500 % of 50 FTU (§6.5.2): 2 · 250 · 1.3901 N = 695 N.
    ("limits.max_force", "700 N", "690 N", (), "sim"),
    # 695 N at the 162.4 mm tool length: 112.9 N·m.
    ("limits.max_torque", "114 N*m", "112 N*m", (), "sim"),
    # PUMA 560 datasheet: reach about 0.86 m; a box reaching 0.5 m from the start leaves it.
    ("limits.workspace.x", "[-0.51 m, 0.05 m]", "[-0.49 m, 0.05 m]", (), "sim"),
    ("limits.workspace.y", "[-0.05 m, 0.51 m]", "[-0.05 m, 0.49 m]", (), "sim"),
    ("limits.workspace.z", "[-0.1 m, 0.51 m]", "[-0.1 m, 0.49 m]", (), "sim"),
    # Four times Table 3.1's largest tilt, ΔΘX 11.1° (§3.3): 44.4°.
    ("limits.tilt_cone", "44.6 deg", "44.2 deg", (), "sim"),
    # PUMA 560 datasheet: 2.5 kg rated payload; a mass is never negative.
    ("limits.max_payload", "2.6 kg", "2.4 kg", (), "sim"),
    ("limits.max_payload", "-0.1 kg", "0 kg", (), "sim"),
    ("payload.mass", "2.6 kg", "2.45 kg", ("limits.max_payload=2.5 kg",), "sim"),
    # ftgrasp's own (docs/envelope.md, F): 2.5 × the 1000 N and 100 N·m raw-range defaults.
    ("limits.sensor_force_range", "2600 N", "2400 N", (), "sim"),
    ("limits.sensor_torque_range", "260 N*m", "240 N*m", (), "sim"),
    # The testbed biased on one filtered reading, 4 samples (§6.4.3); 1000 samples are 28 s at 28 ms.
    ("bias.samples", "1001", "1000", (), "sim"),
    # 9 FTU = 12.5 N: the testbed's free-space noise moving at 18 mm/s (§6.5.1, Fig. 6-6).
    ("bias.max_force_spread", "9.1 FTU", "8.9 FTU", (), "sim"),
    # Two 1 FTU counts at the 162.4 mm tool length: 2 · 1.3901 N · 0.1624 m = 0.4515 N·m.
    ("bias.max_torque_spread", "0.46 N*m", "0.44 N*m", (), "sim"),
    # Physics: |g| at the Earth's surface lies between 9.764 m/s² (Nevado Huascarán) and 9.834 m/s² (Arctic).
    ("gravity.g", "[0, 0, -9.85]", "[0, 0, -9.83]", (), "sim"),
    ("gravity.g", "[0, 0, -9.75]", "[0, 0, -9.77]", (), "sim"),
    # ftgrasp's own (F): 50 mm/s, the default limits.max_speed (thesis-numbers' F table), about 3 × the
    # thesis's fastest approach, 18 mm/s (§6.5.1).
    ("motions.approach.speed", "51 mm/s", "49 mm/s", (), "sim"),
    ("motions.backdrive.speed", "51 mm/s", "49 mm/s", (), "sim"),
    ("motions.grasp.max_speed", "51 mm/s", "49 mm/s", (), "sim"),
    # Above the testbed's 9 FTU free-space noise (§6.5.1) ...
    ("motions.approach.force_threshold", "8.9 FTU", "9.1 FTU", (), "sim"),
    # ... below its worst contact, 250 FTU (500 % of 50 FTU, §6.5.2).
    ("motions.approach.force_threshold", "251 FTU", "249 FTU", (), "sim"),
    ("motions.approach.max_lateral_force", "8.9 FTU", "9.1 FTU", (), "sim"),
    ("motions.backdrive.max_lateral_force", "8.9 FTU", "9.1 FTU", (), "sim"),
    # App. A maxdist is 300 mm; the PUMA 560 reaches about 0.86 m (datasheet): at most 0.5 m.
    ("motions.approach.max_distance", "0.51 m", "0.49 m", ("limits.workspace.z=[-0.1 m, 0.5 m]",), "sim"),
    # 100 × App. A's POS_THRESHOLD, 0.01 mm.
    ("motions.approach.position_tolerance", "1.1 mm", "0.9 mm", (), "sim"),
    # ftgrasp's own (F): contact declared within 20 % of FOR_THRESHOLD at most.
    ("motions.approach.stall_fraction", "0.21", "0.19", (), "sim"),
    # The budget schedule (twin: sim keeps the thesis's law). Free speed at most limits.max_speed's 50 mm/s
    # default; the budget within the 695 N force bound (max_force raised to the bound to reach it).
    ("motions.approach.free_speed", "51 mm/s", "49 mm/s", (), "twin"),
    ("motions.approach.peak_force", "700 N", "690 N", ("limits.max_force=695 N",), "twin"),
    # ftgrasp's own (F): a fixture between a 10 N/mm spring and 100 kN/mm (the arm then the softer part).
    ("motions.approach.contact_stiffness", "9 kN/m", "11 kN/m", (), "twin"),
    ("motions.approach.contact_stiffness", "1.1e8 N/m", "0.9e8 N/m", (), "twin"),
    # ftgrasp's own (F): 0.01 mm/s crosses the lug's 19 mm band in half an hour.
    ("motions.approach.min_speed", "0.009 mm/s", "0.011 mm/s", (), "twin"),
    # ftgrasp's own (F): 1e5 N·s/m makes 5 kN at the 50 mm/s free-speed bound, a dashpot rather than a contact.
    ("motions.approach.contact_damping", "1.1e5", "0.9e5", (), "twin"),
    # As loop.max_sample_age (0.3 s: 3.6 mm/s for 0.3 s into 200 N/mm presses 216 N unseen); a 0.5 Hz servo.
    ("motions.approach.sensing_delay", "310 ms", "290 ms", (), "twin"),
    ("motions.approach.arm_lag", "310 ms", "290 ms", (), "twin"),
    ("motions.approach.run_on", "310 ms", "290 ms", (), "twin"),
    # Physics: 3 σ of Gaussian noise is crossed once in about 740 samples (two-sided 0.27 %), a false contact every
    # 20 s at 28 ms; fewer sigmas is a false contact each few seconds.
    ("motions.approach.rate_sigmas", "2.9", "3.1", (), "twin"),
    # One whole 1 FTU count (§6.1.3): the least a reading can rise.
    ("motions.approach.rate_floor", "1.3 N", "1.4 N", (), "twin"),
    # ftgrasp's own (F): 10 × the 3 s default.
    ("motions.hold.max_time", "31 s", "29 s", (), "twin"),
    # As motions.approach.force_threshold: above the 9 FTU noise (§6.5.1), below the 250 FTU worst contact (§6.5.2);
    # the upper one with limits.max_force raised to the envelope's 695 N (the hold may not pass half of it).
    ("motions.hold.force", "8.9 FTU", "9.1 FTU", (), "twin"),
    ("motions.hold.force", "251 FTU", "249 FTU", ("limits.max_force=695 N",), "twin"),
    # ftgrasp's own (F): 5 % of 50 FTU, 2.5 of the LORD sensor's 1 FTU counts (§6.1.3) each side.
    ("motions.hold.tolerance", "0.049", "0.051", (), "twin"),
    # At least one whole 1 FTU count of relief (the sensor reads whole FTU, §6.1.3) ...
    ("motions.backdrive.force_threshold", "-0.9 FTU", "-1.1 FTU", (), "sim"),
    # ... at most the worst contact, 250 FTU (§6.5.2), and less than the contact it relieves.
    ("motions.backdrive.force_threshold", "-251 FTU", "-249 FTU",
     ("motions.approach.force_threshold=249.5 FTU",), "sim"),
    # ftgrasp's own (F): 5 × the 10 mm defaults.
    ("motions.backdrive.max_distance", "51 mm", "49 mm", (), "sim"),
    ("motions.backdrive.back_off_distance", "51 mm", "49 mm", (), "sim"),
    # About Table 6.1's contact point C, 60 mm out, 0.2 rad/s moves the tool 12 mm/s, under the thesis's 18 mm/s.
    ("motions.level.angular_speed", "0.21 rad/s", "0.19 rad/s", (), "sim"),
    # One 1 FTU count at the 162.4 mm tool length: 1.3901 N · 0.1624 m = 0.2258 N·m.
    ("motions.level.torque_threshold", "0.22 N*m", "0.23 N*m", (), "sim"),
    # At FOR_THRESHOLD, 50 FTU = 69.5 N, a gain K steps 69.5·K per tick; the PUMA's 0.5 m/s allows 14 mm in 28 ms:
    # K ≤ 0.014 / 69.5 = 2.01e-4 m/N.
    ("motions.force_feedback.force_gain", "[2.1e-4, 0, 0]", "[1.9e-4, 0, 0]", (), "sim"),
    # At ROT_THRESHOLD, 1.766 N·m, a gain K turns 1.766·K per tick; 3.08 rad/s (0.5 m/s at 162.4 mm) allows
    # 0.086 rad in 28 ms: K ≤ 0.0488 rad/(N·m).
    ("motions.force_feedback.torque_gain", "[0.05, 0, 0]", "[0.048, 0, 0]", (), "sim"),
    # As force_feedback's; on the twin profile, which gives no contact stiffness to hold K·k·lag to.
    ("motions.grasp.force_gain", "[2.1e-4, 0, 0]", "[1.9e-4, 0, 0]", (), "twin"),
    ("motions.grasp.torque_gain", "[0.05, 0, 0]", "[0.048, 0, 0]", (), "twin"),
    # Physics: on the lug's 45° flanks Z moves 1 × each finger's X travel (§5.4); 2 is tan 63°.
    ("motions.grasp.follow", "2.1", "1.9", (), "sim"),
    # PUMA 560 datasheet: 0.5 m/s; and 0.5 m/s at 162.4 mm is 3.08 rad/s.
    ("motions.move.speed", "0.51 m/s", "0.49 m/s", ("limits.max_speed=0.5 m/s",), "sim"),
    ("motions.move.angular_speed", "3.2 rad/s", "3.0 rad/s", ("limits.max_angular_speed=3.05 rad/s",), "sim"),
    # ftgrasp's own (F): 1 g, 9.81 m/s².
    ("motions.move.acceleration", "10", "9.7", (), "sim"),  # a plain number: m/s² and rad/s²
    # 4 × the thesis's 5 cm approach point above the lug (§5.2); the release then backs off that far.
    ("strategy.approach_height", "21 cm", "19 cm", (), "sim"),
    # ftgrasp's own (F): 15 × thesis.yaml's 2 s stroke.
    ("strategy.gripper_timeout", "31 s", "29 s", (), "sim"),
    ("strategy.retries", "4", "3", (), "sim"),
    ("strategy.retry_shift", "9.5 mm", "9.3 mm", (), "sim"),
    ("strategy.retry_clearance", "51 mm", "49 mm", (), "sim"),
    # A tenth of Table 3.1's smallest tolerances: 0.25 in (6.35 mm) in Z, 6.3° about Y.
    *((f"strategy.tolerance_allowance.{a}", "0.64 mm", "0.63 mm", (), "sim") for a in ("dx", "dy", "dz")),
    *((f"strategy.tolerance_allowance.{a}", "0.64 deg", "0.62 deg", (), "sim") for a in ("rx", "ry", "rz")),
    # ftgrasp's own (F): 3 × App. A's 162.4 mm tool length; a sensor at the flange (App. A: 0); a payload's COM
    # and offsets within the tool's and the force ceiling's bounds (695 N, above).
    ("tool.flange_to_tool.xyz", "[0 m, 0 m, 0.51 m]", "[0 m, 0 m, 0.49 m]", (), "sim"),
    ("tool.flange_to_sensor.xyz", "[0 m, 0 m, 0.21 m]", "[0 m, 0 m, 0.19 m]", (), "sim"),
    ("payload.com", "[0 m, 0 m, 0.51 m]", "[0 m, 0 m, 0.49 m]", (), "sim"),
    ("payload.force_offset", "[0 N, 0 N, 700 N]", "[0 N, 0 N, 690 N]", (), "sim"),
    # The watchdog's own (F): multiples of its defaults, beyond which a check is off in all but name.
    ("watchdog.frozen_samples", "101", "99", (), "sim"),
    ("watchdog.frozen_travel", "11 mm", "9 mm", (), "sim"),
    ("watchdog.max_stamp_lead", "110 ms", "90 ms", (), "sim"),
    ("watchdog.max_following_error", "51 mm", "49 mm", (), "sim"),
    ("watchdog.max_following_angle", "10.5 deg", "9.5 deg", (), "sim"),
    ("watchdog.max_pose_jump", "21 mm", "19 mm", (), "sim"),
    ("watchdog.max_turn_jump", "5.5 deg", "4.5 deg", (), "sim"),
    ("watchdog.max_read_time", "1.1 s", "0.9 s", (), "sim"),
    ("watchdog.max_overrun_time", "2.1 s", "1.9 s", (), "sim"),
]


@pytest.mark.parametrize(("key", "outside", "inside", "extra", "profile"), CASES,
                         ids=[f"{c[0]}={c[1]}" for c in CASES])
def test_each_bound_refuses_just_outside_and_accepts_just_inside(
        key: str, outside: str, inside: str, extra: tuple[str, ...], profile: str) -> None:
    assert_refused(check(*extra, f"{key}={outside}", profile=profile), key, "envelope.widen")
    assert_accepted(check(*extra, f"{key}={inside}", profile=profile))


def test_every_envelope_key_is_tested() -> None:
    assert {b.key for b in ENVELOPE} == {c[0] for c in CASES}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_profiles_pass_unchanged(path: Path) -> None:
    result = CliRunner().invoke(cli, ["profile", "check", str(path)])
    assert_accepted(result)
    assert "warning" not in result.output


@pytest.mark.parametrize(("override", "message"), [
    # The values the envelope exists for: each passed `profile check` before it.
    ("limits.max_speed=20 m/s", "limits.max_speed"),
    ("limits.max_force=1e9", "limits.max_force"),
    ("limits.tilt_cone=180 deg", "limits.tilt_cone"),
    ("limits.workspace.x=[-1000, 1000]", "limits.workspace.x"),
    ("limits.max_payload=-3", "limits.max_payload"),
    ("loop.max_sample_age=1 h", "loop.max_sample_age"),
    ("loop.stale_ticks=100000", "loop.stale_ticks"),
    ("motions.force_feedback.force_gain=[2 mm/N, 0, 0]", "motions.force_feedback.force_gain"),
    ("gravity.g=[0, 0, -98]", "gravity.g"),
])
def test_the_dangerous_values_are_refused(override: str, message: str) -> None:
    assert_refused(check(override), message)


# --- widening --------------------------------------------------------------------------------------------
def test_widening_names_the_key_and_warns_on_both_checks() -> None:
    # 0.8 m/s is above the PUMA 560's 0.5 m/s tool speed (datasheet): refused unless widened by name.
    widen = ("envelope.widen=[limits.max_speed]", "limits.max_speed=0.8 m/s")
    assert_refused(check(widen[1]), "limits.max_speed")
    result = check(*widen)
    assert result.exit_code == 0, result.output
    warning = [line for line in result.output.splitlines() if line.startswith("ftgrasp: warning:")]
    assert len(warning) == 1 and "limits.max_speed" in warning[0] and "envelope.widen" in warning[0]
    result = check(*widen, command="check")  # `ftgrasp check` opens the sim cell: moving nothing
    assert "ftgrasp: warning:" in result.output and "limits.max_speed" in result.output, result.output


def test_widening_one_key_widens_only_that_key() -> None:
    # 700 N is above 2 × 250 FTU = 695 N (§6.5.2), 0.8 m/s above the PUMA's 0.5 m/s.
    result = check("envelope.widen=[limits.max_speed]", "limits.max_speed=0.8 m/s", "limits.max_force=700 N")
    assert_refused(result, "limits.max_force")


def test_widening_an_unknown_key_is_refused_with_a_hint() -> None:
    assert_refused(check("envelope.widen=[limits.max_sped]"), "envelope.widen", "limits.max_speed")


def test_widening_keeps_the_cross_checks_and_the_hard_constraints() -> None:
    # Widened, a speed still may not exceed limits.max_speed; a negative speed means nothing whatever the lab.
    assert_refused(check("envelope.widen=[motions.approach.speed]", "motions.approach.speed=0.1 m/s"),
                   "motions.approach.speed", "limits.max_speed")
    assert_refused(check("envelope.widen=[limits.max_speed]", "limits.max_speed=-1 m/s"), "limits.max_speed")


def test_a_widened_value_inside_the_envelope_still_warns() -> None:
    result = check("envelope.widen=[limits.max_speed]")
    assert result.exit_code == 0 and "ftgrasp: warning:" in result.output and "inside" in result.output


def test_the_widening_is_kept_in_the_resolved_profile() -> None:
    p = load_profile("sim", ["envelope.widen=[limits.max_speed]", "limits.max_speed=0.8 m/s"])
    assert p.envelope.widen == ["limits.max_speed"] and p.limits.max_speed == pytest.approx(0.8)
    assert p.widened() and "limits.max_speed" in p.widened()[0]


# --- cross-checks between keys -----------------------------------------------------------------------------
@pytest.mark.parametrize(("overrides", "keys"), [
    # A step beyond speed × period is a fault on the motion's first tick.
    (("limits.max_speed=20 mm/s", "motions.approach.speed=30 mm/s"),
     ("motions.approach.speed", "limits.max_speed")),
    (("limits.max_speed=20 mm/s", "motions.backdrive.speed=30 mm/s"),
     ("motions.backdrive.speed", "limits.max_speed")),
    (("limits.max_speed=10 mm/s",), ("motions.move.speed", "limits.max_speed")),
    (("limits.max_angular_speed=0.09 rad/s", "motions.level.angular_speed=0.1 rad/s"),
     ("motions.level.angular_speed", "limits.max_angular_speed")),
    (("limits.max_angular_speed=0.1 rad/s",), ("motions.move.angular_speed", "limits.max_angular_speed")),
    # A threshold at or above its ceiling: the ceiling faults first.
    (("limits.max_force=60 N",), ("motions.approach.force_threshold", "limits.max_force")),
    (("limits.max_torque=1.5 N*m",), ("motions.level.torque_threshold", "limits.max_torque")),
    # Relief to more force than the contact it starts from; the flush stage's hold force above its back-off.
    (("motions.backdrive.force_threshold=-60 FTU",),
     ("motions.backdrive.force_threshold", "motions.approach.force_threshold")),
    (("motions.level.min_force=40 N",), ("motions.level.min_force", "motions.approach.force_threshold")),
    # A turn the tilt cone stops first.
    (("motions.level.max_angle=0.4 rad",), ("motions.level.max_angle", "limits.tilt_cone")),
    (("calibrate.cone=30 deg", "limits.tilt_cone=20 deg", "motions.level.max_angle=15 deg"),
     ("calibrate.cone", "wider than limits.tilt_cone")),
    # A box that does not hold the start.
    (("limits.workspace.x=[0.01 m, 0.05 m]",), ("limits.workspace.x", "start")),
    # Thesis §3.2: the PUMA carries 5 lb with gripper and ORU (thesis.yaml's max_payload).
    (("payload.mass=2.4 kg",), ("payload.mass", "limits.max_payload")),
    # Nyquist: a first-order low-pass at or above 0.5 / 28 ms = 17.9 Hz filters nothing the loop can see.
    (("filter.kind=lowpass", "filter.cutoff=20 Hz"), ("filter.cutoff", "Nyquist")),
    (("strategy.opening_window=[50 mm, 47 mm]",), ("strategy.opening_window",)),
    # K·k·lag < 1: the sim cell's 20 N/mm spring, two ticks late, 3e-5 m/N: 3e-5 · 2e4 · 2 = 1.2.
    (("motions.grasp.force_gain=[3e-5, 3e-5, 3e-5]",), ("motions.grasp.force_gain", "drivers.ft.options.stiffness")),
    # The budget approach (sim.yaml keeps the thesis's law; these switch it on): its free speed a step past the
    # per-tick limit, a budget no contact declared at the threshold can keep, its slowest speed above its fastest.
    (("motions.approach.schedule=budget", "motions.approach.free_speed=60 mm/s",
      "envelope.widen=[motions.approach.free_speed]"), ("motions.approach.free_speed", "limits.max_speed")),
    (("motions.approach.schedule=budget", "motions.approach.peak_force=60 N"),
     ("motions.approach.peak_force", "motions.approach.force_threshold")),
    (("motions.approach.schedule=budget", "motions.approach.min_speed=4 mm/s"),
     ("motions.approach.min_speed", "motions.approach.speed")),
    # A hold force above half the ceiling, or under twice the least force a contact point needs.
    (("motions.hold.force=250 N",), ("motions.hold.force", "limits.max_force")),
    (("motions.hold.force=15 N", "motions.level.min_force=10 N"), ("held force", "motions.level.min_force")),
    # The part beyond the approach's reach: 50 mm + Table 3.1's 6.35 mm past a 40 mm max_distance.
    (("motions.approach.max_distance=40 mm",), ("motions.approach.max_distance", "strategy.approach_height")),
])
def test_cross_checks_are_refused_at_load(overrides: tuple[str, ...], keys: tuple[str, ...]) -> None:
    assert_refused(check(*overrides), *keys)


def test_a_guarded_approach_onto_a_stiff_surface_is_no_loop_to_refuse() -> None:
    # It overshoots (3.6 mm/s · 28 ms · 2 ticks · 200 N/mm = 40 N past a 10 FTU threshold) but stops: the force
    # ceiling bounds it at run time. A cell that never closes on the surface may also skip the closing loop's check.
    assert_accepted(check("motions.approach.force_threshold=10 FTU", "drivers.ft.options.stiffness=200 N/mm",
                          "envelope.widen=[motions.grasp.force_gain]"))


def test_the_stability_bound_accepts_a_gain_just_under_it() -> None:
    # 2e-5 m/N on the sim cell's 20 N/mm spring, two ticks late: 2e-5 · 2e4 · 2 = 0.8 < 1.
    assert_accepted(check("motions.grasp.force_gain=[2e-5, 2e-5, 2e-5]"))


def test_a_cross_check_is_refused_by_every_command_before_anything_opens(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path),
                                      "--set", "limits.max_speed=20 mm/s", "--set", "motions.approach.speed=30 mm/s"])
    assert_refused(result, "motions.approach.speed")
    assert not any(tmp_path.iterdir())  # no session folder: nothing was opened


def test_bias_samples_beyond_any_buffer_are_refused() -> None:
    # 10¹² readings of six doubles would be 48 TB: refused whatever the envelope says.
    assert_refused(check("envelope.widen=[bias.samples]", "bias.samples=1000000000000"), "bias.samples")


@pytest.mark.parametrize(("override", "key"), [
    # What a value can mean, widened or not: each of these reached the control tick as an exception before.
    ("motions.level.samples=2", "motions.level.samples"),           # the first two held samples are dropped
    ("tool.surface={shape: sphere, radius: 0}", "tool.surface"),   # a sphere of no radius is no surface
    ("tool.surface={shape: cylinder, radius: 5 mm, axis: [0, 0, 0]}", "tool.surface"),
    ("motions.backdrive.force_threshold=0 N", "motions.backdrive.force_threshold"),  # relief to 0 N never ends
    ("motions.approach.stall_fraction=1", "motions.approach.stall_fraction"),        # contact at 0 N
    ("motions.grasp.force_gain=[-1e-6, 0, 0]", "motions.grasp.force_gain"),          # pushes into the force
    ("bias.max_force_spread=0 N", "bias.max_force_spread"),       # no real sensor is that still
    ("calibrate.settle=1 h", "calibrate.settle"),
    ("motions.approach.max_ticks=10000000", "motions.approach.max_ticks"),
])
def test_hard_constraints_are_refused_even_when_widened(override: str, key: str) -> None:
    widen = f"envelope.widen=[{key}]" if key in {b.key for b in ENVELOPE} else "envelope.widen=[]"
    assert_refused(check(widen, override), key)


def test_a_moving_command_warns_of_a_widened_key(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path), "--json",
                                      "--set", "envelope.widen=[limits.max_speed]",
                                      "--set", "motions.approach.max_ticks=3"])
    assert result.exit_code in (0, 1), result.output
    assert "ftgrasp: warning:" in result.stderr and "limits.max_speed" in result.stderr


def test_the_sim_clock_without_a_simulated_driver_is_refused_at_check() -> None:
    # The sim clock advances a simulated world; lab-example's drivers are real devices (nothing is opened here).
    assert_refused(check("loop.clock=sim", profile="lab-example"), "loop.clock")
