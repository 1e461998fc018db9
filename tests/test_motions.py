"""Tests of the accommodation laws and position moves (ftgrasp.control.*): thesis formulas recomputed here from
chapter 4, stopping conditions at exact ticks, sign conventions, and closed loops against spring contacts."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from ftgrasp.control.backdrive import Backdrive, BackOff
from ftgrasp.control.base import Finished, Motion, Step, Tick
from ftgrasp.control.force_feedback import DirectForceFeedback
from ftgrasp.control.move import PositionMove
from ftgrasp.control.rotational import RotationalAccommodation
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.profile import (
    ApproachSettings,
    BackdriveSettings,
    ForceFeedbackSettings,
    LevelSettings,
    MoveSettings,
)
from ftgrasp.spatial import exp_so3

Arr = NDArray[np.float64]
PERIOD = 0.028                     # s, SMPL (thesis §6.1.1)
FTU = 5 * 0.028349523125 * 9.80665  # N: 5 ounce-force (§6.1.3), 1.3901 N
F_THR = 50 * FTU                   # FOR_THRESHOLD (App. A), 69.50 N
T_THR = 200 * FTU * 0.0254 / 4     # ROT_THRESHOLD, 200 torque units of FTU·in/4 (App. A): 1.765 N·m
BACK_THR = -8 * FTU                # BACK_THRESHOLD (App. A)
DP = 1e-4                          # for_drive, 0.1 mm per tick (App. A)
# Tolerances of 1e-18…1e-9 are float64 round-off (ε = 2.2e-16) on the numbers compared: steps of 1e-4 m, sums
# over up to thousands of ticks, forces of tens of newtons.


# --- helpers ------------------------------------------------------------------------------------------------
def tick(i: int, w: object = None, p: object = None, r: object = None) -> Tick:
    def v(x: object, n: int) -> Arr:
        return np.zeros(n) if x is None else np.asarray(x, dtype=float)
    return Tick(index=i, dt=PERIOD, wrench=v(w, 6), p=v(p, 3), r=v(r, 3))


def wrench(f: object = (0.0, 0.0, 0.0), t: object = (0.0, 0.0, 0.0)) -> Arr:
    return np.concatenate([np.asarray(f, dtype=float), np.asarray(t, dtype=float)])


def spring_contact(p: Arr, d: float, k: float) -> Arr:
    """A flat surface normal to the tool's Z at distance ``d`` (m) along +Z, stiffness ``k`` (N/m): the force on
    the tool is f_z = −k·max(0, p_z − d), pushing it back along −Z."""
    return wrench((0.0, 0.0, -k * max(0.0, float(p[2]) - d)))


WrenchFn = Callable[[int, Arr, Arr], Arr]


def run(motion: Motion, wrench_fn: WrenchFn, n: int = 100_000, p0: object = None,
        r0: object = None) -> tuple[Finished, list[Step], list[Arr]]:
    """Close the loop ideally (no latency): the wrench of tick i sees the setpoint after the steps of ticks < i.
    Returns the finish, copies of every step, and the wrench of every tick."""
    p = np.zeros(3) if p0 is None else np.array(p0, dtype=float)
    r = np.zeros(3) if r0 is None else np.array(r0, dtype=float)
    steps: list[Step] = []
    wrenches: list[Arr] = []
    for i in range(n):
        w = wrench_fn(i, p, r)
        wrenches.append(w)
        out = motion.step(Tick(i, PERIOD, w, p.copy(), r.copy()))
        if isinstance(out, Finished):
            return out, steps, wrenches
        steps.append(Step(out.dp.copy(), out.dr.copy()))
        p = p + out.dp
        r = r + out.dr
    raise AssertionError(f"{motion.name} did not finish in {n} ticks")


def zero_wrench(i: int, p: Arr, r: Arr) -> Arr:
    return np.zeros(6)


# --- translational accommodation (4.2, FOR_DRIVE_MODE) ------------------------------------------------------
def approach(**kw: object) -> TranslationalAccommodation:
    args: dict[str, object] = {"direction": (0.0, 0.0, 1.0), "increment": DP, "force_threshold": F_THR,
                               "max_distance": 0.3, "position_tolerance": 1e-5, "max_ticks": 10_000}
    args.update(kw)
    return TranslationalAccommodation(**args)  # type: ignore[arg-type]


def test_approach_moves_plus_u_by_exactly_dp_in_free_space() -> None:
    u = np.array([1.0, 2.0, 2.0]) / 3.0
    m = approach(direction=(2.0, 4.0, 4.0))             # normalised by the motion
    for i in range(5):
        out = m.step(tick(i, p=u * DP * i))
        assert isinstance(out, Step)
        assert np.allclose(out.dp, DP * u, rtol=0, atol=1e-18)
        assert abs(np.linalg.norm(out.dp) - DP) < 1e-18
        assert float(out.dp @ u) > 0
        assert np.all(out.dr == 0.0)


def test_approach_law_matches_thesis_formula_with_gravity_offset() -> None:
    rng = np.random.default_rng(1)
    u = np.array([0.0, 0.6, 0.8])
    f_init = np.array([3.0, -2.0, 5.0])                 # gravity loading, captured at tick 0
    m = approach(direction=u)
    p = np.zeros(3)
    for i in range(40):
        f = f_init if i == 0 else f_init + rng.uniform(-30.0, 30.0, 3)
        out = m.step(tick(i, wrench(f, rng.normal(size=3)), p=p))
        assert isinstance(out, Step)
        dF = float((f - f_init) @ u)
        K = DP / F_THR
        expected = (DP + K * dF) * u
        assert np.max(np.abs(out.dp - expected)) < 1e-12
        assert np.all(out.dr == 0.0)
        p = p + out.dp


def test_approach_speed_falls_linearly_to_zero_at_minus_threshold() -> None:
    dFs = np.linspace(-0.99 * F_THR, 0.0, 12)
    speeds = []
    for dF in dFs:
        m = approach()
        m.step(tick(0))
        out = m.step(tick(1, wrench((0.0, 0.0, dF)), p=(0, 0, DP)))
        assert isinstance(out, Step)
        speeds.append(out.dp[2])
        assert out.dp[2] >= 0.0
    slope, intercept = np.polyfit(dFs, speeds, 1)
    assert abs(intercept - DP) < 1e-15
    assert abs(slope - DP / F_THR) < 1e-15
    assert np.max(np.abs(np.polyval([slope, intercept], dFs) - speeds)) < 1e-16     # linear
    assert abs(-intercept / slope - (-F_THR)) < 1e-9                               # zero at −F_thr
    # just before the threshold the step is (almost) nothing, and at it the approach has ended
    m = approach()
    m.step(tick(0))
    out = m.step(tick(1, wrench((0, 0, -F_THR * (1 - 1e-9)))))
    assert isinstance(out, Step) and 0.0 < out.dp[2] < 1e-12


def test_approach_declares_contact_at_exact_tick_of_scripted_ramp() -> None:
    offset = np.array([1.5, -0.5, 4.0])
    ramp = 7.0                                          # N per tick of reaction force along −Z
    expected_tick = math.ceil(F_THR / ramp)             # 69.50 N / 7 N → 10
    m = approach()

    def fn(i: int, p: Arr, r: Arr) -> Arr:
        return wrench(offset + np.array([0.0, 0.0, -ramp * i]), (0.1, 0.2, 0.3))

    fin, steps, ws = run(m, fn)
    assert fin.reason == "contact" and fin.ok
    assert fin.data["ticks"] == expected_tick == len(steps) == 10
    assert fin.data["wrench"] == ws[expected_tick].tolist()
    assert abs(fin.data["delta_force"] - (-ramp * expected_tick)) < 1e-12
    travelled = sum(s.dp[2] for s in steps)
    assert abs(fin.data["distance"] - travelled) < 1e-15
    # tick 9 (63 N) was still a step, slowed by exactly K·δF
    assert abs(steps[9].dp[2] - (DP - DP / F_THR * ramp * 9)) < 1e-15


def test_approach_contact_at_exactly_the_threshold_and_a_pull_is_a_failure() -> None:
    for dF, reason in ((-F_THR, "contact"), (-np.nextafter(F_THR, 0.0), None)):
        m = approach()
        m.step(tick(0))
        out = m.step(tick(1, wrench((0, 0, dF))))
        assert (out.reason if isinstance(out, Finished) else None) == reason
    # The appendix's FABS(fdiff) counted a pull as contact; here a pull of FOR_THRESHOLD along +u is a failure
    # (the twin's sideways run ended on +73.7 N along the approach, the tool being pulled).
    for dF in (F_THR, 73.7):
        m = approach()
        m.step(tick(0))
        out = m.step(tick(1, wrench((0, 0, dF))))
        assert isinstance(out, Finished) and not out.ok and out.data["failure"] == "pull"
        assert out.reason.startswith("pulled") and f"{dF:+.1f} N" in out.reason
    m = approach()
    m.step(tick(0))
    assert isinstance(m.step(tick(1, wrench((0, 0, np.nextafter(F_THR, 0.0))))), Step)  # just below: speeds up


def test_approach_lateral_force_is_a_named_failure_not_a_contact() -> None:
    # The twin's finger running down a side face: a sideways force growing by 5 N a tick (75–190 N over about
    # 20 mm, i.e. 200 ticks of ΔP) while the force along the approach stays 0; the limit is 50 FTU (FOR_THRESHOLD).
    offset = np.array([2.0, -1.0, 4.0])                 # gravity loading at tick 0, not a lateral force
    ramp = 5.0
    m = approach(max_lateral_force=F_THR, lateral_key="motions.approach.max_lateral_force")
    fin, steps, _ = run(m, lambda i, p, r: wrench(offset + np.array([0.6, 0.8, 0.0]) * ramp * i))
    n = math.ceil(F_THR / ramp)                         # 69.50 N / 5 N → tick 14
    assert not fin.ok and fin.data["failure"] == "lateral" and fin.data["ticks"] == n == len(steps)
    assert abs(fin.data["lateral_force"] - ramp * n) < 1e-9 and fin.data["limit"] == F_THR
    assert "lateral force 70.0 N" in fin.reason and "motions.approach.max_lateral_force 69.5 N" in fin.reason
    # lateral is measured across u: a force along an oblique u is no lateral force at all
    u = np.array([0.0, 0.6, 0.8])
    m = approach(direction=u, max_lateral_force=F_THR)
    m.step(tick(0))
    out = m.step(tick(1, wrench(-0.9 * F_THR * u)))
    assert isinstance(out, Step) and m.lateral_force < 1e-12
    # a lateral force and a contact on the same tick: the failure wins (a face met sideways is not the top)
    m = approach(max_lateral_force=F_THR)
    m.step(tick(0))
    out = m.step(tick(1, wrench((F_THR, 0.0, -F_THR))))
    assert isinstance(out, Finished) and out.data["failure"] == "lateral"
    with pytest.raises(ValueError):
        approach(max_lateral_force=0.0)


def test_approach_no_contact_shrinks_last_step_onto_max_distance() -> None:
    max_d = 10.5 * DP
    m = approach(max_distance=max_d, position_tolerance=1e-5)
    fin, steps, _ = run(m, zero_wrench)
    assert fin.reason == "no contact" and not fin.ok
    assert len(steps) == 11
    assert all(abs(s.dp[2] - DP) < 1e-18 for s in steps[:10])
    assert abs(steps[10].dp[2] - 0.5 * DP) < 1e-15
    assert abs(sum(s.dp[2] for s in steps) - max_d) < 1e-12
    assert abs(fin.data["distance"] - max_d) < 1e-12


def test_approach_shrunk_step_recomputes_gain() -> None:
    max_d = 0.01
    rem = 0.3 * DP
    dF = -20.0
    m = approach(max_distance=max_d)
    m.step(tick(0))
    out = m.step(tick(1, wrench((0, 0, dF)), p=(0, 0, max_d - rem)))
    assert isinstance(out, Step)
    rem_exact = max_d - (max_d - rem)
    assert abs(out.dp[2] - (rem_exact + rem_exact / F_THR * dF)) < 1e-15
    assert m.gain == rem_exact / F_THR


def test_approach_spring_closed_loop_converges_to_threshold_penetration() -> None:
    k = 20.0 / 1e-3                                      # 20 N/mm
    d = 2e-3
    m = approach(max_ticks=3000)
    fin, steps, ws = run(m, lambda i, p, r: spring_contact(p, d, k))
    forces = np.array([-w[2] for w in ws])
    assert forces.max() <= F_THR                         # never above the threshold without latency
    penetration = sum(s.dp[2] for s in steps) - d
    assert abs(penetration - F_THR / k) < 1e-9
    # speed → 0: in contact each step is (1 − K·k) = (1 − ΔP·k/F_thr) ≈ 0.971 of the last, so ~3000 ticks shrink it
    # by e^−80 or so
    assert steps[-1].dp[2] < 1e-12
    # geometric approach: δF → −F_thr but never reaches it, so only the budget ends the thesis's law
    assert fin.reason == "budget" and not fin.ok
    assert abs(fin.data["delta_force"] + F_THR) < 1e-6
    # with a stall fraction the same loop ends as a contact, within the fraction of the threshold
    m2 = approach(max_ticks=3000, stall_fraction=1e-8)
    fin2, steps2, ws2 = run(m2, lambda i, p, r: spring_contact(p, d, k))
    assert fin2.reason == "contact" and fin2.ok and fin2.data["ticks"] < 3000
    assert F_THR * (1 - 1e-8) <= -ws2[-1][2] <= F_THR
    assert abs(sum(s.dp[2] for s in steps2) - d - F_THR / k) < 1e-9


def test_approach_budget() -> None:
    fin, steps, _ = run(approach(max_ticks=5), zero_wrench)
    assert fin.reason == "budget" and not fin.ok and fin.data["ticks"] == 5 and len(steps) == 5
    assert "delta_force" in fin.data and abs(fin.data["distance"] - 5 * DP) < 1e-15


def test_approach_from_settings_and_validation() -> None:
    s = ApproachSettings()
    m = TranslationalAccommodation.from_settings(s, PERIOD)
    assert abs(m.increment - s.speed * PERIOD) < 1e-18
    assert m.force_threshold == s.force_threshold and m.max_ticks == s.max_ticks
    out = m.step(tick(0))
    # ApproachSettings' default speed, the thesis's 3.6 mm/s (§6.5.1), over one period
    assert isinstance(out, Step) and abs(out.dp[2] - 3.6e-3 * PERIOD) < 1e-15
    with pytest.raises(ValueError):
        approach(direction=(0, 0, 0))
    with pytest.raises(ValueError):
        approach(force_threshold=-1.0)
    with pytest.raises(ValueError):
        approach(increment=0.0)
    # ApproachSettings' default lateral limit: 50 FTU, FOR_THRESHOLD (its description says why)
    assert m.max_lateral_force == s.max_lateral_force and abs(s.max_lateral_force - F_THR) < 0.01
    assert m.lateral_key == "motions.approach.max_lateral_force"


# --- rotational accommodation (4.3, 5.3.2, ROTATE_MODE) -----------------------------------------------------
DR = 5e-4


def level(axis: object = (0.6, 0.8, 0.0), **kw: object) -> RotationalAccommodation:
    args: dict[str, object] = {"axis": axis, "increment": DR, "torque_threshold": T_THR, "max_angle": 0.35,
                               "max_ticks": 10_000}
    args.update(kw)
    return RotationalAccommodation(**args)  # type: ignore[arg-type]


def test_rotation_law_matches_thesis_formula() -> None:
    rng = np.random.default_rng(2)
    u = np.array([3.0, 4.0, 0.0]) / 5.0
    t_init = np.array([0.2, -0.1, 0.05])
    m = level(axis=(3.0, 4.0, 0.0))
    r = np.zeros(3)
    for i in range(30):
        t = t_init if i == 0 else t_init + rng.uniform(-0.9, 0.9, 3)     # every axis below T_thr
        out = m.step(tick(i, wrench(rng.normal(size=3) * 10, t), r=r))
        assert isinstance(out, Step)
        dT = float((t - t_init) @ u)
        expected = (DR + DR / T_THR * dT) * u
        assert np.max(np.abs(out.dr - expected)) < 1e-12
        assert np.all(out.dp == 0.0)
        assert out.dr[2] == 0.0
        r = r + out.dr


def test_rotation_axis_validation() -> None:
    with pytest.raises(ValueError):
        level(axis=(1.0, 0.0, 0.1))
    with pytest.raises(ValueError):
        level(axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        level(axis=(1.0, 0.0))
    m = level(axis=(2.0, 0.0, 0.0))
    assert np.array_equal(m.axis, [1.0, 0.0, 0.0])


def test_rotation_per_axis_stop_x_stops_while_y_continues() -> None:
    u = np.array([0.6, 0.8, 0.0])
    t_init = np.array([0.3, 0.3, 0.0])

    def torque(i: int) -> Arr:
        tx = -0.4 * i if i <= 5 else -2.0               # |Δt_x| = 2.0 ≥ T_thr from tick 5 on
        ty = -0.04 * i if i < 40 else -T_THR            # y reaches its threshold at tick 40
        out: Arr = t_init + np.array([tx, ty, 0.0])
        return out

    m = level(axis=u)
    fin, steps, _ = run(m, lambda i, p, r: wrench((0, 0, -70.0), torque(i)))
    assert fin.reason == "level" and fin.ok
    assert fin.data["stopped"] == {"x": 5, "y": 40}
    assert fin.data["by"] == "axes"
    assert len(steps) == 40
    for i, s in enumerate(steps):
        dt = torque(i) - t_init
        if i < 5:
            ux, uy = u[0], u[1]
        else:
            ux, uy = 0.0, u[1]
        dT = dt[0] * ux + dt[1] * uy
        expected = (DR + DR / T_THR * dT) * np.array([ux, uy, 0.0])
        assert np.max(np.abs(s.dr - expected)) < 1e-12
        if i >= 5:
            assert s.dr[0] == 0.0 and s.dr[1] != 0.0     # X stopped, Y continues
    assert abs(fin.data["angle"] - np.linalg.norm(sum(s.dr for s in steps))) < 1e-15


def test_rotation_axis_zero_from_start_counts_as_stopped() -> None:
    m = level(axis=(0.0, 1.0, 0.0))
    out = m.step(tick(0))
    assert isinstance(out, Step) and out.dr[0] == 0.0 and out.dr[1] == DR
    out = m.step(tick(1, wrench(t=(0.0, -T_THR, 0.0))))
    assert isinstance(out, Finished) and out.reason == "level"
    assert out.data["stopped"] == {"x": 0, "y": 1}


def test_rotation_torque_along_oblique_axis_stops_both_at_threshold() -> None:
    # torque −τ·u: its components are only τ/√2, so the printed per-axis rule alone never fires at τ = T_thr
    u = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    m = level(axis=u)
    tau = [0.2 * i for i in range(20)]
    fin, steps, ws = run(m, lambda i, p, r: wrench(t=-tau[i] * u))
    first = next(i for i, t in enumerate(tau) if t >= T_THR)
    assert fin.reason == "level" and fin.data["by"] == "along axis"
    assert fin.data["stopped"] == {"x": first, "y": first} and len(steps) == first
    assert np.all(np.abs(ws[first][3:5]) < T_THR)


def test_rotation_stall_ends_a_remaining_axis_with_a_tiny_component() -> None:
    # A contact point almost on the X axis: u ≈ (0.001, 1). Once Y has stopped, X alone turns at ΔR·0.001.
    u = np.array([1e-3, 1.0, 0.0]) / math.hypot(1e-3, 1.0)

    def w(i: int, p: Arr, r: Arr) -> Arr:
        return wrench(t=(0.0, -T_THR if i >= 3 else 0.0, 0.0))

    fin, steps, _ = run(level(axis=u, stall_fraction=0.05), w)
    assert fin.reason == "level" and fin.data["by"] == "stall" and fin.data["stopped"] == {"x": 3, "y": 3}
    assert len(steps) == 3
    # without a stall fraction (the thesis) X crawls on until the budget
    fin, steps, _ = run(level(axis=u, max_ticks=50), w)
    assert fin.reason == "budget" and abs(steps[-1].dr[0] - DR * u[0]) < 1e-15 and steps[-1].dr[1] == 0.0


def test_rotation_max_angle_and_budget() -> None:
    fin, steps, _ = run(level(increment=0.01, max_angle=0.045), zero_wrench)
    assert fin.reason == "max angle" and not fin.ok and len(steps) == math.ceil(0.045 / 0.01)
    assert fin.data["angle"] >= 0.045
    fin, steps, _ = run(level(max_ticks=7), zero_wrench)
    assert fin.reason == "budget" and not fin.ok and fin.data["ticks"] == 7 and len(steps) == 7


def test_about_contact_axis_and_frame() -> None:
    m = RotationalAccommodation.about_contact((0.03, 0.04, 0.0), DR, T_THR, 0.35, 100)
    assert np.allclose(m.axis, [-0.8, 0.6, 0.0], atol=1e-15)          # rotx = −y/ρ, roty = x/ρ
    expected_frame = np.eye(4)
    expected_frame[:3, 3] = (0.03, 0.04, 0.0)
    assert np.array_equal(m.frame, expected_frame)
    with pytest.raises(ValueError):
        RotationalAccommodation.about_contact((0.0, 0.0, 0.0), DR, T_THR, 0.35, 100)
    s = LevelSettings()
    m2 = RotationalAccommodation.from_settings(s, PERIOD, point=(0.03, 0.04, 0.0))
    assert abs(m2.increment - s.angular_speed * PERIOD) < 1e-18 and np.allclose(m2.axis, m.axis)
    m3 = RotationalAccommodation.from_settings(s, PERIOD, axis=(1, 0, 0))
    assert np.array_equal(m3.axis, [1.0, 0.0, 0.0]) and np.array_equal(m3.frame, np.eye(4))
    with pytest.raises(ValueError):
        RotationalAccommodation.from_settings(s, PERIOD)


# A flat disk plate (radius PLATE_R, in the tool's z = 0 plane, centred on the tool origin) over a flat surface
# tilted by atan(ALPHA) so that the plate touches it at the rim point c and the gap grows toward the far side.
PLATE_R = 0.05
ALPHA = 0.05
C_DIR = np.array([math.cos(0.5), math.sin(0.5), 0.0])
C = PLATE_R * C_DIR
RIM = [PLATE_R * np.array([math.cos(a), math.sin(a), 0.0]) for a in np.linspace(0, 2 * math.pi, 72, endpoint=False)]
PLATE = [*RIM, 0.5 * RIM[10], 0.5 * RIM[40], np.zeros(3)]
SURF_N = np.array([ALPHA * C_DIR[0], ALPHA * C_DIR[1], 1.0]) / math.sqrt(1 + ALPHA**2)


def surface_gap(x: Arr) -> float:
    """Signed distance of world point x (start tool frame) from the surface, positive on the tool's side."""
    return float(SURF_N @ (C - x))


