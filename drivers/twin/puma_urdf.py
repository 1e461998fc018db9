"""The twin's PUMA 560 with its wrist sensor and tool, as URDF text generated from the standard DH table.

Joints. Standard DH puts joint i+1's axis along z_i of frame i: frame_i = frame_{i-1} · Rz(q_i) · A_i(0) with
A_i(0) = Tz(d_i) Tx(a_i) Rx(alpha_i). A URDF joint is ``child = parent · origin · Rot(axis, q)``, the rotation
*after* the constant part, so URDF link i is not DH frame i: it is frame_{i-1} · Rz(q_i), the DH frame before
its own constant transform. Joint i's origin is then A_{i-1}(0), the *previous* link's DH transform (identity
for joint 1), its axis z, and pybullet's joint angles are the DH q exactly. A fixed joint with origin A_6(0)
(the identity for the PUMA) gives the ``flange`` link, whose frame is `puma560.fkine` (tested to 1e-6).

Dynamics are roboticstoolbox-python's ``models.DH.Puma560`` (Armstrong, Khatib & Burdick 1986 / Corke &
Armstrong-Helouvry 1994): mass, centre of mass r (m) and inertia about the COM (kg·m²) of each link, both in
DH frame i, so a URDF ``<inertial>`` sits at A_i(0) · r with the orientation of A_i(0). The numbers are copied
below (rtb is never imported at runtime). rtb gives link 1 mass 0 (only its inertia about joint 1 matters
to a fixed-base model); the twin gives it 13 kg and small transverse inertias, which changes nothing about
the motion of a fixed base and keeps the multibody well conditioned.

Below the flange: the F/T sensor's fixed joint ``ft_joint`` (flange → ``sensor`` link, origin the profile's
``tool.flange_to_sensor``) and the tool's fixed joint (sensor → ``tool`` link, whose frame is the tool frame S
at E = ``tool.flange_to_tool``). The sensor feels everything below its fixed joint: the sensor link is
massless (its tool-side plate is counted in the tool) and the tool carries ``tool_mass`` at ``tool_com``. The
tool is a flat plate 160 × 60 × 10 mm whose bottom face is S, on a 40 mm square stem up to the sensor, or (the
lug scene) a palm with two prismatic fingers (``finger_r``, ``finger_l``: `drivers.twin.lug`) whose feet's
bottoms are S; the fingers and the plate are the only collision shapes below the wrist.

Collision shapes are capsules along each link's DH segment (column, upper arm, elbow offset, forearm) and a
sphere at the wrist, all at least 0.1 m from the tool plate. Joint limits are `puma560.JOINT_LIMITS`; joint
damping is small (``JOINT_DAMPING``). Units SI throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.arm import puma560
from drivers.twin.lug import FingerGeometry
from ftgrasp import spatial

Array = NDArray[np.float64]

#: Link masses (kg), links 1-6, from rtb's Puma560; link 1 is 0 in rtb and 13 kg here (see the module doc).
LINK_MASS = (13.0, 17.4, 4.8, 0.82, 0.34, 0.09)
#: Centre of mass of each link in its DH frame i (m), from rtb.
LINK_COM = ((0.0, 0.0, 0.0), (-0.3638, 0.006, 0.2275), (-0.0203, -0.0141, 0.070), (0.0, 0.019, 0.0),
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.032))
#: Principal inertias about the COM, in DH frame i axes (kg·m²), from rtb (all diagonal). Link 1: rtb has only
#: Iyy = 0.35 (about joint 1's axis, which is y_1); Ixx = Izz = 0.2 are the twin's plausible fill-ins. Link 3:
#: rtb's (0.066, 0.086, 0.0125) break the triangle inequality (Ixx + Izz < Iyy: no real body has them, and
#: pybullet zeroes such a tensor), so Izz is raised to 0.021, the least round value that makes it physical.
LINK_INERTIA = ((0.2, 0.35, 0.2), (0.13, 0.524, 0.539), (0.066, 0.086, 0.021), (0.0018, 0.0013, 0.0018),
                (0.0003, 0.0004, 0.0003), (0.00015, 0.00015, 0.00004))
#: Joint torque limits (N·m), joints 1-6. rtb's Puma560 has no torque limits (its links' tlim are None); these
#: are the commonly quoted peak joint torques of the PUMA 560.
TORQUE_LIMITS = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)
#: Rotor inertia reflected to each joint, Jm·G² (kg·m²), from rtb's Jm (2e-4, 2e-4, 2e-4, 3.3e-5, 3.3e-5, 3.3e-5)
#: and gear ratios G. PyBullet has no joint armature, so the model's joints lack it; the servos use it to set
#: each joint's stiffness as a real servo's would be (see `servo.ArmServo`).
ARMATURE = tuple(jm * g * g for jm, g in zip((2e-4, 2e-4, 2e-4, 3.3e-5, 3.3e-5, 3.3e-5),
                                            (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686), strict=True))
#: Viscous joint damping (N·m·s/rad), small: the servo, not friction, dominates the motion.
JOINT_DAMPING = 0.5

#: Tool plate size (m): 160 × 60 × 10 mm, its bottom face the tool frame S.
PLATE_SIZE = (0.160, 0.060, 0.010)
STEM_WIDTH = 0.040
SENSOR_RADIUS = 0.040
SENSOR_HEIGHT = 0.030

# Collision and visual capsule radii per link (m); a link whose DH segment is shorter than _MIN_SEGMENT gets none.
_RADIUS = (0.080, 0.060, 0.050, 0.040, 0.0, 0.0)
_MIN_SEGMENT = 0.02
_WRIST_RADIUS = 0.045

#: pybullet joint (= child link) indices in the generated model.
ARM_JOINTS = (0, 1, 2, 3, 4, 5)
FLANGE_LINK = 6
FT_JOINT = 7
SENSOR_LINK = 7
TOOL_LINK = 8
#: With fingers (the lug scene): the two prismatic finger links, on S's +X and −X sides.
FINGER_LINKS = (9, 10)
PALM_SIZE = (0.100, 0.070, 0.015)


@dataclass(frozen=True)
class ToolBody:
    """The rigid body below the sensor's gauges: ``mass`` (kg) at ``com`` (m, sensor frame), inertia about the
    COM ``inertia`` (kg·m², principal, sensor-frame axes)."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]

    @classmethod
    def plate(cls, mass: float, com: tuple[float, float, float], length: float) -> ToolBody:
        """The tool as a solid box of the plate's footprint and ``length`` (m, flange to S): its inertia."""
        a, b, c = PLATE_SIZE[0], PLATE_SIZE[1], length
        return cls(mass, com, (mass * (b * b + c * c) / 12.0, mass * (a * a + c * c) / 12.0,
                               mass * (a * a + b * b) / 12.0))


