"""The pneumatic valve grippers: the switch classification, the cylinder model, and both drivers against their
emulators over the wire (``cia401-valve`` on python-can's virtual bus, ``modbus-valve`` on a pty).

The emulated cylinder has an 80 mm stroke in 0.1 s (a fast one, to keep the suite short); the drivers use
close_time/open_time of 0.15 s so a full stroke ends just inside them, and the CAN node refreshes its inputs
every 20 ms and watches the driver's heartbeat with a 0.15 s timeout. Every CAN test has its own virtual channel.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, cast

import pytest

import drivers
from drivers.emulators.cia401 import Cia401ValveEmulator, CylinderRig, PneumaticCylinder, Position, ValveKind
from drivers.emulators.modbus_io import ModbusIOEmulator
from drivers.gripper.cia401_valve import Cia401ValveGripper, Cia401ValveOptions
from drivers.gripper.modbus_valve import ModbusValveGripper, ModbusValveOptions
from drivers.gripper.valve import ValveGripper, ValveOptions, ValveState, classify
from ftgrasp.errors import DeviceTimeout, DriverError
from ftgrasp.hal import GripperCommand, GripperState, Lifecycle

OPEN, CLOSE = GripperCommand.OPEN, GripperCommand.CLOSE
STROKE_TIME = 0.1  # s, the emulated cylinder's full stroke
CLOSE_TIME = OPEN_TIME = 0.15  # s
BUS_TIMEOUT = 0.15  # s, the CAN node's consumer heartbeat timeout
PART = 0.040  # m
KINDS = ["cia401", "modbus"]
_channels = itertools.count()


# --- the pure parts ------------------------------------------------------------------------------------
def reading(open_sw: bool, closed_sw: bool, commanded: GripperCommand | None, pressure_ok: bool = True) -> GripperState:
    return GripperState(None, open_sw, closed_sw, pressure_ok, 0.0, commanded)


@pytest.mark.parametrize(("open_sw", "closed_sw", "commanded", "since", "expected", "words"), [
    (True, False, OPEN, 0.1, ValveState.OPEN, "open switch on"),
    (False, False, OPEN, 0.1, ValveState.MOVING, "opening"),
    (False, False, OPEN, 0.6, ValveState.FAULT, "neither switch"),
    (False, True, OPEN, 0.6, ValveState.FAULT, "closed switch is still on"),
    (False, True, CLOSE, 0.05, ValveState.CLOSED_EMPTY, "nothing is held"),
    (False, False, CLOSE, 0.4, ValveState.MOVING, "closing"),
    (False, False, CLOSE, 0.5, ValveState.CLOSED_ON_PART, "stopped on a part"),
    (True, False, CLOSE, 0.1, ValveState.MOVING, "closing"),
    (True, False, CLOSE, 0.6, ValveState.FAULT, "open switch is still on"),
    (True, True, CLOSE, 0.6, ValveState.FAULT, "stuck"),
    (False, False, None, float("inf"), ValveState.FAULT, "no command since configure"),
    (True, False, None, float("inf"), ValveState.OPEN, "open switch on"),
])
def test_classify(open_sw: bool, closed_sw: bool, commanded: GripperCommand | None, since: float,
                  expected: ValveState, words: str) -> None:
    status = classify(reading(open_sw, closed_sw, commanded), since, close_time=0.5, open_time=0.5)
    assert status.state is expected
    assert words in status.reason


def test_classify_pressure_loss_is_a_fault_even_when_holding() -> None:
    status = classify(reading(False, False, CLOSE, pressure_ok=False), 5.0, 0.5, 0.5)
    assert status.state is ValveState.FAULT and "pressure" in status.reason


def test_options_wiring_and_fail_safe_levels() -> None:
    assert ValveOptions().levels_for(OPEN) == {0: True}  # rest closed: energised opens
    assert ValveOptions().fault_levels() == {0: False}
    assert ValveOptions(rest="open", output=3).fault_levels() == {3: True}  # rest open: held closed by power
    double = ValveOptions(valve="double", close_output=4, open_output=5)
    assert double.levels_for(CLOSE) == {4: True, 5: False} and double.fault_levels() == {4: False, 5: False}
    with pytest.raises(ValueError, match="close_output/open_output"):
        ValveOptions(close_output=1)
    with pytest.raises(ValueError, match="no rest position"):
        ValveOptions(valve="double", rest="open")
    with pytest.raises(ValueError, match="different inputs"):
        ValveOptions(open_input=2, pressure_input=2)
    with pytest.raises(ValueError, match="bits 0–7"):
        Cia401ValveOptions(output=8)


def test_cylinder_model() -> None:
    def switches(c: PneumaticCylinder) -> tuple[bool, bool]:
        return c.open_switch, c.closed_switch

    c = PneumaticCylinder(stroke=0.08, full_stroke_time=0.2)
    assert switches(c) == (False, True)  # rest closed, unpowered
    c.set_solenoid(True)
    c.advance(0.1)
    assert c.opening == pytest.approx(0.04) and switches(c) == (False, False)  # flow-limited: half way
    c.advance(0.2)
    assert c.opening == pytest.approx(0.08) and switches(c) == (True, False)
    c.set_part(PART)
    c.set_solenoid(False)  # the spring returns the valve: close
    c.advance(1.0)
    assert c.opening == pytest.approx(PART) and c.holding and switches(c) == (False, False)
    c.pressure = False
    c.set_part(None)
    c.advance(1.0)
    assert c.opening == pytest.approx(PART)  # no air: the fingers stay
    d = PneumaticCylinder(valve="double")
    d.set_coils(close=False, open=True)
    d.set_coils(close=False, open=False)  # both off: holds
    d.advance(1.0)
    assert d.open_switch


# --- the drivers against their emulators ---------------------------------------------------------------
@dataclass
class Rig:
    emulator: Any  # Cia401ValveEmulator | ModbusIOEmulator
    driver: ValveGripper


@pytest.fixture
def make_rig() -> Iterator[Callable[..., Rig]]:
    made: list[Rig] = []

    def make(kind: str, valve: str = "single", rest: str = "closed", configure: bool = True, **options: Any) -> Rig:
        cylinder = PneumaticCylinder(full_stroke_time=STROKE_TIME, valve=cast(ValveKind, valve),
                                     rest=cast(Position, rest))
        opts: dict[str, Any] = {"valve": valve, "pressure_input": 2, "close_time": CLOSE_TIME,
                                "open_time": OPEN_TIME, **({"rest": rest} if valve == "single" else {}), **options}
        emulator: CylinderRig
        driver: ValveGripper
        if kind == "cia401":
            bus = {"interface": "virtual", "channel": f"grip-{next(_channels)}"}
            emulator = Cia401ValveEmulator(bus, 1, cylinder).start()
            can_opts = {"input_refresh": 0.02, "bus_timeout": BUS_TIMEOUT, **opts}
            driver = Cia401ValveGripper(Cia401ValveOptions(**bus, **can_opts))
        else:
            emulator = ModbusIOEmulator(1, cylinder).start()
            driver = ModbusValveGripper(ModbusValveOptions(port=emulator.port, **{"poll_period": 0.02, **opts}))
        rig = Rig(emulator, driver)
        made.append(rig)
        if configure:
            driver.configure()
            driver.activate()
        return rig

    yield make
    for rig in made:
        rig.driver.close()
        rig.emulator.stop()


def wait_for(driver: ValveGripper, state: ValveState, timeout: float = 1.0, words: str = "") -> Any:
    """Poll ``valve_state()`` until it is ``state`` with ``words`` in the reason, or ``timeout`` s passed."""
    deadline = time.monotonic() + timeout
    while True:
        status = driver.valve_state()
        if (status.state is state and words in status.reason) or time.monotonic() > deadline:
            return status
        time.sleep(0.005)


def read_until_it_fails(driver: ValveGripper, timeout: float = 1.0) -> None:
    """Read until the driver raises (the exception propagates); fail the test if it never does."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        driver.read()
        time.sleep(0.01)
    pytest.fail(f"read() kept working for {timeout} s")