def pose_about(frame: Arr, r: Arr) -> Arr:
    """T_S = M · Δ(0, r) · M⁻¹ with T_S0 = I (base.py): the tool turned by r about M's origin."""
    D = np.eye(4)
    D[:3, :3] = exp_so3(r)
    return frame @ D @ np.linalg.inv(frame)


def plate_wrench(frame: Arr, r: Arr, k_point: float) -> Arr:
    """Wrench on the tool in M: a preload at the pivot plus a spring k_point at every plate point pressed into
    the surface; torques about the contact point, axes of the current tool frame."""
    T = pose_about(frame, r)
    R = T[:3, :3]
    f = -30.0 * SURF_N                                   # contact force at the pivot, no torque about it
    tau = np.zeros(3)
    for q in PLATE:
        x = T[:3, :3] @ q + T[:3, 3]
        pen = -surface_gap(x)
        if pen > 0:
            fq = -k_point * pen * SURF_N
            f = f + fq
            tau = tau + np.cross(x - C, fq)
    return wrench(R.T @ f, R.T @ tau)


def test_about_contact_sign_brings_far_side_down_and_levels() -> None:
    m = RotationalAccommodation.about_contact(C, DR, T_THR, 0.35, 100)
    far = -C
    # the far side, a diameter from c, is 2·R·sin(atan α) above the surface
    assert surface_gap(far) == pytest.approx(2 * PLATE_R * ALPHA / math.sqrt(1 + ALPHA**2), abs=1e-15)
    assert abs(surface_gap(C)) < 1e-15
    theta = math.atan(ALPHA)
    T_plus = pose_about(m.frame, theta * m.axis)
    T_minus = pose_about(m.frame, -theta * m.axis)
    moved = T_plus[:3, :3] @ far + T_plus[:3, 3]
    assert moved[2] > far[2]                               # the far side comes down (+Z, toward the surface)
    gaps = [surface_gap(T_plus[:3, :3] @ q + T_plus[:3, 3]) for q in PLATE]
    assert max(abs(g) for g in gaps) < 1e-15               # flush after turning atan(α) about +u
    gaps_minus = [surface_gap(T_minus[:3, :3] @ q + T_minus[:3, 3]) for q in PLATE]
    # turned the other way the tilt doubles: a point at distance l = R − ĉ·q from the contact line has the gap
    # l·sin θ level, l·sin 2θ turned, so every gap grows by sin 2θ / sin θ = 2·cos θ
    assert min(gaps_minus) >= -1e-15
    assert max(gaps_minus) == pytest.approx(2 * math.cos(theta) * max(surface_gap(q) for q in PLATE), rel=1e-12)
    # pressed beyond flush, the surface's torque about the contact point opposes u
    over = plate_wrench(m.frame, 1.1 * theta * m.axis, 1e4)
    assert float(over[3:] @ m.axis) < 0


