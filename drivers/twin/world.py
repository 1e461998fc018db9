"""The twin's physics world: one PyBullet client per session, shared by its three drivers through the context.

PyBullet runs in DIRECT mode (GUI when ``context.gui``) on a client of its own: every call passes
``physicsClientId``, so several worlds live in one process (tests build more than one) without touching the
default client. Gravity and the 1 ms physics step are `physics.GRAVITY` and `physics.TIME_STEP`; `advance` (the
sim clock's step) runs round(dt / 1 ms) steps, carrying any fraction over to the next call, and `time` is the
physics time.

In the world: the PUMA 560 of `puma_urdf` with its base at the origin (base frame B = world), joint position
servos (`servo.ArmServo`), the wrist sensor's fixed joint with PyBullet's joint force/torque sensor, a scene
(`scenes`, named by the sensor's ``scene.name``) and, in the lug scene, the fingers as bodies (`gripper.Jaws`).
The tool starts pointing straight down with S at ``start_xyz``, or (``start: seated``) seated on the lug.

The wrist wrench (`wrench`), in the sensor frame, is what the sensor reports (ftgrasp.hal's convention): the
wrench the tool exerts on the sensor, torque about the sensor origin. At rest that is the tool's weight m·g
(pointing along gravity) and c × m·g; a surface pushing up on the tool shows as a force against the weight.
PyBullet's joint reaction of the fixed joint is the opposite (what the parent exerts on the child) and is
expressed in the child's *inertial* frame, so the sensor link is massless with its inertial frame at its link
frame (= the sensor frame), and the world negates the reaction. See `joint_reaction` for what was measured. In
the lug scene the prismatic fingers' joint-limit and motor rows corrupt that reaction, so the wrench there is the
payload's Newton-Euler balance (`PayloadBalance`: contacts, weight, inertia of palm and fingers).
"""

from __future__ import annotations

import bisect
import contextlib
import math
import os
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.arm import puma560
from drivers.twin import puma_urdf
from drivers.twin.gripper import Jaws, TwinGripperOptions
from drivers.twin.lug import FingerGeometry, finger_geometry
from drivers.twin.options import TwinArmOptions, TwinSensorOptions
from drivers.twin.physics import CONTACT_BREAKING_THRESHOLD, GRAVITY, TIME_STEP, pose_of, pybullet
from drivers.twin.scenes import LugScene, Scene, build_scene
from drivers.twin.servo import ArmServo
from ftgrasp import spatial
from ftgrasp.errors import ConfigError, DriverError
from ftgrasp.hal import DriverContext, SimulationClock

Array = NDArray[np.float64]
SETTLE_TIME = 1.0  # s of physics run before time 0, so a session starts with the arm at rest on its servos


def _frame(d: dict[str, Any] | None) -> Array:
    d = d or {}
    xyz = d.get("xyz", (0.0, 0.0, 0.0))
    rpy = d.get("rpy", (0.0, 0.0, 0.0))
    return spatial.transform(spatial.rpy(*rpy), np.asarray(xyz, dtype=float))


