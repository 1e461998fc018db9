"""Levelling on the twin's block (thesis 5.3, 6.5.4): contact point from static samples, relieve, turn about the
point until the far side is down (each axis on its own threshold), settle flush — the residual tilt against the
true block top (`residual_tilt_deg`, through the CLI's summary) for corners, a pure X tilt (a long edge lands), a
pure Y tilt (a short edge) and a level block; and the settle stage's law on synthetic wrenches."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from drivers.twin.puma_urdf import PLATE_SIZE
from ftgrasp.cli import cli
from ftgrasp.control.base import Finished, Step, Tick
from ftgrasp.control.rotational import FlushAccommodation

# The plate's corner in S (mm): half its length in x, half its width in y (160 × 60 mm: 80, 30).
HALF_X, HALF_Y = 500.0 * PLATE_SIZE[0], 500.0 * PLATE_SIZE[1]
TURNED = ["approach", "identify", "relieve", "turn", "level"]
#: the thesis's worst contact-point error on the testbed, mm (§6.5.3, Table 6.1)
THESIS_WORST_MM = 2.05


def flush_tilt_deg(data: dict) -> float:
    """The largest tilt at which the plate still rests on all four corners, whatever the axis: the block's face
    contact is four corner springs of k/4 (drivers/twin/scenes.py), k = the scene's contact stiffness, so the
    pressing force F_n compresses them F_n/k on average, and a tilt θ lifts a corner by at most r·sin θ relative
    to that, r the plate's half-diagonal."""
    k = data["ground_truth"]["contact_stiffness"]  # N/m
    f_n = _steps(data)["level"]["evidence"]["normal_force"]  # N, at the end of the settle stage
    r = 0.5 * math.hypot(PLATE_SIZE[0], PLATE_SIZE[1])  # m
    return math.degrees(math.asin(f_n / k / r))


def _level(tmp_path: Path, rx: float, ry: float, *extra: str) -> dict:
    args = ["level", "--out", str(tmp_path), "--json", "--set", "drivers.ft.options.scene.name=block",
            "--set", f"drivers.ft.options.scene.error.rx={rx} deg",
            "--set", f"drivers.ft.options.scene.error.ry={ry} deg"]
    for s in extra:
        args += ["--set", s]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    data: dict = json.loads(result.output)
    assert data["ok"], data["steps"]
    data["steps"] = [s for s in data["steps"] if s["step"] != "open"]  # the CLI opens the fingers first
    return data


def _steps(data: dict) -> dict:
    return {s["step"]: s for s in data["steps"]}


@pytest.mark.parametrize(("rx", "ry", "corner"), [(3.0, 2.0, (-HALF_X, -HALF_Y)), (-8.9, -5.0, (HALF_X, HALF_Y))])
def test_a_tilted_block_is_levelled_about_the_corner_that_touched(tmp_path: Path, rx: float, ry: float,
                                                                   corner: tuple[float, float]) -> None:
    data = _level(tmp_path, rx, ry)
    steps = _steps(data)
    assert [s["step"] for s in data["steps"]] == TURNED
    assert steps["identify"]["reason"] == "point contact"
    point = steps["identify"]["evidence"]["point_mm"]
    # The plate (`PLATE_SIZE`) first touches at a corner; the estimate lands within the thesis's worst error.
    assert math.hypot(point[0] - corner[0], point[1] - corner[1]) < THESIS_WORST_MM, point
    assert steps["turn"]["reason"] == "level" and steps["level"]["reason"] == "level"
    # from up to 80 % of Table 3.1's rotation bounds to flush: resting on all four corners
    assert data["residual_tilt_deg"] <= flush_tilt_deg(data)


