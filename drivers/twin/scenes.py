"""The twin's scenes: what the tool meets: ``lug`` (`drivers.twin.lug`, with the fingers), ``pin`` and ``block``.

Every scene is placed where the controller believes its fixture is (its *nominal* pose, fixed by the tool's
start pose) and then moved by the pose error of the profile's ``twin`` section: ``twin.error`` (dx, dy, dz in
m; rx, ry, rz in rad), or, when ``twin.seed`` is set, an error drawn uniformly within ± ``error_fraction`` ×
``error_bounds`` per axis. The error is applied in the nominal fixture frame: T_true = T_nominal ·
Trans(dx, dy, dz) · Rz(rz) Ry(ry) Rx(rx). ``ground_truth()`` reports the true pose for the session summary.

Contacts: PyBullet models a contact with ``contactStiffness``/``contactDamping`` as a spring-damper *per
contact point* (ERP and CFM derived from k, c and the step), so a flat face resting on the block, which
PyBullet touches at four points, is four springs in parallel. `SceneOptions.stiffness` is the stiffness of a
flat face contact (the levelled tool on the block); each point gets a quarter. An edge or corner contact is
correspondingly softer, as a real one is. Friction is the product of both bodies' coefficients in Bullet; the
tool's is 1, so ``friction`` is the coefficient of the pair.

``pin`` (thesis Table 6.1, Fig. 6-10): the flat plate tool meets an aluminium pin protruding from a block, its
end tapered to a point contact. The pin is a 3 mm radius cylinder ending in a ball tip of ``pin_tip_radius``
(1 mm): the end of the taper, the only part the plate can touch (its 3 mm rim lies 1 mm below the tip, so
the plate would have to tilt by some 20° to reach it). One contact point, so ``pin_stiffness`` is the whole
contact stiffness. The tip lies ``clearance`` below the plate's bottom face at the start, at
``twin.pin_position`` (x, y in S at the start); the pose error moves the pin's nominal tip frame (base
orientation, Z up) as it moves the block's top frame. The plate is 160 × 60 mm (`puma_urdf.PLATE_SIZE`), so
a pin position must lie inside ±(80 − tip radius) mm in x and ±(30 − tip radius) mm in y of S to be met by
the face rather than its edge; Table 6.1's farthest point, C at (60, 0) mm, has 20 mm to spare.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers.twin.lug import LugOptions, LugScene
from ftgrasp import spatial
from ftgrasp.errors import ConfigError
from ftgrasp.quantities import Length, Number, Stiffness

if TYPE_CHECKING:
    from drivers.twin.world import TwinWorld

Array = NDArray[np.float64]
POINTS_PER_FACE = 4  # contact points PyBullet creates for a flat box face on a box
_AXES = ("dx", "dy", "dz", "rx", "ry", "rz")


class SceneOptions(BaseModel):
    """Physical parameters of the scene (``drivers.ft.options.scene``)."""

    model_config = ConfigDict(extra="forbid")

    clearance: Length = Field(0.020, description="fixture top below the tool's bottom face at the start")
    block_size: tuple[Length, Length, Length] = Field((0.300, 0.300, 0.100), description="block x, y, z size")
    stiffness: Stiffness = Field(
        2.0e5, description="flat-face contact stiffness: a steel block on a PUMA wrist and plate tool, 200 N/mm")
    damping: float = Field(2.0e3, ge=0.0, description="flat-face contact damping (N·s/m)")
    friction: Number = Field(0.4, description="friction coefficient of tool on fixture (dry steel)")
    pin_radius: Length = Field(0.003, description="pin scene: radius of the pin's shank")
    pin_tip_radius: Length = Field(0.001, description="pin scene: radius of the ball at the tapered tip")
    pin_length: Length = Field(0.030, description="pin scene: how far the tip stands above the block")
    pin_block_size: tuple[Length, Length, Length] = Field((0.080, 0.080, 0.050),
                                                          description="pin scene: the block the pin stands in")
    pin_stiffness: Stiffness = Field(
        2.0e5, description="pin scene: stiffness of the point contact (pin, block and plate), 200 N/mm")
    pin_damping: float = Field(2.0e3, ge=0.0, description="pin scene: contact damping (N·s/m)")
    lug: LugOptions = Field(default_factory=LugOptions, description="lug scene: the lug's and fingers' dimensions")


class Scene(Protocol):
    """A scene in the world: its name and the truth about it."""

    name: str

    def ground_truth(self) -> dict[str, Any]:
        """The true fixture pose and what else a test or summary needs (JSON-ready, SI, base frame)."""
        ...


def pose_error(twin: dict[str, Any]) -> dict[str, float]:
    """The fixture's pose error from the ``twin`` settings: drawn from ``seed`` when set, else ``error``."""
    seed = twin.get("seed")
    if seed is not None:
        bounds = twin.get("error_bounds", {}) or {}
        fraction = float(twin.get("error_fraction", 0.5))
        rng = np.random.default_rng(int(seed))
        return {k: float(rng.uniform(-1.0, 1.0) * fraction * float(bounds.get(k, 0.0))) for k in _AXES}
    error = twin.get("error", {}) or {}
    return {k: float(error.get(k, 0.0)) for k in _AXES}


