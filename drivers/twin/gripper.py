"""The twin's pneumatic gripper: a pure model of two fingers on a double-acting cylinder, stepped at 1 kHz.

In the ``block`` and ``pin`` scenes the fingers are this model alone: they have no bodies, so they neither touch
the scene nor load the wrist sensor (``part_width`` stands in for a part). In the ``lug`` scene they are the
two prismatic links of `drivers.twin.lug` and `drive` gives the world their speed and force; the opening is
measured. What is modelled either way is what the controller sees of a pneumatic gripper (protocols "Pneumatic
gripper"):

- a single-solenoid 5/2 valve with spring return: it follows the command; before the first command it is in
  its ``rest`` state (closed by default: a gripper holding a part must not drop it), and the fingers start
  there;
- the finger force, supply pressure × piston area, F = p·π·d²/4 (5 bar on a 20 mm bore: 157 N);
- the speed, limited by the flow through the valve and restrictors: the opening rate follows ± v_max with a
  first-order lag ``flow_lag`` (τ), v_max chosen so that a full ``stroke`` takes ``stroke_time``
  (distance after t is v_max·(t − τ(1 − e^(−t/τ))), so v_max = stroke / (stroke_time − τ));
- the fingers stop at the end stops (opening 0 and ``stroke``) and on a part of ``part_width`` (None: nothing
  between them), where they press with F;
- two reed switches: open at opening ≥ stroke − ``switch_band``, closed at opening ≤ ``switch_band``, so a
  gripped part leaves both off;
- an opening readout (m);
- supply pressure loss, an injectable fault (``pressure_loss_at`` s, or `lose_pressure`): pressure_ok falls
  at once (the supply's pressure switch), the cylinder's pressure and with it the force decays with τ, and
  the fingers stop where they are.

Units SI: m, s, Pa, N.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ftgrasp.hal import GripperCommand
from ftgrasp.quantities import Length, Pressure, Time


class TwinGripperOptions(BaseModel):
    """Options of ``twin-gripper``: the pneumatic cylinder, its valve and what is between the fingers."""

    model_config = ConfigDict(extra="forbid")

    pressure: Pressure = Field(5.0e5, gt=0.0, description="supply pressure (gauge)")
    bore: Length = Field(0.020, gt=0.0, description="piston bore: the finger force is pressure × π·bore²/4")
    stroke: Length = Field(0.080, gt=0.0, description="opening between the fingers when fully open")
    stroke_time: Time = Field(0.3, gt=0.0, description="time of a full stroke at the flow-limited speed")
    flow_lag: Time = Field(0.02, ge=0.0, description="first-order lag of the finger speed (flow build-up)")
    switch_band: Length = Field(0.002, ge=0.0, description="reed switches: within this of an end stop")
    part_width: Length | None = Field(None, ge=0.0, description="part between the fingers (None: nothing)")
    rest: Literal["open", "closed"] = Field("closed", description="the spring-return valve's rest state")
    pressure_loss_at: Time | None = Field(None, ge=0.0, description="inject a supply pressure loss at this time")


class PneumaticGripperModel:
    """The cylinder, valve and switches of `TwinGripperOptions`; `step` advances it by ``dt`` s to ``time``."""

    def __init__(self, options: TwinGripperOptions) -> None:
        if options.flow_lag >= options.stroke_time:
            raise ValueError(f"twin-gripper: flow_lag {options.flow_lag} s must be below stroke_time "
                             f"{options.stroke_time} s")
        if options.part_width is not None and options.part_width > options.stroke:
            raise ValueError(f"twin-gripper: part_width {options.part_width} m is wider than the stroke "
                             f"{options.stroke} m")
        self.options = options
        self.area = math.pi * options.bore**2 / 4.0  # m²
        self.v_max = options.stroke / (options.stroke_time - options.flow_lag)  # m/s
        self.valve = GripperCommand.OPEN if options.rest == "open" else GripperCommand.CLOSE
        self.opening = options.stroke if self.valve is GripperCommand.OPEN else self.lower_stop
        self.speed = 0.0  # m/s, + opening
        self.cylinder_pressure = options.pressure  # Pa
        self.supply_ok = True
        self.time = 0.0

    @property
    def lower_stop(self) -> float:
        """Where closing stops: on the part, or at the closed end stop."""
        return self.options.part_width if self.options.part_width is not None else 0.0

    @property
    def force(self) -> float:
        """The force the cylinder drives the fingers with (N): p·A, decaying after a pressure loss."""
        return self.cylinder_pressure * self.area

    @property
    def grip_force(self) -> float:
        """The force on the part (N): the cylinder's force when closed on one, else 0."""
        on_part = self.options.part_width is not None and self.valve is GripperCommand.CLOSE
        return self.force if on_part and self.opening <= self.lower_stop + 1e-9 else 0.0

    @property
    def open_switch(self) -> bool:
        return self.opening >= self.options.stroke - self.options.switch_band

    @property
    def closed_switch(self) -> bool:
        return self.opening <= self.options.switch_band

    def command(self, command: GripperCommand) -> None:
        """The valve follows the command (solenoid energised or spring-returned)."""
        self.valve = command

    def lose_pressure(self) -> None:
        """The supply pressure is lost: pressure_ok false at once, the fingers stop, the force decays."""
        self.supply_ok = False
        self.speed = 0.0

    def _flow(self, dt: float, time: float) -> bool:
        """Supply, valve and flow over ``dt``: a pressure loss due by ``time``, the cylinder's pressure decaying
        without supply, else the speed following ± v_max with the flow lag. Returns whether there is supply."""
        o = self.options
        self.time = time
        if self.supply_ok and o.pressure_loss_at is not None and time >= o.pressure_loss_at:
            self.lose_pressure()
        decay = math.exp(-dt / o.flow_lag) if o.flow_lag > 0 else 0.0
        if not self.supply_ok:
            self.cylinder_pressure *= decay
            return False
        target = (1.0 if self.valve is GripperCommand.OPEN else -1.0) * self.v_max
        self.speed = target + (self.speed - target) * decay
        return True

    def drive(self, dt: float, time: float, opening: float) -> tuple[float, float]:
        """Physical fingers (the lug scene): valve, supply and flow as in `step`, the ``opening`` measured by the
        world. Returns the opening rate the flow allows (m/s, + opening) and the cylinder's force (N): the world
        drives the fingers at that rate within that force, so a finger on the lug stops and presses with it."""
        self.opening = opening
        if not self._flow(dt, time):
            return 0.0, self.force
        return self.speed, self.force

    def step(self, dt: float, time: float) -> None:
        if not self._flow(dt, time):
            return
        opening = self.opening + self.speed * dt
        low, high = self.lower_stop, self.options.stroke
        if opening <= low:
            opening, self.speed = low, 0.0
        elif opening >= high:
            opening, self.speed = high, 0.0
        self.opening = opening
