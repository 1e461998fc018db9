"""`ftgrasp calibrate` on the kinematic cell: the payload is identified within 1 % mass (the target of the default
6 poses × 150 samples, `CalibrateSettings.samples`) and its centre of mass within its standard errors, and the
written file, used by a profile, makes gravity compensation remove the weight in tilted poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp import spatial
from ftgrasp.cli import cli
from ftgrasp.control.move import PositionMove
from ftgrasp.profile import CalibrateSettings, load_profile
from ftgrasp.sensing.gravity import generate_poses
from ftgrasp.session import Hold, Session
from tests.test_gravity import scaled_condition

CELL = ["drivers.ft.options.payload_mass=1.2 kg", "drivers.ft.options.payload_com=[5 mm, -3 mm, 60 mm]",
        "drivers.ft.options.noise_force=0.5 N", "drivers.ft.options.noise_torque=0.02 N*m",
        "drivers.ft.options.seed=3"]


def test_calibrate_identifies_the_payload(tmp_path: Path) -> None:
    args = ["calibrate", "--profile", "sim", "--out", str(tmp_path), "-o", str(tmp_path / "payload.yaml"), "--json"]
    for o in CELL:
        args += ["--set", o]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)["payload"]
    mass_err = abs(payload["mass_kg"] - 1.2)
    assert mass_err / 1.2 <= 0.01
    # each axis within 3.29 of its standard errors (the normal distribution's two-sided 99.9 % point)
    com_err = np.abs(np.array(payload["com_m"]) - [0.005, -0.003, 0.060])
    com_bound = 3.29 * np.array(payload["com_std_m"])
    assert np.all(com_err <= com_bound)
    # the column-scaled regressor of the default poses: 6 in a 0.34 rad cone about the sim's start, tool Z down
    calib = CalibrateSettings()
    poses = generate_poses(calib.poses, calib.cone, spatial.rot_x(np.pi))
    assert payload["condition"] == pytest.approx(scaled_condition(poses), rel=1e-9)

    # The payload file in a profile: gravity compensation removes the weight's change while tilted 15°/−10°. A
    # noise-free sensor here, so that what is left is the identification's error alone.
    profile = load_profile("sim", [*CELL, f"payload.file={tmp_path / 'payload.yaml'}", "filter.kind=none",
                                   "drivers.ft.options.noise_force=0", "drivers.ft.options.noise_torque=0"])
    assert profile.payload.mass == pytest.approx(payload["mass_kg"], rel=1e-5)  # the file's 6 digits
    tilt = spatial.rpy(np.radians(15), np.radians(-10), 0.0)
    with Session(profile, "check", out=tmp_path) as s:
        s.take_bias()
        r = spatial.log_so3(tilt)
        s.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (0, 0, 0), tuple(r)))
        residual = []
        s.run(Hold(60), on_sample=lambda w, f: residual.append(s.pipeline.tool.copy()))
    mean = np.mean(residual, axis=0)
    # After the bias, compensation subtracts the weight's change m·Δu, Δu = R_tᵀg − R_bᵀg, |Δu| = 2g·sin(θ/2)
    # for a turn θ; an error Δm leaves Δm·Δu, at most 1 % of m·|Δu|.
    du = 2 * 9.80665 * np.sin(spatial.rotation_angle(tilt) / 2)
    assert np.linalg.norm(mean[:3]) <= 0.01 * 1.2 * du
    # The moment error is Δ(m·c) × Δu with Δ(m·c) = Δm·ĉ + m·Δc, and about the tool origin, 162.4 mm (App. A
    # tool_length) below the sensor, the force error's moment too.
    com_fit = np.array(payload["com_m"])
    lever = 0.01 * 1.2 * (np.linalg.norm(com_fit) + 0.1624) + 1.2 * np.linalg.norm(com_bound)
    assert np.linalg.norm(mean[3:]) <= lever * du


def test_a_cone_wider_than_the_tilt_limit_is_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["calibrate", "--profile", "sim", "--out", str(tmp_path),
                                      "--set", "calibrate.cone=30 deg", "--set", "limits.tilt_cone=20 deg"])
    assert result.exit_code == 2
    assert "wider than limits.tilt_cone" in result.output


def test_a_lift_beyond_the_workspace_is_refused_before_anything_moves(tmp_path: Path) -> None:
    """The kinematic cell's workspace reaches 100 mm from the start (profiles/sim.yaml, limits.workspace.z) and
    the lift backs off that way: 600 mm is refused before the arm moves (it drove 100 mm and faulted at the
    box's face); a negative lift, which meant none, is refused too."""
    from click.testing import CliRunner

    from ftgrasp.cli import cli

    far = CliRunner().invoke(cli, ["calibrate", "-p", "sim", "--set", "calibrate.lift=0.6 m", "--out", str(tmp_path),
                                   "--json"])
    assert far.exit_code == 2 and "calibrate.lift 600 mm: the target is outside limits.workspace" in far.output
    negative = CliRunner().invoke(cli, ["calibrate", "-p", "sim", "--set", "calibrate.lift=-5 mm"])
    assert negative.exit_code == 2 and "calibrate.lift" in negative.output