def test_about_contact_closed_loop_levels_the_plate() -> None:
    m = RotationalAccommodation.about_contact(C, DR, T_THR, 0.35, 2000, stall_fraction=1e-6)
    fin, steps, ws = run(m, lambda i, p, r: plate_wrench(m.frame, r, 1e4))
    assert fin.reason == "level" and fin.ok
    r = sum(s.dr for s in steps)
    normal = exp_so3(r) @ np.array([0.0, 0.0, 1.0])
    residual_tilt = math.atan2(np.linalg.norm(np.cross(normal, SURF_N)), normal @ SURF_N)
    # The stop is on torque, so the plate ends turned past flush by δ: every point at distance l = R − ĉ·q from
    # the contact line is pressed in l·sin δ and pushes back with k·l·sin δ on a lever l·cos δ, a torque
    # k·Σl²·sin 2δ / 2, and the law stops between (1 − stall_fraction)·T_thr and T_thr (its step vanishes there).
    k_sum = 1e4 * sum((PLATE_R - float(C_DIR @ q)) ** 2 for q in PLATE)
    past_flush = [0.5 * math.asin(2 * t / k_sum) for t in (T_THR * (1 - 1e-6), T_THR)]
    assert past_flush[0] * (1 - 1e-9) <= residual_tilt <= past_flush[1] * (1 + 1e-9)  # 1e-9: round-off
    assert float(-ws[-1][3:] @ m.axis) >= T_THR * (1 - 1e-6) - 1e-12
    # the wrong way round lifts the whole plate off: nothing resists, the angle limit ends it
    wrong = RotationalAccommodation(-m.axis, DR, T_THR, 0.1, 2000, m.frame)
    fin2, _, ws2 = run(wrong, lambda i, p, r: plate_wrench(wrong.frame, r, 1e4))
    assert fin2.reason == "max angle" and not fin2.ok
    assert max(float(np.linalg.norm(w[3:])) for w in ws2) < 1e-12


