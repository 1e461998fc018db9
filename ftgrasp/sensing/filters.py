"""Wrench filters for the compute step: window average, first-order low-pass and a steady-state Kalman filter.

Every filter implements the pipeline's `WrenchFilter` protocol (``update(x, out)``, ``reset(x)``) on (6,) wrenches
(fx, fy, fz, tx, ty, tz; N, N·m), treats the six axes independently, and allocates nothing per tick: its state
lives in arrays made in ``__init__`` and every update writes with ``out=``.

State conventions, the same for every filter:

- a fresh filter starts at its first sample (no transient from zero): the window averages what has come so far,
  the low-pass and the Kalman filter take the first sample as their state;
- ``reset(x)`` puts the filter at rest at ``x``, as if it had been fed ``x`` for ever. The pipeline calls
  ``reset(0)`` after taking a bias, so the next contact is a step from zero.

Delay. Each filter's ``delay_samples`` is the number of samples a unit step (from rest at 0, step at the first
sample) takes to reach 90 % of its height: the sample that first reaches it counts, so an unfiltered signal has
delay 1. At the default 28 ms period one sample is 28 ms.

Thesis 6.5.1: the LORD sensor's own window filter (size 4) roughly halved the free-space force spikes, at the
cost of this delay. That filter ran inside the sensor controller at 83 Hz; `WindowAverage` here runs at whatever
rate the control loop updates it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ftgrasp.profile import FilterSettings
    from ftgrasp.sensing.pipeline import WrenchFilter

Array = NDArray[np.float64]

__all__ = [
    "FilterpyKalmanWrench",
    "KalmanWrench",
    "LowPass",
    "NoFilter",
    "WindowAverage",
    "kalman_model",
    "make_filter",
    "steady_state_gain",
]

_LEVEL = 0.9  # the step-response level the delays are quoted at


def _step_delay(alpha: float) -> int:
    """Samples for y_k = 1 − (1 − α)^k to reach 90 %: ceil(ln 0.1 / ln(1 − α)) (1 for α = 1)."""
    if alpha >= 1.0:
        return 1
    k = max(1, math.ceil(math.log(1.0 - _LEVEL) / math.log(1.0 - alpha)))
    # ceil of a quotient of logs can land one off when the quotient is within rounding of an integer.
    while k > 1 and 1.0 - (1.0 - alpha) ** (k - 1) >= _LEVEL:
        k -= 1
    while 1.0 - (1.0 - alpha) ** k < _LEVEL:
        k += 1
    return k


class NoFilter:
    """The identity: ``out = x``. Delay 1 sample (the step's own sample is already at 100 %)."""

    delay_samples = 1

    def update(self, x: Array, out: Array) -> None:
        np.copyto(out, x)

    def reset(self, x: Array) -> None:
        pass


class WindowAverage:
    """The mean of the last ``n`` samples, as the LORD wrist sensor's window filter (thesis 6.5.1: n = 4).

    A ring buffer of n × 6 samples; until n samples have come it averages the ones it has. Delay: a unit step
    reaches 100 % at its n-th sample, and 90 % first at sample ceil(0.9·n) — the 4th for n = 4 (3/4 = 75 % at
    the 3rd). Its group delay, the lag of a ramp, is (n − 1)/2 samples (42 ms for n = 4 at 28 ms).
    """

    def __init__(self, n: int = 4) -> None:
        if n < 1:
            raise ValueError(f"window size must be at least 1, got {n}")
        self.n = n
        self._buf = np.zeros((n, 6))
        self._rows = [self._buf[i] for i in range(n)]  # views made once: indexing per tick would allocate
        self._tail = self._rows[1:]
        # 1/k as 0-d arrays: a Python float operand makes numpy build a temporary array on every call.
        self._inv = [np.array(1.0 / k) for k in range(1, n + 1)]
        self._sum = np.zeros(6)
        self._next = 0
        self._count = 0

    @property
    def delay_samples(self) -> int:
        return math.ceil(_LEVEL * self.n - 1e-12)

    def update(self, x: Array, out: Array) -> None:
        row = self._rows[self._next]
        if self._count < self.n:
            self._count += 1
            np.add(self._sum, x, out=self._sum)
        else:
            # A running sum: add the new sample, drop the oldest ...
            np.add(self._sum, x, out=self._sum)
            np.subtract(self._sum, row, out=self._sum)
        np.copyto(row, x)
        self._next += 1
        if self._next == self.n:
            self._next = 0
            self._refresh()  # ... and re-add the buffer once per wrap, so rounding never accumulates
        np.multiply(self._sum, self._inv[self._count - 1], out=out)

    def _refresh(self) -> None:
        # Called only with the buffer full (at a wrap the n-th sample has come; reset fills it).
        np.copyto(self._sum, self._rows[0])
        for row in self._tail:
            np.add(self._sum, row, out=self._sum)

    def reset(self, x: Array) -> None:
        for row in self._rows:
            np.copyto(row, x)
        self._next = 0
        self._count = self.n
        self._refresh()


class LowPass:
    """First-order low-pass, y_k = y_{k−1} + α (x_k − y_{k−1}), with the exact discretisation of 1/(τs + 1).

    α = 1 − exp(−2π f_c T) for cutoff ``cutoff_hz`` (Hz) and sample period ``period_s`` (s): the continuous
    filter's step response sampled exactly. Delay: 1 − (1 − α)^k ≥ 0.9 first at k = ceil(ln 0.1 / ln(1 − α))
    = ceil(ln 10 / (2π f_c T)); 3 samples (84 ms) at 5 Hz and 28 ms.
    """

    def __init__(self, cutoff_hz: float, period_s: float) -> None:
        if not (cutoff_hz > 0 and math.isfinite(cutoff_hz)):
            raise ValueError(f"cutoff must be a positive frequency in Hz, got {cutoff_hz}")
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period must be positive (s), got {period_s}")
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period_s)
        self._alpha = np.array(self.alpha)  # 0-d: a float operand would allocate a temporary per call
        self._y = np.zeros(6)
        self._tmp = np.zeros(6)
        self._started = False

    @property
    def delay_samples(self) -> int:
        return _step_delay(self.alpha)

    def update(self, x: Array, out: Array) -> None:
        if not self._started:
            np.copyto(self._y, x)
            self._started = True
        else:
            np.subtract(x, self._y, out=self._tmp)
            np.multiply(self._tmp, self._alpha, out=self._tmp)
            np.add(self._y, self._tmp, out=self._y)
        np.copyto(out, self._y)

    def reset(self, x: Array) -> None:
        np.copyto(self._y, x)
        self._started = True


