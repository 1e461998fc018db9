"""Making contact without the overshoot (ftgrasp/control/contact.py, the budget schedule in
ftgrasp/control/translational.py): the peak law, the force-rise detector, the force-regulated hold.

The plant here is a stiff wall seen through a sensor a whole number of ticks late: the tool goes where the
setpoint says (an ideal arm), the wall pushes back K·(x − x_wall) (N), and each tick's reading is the force of
``delay`` ticks before, plus white noise. Everything is closed-form, so the numbers below follow from the law
F_peak ≈ F_d + K·v·T_d (a stop-on-detection approach: the force at which contact is declared plus the stiffness
times the travel before the setpoint stands still).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
import pytest

from ftgrasp.control.base import Finished, Step, Tick
from ftgrasp.control.contact import ContactBudget, ContactDetector, ContactHold, window_time
from ftgrasp.control.translational import ApproachSchedule, TranslationalAccommodation

PERIOD = 0.028  # s: the testbed's loop (thesis §6.1.1)
FTU = 1.3901  # N: the LORD sensor's count (thesis §6.1.3)
THRESHOLD = 50 * FTU  # FOR_THRESHOLD (thesis appendix)


class Wall:
    """An ideal arm before a wall at ``x_wall`` (m along u) of stiffness ``k``, read ``delay`` ticks late."""

    def __init__(self, k: float, x_wall: float, delay: int, noise: float = 0.0, seed: int = 0) -> None:
        self.k, self.x_wall, self.delay = k, x_wall, delay
        self.x = 0.0
        self.readings: deque[float] = deque([0.0] * (delay + 1), maxlen=delay + 1)
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.peak = 0.0

    def force(self) -> float:
        return self.k * max(0.0, self.x - self.x_wall)

    def tick(self) -> float:
        """The pressing force the sensor hands over this tick (N)."""
        f = self.force()
        self.peak = max(self.peak, f)
        self.readings.append(f)
        return self.readings[0] + (self.rng.normal(0.0, self.noise) if self.noise else 0.0)


def run(motion, wall: Wall, ticks: int) -> tuple[Finished | None, int]:
    """Step ``motion`` against ``wall`` (u = +z of the tool); returns its end and the ticks taken."""
    p, r = np.zeros(3), np.zeros(3)
    for i in range(ticks):
        reading = wall.tick()
        tick = Tick(i, PERIOD, np.array([0.0, 0.0, -reading, 0.0, 0.0, 0.0]), p.copy(), r.copy(),
                    p_measured=p.copy(), sample_age=wall.delay * PERIOD, new_sample=True)
        out = motion.step(tick)
        if isinstance(out, Finished):
            return out, i
        assert isinstance(out, Step)
        p += out.dp
        r += out.dr
        wall.x = float(p[2])
    return None, ticks


# --- the peak law --------------------------------------------------------------------------------------------
def test_without_a_filter_the_peak_is_the_threshold_plus_k_v_t() -> None:
    """F_peak = F_d + K·v·(age + phase·T): 3e6 N/m at 3.6 mm/s for 7.5 + 14 ms over a 69.5 N threshold."""
    b = ContactBudget(peak_force=121.6, stiffness=3e6, period=PERIOD, min_speed=1e-4, max_speed=0.0036)
    expected = THRESHOLD + 3e6 * 0.0036 * (0.0075 + 0.5 * PERIOD)
    assert b.peak(0.0036, THRESHOLD, 0.0075, 0.0) == pytest.approx(expected, rel=1e-12)
    # the arm's lead adds K times the distance it still travels: 10 µm into 3e6 N/m is 30 N
    assert b.peak(0.0036, THRESHOLD, 0.0075, 0.0, arm_offset=10e-6) == pytest.approx(expected + 30.0, rel=1e-9)


def test_a_filter_shows_a_ramp_late_by_its_lag_and_a_small_force_sooner_than_that() -> None:
    """A window of twice the lag L averages a ramp r·t: its output is r·t²/(4L) while the window fills (t < 2L,
    up to r·L) and r·(t − L) after. 400 N at 10.8 kN/s (3e6 N/m at 3.6 mm/s) behind the LORD window's 18 ms lag
    (r·L = 194 N): the ramp law; 3 N at 210 N/s (r·L = 3.8 N; the budget's slow speed into 3e6 N/m): the window still
    filling, √(4·L·F/r); the two agree where they meet, at r·L."""
    assert window_time(400.0, 10800.0, 0.018) == pytest.approx(400.0 / 10800.0 + 0.018, rel=1e-12)
    assert window_time(3.0, 210.0, 0.018) == pytest.approx(math.sqrt(4 * 0.018 * 3.0 / 210.0), rel=1e-12)
    assert window_time(10800.0 * 0.018, 10800.0, 0.018) == pytest.approx(2 * 0.018, rel=1e-9)
    assert window_time(5.0, 210.0, 0.0) == pytest.approx(5.0 / 210.0, rel=1e-12)


def test_the_contact_speed_puts_the_worst_case_peak_on_the_budget() -> None:
    b = ContactBudget(peak_force=121.6, stiffness=3e6, period=PERIOD, min_speed=1e-5, max_speed=0.018)
    v = b.speed(5.0, 0.0075, 0.018)
    assert 1e-5 < v < 0.018
    assert b.peak(v, 5.0, 0.0075, 0.018, phase=1.0) == pytest.approx(121.6, rel=1e-6)
    # a softer contact allows more speed, up to the nominal; a budget below the arm's lead leaves the slowest
    assert b.speed(5.0, 0.0075, 0.018) < ContactBudget(121.6, 2e5, PERIOD, 1e-5, 0.018).speed(5.0, 0.0075, 0.018)
    assert ContactBudget(121.6, 2e4, PERIOD, 1e-5, 0.0036).speed(5.0, 0.0075, 0.018) == 0.0036
    assert b.speed(5.0, 0.0075, 0.018, arm_offset=50e-6) == 1e-5  # 50 µm into 3e6 N/m is 150 N alone


# --- the detector --------------------------------------------------------------------------------------------
def test_the_detector_stays_silent_on_noise_and_fires_on_a_rise() -> None:
    """Six standard deviations of Gaussian noise are crossed about once in 1e9 samples (two-sided 2e-9): none in
    20,000 ticks (9 min at 28 ms) of the testbed's 1 FTU of noise; a 10 FTU rise fires on its first sample."""
    rng = np.random.default_rng(7)
    d = ContactDetector(sigmas=6.0, floor=FTU, window=32)
    assert not any(d.update(float(x), True) for x in rng.normal(0.0, FTU, 20_000))
    assert d.threshold == pytest.approx(6.0 * FTU, rel=0.5)
    assert d.update(10 * FTU + d.mean, True)


def test_the_detector_waits_for_its_window_and_counts_only_new_samples() -> None:
    d = ContactDetector(sigmas=6.0, floor=5.0, window=32)
    assert math.isinf(d.threshold) and not d.update(1000.0, True)  # nothing known of the noise yet
    d = ContactDetector(sigmas=6.0, floor=5.0, window=32)
    for _ in range(40):
        d.update(0.0, True)
    assert d.threshold == 5.0  # a noiseless signal: the floor
    assert not d.update(50.0, False)  # a repeated sample is no evidence
    assert d.update(50.0, True)


def hold_on(hold: ContactHold, wall: Wall, ticks: int = 400) -> tuple[Finished | None, float]:
    """Step ``hold`` against ``wall`` from where the tool is (the hold's moves are relative to its start): its end
    (None: still holding after ``ticks``) and the highest stiffness it used on the way."""
    x0 = wall.x
    p, r = np.zeros(3), np.zeros(3)
    highest = hold.stiffness
    for i in range(ticks):
        reading = wall.tick()
        tick = Tick(i, PERIOD, np.array([0.0, 0.0, -reading, 0, 0, 0], dtype=float), p.copy(), r.copy(),
                    p_measured=p.copy(), new_sample=True)
        out = hold.step(tick)
        highest = max(highest, hold.stiffness)
        if isinstance(out, Finished):
            return out, highest
        p += out.dp
        wall.x = x0 + float(p[2])
    return None, highest


# --- the hold ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("k_true", "k_prior"), [(3e6, 3e6), (2e5, 3e6), (3e6, 3e5)])
def test_the_hold_settles_on_its_force_learns_the_stiffness_and_does_not_wind_up(k_true: float,
                                                                               k_prior: float) -> None:
    """From a contact pressed to 3 × the threshold (the testbed's overshoot, §6.5.2) on a wall read two ticks
    late, with the prior stiffness right or 15× or 10× off: the hold ends within its 10 % band of 50 FTU, its
    held samples within 25 % of it, the stiffness measured within 5 % (noise 0.3 N on tens of newtons)."""
    wall = Wall(k_true, 0.0, delay=2, noise=0.3, seed=3)
    wall.x = 3 * THRESHOLD / k_true
    for _ in range(3):
        wall.tick()
    hold = ContactHold((0, 0, 1), THRESHOLD, k_prior, wait=3, tolerance=0.1 * THRESHOLD, samples=40,
                       max_step=0.0007, max_ticks=400, min_force=5.0)
    end, _ = hold_on(hold, wall)
    assert end is not None and end.ok, end
    assert abs(wall.force() - THRESHOLD) <= 0.1 * THRESHOLD + 1.0
    assert hold.peak_hold <= 1.25 * THRESHOLD
    assert len(hold.collected) == 40
    assert hold.learned == pytest.approx(k_true, rel=0.05)
    assert hold.overshoot_stiffness is None  # no step went past its aim twice in a row: the fitted slope rules


class SlidingFoot(Wall):
    """A foot on a sloped edge that slides down it as the load grows: each newton of new peak force lets the wall
    give way ``kappa`` (m/N), up to ``slide`` (m) in all, where the foot comes to rest; below the peak reached it
    is a plain wall of stiffness ``k``."""

    def __init__(self, k: float, kappa: float, slide: float, **kw: Any) -> None:
        super().__init__(k, 0.0, **kw)
        self.kappa, self.slide, self.f_max = kappa, slide, 0.0

    def force(self) -> float:
        f = self.k * max(0.0, self.x - self.x_wall)
        if f <= self.f_max:
            return f
        start = self.x_wall - min(self.slide, self.kappa * self.f_max)  # where the wall stood before any slide
        f = self.k * (self.x - start) / (1.0 + self.k * self.kappa)  # sliding: the wall gives way as it loads
        if self.kappa * f > self.slide:
            f = self.k * (self.x - start - self.slide)  # slid all the way: a wall again
        self.f_max = max(f, self.f_max)
        self.x_wall = start + min(self.slide, self.kappa * self.f_max)
        return self.k * max(0.0, self.x - self.x_wall)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_hold_whose_fitted_stiffness_is_half_the_contacts_does_not_cycle(seed: int) -> None:
    """A foot met on a tilted lug's edge at 22 N slides down it as the load grows, 1.5e-5 m/N, 1 mm in all (at
    67 N), then holds: the twin's lug at a corner of the error box, where 0.14 mm of setpoint moved 16 N (1.1e5
    N/m) and the hold had learned 3.26e4 N/m on the attempt before. The slope fitted over every check, the slide
    included, says about 6e4 N/m, less than half the wall's: sized by it, each step lands as far past the hold's
    50 FTU as it started short, a limit cycle (the error's factor per step is 1 − k_true / k ≤ −1). Two steps past
    their aim in a row raise the stiffness to their secant: the hold settles within half its 3 s budget
    (motions.hold.max_time) and ends within 15 % of the wall's stiffness. Without that it took 2.3–2.8 s to
    settle, or never did."""
    wall = SlidingFoot(1.1e5, 1.5e-5, 1e-3, delay=2, noise=0.7, seed=seed)
    while wall.force() < 22.0:  # the contact declared by the force rise
        wall.x += 1e-7
    for _ in range(3):
        wall.tick()
    hold = ContactHold((0, 0, 1), THRESHOLD, 3.26e4, wait=3, tolerance=0.1 * THRESHOLD, samples=40,
                       max_step=0.5 * 0.25 * PERIOD, max_ticks=round(3.0 / PERIOD) + 41, min_force=5.0,
                       max_in_step=0.0036 * PERIOD)
    end, _ = hold_on(hold, wall)
    assert end is not None and end.ok, end
    assert hold.settled_at is not None and hold.settled_at * PERIOD <= 1.5
    assert hold.stiffness == pytest.approx(1.1e5, rel=0.15)
    assert abs(wall.force() - THRESHOLD) <= 0.1 * THRESHOLD + 2.0


class Vibrating(Wall):
    """A wall of stiffness ``k`` at 0 whose force swings by ``amplitude`` (N) with ``period`` (s) by itself."""

    def __init__(self, k: float, amplitude: float, period: float, **kw: Any) -> None:
        super().__init__(k, 0.0, **kw)
        self.amplitude, self.period, self.ticks = amplitude, period, 0

    def force(self) -> float:
        swing = self.amplitude * math.sin(2 * math.pi * self.ticks * PERIOD / self.period + math.pi / 2)
        return super().force() + swing

    def tick(self) -> float:
        self.ticks += 1
        return super().tick()


def test_a_force_swinging_by_itself_cannot_ratchet_the_holds_stiffness() -> None:
    """A 10 N vibration at 5.9 Hz on the wall (a seventh of the 50 FTU held), whose swing flips sign between the
    hold's checks, three ticks apart, as a limit cycle's would: it may raise the stiffness, but never past 3× the
    prior (here the wall's own, 1.1e5 N/m); unbounded, steps ever smaller against the same swing read as ever
    stiffer, to the 1e8 N/m top of the range, and the hold then never moves."""
    k = 1.1e5
    wall = Vibrating(k, 10.0, 0.17, delay=2, noise=0.7, seed=0)
    wall.x = 1.5 * THRESHOLD / k
    for _ in range(3):
        wall.tick()
    wall.ticks = -1  # the swing's crest on the hold's first tick
    hold = ContactHold((0, 0, 1), THRESHOLD, k, wait=3, tolerance=0.1 * THRESHOLD, samples=40,
                       max_step=0.5 * 0.25 * PERIOD, max_ticks=round(3.0 / PERIOD) + 41, min_force=5.0,
                       max_in_step=0.0036 * PERIOD)
    _, highest = hold_on(hold, wall)
    assert highest <= 3.0 * k * (1 + 1e-9)


def test_a_step_that_lost_the_contact_says_nothing_of_its_stiffness() -> None:
    """A step that ends out of contact (at most the least force a contact point needs, here 5 N) fell short of its
    aim because there was nothing to press, not because the gain was too low: the raised stiffness stays. Let go,
    the fitted slope's smaller stiffness sized the next step in, 0.5 mm at 0.1 mm a tick into a 1.4e6 N/m wall
    read three ticks late, and the force peaked at 603 N, beyond the 400 N force ceiling the loop faults on
    (limits.max_force)."""
    hold = ContactHold((0, 0, 1), THRESHOLD, 1.4e5, wait=4, tolerance=0.1 * THRESHOLD, samples=40,
                       max_step=0.5 * 0.25 * PERIOD, max_ticks=148, min_force=5.0)
    hold.overshoot_stiffness = hold.stiffness = 2.4e5
    hold.learned = 1.4e5
    hold._aim = (0.0, THRESHOLD, 0.0)  # from no force, a step in aimed at the target ...
    hold._travel = 1e-4
    hold._overshot(0.3)  # ... still reads no contact
    assert hold.overshoot_stiffness == 2.4e5 and hold.stiffness == 2.4e5
    hold._aim = (40.0, THRESHOLD, hold._travel)  # in contact, a step that fell short by more than half its way
    hold._travel += 1e-4
    hold._overshot(50.0)
    assert hold.overshoot_stiffness is None and hold.stiffness == 1.4e5  # the fitted slope again


def test_a_hold_that_finds_no_contact_ends_on_its_budget_not_pressing_on() -> None:
    wall = Wall(3e6, 0.01, delay=1)  # the wall 10 mm away: nothing to hold
    hold = ContactHold((0, 0, 1), THRESHOLD, 3e6, wait=2, tolerance=7.0, samples=10, max_step=0.0001,
                       max_ticks=50, min_force=5.0)
    end, _ = run(hold, wall, 100)
    assert end is not None and not end.ok and end.reason == "budget"
    assert "lost" in end.data["note"]


# --- the schedule --------------------------------------------------------------------------------------------
def scheduled(budget: float = 121.6, k: float = 3e6, slow_from: float = 0.040) -> TranslationalAccommodation:
    b = ContactBudget(budget, k, PERIOD, 2e-4, 0.0036)
    sch = ApproachSchedule(free_speed=0.02, slow_from=slow_from, deceleration=0.1, budget=b, filter_delay=0.0)
    return TranslationalAccommodation((0, 0, 1), 0.0036 * PERIOD, THRESHOLD, 0.3, 1e-5, 20_000, schedule=sch,
                                      detector=ContactDetector(6.0, 5.0, 32))


@pytest.mark.parametrize("x_wall", [0.0450, 0.04513, 0.04527, 0.04541])  # four phases of a 28 ms tick
def test_the_scheduled_approach_keeps_the_peak_within_its_budget_and_beats_the_constant_law(x_wall: float) -> None:
    """The wall 45 mm away, 5 mm into the band that starts at 40 mm, 3e6 N/m read one tick late: whatever the
    phase of the touch within a tick, the peak is within the 121.6 N budget (1.75 × 50 FTU), where the thesis's
    constant 3.6 mm/s gives F_thr + K·v·T_d ≥ 69.5 + 3e6 · 0.1 mm = 370 N; and it gets there sooner."""
    wall = Wall(3e6, x_wall, delay=1)
    end, ticks = run(scheduled(), wall, 20_000)
    assert end is not None and end.ok and end.reason == "contact", end
    assert end.data["detected_by"] in ("force rise", "level")
    assert wall.peak <= 121.6
    assert end.data["predicted_peak_worst"] <= 121.6 + 1e-6
    constant = Wall(3e6, x_wall, delay=1)
    thesis = TranslationalAccommodation((0, 0, 1), 0.0036 * PERIOD, THRESHOLD, 0.3, 1e-5, 20_000)
    end_c, ticks_c = run(thesis, constant, 20_000)
    assert end_c is not None and end_c.ok
    assert constant.peak >= 300.0 and ticks < ticks_c


def test_the_schedule_moves_at_its_free_speed_short_of_the_band() -> None:
    approach = scheduled(slow_from=0.040)
    wall = Wall(3e6, 1.0, delay=1)  # out of reach
    p = np.zeros(3)
    for i in range(60):  # 60 ticks at 20 mm/s: 33.6 mm, short of the band less the 2 mm to brake
        out = approach.step(Tick(i, PERIOD, np.zeros(6), p.copy(), np.zeros(3), p_measured=p.copy(),
                                 sample_age=0.0))
        assert isinstance(out, Step)
        if i > 0:
            assert out.dp[2] == pytest.approx(0.02 * PERIOD, rel=1e-9)
        p += out.dp
    assert wall.peak == 0.0