# --- backdrive (4.4, BACKDRIVE_MODE) ------------------------------------------------------------------------
BACK_INC = 1e-4


def backdrive(**kw: object) -> Backdrive:
    args: dict[str, object] = {"direction": (0.0, 0.0, 1.0), "increment": BACK_INC, "force_threshold": BACK_THR,
                               "max_distance": 0.01, "max_ticks": 10_000}
    args.update(kw)
    return Backdrive(**args)  # type: ignore[arg-type]


def test_backdrive_moves_minus_u() -> None:
    u = np.array([0.0, 0.6, 0.8])
    m = backdrive(direction=u)
    for i in range(4):
        out = m.step(tick(i, wrench(-50.0 * u), p=-BACK_INC * i * u))
        assert isinstance(out, Step)
        assert np.max(np.abs(out.dp - (-BACK_INC * u))) < 1e-18 and np.all(out.dr == 0.0)


def test_backdrive_relieves_spring_contact_at_threshold() -> None:
    k = 20e3
    pen0 = F_THR / k                                       # left by the approach
    ref = wrench((0.5, -0.3, 2.0), (0.01, 0.0, 0.0))       # contact-free wrench (unbiased sensor)
    m = backdrive(reference_wrench=ref)
    fin, steps, ws = run(m, lambda i, p, r: ref + spring_contact(p, -pen0, k))
    # contact force after n backed steps: k·(pen0 − n·inc); relieved at the first n with −k(pen0 − n·inc) ≥ −8 FTU
    n = next(n for n in range(1000) if -k * max(0.0, pen0 - n * BACK_INC) >= BACK_THR)
    assert fin.reason == "relieved" and fin.ok
    assert fin.data["ticks"] == n == len(steps) == math.ceil((F_THR + BACK_THR) / (k * BACK_INC))  # 29.2 → 30
    assert BACK_THR <= fin.data["delta_force"] < 0.0       # relieved but still in contact
    assert -ws[n - 1][2] + ref[2] > -BACK_THR              # the tick before was not yet relieved
    assert all(s.dp[2] == -BACK_INC for s in steps)


