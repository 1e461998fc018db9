"""The twin's scenes in PyBullet: what the tool meets: ``lug`` (the geometry of `drivers.twin.lug`, met by the
fingers), ``pin`` and ``block``. Their options are `options.SceneOptions` (``drivers.ft.options.scene``).

Every scene is built in a PyBullet client (``p``, ``client``) where the controller believes its fixture is (its
*nominal* pose, fixed by the tool's start pose ``tool_start``) and then moved by the pose error
(`SceneOptions.pose_error`: ``scene.error``, or drawn from ``scene.seed``), applied in the nominal fixture frame
(`physics.error_transform`). ``ground_truth()`` reports the true pose for the session summary; ``seat_error``
how far a tool pose is from the fixture's seat (the lug's; None for the others).

Contacts: PyBullet models a contact with ``contactStiffness``/``contactDamping`` as a spring-damper *per
contact point* (ERP and CFM derived from k, c and the step), so a flat face resting on the block, which
PyBullet touches at four points (`physics.POINTS_PER_FACE`), is four springs in parallel. `SceneOptions.stiffness`
is the stiffness of a flat face contact (the levelled tool on the block); each point gets a quarter. An edge or
corner contact is correspondingly softer, as a real one is. Friction is the product of both bodies' coefficients
in Bullet; the tool's is 1, so ``friction`` is the coefficient of the pair.

``pin`` (thesis Table 6.1, Fig. 6-10): the flat plate tool meets an aluminium pin protruding from a block, its
end tapered to a point contact. The pin is a 3 mm radius cylinder ending in a ball tip of ``pin_tip_radius``
(1 mm): the end of the taper, the only part the plate can touch (its 3 mm rim lies 1 mm below the tip, so
the plate would have to tilt by some 20° to reach it). One contact point, so ``pin_stiffness`` is the whole
contact stiffness. The tip lies ``clearance`` below the plate's bottom face at the start, at
``scene.pin_position`` (x, y in S at the start); the pose error moves the pin's nominal tip frame (base
orientation, Z up) as it moves the block's top frame. The plate is 160 × 60 mm (`puma_urdf.PLATE_SIZE`), so
a pin position must lie inside ±(80 − tip radius) mm in x and ±(30 − tip radius) mm in y of S to be met by
the face rather than its edge; Table 6.1's farthest point, C at (60, 0) mm, has 20 mm to spare.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.twin.lug import FingerGeometry, lug_pieces, prism_faces, seat_error, seat_transform
from drivers.twin.options import SCENES, SceneOptions
from drivers.twin.physics import COLLISION_MARGIN, GRAVITY, POINTS_PER_FACE, error_transform, pose_of, quaternion
from ftgrasp import spatial
from ftgrasp.errors import ConfigError, DriverError

Array = NDArray[np.float64]
#: The most children PyBullet's shape arrays hold (its MAX_COMPOUND_COLLISION_SHAPES).
COMPOUND_LIMIT = 16


class Scene(Protocol):
    """A scene in the world: its name and the truth about it."""

    name: str

    def ground_truth(self) -> dict[str, Any]:
        """The true fixture pose and what else a test or summary needs (JSON-ready, SI, base frame)."""
        ...

    def seat_error(self, tool_pose: Array) -> tuple[float, float] | None:
        """How far the tool frame ``tool_pose`` (base) is from the fixture's true seat: (mm, deg); None when the
        scene has no seat."""
        ...


class BlockScene:
    """A fixed flat block whose top face lies ``clearance`` below the tool's bottom face at the start.

    The nominal top frame is centred under the start tool frame S, Z up (base orientation); the true one is it
    times the pose error. ``ground_truth`` gives ``top_pose`` (4x4), its ``top_normal`` and the error.
    """

    name = "block"

    def __init__(self, p: Any, cid: int, tool_start: Array, error: dict[str, float], options: SceneOptions) -> None:
        self.error = error
        start = tool_start[:3, 3]
        self.nominal_top = spatial.transform(None, (start[0], start[1], start[2] - options.clearance))
        self.top = self.nominal_top @ error_transform(error)
        half = [0.5 * s for s in options.block_size]
        centre = self.top @ np.array([0.0, 0.0, -half[2], 1.0])
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.45, 0.5, 0.6, 1.0],
                                     physicsClientId=cid)
        self.body: int = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                           baseVisualShapeIndex=visual, basePosition=centre[:3].tolist(),
                                           baseOrientation=quaternion(self.top[:3, :3]), physicsClientId=cid)
        p.changeDynamics(self.body, -1, contactStiffness=options.stiffness / POINTS_PER_FACE,
                         contactDamping=options.damping / POINTS_PER_FACE, lateralFriction=options.friction,
                         physicsClientId=cid)
        self.options = options

    def ground_truth(self) -> dict[str, Any]:
        return {"scene": self.name, "top_pose": self.top.tolist(), "top_normal": self.top[:3, 2].tolist(),
                "nominal_top_pose": self.nominal_top.tolist(), "pose_error": dict(self.error),
                "contact_stiffness": self.options.stiffness}

    def seat_error(self, tool_pose: Array) -> None:
        return None


class PinScene:
    """A tapered pin standing in a block, its tip ``clearance`` below the plate at ``pin_position`` (S, start).

    The nominal tip frame: origin at the tip (S at the start · (x, y, clearance)), base orientation (Z up, the
    pin's axis); the true one is it times the pose error. ``ground_truth`` gives ``pin_tip_base`` (true tip,
    base frame), ``pin_tip_tool`` (the true tip in S at the start: x, y are where the plate meets it, z the
    clearance it has to travel), ``pin_contact_tool`` (the top of the ball in S at the start: where a level
    plate touches it, 0.1 mm from the tip's x, y at a 0.1 rad tilt), ``pin_axis`` and the error.
    """

    name = "pin"

    def __init__(self, p: Any, cid: int, tool_start: Array, error: dict[str, float], options: SceneOptions) -> None:
        self.error = error
        self.options = options
        self.tool_start = tool_start.copy()
        position = options.pin_position
        x, y = (float(v) for v in position)
        tip = self.tool_start @ np.array([x, y, options.clearance, 1.0])
        self.nominal_tip = spatial.transform(None, tip[:3])
        self.tip = self.nominal_tip @ error_transform(error)
        R = self.tip[:3, :3]
        quat = quaternion(R)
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

    def seat_error(self, tool_pose: Array) -> None:
        return None


#: The collision margin PyBullet keeps on a convex hull that is a multibody link's (m): its default (pybullet's
#: m_defaultCollisionMargin), which `changeDynamics` on a link sets on the link's compound but not on its
#: children (`LugScene._guided_part`; measured on pybullet 3.2.7: a 1.000 mm gap on a link's hull).
LINK_HULL_MARGIN = 0.001


def _inset_hull(path: str, margin: float) -> str:
    """An OBJ file beside ``path`` with the convex hull of ``path``'s vertices moved in by ``margin`` on every
    face: the hull Bullet inflates by its margin back to the original, its faces where they were and its edges
    rounded by the margin. A hull too thin to be moved in (its inscribed sphere's radius not above ``margin``) is
    returned as it is: ``path``, which Bullet inflates by the margin."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    with open(path, encoding="utf-8") as f:
        vertices = np.array([[float(v) for v in line.split()[1:4]] for line in f if line.startswith("v ")])
    hull = ConvexHull(vertices)
    faces = np.unique(np.round(hull.equations, 12), axis=0)
    faces[:, 3] += margin  # each face plane n·x + d ≤ 0 moved inwards
    # The moved-in hull's Chebyshev centre: the point deepest inside it, the interior point the intersection needs.
    normals, offsets = faces[:, :3], faces[:, 3]
    centre = linprog([0.0, 0.0, 0.0, -1.0], A_ub=np.hstack([normals, np.ones((len(faces), 1))]), b_ub=-offsets,
                     bounds=[(None, None)] * 3 + [(0.0, None)], method="highs")
    if centre.status != 0 or centre.x[3] <= 1e-9:
        return path
    inner = HalfspaceIntersection(faces, centre.x[:3]).intersections
    out = ConvexHull(inner)
    inset = path[:-4] + "_inset.obj"
    with open(inset, "w", encoding="utf-8") as f:
        f.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in inner.tolist())
        f.writelines(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in out.simplices.tolist())
    return inset


class LugScene:
    """The lug, ``approach_height`` below S at the start (the approach point is 5 cm above the lug frame).

    The nominal lug frame is S at the start · Trans(0, 0, approach_height) · Rx(π); the true one is it times
    the pose error. Its pieces (`lug.lug_pieces`) and the fingers (``fingers``, their geometry when the world has
    them) have the collision margin `physics.COLLISION_MARGIN`. ``ground_truth`` gives ``lug_pose`` (4x4, base),
    ``top_normal``, the ideal seated S (``seat_pose``) and the seated opening the geometry gives; `seat_error`
    measures a tool pose against ``seat_pose``.

    With ``free_part`` (`SceneOptions`; off by default) the lug is instead one dynamic body of ``part_mass``, a
    solid block of its outline for the inertia (COM at the outline's centre, 25 mm below the top), that only the
    fingers hold: the pieces' compounds are the base and fixed links of one multibody (no collision between them),
    its weight is cancelled by an equal upward force at each part's COM before every physics step (`before_step`,
    which the world runs), its velocity damping is 0, and ``lug_pose``, ``seat_pose`` and `seat_error` follow it
    (`part_pose`). ``loads`` are callables run in `before_step` after the weight's: a bench applies its own
    external wrench there (``applyExternalForce``/``applyExternalTorque``, cleared by PyBullet after each step).
    """

    name = "lug"
    #: Mass of each fixed link after the first compound (kg): a token mass, the base carries the lug's.
    LINK_MASS = 1e-3

    def __init__(self, p: Any, cid: int, tool_start: Array, error: dict[str, float], options: SceneOptions,
                 fingers: FingerGeometry | None = None) -> None:
        o = options.lug
        self.p, self.client = p, cid
        self.options = options
        self.lug = o
        self.fingers = fingers
        self.error = error
        self.nominal = tool_start @ spatial.transform(spatial.rot_x(math.pi), (0.0, 0.0, o.approach_height))
        self.pose = self.nominal @ error_transform(error)
        self.seat = self.pose @ seat_transform(o)
        quat = quaternion(self.pose[:3, :3])
        boxes, prisms = lug_pieces(o)
        colour = [0.55, 0.58, 0.66, 1.0]
        # Static bodies whose collision shapes are compounds of the pieces: 17 separate static bodies cost PyBullet
        # about 5 µs a step (it visits each as a multibody), two compounds almost nothing. PyBullet's shape arrays
        # hold at most `COMPOUND_LIMIT` children (more are dropped, or crash a visual array), and they take convex
        # hulls only from files, so the prisms are written as OBJ files for the moment it takes to load them.
        pieces: list[tuple[int, list[float], list[float], str]] = []  # (type, half extents, centre in L, file)
        self.bodies: list[int] = []
        with tempfile.TemporaryDirectory(prefix="ftgrasp_lug_") as folder:
            for centre, half in boxes:
                pieces.append((p.GEOM_BOX, half.tolist(), centre.tolist(), ""))
            for k, vertices in enumerate(prisms):
                centre = vertices.mean(axis=0)
                local = (vertices - centre).tolist()  # plain floats: a numpy scalar's repr is not a number
                path = os.path.join(folder, f"prism{k}.obj")
                with open(path, "w", encoding="utf-8") as f:
                    f.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in local)
                    f.writelines(f"f {i + 1} {j + 1} {m + 1}\n" for i, j, m in prism_faces(len(local) // 2))
                pieces.append((p.GEOM_MESH, [0.0, 0.0, 0.0], centre.tolist(), path))
            groups = [pieces[first:first + COMPOUND_LIMIT] for first in range(0, len(pieces), COMPOUND_LIMIT)]
            if options.free_part:
                self.bodies.append(self._free_part(groups, colour, quat))
            else:
                self.bodies += [self._compound(group, colour, quat) for group in groups]
        self.loads: list[Callable[[], None]] = []
        # The free part's base and its fixed links; a static compound is its base alone.
        self._links = [-1] + (list(range(p.getNumJoints(self.bodies[0], physicsClientId=cid))) if options.free_part
                              else [])
        for body in self.bodies:
            for link in self._links:
                # Bullet pads a convex hull by its collision margin (1 mm here), which would fill the 0.15 mm fit and
                # jam wedges and ridges millimetres short of the seat; boxes keep their margin inside. Set on a
                # compound, the margin reaches every child (measured: a hull's distance to a probe grows by 0.98 mm).
                p.changeDynamics(body, link, collisionMargin=COLLISION_MARGIN, physicsClientId=cid)
                p.changeDynamics(body, link, contactStiffness=options.stiffness / POINTS_PER_FACE,
                                 contactDamping=options.damping / POINTS_PER_FACE, lateralFriction=options.friction,
                                 physicsClientId=cid)
                if options.friction_anchors:  # one body of a pair anchored anchors the pair's contacts
                    p.changeDynamics(body, link, frictionAnchor=1, physicsClientId=cid)
        self._weights: list[tuple[int, float]] = []
        if options.free_part:
            body = self.bodies[0]
            for link in self._links:
                p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
                self._weights.append((link, float(p.getDynamicsInfo(body, link, physicsClientId=cid)[0])))

    def _shapes(self, pieces: list[tuple[int, list[float], list[float], str]],
                colour: list[float]) -> tuple[int, int]:
        """The collision and visual compound shapes of ``pieces`` (at most `COMPOUND_LIMIT`), in L."""
        p, cid = self.p, self.client
        types = [piece[0] for piece in pieces]
        halves = [piece[1] for piece in pieces]
        positions = [piece[2] for piece in pieces]
        files = [piece[3] for piece in pieces]
        ones = [[1.0, 1.0, 1.0]] * len(pieces)
        shape = p.createCollisionShapeArray(types, halfExtents=halves, fileNames=files, meshScales=ones,
                                            collisionFramePositions=positions, physicsClientId=cid)
        visual = p.createVisualShapeArray(types, halfExtents=halves, fileNames=files, meshScales=ones,
                                          visualFramePositions=positions, rgbaColors=[colour] * len(pieces),
                                          physicsClientId=cid)
        if shape < 0 or visual < 0:
            raise DriverError("twin: PyBullet could not build the lug's shape")
        return int(shape), int(visual)

    def _compound(self, pieces: list[tuple[int, list[float], list[float], str]], colour: list[float],
                  quat: list[float]) -> int:
        """One static body at the lug frame made of ``pieces`` (at most `COMPOUND_LIMIT`)."""
        p, cid = self.p, self.client
        shape, visual = self._shapes(pieces, colour)
        body: int = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
                                      basePosition=self.pose[:3, 3].tolist(), baseOrientation=quat,
                                      physicsClientId=cid)
        if len(p.getCollisionShapeData(body, -1, physicsClientId=cid)) != len(pieces):
            raise DriverError("twin: PyBullet dropped pieces of the lug's shape")
        return body

    def _free_part(self, groups: list[list[tuple[int, list[float], list[float], str]]], colour: list[float],
                   quat: list[float]) -> int:
        """The lug as one dynamic multibody at the lug frame: the first compound its base, with the lug's mass and
        a solid block's inertia about the outline's centre, the others fixed links of `LINK_MASS`."""
        p, cid = self.p, self.client
        o, mass = self.lug, float(self.options.part_mass)
        # The base's margin reaches its compound's children; a link's keep PyBullet's default (`LINK_HULL_MARGIN`),
        # so every prism on a link (all of them when guided, where the base is the anchor) is built inset by it.
        guided = self.options.guide is not None
        linked = [[(kind, half, centre, _inset_hull(path, LINK_HULL_MARGIN) if path and (guided or k > 0) else path)
                   for kind, half, centre, path in group] for k, group in enumerate(groups)]
        shapes = [self._shapes(group, colour) for group in linked]
        if guided:
            return self._guided_part([piece for group in linked for piece in group], shapes, quat)
        rest = shapes[1:]
        n = len(rest)
        still = [0.0, 0.0, 0.0, 1.0]
        base_mass = mass - n * self.LINK_MASS
        body: int = p.createMultiBody(
            baseMass=base_mass, baseCollisionShapeIndex=shapes[0][0], baseVisualShapeIndex=shapes[0][1],
            basePosition=self.pose[:3, 3].tolist(), baseOrientation=quat,
            baseInertialFramePosition=[0.0, 0.0, -0.5 * o.height],
            linkMasses=[self.LINK_MASS] * n, linkCollisionShapeIndices=[sh for sh, _ in rest],
            linkVisualShapeIndices=[vi for _, vi in rest], linkPositions=[[0.0, 0.0, 0.0]] * n,
            linkOrientations=[still] * n, linkInertialFramePositions=[[0.0, 0.0, -0.5 * o.height]] * n,
            linkInertialFrameOrientations=[still] * n, linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0.0, 0.0, 1.0]] * n, physicsClientId=cid)
        sx, sy, sz = 2.0 * o.half_width, 2.0 * o.half_depth, o.height
        inertia = [base_mass * (sy**2 + sz**2) / 12.0, base_mass * (sx**2 + sz**2) / 12.0,
                   base_mass * (sx**2 + sy**2) / 12.0]
        p.changeDynamics(body, -1, localInertiaDiagonal=inertia, physicsClientId=cid)
        held = len(p.getCollisionShapeData(body, -1, physicsClientId=cid))
        held += sum(len(p.getCollisionShapeData(body, k, physicsClientId=cid)) for k in range(n))
        if held != sum(len(group) for group in groups):
            raise DriverError("twin: PyBullet dropped pieces of the lug's shape")
        return body

    def _guided_part(self, pieces: list[tuple[int, list[float], list[float], str]], shapes: list[tuple[int, int]],
                     quat: list[float]) -> int:
        """The free lug on its ideal guide (`SceneOptions.guide`): a massless anchor fixed at the lug frame, a first
        link on a prismatic joint along L's Z or Y or a revolute one about L's Z (through the centre of mass) with
        the lug's mass and inertia, its motor off, and each of the lug's ``pieces`` a link of its own fixed to it.
        The guide is a joint of the multibody, solved in its reduced coordinates: it neither gives nor adds energy.
        A link's convex hulls keep PyBullet's default collision margin whatever `changeDynamics` sets (measured: the
        fingers stopped 2.4-2.9 mm wider than on the static lug), so ``pieces`` come with each prism already inset
        by it (`LINK_HULL_MARGIN`, `_inset_hull`): inflated by it, it is the prism again, its edges rounded by it.
        Of ``shapes`` (the compounds) only the visuals are used."""
        p, cid = self.p, self.client
        o, mass = self.lug, float(self.options.part_mass)
        guide = self.options.guide
        joint = p.JOINT_REVOLUTE if guide == "rz" else p.JOINT_PRISMATIC
        axis = [0.0, 1.0, 0.0] if guide == "dy" else [0.0, 0.0, 1.0]
        still = [0.0, 0.0, 0.0, 1.0]
        n = len(pieces)
        com = [0.0, 0.0, -0.5 * o.height]
        colliders = []
        for kind, half, centre, path in pieces:
            shape = (p.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFramePosition=centre,
                                            physicsClientId=cid) if kind == p.GEOM_BOX else
                     p.createCollisionShape(p.GEOM_MESH, fileName=path, meshScale=[1.0, 1.0, 1.0],
                                            collisionFramePosition=centre, physicsClientId=cid))
            if shape < 0:
                raise DriverError("twin: PyBullet could not build the lug's shape")
            colliders.append(int(shape))
        visuals = [vi for _, vi in shapes]
        links = 1 + n + len(visuals)
        part_mass = mass - (links - 1) * self.LINK_MASS
        body: int = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=self.pose[:3, 3].tolist(), baseOrientation=quat,
            linkMasses=[part_mass] + [self.LINK_MASS] * (links - 1),
            linkCollisionShapeIndices=[-1, *colliders] + [-1] * len(visuals),
            linkVisualShapeIndices=[-1] * (1 + n) + visuals, linkPositions=[[0.0, 0.0, 0.0]] * links,
            linkOrientations=[still] * links, linkInertialFramePositions=[com] * links,
            linkInertialFrameOrientations=[still] * links, linkParentIndices=[0] + [1] * (links - 1),
            linkJointTypes=[joint] + [p.JOINT_FIXED] * (links - 1),
            linkJointAxis=[axis] + [[0.0, 0.0, 1.0]] * (links - 1), physicsClientId=cid)
        sx, sy, sz = 2.0 * o.half_width, 2.0 * o.half_depth, o.height
        inertia = [part_mass * (sy**2 + sz**2) / 12.0, part_mass * (sx**2 + sz**2) / 12.0,
                   part_mass * (sx**2 + sy**2) / 12.0]
        p.changeDynamics(body, 0, localInertiaDiagonal=inertia, jointDamping=0.0, physicsClientId=cid)
        p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0, physicsClientId=cid)
        return body

    @property
    def free(self) -> bool:
        """Whether the lug is a free body (``free_part``)."""
        return bool(self.options.free_part)

    def part_pose(self) -> Array:
        """The lug frame L now (4x4, base): where it was built, or, free, where its body is."""
        if not self.free:
            return self.pose
        p, cid = self.p, self.client
        if self.options.guide is not None:  # the lug is the guide's link, whose link frame is L
            state = p.getLinkState(self.bodies[0], 0, computeForwardKinematics=True, physicsClientId=cid)
            guided: Array = pose_of(state[4], state[5], p)
            return guided
        position, orientation = p.getBasePositionAndOrientation(self.bodies[0], physicsClientId=cid)
        com = pose_of(position, orientation, p)  # the base's inertial frame: L · Trans(0, 0, −height / 2)
        out: Array = com @ spatial.transform(None, (0.0, 0.0, 0.5 * self.lug.height))
        return out

    def before_step(self) -> None:
        """Before a physics step (free part): cancel the weight of each of its parts at its COM, then the loads."""
        p, cid, body = self.p, self.client, self.bodies[0]
        up = -GRAVITY
        for link, mass in self._weights:
            if link < 0:
                com = p.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
            else:
                com = p.getLinkState(body, link, physicsClientId=cid)[0]
            p.applyExternalForce(body, link, [0.0, 0.0, mass * up], com, p.WORLD_FRAME, physicsClientId=cid)
        for load in self.loads:
            load()

    def ground_truth(self) -> dict[str, Any]:
        pose = self.part_pose()
        truth: dict[str, Any] = {
            "scene": self.name, "lug_pose": pose.tolist(), "nominal_lug_pose": self.nominal.tolist(),
            "top_normal": pose[:3, 2].tolist(), "seat_pose": (pose @ seat_transform(self.lug)).tolist(),
            "pose_error": dict(self.error), "contact_stiffness": self.options.stiffness,
        }
        if self.free:
            truth["free_part"] = True
            truth["part_mass"] = float(self.options.part_mass)
        if self.fingers is not None:
            truth["seated_opening"] = self.fingers.opening(self.fingers.q_seat)
        return truth

    def seat_error(self, tool_pose: Array) -> tuple[float, float]:
        """How far the tool frame ``tool_pose`` (base) is from the ideal seat: (mm, deg)."""
        seat = self.part_pose() @ seat_transform(self.lug) if self.free else self.seat
        return seat_error(seat, tool_pose)


def build_scene(p: Any, cid: int, tool_start: Array, options: SceneOptions,
                fingers: FingerGeometry | None = None) -> Scene:
    """The scene ``options.name`` names, built in PyBullet client ``cid``, its fixture placed from the tool's start
    pose ``tool_start`` and moved by the pose error. Raises `ConfigError` for an unknown name."""
    error = options.pose_error()
    if options.name == "block":
        return BlockScene(p, cid, tool_start, error, options)
    if options.name == "pin":
        return PinScene(p, cid, tool_start, error, options)
    if options.name == "lug":
        return LugScene(p, cid, tool_start, error, options, fingers)
    raise ConfigError(f"twin scene {options.name!r} is unknown: choose {', '.join(SCENES[:-1])} or {SCENES[-1]} "
                      "(drivers.ft.options.scene.name, or --scene)")
