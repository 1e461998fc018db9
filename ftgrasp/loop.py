"""The fixed-rate control loop: a clock that says when to tick, and the loop that runs the session's tick.

Deadlines are absolute, on the grid ``start + k·period`` (k = 1, 2, …), so a slow tick never shifts later ones
(as in ros2_control's ``ros2_control_node``). **Overrun rule:** on waking for a deadline the clock measures its
lateness (wake time − deadline). A deadline woken for more than ``late_tolerance`` after it passed is an overrun:
it is counted, its lateness is kept in the statistics, and it is skipped (the tick function does not run for it).
Every further grid deadline already more than ``late_tolerance`` in the past is counted, kept and skipped the
same way, then the clock waits for the next deadline on the same grid. A stall that misses n deadlines adds
exactly n overruns and n lateness samples, and is never caught up by a burst of ticks. `ControlLoop` runs one
tick function on either clock: `WallClock` (hardware) or `SimClock` (twin, tests, sweeps).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from ftgrasp.hal import Simulation

log = logging.getLogger(__name__)

MIN_PERIOD = 1e-3
"""The shortest loop period accepted, s."""


@dataclass(slots=True)
class TickTiming:
    """When one executed tick runs: ``index`` = ticks executed before it (0 for the first); ``t`` = wake time, s
    since `Clock.start` on the clock's time base (simulated time on `SimClock`); ``dt`` = measured time since the
    previous executed tick (or since start), s; ``lateness`` = wake time − deadline, s (≥ 0; 0 on the sim clock);
    ``skipped`` = deadlines skipped as overruns just before this tick."""

    index: int
    t: float
    dt: float
    lateness: float
    skipped: int = 0


class _Percentile:
    """A read-only attribute of `LoopStats`: the ``q``-th percentile of ring ``ring`` times ``scale`` (0.0 if empty)."""

    def __init__(self, ring: str, q: float, scale: float, doc: str) -> None:
        self.ring, self.q, self.scale, self.__doc__ = ring, q, scale, doc

    def __get__(self, stats: LoopStats, owner: type[LoopStats] | None = None) -> float:
        samples: NDArray[Any] = getattr(stats, self.ring)
        n = min(getattr(stats, self.ring + "_count"), stats.capacity)
        return float(np.percentile(samples[:n], self.q)) * self.scale if n else 0.0


@dataclass
class LoopStats:
    """Timing statistics of one run, kept without allocating per tick: ``period`` s; ``ticks`` executed ticks;
    ``overruns`` deadlines skipped as late (module docstring). Lateness (s; of executed ticks *and* skipped
    deadlines) and compute time (ns in the tick function) go to preallocated rings of ``capacity`` samples: the
    percentiles cover the latest ``capacity`` samples, ``lateness_ms_max`` the whole run; empty, they read 0.0."""

    period: float
    ticks: int = 0
    overruns: int = 0
    capacity: int = 65536

    def __post_init__(self) -> None:
        self.capacity = max(1, self.capacity)
        self._lateness: NDArray[np.float64] = np.zeros(self.capacity, dtype=np.float64)
        self._compute: NDArray[np.int64] = np.zeros(self.capacity, dtype=np.int64)
        self._lateness_count = self._compute_count = 0
        self._max_lateness = 0.0

    def record_lateness(self, lateness: float) -> None:
        """Keep one wake-up's lateness (s)."""
        self._lateness[self._lateness_count % self.capacity] = lateness
        self._lateness_count += 1
        self._max_lateness = max(self._max_lateness, lateness)

    def record_compute(self, ns: int) -> None:
        """Keep one tick's compute time (ns)."""
        self._compute[self._compute_count % self.capacity] = ns
        self._compute_count += 1

    lateness_ms_p50 = _Percentile("_lateness", 50.0, 1e3, "Median lateness, ms.")
    lateness_ms_p99 = _Percentile("_lateness", 99.0, 1e3, "99th-percentile lateness, ms.")
    compute_us_median = _Percentile("_compute", 50.0, 1e-3, "Median time in the tick function, µs.")
    compute_us_p99 = _Percentile("_compute", 99.0, 1e-3, "99th-percentile time in the tick function, µs.")

    @property
    def lateness_ms_max(self) -> float:
        """Largest lateness of the whole run, ms: a stall shows here."""
        return self._max_lateness * 1e3

    @classmethod
    def merged(cls, runs: list[LoopStats]) -> LoopStats:
        """One `LoopStats` over several runs of one period (a session runs the loop once per motion)."""
        if not runs:
            raise ValueError("no runs to merge")
        late = np.concatenate([r._lateness[: min(r._lateness_count, r.capacity)] for r in runs])
        comp = np.concatenate([r._compute[: min(r._compute_count, r.capacity)] for r in runs])
        out = cls(runs[0].period, sum(r.ticks for r in runs), sum(r.overruns for r in runs),
                  max(1, len(late), len(comp)))
        out._lateness[: len(late)], out._lateness_count = late, len(late)
        out._compute[: len(comp)], out._compute_count = comp, len(comp)
        out._max_lateness = max(r._max_lateness for r in runs)
        return out

    def as_dict(self) -> dict[str, float | int]:
        """The statistics as a JSON-able dict (lateness in ms to 0.1 µs, compute in µs to 0.01 µs)."""
        out: dict[str, float | int] = {"period_ms": round(self.period * 1e3, 6), "ticks": self.ticks}
        out["overruns"] = self.overruns
        for name in ("lateness_ms_p50", "lateness_ms_p99", "lateness_ms_max", "compute_us_median", "compute_us_p99"):
            out[name] = round(getattr(self, name), 4 if name.startswith("lateness") else 2)
        return out