def test_backdrive_no_relief_stops_exactly_at_max_distance() -> None:
    max_d = 10.5 * BACK_INC
    m = backdrive(max_distance=max_d)
    fin, steps, _ = run(m, lambda i, p, r: wrench((0, 0, -60.0)))
    assert fin.reason == "no relief" and not fin.ok and len(steps) == 11
    assert abs(-sum(s.dp[2] for s in steps) - max_d) < 1e-12
    assert abs(fin.data["distance"] - max_d) < 1e-12


def test_backdrive_budget_from_settings_and_validation() -> None:
    fin, steps, _ = run(backdrive(max_ticks=3), lambda i, p, r: wrench((0, 0, -60.0)))
    assert fin.reason == "budget" and not fin.ok and len(steps) == 3 and fin.data["delta_force"] == -60.0
    s = BackdriveSettings()
    m = Backdrive.from_settings(s, PERIOD, (0, 0, 1))
    assert abs(m.increment - s.speed * PERIOD) < 1e-18 and m.force_threshold == s.force_threshold
    assert m.reference_wrench == (0.0,) * 6
    with pytest.raises(ValueError):
        backdrive(force_threshold=5.0)                     # a positive threshold can never mean "relieved"
    with pytest.raises(ValueError):
        backdrive(reference_wrench=(0.0, 1.0))
    # BackdriveSettings' default lateral limit: 100 FTU, twice FOR_THRESHOLD (its description says why)
    assert m.max_lateral_force == s.max_lateral_force and abs(s.max_lateral_force - 2 * F_THR) < 0.01
    with pytest.raises(ValueError):
        backdrive(max_lateral_force=-1.0)


