"""The kinematic cell's three drivers: ``sim-ft``, ``sim-arm``, ``sim-gripper``."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel

from drivers.sim.world import SimArmOptions, SimCellOptions, SimWorld, world_for
from drivers.simulated import SimulatedCellDriver
from ftgrasp.errors import DriverError
from ftgrasp.hal import (
    Arm,
    ArmState,
    ForceTorqueSensor,
    Gripper,
    GripperCapabilities,
    GripperCommand,
    GripperState,
    NoOptions,
    WrenchSample,
)

OPEN_WIDTH = 0.08
CLOSED_WIDTH = 0.0


class _SimDriver(SimulatedCellDriver):
    cell: ClassVar[str] = "sim"
    world: SimWorld

    def _attach(self) -> None:
        self.world = world_for(self.context)


class SimForceTorqueSensor(_SimDriver, ForceTorqueSensor):
    """The wrench the kinematic cell's contacts and payload put on the sensor, in the sensor frame."""

    Options: ClassVar[type[BaseModel]] = SimCellOptions

    def _on_configure(self) -> None:
        self._attach()

    def _read(self) -> WrenchSample:
        w = self.world
        return WrenchSample(w.wrench.copy(), stamp=w.time, seq=w.seq)

    def identity(self) -> dict[str, Any]:
        return {"driver": self.name, "model": "kinematic spring cell"}


class SimArm(_SimDriver, Arm):
    """A Cartesian arm that reaches each setpoint (or lags it by ``servo_lag``)."""

    Options: ClassVar[type[BaseModel]] = SimArmOptions

    def _on_configure(self) -> None:
        self._attach()
        self.writes = 0  # setpoints written (the fault injection counts them)

    def _read(self) -> ArmState:
        return ArmState(self.world.flange.copy(), None, self.world.time)

    def _write(self, flange_setpoint: Any) -> None:
        self.writes += 1
        if self.writes == self.options.fail_write_at:
            raise DriverError(f"{self.name}: bus off at setpoint {self.writes} (injected: "
                              "drivers.arm.options.fail_write_at)")
        self.world.command = flange_setpoint.copy()


class SimGripper(_SimDriver, Gripper):
    """Fingers that open or close in one tick; closed on nothing reports the closed switch."""

    Options: ClassVar[type[BaseModel]] = NoOptions

    def _on_configure(self) -> None:
        self._attach()
        self._commanded: GripperCommand | None = None

    def capabilities(self) -> GripperCapabilities:
        """End switches and an opening: the kinematic cell knows exactly where its fingers are."""
        return GripperCapabilities(end_switches=True, opening=True, opening_source="the kinematic cell's fingers")

    def _read(self) -> GripperState:
        closed = self.world.gripper_closed
        return GripperState(CLOSED_WIDTH if closed else OPEN_WIDTH, open_switch=not closed, closed_switch=closed,
                            pressure_ok=True, stamp=self.world.time, commanded=self._commanded)

    def _write(self, command: GripperCommand) -> None:
        self._commanded = command
        self.world.gripper_closed = command is GripperCommand.CLOSE