def error_transform(e: dict[str, float]) -> Array:
    """Trans(dx, dy, dz) · Rz(rz) Ry(ry) Rx(rx) of a pose error."""
    T: Array = spatial.transform(spatial.rpy(e["rx"], e["ry"], e["rz"]), (e["dx"], e["dy"], e["dz"]))
    return T


def _quaternion(R: Array) -> list[float]:
    """(x, y, z, w) of rotation ``R``, for PyBullet."""
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0
    y = math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0
    z = math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0
    x = math.copysign(x, R[2, 1] - R[1, 2])
    y = math.copysign(y, R[0, 2] - R[2, 0])
    z = math.copysign(z, R[1, 0] - R[0, 1])
    return [x, y, z, w]


class BlockScene:
    """A fixed flat block whose top face lies ``clearance`` below the tool's bottom face at the start.

    The nominal top frame is centred under the start tool frame S, Z up (base orientation); the true one is it
    times the pose error. ``ground_truth`` gives ``top_pose`` (4x4), its ``top_normal`` and the error.
    """

    name = "block"

    def __init__(self, world: TwinWorld, error: dict[str, float], options: SceneOptions) -> None:
        p, cid = world.p, world.client
        self.error = error
        start = world.tool_start[:3, 3]
        self.nominal_top = spatial.transform(None, (start[0], start[1], start[2] - options.clearance))
        self.top = self.nominal_top @ error_transform(error)
        half = [0.5 * s for s in options.block_size]
        centre = self.top @ np.array([0.0, 0.0, -half[2], 1.0])
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.45, 0.5, 0.6, 1.0],
                                     physicsClientId=cid)
        self.body: int = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                           baseVisualShapeIndex=visual, basePosition=centre[:3].tolist(),
                                           baseOrientation=_quaternion(self.top[:3, :3]), physicsClientId=cid)
        p.changeDynamics(self.body, -1, contactStiffness=options.stiffness / POINTS_PER_FACE,
                         contactDamping=options.damping / POINTS_PER_FACE, lateralFriction=options.friction,
                         physicsClientId=cid)
        self.options = options

    def ground_truth(self) -> dict[str, Any]:
        return {"scene": self.name, "top_pose": self.top.tolist(), "top_normal": self.top[:3, 2].tolist(),
                "nominal_top_pose": self.nominal_top.tolist(), "pose_error": dict(self.error),
                "contact_stiffness": self.options.stiffness}


