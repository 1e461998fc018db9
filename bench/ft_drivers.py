"""The real F/T drivers against their emulators at the devices' rates.

Robotiq FT 300: stream rate and sample age over ``--seconds`` at 100 Hz on a pty, then a resynchronisation
check (garbage with fake ``20 4E`` headers and a burst of bad CRCs; the driver must keep delivering the right
wrench). ATI Net CAN OEM: ``--polls`` strain-gauge polls on python-can's virtual bus. Prints one JSON object.

    python bench/ft_drivers.py [--seconds 3] [--polls 1000]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from drivers.emulators.atican import AtiCanEmulator
from drivers.emulators.ft300 import FT300Emulator
from drivers.emulators.sources import ConstantWrench
from drivers.ft.ati_netcanoem import AtiNetCanOem, AtiNetCanOemOptions, measure_polls
from drivers.ft.robotiq_ft300 import RobotiqFT300, RobotiqFT300Options, measure_stream

WRENCH = np.array([3.0, -1.5, 42.0, 0.2, -0.1, 0.05])


def robotiq(seconds: float) -> dict[str, object]:
    with FT300Emulator(ConstantWrench(WRENCH)) as emu, RobotiqFT300(RobotiqFT300Options(port=emu.port)) as ft:
        ft.activate()
        stream = measure_stream(ft, seconds)
        emu.garble(8)  # fake headers count as bad CRCs; together with the burst, under the 20 per s fault limit
        emu.inject_bad_crc(4)
        time.sleep(0.5)
        seq0 = ft.read().seq
        time.sleep(0.3)
        after = ft.read()
        resync_ok = bool(after.seq - seq0 >= 20 and np.allclose(after.wrench, WRENCH, atol=0.011))
        stats = ft.stats()
    return {"robotiq_rate_hz": round(stream["rate_hz"], 1), "robotiq_latency_ms_p99": round(stream["age_ms_p99"], 2),
            "robotiq_latency_ms_p50": round(stream["age_ms_p50"], 2), "crc_resync_ok": resync_ok,
            "robotiq_bad_crc_counted": stats.bad_crc}


def ati(polls: int) -> dict[str, object]:
    bus = {"interface": "virtual", "channel": "bench-ati"}
    with AtiCanEmulator(bus, base_id=0x0A, source=ConstantWrench(WRENCH)), \
            AtiNetCanOem(AtiNetCanOemOptions(interface="virtual", channel="bench-ati", timeout_s=0.05)) as ft:
        ft.activate()
        m = measure_polls(ft, polls)
    return {"ati_poll_ms_p50": round(m["poll_ms_p50"], 3), "ati_poll_ms_p99": round(m["poll_ms_p99"], 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--polls", type=int, default=1000)
    a = ap.parse_args()
    print(json.dumps({**robotiq(a.seconds), **ati(a.polls)}))


if __name__ == "__main__":
    main()