# --- Kalman ------------------------------------------------------------------------------------------------
KalmanModel = Literal["constant", "rate"]


def kalman_model(model: KalmanModel, period: float, process_noise: float,
                 measurement_noise: float) -> tuple[Array, Array, Array, Array]:
    """(F, H, Q, R) of one axis, in filterpy's conventions.

    ``constant``: the wrench is a random walk, state (w); F = [1], Q = q·T.
    ``rate``: the wrench and its rate, state (w, ẇ); F = [[1, T], [0, 1]], Q = q·[[T³/3, T²/2], [T²/2, T]]
    (`filterpy.common.Q_continuous_white_noise`).
    q = ``process_noise`` is the density of the white noise driving the highest derivative (N²/s for a constant
    force, N²/s³ for a rate; N·m in place of N for torques); R = ``measurement_noise``² (the per-sample std, N or
    N·m). H picks the wrench.
    """
    if period <= 0 or process_noise <= 0 or measurement_noise <= 0:
        raise ValueError("Kalman period, process_noise and measurement_noise must be positive")
    R = np.array([[measurement_noise**2]])
    if model == "constant":
        return np.eye(1), np.eye(1), np.array([[process_noise * period]]), R
    if model == "rate":
        from filterpy.common import Q_continuous_white_noise  # only the Kalman filter needs filterpy

        F = np.array([[1.0, period], [0.0, 1.0]])
        Q = np.asarray(Q_continuous_white_noise(dim=2, dt=period, spectral_density=process_noise), dtype=float)
        return F, np.array([[1.0, 0.0]]), Q, R
    raise ValueError(f"Kalman model must be 'constant' or 'rate', got {model!r}")


