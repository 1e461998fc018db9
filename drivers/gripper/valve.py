"""What every pneumatic valve gripper shares: the valve and reed-switch options, the command → output logic, the
classification of the switches, and a `ValveGripper` base class that leaves only the bus to its subclasses.

The hardware (``docs/protocols.md``, "Pneumatic gripper"): a two-finger cylinder driven by a 5/2 valve, with
a magnetic (reed or PNP) switch at each end stop and, optionally, a pressure switch on the supply.

- **single**: one solenoid output, spring return. Without power the valve goes to its ``rest`` position, so
  ``rest`` is a decision about what happens when the power or the bus is lost. The default, ``rest: closed``,
  means the fingers close (or stay closed) without power: a held ORU is never dropped. The price is that an open
  gripper closes when its power is cut: keep hands out of it. Energised = the other position.
- **double**: two solenoid outputs (``close_output``, ``open_output``), each pulsed for ``pulse_time``; the valve
  holds its last position with both off, through a power or bus loss too.

The switches are classified by `classify`: a close command with neither switch on after ``close_time`` means
the fingers stopped on a part; the closed switch on means they went all the way (nothing held); neither switch
``open_time`` after an open command, both switches at once (a stuck switch) and a lost supply pressure are
faults.

An analog finger opening (a position sensor on the cylinder, wired to an analog input of the module) is optional:
``opening: {counts: [c_closed, c_open], mm: [0 mm, 80 mm]}`` (`OpeningCalibration`, a two-point line from the
input's counts to the opening) turns it on, and ``GripperState.opening`` is then that line at the newest counts;
absent, there is no readout and ``opening`` is None. `ValveGripper.capabilities` says which.
"""

from __future__ import annotations

import contextlib
import enum
import math
import threading
import time
from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ftgrasp.errors import DriverError
from ftgrasp.hal import DriverContext, Gripper, GripperCapabilities, GripperCommand, GripperState
from ftgrasp.quantities import Length, Time

ValveKind = Literal["single", "double"]
Rest = Literal["closed", "open"]


class ValveState(enum.Enum):
    """What the reed switches, the pressure switch and the last command say about the fingers."""

    OPEN = "open"
    CLOSED_ON_PART = "closed on a part"
    CLOSED_EMPTY = "closed empty"
    MOVING = "moving"
    FAULT = "fault"


@dataclass(frozen=True, slots=True)
class ValveStatus:
    """A `ValveState` with the reason in words and the time (s) from the last command to the input sample
    (``inf`` when the command was found on the outputs at configure, i.e. long settled)."""

    state: ValveState
    reason: str
    since_command_s: float


def classify(reading: GripperState, since_command_s: float, close_time: float, open_time: float) -> ValveStatus:
    """Classify one reading of a valve gripper.

    ``since_command_s``: seconds from ``reading.commanded`` being written to the sample (negative when the
    sample is older than the command); ``close_time``/``open_time``: seconds a full stroke may take before a
    missing end-stop switch means something (a part, or a fault).
    """
    s = since_command_s
    ago = f"{s:.2f} s" if math.isfinite(s) else "long"

    def status(state: ValveState, reason: str) -> ValveStatus:
        return ValveStatus(state, reason, s)

    if reading.open_switch and reading.closed_switch:
        return status(ValveState.FAULT, "both reed switches are on at once: one is stuck or mis-wired (a welded "
                                        "reed, a switch slid along the cylinder, a short on the input)")
    if not reading.pressure_ok:
        return status(ValveState.FAULT, "supply pressure lost (pressure switch off): the fingers have no force; "
                                        "check the air supply and its hose")
    command = reading.commanded
    if command is None:
        if reading.open_switch:
            return status(ValveState.OPEN, "open switch on (no command since configure)")
        if reading.closed_switch:
            return status(ValveState.CLOSED_EMPTY, "closed switch on (no command since configure): nothing held")
        return status(ValveState.FAULT, "neither switch on and no command since configure: the fingers are closed "
                                        "on a part or stuck between the end stops; command open or close")
    if command is GripperCommand.OPEN:
        if reading.open_switch:
            return status(ValveState.OPEN, "open switch on")
        if s < open_time:
            return status(ValveState.MOVING, f"opening ({s:.2f} s of open_time {open_time:g} s)")
        if reading.closed_switch:
            return status(ValveState.FAULT, f"commanded open {ago} ago but the closed switch is still on: the valve "
                                            "did not switch (air, solenoid, wiring) or the closed switch is stuck")
        return status(ValveState.FAULT, f"commanded open {ago} ago and neither switch is on (open_time "
                                        f"{open_time:g} s): the fingers are blocked or the open switch is off its mark")
    if reading.closed_switch:
        return status(ValveState.CLOSED_EMPTY, "closed switch on: the fingers closed all the way, nothing is held")
    if s < close_time:
        return status(ValveState.MOVING, f"closing ({s:.2f} s of close_time {close_time:g} s)")
    if reading.open_switch:
        return status(ValveState.FAULT, f"commanded close {ago} ago but the open switch is still on: the valve did "
                                        "not switch (air, solenoid, wiring) or the open switch is stuck")
    return status(ValveState.CLOSED_ON_PART, f"neither switch on {ago} after the close command (close_time "
                                             f"{close_time:g} s): the fingers stopped on a part")


