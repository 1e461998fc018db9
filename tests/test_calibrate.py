"""`ftgrasp calibrate` on the kinematic cell: the payload is identified within 1 % mass and 2 mm centre of mass,
and the written file, used by a profile, makes gravity compensation remove the weight in tilted poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp import spatial
from ftgrasp.cli import cli
from ftgrasp.control.move import PositionMove
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session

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
    assert abs(payload["mass_kg"] - 1.2) / 1.2 <= 0.01
    com_err = np.linalg.norm(np.array(payload["com_m"]) - [0.005, -0.003, 0.060])
    assert com_err <= 0.002
    assert payload["condition"] < 100

    # The payload file in a profile: gravity compensation keeps the processed wrench near zero while tilted 15°.
    profile = load_profile("sim", [*CELL, f"payload.file={tmp_path / 'payload.yaml'}",
                                   "filter.kind=none", "bias.samples=100"])  # a 4-sample bias would add 0.25 N
    assert profile.payload.mass == pytest.approx(payload["mass_kg"], rel=1e-5)
    with Session(profile, "check", out=tmp_path) as s:
        s.take_bias()
        r = spatial.log_so3(spatial.rpy(np.radians(15), np.radians(-10), 0.0))
        s.run(PositionMove.from_settings(profile.motions.move, profile.loop.period, (0, 0, 0), tuple(r)))
        residual = []
        s.run(Hold(60), on_sample=lambda w, f: residual.append(s.pipeline.tool.copy()))
    mean = np.mean(residual, axis=0)
    weight = 1.2 * 9.80665
    assert np.linalg.norm(mean[:3]) <= 0.02 * weight  # ≤ 2 % of the payload's weight
    # About the tool origin, 162.4 mm below the sensor: the lever of a force residual is tool length + c_z.
    assert np.linalg.norm(mean[3:]) <= 0.02 * weight * (0.1624 + 0.060)


def test_a_cone_wider_than_the_tilt_limit_is_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["calibrate", "--profile", "sim", "--out", str(tmp_path),
                                      "--set", "calibrate.cone=30 deg", "--set", "limits.tilt_cone=20 deg"])
    assert result.exit_code == 2
    assert "wider than limits.tilt_cone" in result.output
