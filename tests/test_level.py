"""Levelling on the twin's block (thesis 5.3, 6.5.4): contact point from static samples, relieve, rotate about
the point until flush — the residual tilt against the true block top, per axis stopping on its own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from drivers.twin.puma_urdf import PLATE_SIZE
from ftgrasp.cli import cli

# The plate's corner in S (mm): half its length in x, half its width in y (160 × 60 mm: 80, 30).
HALF_X, HALF_Y = 500.0 * PLATE_SIZE[0], 500.0 * PLATE_SIZE[1]


def _level(tmp_path: Path, rx: float, ry: float) -> dict:
    result = CliRunner().invoke(cli, ["level", "--out", str(tmp_path), "--json",
                                      "--set", f"twin.error.rx={rx} deg", "--set", f"twin.error.ry={ry} deg"])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


@pytest.mark.parametrize(("rx", "ry", "corner"), [(3.0, 2.0, (-HALF_X, -HALF_Y)), (-8.9, -5.0, (HALF_X, HALF_Y))])
def test_a_tilted_block_is_levelled_about_the_corner_that_touched(tmp_path: Path, rx: float, ry: float,
                                                                   corner: tuple[float, float]) -> None:
    data = _level(tmp_path, rx, ry)
    steps = {s["step"]: s for s in data["steps"]}
    assert [s["step"] for s in data["steps"]] == ["approach", "identify", "relieve", "level"]
    point = steps["identify"]["evidence"]["point_mm"]
    # The plate (`PLATE_SIZE`) first touches at a corner; the estimate lands within 2 mm of it.
    assert abs(point[0] - corner[0]) < 2.0 and abs(point[1] - corner[1]) < 2.0, point
    assert data["residual_tilt_deg"] <= 0.2  # from up to 80 % of Table 3.1's rotation bounds
    assert steps["level"]["reason"] == "level"


def test_a_level_block_is_a_plane_contact_already_flush(tmp_path: Path) -> None:
    data = _level(tmp_path, 0.0, 0.0)
    assert [(s["step"], s["reason"]) for s in data["steps"]][-1] == ("level", "already flush")
    assert data["residual_tilt_deg"] < 0.05
