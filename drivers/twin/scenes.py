"""The twin's scenes: what the tool meets. ``block`` now; ``lug`` and ``pin`` are to come.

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
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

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


def build_scene(world: TwinWorld, twin: dict[str, Any], options: SceneOptions) -> Scene:
    """The scene the ``twin`` settings name, built in ``world``. Raises `ConfigError` for one not built yet."""
    name = twin.get("scene", "block")
    if name == "block":
        return BlockScene(world, pose_error(twin), options)
    raise ConfigError(f"twin scene {name!r} is not in the twin yet (only 'block' is); "
                      "run with --set twin.scene=block")
