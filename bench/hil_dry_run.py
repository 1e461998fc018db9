"""The hardware-in-the-loop dry run, measured: the real drivers (ATI Net CAN OEM, CiA 402 arm, CiA 401 valve)
against the emulated cell on python-can's virtual bus, in the wall-clock loop, for ``--ticks`` ticks (a hold,
then an approach onto the spring plane). Prints one JSON object; ``tick_io_us`` is the whole tick (driver I/O
of all three roles + compute), ``lateness`` the wall clock's.

    python bench/hil_dry_run.py [--ticks 1000] [--period-ms 28] [--realtime]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

from drivers.emulators.cell import EmulatedCell
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.loop import LoopStats
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session


@contextlib.contextmanager
def cell_in_another_process(channel: str, below: float) -> Iterator[None]:
    """`ftgrasp emulate cell` on UDP multicast in its own process, as a user runs the dry run."""
    proc = subprocess.Popen([sys.executable, "-m", "ftgrasp.cli", "emulate", "cell", "--interface", "udp_multicast",
                             "--channel", channel, "--surface-below", str(below)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        proc.stdout.readline()  # the banner: the emulators are up
        time.sleep(0.3)
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument("--period-ms", type=float, default=28.0)
    ap.add_argument("--realtime", action="store_true", help="SCHED_FIFO for the loop (when permitted)")
    ap.add_argument("--udp", action="store_true",
                    help="run the emulated cell in another process on UDP multicast CAN (else in-process, virtual)")
    a = ap.parse_args()
    interface, channel = ("udp_multicast", "239.74.163.9") if a.udp else ("virtual", "bench-hil")
    overrides = [f"loop.period={a.period_ms} ms", f"loop.realtime={str(a.realtime).lower()}",
                 f"drivers.arm.options.sync_period={a.period_ms} ms"]
    for role in ("ft", "arm", "gripper"):
        overrides += [f"drivers.{role}.options.interface={interface}", f"drivers.{role}.options.channel={channel}"]
    profile = load_profile("lab-emulated", overrides)
    hold = max(1, a.ticks // 4)
    # The approach covers the rest of the ticks: 0.1 mm per tick, so put the plane that far down.
    below = (a.ticks - hold) * profile.motions.approach.speed * profile.loop.period * 0.9
    cell = (cell_in_another_process(channel, below) if a.udp
            else EmulatedCell({"interface": interface, "channel": channel}, surface_below=below))
    with cell, tempfile.TemporaryDirectory() as out, Session(profile, "bench", out=out) as s:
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
                      "realtime": a.realtime, "bus": interface}))


if __name__ == "__main__":
    main()
