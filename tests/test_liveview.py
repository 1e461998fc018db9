"""The live terminal view and the session's observer hook: off a terminal nothing is written, on one it shows
the step and the force against its threshold; observers see every recorded tick and one that raises is dropped."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from ftgrasp.liveview import LiveView
from ftgrasp.profile import Profile, load_profile
from ftgrasp.record import AXES6, read_session
from ftgrasp.session import Session, TickInfo
from ftgrasp.strategy.approach import approach


def sim_profile(*overrides: str) -> Profile:
    return load_profile("sim", ["drivers.ft.options.noise_force=0", "drivers.ft.options.noise_torque=0",
                                *overrides])


def approach_ticks(n: int = 60, peak: float = 70.0) -> list[TickInfo]:
    """An approach: the contact force (−fz) rising linearly to ``peak`` N, with a little torque and lateness."""
    out = []
    for i in range(n):
        f = peak * i / (n - 1)
        w = np.array([0.0, 0.0, -f, 0.01 * f, -0.005 * f, 0.0])
        out.append(TickInfo("approach", 1.0 + 0.028 * i, i, w, 0.05 + (0.9 if i == 17 else 0.0), 0.0421))
    return out


def text_of(view: LiveView) -> str:
    rec = Console(file=io.StringIO(), record=True, width=100)
    rec.print(view.render())
    return rec.export_text()


def test_a_view_off_a_terminal_is_disabled_and_writes_nothing() -> None:
    profile = sim_profile()
    out = io.StringIO()
    view = LiveView(profile, "approach", console=Console(file=out))
    assert view.enabled is False
    with view:
        for info in approach_ticks(500):
            view.observe(info)
    assert out.getvalue() == ""
    assert view.latest is None  # nothing kept either
    # Forced off, even a terminal console gets nothing.
    out2 = io.StringIO()
    forced = LiveView(profile, "approach", console=Console(file=out2, force_terminal=True), enabled=False)
    with forced:
        forced.observe(approach_ticks(2)[1])
    assert out2.getvalue() == ""


def test_an_enabled_view_shows_the_step_the_force_against_its_threshold_and_the_loop() -> None:
    profile = sim_profile()
    assert profile.motions.approach.force_threshold == pytest.approx(69.503, abs=1e-3)
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=100)
    view = LiveView(profile, "grasp", console=console)
    assert view.enabled is True
    assert "waiting for the first tick" in text_of(view)
    with view:
        for info in approach_ticks():
            view.observe(info)
        text = text_of(view)
    assert "grasp" in text and "profile sim" in text
    assert "approach" in text
    assert "70.0 / 69.5 N" in text
    assert "/ 1.765 N·m" in text  # |torque| against motions.level.torque_threshold
    assert "42.1 mm" in text  # the finger opening
    assert "tick 60 (59 in step)" in text
    assert "worst 0.95 ms" in text
    assert "1.65 s" in text  # the step has run 59 ticks of 28 ms
    # Leaving the view stops the display with its last frame written out: later lines are not overdrawn.
    assert not view.showing
    console.print("approach: ok")
    view.stop()  # twice is fine
    written = out.getvalue()
    assert written.endswith("approach: ok\n")
    assert "70.0 / 69.5 N" in written.rsplit("approach: ok", 1)[0]


def test_observers_see_every_recorded_tick(tmp_path: Path) -> None:
    seen: list[TickInfo] = []
    with Session(sim_profile(), "approach", out=tmp_path) as s:
        s.observers.append(seen.append)
        approach(s)
    assert s.folder is not None
    log = read_session(s.folder)
    assert len(seen) == len(log) > 0
    assert [i.motion for i in seen] == log.motion
    assert [i.tick for i in seen] == log.ticks.tolist()
    w = np.array([i.wrench for i in seen])
    for k, axis in enumerate(AXES6):
        np.testing.assert_allclose(w[:, k], log.columns[f"w_{axis}"], rtol=1e-5, atol=1e-12)  # logged to 6 digits
    np.testing.assert_allclose([i.t for i in seen], log.columns["t"], atol=1e-6)
    np.testing.assert_allclose([i.lateness_ms for i in seen], log.columns["lateness_ms"], atol=1e-4)
    # contact was seen: the approach, then the hold at its force (the thesis law on the kinematic cell)
    assert any(-i.wrench[2] > 60.0 for i in seen if i.motion in ("approach", "contact hold"))


def test_an_observer_that_raises_is_removed_and_the_motion_finishes(tmp_path: Path) -> None:
    calls = 0

    def flaky(info: TickInfo) -> None:
        nonlocal calls
        calls += 1
        if calls == 5:
            raise RuntimeError("display went away")

    good: list[TickInfo] = []
    with Session(sim_profile(), "approach", out=tmp_path) as s:
        s.observers.extend([flaky, good.append])
        steps = approach(s)
        assert s.observers == [good.append]
    assert all(st.ok for st in steps)
    assert calls == 5
    assert s.folder is not None
    log = read_session(s.folder)
    assert log.summary is not None and log.summary["ok"] is True and log.summary["fault"] is None
    assert len(log) == sum(m["ticks"] for m in log.summary["motions"]) == len(good)
    errors = [e for e in log.events if e["kind"] == "observer error"]
    assert len(errors) == 1 and errors[0]["error"] == "display went away"
