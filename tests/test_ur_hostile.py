"""The UR drivers against controllers that misbehave: a connection ended in the middle of the set-up, answers of
the wrong size or with control characters, data packages with NaN, inf or an overflowing rotation vector, a
stream that stalls or drops while the servo program starts, and a driver asked who it is before it connected.

Each must be a `DriverError` of one line naming the driver and what to check, and must leave nothing moving and
no program running on the controller.

Sources of the numbers: UR's RTDE guide (the header, uint16 size + uint8 type; 'V' answers one uint8; the types
of the outputs each driver asks for), the drivers' defaults (``stale_after`` 50 ms, ``connect_timeout`` 1 s,
``max_step`` 10 mm) and the emulator's start pose (`drivers.emulators.ur`).
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from drivers.emulators.ur import UrEmulator
from drivers.ur import drivers as ur_drivers
from drivers.ur.drivers import (
    UrForceTorque,
    UrForceTorqueOptions,
    UrRtdeArm,
    UrRtdeArmOptions,
    UrToolValve,
    UrToolValveOptions,
)
from drivers.ur.rtde import RtdeClient
from ftgrasp import spatial
from ftgrasp.cli import cli
from ftgrasp.errors import DeviceTimeout, DriverError, FtgraspError
from ftgrasp.hal import Lifecycle
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session
from tests.fixtures.rtde_wire import package, split_packages
from tests.fixtures.waiting import wait_until
from tests.test_ur import ports
from tests.test_ur_rtde_client import ur_answers

# The outputs ur-ft asks for (drivers.ur.drivers.UrForceTorque.OUTPUTS), typed as the RTDE guide types them:
# timestamp DOUBLE, actual_TCP_force, actual_TCP_pose and tcp_offset VECTOR6D.
FT_TYPES = "DOUBLE,VECTOR6D,VECTOR6D,VECTOR6D"
CONNECT_TIMEOUT_S = 0.5  # shorter than the driver's default 1 s: every wait here ends well inside it
NAN = float("nan")


class ClosingController:
    """A TCP server on 127.0.0.1 that answers RTDE set-up requests as a UR controller does (``ur_answers``) and
    closes the connection instead of answering ``close_at`` (a request type), or, with ``close_at`` ``"after S"``,
    right after it answered the start request."""

    def __init__(self, close_at: str, answer: Callable[[bytes, bytes], bytes] | None = None) -> None:
        self.close_at = close_at
        self.answer = answer or ur_answers(output_types=FT_TYPES)
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        with contextlib.suppress(OSError):  # the listener closed at the test's end
            while True:
                conn, _ = self.server.accept()
                self._one(conn)

    def _one(self, conn: socket.socket) -> None:
        buf = b""
        with conn:
            while True:
                chunk = conn.recv(4096)
                if not chunk:
                    return
                buf += chunk
                packages, buf = split_packages(buf)
                for k, body in packages:
                    if k.decode() == self.close_at:
                        return
                    conn.sendall(self.answer(k, body))
                    if k == b"S" and self.close_at == "after S":
                        return

    def close(self) -> None:
        self.server.close()


@pytest.fixture
def closing() -> Iterator[Callable[..., ClosingController]]:
    made: list[ClosingController] = []

    def make(close_at: str, answer: Callable[[bytes, bytes], bytes] | None = None) -> ClosingController:
        c = ClosingController(close_at, answer)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


@pytest.fixture
def emu() -> Iterator[UrEmulator]:
    with UrEmulator(rtde_port=0, script_port=0, seed=1) as e:
        yield e


def ft_options(port: int) -> UrForceTorqueOptions:
    return UrForceTorqueOptions(host="127.0.0.1", rtde_port=port, connect_timeout=CONNECT_TIMEOUT_S)


def arm_options(emu: UrEmulator) -> UrRtdeArmOptions:
    return UrRtdeArmOptions(host="127.0.0.1", rtde_port=emu.rtde_port, script_port=emu.script_port)


def first_error(read: Callable[[], object], what: str) -> DriverError:
    """Call ``read`` until it raises a `DriverError` (the emulator's next data package carries the fault); the
    error."""
    caught: list[DriverError] = []

    def failed() -> bool:
        try:
            read()
        except DriverError as exc:
            caught.append(exc)
            return True
        return False

    wait_until(failed, what)
    return caught[0]


def reads(read: Callable[[], object]) -> bool:
    """Whether ``read`` returns without a `DriverError`."""
    try:
        read()
    except DriverError:
        return False
    return True


# --- the set-up ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("close_at", ["V", "v", "O", "S"])
def test_a_connection_ended_during_set_up_is_a_driver_error(closing: Callable[..., ClosingController],
                                                            close_at: str) -> None:
    c = closing(close_at)
    driver = UrForceTorque(ft_options(c.port))
    with pytest.raises(DriverError, match=r"ur-ft: the controller at 127.0.0.1:\d+ ended the RTDE connection during "
                                          rf"set-up \('{close_at}' request"):
        driver.configure()
    driver.close()


def test_a_connection_ended_right_after_the_start_answer_fails_configure(
        closing: Callable[..., ClosingController]) -> None:
    driver = UrForceTorque(ft_options(closing("after S").port))
    with pytest.raises(DeviceTimeout, match=r"ur-ft: the RTDE connection to 127.0.0.1:\d+ dropped"):
        driver.configure()  # not a configured sensor whose first read fails
    driver.close()


def test_ftgrasp_check_against_a_port_that_hangs_up_names_the_fault_on_one_line(
        closing: Callable[..., ClosingController]) -> None:
    port = closing("V").port
    sets = [a for role in ("ft", "arm", "gripper") for a in ("--set", f"drivers.{role}.options.rtde_port={port}")]
    result = CliRunner().invoke(cli, ["check", "--profile", "ur5e-emulated", "--seconds", "0.1", *sets])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    assert "ended the RTDE connection during set-up ('V' request" in result.output


def test_a_host_name_no_resolver_takes_is_a_driver_error() -> None:
    # DNS labels are at most 63 characters (RFC 1035): Python's idna codec refuses a longer one with a
    # UnicodeError, before any resolver is asked
    driver = UrForceTorque(UrForceTorqueOptions(host="a" * 64 + ".example", connect_timeout=CONNECT_TIMEOUT_S))
    with pytest.raises(DriverError, match=r"ur-ft: cannot reach the controller's RTDE interface at a{64}"):
        driver.configure()
    driver.close()


def test_a_protocol_answer_of_two_bytes_is_not_called_a_refusal(closing: Callable[..., ClosingController]) -> None:
    def two_bytes(kind: bytes, payload: bytes) -> bytes:  # the guide: 'V' answers one uint8
        return package(b"V", b"\x01\x01") if kind == b"V" else ur_answers()(kind, payload)
    client = RtdeClient("127.0.0.1", closing("none", two_bytes).port, who="ur-test", timeout=CONNECT_TIMEOUT_S)
    with pytest.raises(DriverError, match=r"an answer of 2 bytes to the RTDE protocol version request .* not 1"):
        client.connect()
    client.close()


def test_types_with_line_breaks_are_named_on_one_line(closing: Callable[..., ClosingController]) -> None:
    def garbled(kind: bytes, payload: bytes) -> bytes:
        if kind == b"O":
            return package(b"O", b"\x01DOUBLE,VECTOR6D,\r\nVECTOR6D,\x00")  # four types, two of them garbled
        return ur_answers(output_types=FT_TYPES)(kind, payload)
    driver = UrForceTorque(ft_options(closing("none", garbled).port))
    with pytest.raises(DriverError, match=r"types this driver does not know") as info:
        driver.configure()
    assert len(str(info.value).splitlines()) == 1, str(info.value)
    driver.close()


def test_identity_before_configure_names_the_controller_it_will_use() -> None:
    for driver in (UrForceTorque(UrForceTorqueOptions(host="10.0.0.7")),
                   UrRtdeArm(UrRtdeArmOptions(host="10.0.0.7")),
                   UrToolValve(UrToolValveOptions(host="10.0.0.7"))):
        assert driver.identity()["controller"].startswith("10.0.0.7:30004")  # 30004: RTDE's port


# --- what the data packages hold -------------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "value"), [
    ("actual_TCP_force", (NAN, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ("actual_TCP_force", (0.0, 0.0, math.inf, 0.0, 0.0, 0.0)),
    ("actual_TCP_pose", (-0.49, -0.13, 0.33, NAN, 0.0, 0.0)),
    ("actual_TCP_pose", (-0.49, -0.13, 0.33, 1e300, 0.0, 0.0)),  # its square overflows: no rotation
    ("tcp_offset", (0.0, 0.0, NAN, 0.0, 0.0, 0.0)),
])
def test_a_wrist_sample_with_nan_inf_or_an_overflowing_pose_is_refused(
        emu: UrEmulator, field: str, value: tuple[float, ...]) -> None:
    with UrForceTorque(ft_options(emu.rtde_port)) as ft:
        ft.activate()
        assert np.all(np.isfinite(ft.read().wrench))
        emu.force_output(field, value)
        error = first_error(ft.read, f"a read that refuses {field}")
    assert f"ur-ft: the controller at 127.0.0.1:{emu.rtde_port} sent {field} with NaN, inf" in str(error)


def test_a_stream_whose_timestamp_stands_still_goes_stale_and_one_that_goes_back_is_refused(emu: UrEmulator) -> None:
    """The controller stamps each package with its own clock (RTDE guide: timestamp, s since the controller
    started). A package repeated (a stalled or replayed stream) is no new sample: the F/T sequence stands still and
    the read goes stale after stale_after (50 ms); a timestamp that goes back is a replay or a restart."""
    with UrForceTorque(ft_options(emu.rtde_port)) as ft:
        ft.activate()
        first = ft.read()
        wait_until(lambda: ft.read().seq > first.seq, "a second package")
        emu.force_output("timestamp", (1.0e6,))  # later than any real one: accepted once, then repeated
        wait_until(lambda: ft.read().seq > first.seq + 1, "the forced package")
        frozen = ft.read().seq
        error = first_error(ft.read, "a read that goes stale")
        assert isinstance(error, DeviceTimeout) and "no RTDE data package" in str(error)
        assert "none newer than the controller's timestamp 1000000.0 s" in str(error)
        assert frozen >= first.seq + 1
    with UrForceTorque(ft_options(emu.rtde_port)) as ft:  # a fresh connection: its stream starts from 1e6 s
        ft.activate()
        ft.read()
        emu.force_output("timestamp", (1.0,))
        error = first_error(ft.read, "a read that refuses a timestamp going back")
    assert "ur-ft: the controller's timestamp went back from 1000000.000 s to 1.000 s" in str(error)


@pytest.mark.parametrize(("field", "value"), [
    ("actual_q", (0.0, NAN, 0.0, 0.0, 0.0, 0.0)),
    ("actual_TCP_pose", (NAN,) * 6),
    ("speed_scaling", (NAN,)),
])
def test_an_arm_read_with_nan_is_refused(emu: UrEmulator, field: str, value: tuple[float, ...]) -> None:
    with UrRtdeArm(arm_options(emu)) as arm:
        emu.force_output(field, value)
        error = first_error(arm.read, f"a read that refuses {field}")
        assert f"sent {field} with NaN" in str(error)
        with pytest.raises(DriverError, match=f"sent {field} with NaN"):
            arm.activate()  # NaN speed_scaling compared as not under 100 %, a NaN pose taken as the hold target
    assert not emu.programs_received  # nothing was sent to the controller


def test_a_nan_pose_at_activate_cannot_lift_the_step_limit(emu: UrEmulator) -> None:
    """A NaN pose taken as the last setpoint made every step from it compare as within max_step."""
    with UrRtdeArm(arm_options(emu)) as arm:
        here = arm.read().flange
        emu.force_output("actual_TCP_pose", (NAN,) * 6)
        wait_until(lambda: math.isnan(arm.client.latest()[0]["actual_TCP_pose"][0]), "a data package with it")
        with contextlib.suppress(DriverError):
            arm.activate()  # refused; were it not, the NaN pose would be the last setpoint
        emu.force_output("actual_TCP_pose", None)
        wait_until(lambda: reads(arm.read), "finite poses again")
        if arm.state is not Lifecycle.ACTIVE:
            arm.activate()
        with pytest.raises(DriverError, match=r"50.0 mm .* \(max_step 10 mm"):
            arm.write(here @ spatial.transform(p=[0.05, 0.0, 0.0]))  # 50 mm: five times max_step


# --- the servo program's start ---------------------------------------------------------------------------------
@pytest.mark.parametrize("fault", ["stall", "drop_connections"])
def test_an_activate_that_fails_after_the_upload_ends_the_program(emu: UrEmulator, monkeypatch: pytest.MonkeyPatch,
                                                                  fault: str) -> None:
    upload = ur_drivers.send_script

    def upload_then_fault(*args: Any, **kwargs: Any) -> None:
        # before the program arrives, so that no data package can show it playing
        if fault == "stall":
            emu.stall(1.0)  # 20 times stale_after (50 ms)
        else:
            emu.drop_connections()
            wait_until(lambda: arm.client._error is not None, "the driver to see the connection drop")
        upload(*args, **kwargs)
        wait_until(lambda: emu.program_running, "the program to start")
        monkeypatch.setattr(ur_drivers, "send_script", upload)  # the stop program goes out as it is

    arm = UrRtdeArm(arm_options(emu))
    arm.configure()
    monkeypatch.setattr(ur_drivers, "send_script", upload_then_fault)
    with pytest.raises(DeviceTimeout):
        arm.activate()
    arm.close()
    wait_until(lambda: not emu.program_running, "the servo program to end", timeout=2.0)
    assert emu.programs_received[-1].startswith("def ftgrasp_stop():")


# --- in the wall-clock loop ------------------------------------------------------------------------------------
@pytest.mark.hil  # the wall-clock 8 ms loop over the RTDE emulator: run alone
def test_a_nan_pose_mid_session_is_named_as_the_controllers_and_ends_the_program(
        tmp_path: Path) -> None:
    """ur-ft moves the wrench to the flange with actual_TCP_pose: a NaN pose was a NaN wrench, blamed on the
    sensor and its cable."""
    field = "actual_TCP_pose"
    with UrEmulator(rtde_port=0, script_port=0, surface_below=0.005, seed=1) as e:
        profile = load_profile("ur5e-emulated", ports(e))
        session = Session(profile, "hold", out=tmp_path)
        timer = threading.Timer(0.3, lambda: e.force_output(field, (NAN,) * 6))
        with pytest.raises(FtgraspError) as info, session:
            timer.start()
            session.run(Hold(round(5.0 / profile.loop.period)))  # 5 s: the NaN comes 0.3 s in
        timer.cancel()
        message = str(info.value)
        assert len(message.splitlines()) == 1 and f"sent {field} with NaN" in message, message
        wait_until(lambda: not e.program_running, "the program to end")
        assert e.programs_received[-1].startswith("def ftgrasp_stop():")


def test_a_program_state_the_servo_program_never_writes_is_a_stopped_program(emu: UrEmulator) -> None:
    """output_int_register_25 holds 0-4 (drivers.ur.program.ProgramState); 99 means another program runs."""
    with UrRtdeArm(arm_options(emu)) as arm:
        arm.activate()
        emu.force_output("output_int_register_25", (99,))
        error = first_error(arm.read, "a read that refuses program state 99")
    assert "the control program stopped on the controller" in str(error) and "unknown (99)" in str(error)
    wait_until(lambda: not emu.program_running, "the program to end")