def test_backdrive_lateral_force_and_pull_are_named_failures() -> None:
    # Backing off while pressing 60 N along −u, a sideways force growing by 10 N a tick: fails at 2 × 50 FTU
    lim = 2 * F_THR
    m = backdrive(max_lateral_force=lim, lateral_key="motions.backdrive.max_lateral_force")
    fin, steps, _ = run(m, lambda i, p, r: wrench((10.0 * i, 0.0, -60.0)))
    n = math.ceil(lim / 10.0)                            # 139.0 N / 10 N → tick 14
    assert not fin.ok and fin.data["failure"] == "lateral" and fin.data["ticks"] == n == len(steps)
    assert "lateral force 140.0 N" in fin.reason and "motions.backdrive.max_lateral_force 139.0 N" in fin.reason
    # A pull along +u would pass the relief test δF ≥ −8 FTU; as large as FOR_THRESHOLD it is a failure.
    m = backdrive(max_pull_force=F_THR)
    out = m.step(tick(0, wrench((0.0, 0.0, F_THR))))
    assert isinstance(out, Finished) and not out.ok and out.data["failure"] == "pull"
    assert "+69.5 N" in out.reason
    out = backdrive(max_pull_force=F_THR).step(tick(0, wrench((0.0, 0.0, F_THR / 2))))
    assert isinstance(out, Finished) and out.ok and out.reason == "relieved"


def backoff(distance: float = 0.01, force: float = -BACK_THR) -> BackOff:
    # motions.move's defaults: 20 mm/s, 0.1 m/s², minimum jerk (MoveSettings)
    mv = PositionMove((0.0, 0.0, -distance), (0.0, 0.0, 0.0), 0.02, 0.2, 0.1, PERIOD, "minimum_jerk", 10_000)
    return BackOff((0.0, 0.0, 1.0), distance, force, mv)


def test_back_off_moves_minus_u_until_the_force_is_below_the_relieve_threshold() -> None:
    k = 200e3                                              # 200 N/mm, the twin's contact stiffness
    pen0 = 216.0 / k                                       # the thesis profile's relieve left 216 N pressing
    fin, steps, ws = run(backoff(), lambda i, p, r: spring_contact(p, -pen0, k))
    assert fin.ok and fin.reason == "relieved" and fin.data["force"] <= -BACK_THR
    assert all(s.dp[2] <= 0.0 and np.all(s.dr == 0.0) for s in steps)   # only ever away along −u
    assert np.linalg.norm(ws[-2][:3]) > -BACK_THR                        # the tick before still pressed
    # relieved once the penetration is at most 8 FTU / k
    assert pen0 - fin.data["distance"] <= -BACK_THR / k + 1e-12 < pen0 - fin.data["distance"] + 1e-3
    # a contact that does not relieve: the move arrives at its bounded distance and says so
    fin, steps, _ = run(backoff(distance=0.002), lambda i, p, r: wrench((0.0, 0.0, -60.0)))
    assert not fin.ok and fin.reason == "still pressing" and abs(fin.data["distance"] - 0.002) < 1e-9
    # the whole force counts, not only along u: 20 N sideways is still pressing
    out = backoff().step(tick(0, wrench((20.0, 0.0, 0.0))))
    assert isinstance(out, Step)
    s, mv = BackdriveSettings(), MoveSettings()
    m = BackOff.from_settings(s, mv, PERIOD, (0.0, 0.0, 2.0))
    assert m.force == -s.force_threshold and m.distance == s.back_off_distance
    assert m.move.speed == mv.speed and tuple(m.move.target_p) == (0.0, 0.0, -s.back_off_distance)


