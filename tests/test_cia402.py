"""The ``cia402-puma`` driver against six emulated CiA 402 drives on python-can's virtual bus.

Every test gets its own virtual channel. The loop is not run in real time: a test calls write() (RPDOs + SYNC)
and read() back to back, and the emulator advances each drive by one interpolation period (28 ms) per SYNC.
Drivers wait up to 0.1 s for TPDOs (not the default 10 ms) so that a loaded machine does not make a test flaky.
"""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any, cast

import canopen
import numpy as np
import pytest
from pydantic import ValidationError

import drivers
from drivers.arm import puma560
from drivers.arm.cia402 import Cia402PumaArm, Cia402PumaArmOptions, DriveState, JointScaling, describe_emcy
from drivers.emulators.cia402 import START_JOINTS, Cia402ArmEmulator
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.hal import Lifecycle

_channels = itertools.count()
PERIOD = 0.028
QSA, OE, SOD = DriveState.QUICK_STOP_ACTIVE, DriveState.OPERATION_ENABLED, DriveState.SWITCH_ON_DISABLED


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    return f"cia402-{request.node.name}-{next(_channels)}"


@pytest.fixture
def emulator(channel: str) -> Iterator[Cia402ArmEmulator]:
    with Cia402ArmEmulator({"interface": "virtual", "channel": channel}) as emu:
        yield emu


@pytest.fixture
def make_arm(channel: str) -> Iterator[Callable[..., Cia402PumaArm]]:
    made: list[Cia402PumaArm] = []

    def make(configure: bool = True, activate: bool = False, **options: Any) -> Cia402PumaArm:
        options = {"interface": "virtual", "channel": channel, "sdo_timeout_s": 0.1, "pdo_timeout_s": 0.1,
                   "sync_period": PERIOD, "heartbeat_period_s": 0.05, "heartbeat_timeout_s": 0.2, **options}
        arm = Cia402PumaArm(Cia402PumaArmOptions(**options), name="cia402-puma")
        made.append(arm)
        if configure or activate:
            arm.configure()
        if activate:
            arm.activate()
        return arm

    yield make
    for arm in made:
        arm.close()


def step_down(T0: np.ndarray, k: int, step: float = 0.0005) -> np.ndarray:
    """The flange moved k steps along its own z axis (down at the start pose)."""
    T = T0.copy()
    T[:3, 3] += T0[:3, 2] * step * k
    return T