def fingers_top(fingers: FingerGeometry) -> float:
    """How far above S (m) the fingers reach: the palm sits there."""
    return max(-(c[2] - h[2]) for c, h, _, _ in fingers.boxes)


def _finger_centroid(fingers: FingerGeometry) -> Array:
    """A finger's centre of mass in its own frame: the volume-weighted centre of its boxes."""
    vols = np.array([8.0 * h[0] * h[1] * h[2] for _, h, _, _ in fingers.boxes[:2]])  # plate and foot
    centres = np.array([c for c, _, _, _ in fingers.boxes[:2]])
    out: Array = (vols[:, None] * centres).sum(axis=0) / vols.sum()
    return out


def _finger_inertia(fingers: FingerGeometry) -> tuple[float, float, float]:
    """A finger's principal inertias: its bounding box as a solid of its mass."""
    lo = np.min([np.asarray(c) - np.asarray(h) for c, h, _, _ in fingers.boxes[:2]], axis=0)
    hi = np.max([np.asarray(c) + np.asarray(h) for c, h, _, _ in fingers.boxes[:2]], axis=0)
    a, b, c = (hi - lo).tolist()
    m = fingers.mass
    return (m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0)


def _palm(mass: float, com_S: Array, fingers: FingerGeometry) -> tuple[float, Array, Array]:
    """The palm's mass and COM (S) that make palm + open fingers weigh ``mass`` at ``com_S``; the finger COM."""
    palm_mass = mass - 2.0 * fingers.mass
    if palm_mass <= 0.05 * mass:
        raise ValueError(f"twin: the tool's {mass:g} kg cannot carry two {fingers.mass:g} kg fingers")
    finger_com = _finger_centroid(fingers)
    # The two open fingers: mirror images about S's Z axis, so their joint COM is on it at the finger's z.
    fingers_com = np.array([0.0, 0.0, finger_com[2]])
    palm_com: Array = (mass * np.asarray(com_S) - 2.0 * fingers.mass * fingers_com) / palm_mass
    return palm_mass, palm_com, finger_com


