"""The pneumatic gripper both I/O emulators wrap: `PneumaticCylinder` (two fingers on a cylinder behind a 5/2
valve, with reed switches and a pressure switch), its `Wiring` to the module's outputs and inputs,
`AnalogScaling` (the opening as an analog input's counts), and `CylinderRig`, the base of
`drivers.emulators.cia401.Cia401ValveEmulator` and `drivers.emulators.modbus_io.ModbusIOEmulator`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from drivers.emulators.base import ThreadedEmulator

Position = Literal["open", "closed"]  # a valve position, an end stop, a reed switch
ValveKind = Literal["single", "double"]


class ValveSpool:
    """The 5/2 valve's spool and the reed switches a test can stick: what every cylinder model shares.

    ``single`` follows `set_solenoid` (energised = not ``rest``; off = the spring returns it to ``rest``);
    ``double`` follows `set_coils` (one coil on switches it, none or both hold). `_spool_moved` is called after each
    command that may have moved the spool (a model that drives something else with it overrides it)."""

    valve: ValveKind
    rest: Position
    spool: Position
    stuck: dict[Position, bool]

    def _spool_moved(self) -> None:
        """Hook: the spool may have moved."""

    def set_solenoid(self, on: bool) -> None:
        """Single-solenoid valve: energised → the position that is not ``rest``; off → ``rest`` (spring)."""
        if self.valve != "single":
            raise ValueError("set_solenoid is for a single-solenoid valve; use set_coils")
        other: Position = "open" if self.rest == "closed" else "closed"
        self.spool = other if on else self.rest
        self._spool_moved()

    def set_coils(self, close: bool, open: bool) -> None:
        """Double-solenoid valve: the close coil alone closes, the open coil alone opens, none or both hold."""
        if self.valve != "double":
            raise ValueError("set_coils is for a double-solenoid valve; use set_solenoid")
        if close != open:
            self.spool = "closed" if close else "open"
            self._spool_moved()

    def stick_switch(self, which: Position, value: bool | None) -> None:
        """Hold the ``open`` or ``closed`` reed switch at ``value`` whatever the fingers do; None frees it."""
        if value is None:
            self.stuck.pop(which, None)
        else:
            self.stuck[which] = value


class PneumaticCylinder(ValveSpool):
    """Two fingers on a double-acting cylinder behind a 5/2 valve, with reed switches and a pressure switch.

    ``opening`` runs from ``stroke`` (m, fully open) to 0 (closed); with air the fingers move towards the
    valve's side at a flow-limited ``stroke / full_stroke_time`` (m/s); a part of width ``w`` between them stops
    them at ``w``; without air they stay where they are. The reed switches are on within ``switch_band`` (m)
    of their end stop. The valve: ``single`` follows `set_solenoid` (energised = not ``rest``; off = the spring
    returns it to ``rest``); ``double`` follows `set_coils` (one coil on switches it, none or both hold).
    Not thread-safe: the emulators lock around it.
    """

    def __init__(self, stroke: float = 0.08, full_stroke_time: float = 0.2, valve: ValveKind = "single",
                 rest: Position = "closed", spool: Position | None = None, switch_band: float = 0.001) -> None:
        if stroke <= 0 or full_stroke_time <= 0:
            raise ValueError("stroke and full_stroke_time must be positive")
        self.stroke = stroke
        self.speed = stroke / full_stroke_time
        self.valve = valve
        self.rest: Position = rest
        self.spool: Position = spool if spool is not None else rest
        self.opening = 0.0 if self.spool == "closed" else stroke
        self.switch_band = switch_band
        self.part_width: float | None = None
        self.pressure = True
        self.stuck: dict[Position, bool] = {}

    # --- the world -----------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Move the fingers for ``dt`` seconds."""
        if not self.pressure or dt <= 0:
            return
        step = self.speed * dt
        if self.spool == "open":
            self.opening = min(self.stroke, self.opening + step)
            return
        w = self.part_width
        floor = w if w is not None and self.opening >= w - 1e-12 else 0.0
        self.opening = max(floor, self.opening - step)

    def set_part(self, width: float | None) -> None:
        """Put a part of ``width`` (m) between the fingers (it stops them when they close on it), or take it
        away (None: closed fingers then go on closing)."""
        if width is not None and not 0 < width < self.stroke:
            raise ValueError(f"a part must be narrower than the stroke ({self.stroke * 1e3:g} mm), got {width}")
        self.part_width = width

    @property
    def open_switch(self) -> bool:
        """The open end-stop switch (made = True)."""
        return self.stuck.get("open", self.opening >= self.stroke - self.switch_band)

    @property
    def closed_switch(self) -> bool:
        """The closed end-stop switch (made = True)."""
        return self.stuck.get("closed", self.opening <= self.switch_band)

    @property
    def pressure_ok(self) -> bool:
        """The supply pressure switch (made = pressure present)."""
        return self.pressure

    @property
    def holding(self) -> bool:
        """True when the fingers are closed on the part (valve closed, fingers at the part's width)."""
        return self.spool == "closed" and self.part_width is not None and abs(self.opening - self.part_width) < 1e-9