class OpeningCalibration(BaseModel):
    """A two-point calibration of the analog opening: the input reads ``counts[0]`` at the opening ``mm[0]`` and
    ``counts[1]`` at ``mm[1]`` (lengths with units, ``[0 mm, 80 mm]``; plain numbers are metres), linear between
    and beyond (a reading past a point is reported as it is, not clipped)."""

    model_config = ConfigDict(extra="forbid")

    counts: tuple[int, int] = Field(description="the input's counts at the two calibration openings")
    mm: tuple[Length, Length] = Field(description="the two calibration openings (lengths: [0 mm, 80 mm])")

    @model_validator(mode="after")
    def _two_points(self) -> Self:
        if self.counts[0] == self.counts[1]:
            raise ValueError(f"opening.counts are both {self.counts[0]}: measure the input at two different "
                             "openings (e.g. closed and open)")
        if self.mm[0] == self.mm[1]:
            raise ValueError("opening.mm are the same opening twice: give the two openings the counts were read at")
        return self

    def opening(self, counts: int) -> float:
        """The opening (m) for ``counts``."""
        (c0, c1), (m0, m1) = self.counts, self.mm
        return m0 + (counts - c0) * (m1 - m0) / (c1 - c0)


class ValveOptions(BaseModel):
    """The valve and its switches; outputs and inputs are bit numbers (CiA 401) or coil / discrete-input
    addresses (Modbus). Times accept units (``"300 ms"``); plain numbers are seconds."""

    model_config = ConfigDict(extra="forbid")

    valve: ValveKind = Field("single", description="single: one solenoid, spring return; double: two pulsed "
                                                   "solenoids, holds its last position")
    rest: Rest = Field("closed", description="single: the position without power (closed: a held part is never "
                                             "dropped on a power or bus loss)")
    output: int | None = Field(None, ge=0, description="single: the solenoid's output (default 0); energised = "
                                                       "the position that is not the rest")
    close_output: int | None = Field(None, ge=0, description="double: the close solenoid's output (default 0)")
    open_output: int | None = Field(None, ge=0, description="double: the open solenoid's output (default 1)")
    pulse_time: Time = Field(0.1, gt=0, description="double: how long each solenoid is energised (s)")
    open_input: int = Field(0, ge=0, description="the open end-stop switch's input")
    closed_input: int = Field(1, ge=0, description="the closed end-stop switch's input")
    pressure_input: int | None = Field(None, ge=0, description="the supply pressure switch's input (on = "
                                                               "pressure present); None: not wired")
    inputs_active_low: bool = Field(False, description="true when a switch that is made reads 0 (NPN, NC)")
    close_time: Time = Field(0.5, gt=0, description="closing without the closed switch for this long means a "
                                                    "part stopped the fingers (s)")
    open_time: Time = Field(0.5, gt=0, description="opening without the open switch for this long is a fault (s)")
    opening: OpeningCalibration | None = Field(None, description="an analog finger opening and its two-point "
                                                                 "calibration; None: switches only, no readout")

    @model_validator(mode="after")
    def _wiring(self) -> Self:
        if self.valve == "single":
            if self.close_output is not None or self.open_output is not None:
                raise ValueError("a single-solenoid valve has one output: set `output`, not close_output/open_output")
            if self.output is None:
                self.output = 0
        else:
            if self.output is not None:
                raise ValueError("a double-solenoid valve has two outputs: set close_output and open_output, "
                                 "not `output`")
            if "rest" in self.model_fields_set:
                raise ValueError("a double-solenoid valve has no rest position (it holds its last one): drop `rest`")
            self.close_output = 0 if self.close_output is None else self.close_output
            self.open_output = 1 if self.open_output is None else self.open_output
            if self.close_output == self.open_output:
                raise ValueError(f"close_output and open_output are both {self.close_output}: use two outputs")
        inputs = [self.open_input, self.closed_input] + ([self.pressure_input] if self.pressure_input is not None
                                                         else [])
        if len(set(inputs)) != len(inputs):
            raise ValueError(f"open_input, closed_input and pressure_input must be different inputs, got {inputs}")
        return self

    # --- derived wiring --------------------------------------------------------------------------------
    @property
    def outputs(self) -> tuple[int, ...]:
        """The outputs this valve uses (single: the solenoid; double: close, open)."""
        if self.valve == "single":
            assert self.output is not None
            return (self.output,)
        assert self.close_output is not None and self.open_output is not None
        return (self.close_output, self.open_output)

    @property
    def inputs(self) -> tuple[int, ...]:
        """The inputs this valve uses: open switch, closed switch, then the pressure switch when wired."""
        extra = (self.pressure_input,) if self.pressure_input is not None else ()
        return (self.open_input, self.closed_input, *extra)

    def levels_for(self, command: GripperCommand) -> dict[int, bool]:
        """The output levels ``command`` sets (double: the start of the pulse; the coil goes off after
        ``pulse_time``)."""
        if self.valve == "single":
            non_rest = GripperCommand.OPEN if self.rest == "closed" else GripperCommand.CLOSE
            return {self.outputs[0]: command is non_rest}
        close, open_ = self.outputs
        return {close: command is GripperCommand.CLOSE, open_: command is GripperCommand.OPEN}

    def fault_levels(self) -> dict[int, bool]:
        """The levels that keep a held part held when the link is lost (CiA 401's 0x6207 error values).

        single: the close level (rest closed → off; rest open → **on**, so only a bus loss is covered: a
        power loss still opens a rest-open valve); double: both coils off (the valve holds where it is).
        """
        if self.valve == "single":
            return self.levels_for(GripperCommand.CLOSE)
        return dict.fromkeys(self.outputs, False)

    def command_of(self, levels: Mapping[int, bool]) -> GripperCommand | None:
        """The command that output ``levels`` (read back from the module) stand for; None when they do not say
        (a double-solenoid valve with both coils off)."""
        if self.valve == "single":
            return next(c for c in GripperCommand if self.levels_for(c)[self.outputs[0]] == levels[self.outputs[0]])
        close, open_ = self.outputs
        if levels[close] != levels[open_]:
            return GripperCommand.CLOSE if levels[close] else GripperCommand.OPEN
        return None

    def describe(self) -> str:
        """``"single-solenoid (rest closed) on output 0"`` or ``"double-solenoid on outputs 0 (close), 1 (open)"``."""
        if self.valve == "single":
            return f"single-solenoid (rest {self.rest}) on output {self.outputs[0]}"
        return f"double-solenoid on outputs {self.outputs[0]} (close), {self.outputs[1]} (open)"