@pytest.mark.parametrize(("rx", "ry", "edge"), [
    (8.9, 0.0, (None, -HALF_Y)),     # pure X tilt: the long edge y = −30 mm lands along its whole length
    (0.0, -5.0, (HALF_X, None)),     # pure Y tilt: the short edge x = +80 mm
    (0.21, 4.5, (-HALF_X, None)),    # a short edge with a slight cross tilt: both its corners press
])
def test_an_edge_contact_is_levelled_flush(tmp_path: Path, rx: float, ry: float,
                                           edge: tuple[float | None, float | None]) -> None:
    # An edge's centre of pressure lies near its middle, so the turn is almost about the edge itself and
    # the other tilt is left for the settle stage (the first stage alone left these at up to 0.6°).
    data = _level(tmp_path, rx, ry)
    steps = _steps(data)
    assert [s["step"] for s in data["steps"]] == TURNED
    evidence = steps["identify"]["evidence"]
    point = evidence["point_mm"]
    # A line gives its centre of pressure (5.3.1), which the thesis's point-contact figure does not cover: across
    # the edge the estimate is within 3 of its own standard errors (std_mm is the RMS radial one, over 2 axes).
    for got, want in zip(point[:2], edge, strict=True):
        assert want is None or abs(got - want) < 3 * evidence["std_mm"] / math.sqrt(2), evidence
    assert steps["level"]["reason"] == "level"
    assert data["residual_tilt_deg"] <= flush_tilt_deg(data)


@pytest.mark.parametrize("seed", [None, 5])
def test_a_level_block_needs_no_turn_and_stays_flush(tmp_path: Path, seed: int | None) -> None:
    # Seed 5 used to be taken for a point 1.2 mm off the centre and turned about, tilting the flush tool 1.25°.
    data = _level(tmp_path, 0.0, 0.0, *([f"drivers.ft.options.seed={seed}"] if seed is not None else []))
    assert [s["step"] for s in data["steps"]] == ["approach", "identify", "relieve", "level"]
    assert _steps(data)["identify"]["reason"].endswith("no turn needed")
    assert data["residual_tilt_deg"] < flush_tilt_deg(data)


# --- the settle stage's law (FlushAccommodation) on synthetic wrenches -----------------------------------------
# Inputs after the profiles: ΔR = 1 deg/s × 28 ms (twin.yaml), ROT_THRESHOLD (the schema's 1.766 N·m), the band
# T_thr/16 (LevelSettings.flush_band), 10 ticks (flush_window), |BACK_THRESHOLD| = 8 FTU, the approach's gain
# 3.6 mm/s × 28 ms / 50 FTU = 1.45e-6 m/N, for_drive's 0.1 mm, LevelSettings.min_force.
DR, T_THR, BAND, N, F_HOLD, K_F, DP, F_MIN = 4.9e-4, 1.766, 0.11, 10, 11.12, 1.45e-6, 1.0e-4, 5.0


def _flush(**kw: object) -> FlushAccommodation:
    args: dict[str, object] = {"increment": DR, "torque_threshold": T_THR, "band": BAND, "settle_ticks": N,
                               "hold_force": F_HOLD, "force_gain": K_F, "force_increment": DP,
                               "min_force": F_MIN, "max_angle": 0.1, "max_ticks": 5000}
    args.update(kw)
    return FlushAccommodation(**args)  # type: ignore[arg-type]


def _tick(i: int, f: tuple[float, float, float], t: tuple[float, float, float], r: object = None) -> Tick:
    return Tick(i, 0.028, np.array([*f, *t], dtype=float), np.zeros(3),
                np.zeros(3) if r is None else np.asarray(r, dtype=float))