@dataclass(frozen=True)
class Wiring:
    """Which output drives which solenoid and which input each switch is on (bit numbers for CiA 401, coil
    and discrete-input addresses for Modbus). ``active_low``: a made switch reads 0. Unwired inputs read 0."""

    output: int = 0
    close_output: int = 0
    open_output: int = 1
    open_input: int = 0
    closed_input: int = 1
    pressure_input: int | None = 2
    active_low: bool = False

    def drive(self, cylinder: PneumaticCylinder, level: Callable[[int], bool]) -> None:
        """Make the valve follow the outputs; ``level(output)`` is an output's state."""
        if cylinder.valve == "single":
            cylinder.set_solenoid(level(self.output))
        else:
            cylinder.set_coils(level(self.close_output), level(self.open_output))

    def input_levels(self, cylinder: PneumaticCylinder) -> dict[int, bool]:
        """Input → electrical level for the wired switches."""
        made = {self.open_input: cylinder.open_switch, self.closed_input: cylinder.closed_switch}
        if self.pressure_input is not None:
            made[self.pressure_input] = cylinder.pressure_ok
        return {channel: on != self.active_low for channel, on in made.items()}


@dataclass(frozen=True)
class AnalogScaling:
    """How a position sensor on the cylinder shows the opening on an analog input: ``counts[0]`` at the opening
    ``opening[0]`` (m), ``counts[1]`` at ``opening[1]``, linear between and beyond, rounded to whole counts and
    held within the input's range ``limits`` (INTEGER16 by default; a Modbus register is 0–65535)."""

    counts: tuple[int, int] = (0, 16000)
    opening: tuple[float, float] = (0.0, 0.08)
    limits: tuple[int, int] = (-32768, 32767)

    def __post_init__(self) -> None:
        if self.counts[0] == self.counts[1] or self.opening[0] == self.opening[1]:
            raise ValueError(f"an analog scaling needs two different points, got counts {self.counts} at openings "
                             f"{self.opening} m")

    def counts_of(self, opening: float) -> int:
        """The input's counts at ``opening`` (m)."""
        (c0, c1), (m0, m1) = self.counts, self.opening
        value = round(c0 + (opening - m0) * (c1 - c0) / (m1 - m0))
        return max(self.limits[0], min(self.limits[1], value))


class CylinderRig(ThreadedEmulator):
    """A cylinder with its wiring, stepped in real time under a lock, with the faults a test injects; the base
    of both I/O emulators (each runs its module in a thread)."""

    def __init__(self, cylinder: PneumaticCylinder | None = None, wiring: Wiring | None = None) -> None:
        super().__init__()
        self.cylinder = cylinder if cylinder is not None else PneumaticCylinder()
        self.wiring = wiring if wiring is not None else Wiring()
        self._lock = threading.RLock()
        self._last_step = time.monotonic()

    def _step(self) -> None:
        """Advance the cylinder to now (call with the lock held)."""
        now = time.monotonic()
        self.cylinder.advance(now - self._last_step)
        self._last_step = now

    @property
    def opening(self) -> float:
        """The finger opening now (m)."""
        with self._lock:
            self._step()
            return self.cylinder.opening

    @property
    def holding(self) -> bool:
        """True when the fingers are closed on the part."""
        with self._lock:
            self._step()
            return self.cylinder.holding

    def set_part(self, width: float | None) -> None:
        """See `PneumaticCylinder.set_part` (m)."""
        with self._lock:
            self._step()
            self.cylinder.set_part(width)

    def stick_switch(self, which: Position, value: bool | None) -> None:
        """See `PneumaticCylinder.stick_switch`."""
        with self._lock:
            self.cylinder.stick_switch(which, value)

    def lose_pressure(self) -> None:
        """The air supply fails: the fingers stop where they are and the pressure switch opens."""
        with self._lock:
            self._step()
            self.cylinder.pressure = False

    def restore_pressure(self) -> None:
        """The air supply is back."""
        with self._lock:
            self._step()
            self.cylinder.pressure = True
