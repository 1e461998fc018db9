"""The twin's pneumatic gripper: a model of two fingers on a double-acting cylinder, stepped at 1 kHz, and the
mechanics of the jaws it drives when they are bodies.

In the ``block`` and ``pin`` scenes the fingers are the model alone (`PneumaticGripperModel.step`): they have no
bodies, so they neither touch the scene nor load the wrist sensor (``part_width`` stands in for a part). In the
``lug`` scene they are the two prismatic links of `puma_urdf` shaped by `lug.finger_geometry`: `Jaws` drives
those joints with the speed and force `PneumaticGripperModel.drive` gives (the rack, the cushions, the end stops),
`JawDrive` runs the two before every physics step, and the opening is measured. What is modelled either way is
what the controller sees of a pneumatic gripper (protocols "Pneumatic gripper"):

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
- an opening readout (m), or none (``opening_readout: false``: a valve gripper with reed switches only, whose
  `GripperState.opening` is None);
- supply pressure loss, an injectable fault (``pressure_loss_at`` s, or `lose_pressure`): pressure_ok falls
  at once (the supply's pressure switch), the cylinder's pressure and with it the force decays with τ, and
  the fingers stop where they are.

Units SI: m, s, Pa, N.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.twin.lug import FingerGeometry
from drivers.twin.physics import TIME_STEP
from drivers.twin.puma_urdf import FINGER_LINKS
from ftgrasp.hal import GripperCommand
from ftgrasp.quantities import Length, Pressure, Time

#: Jaws at rest (stalled on a part, held by their motors) are left alone for this many physics steps and looked at
#: on the next (every 8 ms).
REST_STEPS = 7
#: Jaws locked on an end stop (`Jaws.lock`) are left alone for this many steps (every 28 ms, a control period):
#: nothing but the valve (which wakes them, `JawDrive.wake`) or the supply (a scheduled loss ends the rest at its
#: time) can move them off it.
LOCKED_REST_STEPS = 27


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
    opening_readout: bool = Field(True, description="report the finger opening (false: reed switches only, as a "
                                                    "plain valve gripper)")

    @model_validator(mode="after")
    def _stageable(self) -> TwinGripperOptions:
        """What the model needs to run, refused at ``ftgrasp profile check`` rather than when the gripper opens:
        a speed that a flow build-up lag leaves finite, a part that fits between the open fingers, switches that
        cannot both be made at once, and a stroke the 1 kHz physics can resolve."""
        if self.flow_lag >= self.stroke_time:
            raise ValueError(f"flow_lag ({self.flow_lag * 1e3:g} ms) must be below stroke_time "
                             f"({self.stroke_time * 1e3:g} ms): the fingers would never reach their speed")
        if self.part_width is not None and self.part_width > self.stroke:
            raise ValueError(f"part_width ({self.part_width * 1e3:g} mm) is wider than the stroke "
                             f"({self.stroke * 1e3:g} mm)")
        if 2.0 * self.switch_band >= self.stroke:
            raise ValueError(f"switch_band ({self.switch_band * 1e3:g} mm) is half the stroke "
                             f"({self.stroke * 1e3:g} mm) or more: both reed switches would be made at once")
        # A stroke shorter than 10 physics steps (1 kHz) is a jump, not a motion the jaws' contacts can resolve.
        if self.stroke_time < 10 * TIME_STEP:
            raise ValueError(f"stroke_time ({self.stroke_time * 1e3:g} ms) is under 10 physics steps "
                             f"({10 * TIME_STEP * 1e3:g} ms)")
        # Plausibility for a pneumatic gripper on a PUMA-class arm: shop air is 6 bar, components are rated to
        # 10 bar (ISO 4414 practice); the twin's 20 mm bore and 80 mm stroke are a small parallel gripper.
        if self.pressure > 10e5:
            raise ValueError(f"pressure ({self.pressure / 1e5:g} bar) is above 10 bar, the rating of pneumatic "
                             "components on shop air")
        if self.bore > 0.1 or self.stroke > 0.3:
            raise ValueError(f"bore ({self.bore * 1e3:g} mm) or stroke ({self.stroke * 1e3:g} mm) is beyond a "
                             "gripper a PUMA 560 carries (at most 100 mm bore, 300 mm stroke)")
        return self


class PneumaticGripperModel:
    """The cylinder, valve and switches of `TwinGripperOptions`; `step` advances it by ``dt`` s to ``time``."""

    def __init__(self, options: TwinGripperOptions) -> None:
        self.options = options  # validated: `TwinGripperOptions._stageable` refuses what the model cannot run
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
            dt = min(dt, max(0.0, time - o.pressure_loss_at))  # the pressure decays from the loss on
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


class Jaws:
    """The two finger joints of the lug scene's gripper (`puma_urdf.FINGER_LINKS`, half gaps in m), driven by the
    cylinder through their velocity motors (`drive`).

    At construction they are put where the valve's ``rest`` state puts them (open or closed) and held there on
    their end stop (`lock`) until the gripper drives them.
    """

    #: The rack that synchronises the jaws: each jaw's speed is corrected by this (1/s) times its lead on the other.
    SYNC_GAIN = 200.0
    #: The jaw motors may push up to this many times the cylinder's force: the rack's strength, not the drive's.
    RACK_STRENGTH = 10.0
    #: End-of-stroke cushion (1/s): near an end stop a jaw's speed is at most this times the distance left.
    CUSHION = 50.0
    #: A jaw at rest within this of an end stop (m) is on it (`lock`).
    STOP_BAND = 1e-6

    def __init__(self, p: Any, client: int, robot: int, geometry: FingerGeometry,
                 rest: Literal["open", "closed"]) -> None:
        self.p, self.client, self.robot = p, client, robot
        self.geometry = geometry
        self.links = list(FINGER_LINKS)
        start = geometry.q_open if rest == "open" else geometry.q_closed  # where the spring-return valve holds them
        for link in self.links:
            p.resetJointState(robot, link, start, 0.0, physicsClientId=client)
            # The friction in a call of its own: PyBullet (3.2.7) puts a link's lateralFriction on the body's base
            # when the same call also sets damping or a collision margin (measured: the fingers kept the URDF's
            # 0.5, so a lug face's μ acted at half its value). The fingers are boxes, whose margin is inside them.
            p.changeDynamics(robot, link, lateralFriction=1.0, physicsClientId=client)
        # Pressed on their stop by the pressurised cylinder until the gripper driver drives them.
        self._locked: float | None = None
        self.lock(start)

    @property
    def locked(self) -> bool:
        """Whether the jaws are held on an end stop by their joint limits (`lock`)."""
        return self._locked is not None

    def half_gaps(self) -> tuple[float, float]:
        """Each finger's measured half gap (m): its inner face's distance from S's Z axis."""
        states = self.p.getJointStates(self.robot, self.links, physicsClientId=self.client)
        return float(states[0][0]), float(states[1][0])

    def opening(self) -> float:
        """The gripper's opening readout (m) for the jaws' mean measured half gap."""
        return self.geometry.opening(0.5 * sum(self.half_gaps()))

    def lock(self, stop: float) -> None:
        """Hold both jaws on the end stop ``stop`` (half gap, m) by their joint limits, motors off.

        A jaw the cylinder presses on its stop sits there whatever the arm does, as if the stop were rigid, and
        so does a joint whose limits are both the stop. The limit rows are in PyBullet's solver anyway and the
        motors' two rows cost about 3 µs a step, a tenth of a physics step: jaws spend most of a session on a
        stop. The locked joints' constraint forces stay inside the tool, as the motors' do.
        """
        p, cid = self.p, self.client
        for link in self.links:
            p.setJointMotorControl2(self.robot, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0,
                                    physicsClientId=cid)
            p.changeDynamics(self.robot, link, jointLowerLimit=stop, jointUpperLimit=stop, physicsClientId=cid)
        self._locked = stop

    def unlock(self) -> None:
        """The jaws' joint range back to the whole stroke, for the motors to drive them."""
        f = self.geometry
        for link in self.links:
            self.p.changeDynamics(self.robot, link, jointLowerLimit=f.q_closed, jointUpperLimit=f.q_open,
                                  physicsClientId=self.client)
        self._locked = None

    def seat(self) -> None:
        """Put the jaws at the lug's seat (``q_seat``), held there by their motors until the gripper presses them
        on the lug (the seated start)."""
        p, cid = self.p, self.client
        self.unlock()
        for link in self.links:
            p.resetJointState(self.robot, link, self.geometry.q_seat, 0.0, physicsClientId=cid)
            p.setJointMotorControl2(self.robot, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=50.0,
                                    physicsClientId=cid)

    def drive(self, cylinder: Callable[[float], tuple[float, float]]) -> bool:
        """The cylinder drives the jaws: ``cylinder(opening)`` gives, for the measured opening (m), the speed
        ``velocity`` (m/s of half gap, + opening) the flow allows and the force ``force`` (N per jaw) it stalls at.

        A pneumatic cylinder behind a flow restrictor slows as its load grows and stalls at p·A: while the jaws move,
        the common speed is ``velocity`` · (1 − push / ``force``), push being what the jaw motors pushed with in the
        last step along the drive. The jaws of a parallel gripper are synchronised by a rack and pinion, so one that
        is held back holds the other: each jaw's speed is corrected by ``SYNC_GAIN`` times its lead on the other,
        and the motors may push up to ``RACK_STRENGTH`` × ``force`` to keep them together. All of it is done with
        the jaws' velocity motors. A velocity motor held against a part presses with what PyBullet's iterative
        solver has reached when its iterations run out, not with its limit or the stall's force: measured on the
        seated lug, 18 N at 10 iterations, 66 N at the default 50 and 270-340 N at 200, against the cylinder's
        157 N; so the twin's clamp is softer than its cylinder. (Pressing with the force itself as a joint force,
        the rack a gear constraint, held 157 N on average but chattered by ±30 N at 1 kHz on the light fingers,
        which shook the center step's residual past its bounds.) PyBullet's gear constraint and TORQUE_CONTROL
        joint forces would leak into the wrist sensor's joint reaction although they are internal to the tool
        (measured: 0.3 N holding and 10 N on an end stop with the gear; the whole applied force with
        TORQUE_CONTROL, bullet3 #2966's kin). The motors' and the joint limits' rows misread a finger's load along
        its axis in that reaction too (`TwinWorld.joint_reaction`), so on the lug the world reports the payload's
        Newton-Euler balance instead (`world.PayloadBalance`), which no internal
        force enters. End-of-stroke cushions slow a jaw near its stop. Jaws at rest on a stop the cylinder
        presses them on are held there by their joint limits, motors off (`lock`), until it stops pressing them on it
        (the valve switched, the supply lost). Returns whether the jaws are at rest and held.
        """
        f = self.geometry
        p, cid, robot = self.p, self.client, self.robot
        (qr, vr, _, fr), (ql, vl, _, fl) = p.getJointStates(robot, self.links, physicsClientId=cid)
        velocity, force = cylinder(f.opening(0.5 * (qr + ql)))
        if self._locked is not None:
            toward = 1.0 if self._locked == f.q_open else -1.0
            if force > 1e-6 and velocity * toward > 0.0:
                return True  # still pressed on its stop
            self.unlock()
        common = velocity
        if force > 1e-6 and velocity != 0.0:
            direction = 1.0 if velocity > 0.0 else -1.0
            push = direction * 0.5 * (fr + fl)
            common = velocity * max(-1.0, 1.0 - push / force)
        targets = []
        for q, other in ((qr, ql), (ql, qr)):
            v = common - self.SYNC_GAIN * (q - other)
            if v > 0.0:
                v = min(v, self.CUSHION * max(0.0, f.q_open - q))
            elif v < 0.0:
                v = max(v, -self.CUSHION * max(0.0, q - f.q_closed))
            targets.append(v)
        limit = self.RACK_STRENGTH * force
        p.setJointMotorControlArray(robot, self.links, p.VELOCITY_CONTROL, targetVelocities=targets,
                                    forces=[limit, limit], physicsClientId=cid)
        # At rest: held still (on an end stop, or stalled on a part) by the motors as they are now set.
        held = bool(targets[0] == 0.0 and targets[1] == 0.0 and abs(vr) < 1e-4 and abs(vl) < 1e-4)
        if held and force > 1e-6:
            for stop, toward in ((f.q_open, 1.0), (f.q_closed, -1.0)):
                if velocity * toward > 0.0 and min(toward * (qr - stop), toward * (ql - stop)) > -self.STOP_BAND:
                    self.lock(stop)  # both jaws pressed on this stop
        return held