class PinScene:
    """A tapered pin standing in a block, its tip ``clearance`` below the plate at ``pin_position`` (S, start).

    The nominal tip frame: origin at the tip (S at the start · (x, y, clearance)), base orientation (Z up, the
    pin's axis); the true one is it times the pose error. ``ground_truth`` gives ``pin_tip_base`` (true tip,
    base frame), ``pin_tip_tool`` (the true tip in S at the start: x, y are where the plate meets it, z the
    clearance it has to travel), ``pin_contact_tool`` (the top of the ball in S at the start: where a level
    plate touches it, 0.1 mm from the tip's x, y at a 0.1 rad tilt), ``pin_axis`` and the error.
    """

    name = "pin"

    def __init__(self, world: TwinWorld, error: dict[str, float], options: SceneOptions,
                 position: tuple[float, float]) -> None:
        p, cid = world.p, world.client
        self.error = error
        self.options = options
        self.tool_start = world.tool_start.copy()
        x, y = (float(v) for v in position)
        tip = self.tool_start @ np.array([x, y, options.clearance, 1.0])
        self.nominal_tip = spatial.transform(None, tip[:3])
        self.tip = self.nominal_tip @ error_transform(error)
        R = self.tip[:3, :3]
        quat = _quaternion(R)
        r_tip, r_pin, length = options.pin_tip_radius, options.pin_radius, options.pin_length
        # The pin: its shank from the block's top up to the ball's centre, the ball on top (pin frame at the tip).
        shank = length - r_tip
        pin_shape = p.createCollisionShapeArray(
            [p.GEOM_CYLINDER, p.GEOM_SPHERE], radii=[r_pin, r_tip], lengths=[shank, 0.0],
            collisionFramePositions=[[0.0, 0.0, -r_tip - 0.5 * shank], [0.0, 0.0, -r_tip]], physicsClientId=cid)
        pin_visual = p.createVisualShapeArray(
            [p.GEOM_CYLINDER, p.GEOM_SPHERE], radii=[r_pin, r_tip], lengths=[shank, 0.0],
            visualFramePositions=[[0.0, 0.0, -r_tip - 0.5 * shank], [0.0, 0.0, -r_tip]],
            rgbaColors=[[0.8, 0.8, 0.85, 1.0], [0.8, 0.8, 0.85, 1.0]], physicsClientId=cid)
        self.pin: int = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=pin_shape,
                                          baseVisualShapeIndex=pin_visual, basePosition=self.tip[:3, 3].tolist(),
                                          baseOrientation=quat, physicsClientId=cid)
        p.changeDynamics(self.pin, -1, contactStiffness=options.pin_stiffness, contactDamping=options.pin_damping,
                         lateralFriction=options.friction, physicsClientId=cid)
        half = [0.5 * s for s in options.pin_block_size]
        centre = self.tip @ np.array([0.0, 0.0, -length - half[2], 1.0])
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.45, 0.5, 0.6, 1.0],
                                     physicsClientId=cid)
        self.body: int = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                           baseVisualShapeIndex=visual, basePosition=centre[:3].tolist(),
                                           baseOrientation=quat, physicsClientId=cid)
        p.changeDynamics(self.body, -1, contactStiffness=options.stiffness / POINTS_PER_FACE,
                         contactDamping=options.damping / POINTS_PER_FACE, lateralFriction=options.friction,
                         physicsClientId=cid)

    def ground_truth(self) -> dict[str, Any]:
        tip_base = self.tip[:3, 3]
        to_tool = spatial.inverse(self.tool_start)
        tip_tool = (to_tool @ np.array([*tip_base, 1.0]))[:3]
        # Where a level plate touches the ball: its top, which a tilted pin moves off the axis by r·sin(tilt).
        r = self.options.pin_tip_radius
        top = tip_base - r * self.tip[:3, 2] + r * np.array([0.0, 0.0, 1.0])
        contact_tool = (to_tool @ np.array([*top, 1.0]))[:3]
        return {"scene": self.name, "pin_tip_base": tip_base.tolist(), "pin_tip_tool": tip_tool.tolist(),
                "pin_contact_tool": contact_tool.tolist(),
                "pin_axis": self.tip[:3, 2].tolist(), "pin_pose": self.tip.tolist(),
                "nominal_pin_pose": self.nominal_tip.tolist(), "pose_error": dict(self.error),
                "contact_stiffness": self.options.pin_stiffness}


def build_scene(world: TwinWorld, twin: dict[str, Any], options: SceneOptions) -> Scene:
    """The scene the ``twin`` settings name, built in ``world``. Raises `ConfigError` for one not built yet."""
    name = twin.get("scene", "block")
    if name == "block":
        return BlockScene(world, pose_error(twin), options)
    if name == "pin":
        position = twin.get("pin_position", (0.0, 0.0)) or (0.0, 0.0)
        if len(position) != 2:
            raise ConfigError(f"twin.pin_position must be (x, y) in m, got {position!r}")
        return PinScene(world, pose_error(twin), options, (float(position[0]), float(position[1])))
    if name == "lug":
        return LugScene(world, pose_error(twin), options)
    raise ConfigError(f"twin scene {name!r} is unknown: choose lug, pin or block (--set twin.scene=lug)")