def _prior_covariance(F: Array, H: Array, Q: Array, R: Array) -> Array:
    """The steady prior covariance P of P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q.

    Structure-preserving doubling (Chu, Fan & Lin 2005) on the dual control Riccati equation (A = Fᵀ, B = Hᵀ):
    quadratic convergence, a dozen 2×2 iterations where plain Riccati iteration needs thousands for small gains.
    """
    n = F.shape[0]
    eye = np.eye(n)
    A = F.T.copy()
    G = H.T @ np.linalg.solve(R, H)
    X = Q.copy()
    for _ in range(100):
        W = np.linalg.solve(eye + G @ X, eye)  # (I + G X)⁻¹
        A_next = A @ W @ A
        G_next = G + A @ W @ G @ A.T
        X_next = X + A.T @ X @ W @ A
        done = np.allclose(X_next, X, rtol=1e-15, atol=0.0)
        A, G, X = A_next, G_next, X_next
        if done:
            break
    P: Array = 0.5 * (X + X.T)
    return P


def steady_state_gain(model: KalmanModel, period: float, process_noise: float,
                      measurement_noise: float) -> tuple[Array, Array]:
    """(K, P⁺): the steady Kalman gain (n×1) and posterior covariance (n×n) of one axis.

    For ``constant`` this is the closed form P⁻ = (Q + √(Q² + 4QR))/2, K = P⁻/(P⁻ + R) with Q = qT, R = r²:
    the filter is then a first-order low-pass with α = K.
    """
    F, H, Q, R = kalman_model(model, period, process_noise, measurement_noise)
    P = _prior_covariance(F, H, Q, R)
    K: Array = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    P_post: Array = (np.eye(F.shape[0]) - K @ H) @ P
    return K, P_post


def _per_axis(value: float | Sequence[float], name: str) -> list[float]:
    values = [float(value)] * 6 if isinstance(value, int | float) else [float(v) for v in value]
    if len(values) != 6:
        raise ValueError(f"{name} must be one number or six (one per axis), got {len(values)}")
    return values


class KalmanWrench:
    """Six independent steady-state Kalman filters, one per wrench axis (model: `kalman_model`).

    The gain is the steady-state one (`steady_state_gain`), fixed at construction; the filter starts with its
    covariance at that steady state (first sample taken as the state, rate 0), so it *is* the Kalman filter that
    filterpy runs from P = P⁺ — `FilterpyKalmanWrench`, the reference the tests hold it to (1e-12).

    Why not run filterpy each tick: measured on the development machine (2 cores, Python 3.11, numpy 2.4,
    filterpy 2.0; medians, shared machine, so ranges over runs), six filterpy ``KalmanFilter`` objects take
    95–175 µs per tick (constant) and 110–195 µs (rate); one 6-state filterpy filter 19–23 µs, and it
    allocates on every call. The compute tick's whole budget is 50 µs. This hand-written steady update takes
    1.2–2.2 µs (constant) and 2.4–4.1 µs (rate) for all six axes, and allocates nothing.

    Per step:  x⁻ = F x;  e = z − H x⁻;  x = x⁻ + K e;  out = H x.
    ``constant`` is the low-pass y += K (z − y). Delay (``delay_samples``): for ``constant``
    ceil(ln 0.1 / ln(1 − K)); for ``rate`` the first sample of the simulated step response at or above 90 %
    (the rate model overshoots). Defaults (q = 1, r = 1, T = 28 ms): K = 0.154 and 14 samples (constant);
    K = (0.092, 0.159 /s) and 14 samples (rate).

    ``process_noise`` and ``measurement_noise`` are one number for all axes or six (forces N, torques N·m).
    """

    def __init__(self, period: float, model: KalmanModel = "constant",
                 process_noise: float | Sequence[float] = 1.0,
                 measurement_noise: float | Sequence[float] = 1.0) -> None:
        self.model: KalmanModel = model
        self.period = float(period)
        q = _per_axis(process_noise, "process_noise")
        r = _per_axis(measurement_noise, "measurement_noise")
        gains = {}
        for pair in set(zip(q, r, strict=True)):
            gains[pair] = steady_state_gain(model, self.period, *pair)
        self.gain = np.array([gains[pair][0][:, 0] for pair in zip(q, r, strict=True)]).T  # (n_state, 6)
        self.covariance = np.array([gains[pair][1] for pair in zip(q, r, strict=True)])  # (6, n, n)
        self._k0 = np.ascontiguousarray(self.gain[0])
        self._k1 = np.ascontiguousarray(self.gain[1]) if model == "rate" else np.zeros(6)
        self._period = np.array(self.period)  # 0-d, as in LowPass
        self._w = np.zeros(6)
        self._rate = np.zeros(6)
        self._e = np.zeros(6)
        self._started = False

    @property
    def delay_samples(self) -> int:
        if self.model == "constant":
            return max(_step_delay(float(k)) for k in self._k0)
        return max(self._rate_step_delay(float(k0), float(k1)) for k0, k1 in zip(self._k0, self._k1, strict=True))

    def _rate_step_delay(self, k0: float, k1: float) -> int:
        w = v = 0.0
        for k in range(1, 1_000_001):
            w += self.period * v
            e = 1.0 - w
            w += k0 * e
            v += k1 * e
            if w >= _LEVEL:
                return k
        raise ValueError("the Kalman filter's step response never reaches 90 %")  # pragma: no cover

    def update(self, x: Array, out: Array) -> None:
        if not self._started:
            self.reset(x)
        elif self.model == "constant":
            np.subtract(x, self._w, out=self._e)
            np.multiply(self._e, self._k0, out=self._e)
            np.add(self._w, self._e, out=self._w)
        else:
            np.multiply(self._rate, self._period, out=self._e)  # predict: w += T·ẇ
            np.add(self._w, self._e, out=self._w)
            np.subtract(x, self._w, out=self._e)  # innovation
            np.multiply(self._e, self._k1, out=out)  # `out` as scratch, rewritten below
            np.add(self._rate, out, out=self._rate)
            np.multiply(self._e, self._k0, out=self._e)
            np.add(self._w, self._e, out=self._w)
        np.copyto(out, self._w)

    def reset(self, x: Array) -> None:
        np.copyto(self._w, x)
        self._rate[:] = 0.0
        self._started = True


