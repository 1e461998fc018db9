"""The PyBullet twin's three drivers: ``twin-ft``, ``twin-arm``, ``twin-gripper``.

They share one `TwinWorld` through the driver context (built when the first of them is configured, closed when
the last is closed) and register it as the session's simulation, so the session runs them on the sim clock.
All stamps are the world's physics time (s).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from drivers.arm import puma560
from drivers.simulated import SimulatedCellDriver
from drivers.twin.gripper import PneumaticGripperModel, TwinGripperOptions
from drivers.twin.sensor_model import TestbedSensorModel
from drivers.twin.world import TIME_STEP, TwinArmOptions, TwinSensorOptions, TwinWorld, world_for
from ftgrasp.hal import (
    Arm,
    ArmState,
    ForceTorqueSensor,
    Gripper,
    GripperCommand,
    GripperState,
    WrenchSample,
)

Array = NDArray[np.float64]


class _TwinDriver(SimulatedCellDriver):
    cell: ClassVar[str] = "twin"
    world: TwinWorld

    def _attach(self) -> None:
        self.world = world_for(self.context)
        self.world.attach(self)

    def _on_configure(self) -> None:
        self._attach()

    def _on_close(self) -> None:
        world = getattr(self, "world", None)
        if world is not None:
            world.detach(self)


class SensorModel(Protocol):
    """How the twin's sensor turns the true wrench into what it reports (extension point: rate, window filter,
    delivery latency, speed-dependent noise). ``sample`` gets the true wrench (N, N·m, sensor frame) and the
    world time (s) and returns the reported wrench."""

    def sample(self, wrench: Array, time: float) -> Array: ...


class IdealSensorModel:
    """Reports the true wrench at the end of each control period."""

    def sample(self, wrench: Array, time: float) -> Array:
        return wrench.copy()


class TwinForceTorqueSensor(_TwinDriver, ForceTorqueSensor):
    """The wrist F/T sensor: PyBullet's reaction at the sensor's fixed joint, in the sensor frame, as the sensor
    reports it (the tool's weight along gravity at rest; see `TwinWorld.read_reaction`). One new sample (seq + 1)
    per `TwinWorld.advance`."""

    Options: ClassVar[type[BaseModel]] = TwinSensorOptions

    def _on_configure(self) -> None:
        super()._on_configure()
        o: TwinSensorOptions = self.options
        self.model: SensorModel = IdealSensorModel()
        if o.model == "testbed":
            twin = self.context.settings.get("twin", {}) or {}
            seed = o.seed if o.seed is not None else twin.get("seed")
            self.model = TestbedSensorModel(self.world, o.testbed, seed)

    def _read(self) -> WrenchSample:
        w = self.world
        wrench = self.model.sample(w.wrench, w.time)
        if isinstance(self.model, TestbedSensorModel):
            # The sensor's own counter and the time its sample was taken: repeats and staleness show, as on a
            # real 83 Hz sensor read every 28 ms.
            return WrenchSample(wrench, stamp=self.model.delivered_time, seq=self.model.delivered_seq)
        return WrenchSample(wrench, stamp=w.time, seq=w.seq)

    def identity(self) -> dict[str, Any]:
        testbed = isinstance(getattr(self, "model", None), TestbedSensorModel)
        kind = "testbed LORD sensor model" if testbed else "ideal sensor"
        return {"driver": self.name, "model": f"PyBullet twin: fixed-joint reaction, {kind}"}


class TwinArm(_TwinDriver, Arm):
    """The PUMA 560 on joint position servos. ``write`` solves the closed-form IK (the start configuration, the
    solution nearest the last target) and ramps the joints there over the next period; ``read`` is the FK of
    the *measured* joint angles, so servo lag and inertia show. IK failures raise `KinematicsError`."""

    Options: ClassVar[type[BaseModel]] = TwinArmOptions

    def _on_configure(self) -> None:
        super()._on_configure()
        self.configuration = puma560.configuration_of(self.world.q_start)
        self._q_target = self.world.servo.target.copy()

    def _read(self) -> ArmState:
        q = self.world.joint_positions()
        return ArmState(puma560.fkine(q), q, self.world.time)

    def _write(self, flange_setpoint: Any) -> None:
        T = np.asarray(flange_setpoint, dtype=float)
        q = puma560.ikine(T, self.configuration, self._q_target)
        self._q_target = q
        # Ramped over one control period, as the servo sees it: the physics steps of the last advance.
        self.world.servo.command(q, self.world.last_advance_steps)

    def identity(self) -> dict[str, Any]:
        return {"driver": self.name, "model": "PyBullet twin: PUMA 560 (standard DH), joint position servos",
                "configuration": self.configuration.code}

    def tool_pose(self) -> Array:
        """The measured tool frame S (4x4, base frame): FK of the joints times E."""
        T: Array = self._read().flange @ self.world.E
        return T


#: Jaws at rest on an end stop are left alone for this many physics steps and looked at on the next (every 8 ms).
REST_STEPS = 7


def _halved(drive: tuple[float, float]) -> tuple[float, float]:
    return 0.5 * drive[0], 0.5 * drive[1]


class TwinGripper(_TwinDriver, Gripper):
    """The pneumatic gripper: `gripper.PneumaticGripperModel` stepped with the physics (before every step), so
    the fingers take the flow-limited stroke time, stop on a part, and report reed switches, opening and supply
    pressure at world time. In the lug scene the fingers are bodies that the model drives (`drivers.twin.lug`);
    elsewhere they have no geometry (see `drivers.twin.gripper`)."""

    Options: ClassVar[type[BaseModel]] = TwinGripperOptions

    def _on_configure(self) -> None:
        super()._on_configure()
        self._commanded: GripperCommand | None = None
        self._woken = False
        self._resting = False
        self.model = PneumaticGripperModel(self.options)
        world = self.world
        fingers = world.fingers
        if fingers is None:
            self._hook = lambda: self.model.step(TIME_STEP, world.time + TIME_STEP)
        else:
            model = self.model
            rest = [0]  # physics steps left before a jaw at rest is looked at again

            def drive() -> None:
                if rest[0] > 0 and not self._woken:
                    rest[0] -= 1
                    return
                self._woken = False
                # One cylinder drives both jaws through the rack: half the rate and half the force each. Jaws
                # at rest on an end stop keep their motor settings; they are looked at again every
                # REST_STEPS + 1 steps, or at once when the valve is switched.
                dt = TIME_STEP * (1 + REST_STEPS) if rest[0] == 0 and self._resting else TIME_STEP
                held = world.drive_fingers(lambda opening: _halved(model.drive(dt, world.time + TIME_STEP, opening)))
                self._resting = held
                rest[0] = REST_STEPS if held else 0

            self.model.opening = fingers.opening(0.5 * sum(world.finger_half_gaps()))
            self._hook = drive
        world.pre_step.append(self._hook)

    def _on_close(self) -> None:
        world = getattr(self, "world", None)
        hook = getattr(self, "_hook", None)
        if world is not None and hook in world.pre_step:
            world.pre_step.remove(hook)
        super()._on_close()

    def lose_pressure(self) -> None:
        """Inject a supply pressure loss now (the ``pressure_loss_at`` option injects one at a set time)."""
        self.model.lose_pressure()

    def _read(self) -> GripperState:
        m = self.model
        return GripperState(m.opening, open_switch=m.open_switch, closed_switch=m.closed_switch,
                            pressure_ok=m.supply_ok, stamp=self.world.time, commanded=self._commanded)

    def _write(self, command: GripperCommand) -> None:
        self._commanded = command
        self.model.command(command)
        self._woken = True

