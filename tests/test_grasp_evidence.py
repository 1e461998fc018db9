"""The grasp's evidence without physics: the lug's error estimated from a tool pose, and the lines for people."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from drivers.twin.physics import error_transform
from ftgrasp import spatial
from ftgrasp.profile import load_profile
from ftgrasp.report import steps_lines
from ftgrasp.strategy.approach import StepResult
from ftgrasp.strategy.grasp import check_contact, lug_error, seat_lift_tolerance

STRATEGY = load_profile("twin").strategy  # approach_height 5 cm (thesis 5.2), seat_offset 0.5 mm (the lug's gap)
START = spatial.transform(spatial.rot_x(math.pi), (0.3, 0.1, 0.4))  # any start pose of the tool frame S


def session_at(tool: np.ndarray) -> Any:
    """What `lug_error` reads of a session: the strategy, the start tool pose, E and the arm's flange."""
    E = spatial.transform(None, (0.0, 0.0, 0.16))
    flange = tool @ spatial.inverse(E)
    return SimpleNamespace(profile=SimpleNamespace(strategy=STRATEGY), tool_start=START, E=E,
                           arm=SimpleNamespace(read=lambda: SimpleNamespace(flange=flange)))


def true_lug(error: dict[str, float]) -> np.ndarray:
    """The scene's lug: the nominal lug frame (approach_height below S at the start, Z towards the tool) times the
    pose error, in the twin's convention (drivers.twin.physics.error_transform)."""
    nominal = START @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, STRATEGY.approach_height))
    T: np.ndarray = nominal @ error_transform(error)
    return T


def test_seated_the_whole_pose_error_is_read_back_exactly() -> None:
    error = {"dx": 0.004, "dy": -0.003, "dz": 0.002, "rx": math.radians(5), "ry": math.radians(-3),
             "rz": math.radians(4)}
    seated = true_lug(error) @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, STRATEGY.seat_offset))
    est = lug_error(session_at(seated), gap=STRATEGY.seat_offset, seated=True)
    assert [est[a] for a in error] == pytest.approx(list(error.values()), abs=1e-9)


def test_levelled_on_the_top_dz_rx_ry_are_the_lugs_and_dx_dy_rz_unobserved() -> None:
    """The tool flush on the top at the lug's own axis (the lug not off sideways, not turned about Z): the
    estimate is exact; the tool's own displacement from the start is not what is reported."""
    error = {"dx": 0.0, "dy": 0.0, "dz": 0.005, "rx": math.radians(8.88), "ry": math.radians(5.04), "rz": 0.0}
    # Flush on the top 30 mm out along the lug's X (levelling turns about the contact point, not S's origin).
    on_top = true_lug(error) @ spatial.transform(spatial.rot_x(math.pi), (0.03, 0.0, 0.0))
    est = lug_error(session_at(on_top))
    assert est["rx"] == pytest.approx(error["rx"], abs=1e-9) and est["ry"] == pytest.approx(error["ry"], abs=1e-9)
    # Reported is the top's height on the nominal axis, dz, not the height where the tool stands on it (30 mm out
    # along the tilted X, 30 mm · sin ry = 2.6 mm different).
    assert est["dz"] == pytest.approx(error["dz"], abs=1e-9)
    assert all(math.isnan(est[a]) for a in ("dx", "dy", "rz"))


TABLE_3_1 = {"dx": 0.37 * 0.0254, "dy": 0.34 * 0.0254, "dz": 0.25 * 0.0254, "rx": math.radians(11.1),
             "ry": math.radians(6.3), "rz": math.radians(8.6)}  # thesis Table 3.1 (in, deg)


def _levelled_on(error: dict[str, float]) -> Any:
    """A session whose tool stands levelled on the top of the lug displaced by ``error``, at the lug's axis."""
    session = session_at(true_lug(error) @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, 0.0)))
    session.profile = SimpleNamespace(strategy=STRATEGY, loop=SimpleNamespace(period=0.028))
    return session


@pytest.mark.parametrize("signs", [(1, 1, 1, 1, 1, 1), (1, -1, -1, 1, -1, 1), (-1, 1, 1, -1, 1, -1),
                                   (-1, -1, -1, -1, -1, -1)])