def dh_constant(i: int) -> Array:
    """A_i(0) = Tz(d_i) Tx(a_i) Rx(alpha_i) of DH row ``i`` (0-based): the link's transform at q_i = 0."""
    link = puma560.DH[i]
    T: Array = spatial.transform(spatial.rot_x(link.alpha), (link.a, 0.0, link.d))
    return T


def rpy_of(R: Array) -> tuple[float, float, float]:
    """Fixed-axis roll, pitch, yaw (rad) of rotation ``R`` = Rz(yaw) Ry(pitch) Rx(roll), as URDF writes it."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.cos(pitch) > 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def _origin(T: Array) -> str:
    x, y, z = (repr(float(v)) for v in T[:3, 3])
    r, p, w = (repr(v) for v in rpy_of(T[:3, :3]))
    return f'<origin xyz="{x} {y} {z}" rpy="{r} {p} {w}"/>'


def _inertial(mass: float, T: Array, inertia: tuple[float, float, float]) -> str:
    ixx, iyy, izz = (repr(float(v)) for v in inertia)
    return (f"<inertial>{_origin(T)}<mass value=\"{mass!r}\"/>"
            f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>')


def _shape(geometry: str, T: Array, rgba: str, collide: bool) -> str:
    out = (f'<visual>{_origin(T)}<geometry>{geometry}</geometry>'
           f'<material name="c{rgba.replace(" ", "_")}"><color rgba="{rgba}"/></material></visual>')
    if collide:
        out += f"<collision>{_origin(T)}<geometry>{geometry}</geometry></collision>"
    return out


def _segment(start: Array, end: Array, radius: float, rgba: str, collide: bool = True) -> str:
    """A capsule from ``start`` to ``end`` (m, link frame) of ``radius``."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    z = axis / length
    # Any rotation taking the capsule's z onto the segment.
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    T = spatial.transform(R, 0.5 * (start + end))
    return _shape(f'<capsule radius="{radius!r}" length="{length!r}"/>', T, rgba, collide)


def _link(name: str, body: str) -> str:
    return f'<link name="{name}">{body}</link>'


def _joint(name: str, kind: str, parent: str, child: str, T: Array, limit: tuple[float, float] | None = None,
           effort: float = 0.0) -> str:
    out = f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>{_origin(T)}'
    if kind == "revolute":
        assert limit is not None
        out += (f'<axis xyz="0 0 1"/><limit lower="{limit[0]!r}" upper="{limit[1]!r}" effort="{effort!r}" '
                f'velocity="10"/><dynamics damping="{JOINT_DAMPING!r}" friction="0"/>')
    return out + "</joint>"


