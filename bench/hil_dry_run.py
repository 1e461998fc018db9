"""The hardware-in-the-loop dry run, measured: the real drivers (ATI Net CAN OEM, CiA 402 arm, CiA 401 valve)
against the emulated cell on python-can's virtual bus, in the wall-clock loop, for ``--ticks`` ticks (a hold,
then an approach onto the spring plane). Prints one JSON object; ``tick_io_us`` is the whole tick (driver I/O
of all three roles + compute), ``lateness`` the wall clock's.

    python bench/hil_dry_run.py [--ticks 1000] [--period-ms 28] [--realtime]
"""

from __future__ import annotations

import argparse
import json
import tempfile

from drivers.emulators.cell import EmulatedCell
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.loop import LoopStats
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument("--period-ms", type=float, default=28.0)
    ap.add_argument("--realtime", action="store_true", help="SCHED_FIFO for the loop (when permitted)")
    a = ap.parse_args()
    channel = "bench-hil"
    overrides = [f"loop.period={a.period_ms} ms", f"loop.realtime={str(a.realtime).lower()}",
                 f"drivers.arm.options.sync_period={a.period_ms} ms"]
    for role in ("ft", "arm", "gripper"):
        overrides += [f"drivers.{role}.options.interface=virtual", f"drivers.{role}.options.channel={channel}"]
    profile = load_profile("lab-emulated", overrides)
    hold = max(1, a.ticks // 4)
    # The approach covers the rest of the ticks: 0.1 mm per tick, so put the plane that far down.
    below = (a.ticks - hold) * profile.motions.approach.speed * profile.loop.period * 0.9
    with EmulatedCell({"interface": "virtual", "channel": channel}, surface_below=below), \
            tempfile.TemporaryDirectory() as out, Session(profile, "bench", out=out) as s:
        s.take_bias()
        s.run(Hold(hold))
        approach = TranslationalAccommodation.from_settings(profile.motions.approach, profile.loop.period,
                                                            stall_fraction=profile.motions.approach.stall_fraction)
        end = s.run(approach)
        stats = LoopStats.merged(s.stats)
    print(json.dumps({"period_ms": a.period_ms, "ticks": stats.ticks,
                      "lateness_ms_p50": round(stats.lateness_ms_p50, 4),
                      "lateness_ms_p99": round(stats.lateness_ms_p99, 4),
                      "lateness_ms_max": round(stats.lateness_ms_max, 4), "overruns": stats.overruns,
                      "tick_io_us_p50": round(stats.compute_us_median, 1),
                      "tick_io_us_p99": round(stats.compute_us_p99, 1), "approach": end.reason,
                      "realtime": a.realtime}))


if __name__ == "__main__":
    main()