def test_a_lug_at_a_corner_of_the_tolerance_box_passes_the_levelled_check(signs: tuple[int, ...],
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """At a corner of Table 3.1's box the top's normal, read in L0 with rz unobserved, mixes rx and ry by the turn
    about Z (ry 6.3° reads 7.9° with rx 11.1° and rz 8.6°), and the top's height on L0's axis differs from dz by
    the sideways offset times the tilt (up to 2.9 mm): a lug within every tolerance is not refused."""
    import ftgrasp.strategy.grasp as grasp_module

    monkeypatch.setattr(grasp_module, "finished", lambda session, step, ok, reason, evidence: StepResult(
        step, ok, reason, evidence))
    error = {a: s * 0.999 * TABLE_3_1[a] for a, s in zip(TABLE_3_1, signs, strict=True)}
    est = lug_error(_levelled_on(error))
    assert max(abs(est["rx"]) - TABLE_3_1["rx"], abs(est["ry"]) - TABLE_3_1["ry"]) > math.radians(0.5) or \
        abs(est["dz"]) > TABLE_3_1["dz"] + 0.001  # read per axis in L0 it would have been refused
    result = check_contact(_levelled_on(error))
    assert result.ok, result.reason


@pytest.mark.parametrize(("axis", "factor"), [("rx", 1.2), ("ry", 1.3), ("dz", 1.6)])
def test_a_lug_beyond_the_box_on_a_checked_axis_is_refused_at_every_turn(axis: str, factor: float,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Beyond the box on rx or ry, the others at the corner: the top tilts by more than any lug within every
    tolerance can (a turn about Z only moves tilt between rx and ry; the corner's is 12.8° in all, these 13.3° and
    13.8°). Beyond it on dz by 0.6 of the bound (3.8 mm): more than the widest sideways offset times the tilt adds
    (2.9 mm) and the readings' allowance (thesis.yaml: 0.15 mm, and 0.15 mm on X and Y times the tilt)."""
    import ftgrasp.strategy.grasp as grasp_module

    monkeypatch.setattr(grasp_module, "finished", lambda session, step, ok, reason, evidence: StepResult(
        step, ok, reason, evidence))
    error = {a: 0.999 * TABLE_3_1[a] for a in TABLE_3_1}
    error[axis] = factor * TABLE_3_1[axis]
    result = check_contact(_levelled_on(error))
    assert not result.ok and axis in result.reason, result.reason


def test_every_lug_inside_the_box_passes_the_levelled_check_however_it_is_turned() -> None:
    """Lugs drawn inside Table 3.1's box, many near its faces and corners (each axis at ± 0.95-1.0 × its bound,
    or uniform): the top they give, read in L0, is always taken as some lug within the box could give it."""
    from ftgrasp.strategy.grasp import top_within

    rng = np.random.default_rng(7)
    tol = STRATEGY.tolerances.model_dump()
    for k in range(2000):
        f = rng.uniform(0.95, 0.9999, 6) * rng.choice([-1.0, 1.0], 6) if k % 2 else rng.uniform(-0.9999, 0.9999, 6)
        e = dict(zip(TABLE_3_1, f * np.array([tol[a] for a in TABLE_3_1]), strict=True))
        n = (spatial.rot_z(e["rz"]) @ spatial.rot_y(e["ry"]) @ spatial.rot_x(e["rx"]))[:, 2]
        # what lug_error reads: the tilt from the normal, the height on L0's axis (dz + (nx dx + ny dy) / nz)
        change = {"rx": math.asin(-n[1]), "ry": math.atan2(n[0], n[2]),
                  "dz": e["dz"] + (n[0] * e["dx"] + n[1] * e["dy"]) / n[2]}
        bounds, turn = top_within(change, tol)
        assert turn is not None and abs(change["dz"]) <= bounds["dz"], (e, change)


#: thesis.yaml's strategy.tolerance_allowance: the lug's 0.15 mm fit, 0.15° across its 114 mm.
ALLOWANCE = {"dx": 0.15e-3, "dy": 0.15e-3, "dz": 0.15e-3, "rx": math.radians(0.15), "ry": math.radians(0.15),
             "rz": math.radians(0.15)}


def _seated_on(error: dict[str, float]) -> Any:
    """A session seated on the lug displaced by ``error`` (the other axes 0): the fingers in the window a seated
    lug gives."""
    error = {**dict.fromkeys(TABLE_3_1, 0.0), **error}
    session = session_at(true_lug(error) @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, STRATEGY.seat_offset)))
    lo, hi = STRATEGY.opening_window
    state = SimpleNamespace(opening=0.5 * (lo + hi), open_switch=False, closed_switch=False, pressure_ok=True)
    session.gripper = SimpleNamespace(read=lambda: state)
    return session


