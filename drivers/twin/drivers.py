"""The PyBullet twin's three drivers: ``twin-ft``, ``twin-arm``, ``twin-gripper``.

They share one `TwinWorld` through the driver context (built when the first of them is configured, closed when
the last is closed) and register it as the session's simulation, so the session runs them on the sim clock.
All stamps are the world's physics time (s).

Each is a `ftgrasp.hal.GroundTruth` (what really happened, for the reporting layer only) and stages the CLI's
scenarios in its own options (`ftgrasp.hal.Driver.scenario_overrides`): the sensor driver owns the scene
(``--scene``, ``--dx`` … ``--rz``, ``--seed``), the arm the seated start, the gripper the valve's rest state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from drivers.arm import puma560
from drivers.simulated import SimulatedCellDriver
from drivers.twin.gripper import JawDrive, PneumaticGripperModel, TwinGripperOptions
from drivers.twin.options import SCENES, TwinArmOptions, TwinSensorOptions
from drivers.twin.physics import AXES, TIME_STEP
from drivers.twin.sensor_model import NO_WRENCH, AtiSensorModel, IdealSensorModel, SensorModel, TestbedSensorModel
from drivers.twin.world import TwinWorld, world_for
from ftgrasp.errors import ConfigError
from ftgrasp.hal import (
    Arm,
    ArmState,
    ForceTorqueSensor,
    Gripper,
    GripperCapabilities,
    GripperCommand,
    GripperState,
    Scenario,
    WrenchSample,
)

Array = NDArray[np.float64]


class _TwinDriver(SimulatedCellDriver):
    """What the three twin drivers share: the world, and the truth about it (`ftgrasp.hal.GroundTruth`)."""

    cell: ClassVar[str] = "twin"
    has_gui: ClassVar[bool] = True
    world: TwinWorld

    @classmethod
    def profile_problems(cls, profile: Any, options: Mapping[str, BaseModel]) -> list[str]:
        """The twin's drivers make one cell together: beside another cell's driver each would simulate a world of
        its own (a twin arm over a sim sensor feels nothing of the lug)."""
        twin = (TwinSensorOptions, TwinArmOptions, TwinGripperOptions)
        foreign = [role for role, o in options.items() if not isinstance(o, twin)]
        if not foreign:
            return []
        names = ", ".join(f"drivers.{role}: {getattr(profile.drivers, role).driver}" for role in foreign)
        return [f"the twin's drivers (twin-ft, twin-arm, twin-gripper) make one cell, and {names} is another's; "
                "use the twin's for every role, or none"]

    def _attach(self) -> None:
        self.world = world_for(self.context)
        self.world.attach(self)

    def _on_configure(self) -> None:
        self._attach()

    def _on_close(self) -> None:
        world = getattr(self, "world", None)
        if world is not None:
            world.detach(self)

    # --- GroundTruth ------------------------------------------------------------------------------------
    def ground_truth(self) -> dict[str, Any]:
        """The world's truth (`TwinWorld.ground_truth`): after close the last state seen; {} before configure."""
        world: TwinWorld | None = getattr(self, "world", None)
        return world.ground_truth() if world is not None else {}

    def true_contact_centre(self) -> Array | None:
        """The true contact centre now (`TwinWorld.contact_centre`, S, m); None without contact or world."""
        world: TwinWorld | None = getattr(self, "world", None)
        if world is None or world.closed:
            return None
        return world.contact_centre()

    def true_seat_error(self, tool_pose: Array) -> tuple[float, float] | None:
        """``tool_pose`` against the scene's true seat (mm, deg); None without a seat (pin, block) or world."""
        world: TwinWorld | None = getattr(self, "world", None)
        if world is None or not hasattr(world, "scene"):
            return None
        return world.scene.seat_error(np.asarray(tool_pose, dtype=float))


