"""Wake-up jitter of the wall-clock control loop, with an optional CPU hog on the other core.

Run from the repository root, e.g. ``python bench/loop_jitter.py --period-ms 28 --ticks 2000 --load``. The tick
does a little numpy work (about 20 µs, like one sense → compute → act step of the controller). Prints one JSON
object: period, ticks, lateness percentiles (ms), overruns and the flags. A report, never a pass/fail test.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import sys
from collections.abc import Callable
from multiprocessing.synchronize import Event
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script from a source checkout

import numpy as np

from ftgrasp.loop import ControlLoop, TickTiming, WallClock


def _burn(stop: Event, cpu: int | None) -> None:
    """Keep one core 100 % busy until ``stop`` is set."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def _make_tick() -> Callable[[TickTiming], bool]:
    """A tick shaped like the controller's: bias, low-pass, frame change, a clipped setpoint step."""
    rng = np.random.default_rng(0)
    rot = np.eye(3)
    bias, filt, raw, step = np.zeros(6), np.zeros(6), rng.normal(size=6), np.zeros(6)
    pose = np.eye(4)
    gravity = np.array([0.0, 0.0, -9.81 * 0.5])

    def tick(timing: TickTiming) -> bool:
        filt[:] = 0.8 * filt + 0.2 * (raw - bias)
        force = rot @ filt[:3] - gravity
        torque = rot @ filt[3:]
        step[:3] = np.clip(force * 1e-4, -1e-3, 1e-3)
        step[3:] = np.clip(torque * 1e-3, -1e-2, 1e-2)
        setpoint = pose.copy()
        setpoint[:3, 3] += step[:3]
        return bool(np.isfinite(setpoint).all()) and float(step @ step) < 1.0

    return tick


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--period-ms", type=float, default=28.0, help="loop period, ms (>= 1)")
    parser.add_argument("--ticks", type=int, default=2000, help="ticks to run")
    parser.add_argument("--load", action="store_true", help="run a busy process on the other core meanwhile")
    parser.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO (warns if not permitted)")
    parser.add_argument("--spin-ms", type=float, default=None, help="busy-spin before each deadline, ms")
    args = parser.parse_args(argv)
    logging.getLogger("ftgrasp.loop").setLevel(logging.ERROR)  # overruns are counted in the report, not logged

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    stop = mp.Event()
    hog: mp.Process | None = None
    if args.load:
        # The loop keeps the first cores, the hog gets the last one: "the other core" of a 2-core machine.
        hog_cpu = cpus[-1] if len(cpus) > 1 else None
        if hog_cpu is not None:
            os.sched_setaffinity(0, set(cpus[:-1]))
        hog = mp.Process(target=_burn, args=(stop, hog_cpu), daemon=True)
        hog.start()

    clock = WallClock(args.period_ms * 1e-3, realtime=args.realtime)
    if args.spin_ms is not None:
        clock = WallClock(clock.period, spin=args.spin_ms * 1e-3, realtime=args.realtime)
    tick = _make_tick()
    try:
        stats = ControlLoop(clock).run(tick, max_ticks=args.ticks)
    finally:
        stop.set()
        if hog is not None:
            hog.join(timeout=2.0)
            if hog.is_alive():
                hog.terminate()
    d = stats.as_dict()
    report = {k: d[k] for k in ("period_ms", "ticks", "lateness_ms_p50", "lateness_ms_p99", "lateness_ms_max")}
    report |= {"overruns": d["overruns"], "load": args.load, "realtime": args.realtime}
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