class PayloadBalance:
    """The wrist wrench as the Newton-Euler balance of everything below the sensor's joint (the lug scene).

    The wrench the payload exerts on the sensor is what acts on it less what its motion takes: for each payload link
    (the palm and the two fingers) the contact forces PyBullet reports on it (normal and both friction directions,
    at their points), its weight m·g at its COM, less m·a of its COM and I·α + ω × I·ω, all summed about the sensor
    origin and expressed in the sensor frame. At rest that is the weight and the contacts, whatever holds the
    fingers. a and α are the change of the links' COM velocities over the last physics step (PyBullet's integrator
    is semi-implicit Euler, so that difference is the acceleration it used); `after_step` records them, and the
    world calls it after each step that comes before a read (`TwinWorld.advance`). What this leaves out: forces
    applied with ``applyExternalForce`` (nothing in the lug scene does) and the joint damping of the finger joints
    (0 in `puma_urdf`).
    """

    def __init__(self, p: Any, client: int, robot: int, links: tuple[int, ...], steps: Callable[[], int]) -> None:
        self.p, self.client, self.robot = p, client, robot
        self.links = list(links)
        self.mass = np.array([p.getDynamicsInfo(robot, k, physicsClientId=client)[0] for k in self.links])
        self.inertia = np.array([p.getDynamicsInfo(robot, k, physicsClientId=client)[2] for k in self.links])
        self.steps = steps
        self._mass = [float(m) for m in self.mass]
        self._inertia = [tuple(float(v) for v in d) for d in self.inertia]
        self._records: list[tuple[int, Any]] = []  # (step, its link states), the last two
        # One link query per physics step for the payload's links and the sensor's, shared by the balance, the
        # velocity record and the tool's motion (`states`): the same call with the same flags as separate ones.
        self._query = [*self.links, puma_urdf.SENSOR_LINK]
        self._states: tuple[int, Any] | None = None  # (step, the states of ``_query``)
        self._index = {link: i for i, link in enumerate(self.links)}
        # The links below the first (the palm) are on prismatic joints (the fingers): they turn with it, so their
        # I·α + ω × I·ω sum to that of one inertia, constant in the palm's inertial frame: Σ R_i diag(d_i) R_iᵀ
        # with R_i each link's inertial frame relative to the palm's.
        for k in self.links[1:]:
            kind = p.getJointInfo(robot, k, physicsClientId=client)[2]
            if kind not in (p.JOINT_PRISMATIC, p.JOINT_FIXED):
                raise ValueError(f"payload link {k} turns relative to link {self.links[0]}: one inertia would be wrong")
        frames = p.getLinkStates(robot, self.links, computeForwardKinematics=1, physicsClientId=client)
        R = [np.reshape(p.getMatrixFromQuaternion(st[1]), (3, 3)) for st in frames]
        total = sum(R[0].T @ Ri @ np.diag(d) @ Ri.T @ R[0] for Ri, d in zip(R, self.inertia, strict=True))
        self._inertia_palm = tuple(float(v) for v in np.reshape(total, 9))  # row-major, palm inertial frame

    def forget(self) -> None:
        """Drop the step's link query: the state was changed without a step (a reset, the settling run)."""
        self._states = None

    def states(self) -> Any:
        """``getLinkStates`` of the payload's links and then the sensor's (with velocities and forward kinematics),
        queried once per physics step."""
        now = self.steps()
        cached = self._states
        if cached is None or cached[0] != now:
            cached = self._states = (now, self.p.getLinkStates(self.robot, self._query, computeLinkVelocity=1,
                                                               computeForwardKinematics=1,
                                                               physicsClientId=self.client))
        return cached[1]

    def _state(self) -> tuple[Array, Array, Array, list[Array]]:
        """COM positions, COM velocities, angular velocities (n × 3, base frame) and the inertial frames' rotations."""
        states = self.p.getLinkStates(self.robot, self.links, computeLinkVelocity=1, computeForwardKinematics=1,
                                      physicsClientId=self.client)
        com = np.array([s[0] for s in states], dtype=float)
        v = np.array([s[6] for s in states], dtype=float)
        w = np.array([s[7] for s in states], dtype=float)
        rot = [np.reshape(self.p.getMatrixFromQuaternion(s[1]), (3, 3)) for s in states]
        return com, v, w, rot

    def after_step(self) -> None:
        """Record the links' velocities after a physics step."""
        self._records = [*self._records[-1:], (self.steps(), self.states())]

    def wrench(self) -> Array:
        """The wrench the payload exerts on the sensor now (N, N·m, sensor frame, torque about its origin).

        Plain float arithmetic on the few links and contacts: numpy's per-call cost on 3-vectors was most of the
        twin's time per read (360 µs a call, against tens here)."""
        p, cid, robot = self.p, self.client, self.robot
        states = self.states()
        now = self.steps()
        before = [r for r in self._records if r[0] < now]  # the state after the previous physics step
        prev = before[-1][1] if before else None  # the link states then
        # One step back, as the world records it before a read; were it older, the mean acceleration since then.
        inv_dt = 1.0 / (TIME_STEP * (now - before[-1][0])) if before else 0.0
        s = states[-1]  # the sensor link's
        ox, oy, oz = s[4]
        # One contact query for the robot, split by link (the per-link queries filter the same list, in order).
        contacts: list[list[Any]] = [[] for _ in self.links]
        index = self._index
        for c in p.getContactPoints(bodyA=robot, physicsClientId=cid):
            i = index.get(c[3])
            if i is not None:
                contacts[i].append(c)
        fx = fy = fz = tx = ty = tz = 0.0
        # I·α + ω × I·ω of the whole payload, turning as one body with the palm: I = R J Rᵀ (J `_inertia_palm`,
        # R the palm's inertial frame, row-major), applied to α and to ω, written out (a call per product cost
        # more than the arithmetic)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = p.getMatrixFromQuaternion(states[0][1])
        j0, j1, j2, j3, j4, j5, j6, j7, j8 = self._inertia_palm
        wx, wy, wz = states[0][7]
        if prev is not None:
            px, py, pz = prev[0][7]
            bx, by, bz = (wx - px) * inv_dt, (wy - py) * inv_dt, (wz - pz) * inv_dt
        else:
            bx = by = bz = 0.0
        u0, u1, u2 = r0 * bx + r3 * by + r6 * bz, r1 * bx + r4 * by + r7 * bz, r2 * bx + r5 * by + r8 * bz
        u0, u1, u2 = j0 * u0 + j1 * u1 + j2 * u2, j3 * u0 + j4 * u1 + j5 * u2, j6 * u0 + j7 * u1 + j8 * u2
        ia0, ia1, ia2 = r0 * u0 + r1 * u1 + r2 * u2, r3 * u0 + r4 * u1 + r5 * u2, r6 * u0 + r7 * u1 + r8 * u2
        u0, u1, u2 = r0 * wx + r3 * wy + r6 * wz, r1 * wx + r4 * wy + r7 * wz, r2 * wx + r5 * wy + r8 * wz
        u0, u1, u2 = j0 * u0 + j1 * u1 + j2 * u2, j3 * u0 + j4 * u1 + j5 * u2, j6 * u0 + j7 * u1 + j8 * u2
        iw0, iw1, iw2 = r0 * u0 + r1 * u1 + r2 * u2, r3 * u0 + r4 * u1 + r5 * u2, r6 * u0 + r7 * u1 + r8 * u2
        tx -= ia0 + (wy * iw2 - wz * iw1)
        ty -= ia1 + (wz * iw0 - wx * iw2)
        tz -= ia2 + (wx * iw1 - wy * iw0)
        for i in range(len(self.links)):
            st = states[i]
            cx, cy, cz = st[0][0] - ox, st[0][1] - oy, st[0][2] - oz
            vx, vy, vz = st[6]
            if prev is not None:
                ux, uy, uz = prev[i][6]
                ax, ay, az = (vx - ux) * inv_dt, (vy - uy) * inv_dt, (vz - uz) * inv_dt
            else:
                ax = ay = az = 0.0
            m = self._mass[i]
            gx, gy, gz = m * -ax, m * -ay, m * (GRAVITY - az)
            fx += gx
            fy += gy
            fz += gz
            tx += cy * gz - cz * gy
            ty += cz * gx - cx * gz
            tz += cx * gy - cy * gx
            for c in contacts[i]:
                n, f1, d1v, f2, d2v = c[9], c[10], c[11], c[12], c[13]
                qx = n * c[7][0] + f1 * d1v[0] + f2 * d2v[0]
                qy = n * c[7][1] + f1 * d1v[1] + f2 * d2v[1]
                qz = n * c[7][2] + f1 * d1v[2] + f2 * d2v[2]
                px, py, pz = c[5][0] - ox, c[5][1] - oy, c[5][2] - oz
                fx += qx
                fy += qy
                fz += qz
                tx += py * qz - pz * qy
                ty += pz * qx - px * qz
                tz += px * qy - py * qx
        R = p.getMatrixFromQuaternion(s[5])  # row-major: the sensor axes are its columns; Rᵀ·v below
        out: Array = np.array([
            R[0] * fx + R[3] * fy + R[6] * fz, R[1] * fx + R[4] * fy + R[7] * fz, R[2] * fx + R[5] * fy + R[8] * fz,
            R[0] * tx + R[3] * ty + R[6] * tz, R[1] * tx + R[4] * ty + R[7] * tz, R[2] * tx + R[5] * ty + R[8] * tz])
        return out