class Clock(ABC):
    """Says when the next tick runs; ``period`` (s) is at least `MIN_PERIOD`. `start` puts the grid's origin at
    now and resets `stats`; `wait` blocks until the next tick should run, records its lateness and any skipped
    deadlines and returns its `TickTiming`; `now` is the clock's time (s); `stop` undoes what `start` changed
    (safe to call twice). ``with clock:`` starts and stops it."""

    def __init__(self, period: float) -> None:
        if not (math.isfinite(period) and period >= MIN_PERIOD * (1.0 - 1e-9)):
            raise ValueError(f"loop period must be at least {MIN_PERIOD * 1e3:g} ms (got {period * 1e3:g} ms)")
        self.period = float(period)
        self.stats = LoopStats(self.period)
        self._k, self._t0, self._prev = 0, 0.0, 0.0  # last grid deadline's index, grid origin (s), last wake (s)

    def start(self) -> None:
        self.stats = LoopStats(self.period)
        self._k = 0
        self._t0 = self._prev = self.now()

    @abstractmethod
    def wait(self) -> TickTiming: ...

    @abstractmethod
    def now(self) -> float: ...

    def stop(self) -> None:  # noqa: B027 - a clock that changes nothing needs no stop
        pass

    def _timing(self, wake: float, lateness: float, skipped: int) -> TickTiming:
        timing = TickTiming(self.stats.ticks, wake - self._t0, wake - self._prev, lateness, skipped)
        self._prev = wake
        self.stats.ticks += 1
        return timing

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()