class FilterpyKalmanWrench:
    """The reference for `KalmanWrench`: six ``filterpy.kalman.KalmanFilter`` objects, predict + update per tick.

    Each starts (first sample, or ``reset``) with its covariance at the steady posterior P⁺, so its gain is the
    steady gain from the first update on and its output equals `KalmanWrench`'s. Too slow for the loop (≥ 95 µs
    per tick); used by the tests, and to check a new model.
    """

    def __init__(self, period: float, model: KalmanModel = "constant",
                 process_noise: float | Sequence[float] = 1.0,
                 measurement_noise: float | Sequence[float] = 1.0) -> None:
        from filterpy.kalman import KalmanFilter

        q = _per_axis(process_noise, "process_noise")
        r = _per_axis(measurement_noise, "measurement_noise")
        self.filters: list[Any] = []
        self._p_steady: list[Array] = []
        for qi, ri in zip(q, r, strict=True):
            F, H, Q, R = kalman_model(model, period, qi, ri)
            kf = KalmanFilter(dim_x=F.shape[0], dim_z=1)
            kf.F, kf.H, kf.Q, kf.R = F, H, Q, R
            self.filters.append(kf)
            self._p_steady.append(steady_state_gain(model, period, qi, ri)[1])
        self._started = False

    def update(self, x: Array, out: Array) -> None:
        if not self._started:
            self.reset(x)
        else:
            for i, kf in enumerate(self.filters):
                kf.predict()
                kf.update(np.array([[x[i]]]))
        for i, kf in enumerate(self.filters):
            out[i] = kf.x[0, 0]

    def reset(self, x: Array) -> None:
        for i, kf in enumerate(self.filters):
            kf.x = np.zeros((kf.dim_x, 1))
            kf.x[0, 0] = x[i]
            kf.P = self._p_steady[i].copy()
        self._started = True


def make_filter(settings: FilterSettings, period: float) -> WrenchFilter | None:
    """The filter a profile's ``filter:`` section asks for, at control period ``period`` (s); None for ``none``."""
    if settings.kind == "none":
        return None
    if settings.kind == "window":
        return WindowAverage(settings.window)
    if settings.kind == "lowpass":
        return LowPass(settings.cutoff, period)
    k = settings.kalman
    return KalmanWrench(period, k.model, k.process_noise, k.measurement_noise)