def _step_as_is(monkeypatch: pytest.MonkeyPatch) -> None:
    import ftgrasp.strategy.grasp as grasp_module

    monkeypatch.setattr(grasp_module, "finished", lambda session, step, ok, reason, evidence: StepResult(
        step, ok, reason, evidence))


@pytest.mark.parametrize("axis", list(TABLE_3_1))
def test_a_seated_lug_read_just_past_a_bound_is_taken_within_the_allowance_and_refused_past_it(
        axis: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A lug on a bound reads a few hundredths of a millimetre or degree either side of it (0.003-0.08 mm and
    0.01-0.04° on the twin's corners): two thirds of the allowance past the bound is taken, one and a third
    refused, and the reason names the bound and the allowance."""
    from ftgrasp.strategy.grasp import verify

    _step_as_is(monkeypatch)
    assert STRATEGY.tolerance_allowance.model_dump() == pytest.approx(ALLOWANCE)
    centred = StepResult("center", True, "settled", {})
    for sign in (1.0, -1.0):
        near = verify(_seated_on({axis: sign * (TABLE_3_1[axis] + 2 / 3 * ALLOWANCE[axis])}), centred)
        assert near.ok, near.reason
        past = verify(_seated_on({axis: sign * (TABLE_3_1[axis] + 4 / 3 * ALLOWANCE[axis])}), centred)
        assert not past.ok and past.reason.startswith(f"implausible pose change: {axis} "), past.reason
        assert "allowance" in past.reason


def test_a_levelled_top_read_just_past_the_height_bound_is_taken_within_the_allowance(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The same for the levelled check's height: a level top (nothing to widen the bound by) 0.1 mm past Table
    3.1's 0.25 in is taken, 0.2 mm past it refused."""
    _step_as_is(monkeypatch)
    for sign in (1.0, -1.0):
        level = dict.fromkeys(TABLE_3_1, 0.0)
        assert check_contact(_levelled_on({**level, "dz": sign * (TABLE_3_1["dz"] + 0.1e-3)})).ok
        past = check_contact(_levelled_on({**level, "dz": sign * (TABLE_3_1["dz"] + 0.2e-3)}))
        assert not past.ok and "dz" in past.reason and "0.15 mm allowance" in past.reason, past.reason


def test_a_zero_tilt_tolerance_refuses_any_tilt_and_takes_none() -> None:
    from ftgrasp.strategy.grasp import top_within

    tol = {**STRATEGY.tolerances.model_dump(), "ry": 0.0}
    assert top_within({"rx": 0.0, "ry": 0.0, "dz": 0.0}, tol)[1] is not None
    assert top_within({"rx": 0.0, "ry": math.radians(1.0), "dz": 0.0}, {**tol, "rz": 0.0})[1] is None
    assert top_within({"rx": math.nan, "ry": 0.0, "dz": 0.0}, tol)[1] is None


def test_the_seat_lift_window_splits_a_seated_lift_from_none() -> None:
    tol = seat_lift_tolerance(STRATEGY)
    assert tol == pytest.approx(0.15e-3)  # the twin lug's fit (drivers.twin.lug.LugOptions.fit): 0.15 mm
    assert STRATEGY.seat_offset - tol > 0.0  # an unlifted tool (0) is outside the window
    small_gap = STRATEGY.model_copy(update={"seat_offset": 0.2e-3})
    assert seat_lift_tolerance(small_gap) == pytest.approx(0.1e-3)  # a smaller gap: never more than half of it


def test_the_lines_for_people_name_the_lug_error_and_what_decided_verify() -> None:
    steps = [StepResult("check contact", True, "within the design's tolerances",
                        {"dz_mm": 4.87, "rx_deg": 8.49, "ry_deg": 5.69, "dx_mm": None, "checked": ["dz", "rx", "ry"]}),
             StepResult("verify", True, "seated", {"opening_mm": None, "seat_lift_mm": 0.51,
                                                   "decided_by": ["switches", "seat lift", "wrench settled"]})]
    lines = steps_lines(steps)
    assert lines[0] == ("check contact: ok (within the design's tolerances, lug error dz +4.87 mm, rx +8.49 deg, "
                        "ry +5.69 deg in the nominal lug frame)")
    assert lines[1] == "verify: ok (seated, seat lift 0.51 mm; decided by switches, seat lift, wrench settled)"
