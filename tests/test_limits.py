"""Safety limits: ceilings, step per tick, workspace box and tilt cone, each with its measured evidence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftgrasp import spatial
from ftgrasp.control.limits import SafetyLimits
from ftgrasp.errors import SafetyFault
from ftgrasp.profile import LimitSettings

PERIOD = 0.028  # s, the testbed's control period (thesis §6.1.1)
START = spatial.transform(spatial.rot_x(math.pi), [0.5, 0.0, 0.3])  # tool Z pointing down


def limits(**kw: object) -> SafetyLimits:
    return SafetyLimits(LimitSettings(**kw), PERIOD, START)  # type: ignore[arg-type]


def moved(dp_tool: tuple[float, float, float], r_tool: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    return START @ spatial.delta_exact(np.array(dp_tool), np.array(r_tool))


def test_force_and_torque_ceilings() -> None:
    lim = limits(max_force="300 N", max_torque="20 N*m")
    lim.check_wrench(np.array([0.0, 0.0, -299.0, 0.0, 0.0, 0.0]))
    with pytest.raises(SafetyFault) as f:
        lim.check_wrench(np.array([0.0, 200.0, -250.0, 0.0, 0.0, 0.0]))
    assert f.value.evidence["force_N"] == pytest.approx(math.hypot(200, 250))
    with pytest.raises(SafetyFault, match=r"torque 21\.00 N\*m exceeds"):
        lim.check_wrench(np.array([0.0, 0.0, 0.0, 21.0, 0.0, 0.0]))


def test_step_per_tick_is_speed_times_period() -> None:
    lim = limits(max_speed="50 mm/s")
    step = 0.05 * PERIOD  # 1.4 mm
    lim.check_setpoint(moved((0.0, 0.0, step)), START)
    with pytest.raises(SafetyFault) as f:
        lim.check_setpoint(moved((0.0, 0.0, step * 1.001)), START)
    assert f.value.evidence["limit_m"] == pytest.approx(step, rel=1e-6)
    assert f"{step * 1.001 * 1e3:.3f} mm in one tick" in str(f.value)  # 1.4014 mm


def test_rotation_per_tick() -> None:
    lim = limits(max_angular_speed="20 deg/s")
    turn = math.radians(20) * PERIOD
    lim.check_setpoint(moved((0, 0, 0), (0.0, 0.0, turn * 0.999)), START)
    with pytest.raises(SafetyFault, match="rotation"):
        lim.check_setpoint(moved((0, 0, 0), (turn * 1.01, 0.0, 0.0)), START)


def test_workspace_box_in_the_start_tool_frame() -> None:
    lim = limits(workspace={"x": ["-5 mm", "5 mm"], "y": ["-5 mm", "5 mm"], "z": ["-1 mm", "50 mm"]},
                 max_speed="10 m/s")
    # +Z of the tool is down in the base frame: 49 mm along tool Z is inside.
    inside = moved((0.0, 0.0, 0.049))
    lim.check_setpoint(inside, inside)
    assert inside[2, 3] == pytest.approx(0.3 - 0.049)  # START's height less the 49 mm
    with pytest.raises(SafetyFault, match="along y") as f:
        outside = moved((0.0, 0.0061, 0.0))
        lim.check_setpoint(outside, outside)
    assert f.value.evidence["position_m"][1] == pytest.approx(0.0061)


def test_tilt_cone_about_the_start_pose() -> None:
    lim = limits(tilt_cone="10 deg", max_angular_speed="100 rad/s")
    ok = moved((0, 0, 0), (math.radians(9.9), 0.0, 0.0))
    lim.check_setpoint(ok, ok)
    # A spin about the tool's own Z axis is no tilt at all.
    spin = moved((0, 0, 0), (0.0, 0.0, math.radians(45)))
    lim.check_setpoint(spin, spin)
    # 7.2° about X and about Y: one turn of 7.2°·√2 = 10.18° about the diagonal, which tilts Z by all of it
    bad = moved((0, 0, 0), (math.radians(7.2), math.radians(7.2), 0.0))
    with pytest.raises(SafetyFault, match=rf"tilts {7.2 * math.sqrt(2):.2f} deg"):
        lim.check_setpoint(bad, bad)
