"""The kinematic cell's world: one per session, shared by its three drivers through the driver context.

Frames: base B with Z up; the flange pose T6 follows the commanded setpoint (ideally, or with a first-order
lag); the tool frame S = T6 · E; the sensor frame = T6 · T_flange_sensor. A plane (point ``surface_point``,
normal ``surface_normal``, tilted by ``surface_tilt``) pushes back on each probe point of the tool with a linear
spring. The sensor feels those contact forces plus the payload's weight, plus Gaussian noise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from ftgrasp import spatial
from ftgrasp.hal import DriverContext, SimulationClock
from ftgrasp.quantities import Angle, Force, Length, Mass, Stiffness, Time, Torque

Array = NDArray[np.float64]
G = np.array([0.0, 0.0, -9.80665])


class SimArmOptions(BaseModel):
    """Options of ``sim-arm``: where the tool starts and how the arm tracks its setpoint."""

    model_config = ConfigDict(extra="forbid")

    start_xyz: tuple[Length, Length, Length] = Field((0.5, 0.0, 0.02), description="tool origin at start, base")
    servo_lag: Time = Field(0.0, description="first-order time constant of the arm's tracking")
    fail_write_at: int | None = Field(None, ge=1, description="fault injection: the Nth setpoint write (1-based)"
                                                              " fails as a lost bus would")


class SimCellOptions(BaseModel):
    """Options of ``sim-ft``: the world the sensor feels (surface, contact stiffness, payload, noise, faults)."""

    model_config = ConfigDict(extra="forbid")

    surface_tilt: tuple[Angle, Angle] = (0.0, 0.0)
    stiffness: Stiffness = Field(2.0e4, gt=0.0, description="contact stiffness of the plane (N/m)")
    probes: list[tuple[Length, Length, Length]] = Field(
        default_factory=lambda: [(0.0, 0.0, 0.0)], description="tool-frame points that can touch the plane")
    payload_mass: Mass = Field(0.0, ge=0.0, le=2.5, description="at most the PUMA 560's 2.5 kg (datasheet)")
    payload_com: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)
    noise_force: Force = Field(0.0, ge=0.0, description="standard deviation per axis")
    noise_torque: Torque = Field(0.0, ge=0.0, description="standard deviation per axis")
    seed: int = Field(0, ge=0, lt=2**32, description="noise seed (numpy's generator takes a non-negative one)")
    ft_freeze_after: float | None = Field(None, description="fault injection: sensor stops after this time (s)")
    ft_nan_after: float | None = Field(None, description="fault injection: NaN samples after this time (s)")


class SimWorld:
    """The state of the kinematic cell; `advance` is the sim clock's step."""

    def __init__(self, options: SimCellOptions, arm: SimArmOptions, context: DriverContext) -> None:
        self.options = options
        self.arm_options = arm
        tool = context.settings.get("tool", {})
        self.E = _frame(tool.get("flange_to_tool", {"xyz": (0, 0, 0.1624)}))
        self.flange_to_sensor = _frame(tool.get("flange_to_sensor", {}))
        # The tool's Z axis points down at the surface: approaching is +Z of the tool.
        tool0 = spatial.transform(spatial.rot_x(math.pi), np.asarray(arm.start_xyz, dtype=float))
        self.flange = tool0 @ spatial.inverse(self.E)
        self.command = self.flange.copy()
        tilt = spatial.rpy(options.surface_tilt[0], options.surface_tilt[1], 0.0)
        self.surface_normal = tilt @ np.array([0.0, 0.0, 1.0])
        self.surface_point = np.zeros(3)
        self.probes = np.asarray(options.probes, dtype=float).reshape(-1, 3)
        self.rng = np.random.default_rng(options.seed)
        self.time = 0.0
        self.seq = 0
        self.wrench = np.zeros(6)
        self.gripper_closed = False
        self.contact_force = np.zeros(3)
        self._sense()

    # --- Simulation protocol ------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        lag = self.arm_options.servo_lag
        alpha = 1.0 if lag <= 0 else 1.0 - math.exp(-dt / lag)
        if alpha >= 1.0:
            self.flange = self.command.copy()
        else:
            rel = spatial.inverse(self.flange) @ self.command
            step = spatial.delta_exact(alpha * rel[:3, 3], alpha * spatial.log_so3(rel[:3, :3]))
            self.flange = self.flange @ step
        self.time += dt
        frozen = self.options.ft_freeze_after is not None and self.time > self.options.ft_freeze_after
        if not frozen:
            self.seq += 1
            self._sense()

    # --- physics ------------------------------------------------------------------------------------------
    def tool_pose(self) -> Array:
        pose: Array = self.flange @ self.E
        return pose

    def _sense(self) -> None:
        tool = self.tool_pose()
        sensor = self.flange @ self.flange_to_sensor
        Rs, ps = sensor[:3, :3], sensor[:3, 3]
        force = np.zeros(3)
        torque = np.zeros(3)
        for probe in self.probes:
            x = tool[:3, :3] @ probe + tool[:3, 3]
            depth = float((self.surface_point - x) @ self.surface_normal)
            if depth > 0:
                f = self.options.stiffness * depth * self.surface_normal
                force += f
                torque += np.cross(x - ps, f)
        self.contact_force = force
        m = self.options.payload_mass
        if m > 0:
            fg = m * G
            com = Rs @ np.asarray(self.options.payload_com) + ps
            force = force + fg
            torque = torque + np.cross(com - ps, fg)
        w = np.concatenate([Rs.T @ force, Rs.T @ torque])
        if self.options.noise_force > 0:
            w[:3] += self.rng.normal(0.0, self.options.noise_force, 3)
        if self.options.noise_torque > 0:
            w[3:] += self.rng.normal(0.0, self.options.noise_torque, 3)
        if self.options.ft_nan_after is not None and self.time > self.options.ft_nan_after:
            w[:] = math.nan
        self.wrench = w

    def ground_truth(self) -> dict[str, Any]:
        tool = self.tool_pose()
        return {"tool_xyz": tool[:3, 3].tolist(), "contact_force": self.contact_force.tolist(),
                "surface_normal": self.surface_normal.tolist()}


def _frame(d: dict[str, Any]) -> Array:
    xyz = d.get("xyz", (0.0, 0.0, 0.0))
    rpy = d.get("rpy", (0.0, 0.0, 0.0))
    return spatial.transform(spatial.rpy(*rpy), np.asarray(xyz, dtype=float))


def world_for(context: DriverContext) -> SimWorld:
    """The session's one world, created by the first driver configured."""
    def make() -> SimWorld:
        ft = context.shared.get("sim.options.ft", SimCellOptions())
        arm = context.shared.get("sim.options.arm", SimArmOptions())
        return SimWorld(ft, arm, context)
    world: SimWorld = context.get_or_create("sim.world", make)
    context.simulation = SimulationClock(world)  # time and advance only: the world stays the drivers'
    return world