@dataclass
class _Pulse:
    coil: int
    ends: float  # monotonic s
    timer: threading.Timer


class ValveGripper(Gripper):
    """A valve gripper on some digital I/O module; subclasses move the bits (`_set_outputs`, `_get_inputs`).

    ``write`` with the command already in effect does nothing (a loop may repeat it every tick without bus
    traffic or restarting the stroke timer). ``deactivate`` and ``close`` never touch the outputs, except that
    a double-solenoid pulse in progress is finished (its coil switched off after ``pulse_time``).
    """

    Options: ClassVar[type[BaseModel]] = ValveOptions

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name)
        if not isinstance(self.options, self.Options) or not isinstance(self.options, ValveOptions):
            raise DriverError(f"{self.name}: options must be {self.Options.__name__}, "
                              f"not {type(self.options).__name__}")
        self.valve: ValveOptions = self.options
        self._io_lock = threading.RLock()
        self._commanded: GripperCommand | None = None
        self._commanded_at = -math.inf
        self._pressure_was_ok = True
        self._pulse: _Pulse | None = None
        self._pulse_error: tuple[int, BaseException] | None = None

    # --- the bus, for subclasses -----------------------------------------------------------------------
    @abstractmethod
    def _set_outputs(self, levels: Mapping[int, bool]) -> None:
        """Drive the given outputs (others keep their level). Raises `DriverError`."""

    @abstractmethod
    def _get_inputs(self) -> tuple[Mapping[int, bool], float]:
        """The newest electrical level of every input in ``valve.inputs`` and the monotonic time (s) it was
        sampled, without waiting on the bus. Raises `DriverError`/`DeviceTimeout` when the link is down."""

    def _get_opening_counts(self) -> int | None:
        """The newest counts of the analog opening input (read with the inputs, without waiting on the bus), or
        None when the module has none configured. A subclass that can read one overrides this."""
        return None

    def _opening_source(self) -> str:
        """Where the analog opening comes from, for people (`GripperCapabilities.opening_source`)."""
        return "analog input, two-point calibration"

    def capabilities(self) -> GripperCapabilities:
        """End switches always; an opening readout when ``opening`` (its calibration) is configured."""
        stroke = float(self.valve.close_time)
        if self.valve.opening is None:
            return GripperCapabilities(end_switches=True, opening=False, stroke_time=stroke)
        return GripperCapabilities(end_switches=True, opening=True, opening_source=self._opening_source(),
                                   stroke_time=stroke)

    def _adopt_outputs(self, levels: Mapping[int, bool]) -> None:
        """Take the command the outputs already stand for (read back at configure) as the last command, settled
        long ago: reconnecting to a gripper that holds a part reports it as closed on the part at once."""
        self._commanded = self.valve.command_of(levels)
        self._commanded_at = -math.inf

    # --- reading -----------------------------------------------------------------------------------------
    def _read(self) -> GripperState:
        self._raise_pulse_error()
        levels, stamp = self._get_inputs()
        v = self.valve

        def made(channel: int) -> bool:
            return bool(levels[channel]) != v.inputs_active_low

        pressure_ok = True if v.pressure_input is None else made(v.pressure_input)
        with self._io_lock:
            if pressure_ok and not self._pressure_was_ok and self._commanded is not None:
                self._commanded_at = max(self._commanded_at, stamp)  # the air is back: the stroke starts now
            self._pressure_was_ok = pressure_ok
            commanded = self._commanded
        opening = None
        if v.opening is not None:
            counts = self._get_opening_counts()
            opening = None if counts is None else v.opening.opening(counts)
        return GripperState(opening, open_switch=made(v.open_input), closed_switch=made(v.closed_input),
                            pressure_ok=pressure_ok, stamp=stamp, commanded=commanded)

    def valve_state(self) -> ValveStatus:
        """Read the inputs and classify them (`classify`): open, closed on a part, closed empty, moving or a
        fault, with the reason. Raises like `read`."""
        reading = self.read()
        with self._io_lock:
            since = reading.stamp - self._commanded_at
        return classify(reading, since, self.valve.close_time, self.valve.open_time)

    # --- writing -----------------------------------------------------------------------------------------
    def _write(self, command: GripperCommand) -> None:
        self._raise_pulse_error()
        with self._io_lock:
            if command is self._commanded:
                return
            levels = self.valve.levels_for(command)
            if self.valve.valve == "single":
                self._set_outputs(levels)
            else:
                self._cancel_pulse()  # its coil goes off in this same write
                coil = next(ch for ch, on in levels.items() if on)
                try:
                    self._set_outputs(levels)
                finally:  # even when the write failed half-way, the coil must not stay on
                    self._start_pulse(coil)
            self._commanded = command
            self._commanded_at = time.monotonic()

    def _start_pulse(self, coil: int) -> None:
        duration = self.valve.pulse_time
        timer = threading.Timer(duration, lambda: self._end_pulse(timer))
        timer.daemon = True
        self._pulse = _Pulse(coil, time.monotonic() + duration, timer)
        timer.start()

    def _end_pulse(self, timer: threading.Timer) -> None:
        with self._io_lock:
            pulse = self._pulse
            if pulse is None or pulse.timer is not timer:
                return  # cancelled, or finished by close
            self._pulse = None
            try:
                self._set_outputs({pulse.coil: False})
            except Exception as exc:  # reported by the next read or write
                self._pulse_error = (pulse.coil, exc)

    def _cancel_pulse(self) -> None:
        if self._pulse is not None:
            self._pulse.timer.cancel()
            self._pulse = None

    def _finish_pulse(self) -> None:
        """For `_on_close`: let a pulse in progress run its full length, then switch its coil off (a spool cut
        short may stop half-way); best effort, the link may already be gone."""
        with self._io_lock:
            pulse, self._pulse = self._pulse, None
            if pulse is None:
                return
            pulse.timer.cancel()
            time.sleep(max(0.0, pulse.ends - time.monotonic()))
            with contextlib.suppress(Exception):  # closing: nothing is left to report to
                self._set_outputs({pulse.coil: False})

    def _raise_pulse_error(self) -> None:
        if self._pulse_error is None:
            return
        (coil, exc), self._pulse_error = self._pulse_error, None
        raise DriverError(f"{self.name}: could not switch output {coil} off at the end of its pulse ({exc}): the "
                          "coil may still be energised; the valve holds, but the other coil cannot switch it "
                          "until this one is off") from exc

    def identity(self) -> dict[str, Any]:
        """The driver name and the valve's wiring."""
        return {"driver": self.name, "valve": self.valve.describe(), "inputs": {
            "open": self.valve.open_input, "closed": self.valve.closed_input, "pressure": self.valve.pressure_input,
            "active_low": self.valve.inputs_active_low}}