@pytest.mark.parametrize("valve", ["single", "double"])
@pytest.mark.parametrize("kind", KINDS)
def test_open_close_empty_and_close_on_a_part(make_rig: Callable[..., Rig], kind: str, valve: str) -> None:
    rig = make_rig(kind, valve)
    d, emu = rig.driver, rig.emulator
    d.write(OPEN)
    assert wait_for(d, ValveState.OPEN).state is ValveState.OPEN
    state = d.read()
    assert state.open_switch and not state.closed_switch and state.pressure_ok and state.commanded is OPEN
    assert emu.opening == pytest.approx(0.08, abs=0.001)  # the reed switch makes 1 mm before the end stop

    d.write(CLOSE)  # nothing between the fingers
    status = wait_for(d, ValveState.CLOSED_EMPTY)
    assert status.state is ValveState.CLOSED_EMPTY and d.read().closed_switch

    d.write(OPEN)
    wait_for(d, ValveState.OPEN)
    emu.set_part(PART)
    d.write(CLOSE)
    assert d.valve_state().state is ValveState.MOVING  # the fingers leave the open stop
    status = wait_for(d, ValveState.CLOSED_ON_PART)
    assert status.state is ValveState.CLOSED_ON_PART, status.reason
    assert status.since_command_s >= CLOSE_TIME  # only after close_time: before, it is still "closing"
    state = d.read()
    assert not state.open_switch and not state.closed_switch and state.opening is None
    assert emu.opening == pytest.approx(PART) and emu.holding