def until_raises(arm: Cia402PumaArm, T: np.ndarray, seconds: float = 2.0) -> DriverError:
    """write(T)/read() at the loop period until the driver raises; the error."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            arm.write(T)
            arm.read()
        except DriverError as exc:
            return exc
        time.sleep(PERIOD)
    raise AssertionError(f"no DriverError within {seconds} s")


# --- conversion --------------------------------------------------------------------------------------------
def test_counts_are_gear_times_counts_per_rev_over_two_pi_to_one_count() -> None:
    s = JointScaling(16384, tuple(puma560.GEAR_RATIOS), (0.0, 0.0, 0.1, 0.0, 0.0, 0.0), (1, 1, -1, 1, 1, 1))
    counts = s.to_counts(np.array([0.0, 1.0, 0.5, 0.0, 0.0, 0.0]))
    # joint 2: 1 rad × 107.815 × 16384 / 2π = 281137.8; joint 3: -1 × -53.706 × 16384 / 2π × (0.5 - 0.1) rad
    assert counts[1] == 281138
    assert counts[2] == 56017
    rng = np.random.default_rng(3)
    q = rng.uniform(puma560.JOINT_LIMITS[:, 0], puma560.JOINT_LIMITS[:, 1])
    back = s.to_joints(s.to_counts(q))
    one_count = 2 * math.pi / (np.abs(puma560.GEAR_RATIOS) * 16384)
    assert np.all(np.abs(back - q) <= 0.5 * one_count + 1e-15)


# --- configure and activate --------------------------------------------------------------------------------
def test_configure_maps_sync_pdos_and_heartbeats_then_activate_enables_all_six_in_csp(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm()
    assert emulator.nmt_states() == ["OPERATIONAL"] * 6
    assert emulator.states() == [SOD] * 6
    for d in emulator.drives:
        n = d.node.id
        assert d.u32(0x1400, 1) == 0x4000_0200 + n and d.node.get_data(0x1400, 2) == b"\x01"
        assert [d.u32(0x1600, k) for k in (1, 2)] == [0x6040_0010, 0x607A_0020]
        assert [d.u32(0x1A00, k) for k in (1, 2)] == [0x6041_0010, 0x6064_0020]
        assert d.u32(0x1401, 1) & 0x8000_0000  # PDO 2 left disabled
        assert struct.unpack("<H", d.node.get_data(0x1017, 0))[0] == 50
        assert d.u32(0x1016, 1) == (0x7F << 16) | 200
        assert d.node.get_data(0x60C2, 1) == bytes([28]) and d.node.get_data(0x60C2, 2) == b"\xfd"
    start = arm.read()
    assert np.abs(start.joints - np.array(START_JOINTS)).max() < 1e-5
    assert start.flange[2, 2] == pytest.approx(-1.0)  # the start pose has the tool pointing down

    arm.activate()
    assert emulator.states() == [OE] * 6
    assert emulator.statuswords() == [0x1237] * 6
    assert emulator.modes() == [8] * 6
    assert np.abs(emulator.target_joints() - emulator.joints()).max() < 1e-5  # held where it was: no jump
    ident = arm.identity()
    assert ident["node_ids"] == [1, 2, 3, 4, 5, 6]
    assert ident["drives"][2] == {"joint": 3, "node": 3, "device_type": "0x00020192", "vendor_id": "0x00F7A5E5",
                                  "product_code": "0x04020560", "revision": "0x00010000", "serial": "0x00001003"}


def test_small_cartesian_motion_is_followed_and_read_back_within_a_tenth_of_a_millimetre(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    worst_lag = 0.0
    for k in range(1, 21):  # 20 × 0.5 mm down in the tool frame at 28 ms: 17.9 mm/s
        arm.write(step_down(T0, k))
        state = arm.read()
        worst_lag = max(worst_lag, float(np.linalg.norm(state.flange[:3, 3] - step_down(T0, k)[:3, 3])))
    target = step_down(T0, 20)
    for _ in range(3):  # hold the last setpoint: the first-order lag (15 ms) settles
        arm.write(target)
        state = arm.read()
    assert np.linalg.norm(state.flange[:3, 3] - target[:3, 3]) < 1e-4
    assert np.abs(state.flange[:3, :3] - target[:3, :3]).max() < 1e-4
    assert state.flange[2, 3] == pytest.approx(T0[2, 3] - 0.010, abs=1e-4)  # 10 mm straight down in the base
    assert worst_lag < 0.5e-3  # never more than one step behind
    assert np.linalg.norm(puma560.fkine(emulator.joints())[:3, 3] - target[:3, 3]) < 1e-4
    one_count = 2 * math.pi / (np.abs(puma560.GEAR_RATIOS) * 16384)
    assert state.joints is not None
    assert np.all(np.abs(state.joints - emulator.joints()) <= one_count)  # the driver reads the drives' counts


# --- faults ------------------------------------------------------------------------------------------------
def test_drive_fault_names_the_joint_statusword_and_emcy_and_quick_stops_the_others(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    arm.write(step_down(T0, 1))
    arm.read()
    emulator.drive_fault(3, 0x2310)
    exc = until_raises(arm, step_down(T0, 2))
    assert "joint 3 (node 3): drive fault (statusword 0x0218), EMCY 0x2310 overcurrent" in str(exc)
    assert str(exc).startswith("cia402-puma: ") and "quick-stopped" in str(exc)
    assert emulator.states() == [QSA, QSA, DriveState.FAULT, QSA, QSA, QSA]
    held = emulator.joints()
    with pytest.raises(DriverError, match="earlier fault"):
        arm.write(step_down(T0, 3))  # refused: it would send "enable operation"
    assert emulator.states()[0] is QSA and np.allclose(emulator.joints(), held)
    arm.close()
    assert emulator.states() == [SOD, SOD, DriveState.FAULT, SOD, SOD, SOD]


def test_emcy_without_a_fault_stops_too(emulator: Cia402ArmEmulator,
                                        make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    emulator.send_emcy(4, 0x4210)
    exc = until_raises(arm, T0)
    assert "joint 4 (node 4): EMCY 0x4210 drive temperature too high (statusword 0x0217, quick stop active)" \
        in str(exc)
    assert emulator.states() == [QSA] * 6


def test_lost_heartbeat_is_a_timeout_naming_the_joint(emulator: Cia402ArmEmulator,
                                                      make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    emulator.lose_heartbeat(5)
    started = time.monotonic()
    exc = until_raises(arm, T0)
    assert isinstance(exc, DeviceTimeout)
    assert "joint 5 (node 5): no heartbeat for 0.2" in str(exc)
    assert "check the drive's power and the CAN cable" in str(exc)
    assert 0.2 - 0.05 <= time.monotonic() - started < 0.6  # the last heartbeat came up to 50 ms before
    assert emulator.states() == [QSA] * 6  # joint 5 still takes PDOs: it was quick-stopped too


def test_drives_stop_by_themselves_when_the_controller_heartbeat_stops(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    arm._master_heartbeat.stop()  # as if this process hung: the drives' consumers (0x1016) notice
    time.sleep(0.3)
    assert emulator.states() == [DriveState.FAULT] * 6
    exc = until_raises(arm, T0)
    assert "joint 1 (node 1): drive fault (statusword 0x0218), EMCY 0x8130 heartbeat or life guard error" in str(exc)


def test_stalled_joint_is_a_following_error_before_the_drive_trips(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    emulator.stall(2)
    exc: DriverError | None = None
    for k in range(1, 40):
        try:
            arm.write(step_down(T0, k, 0.001))
            arm.read()
        except DriverError as e:
            exc = e
            break
    assert exc is not None
    message = str(exc)
    assert "joint 2 (node 2): following error 0.01" in message and "rad > 0.010 rad" in message
    assert "joint 1" not in message and "joint 3" not in message
    assert emulator.states() == [QSA] * 6  # the driver's limit (0.01 rad) trips before the drive's (0.05 rad)


def test_drive_side_following_error_window_faults_with_emcy_8611(
        channel: str, make_arm: Callable[..., Cia402PumaArm]) -> None:
    with Cia402ArmEmulator({"interface": "virtual", "channel": channel}, following_error_limit=0.004) as emu:
        arm = make_arm(activate=True, following_error_limit=0.5)
        T0 = arm.read().flange
        emu.stall(2)
        exc: DriverError | None = None
        for k in range(1, 40):
            try:
                arm.write(step_down(T0, k, 0.001))
                arm.read()
            except DriverError as e:
                exc = e
                break
        assert exc is not None
        assert "joint 2 (node 2): drive fault (statusword 0x2218), EMCY 0x8611 following error" in str(exc)
        assert emu.states()[1] is DriveState.FAULT and emu.statuswords()[1] & 0x2000
        arm.close()


def test_a_jump_in_the_setpoint_is_refused(emulator: Cia402ArmEmulator,
                                           make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    with pytest.raises(DriverError, match=r"IK step 0\.0\d\d rad in one 28 ms period > 0\.028 rad .*no command sent"):
        arm.write(step_down(T0, 1, 0.03))  # 30 mm in one tick: about 0.05 rad at joints 2, 3 and 5
    assert emulator.states() == [QSA] * 6


@pytest.mark.parametrize(("target", "reason"), [
    (lambda T0: np.block([[T0[:3, :3], np.array([[2.0], [0.0], [0.7]])], [np.array([[0, 0, 0, 1.0]])]]),
     "beyond the arm's reach"),
    (lambda T0: puma560.fkine(np.array(START_JOINTS) + np.radians([170, 0, 0, 0, 0, 0])),
     "joint 1 would be 170.0°, beyond its limit of ±160°"),
], ids=["unreachable", "joint-limit"])
def test_ik_failure_sends_nothing_and_quick_stops(emulator: Cia402ArmEmulator,
                                                  make_arm: Callable[..., Cia402PumaArm],
                                                  target: Callable[[np.ndarray], np.ndarray], reason: str) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    before = emulator.target_joints()
    with pytest.raises(puma560.KinematicsError) as info:
        arm.write(target(T0))
    assert reason in str(info.value) and "no command sent" in str(info.value)
    assert np.array_equal(emulator.target_joints(), before)
    assert emulator.states() == [QSA] * 6


# --- lifecycle and link --------------------------------------------------------------------------------------
def test_deactivate_ends_in_switch_on_disabled_and_close_twice_leaves_pre_operational(
        emulator: Cia402ArmEmulator, make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(activate=True)
    T0 = arm.read().flange
    arm.write(step_down(T0, 1))
    arm.read()
    arm.deactivate()
    assert emulator.states() == [SOD] * 6
    held = emulator.joints()
    arm.activate()  # again, from where it stopped
    assert emulator.states() == [OE] * 6
    assert np.allclose(emulator.joints(), held, atol=1e-9)
    arm.close()
    arm.close()
    assert arm.state is Lifecycle.CLOSED
    assert emulator.states() == [SOD] * 6
    assert emulator.nmt_states() == ["PRE-OPERATIONAL"] * 6
    assert all(d.u32(0x1016, 1) == 0 for d in emulator.drives)  # no longer watching our heartbeat
    with pytest.raises(DriverError, match="closed"):
        arm.read()


def test_a_wrong_node_id_is_named_within_the_sdo_timeout(emulator: Cia402ArmEmulator,
                                                          make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(configure=False, node_ids=(1, 2, 3, 4, 5, 9))
    started = time.monotonic()
    with pytest.raises(DeviceTimeout) as info:
        arm.configure()
    assert time.monotonic() - started < 0.1 + 0.1
    message = str(info.value)
    assert "joint 6 (node 9)" in message and "joint 5" not in message
    assert "no boot-up within 0.1 s" in message and "check node_ids" in message
    arm.close()
    arm.close()


def test_no_drives_at_all_names_all_six(make_arm: Callable[..., Cia402PumaArm]) -> None:
    with pytest.raises(DeviceTimeout, match=r"no answer from joint 1 \(node 1\), .*joint 6 \(node 6\)"):
        make_arm()


def test_an_interface_that_does_not_exist_says_which_exist(make_arm: Callable[..., Cia402PumaArm]) -> None:
    with pytest.raises(DriverError, match=r"cannot open CAN interface nosuchbus.*use one of python-can"):
        make_arm(interface="nosuchbus")


def test_a_drive_in_fault_blocks_activate_unless_fault_reset(emulator: Cia402ArmEmulator,
                                                             make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm()
    emulator.drive_fault(3, 0x2310)
    with pytest.raises(DriverError, match=r"joint 3 \(node 3\) is in fault \(statusword 0x0218, error code "
                                          r"0x2310 overcurrent\).*fault_reset: true"):
        arm.activate()
    assert arm.state is Lifecycle.INACTIVE
    assert emulator.states() == [SOD, SOD, DriveState.FAULT, SOD, SOD, SOD]
    arm.close()
    make_arm(activate=True, fault_reset=True)
    assert emulator.states() == [OE] * 6


def test_a_configuration_other_than_the_arms_is_refused(emulator: Cia402ArmEmulator,
                                                        make_arm: Callable[..., Cia402PumaArm]) -> None:
    arm = make_arm(configuration="ruf")
    with pytest.raises(DriverError, match="the arm is in configuration 'run'"):
        arm.activate()
    assert arm.state is Lifecycle.INACTIVE
    assert emulator.states() == [SOD] * 6  # a failed activate ends where deactivate does


def test_the_emulator_refuses_to_remap_a_valid_pdo_as_a_drive_does(channel: str,
                                                                   emulator: Cia402ArmEmulator) -> None:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.02  # else disconnect() waits up to 1 s for the notifier thread
    net.connect(interface="virtual", channel=channel)
    try:
        node = net.add_node(2, cast(Any, canopen.ObjectDictionary)())
        with pytest.raises(canopen.SdoAbortedError) as info:
            node.sdo.download(0x1600, 1, struct.pack("<I", 0x607A_0020))
        assert info.value.code == 0x0800_0022
        with pytest.raises(canopen.SdoAbortedError) as info:
            node.sdo.download(0x6060, 0, struct.pack("<b", 1))  # profile position: not emulated
        assert info.value.code == 0x0609_0030
    finally:
        net.disconnect()


def test_options_are_checked_and_the_registry_knows_the_driver() -> None:
    with pytest.raises(ValidationError, match="six distinct"):
        Cia402PumaArmOptions(node_ids=(1, 2, 3, 4, 5, 5))
    with pytest.raises(ValidationError, match="configuration code"):
        Cia402PumaArmOptions(configuration="xyz")
    with pytest.raises(ValidationError, match="master_node_id"):
        Cia402PumaArmOptions(master_node_id=3)
    with pytest.raises(ValidationError):
        Cia402PumaArmOptions(directions=(1, 1, 2, 1, 1, 1))
    assert Cia402PumaArmOptions(sync_period="28 ms").sync_period == pytest.approx(0.028)
    assert drivers.load("cia402-puma", "arm") is Cia402PumaArm
    assert describe_emcy(0x2310) == "overcurrent" and describe_emcy(0x3331) == "voltage error"