def _met_at_speed(profile: Any, clearance: float, key: str) -> list[str]:
    """A block or pin nearer than where the budget approach slows: it would be met at the free speed. Where it
    slows is ``strategy.approach_height`` less the Z tolerance and what a tilt within the X and Y tolerances adds at
    ``strategy.contact_reach`` (as `ftgrasp.strategy.approach.band_start` has it)."""
    approach = getattr(getattr(profile, "motions", None), "approach", None)
    if approach is None or getattr(approach, "schedule", "constant") != "budget":
        return []
    s = profile.strategy
    tol = s.tolerances
    rx, ry = s.contact_reach
    slows = float(s.approach_height - tol.dz - rx * math.sin(tol.ry) - ry * math.sin(tol.rx))
    if clearance >= slows:
        return []
    return [f"{key} {clearance * 1e3:.6g} mm puts the part before {slows * 1e3:.6g} mm, where the approach slows "
            f"from motions.approach.free_speed (strategy.approach_height {s.approach_height * 1e3:.6g} mm less its "
            "tolerances): set strategy.approach_height to where the part is, or motions.approach.schedule=constant"]


class TwinForceTorqueSensor(_TwinDriver, ForceTorqueSensor):
    """The wrist F/T sensor: PyBullet's reaction at the sensor's fixed joint, in the sensor frame, as the sensor
    reports it (the tool's weight along gravity at rest; see `TwinWorld.read_reaction`), through its sensor model
    (``model``: the testbed's LORD sensor, a fast ATI-class sensor, or ideal: one new sample, seq + 1, per
    `TwinWorld.advance`)."""

    Options: ClassVar[type[BaseModel]] = TwinSensorOptions

    @classmethod
    def scenario_overrides(cls, scenario: Scenario) -> list[str]:
        """The scene, the pose error (each axis a quantity with its unit) or its seed, as overrides of
        ``drivers.<role>.options.scene``. `ConfigError` for a scene the twin does not have."""
        key = f"drivers.{cls.role}.options.scene"
        out = []
        if scenario.scene is not None:
            if scenario.scene not in SCENES:
                raise ConfigError(f"--scene {scenario.scene}: the twin has no such scene; choose "
                                  f"{', '.join(SCENES[:-1])} or {SCENES[-1]}")
            out.append(f"{key}.name={scenario.scene}")
        # The axes, their units and the seed beside an error are checked by Scenario itself.
        out += [f"{key}.error.{axis}={scenario.error[axis]}" for axis in AXES if axis in scenario.error]
        if scenario.seed is not None:
            out.append(f"{key}.seed={int(scenario.seed)}")
        return out

    @classmethod
    def profile_problems(cls, profile: Any, options: Mapping[str, BaseModel]) -> list[str]:
        """On the lug the strategy must believe the lug the twin builds: ``strategy.approach_height`` and
        ``strategy.seat_offset`` equal to ``scene.lug.approach_height`` and ``scene.lug.seat_gap`` (to 1 µm)."""
        problems = super().profile_problems(profile, options)
        o = options.get(cls.role)
        strategy = getattr(profile, "strategy", None)
        if not isinstance(o, TwinSensorOptions) or strategy is None:
            return problems
        if o.scene.name != "lug":
            problems += _met_at_speed(profile, float(o.scene.clearance), f"drivers.{cls.role}.options.scene.clearance")
            return problems
        for ours, theirs, key in (("approach_height", "approach_height", "approach_height"),
                                  ("seat_offset", "seat_gap", "seat_gap")):
            believed, built = float(getattr(strategy, ours)), float(getattr(o.scene.lug, theirs))
            if abs(believed - built) > 1e-6:
                problems.append(f"strategy.{ours} {believed * 1e3:.6g} mm and drivers.{cls.role}.options.scene.lug."
                                f"{key} {built * 1e3:.6g} mm disagree: the strategy must believe the lug the twin "
                                "builds; set both")
        return problems

    def _on_configure(self) -> None:
        super()._on_configure()
        o: TwinSensorOptions = self.options
        self.model: SensorModel = IdealSensorModel()
        if o.model == "testbed":
            self.model = TestbedSensorModel(self.world, o.testbed, o.noise_seed)
        elif o.model == "ati":
            self.model = AtiSensorModel(self.world, o.ati, o.noise_seed)

    @property
    def filter_delay(self) -> float:
        """The ramp lag (s) of the sensor model's own filtering (`ForceTorqueSensor.filter_delay`)."""
        return float(getattr(getattr(self, "model", None), "ramp_lag", 0.0))

    def _read(self) -> WrenchSample:
        w = self.world
        return self.model.sample(w.wrench if self.model.reads_truth else NO_WRENCH, w.time, w.seq)

    def identity(self) -> dict[str, Any]:
        model = getattr(self, "model", None)
        kind = model.description if model is not None else f"{self.options.model} sensor model"
        return {"driver": self.name, "model": f"PyBullet twin: fixed-joint reaction, {kind}"}


