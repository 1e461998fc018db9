"""A session keeps a bounded amount per motion: thousands of short holds (a gripper waiting on its switch) must
not grow the process, and the loop statistics it reports stay those of every tick."""

from __future__ import annotations

import gc
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ftgrasp.loop import LoopStats
from ftgrasp.session import MAX_RESULTS, Hold, Session, fold_loop_stats
from tests.test_session import sim_profile

WARM_UP = 50  # motions run before measuring: first-use allocations (caches, the first loop statistics)


def _retained(tmp_path: Path, n: int) -> tuple[int, Session]:
    """Bytes still allocated after ``n`` one-tick holds, beyond what the session held after its warm-up."""
    s = Session(sim_profile(), "hold", out=tmp_path)
    with s:
        for _ in range(WARM_UP):
            s.run(Hold(1))
        tracemalloc.start()
        try:
            for _ in range(WARM_UP):  # the loop's current statistics (one run's, replaced every run) now traced
                s.run(Hold(1))
            gc.collect()
            base = tracemalloc.get_traced_memory()[0]
            for _ in range(n):
                s.run(Hold(1))
            gc.collect()
            grown = tracemalloc.get_traced_memory()[0] - base
        finally:
            tracemalloc.stop()
    return grown, s


def _assert_flat(tmp_path: Path, n: int) -> None:
    grown, s = _retained(tmp_path, n)
    # Flat: less than one float object per motion. Whatever a session kept per motion would be at least that
    # (a float is the smallest Python object a record could hold); before, every motion kept its loop rings,
    # 2 × 65 536 samples of 8 bytes (1 MiB), and a result dict. Allocator and dict-resize noise stays below.
    assert grown < n * sys.getsizeof(0.0), f"{grown} bytes retained by {n} motions"
    # The statistics are still those of every tick: Hold(1) runs one tick, and the kinematic cell's sim clock is
    # never late (SimClock: lateness 0, no overrun).
    loop = s.loop_summary()
    assert loop["ticks"] == 2 * WARM_UP + n and loop["overruns"] == 0 and loop["lateness_ms_max"] == 0.0
    # The identical holds are one result entry with their count and ticks.
    assert s.results == [{"motion": "hold", "reason": "held", "ok": True, "data": {"ticks": 1},
                          "ticks": 2 * WARM_UP + n, "repeats": 2 * WARM_UP + n}]


def test_a_thousand_short_motions_keep_memory_flat(tmp_path: Path) -> None:
    # 10³ motions, about 1 s: the fast form of the 10⁴ required, which runs below under the slow mark.
    _assert_flat(tmp_path, 1000)


@pytest.mark.slow
def test_ten_thousand_short_motions_keep_memory_flat(tmp_path: Path) -> None:
    # The count of the hold loop that grew a process to 3.0 GB (10 718 motions), rounded down.
    _assert_flat(tmp_path, 10_000)


def _run(rng: np.random.Generator, n: int, capacity: int) -> tuple[LoopStats, np.ndarray, np.ndarray]:
    stats = LoopStats(0.028, ticks=n, overruns=int(rng.integers(0, 3)), capacity=capacity)
    late = rng.exponential(1e-4, n)  # a wall clock's lateness: mostly small, a long tail
    comp = rng.integers(10_000, 90_000, n)
    for x in late:
        stats.record_lateness(float(x))
    for c in comp:
        stats.record_compute(int(c))
    return stats, late, comp


def test_folded_statistics_equal_the_merged_ones_of_every_run() -> None:
    rng = np.random.default_rng(7)
    # 20 runs of 1 to 39 samples: at most 780, so no ring of 1024 wraps and every sample counts in both.
    runs = [_run(rng, int(rng.integers(1, 40)), 1024) for _ in range(20)]
    total = None
    for stats, _, _ in runs:
        total = fold_loop_stats(total, stats)
    assert total is not None
    merged = LoopStats.merged([r for r, _, _ in runs])
    assert total.as_dict() == merged.as_dict()
    assert total.ticks == sum(len(late) for _, late, _ in runs)


def test_folded_statistics_keep_the_latest_capacity_samples_in_time_order() -> None:
    # Rings of 8 samples, runs of 5 and 13 (which wraps its own ring): the total's percentiles are those of the
    # newest 8 samples of the whole sequence, its maximum that of all of them.
    rng = np.random.default_rng(11)
    runs = [_run(rng, n, 8) for n in (5, 13, 3, 6)]
    total = None
    for stats, _, _ in runs:
        total = fold_loop_stats(total, stats)
    assert total is not None
    late = np.concatenate([lat for _, lat, _ in runs])
    comp = np.concatenate([c for _, _, c in runs])
    assert total.lateness_ms_p99 == pytest.approx(np.percentile(late[-8:], 99) * 1e3, rel=1e-12)
    assert total.lateness_ms_p50 == pytest.approx(np.percentile(late[-8:], 50) * 1e3, rel=1e-12)
    assert total.compute_us_median == pytest.approx(np.percentile(comp[-8:], 50) * 1e-3, rel=1e-12)
    assert total.lateness_ms_max == pytest.approx(late.max() * 1e3, rel=1e-12)
    assert total.overruns == sum(r.overruns for r, _, _ in runs)


def test_different_motions_one_after_another_keep_a_bounded_record(tmp_path: Path) -> None:
    """Alternating holds of one and two ticks: no two in a row are the same, so none is merged with the last; the
    session keeps the first and the newest `MAX_RESULTS` // 2 of them and counts the rest."""
    n = MAX_RESULTS + 500
    s = Session(sim_profile(), "hold", out=tmp_path)
    with s:
        for k in range(n):
            s.run(Hold(1 + k % 2))
    assert len(s.results) == MAX_RESULTS and s.results_dropped == n - MAX_RESULTS
    assert s.results[0]["data"] == {"ticks": 1} and s.results[-1]["data"] == {"ticks": 2}  # first and newest kept
    summary = s.summary()
    assert summary["ok"] is True and summary["motions_left_out"] == n - MAX_RESULTS
    assert s.loop_summary()["ticks"] == sum(1 + k % 2 for k in range(n))  # every tick still counted