# --- direct force feedback (4.5) ----------------------------------------------------------------------------
def dff(**kw: object) -> DirectForceFeedback:
    args: dict[str, object] = {"force_gain": (2e-5, 3e-5, 4e-5), "torque_gain": (2e-3, 3e-3, 4e-3),
                               "select": (True, False, True, False, True, True), "settle_force": 2.0,
                               "settle_torque": 0.05, "settle_ticks": 10, "max_ticks": 10_000}
    args.update(kw)
    return DirectForceFeedback(**args)  # type: ignore[arg-type]


def test_dff_law_matches_thesis_formula_on_selected_axes() -> None:
    rng = np.random.default_rng(3)
    kf, kt = np.array([2e-5, 3e-5, 4e-5]), np.array([2e-3, 3e-3, 4e-3])
    sel = np.array([True, False, True, False, True, True])
    ff = np.array([0.0, 0.0, 1e-5])
    w0 = rng.normal(size=6) * 5
    m = dff(feedforward_dp=ff)
    for i in range(20):
        w = w0 if i == 0 else w0 + rng.uniform(-40, 40, 6)
        out = m.step(tick(i, w))
        assert isinstance(out, Step)
        e = w - w0
        exp_dp = np.where(sel[:3], kf * e[:3], 0.0) + ff
        exp_dr = np.where(sel[3:], kt * e[3:], 0.0)
        assert np.max(np.abs(out.dp - exp_dp)) < 1e-12 and np.max(np.abs(out.dr - exp_dr)) < 1e-12
        assert out.dp[1] == 0.0 and out.dr[0] == 0.0       # unselected: exactly 0


def test_dff_moves_along_the_force_and_relieves_a_spring() -> None:
    k, kf = 20e3, 2e-5
    pen0 = 2e-3                                            # 40 N pushing the tool back along −Z
    m = dff(force_gain=(kf, kf, kf), select=(False, False, True, False, False, False),
            reference_wrench=np.zeros(6))
    fin, steps, ws = run(m, lambda i, p, r: spring_contact(p, -pen0, k))
    assert steps[0].dp[2] < 0                             # along the force: away from the surface
    assert abs(steps[0].dp[2] - kf * -k * pen0) < 1e-15
    # penetration x_{n+1} = x_n·(1 − kf·k); settled at the 10th consecutive tick with k·x ≤ 2 N
    x, within, n = pen0, 0, 0
    while True:
        within = within + 1 if k * x <= 2.0 else 0
        if within >= 10:
            break
        x, n = x * (1 - kf * k), n + 1
    assert fin.reason == "settled" and fin.ok and fin.data["ticks"] == n == len(steps)
    assert abs(fin.data["residual"][2]) <= 2.0
    assert np.all([-w[2] >= 0 for w in ws])                # contact relieved monotonically, never pulled


def test_dff_settles_on_residual_from_reference() -> None:
    contact = wrench((0.0, 0.0, -60.0), (0.0, 0.3, 0.0))
    # first-tick reference: a steady contact wrench is a zero residual → settled after settle_ticks
    fin, steps, _ = run(dff(settle_ticks=4), lambda i, p, r: contact)
    # ticks 0..3: the 4 settle_ticks, the reference tick included
    assert fin.reason == "settled" and fin.data["ticks"] == 4 - 1 and all(np.all(s.dp == 0) for s in steps)
    # contact-free reference: the same wrench is a residual contact force → it keeps relieving, never settles
    fin, steps, _ = run(dff(settle_ticks=4, max_ticks=50, reference_wrench=np.zeros(6)), lambda i, p, r: contact)
    assert fin.reason == "budget" and not fin.ok and len(steps) == 50
    assert abs(steps[0].dp[2] - 4e-5 * -60.0) < 1e-15 and abs(steps[0].dr[1] - 3e-3 * 0.3) < 1e-15
    # an excursion resets the consecutive count
    seq = [0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0]
    fin, steps, _ = run(dff(settle_ticks=4, reference_wrench=np.zeros(6)),
                        lambda i, p, r: wrench((0, 0, seq[i])))
    assert fin.reason == "settled" and fin.data["ticks"] == 3 + 4  # 4 quiet ticks after the one at tick 3


def test_dff_from_settings_and_feedforward() -> None:
    s = ForceFeedbackSettings()
    m = DirectForceFeedback.from_settings(s, PERIOD, feedforward_velocity=(0.0, 0.0, 0.01))
    assert m.feedforward_dp == (0.0, 0.0, 0.01 * PERIOD) and m.settle_ticks == s.settle_ticks
    out = m.step(tick(0, wrench((1.0, 0, 0))))
    assert isinstance(out, Step) and np.allclose(out.dp, [0, 0, 0.01 * PERIOD], rtol=0, atol=1e-18)
    with pytest.raises(ValueError):
        dff(select=(True, True))
    fin, steps, _ = run(dff(max_ticks=2, settle_force=0.0), lambda i, p, r: wrench((float(i), 0, 0)))
    assert fin.reason == "budget" and not fin.ok and len(steps) == 2


