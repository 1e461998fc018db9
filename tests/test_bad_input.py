"""Bad input found in review: each gets a one-line error before anything moves, or a recorded safe stop."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.errors import Interrupted, ProfileError
from ftgrasp.profile import load_profile
from ftgrasp.session import Session


@pytest.mark.parametrize(("override", "message"), [
    ("motions.backdrive.speed=0", "motions.backdrive.speed"),
    ("motions.backdrive.force_threshold=5 N", "motions.backdrive.force_threshold"),
    ("motions.approach.direction=[0, 0, 0]", "must not be zero"),
    ("motions.approach.speed=0", "motions.approach.speed"),
    ("limits.max_speed=-1", "limits.max_speed"),
    ("loop.spin=30 ms", "must not exceed loop.period"),        # sim's period: the thesis's 28 ms (§6.1.1)
    ("filter.cutoff=0", "filter.cutoff"),
    ("calibrate.cone=0 deg", "calibrate.cone"),                  # the cone must be > 0 ...
    ("calibrate.cone=100 deg", "calibrate.cone"),                # ... and at most 90° (CalibrateSettings.cone)
])
def test_refused_at_load_with_the_key(override: str, message: str) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--set", override])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output


def test_a_profile_that_is_not_text(tmp_path: Path) -> None:
    bad = tmp_path / "bin.yaml"
    bad.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ProfileError, match="not UTF-8 text"):
        load_profile(str(bad))


def test_check_with_an_unknown_driver_is_a_usage_error() -> None:
    result = CliRunner().invoke(cli, ["check", "--profile", "sim", "--set", "drivers.ft.driver=nope"])
    assert result.exit_code == 2 and "unknown driver 'nope'" in result.output
    assert CliRunner().invoke(cli, ["check", "--profile", "sim", "--seconds", "0"]).exit_code == 2


def test_a_nan_fault_writes_standard_json(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path), "--json",
                                      "--set", "drivers.ft.options.ft_nan_after=1.0"])
    assert result.exit_code == 1
    data = json.loads(result.output, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))
    assert data["fault"]["evidence"]["wrench"] == [None] * 6
    folder = Path(data["folder"])
    json.loads((folder / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    for line in (folder / "events.jsonl").read_text().splitlines():
        json.loads(line, parse_constant=lambda c: pytest.fail(c))


def test_ctrl_c_between_motions_is_a_recorded_fault(tmp_path: Path) -> None:
    s = Session(load_profile("sim"), "approach", out=tmp_path)
    with pytest.raises(Interrupted), s:
        s.take_bias()
        raise KeyboardInterrupt
    summary = json.loads((s.folder / "summary.json").read_text())
    assert summary["fault"]["type"] == "Interrupted"
    assert all(d.state.value == "closed" for d in s.drivers)