def _per_jaw(drive: tuple[float, float]) -> tuple[float, float]:
    """The cylinder's (opening rate, force) as each jaw's (speed, force): half the rate and the whole force."""
    return 0.5 * drive[0], drive[1]


class JawDrive:
    """The pre-step hook through which the cylinder model drives physical jaws: ``model.drive`` at the world time
    ``clock()`` + one step, `Jaws.drive` with what it gives.

    One cylinder drives both jaws through the rack: each moves at half the opening rate and presses with the
    cylinder's whole force p·A (`TwinGripperOptions.bore`: "the finger force"). By virtual work, a piston whose
    stroke is the opening's delivers F·v to two jaws each moving at v/2, so each takes F (half the force each
    would lose half the cylinder's work). Jaws at rest on an end
    stop keep their motor settings; they are looked at again every `REST_STEPS` + 1 steps (the model then advanced
    by that many steps at once), or at once when the valve is switched (`wake`).
    """

    def __init__(self, model: PneumaticGripperModel, jaws: Jaws, clock: Callable[[], float]) -> None:
        self.model, self.jaws, self.clock = model, jaws, clock
        self._rest = 0  # physics steps left before a jaw at rest is looked at again
        self._rested = 0  # the length of the rest that is under way (steps)
        self._woken = False
        model.opening = jaws.opening()

    def wake(self) -> None:
        """The valve or the supply is about to change: the model brought up to now with the inputs it had, and the
        jaws looked at before the next step. Call it before changing the model."""
        elapsed = self._rested - self._rest  # steps since the last look, of a rest cut short
        if elapsed > 0:
            self.model.drive(TIME_STEP * elapsed, self.clock(), self.model.opening)
            self._rested = self._rest
        self._woken = True

    def __call__(self) -> None:
        if self._rest > 0 and not self._woken:
            self._rest -= 1
            return
        self._woken = False
        dt = TIME_STEP * (1 + self._rested - self._rest)  # the steps since the last look (a wake cuts a rest short)
        model, clock = self.model, self.clock
        now = clock() + TIME_STEP
        held = self.jaws.drive(lambda opening: _per_jaw(model.drive(dt, now, opening)))
        rest = 0
        if held:
            rest = LOCKED_REST_STEPS if self.jaws.locked else REST_STEPS
            loss = model.options.pressure_loss_at
            if model.supply_ok and loss is not None:  # looked at again on the step the loss is due
                rest = max(0, min(rest, math.ceil((loss - now) / TIME_STEP - 1e-9) - 1))
        self._rest = self._rested = rest
