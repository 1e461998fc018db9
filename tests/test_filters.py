"""Wrench filters: step delays to 90 % (counted, and against their formulas), the Kalman filter against
filterpy, warm-up and reset behaviour, no allocation per tick, and `make_filter` from a profile section."""

from __future__ import annotations

import math
import tracemalloc
from collections.abc import Callable

import numpy as np
import pytest

from ftgrasp.profile import FilterSettings, KalmanSettings
from ftgrasp.sensing.filters import (
    FilterpyKalmanWrench,
    KalmanWrench,
    LowPass,
    NoFilter,
    WindowAverage,
    make_filter,
    steady_state_gain,
)
from ftgrasp.sensing.pipeline import WrenchFilter

try:
    from scipy.linalg import solve_discrete_are
except ImportError:  # scipy comes with filterpy, but the closed form needs nothing
    solve_discrete_are = None

Array = np.ndarray
PERIOD = 0.028  # s, the thesis's control sample (6.1.1)


def dare_gain(F: Array, H: Array, Q: Array, R: Array) -> Array:
    """The steady Kalman gain K = P Hᵀ (H P Hᵀ + R)⁻¹, P the prior covariance solving the filter's discrete
    algebraic Riccati equation P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q (the control DARE of (Fᵀ, Hᵀ))."""
    assert solve_discrete_are is not None
    P = solve_discrete_are(F.T, H.T, Q, R)
    gain: Array = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    return gain


def constant_gain(q: float, r: float, period: float) -> float:
    """The steady gain of the random-walk model in closed form: the scalar DARE P² − Q P − Q R = 0 with Q = qT,
    R = r² gives the prior P = (Q + √(Q² + 4QR))/2, and K = P/(P + R)."""
    Q, R = q * period, r * r
    p_prior = (Q + math.sqrt(Q * Q + 4 * Q * R)) / 2
    return p_prior / (p_prior + R)


def step_response(filt: WrenchFilter, samples: int) -> Array:
    """Outputs (samples × 6) for a unit step on every axis, from rest at 0."""
    filt.reset(np.zeros(6))
    out, x = np.zeros(6), np.ones(6)
    ys = []
    for _ in range(samples):
        filt.update(x, out)
        ys.append(out.copy())
    return np.array(ys)


def samples_to_90(filt: WrenchFilter, limit: int = 10_000) -> int:
    """The 1-based sample at which every axis of a unit step's response (from rest at 0) first reaches 90 %."""
    filt.reset(np.zeros(6))
    out, x = np.zeros(6), np.ones(6)
    for k in range(1, limit + 1):
        filt.update(x, out)
        if np.all(out >= 0.9):
            return k
    raise AssertionError("the step never reached 90 %")


# --- delays --------------------------------------------------------------------------------------------------
def test_window_of_four_reaches_90_percent_at_its_fourth_sample() -> None:
    w = WindowAverage(4)  # the thesis's window filter: the average of the last 4 readings (6.1.1)
    y = step_response(w, 6)[:, 0]
    assert y.tolist() == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]  # k/4 ones in the window at sample k, then all four
    assert samples_to_90(w) == 4 == w.delay_samples


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 10, 16])
def test_window_delay_is_ceil_of_0_9_n(n: int) -> None:
    w = WindowAverage(n)
    assert samples_to_90(w) == w.delay_samples == math.ceil(0.9 * n)


def test_no_filter_passes_the_step_at_once() -> None:
    assert samples_to_90(NoFilter()) == NoFilter.delay_samples == 1


@pytest.mark.parametrize(("cutoff", "period"), [(5.0, 0.028), (1.0, 0.028), (2.0, 0.01), (0.5, 0.001), (20, 0.028)])
def test_low_pass_delay_matches_its_formula(cutoff: float, period: float) -> None:
    lp = LowPass(cutoff, period)
    alpha = 1.0 - math.exp(-2 * math.pi * cutoff * period)
    assert lp.alpha == pytest.approx(alpha, rel=1e-15)
    assert samples_to_90(lp) == lp.delay_samples == math.ceil(math.log(0.1) / math.log(1 - alpha))
    y = step_response(LowPass(cutoff, period), 5)[:, 0]
    assert y == pytest.approx([1 - (1 - alpha) ** k for k in range(1, 6)], rel=1e-12)


def test_low_pass_default_delay_is_three_samples() -> None:
    cutoff = FilterSettings().cutoff  # the profile's default, 5 Hz
    # α = 1 − e^(−2π·5·0.028) = 0.585; ln 0.1 / ln(1 − α) = 2.62, so the third sample: 84 ms at 28 ms
    assert LowPass(cutoff, PERIOD).delay_samples == math.ceil(math.log(0.1) / (-2 * math.pi * cutoff * PERIOD)) == 3


@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (0.1, 2.0), (50.0, 0.5), (1e-3, 1.0)])
def test_constant_kalman_delay_matches_the_steady_state_gain_formula(q: float, r: float) -> None:
    period = PERIOD
    gain = constant_gain(q, r, period)
    kf = KalmanWrench(period, "constant", q, r)
    assert kf.gain[0] == pytest.approx(np.full(6, gain), rel=1e-12)
    expected = math.ceil(math.log(0.1) / math.log(1 - gain))
    assert samples_to_90(kf) == kf.delay_samples == expected
    assert samples_to_90(FilterpyKalmanWrench(period, "constant", q, r)) == expected


