"""One contract over every registered F/T sensor driver: lifecycle, close() twice, sample types and units, and
a clear error for a missing device. Real drivers run against their emulators over the wire format."""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

import drivers
from drivers.emulators.sources import ConstantWrench
from ftgrasp.errors import DriverError
from ftgrasp.hal import DriverContext, ForceTorqueSensor, Lifecycle, WrenchSample
from ftgrasp.registry import build, driver_class

WRENCH = np.array([1.5, -2.25, 30.0, 0.125, -0.25, 0.0625])  # N, N·m
_channels = itertools.count()


def ft_drivers() -> list[str]:
    names = []
    for name in drivers.registered():
        try:
            if driver_class(name).role == "ft":
                names.append(name)
        except DriverError:
            continue
    return names


@contextlib.contextmanager
def device(name: str) -> Iterator[tuple[dict[str, Any], float | None]]:
    """The options that reach a working device for ``name`` (an emulator is started), and the expected
    accuracy of its wrench (None: the driver has no emulator with a known wrench)."""
    if name == "robotiq-ft300":
        from drivers.emulators.ft300 import FT300Emulator

        with FT300Emulator(ConstantWrench(WRENCH)) as emu:
            yield {"port": emu.port, "rate_check_s": 0.2}, 0.011
    elif name == "ati-netcanoem":
        from drivers.emulators.atican import AtiCanEmulator

        bus = {"interface": "virtual", "channel": f"contract-{next(_channels)}"}
        with AtiCanEmulator(bus, base_id=0x0A, source=ConstantWrench(WRENCH)):
            yield {**bus, "base_id": 0x0A, "timeout_s": 0.05}, 0.01
    elif name in ("sim-ft", "twin-ft"):
        yield {}, None
    else:
        pytest.fail(f"{name} is registered but not under contract: add its emulator to device() here")


MISSING: dict[str, tuple[dict[str, Any], str]] = {
    "robotiq-ft300": ({"port": "/dev/ttyFTGRASP-missing"}, "no such port"),
    "ati-netcanoem": ({"interface": "no-such-interface", "channel": "x"}, "cannot open CAN interface"),
}


@pytest.mark.parametrize("name", ft_drivers())
def test_lifecycle_samples_and_close_twice(name: str) -> None:
    with device(name) as (options, accuracy):
        ft = build("ft", name, options, DriverContext(), where=f"contract: {name}")
        assert isinstance(ft, ForceTorqueSensor)
        with pytest.raises(DriverError):
            ft.read()  # not configured yet: refused, naming the driver
        with ft:
            ft.activate()
            sim = ft.context.simulation
            seqs = []
            for _ in range(5):
                if sim is not None:
                    sim.advance(0.028)
                else:
                    import time
                    time.sleep(0.03)
                s = ft.read()
                assert isinstance(s, WrenchSample)
                assert s.wrench.shape == (6,) and s.wrench.dtype == np.float64
                assert isinstance(s.seq, int) and isinstance(s.stamp, float)
                seqs.append(s.seq)
            assert seqs == sorted(seqs) and seqs[-1] > seqs[0], "the sequence number must advance"
            if accuracy is not None:
                # Units: the wrench arrives in N and N·m, as the emulated device was told to report it.
                assert np.allclose(s.wrench, WRENCH, atol=accuracy), s.wrench
            assert not s.saturated
        assert ft.state is Lifecycle.CLOSED
        ft.close()
        assert ft.state is Lifecycle.CLOSED


@pytest.mark.parametrize("name", [n for n in ft_drivers() if n in MISSING])
def test_a_missing_device_is_a_clear_error(name: str) -> None:
    options, message = MISSING[name]
    ft = build("ft", name, options, DriverContext(), where=f"contract: {name}")
    with pytest.raises(DriverError, match=message) as info:
        ft.configure()
    assert "\n" not in str(info.value).strip()
    ft.close()
    ft.close()


def test_every_real_ft_driver_is_under_contract() -> None:
    assert {"robotiq-ft300", "ati-netcanoem", "sim-ft"} <= set(ft_drivers())