class TwinArm(_TwinDriver, Arm):
    """The PUMA 560 on joint position servos. ``write`` solves the closed-form IK (the start configuration, the
    solution nearest the last target) and ramps the joints there over the next period; ``read`` is the FK of
    the *measured* joint angles, so servo lag and inertia show. IK failures raise `KinematicsError`."""

    Options: ClassVar[type[BaseModel]] = TwinArmOptions

    @classmethod
    def scenario_overrides(cls, scenario: Scenario) -> list[str]:
        """The seated start (``start: seated``); nothing else of a scenario is the arm's."""
        return [f"drivers.{cls.role}.options.start=seated"] if scenario.seated else []

    @classmethod
    def profile_problems(cls, profile: Any, options: Mapping[str, BaseModel]) -> list[str]:
        """``start: seated`` needs the lug scene of the twin's sensor."""
        problems = super().profile_problems(profile, options)
        ft_role = TwinForceTorqueSensor.role
        arm, ft = options.get(cls.role), options.get(ft_role)
        if (isinstance(arm, TwinArmOptions) and arm.start == "seated" and isinstance(ft, TwinSensorOptions)
                and ft.scene.name != "lug"):
            problems.append(f"drivers.{cls.role}.options.start: seated needs the lug scene (drivers.{ft_role}."
                            f"options.scene.name: lug, or --scene lug); the scene is {ft.scene.name}")
        return problems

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


class TwinGripper(_TwinDriver, Gripper):
    """The pneumatic gripper: `gripper.PneumaticGripperModel` stepped with the physics (before every step), so
    the fingers take the flow-limited stroke time, stop on a part, and report reed switches, opening and supply
    pressure at world time. In the lug scene the fingers are bodies that the model drives (`gripper.JawDrive`);
    elsewhere they have no geometry (see `drivers.twin.gripper`)."""

    Options: ClassVar[type[BaseModel]] = TwinGripperOptions

    @classmethod
    def scenario_overrides(cls, scenario: Scenario) -> list[str]:
        """The seated start: the valve at rest closed, so the fingers stay closed on the lug."""
        return [f"drivers.{cls.role}.options.rest=closed"] if scenario.seated else []

    def _on_configure(self) -> None:
        super()._on_configure()
        self._commanded: GripperCommand | None = None
        self.model = PneumaticGripperModel(self.options)
        self._readout = self.capabilities().opening
        world = self.world
        self._jaws: JawDrive | None = None
        self._hook: Callable[[], None]
        if world.jaws is None:
            self._hook = lambda: self.model.step(TIME_STEP, world.time + TIME_STEP)
        else:
            self._jaws = JawDrive(self.model, world.jaws, lambda: world.time)
            self._hook = self._jaws
        world.pre_step.append(self._hook)

    def _on_close(self) -> None:
        world = getattr(self, "world", None)
        hook = getattr(self, "_hook", None)
        if world is not None and hook in world.pre_step:
            world.pre_step.remove(hook)
        super()._on_close()

    def lose_pressure(self) -> None:
        """Inject a supply pressure loss now (the ``pressure_loss_at`` option injects one at a set time)."""
        if self._jaws is not None:
            self._jaws.wake()
        self.model.lose_pressure()

    def capabilities(self) -> GripperCapabilities:
        """End switches always; the opening readout unless ``opening_readout: false`` (switches only)."""
        o = self.options
        readout = bool(o.opening_readout) if isinstance(o, TwinGripperOptions) else True
        stroke = float(o.stroke_time) if isinstance(o, TwinGripperOptions) else None
        return GripperCapabilities(end_switches=True, opening=readout,
                                   opening_source="the twin's jaw joints" if readout else "", stroke_time=stroke)

    def _read(self) -> GripperState:
        m = self.model
        opening = m.opening if self._readout else None
        return GripperState(opening, open_switch=m.open_switch, closed_switch=m.closed_switch,
                            pressure_ok=m.supply_ok, stamp=self.world.time, commanded=self._commanded)

    def _write(self, command: GripperCommand) -> None:
        self._commanded = command
        if self._jaws is not None:
            self._jaws.wake()
        self.model.command(command)