def test_default_kalman_settings_give_fourteen_samples() -> None:
    defaults = KalmanSettings()  # the profile's: q = 1, r = 1 (SI)
    q, r = defaults.process_noise, defaults.measurement_noise
    kf = make_filter(FilterSettings(kind="kalman", kalman=defaults), PERIOD)
    assert isinstance(kf, KalmanWrench) and kf.model == "constant"
    assert kf.gain == pytest.approx(KalmanWrench(PERIOD).gain)  # KalmanWrench's own defaults are the profile's
    # The expected gain from the Riccati equation itself (scipy's solver when there is scipy, else the closed
    # form of the scalar one): Q = qT = 0.028, R = 1 → P⁻ = 0.1819, K = 0.1539.
    if solve_discrete_are is not None:
        F, H = np.eye(1), np.eye(1)
        expected = float(dare_gain(F, H, np.array([[q * PERIOD]]), np.array([[r * r]]))[0, 0])
        assert expected == pytest.approx(constant_gain(q, r, PERIOD), rel=1e-12)
    else:
        expected = constant_gain(q, r, PERIOD)
    assert kf.gain[0] == pytest.approx(np.full(6, expected), rel=1e-9)  # the solvers agree to rounding
    # ln 0.1 / ln(1 − 0.1539) = 13.8: the 14th sample, 392 ms at 28 ms (the KalmanWrench docstring's figure)
    assert kf.delay_samples == math.ceil(math.log(0.1) / math.log(1 - expected)) == 14


@pytest.mark.skipif(solve_discrete_are is None, reason="needs scipy's DARE solver")
@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (100.0, 1.0), (0.01, 0.5)])
def test_rate_kalman_gain_solves_the_riccati_equation(q: float, r: float) -> None:
    from ftgrasp.sensing.filters import kalman_model

    F, H, Q, R = kalman_model("rate", PERIOD, q, r)
    kf = KalmanWrench(PERIOD, "rate", q, r)
    # rel 1e-9: the two solvers (doubling here, Schur vectors in scipy) agree to well inside this
    assert kf.gain == pytest.approx(np.tile(dare_gain(F, H, Q, R), (1, 6)), rel=1e-9)


@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (100.0, 1.0), (0.01, 0.5)])
def test_rate_kalman_delay_is_what_its_step_response_shows(q: float, r: float) -> None:
    kf = KalmanWrench(0.028, "rate", q, r)
    assert samples_to_90(kf) == kf.delay_samples
    assert samples_to_90(FilterpyKalmanWrench(0.028, "rate", q, r)) == kf.delay_samples


# --- the Kalman filter against filterpy ----------------------------------------------------------------------
@pytest.mark.parametrize("model", ["constant", "rate"])
def test_kalman_equals_filterpy_on_noisy_data(model: str) -> None:
    rng = np.random.default_rng(4)
    q = [1.0, 2.0, 0.5, 0.01, 0.02, 0.03]
    r = [1.4, 1.4, 1.4, 0.06, 0.06, 0.06]
    ours, ref = KalmanWrench(0.028, model, q, r), FilterpyKalmanWrench(0.028, model, q, r)  # type: ignore[arg-type]
    a, b = np.zeros(6), np.zeros(6)
    worst = 0.0
    for k in range(400):
        x = rng.normal(size=6) * np.array(r) + (30.0 if k > 150 else 0.0) + 0.05 * k
        ours.update(x, a)
        ref.update(x, b)
        worst = max(worst, float(np.max(np.abs(a - b))))
    # the same arithmetic in another order: float64 rounding (2e-16 of values up to ~60) stays far below this
    assert worst < 1e-12


@pytest.mark.parametrize("model", ["constant", "rate"])
def test_steady_gain_is_the_limit_of_filterpy_from_a_large_covariance(model: str) -> None:
    from filterpy.kalman import KalmanFilter

    from ftgrasp.sensing.filters import kalman_model

    F, H, Q, R = kalman_model(model, 0.028, 3.0, 0.7)  # type: ignore[arg-type]
    kf = KalmanFilter(dim_x=F.shape[0], dim_z=1)
    kf.F, kf.H, kf.Q, kf.R = F, H, Q, R
    kf.P *= 1e6
    for _ in range(3000):
        kf.predict()
        kf.update(np.array([[0.0]]))
    gain, cov = steady_state_gain(model, 0.028, 3.0, 0.7)  # type: ignore[arg-type]
    # 3000 Riccati steps from P = 1e6 converge geometrically: what is left is rounding, far inside 1e-9
    assert np.asarray(kf.K) == pytest.approx(gain, rel=1e-9)
    assert np.asarray(kf.P) == pytest.approx(cov, rel=1e-9)