class WallClock(Clock):
    """Real time on ``time.perf_counter`` (CLOCK_MONOTONIC on Linux, as ``time.monotonic``: no jumps, ns steps).

    `wait` sleeps to ``deadline − spin``, then busy-spins to the deadline. ``spin`` (s) defaults to 0.1·period
    within [0.5, 2.5] ms: ``time.sleep`` wakes 50–150 µs late on Linux, and on a VM, even under SCHED_FIFO, up to
    2.5 ms late after a 26 ms sleep (measured). ``late_tolerance`` (s, default ``min(0.25·period, 2 ms)``, below
    the period) is how late a wake-up may be and still run. ``realtime`` asks for SCHED_FIFO at ``priority``
    (1–99) and, when refused, warns once and runs anyway. ``freeze_gc`` collects, freezes and disables the GC for
    the run (ticks must not build reference cycles) and restores it on `stop`. ``time_fn`` (s) and ``sleep_fn``
    stand in for ``time.perf_counter`` and ``time.sleep`` in tests.
    """

    def __init__(
        self,
        period: float,
        spin: float | None = None,
        late_tolerance: float | None = None,
        realtime: bool = False,
        priority: int = 50,
        *,
        freeze_gc: bool = True,
        time_fn: Callable[[], float] = time.perf_counter,
        sleep_fn: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(period)
        tol = min(0.25 * self.period, 2e-3) if late_tolerance is None else float(late_tolerance)
        spin = min(max(0.1 * self.period, 5e-4), 2.5e-3) if spin is None else float(spin)
        if not (0.0 <= tol < self.period and 0.0 <= spin <= self.period and 1 <= priority <= 99):
            raise ValueError(
                f"need 0 <= late_tolerance {tol} < period, 0 <= spin {spin} <= period, priority {priority} in 1..99"
            )
        self.spin, self.late_tolerance, self.realtime, self.priority = spin, tol, realtime, priority
        self.freeze_gc, self._time, self._sleep = freeze_gc, time_fn, sleep_fn
        self._started = self._warned = False
        self._undo = contextlib.ExitStack()  # what stop() restores: scheduling policy, GC state

    def now(self) -> float:
        return self._time()

    def start(self) -> None:
        self.stop()
        if self.realtime:
            try:
                saved = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self._undo.callback(os.sched_setscheduler, 0, *saved)
            except (OSError, AttributeError) as exc:  # AttributeError: no sched_* on this platform
                if not self._warned:
                    self._warned = True
                    msg = f"control loop: could not switch to SCHED_FIFO priority {self.priority} ({exc!r}); "
                    msg += "running with normal scheduling, expect more jitter. To allow it run as root, grant "
                    msg += "CAP_SYS_NICE (setcap cap_sys_nice+ep on the python binary) or raise the rtprio limit "
                    msg += "(ulimit -r 99, /etc/security/limits.conf); or set loop.realtime: false in the profile."
                    warnings.warn(msg, RuntimeWarning, stacklevel=2)
        if self.freeze_gc:
            if gc.isenabled():
                self._undo.callback(gc.enable)
            if gc.get_freeze_count() == 0:
                self._undo.callback(gc.unfreeze)
            gc.collect()
            gc.freeze()
            gc.disable()
        super().start()
        self._started = True

    def stop(self) -> None:
        self._started = False
        self._undo.close()  # callbacks run last-in first-out: unfreeze before enable, GC before scheduler

    def wait(self) -> TickTiming:
        if not self._started:
            raise RuntimeError("WallClock.wait() called before start()")
        stats, period, tol, spin = self.stats, self.period, self.late_tolerance, self.spin
        skipped = 0
        while True:
            self._k += 1
            deadline = self._t0 + self._k * period  # from the index, so no rounding drift accumulates
            while (wake := self._time()) < deadline:  # sleep to deadline − spin, then spin
                if deadline - wake > spin:
                    self._sleep(deadline - wake - spin)
            late = wake - deadline
            stats.record_lateness(late)
            if late <= tol:
                return self._timing(wake, late, skipped)
            # Overrun: this deadline and every later one already past the tolerance are counted and skipped.
            n = max(1, math.ceil((late - tol) / period))
            for i in range(1, min(n, stats.capacity)):  # the ring holds no more
                stats.record_lateness(late - i * period)
            stats.overruns += n
            skipped += n
            self._k += n - 1
            log.warning("control loop overrun: woke %.3f ms late, %d deadline(s) skipped", late * 1e3, n)


class SimClock(Clock):
    """Simulated time: `wait` advances ``simulation`` by exactly one period (s) and never sleeps.

    ``t`` is the simulation's time since `start` (virtual time ``k·period`` with no simulation), ``dt`` the
    simulated time since the previous tick; lateness is always 0 and no deadline is ever missed.
    """

    def __init__(self, period: float, simulation: Simulation | None = None) -> None:
        super().__init__(period)
        self.simulation = simulation

    def now(self) -> float:
        return self.simulation.time if self.simulation is not None else self._t0 + self._k * self.period

    def wait(self) -> TickTiming:
        if self.simulation is not None:
            self.simulation.advance(self.period)
        self._k += 1
        self.stats.record_lateness(0.0)
        return self._timing(self.now(), 0.0, 0)


class ControlLoop:
    """Runs a tick function at the rate of ``clock``; `stats` is the current or last run's, also after a raise."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.stats = clock.stats

    def run(self, tick: Callable[[TickTiming], bool], max_ticks: int | None = None) -> LoopStats:
        """Call ``tick(timing)`` once per executed tick until it returns False or ``max_ticks`` ticks ran.

        Exceptions from the tick and KeyboardInterrupt propagate after the clock is stopped; the statistics so
        far stay in `stats` and are attached to the exception as ``loop_stats``. Returns the `LoopStats`.
        """
        with self.clock as clock:
            stats = self.stats = clock.stats
            try:
                while max_ticks is None or stats.ticks < max_ticks:
                    timing = clock.wait()
                    t0 = time.perf_counter_ns()
                    try:
                        go = tick(timing)
                    finally:
                        stats.record_compute(time.perf_counter_ns() - t0)
                    if not go:
                        break
            except BaseException as exc:
                with contextlib.suppress(AttributeError, TypeError):  # a type that takes no attributes
                    exc.loop_stats = stats  # type: ignore[attr-defined]
                raise
        return stats