# --- position moves -----------------------------------------------------------------------------------------
def move(target_p: object, target_r: object = (0, 0, 0), **kw: object) -> PositionMove:
    args: dict[str, object] = {"target_p": target_p, "target_r": target_r, "speed": 0.02, "angular_speed": 0.2,
                               "acceleration": 0.1, "period": PERIOD, "shape": "trapezoid", "max_ticks": 10_000}
    args.update(kw)
    return PositionMove(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize("shape", ["trapezoid", "minimum_jerk"])
def test_move_arrives_within_limits(shape: str) -> None:
    p0, r0 = np.array([0.01, -0.02, 0.005]), np.array([0.01, 0.0, 0.0])
    tp, tr = np.array([0.05, 0.01, -0.02]), np.array([0.05, -0.08, 0.02])
    m = move(tp, tr, shape=shape)
    fin, steps, _ = run(m, zero_wrench, p0=p0, r0=r0)
    assert fin.reason == "arrived" and fin.ok
    p_end = p0 + sum(s.dp for s in steps)
    r_end = r0 + sum(s.dr for s in steps)
    assert np.linalg.norm(p_end - tp) < 1e-9 and np.linalg.norm(r_end - tr) < 1e-9
    dp = np.array([np.linalg.norm(s.dp) for s in steps])
    dr = np.array([np.linalg.norm(s.dr) for s in steps])
    assert dp.max() <= 0.02 * PERIOD * (1 + 1e-12) and dr.max() <= 0.2 * PERIOD * (1 + 1e-12)
    # per-tick acceleration within a·period² (second difference of the sampled path)
    for k in ("dp", "dr"):
        acc = np.linalg.norm(np.diff(np.array([getattr(s, k) for s in steps]), axis=0), axis=1)
        assert acc.max() <= 0.1 * PERIOD**2 * (1 + 1e-9)
    # both parts move monotonically toward their targets; minimum-jerk parts share one progress fraction
    prog_p = np.cumsum([float(s.dp @ (tp - p0)) for s in steps]) / float((tp - p0) @ (tp - p0))
    prog_r = np.cumsum([float(s.dr @ (tr - r0)) for s in steps]) / float((tr - r0) @ (tr - r0))
    assert np.all(np.diff(prog_p) >= -1e-15) and np.all(np.diff(prog_r) >= -1e-15)
    if shape == "minimum_jerk":
        assert np.max(np.abs(prog_p - prog_r)) < 1e-12
    # straight line, both parts synchronised on one duration
    Lp, Lr = float(np.linalg.norm(tp - p0)), float(np.linalg.norm(tr - r0))
    if shape == "trapezoid":
        T = max(Lp / 0.02 + 0.02 / 0.1 if Lp >= 0.02**2 / 0.1 else 2 * math.sqrt(Lp / 0.1),
                Lr / 0.2 + 0.2 / 0.1 if Lr >= 0.2**2 / 0.1 else 2 * math.sqrt(Lr / 0.1))
    else:
        # minimum jerk (Flash & Hogan 1985): peak speed 15/8·L/T, peak acceleration 10/√3·L/T²
        v, a = 15 / 8, 10 / math.sqrt(3)
        T = max(v * Lp / 0.02, math.sqrt(a * Lp / 0.1), v * Lr / 0.2, math.sqrt(a * Lr / 0.1))
    assert abs(m.duration - T) < 1e-12
    assert fin.data["ticks"] == len(steps) == math.ceil(T / PERIOD)
    cross = np.cross(np.array([s.dp for s in steps]), tp - p0)
    assert np.max(np.linalg.norm(cross, axis=1)) < 1e-15
    last_p = max(i for i, s in enumerate(steps) if np.linalg.norm(s.dp) > 1e-12)
    last_r = max(i for i, s in enumerate(steps) if np.linalg.norm(s.dr) > 1e-12)
    assert last_p == last_r == len(steps) - 1


def test_move_peak_step_reaches_but_never_exceeds_speed() -> None:
    m = move((0.0, 0.0, 0.1), shape="trapezoid")           # long: cruises at the speed limit
    _, steps, _ = run(m, zero_wrench)
    dp = np.array([np.linalg.norm(s.dp) for s in steps])
    assert abs(dp.max() - 0.02 * PERIOD) < 1e-15 and dp.max() <= 0.02 * PERIOD
    m = move((0.0, 0.0, 0.1), shape="minimum_jerk")
    _, steps, _ = run(m, zero_wrench)
    dp = np.array([np.linalg.norm(s.dp) for s in steps])
    # The speed profile is (4s(1 − s))² of its peak, 1 − 8e² at e from the middle: the tick nearest the peak,
    # at most half a tick (Δs = period/T) off it, averages to at least 1 − 8·(Δs²/4 + Δs²/12) = 1 − 8/3·Δs².
    assert (1 - 8 / 3 * (PERIOD / m.duration) ** 2) * 0.02 * PERIOD < dp.max() <= 0.02 * PERIOD


def test_move_catches_up_after_clipped_setpoints_without_exceeding_speed() -> None:
    m = move((0.0, 0.03, 0.0), shape="minimum_jerk")
    p = np.zeros(3)
    peak = 0.0
    out: Step | Finished = Step(np.zeros(3), np.zeros(3))
    for i in range(10_000):
        out = m.step(tick(i, p=p))
        if isinstance(out, Finished):
            break
        peak = max(peak, float(np.linalg.norm(out.dp)))
        p = p + (0.3 * out.dp if 10 <= i < 30 else out.dp)   # the session held the setpoint back for a while
    assert isinstance(out, Finished) and out.reason == "arrived"
    assert np.linalg.norm(p - (0, 0.03, 0)) < 1e-9 and peak <= 0.02 * PERIOD * (1 + 1e-12)


def test_move_zero_length_finishes_immediately_and_budget() -> None:
    out = move((0.01, 0.0, 0.0)).step(tick(0, p=(0.01, 0.0, 0.0)))
    assert isinstance(out, Finished) and out.reason == "arrived" and out.ok and out.data["ticks"] == 0
    fin, steps, _ = run(move((0.0, 0.0, 0.1), max_ticks=4), zero_wrench)
    # 4 ticks of at most speed × period each leave at least 0.1 m − 4·0.56 mm
    assert fin.reason == "budget" and not fin.ok and len(steps) == 4 and fin.data["error_p"] > 0.1 - 4 * 0.02 * PERIOD
    s = MoveSettings()
    m = PositionMove.from_settings(s, PERIOD, (0.0, 0.0, 0.01))
    assert m.shape == s.shape and m.speed == s.speed and m.max_ticks == s.max_ticks
    with pytest.raises(ValueError):
        move((0, 0, 1), shape="cubic")