def test_flush_law_turns_toward_the_lighter_side_and_keeps_the_contact() -> None:
    m = _flush()
    out = m.step(_tick(0, (0.0, 0.0, -F_HOLD), (-0.3, 0.2, 0.05)))
    assert isinstance(out, Step)
    # y > 0 side pressing harder (t_x < 0): turn negative about X, which lifts it; K = ΔR / T_thr
    assert np.allclose(out.dr, [DR / T_THR * -0.3, DR / T_THR * 0.2, 0.0], rtol=0, atol=1e-18)
    assert np.allclose(out.dp, 0.0, atol=1e-18)                     # at the held force: no translation
    out = m.step(_tick(1, (0.0, 0.0, -2.0), (5.0, -5.0, 0.0)))
    assert isinstance(out, Step)
    assert np.array_equal(out.dr, [DR, -DR, 0.0])                   # capped at ΔR per tick
    assert math.isclose(out.dp[2], K_F * (F_HOLD - 2.0))            # too light: press along +Z
    out = _flush(force_gain=1e-4).step(_tick(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert isinstance(out, Step) and out.dp[2] == DP                # no contact: at most ΔP per tick
    # one-sided: between the held and the largest force Z stays put; beyond the largest it backs off
    m = _flush(max_force=69.5)
    out = m.step(_tick(0, (0.0, 0.0, -40.0), (0.0, 0.0, 0.0)))
    assert isinstance(out, Step) and out.dp[2] == 0.0
    out = m.step(_tick(1, (0.0, 0.0, -100.0), (0.0, 0.0, 0.0)))
    assert isinstance(out, Step) and math.isclose(out.dp[2], K_F * (69.5 - 100.0))


def test_flush_ends_when_the_mean_torque_is_in_the_band_with_contact() -> None:
    m = _flush()
    alternating = [(0.2, -0.15, 0.0), (-0.1, 0.19, 0.0)]            # each beyond the band, the mean within it
    outs = [m.step(_tick(i, (0.0, 0.0, -F_HOLD), alternating[i % 2])) for i in range(N)]
    assert all(isinstance(o, Step) for o in outs[:-1])
    fin = outs[-1]
    assert isinstance(fin, Finished) and fin.reason == "level" and fin.ok and fin.data["ticks"] == N - 1
    # the same torques with the contact lost for a tick: not flush, whatever the torque says
    m = _flush()
    outs = [m.step(_tick(i, (0.0, 0.0, -F_HOLD if i != 4 else -1.0), (0.0, 0.0, 0.0))) for i in range(N + 5)]
    first = next(i for i, o in enumerate(outs) if isinstance(o, Finished))
    assert first == 4 + N


def test_flush_closed_loop_settles_a_tilted_face_and_gives_up_at_max_angle() -> None:
    # A face on springs: torque about its centre −K_c·(r − r_flush), K_c = the twin's plate about X: four corner
    # springs of k/4 at ±30 mm, k = 200 N/mm (scene.stiffness), k·(0.03 m)² = 180 N·m/rad
    k_c, flush = 2e5 * (HALF_Y * 1e-3) ** 2, np.array([-0.008, 0.004, 0.0])
    m = _flush()
    r = np.zeros(3)
    for i in range(5000):
        t = -k_c * (r - flush)
        out = m.step(_tick(i, (0.0, 0.0, -F_HOLD), (float(t[0]), float(t[1]), 0.0), r))
        if isinstance(out, Finished):
            break
        r = r + out.dr
    assert isinstance(out, Finished) and out.reason == "level"
    assert np.all(np.abs(r - flush)[:2] <= BAND / k_c)
    # a torque that never balances (the pressing side cannot lift): the angle budget ends it
    m = _flush(max_angle=0.01)
    r = np.zeros(3)
    for i in range(5000):
        out = m.step(_tick(i, (0.0, 0.0, -F_HOLD), (-1.0, 0.0, 0.0), r))
        if isinstance(out, Finished):
            break
        r = r + out.dr
    assert isinstance(out, Finished) and out.reason == "max angle" and not out.ok


def test_flush_validation() -> None:
    with pytest.raises(ValueError):
        _flush(settle_ticks=0)
    with pytest.raises(ValueError):
        _flush(band=0.0)
    with pytest.raises(ValueError):
        _flush(flush_torque=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        _flush(direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        _flush(max_force=F_HOLD / 2)
