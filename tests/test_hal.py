"""The driver lifecycle of ftgrasp.hal: order enforced, misuse named, close always safe."""

from __future__ import annotations

import numpy as np
import pytest

from ftgrasp.errors import DriverError
from ftgrasp.hal import (
    ROLES,
    Arm,
    Driver,
    DriverContext,
    ForceTorqueSensor,
    Gripper,
    GripperCommand,
    Lifecycle,
    NoOptions,
)
from tests.fixtures.fake_drivers import FailingDeactivateArm, FakeArm, FakeFT, FakeFTOptions, FakeGripper


def _state(driver: Driver) -> Lifecycle:
    """The state now (a function, so a type checker does not carry an earlier check over a transition)."""
    return driver.state


SETPOINT = np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]])


def test_full_lifecycle_calls_each_hook_once_in_order() -> None:
    arm = FakeArm(name="puma")
    arm.configure()
    assert arm.state is Lifecycle.INACTIVE
    arm.activate()
    arm.write(SETPOINT)
    assert arm.read().flange[0, 3] == 0.5  # SETPOINT's x
    arm.deactivate()
    assert arm.state is Lifecycle.INACTIVE
    arm.close()
    assert _state(arm) is Lifecycle.CLOSED
    assert arm.calls == ["configure", "activate", "deactivate", "close"]


def test_read_before_configure_names_the_driver() -> None:
    ft = FakeFT(name="robotiq-ft300")
    unconfigured = r"^robotiq-ft300: read while unconfigured; call configure\(\) first$"
    with pytest.raises(DriverError, match=unconfigured):
        ft.read()
    assert ft.calls == [] and ft.seq == 0  # the device was never touched


def test_sensor_reads_once_configured() -> None:
    ft = FakeFT()
    ft.configure()
    first, second = ft.read(), ft.read()
    assert first.wrench[2] == 1.0  # FakeFT reads a constant 1 N along Z (tests/fixtures/fake_drivers.py)
    assert second.seq == first.seq + 1


def test_write_before_activate_is_refused() -> None:
    arm = FakeArm(name="cia402-puma")
    arm.configure()
    with pytest.raises(DriverError, match=r"^cia402-puma: command while inactive; call activate\(\) first$"):
        arm.write(SETPOINT)
    assert arm.read().flange[0, 3] == 0.0  # nothing was commanded: still FakeArm's start, the identity


def test_gripper_command_before_activate_is_refused() -> None:
    gripper = FakeGripper(name="valve")
    gripper.configure()
    with pytest.raises(DriverError, match=r"^valve: command while inactive"):
        gripper.write(GripperCommand.CLOSE)
    gripper.activate()
    gripper.write(GripperCommand.CLOSE)
    state = gripper.read()
    assert (state.closed_switch, state.open_switch, state.commanded) == (True, False, GripperCommand.CLOSE)


@pytest.mark.parametrize(
    ("steps", "action", "message"),
    [
        ([], "activate", "cannot activate while unconfigured (expected inactive)"),
        (["configure"], "configure", "cannot configure while inactive (expected unconfigured)"),
        (["configure", "activate"], "activate", "cannot activate while active (expected inactive)"),
        (["configure"], "deactivate", "cannot deactivate while inactive (expected active)"),
        (["close"], "configure", "cannot configure while closed (expected unconfigured)"),
    ],
)
def test_out_of_order_transitions_are_refused(steps: list[str], action: str, message: str) -> None:
    arm = FakeArm(name="arm0")
    for step in steps:
        getattr(arm, step)()
    before = (arm.state, list(arm.calls))
    with pytest.raises(DriverError) as info:
        getattr(arm, action)()
    assert str(info.value) == f"arm0: {message}"
    assert (arm.state, arm.calls) == before  # a refused transition changes nothing


def test_read_after_close_is_refused() -> None:
    ft = FakeFT(name="ft0")
    ft.configure()
    ft.close()
    with pytest.raises(DriverError, match=r"^ft0: read while closed"):
        ft.read()


def test_close_twice_is_harmless() -> None:
    ft = FakeFT()
    ft.configure()
    ft.close()
    ft.close()
    assert ft.calls == ["configure", "close"]
    assert ft.state is Lifecycle.CLOSED


def test_close_before_configure_opens_nothing() -> None:
    ft = FakeFT()
    ft.close()
    assert ft.calls == [] and ft.state is Lifecycle.CLOSED


def test_close_from_active_deactivates_first() -> None:
    arm = FakeArm()
    arm.configure()
    arm.activate()
    arm.close()
    assert arm.calls == ["configure", "activate", "deactivate", "close"]


def test_close_releases_the_device_even_when_deactivate_fails() -> None:
    arm = FailingDeactivateArm()
    arm.configure()
    arm.activate()
    with pytest.raises(RuntimeError, match="deactivate failed on purpose"):
        arm.close()
    assert arm.calls == ["configure", "activate", "deactivate", "close"]
    assert arm.state is Lifecycle.CLOSED
    arm.close()  # and a second close is still harmless
    assert arm.calls.count("close") == 1


def test_context_manager_configures_and_closes() -> None:
    with FakeFT() as ft:
        assert ft.state is Lifecycle.INACTIVE
        assert ft.read().seq == 1
    assert ft.calls == ["configure", "close"]
    assert _state(ft) is Lifecycle.CLOSED


def test_context_manager_closes_when_the_body_raises() -> None:
    arm = FakeArm()
    with pytest.raises(ValueError, match="boom"), arm:
        arm.activate()
        arm.write(SETPOINT)
        raise ValueError("boom")
    assert arm.calls == ["configure", "activate", "deactivate", "close"]
    assert arm.state is Lifecycle.CLOSED


def test_context_manager_does_not_reconfigure() -> None:
    ft = FakeFT()
    ft.configure()
    with ft:
        pass
    assert ft.calls == ["configure", "close"]


def test_roles_and_the_sensor_cannot_be_written() -> None:
    assert sorted(ROLES) == ["arm", "ft", "gripper"]
    assert (ROLES["ft"], ROLES["arm"], ROLES["gripper"]) == (ForceTorqueSensor, Arm, Gripper)
    assert (FakeFT.role, FakeArm.role, FakeGripper.role) == ("ft", "arm", "gripper")
    assert not hasattr(FakeFT(), "write")  # ros2_control's split: a sensor is read-only


def test_options_default_and_name() -> None:
    ft = FakeFT()
    assert isinstance(ft.options, FakeFTOptions) and ft.options.rate == 100.0  # FakeFTOptions.rate's default
    assert ft.name == "FakeFT"
    assert isinstance(FakeArm().options, NoOptions)
    assert repr(FakeArm(name="puma")) == "<FakeArm 'puma' unconfigured>"


def test_context_shares_one_resource_between_drivers() -> None:
    context = DriverContext()
    made: list[object] = []

    def make_bus() -> object:
        made.append(object())
        return made[-1]

    ft, arm = FakeFT(context=context), FakeArm(context=context)
    bus = ft.context.get_or_create("can0", make_bus)
    assert arm.context.get_or_create("can0", make_bus) is bus
    assert len(made) == 1