class TwinWorld:
    """One PyBullet world: the arm, the sensor and tool, a scene, and the sim clock's `advance`.

    Built from the options the three drivers registered (see `world_for`): the sensor's (the tool it carries and
    the scene), the arm's (start and servos) and the gripper's (the fingers' stroke and rest state).
    ``context.settings`` gives the tool frames (``tool.flange_to_sensor``, ``tool.flange_to_tool``).
    """

    def __init__(self, sensor: TwinSensorOptions, arm: TwinArmOptions, gripper: TwinGripperOptions,
                 context: DriverContext) -> None:
        self.p = pybullet()
        self.sensor_options = sensor
        self.arm_options = arm
        self.gripper_options = gripper
        tool = context.settings.get("tool", {}) or {}
        self.E = _frame(tool.get("flange_to_tool", {"xyz": (0.0, 0.0, 0.1624)}))
        self.flange_to_sensor = _frame(tool.get("flange_to_sensor"))
        cx, cy, cz = (float(v) for v in sensor.tool_com)
        self.tool_body = puma_urdf.ToolBody.plate(sensor.tool_mass, (cx, cy, cz), float(np.linalg.norm(self.E[:3, 3])))
        self.pre_step: list[Callable[[], None]] = []  # called before every physics step (servo ramps)
        self.post_step: list[Callable[[], None]] = []  # called after every physics step (per-step readers)
        self._timers: list[tuple[int, int, Callable[[], None]]] = []  # (step, order, callback), soonest first
        self._timer_order = 0
        self._wrench: tuple[int, Array] | None = None  # (step, the wrench read at it)
        self.seq = 0
        self.last_advance_steps = 0  # physics steps of the latest advance: one control period
        self._steps = 0
        self._pending = 0.0
        self._closed = False
        self._users: set[int] = set()
        self._last_truth: dict[str, Any] = {}
        p = self.p
        if context.gui and os.name == "posix" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ConfigError("twin: --gui needs a display (DISPLAY is not set); run without --gui, or under a "
                              "desktop session or xvfb-run")
        mode = p.GUI if context.gui else p.DIRECT
        self.client: int = p.connect(mode)
        if self.client < 0:
            raise DriverError("twin: cannot connect to PyBullet" + (" in GUI mode: is there a display? (only one GUI "
                                                                     "world per process)" if context.gui else ""))
        try:
            self._build(context)
        except BaseException:
            self.close()
            raise

    # --- building ---------------------------------------------------------------------------------------
    def _build(self, context: DriverContext) -> None:
        p, cid = self.p, self.client
        p.setGravity(0.0, 0.0, GRAVITY, physicsClientId=cid)
        scene = self.sensor_options.scene
        p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, contactBreakingThreshold=CONTACT_BREAKING_THRESHOLD,
                                    enableConeFriction=int(scene.friction_model == "cone"), physicsClientId=cid)
        self.fingers: FingerGeometry | None = None
        self.jaws: Jaws | None = None
        self._payload: PayloadBalance | None = None
        if scene.name == "lug":
            try:
                self.fingers = finger_geometry(scene.lug, float(self.gripper_options.stroke))
            except ValueError as exc:
                raise DriverError(str(exc)) from exc
        try:
            text = puma_urdf.puma_urdf(self.flange_to_sensor, self.E, self.tool_body, self.fingers)
        except ValueError as exc:
            raise DriverError(str(exc)) from exc
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="puma560_twin_")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            # URDF_USE_INERTIA_FROM_FILE: without it PyBullet replaces the inertias by the collision shapes'.
            self.robot: int = p.loadURDF(path, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                                         physicsClientId=cid)
        finally:
            os.unlink(path)
        for link in range(-1, p.getNumJoints(self.robot, physicsClientId=cid)):
            # PyBullet's default link damping (0.04) would drain momentum the real arm keeps.
            p.changeDynamics(self.robot, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        p.changeDynamics(self.robot, puma_urdf.TOOL_LINK, lateralFriction=1.0, physicsClientId=cid)
        if self.fingers is not None:
            # Where the valve's rest state puts them, held on that stop until the gripper driver drives them.
            self.jaws = Jaws(p, cid, self.robot, self.fingers, self.gripper_options.rest)
        p.enableJointForceTorqueSensor(self.robot, puma_urdf.FT_JOINT, True, physicsClientId=cid)
        if self.fingers is not None:
            self._payload = PayloadBalance(p, cid, self.robot, (puma_urdf.TOOL_LINK, *puma_urdf.FINGER_LINKS),
                                           lambda: self._steps)
        self.tool_start = spatial.transform(spatial.rot_x(math.pi), np.asarray(self.arm_options.start_xyz))
        try:
            self.q_start = puma560.ikine(self.tool_start @ spatial.inverse(self.E), self.arm_options.configuration)
        except ValueError as exc:  # the profile's, found before anything moved: exit 2
            raise ConfigError(f"twin-arm: configuration {self.arm_options.configuration!r}: {exc}") from exc
        except puma560.KinematicsError as exc:
            raise ConfigError(f"twin-arm: start_xyz {tuple(self.arm_options.start_xyz)} m: {exc}; give a start the "
                              "arm reaches (drivers.arm.options.start_xyz)") from exc
        for j, q in zip(puma_urdf.ARM_JOINTS, self.q_start, strict=True):
            p.resetJointState(self.robot, j, float(q), 0.0, physicsClientId=cid)
        self.servo = self._servo(self.q_start)
        self._settle()
        self.scene: Scene = build_scene(p, cid, self.tool_start, scene, self.fingers)
        if isinstance(self.scene, LugScene) and self.scene.free:
            self.pre_step.append(self.scene.before_step)  # the free lug's weight cancelled, a bench's loads
        if self.arm_options.start == "seated":
            self._start_seated()
        if context.gui:
            p.resetDebugVisualizerCamera(cameraDistance=1.6, cameraYaw=60.0, cameraPitch=-25.0,
                                         cameraTargetPosition=self.tool_start[:3, 3].tolist(), physicsClientId=cid)

    def _servo(self, q: Array) -> ArmServo:
        """New joint servos holding ``q`` (rad), run before every physics step (the fingers held where they are)."""
        held = self.jaws.half_gaps if self.jaws is not None else None
        servo = ArmServo(self.p, self.client, self.robot, self.arm_options, q, held)
        self.pre_step.append(servo.before_step)
        return servo

    def _start_seated(self) -> None:
        """Start with the fingers closed on the lug at its true seat (``drivers.arm.options.start: seated``)."""
        if not isinstance(self.scene, LugScene) or self.jaws is None:
            raise ConfigError("drivers.arm.options.start: seated needs the lug scene "
                              "(drivers.ft.options.scene.name: lug, or --scene lug)")
        try:
            q = puma560.ikine(self.scene.seat @ spatial.inverse(self.E), self.arm_options.configuration, self.q_start)
        except puma560.KinematicsError as exc:
            raise DriverError(f"twin: the lug's seat is out of reach: {exc}") from exc
        p, cid = self.p, self.client
        for j, v in zip(puma_urdf.ARM_JOINTS, q, strict=True):
            p.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=cid)
        self.jaws.seat()  # held where they are until the gripper driver presses them on the lug
        self.pre_step.remove(self.servo.before_step)
        self.q_start = q
        self.servo = self._servo(q)
        self._settle()

    def _settle(self) -> None:
        """Let the servos take up the arm's weight before time 0 (the integral term needs about a second)."""
        for _ in range(round(SETTLE_TIME / TIME_STEP)):
            for hook in self.pre_step:
                hook()
            self.p.stepSimulation(physicsClientId=self.client)
        if self._payload is not None:
            self._payload.forget()  # the settling steps do not count as steps

    def set_solver_iterations(self, iterations: int) -> None:
        """Cap PyBullet's contact solver at ``iterations`` per step (its default, which the twin keeps: 50).
        Fewer make a clamped step cheaper (the lug's jaws: about 1 ms a step at 50, 0.7 at 10 on a 2-core host)
        at the price of contacts solved less exactly: for a world that must keep up with the wall clock."""
        self._require_open()
        self.p.setPhysicsEngineParameter(numSolverIterations=int(iterations), physicsClientId=self.client)

    # --- Simulation protocol ----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Physics time (s) since the world was built."""
        return self._steps * TIME_STEP

    @property
    def steps(self) -> int:
        """Physics steps since the world was built."""
        return self._steps

    def advance(self, dt: float) -> None:
        """Run the physics for ``dt`` seconds: round(dt / 1 ms) steps, the rest carried to the next call."""
        self._require_open()
        self._pending += dt
        n = round(self._pending / TIME_STEP)
        self._pending -= n * TIME_STEP
        if n <= 0:
            return
        self.last_advance_steps = n
        p, cid = self.p, self.client
        step = p.stepSimulation
        pre, post, timers, payload = self.pre_step, self.post_step, self._timers, self._payload
        end = self._steps + n
        for _ in range(n):
            for hook in pre:
                hook()
            step(physicsClientId=cid)
            self._steps = s = self._steps + 1
            for hook in post:
                hook()
            while timers and timers[0][0] <= s:
                timers.pop(0)[2]()
            # The wrist balance differences the payload's velocities over the last step: they are recorded after
            # the steps before a read (the advance's end, a timer's step) or after every step while a per-step
            # reader is hooked, and nowhere else (a record costs a link query of a sixth of a step).
            if payload is not None and (post or s + 1 == end or (timers and timers[0][0] == s + 1)):
                payload.after_step()
        self.seq += 1

    def at_step(self, step: int, callback: Callable[[], None]) -> None:
        """Call ``callback`` once, after physics step ``step`` (the next one if that has passed), with the wrench
        exact there (`read_reaction`): how a reader that samples at its own rate, not every step, is hooked."""
        self._require_open()
        self._timer_order += 1
        bisect.insort(self._timers, (max(int(step), self._steps + 1), self._timer_order, callback),
                      key=lambda item: (item[0], item[1]))

    @property
    def wrench(self) -> Array:
        """The wrist wrench now (N, N·m, sensor frame): `read_reaction`, computed once per physics step."""
        cached = self._wrench
        if cached is None or cached[0] != self._steps:
            self._require_open()
            cached = self._wrench = (self._steps, self.read_reaction())
        return cached[1]

    # --- measurements -----------------------------------------------------------------------------------
    def read_reaction(self) -> Array:
        """The wrist wrench now (N, N·m), sensor frame, as the sensor reports it (see the module doc): the fixed
        joint's reaction (`joint_reaction`), or with the lug scene's prismatic fingers, where that reaction is
        wrong, the payload's Newton-Euler balance (`PayloadBalance`)."""
        if self._payload is not None:
            return self._payload.wrench()
        return self.joint_reaction()

    def joint_reaction(self) -> Array:
        """PyBullet's reaction of the sensor's fixed joint, negated: the wrist wrench where no joint moves below
        the sensor (N, N·m, sensor frame).

        PyBullet (3.2.7, multibody, default ``jointFeedbackMode``) reports a fixed joint's reaction as the
        wrench the parent exerts on the child, expressed in the child link's *inertial* frame with the torque
        about that frame's origin (the child's COM), and it includes everything below the joint: the child's
        and its children's weight and inertial forces, contacts, applied external forces. Measured here: with a
        massless child whose inertial frame is its link frame, ``−reaction`` equals the tool's weight and COM
        torque, the change under a known external force F at r equals (F, r × F) to 1e-3 N, a contact's
        change equals the contact forces' wrench to 1e-4 of the force, and in motion the force equals
        m·(g − a) of the tool's COM to 0.05 N. With an offset, rotated inertial frame on the child the force
        came out rotated into that frame and the torque about its origin (the confusion of bullet3 #3204),
        which is why the sensor link is massless. The doubled reaction torque of bullet3 #2966 (a joint under
        TORQUE_CONTROL) does not reproduce in 3.2.7, and the servos here use POSITION_CONTROL anyway.

        Below a *prismatic* joint (the lug scene's fingers) it is wrong: the joint limit and velocity motor rows
        that hold a finger along its axis enter the reaction's constraint pass as link forces of their own (rows
        of the multibody's joint-space constraints), and a load along the finger's axis then comes out at 0 to
        3 times its size depending on how the solver split it between the rows (measured: 5 N along a finger
        locked on its stop read 0 N in one hold and 15.5 N in the next, 7.1 N held by its motor; friction on the
        feet read 4-5 N and 0.1 N·m off). `read_reaction` then uses `PayloadBalance` instead.
        """
        state = self.p.getJointState(self.robot, puma_urdf.FT_JOINT, physicsClientId=self.client)
        return -np.asarray(state[2], dtype=float)

    def joint_positions(self) -> Array:
        """Measured joint angles (rad)."""
        states = self.p.getJointStates(self.robot, puma_urdf.ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in states], dtype=float)

    def joint_torques(self) -> Array:
        """The torque each servo applied in the last step (N·m)."""
        states = self.p.getJointStates(self.robot, puma_urdf.ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[3] for s in states], dtype=float)

    def link_pose(self, link: int) -> Array:
        """World pose (4x4) of a link's URDF frame (e.g. `puma_urdf.FLANGE_LINK`, `puma_urdf.TOOL_LINK`)."""
        s = self.p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_of(s[4], s[5], self.p)

    def tool_motion(self) -> tuple[tuple[float, ...], tuple[float, float, float]]:
        """The tool link frame's rotation (9 floats, row-major) and linear velocity (m/s), base frame, from the
        step's link query."""
        if self._payload is not None:  # the tool link is the payload's first: its query of this step
            s = self._payload.states()[0]
        else:
            s = self.p.getLinkState(self.robot, puma_urdf.TOOL_LINK, computeLinkVelocity=1,
                                    computeForwardKinematics=True, physicsClientId=self.client)
        return self.p.getMatrixFromQuaternion(s[5]), s[6]

    def tool_contact_force(self) -> Array:
        """Sum of the contact forces the scene exerts on the tool (N, base frame), normal and friction."""
        total = np.zeros(3)
        for c in self.p.getContactPoints(bodyA=self.robot, linkIndexA=puma_urdf.TOOL_LINK,
                                         physicsClientId=self.client):
            # contactNormalOnB points from B to A: the force on A (the tool) is along it.
            total += c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        return total

    @property
    def fingers_locked(self) -> bool:
        """Whether the lug scene's jaws are held on an end stop (`gripper.Jaws.lock`)."""
        return self.jaws is not None and self.jaws.locked

    def contact_centre(self) -> Array | None:
        """Where the scene really touches the tool: the normal-force-weighted centre of the contact points on the
        tool and fingers, in the tool frame S (m); None without contact."""
        links = (puma_urdf.TOOL_LINK, *puma_urdf.FINGER_LINKS) if self.fingers is not None else (puma_urdf.TOOL_LINK,)
        weighted, total = np.zeros(3), 0.0
        for link in links:
            for c in self.p.getContactPoints(bodyA=self.robot, linkIndexA=link, physicsClientId=self.client):
                weighted += c[9] * np.asarray(c[5])
                total += c[9]
        if total <= 1e-9:
            return None
        S = self.link_pose(puma_urdf.TOOL_LINK)
        out: Array = (spatial.inverse(S) @ np.array([*(weighted / total), 1.0]))[:3]
        return out

    def ground_truth(self) -> dict[str, Any]:
        """What really happened (base frame, SI): tool and flange poses, joints, contact force, the scene's truth.

        After `close` this is the last state seen before closing.
        """
        if self._closed:
            return dict(self._last_truth)
        truth: dict[str, Any] = {
            "time": self.time,
            "tool_pose": self.link_pose(puma_urdf.TOOL_LINK).tolist(),
            "flange_pose": self.link_pose(puma_urdf.FLANGE_LINK).tolist(),
            "joints": self.joint_positions().tolist(),
            "contact_force": self.tool_contact_force().tolist(),
            "wrench": self.wrench.tolist(),
            "tool_mass": self.tool_body.mass, "tool_com": list(self.tool_body.com),
        }
        truth.update(self.scene.ground_truth())
        self._last_truth = truth
        return dict(truth)

    # --- lifetime ---------------------------------------------------------------------------------------
    def attach(self, user: object) -> None:
        """A driver starts using the world."""
        self._users.add(id(user))

    def detach(self, user: object) -> None:
        """A driver stops using the world; the last one out closes it."""
        self._users.discard(id(user))
        if not self._users:
            self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Disconnect from PyBullet (the last ground truth is kept). Safe to call twice."""
        if self._closed:
            return
        with contextlib.suppress(Exception):
            if hasattr(self, "robot") and hasattr(self, "scene"):
                self.ground_truth()
        self._closed = True
        with contextlib.suppress(Exception):  # the server may already be gone (GUI window closed)
            self.p.disconnect(physicsClientId=self.client)

    def _require_open(self) -> None:
        if self._closed:
            raise DriverError("twin: the PyBullet world is closed")


def world_for(context: DriverContext) -> TwinWorld:
    """The session's one world, created by the first driver configured (a closed one is rebuilt)."""
    world = context.shared.get("twin.world")
    if world is None or world.closed:
        sensor = context.shared.get("twin.options.ft", TwinSensorOptions())
        arm = context.shared.get("twin.options.arm", TwinArmOptions())
        gripper = context.shared.get("twin.options.gripper", TwinGripperOptions())
        world = TwinWorld(sensor, arm, gripper, context)
        context.shared["twin.world"] = world
    context.simulation = SimulationClock(world)  # time and advance only: the world stays the drivers'
    return world