def puma_urdf(flange_to_sensor: Array, flange_to_tool: Array, tool: ToolBody,
              fingers: FingerGeometry | None = None) -> str:
    """The URDF text of the arm, sensor and tool (see the module doc for the frames).

    ``flange_to_sensor`` and ``flange_to_tool`` (4x4, m) place the sensor frame and the tool frame S in the
    flange frame; ``tool`` is the body below the gauges (mass, COM and inertia in the sensor frame). With
    ``fingers`` (`drivers.twin.lug.FingerGeometry`) the tool is a palm
    with two prismatic fingers instead of the plate; ``tool``'s mass and COM are then the whole gripper's, the
    fingers open, and the palm carries the rest.
    """
    grey, orange, dark = "0.75 0.75 0.78 1", "0.9 0.55 0.15 1", "0.25 0.25 0.28 1"
    parts = ['<?xml version="1.0"?><robot name="puma560_twin">',
             _link("base", _inertial(0.0, np.eye(4), (0.0, 0.0, 0.0))
                   + _shape('<cylinder radius="0.12" length="0.05"/>',
                            spatial.transform(None, (0.0, 0.0, 0.025)), dark, False))]
    parent = "base"
    for i in range(6):
        name = f"link{i + 1}"
        A = dh_constant(i)
        com = A @ np.array([*LINK_COM[i], 1.0])
        body = _inertial(LINK_MASS[i], spatial.transform(A[:3, :3], com[:3]), LINK_INERTIA[i])
        end = A[:3, 3]
        if _RADIUS[i] > 0 and np.linalg.norm(end) >= _MIN_SEGMENT:
            body += _segment(np.zeros(3), end, _RADIUS[i], orange if i in (1, 3) else grey)
        if i == 4:
            body += _shape(f'<sphere radius="{_WRIST_RADIUS!r}"/>', np.eye(4), grey, True)
        parts.append(_link(name, body))
        T = np.eye(4) if i == 0 else dh_constant(i - 1)
        lo, hi = (float(v) for v in puma560.JOINT_LIMITS[i])
        parts.append(_joint(f"joint{i + 1}", "revolute", parent, name, T, (lo, hi), TORQUE_LIMITS[i]))
        parent = name
    parts.append(_link("flange", _inertial(0.0, np.eye(4), (0.0, 0.0, 0.0))))
    parts.append(_joint("flange_joint", "fixed", "link6", "flange", dh_constant(5)))
    # The sensor: its gauges are the fixed joint; the link is massless (the tool side is counted in the tool).
    sensor_body = _inertial(0.0, np.eye(4), (0.0, 0.0, 0.0)) + _shape(
        f'<cylinder radius="{SENSOR_RADIUS!r}" length="{SENSOR_HEIGHT!r}"/>',
        spatial.transform(None, (0.0, 0.0, 0.5 * SENSOR_HEIGHT)), dark, False)
    parts.append(_link("sensor", sensor_body))
    parts.append(_joint("ft_joint", "fixed", "flange", "sensor", flange_to_sensor))
    # The tool, in frame S: inertial converted from the sensor frame.
    sensor_to_tool = spatial.inverse(flange_to_sensor) @ flange_to_tool  # S in the sensor frame
    S_from_sensor = spatial.inverse(sensor_to_tool)  # maps sensor-frame points into S
    com_S = S_from_sensor @ np.array([*tool.com, 1.0])
    if fingers is None:
        tool_body = _inertial(tool.mass, spatial.transform(S_from_sensor[:3, :3], com_S[:3]), tool.inertia)
        plate = spatial.transform(None, (0.0, 0.0, -0.5 * PLATE_SIZE[2]))
        sx, sy, sz = PLATE_SIZE
        tool_body += _shape(f'<box size="{sx!r} {sy!r} {sz!r}"/>', plate, grey, True)
        bottom = -PLATE_SIZE[2]
    else:
        palm_mass, palm_com, finger_com = _palm(tool.mass, com_S[:3], fingers)
        tool_body = _inertial(palm_mass, spatial.transform(S_from_sensor[:3, :3], palm_com), tool.inertia)
        px, py, pz = PALM_SIZE
        bottom = -fingers_top(fingers)
        palm = spatial.transform(None, (0.0, 0.0, bottom - 0.5 * pz))
        tool_body += _shape(f'<box size="{px!r} {py!r} {pz!r}"/>', palm, dark, False)
        bottom -= pz
    top = (S_from_sensor @ np.array([0.0, 0.0, SENSOR_HEIGHT, 1.0]))[:3]
    stem_length = float(bottom - top[2])
    if stem_length > 1e-3:
        stem = spatial.transform(None, (top[0], top[1], top[2] + 0.5 * stem_length))
        tool_body += _shape(f'<box size="{STEM_WIDTH!r} {STEM_WIDTH!r} {stem_length!r}"/>', stem, grey, False)
    parts.append(_link("tool", tool_body))
    parts.append(_joint("tool_joint", "fixed", "sensor", "tool", sensor_to_tool))
    if fingers is not None:
        body = _inertial(fingers.mass, spatial.transform(None, finger_com), _finger_inertia(fingers))
        for centre, half, (rx, ry, rz), collide in fingers.boxes:
            size = " ".join(repr(2.0 * float(v)) for v in half)
            R = spatial.rot_z(rz) @ spatial.rot_y(ry) @ spatial.rot_x(rx)
            body += _shape(f'<box size="{size}"/>', spatial.transform(R, centre), grey, collide)
        for name, yaw in (("finger_r", 0.0), ("finger_l", math.pi)):
            parts.append(_link(name, body))
            parts.append(f'<joint name="{name}_joint" type="prismatic"><parent link="tool"/><child link="{name}"/>'
                         f'{_origin(spatial.transform(spatial.rot_z(yaw), (0.0, 0.0, 0.0)))}<axis xyz="1 0 0"/>'
                         f'<limit lower="{fingers.q_closed!r}" upper="{fingers.q_open!r}" effort="1000" '
                         f'velocity="1"/><dynamics damping="0" friction="0"/></joint>')
    parts.append("</robot>")
    return "\n".join(parts)