def test_double_solenoid_pulses_and_holds(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("modbus", "double", pulse_time=0.05)
    rig.driver.write(OPEN)
    assert rig.emulator.coils[:2] == [False, True]  # the open coil is energised...
    time.sleep(0.12)
    assert rig.emulator.coils[:2] == [False, False]  # ...for pulse_time only; the valve holds
    assert wait_for(rig.driver, ValveState.OPEN).state is ValveState.OPEN


@pytest.mark.parametrize("kind", KINDS)
def test_stuck_switch_is_a_fault_with_a_reason(make_rig: Callable[..., Rig], kind: str) -> None:
    rig = make_rig(kind)
    d, emu = rig.driver, rig.emulator
    d.write(OPEN)
    wait_for(d, ValveState.OPEN)
    emu.stick_switch("closed", True)  # the closed reed welded shut while the fingers are open
    status = wait_for(d, ValveState.FAULT, 0.3)
    assert status.state is ValveState.FAULT and "both reed switches" in status.reason
    emu.stick_switch("closed", None)
    emu.stick_switch("open", True)  # now the open switch sticks: closing on a part never clears it
    emu.set_part(PART)
    d.write(CLOSE)
    status = wait_for(d, ValveState.FAULT, words="open switch is still on")
    assert status.state is ValveState.FAULT and "open switch is still on" in status.reason
    assert status.since_command_s >= CLOSE_TIME


@pytest.mark.parametrize("kind", KINDS)
def test_pressure_loss(make_rig: Callable[..., Rig], kind: str) -> None:
    rig = make_rig(kind)
    rig.emulator.set_part(PART)
    rig.driver.write(OPEN)
    wait_for(rig.driver, ValveState.OPEN)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    rig.emulator.lose_pressure()
    status = wait_for(rig.driver, ValveState.FAULT, 0.3)
    assert status.state is ValveState.FAULT and "pressure" in status.reason
    assert rig.driver.read().pressure_ok is False
    rig.emulator.restore_pressure()
    assert wait_for(rig.driver, ValveState.CLOSED_ON_PART).state is ValveState.CLOSED_ON_PART


@pytest.mark.parametrize("kind", KINDS)
def test_deactivate_and_close_leave_a_held_part_held(make_rig: Callable[..., Rig], kind: str) -> None:
    rig = make_rig(kind)
    rig.emulator.set_part(PART)
    rig.driver.write(OPEN)
    wait_for(rig.driver, ValveState.OPEN)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    rig.driver.deactivate()
    assert rig.driver.valve_state().state is ValveState.CLOSED_ON_PART
    rig.driver.close()
    rig.driver.close()  # twice is fine
    assert rig.driver.state is Lifecycle.CLOSED
    time.sleep(BUS_TIMEOUT + 0.1)  # a CAN node still watching our heartbeat would now apply its error values
    assert rig.emulator.holding and rig.emulator.opening == pytest.approx(PART)


@pytest.mark.parametrize("kind", KINDS)
def test_close_leaves_an_open_gripper_open(make_rig: Callable[..., Rig], kind: str) -> None:
    rig = make_rig(kind)
    rig.driver.write(OPEN)
    wait_for(rig.driver, ValveState.OPEN)
    rig.driver.close()
    time.sleep(BUS_TIMEOUT + 0.1)  # a CAN node still watching our heartbeat would now close the gripper
    assert rig.emulator.opening == pytest.approx(0.08, abs=0.001)
    if kind == "cia401":
        assert rig.emulator.comm_faults == 0 and rig.emulator.nmt_state == "OPERATIONAL"


@pytest.mark.parametrize("kind", KINDS)
def test_reconnecting_to_a_held_part_reports_it_and_moves_nothing(make_rig: Callable[..., Rig], kind: str) -> None:
    rig = make_rig(kind, rest="open")  # rest open: the output is on while closed
    rig.emulator.set_part(PART)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    rig.driver.close()
    again = type(rig.driver)(rig.driver.options)
    try:
        again.configure()
        status = again.valve_state()
        assert status.state is ValveState.CLOSED_ON_PART and again.read().commanded is CLOSE
        again.activate()
        again.write(CLOSE)  # already in effect: nothing to send
        assert rig.emulator.holding
    finally:
        again.close()


# --- Modbus: the bytes ---------------------------------------------------------------------------------
def crc_by_hand(frame: bytes) -> bytes:
    """CRC-16/MODBUS as the spec gives it: init 0xFFFF, each byte XORed in, 8 shifts with 0xA001; low byte first."""
    crc = 0xFFFF
    for byte in frame:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes([crc & 0xFF, crc >> 8])


def test_modbus_request_bytes(make_rig: Callable[..., Rig]) -> None:
    coil0_on = bytes.fromhex("01 05 00 00 FF 00") + crc_by_hand(bytes.fromhex("01 05 00 00 FF 00"))
    assert coil0_on == bytes.fromhex("01 05 00 00 FF 00 8C 3A")  # the spec's example
    coil0_off = bytes.fromhex("01 05 00 00 00 00 CD CA")
    read_inputs_0_to_2 = bytes.fromhex("01 02 00 00 00 03 38 0B")  # open, closed, pressure switch
    read_coil_0 = bytes.fromhex("01 01 00 00 00 01 FD CA")
    for frame in (coil0_off, read_inputs_0_to_2, read_coil_0):
        assert crc_by_hand(frame[:-2]) == frame[-2:]

    rig = make_rig("modbus")
    emu = rig.emulator
    assert emu.requests[0] == read_coil_0  # configure reads the coil back first...
    assert emu.requests[1] == read_inputs_0_to_2  # ...then the inputs
    rig.driver.write(OPEN)  # rest closed: energise the solenoid
    rig.driver.write(OPEN)  # already in effect: no second request
    rig.driver.write(CLOSE)
    writes = [r for r in emu.requests if r[1] == 5]
    assert writes == [coil0_on, coil0_off]
    assert set(emu.requests) <= {coil0_on, coil0_off, read_inputs_0_to_2, read_coil_0}


def test_modbus_double_solenoid_writes_both_coils_with_function_15(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("modbus", "double", pulse_time=0.03)
    rig.driver.write(CLOSE)
    time.sleep(0.08)
    writes = [r for r in rig.emulator.requests if r[1] in (5, 15)]
    assert writes == [bytes.fromhex("01 0F 00 00 00 02 01 01 1F 57"),  # close coil on, open coil off
                      bytes.fromhex("01 05 00 00 00 00 CD CA")]  # the pulse's end


# --- failures with clear messages ----------------------------------------------------------------------
def test_modbus_missing_port() -> None:
    driver = ModbusValveGripper(ModbusValveOptions(port="/dev/ttyFTGRASP-missing"))
    with pytest.raises(DriverError, match="no such port /dev/ttyFTGRASP-missing"):
        driver.configure()
    driver.close()


def test_modbus_no_answer_names_what_to_check(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("modbus", configure=False, slave_id=7, timeout_s=0.05)
    with pytest.raises(DeviceTimeout, match=r"no answer from slave 7 at 9600 baud .*check the slave id, the baud"):
        rig.driver.configure()


def test_modbus_silence_after_configure_fails_read(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("modbus", timeout_s=0.05, poll_period=0.02, stale_after=0.15)
    rig.emulator.silence()
    time.sleep(0.25)
    with pytest.raises(DeviceTimeout, match=r"no input poll succeeded .*no answer from slave 1"):
        rig.driver.read()
    rig.emulator.speak()
    time.sleep(0.1)
    assert rig.driver.read().closed_switch


def test_modbus_address_outside_the_module(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("modbus", configure=False, closed_input=12)  # the module has inputs 0–7
    with pytest.raises(DriverError, match=r"illegal address .*check the coil and input addresses"):
        rig.driver.configure()


def test_cia401_bad_interface() -> None:
    driver = Cia401ValveGripper(Cia401ValveOptions(interface="no-such-interface", channel="x"))
    with pytest.raises(DriverError, match=r"cannot open CAN interface no-such-interface.*use one of python-can's"):
        driver.configure()


def test_cia401_no_node_names_what_to_check() -> None:
    driver = Cia401ValveGripper(Cia401ValveOptions(interface="virtual", channel=f"empty-{next(_channels)}",
                                                   node_id=5, timeout_s=0.05))
    with pytest.raises(DeviceTimeout, match=r"node 5 .*did not answer .*check the node id .*bitrate"):
        driver.configure()
    driver.close()


# --- CiA 401: the fail-safe ----------------------------------------------------------------------------
@pytest.mark.parametrize(("valve", "rest", "mask", "value"), [
    ("single", "closed", 0b01, 0b00),  # de-energised = closed: the error value is off
    ("single", "open", 0b01, 0b01),  # de-energised = open: the error value must be ON
    ("double", "closed", 0b11, 0b00),  # both coils off: the valve holds
])
def test_cia401_fail_safe_objects_and_lost_bus(make_rig: Callable[..., Rig], valve: str, rest: str, mask: int,
                                               value: int) -> None:
    rig = make_rig("cia401", valve, rest)
    emu: Cia401ValveEmulator = rig.emulator
    assert emu.od_value(0x6206, 1) & mask == mask
    assert emu.od_value(0x6207, 1) & mask == value
    emu.set_part(PART)
    rig.driver.write(OPEN)
    wait_for(rig.driver, ValveState.OPEN)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    emu.lose_bus()
    assert emu.outputs & mask == value
    time.sleep(STROKE_TIME + 0.05)  # an opening valve would have dropped the part by now
    assert emu.holding and emu.opening == pytest.approx(PART)
    with pytest.raises(DeviceTimeout, match="no heartbeat"):
        read_until_it_fails(rig.driver)
    assert emu.holding


def test_cia401_controller_crash_trips_the_nodes_consumer_heartbeat(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("cia401", rest="open")
    emu: Cia401ValveEmulator = rig.emulator
    emu.set_part(PART)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    rig.driver._master_heartbeat.stop()  # type: ignore[attr-defined]  # the controller dies: no clean close
    time.sleep(BUS_TIMEOUT + 0.1)
    assert emu.comm_faults == 1 and emu.fault_reason == "heartbeat of node 127 lost"
    assert emu.nmt_state == "PRE-OPERATIONAL" and emu.holding  # error value ON holds a rest-open valve closed
    with pytest.raises(DriverError, match="PRE-OPERATIONAL, not OPERATIONAL: it saw a communication fault"):
        rig.driver.read()


def test_cia401_power_loss_with_rest_open_drops_the_part(make_rig: Callable[..., Rig]) -> None:
    """Why ``rest: closed`` is the default: 0x6207 covers a lost bus, nothing covers a lost supply."""
    rig = make_rig("cia401", rest="open")
    rig.emulator.set_part(PART)
    rig.driver.write(CLOSE)
    wait_for(rig.driver, ValveState.CLOSED_ON_PART)
    rig.emulator.lose_power()
    time.sleep(STROKE_TIME + 0.05)
    assert rig.emulator.opening == pytest.approx(0.08) and not rig.emulator.holding
    assert rig.emulator.comm_faults == 0  # a dead node applies no error values


def test_cia401_lost_heartbeat(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("cia401", heartbeat=0.05, stale_after=0.15)
    assert rig.driver.read().closed_switch
    rig.emulator.lose_heartbeat()
    with pytest.raises(DeviceTimeout, match=r"no heartbeat for \d+ ms .*check the cable"):
        read_until_it_fails(rig.driver)


def test_cia401_inputs_on_sync(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig("cia401", inputs_on="sync", sync_period=0.01)
    rig.driver.write(OPEN)
    status = wait_for(rig.driver, ValveState.OPEN)
    assert status.state is ValveState.OPEN
    assert time.monotonic() - rig.driver.read().stamp < 0.05  # a TPDO per SYNC


def test_registered_as_gripper_drivers() -> None:
    assert drivers.load("cia401-valve", "gripper") is Cia401ValveGripper
    assert drivers.load("modbus-valve", "gripper") is ModbusValveGripper