def test_rate_kalman_follows_a_ramp_without_lag_and_constant_lags() -> None:
    period, slope = 0.028, 10.0  # N/s
    rate, const = KalmanWrench(period, "rate"), KalmanWrench(period, "constant")
    a, b = np.zeros(6), np.zeros(6)
    for k in range(600):
        x = np.full(6, slope * k * period)
        rate.update(x, a)
        const.update(x, b)
    truth = slope * 599 * period
    gain = float(const.gain[0, 0])
    assert a[0] == pytest.approx(truth, abs=1e-9)
    assert truth - b[0] == pytest.approx(slope * period * (1 - gain) / gain, rel=1e-9)  # the first-order lag


# --- warm-up, reset, long runs -------------------------------------------------------------------------------
def test_fresh_window_averages_what_has_come() -> None:
    w, out = WindowAverage(4), np.zeros(6)
    got = []
    for v in (1.0, 2.0, 3.0, 4.0, 5.0):
        w.update(np.full(6, v), out)
        got.append(out[0])
    assert got == [1.0, 1.5, 2.0, 2.5, 3.5]  # the mean of the k values so far, then of 2..5: 14 / 4


@pytest.mark.parametrize("make", [lambda: LowPass(5, 0.028), lambda: KalmanWrench(0.028),
                                  lambda: KalmanWrench(0.028, "rate")])
def test_fresh_filters_start_at_their_first_sample(make: Callable[[], WrenchFilter]) -> None:
    f, out = make(), np.zeros(6)
    x = np.arange(6.0) + 10
    f.update(x, out)
    assert out.tolist() == x.tolist()
    f.update(x, out)
    assert out == pytest.approx(x, abs=1e-12)


def test_window_running_sum_does_not_drift() -> None:
    rng = np.random.default_rng(1)
    w, out = WindowAverage(7), np.zeros(6)
    xs = rng.normal(size=(20_003, 6)) * 1e3 + 5e4
    for x in xs:
        w.update(x, out)
    # a running sum of 7 values near 5e4 (~3.5e5) has an ulp of 6e-11: abs 1e-10 is about two of them, after
    # 20,000 additions and subtractions; a drifting sum would be off by thousands of ulps
    assert out == pytest.approx(xs[-7:].mean(axis=0), rel=1e-15, abs=1e-10)


def test_update_may_write_into_its_input() -> None:
    for make in (lambda: WindowAverage(3), lambda: LowPass(2, 0.028), lambda: KalmanWrench(0.028, "rate")):
        a, b = make(), make()
        a.reset(np.zeros(6))
        b.reset(np.zeros(6))
        for v in (1.0, 2.0, 4.0):
            x, out = np.full(6, v), np.zeros(6)
            b.update(x, out)
            a.update(x, x)  # the pipeline may pass the same buffer
            assert x.tolist() == out.tolist()


# --- allocation ---------------------------------------------------------------------------------------------
def _peak(fn: Callable[[], object], calls: int = 500) -> int:
    fn()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        start = tracemalloc.get_traced_memory()[0]
        for _ in range(calls):
            fn()
        return tracemalloc.get_traced_memory()[1] - start
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("make", [NoFilter, lambda: WindowAverage(4), lambda: LowPass(5, 0.028),
                                  lambda: KalmanWrench(0.028), lambda: KalmanWrench(0.028, "rate")])
def test_update_allocates_nothing(make: Callable[[], WrenchFilter]) -> None:
    f, x, out = make(), np.linspace(1, 2, 6), np.zeros(6)
    baseline = _peak(lambda: None)
    # A (6,) temporary costs ~160 bytes of traced memory; the loop itself costs the baseline.
    assert _peak(lambda: f.update(x, out)) <= baseline


# --- from a profile -----------------------------------------------------------------------------------------
def test_make_filter_builds_what_the_profile_asks_for() -> None:
    assert make_filter(FilterSettings(kind="none"), 0.028) is None
    w = make_filter(FilterSettings(kind="window", window=6), 0.028)
    assert isinstance(w, WindowAverage) and w.n == 6
    lp = make_filter(FilterSettings(kind="lowpass", cutoff="2 Hz"), 0.01)
    assert isinstance(lp, LowPass) and lp.alpha == pytest.approx(1 - math.exp(-2 * math.pi * 2 * 0.01))
    kf = make_filter(FilterSettings(kind="kalman", kalman=KalmanSettings(model="rate", process_noise=4.0,
                                                                         measurement_noise=0.5)), 0.028)
    assert isinstance(kf, KalmanWrench) and kf.model == "rate"
    assert kf.gain == pytest.approx(np.tile(steady_state_gain("rate", 0.028, 4.0, 0.5)[0], (1, 6)))
    assert isinstance(make_filter(FilterSettings(), 0.028), WindowAverage)  # the profile default: LORD's 4


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="window size"):
        WindowAverage(0)
    with pytest.raises(ValueError, match="cutoff"):
        LowPass(0.0, 0.028)
    with pytest.raises(ValueError, match="'constant' or 'rate'"):
        KalmanWrench(0.028, "jerk")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="six"):
        KalmanWrench(0.028, process_noise=[1.0, 2.0])
