"""One contract over every registered arm and gripper driver: lifecycle order, state types and units, close()
twice, and a clear error for a missing device. Real drivers run against their emulators over the wire."""

from __future__ import annotations

import contextlib
import itertools
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

import drivers
from ftgrasp import spatial
from ftgrasp.errors import DriverError
from ftgrasp.hal import Arm, ArmState, DriverContext, Gripper, GripperCommand, GripperState, Lifecycle
from ftgrasp.registry import build, driver_class

_channels = itertools.count()


def names(role: str) -> list[str]:
    out = []
    for name in drivers.registered():
        try:
            if driver_class(name).role == role:
                out.append(name)
        except DriverError:
            continue
    return out


@contextlib.contextmanager
def device(name: str) -> Iterator[dict[str, Any]]:
    channel = f"contract-act-{next(_channels)}"
    if name == "cia402-puma":
        from drivers.emulators.cia402 import Cia402ArmEmulator

        with Cia402ArmEmulator({"interface": "virtual", "channel": channel}):
            yield {"interface": "virtual", "channel": channel}
    elif name == "cia401-valve":
        from drivers.emulators.cia401 import Cia401ValveEmulator

        with Cia401ValveEmulator({"interface": "virtual", "channel": channel}, node_id=10):
            yield {"interface": "virtual", "channel": channel, "node_id": 10}
    elif name == "modbus-valve":
        from drivers.emulators.modbus_io import ModbusIOEmulator

        with ModbusIOEmulator() as emu:
            yield {"port": emu.port}
    elif name.startswith(("sim-", "twin-")):
        yield {}
    else:
        pytest.fail(f"{name} is registered but not under contract: add its emulator to device() here")


MISSING: dict[str, tuple[dict[str, Any], str]] = {
    "cia402-puma": ({"interface": "no-such-interface", "channel": "x"}, "CAN"),
    "cia401-valve": ({"interface": "no-such-interface", "channel": "x"}, "CAN"),
    "modbus-valve": ({"port": "/dev/ttyFTGRASP-missing"}, "no such port"),
}


def _advance(driver: Any, seconds: float) -> None:
    sim = driver.context.simulation
    if sim is not None:
        sim.advance(seconds)
    else:
        time.sleep(seconds)


@pytest.mark.parametrize("name", names("arm"))
def test_arm_contract(name: str) -> None:
    with device(name) as options:
        arm = build("arm", name, options, DriverContext(), where=f"contract: {name}")
        assert isinstance(arm, Arm)
        with pytest.raises(DriverError):
            arm.read()
        with arm:
            state = arm.read()
            assert isinstance(state, ArmState) and state.flange.shape == (4, 4)
            assert np.allclose(state.flange[:3, :3] @ state.flange[:3, :3].T, np.eye(3), atol=1e-9)
            with pytest.raises(DriverError):
                arm.write(state.flange)  # commands need activate()
            arm.activate()
            target = state.flange @ spatial.transform(p=[0.0, 0.0, 0.0005])  # 0.5 mm along the flange Z, in m
            for _ in range(40):  # 1.1 s: a servoed arm with inertia lags, but gets there
                arm.write(target)
                _advance(arm, 0.028)
            reached = arm.read().flange
            assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 5e-4
        assert arm.state is Lifecycle.CLOSED
        arm.close()


@pytest.mark.parametrize("name", names("gripper"))
def test_gripper_contract(name: str) -> None:
    with device(name) as options:
        g = build("gripper", name, options, DriverContext(), where=f"contract: {name}")
        assert isinstance(g, Gripper)
        with pytest.raises(DriverError):
            g.read()
        with g:
            s = g.read()
            assert isinstance(s, GripperState) and isinstance(s.pressure_ok, bool)
            assert s.opening is None or 0.0 <= s.opening <= 0.2  # m
            with pytest.raises(DriverError):
                g.write(GripperCommand.OPEN)
            g.activate()
            g.write(GripperCommand.OPEN)
            deadline = time.monotonic() + 2.0
            while not g.read().open_switch and time.monotonic() < deadline:
                _advance(g, 0.05)
            assert g.read().open_switch and not g.read().closed_switch
            assert g.read().commanded is GripperCommand.OPEN
        assert g.state is Lifecycle.CLOSED
        g.close()


@pytest.mark.parametrize("name", [n for n in names("arm") + names("gripper") if n in MISSING])
def test_a_missing_device_is_a_clear_error(name: str) -> None:
    options, message = MISSING[name]
    cls = driver_class(name)
    d = build(cls.role, name, options, DriverContext(), where=f"contract: {name}")
    with pytest.raises(DriverError, match=message) as info:
        d.configure()
    assert len(str(info.value)) < 400
    d.close()
    d.close()


def test_every_real_actuator_driver_is_under_contract() -> None:
    assert {"cia402-puma", "sim-arm"} <= set(names("arm"))
    assert {"cia401-valve", "modbus-valve", "sim-gripper"} <= set(names("gripper"))
