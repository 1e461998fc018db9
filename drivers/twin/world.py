"""The twin's physics world: one PyBullet client per session, shared by its three drivers through the context.

PyBullet runs in DIRECT mode (GUI when ``context.gui``) on a client of its own: every call passes
``physicsClientId``, so several worlds live in one process (tests build more than one) without touching the
default client. Gravity is −9.80665 m/s² along base Z, the physics step 1 ms; `advance` (the sim clock's step)
runs round(dt / 1 ms) steps, carrying any fraction over to the next call, and `time` is the physics time.

In the world: the PUMA 560 of `puma_urdf` with its base at the origin (base frame B = world), joint position
servos (`ArmServo`), the wrist sensor's fixed joint with PyBullet's joint force/torque sensor, and a scene
(`scenes`). The tool starts pointing straight down with S at ``start_xyz``.

The wrist wrench (`wrench`), in the sensor frame, is what the sensor reports (ftgrasp.hal's convention): the
wrench the tool exerts on the sensor, torque about the sensor origin. At rest that is the tool's weight m·g
(pointing along gravity) and c × m·g; a surface pushing up on the tool shows as a force against the weight.
PyBullet's joint reaction of the fixed joint is the opposite (what the parent exerts on the child) and is
expressed in the child's *inertial* frame, so the sensor link is massless with its inertial frame at its link
frame (= the sensor frame), and the world negates the reaction. See `read_reaction` for what was measured.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers.arm import puma560
from drivers.twin import puma_urdf
from drivers.twin.gripper import TwinGripperOptions
from drivers.twin.lug import COLLISION_MARGIN, FingerGeometry, finger_geometry
from drivers.twin.scenes import Scene, SceneOptions, build_scene
from drivers.twin.sensor_model import ModelName, TestbedSensorOptions
from ftgrasp import spatial
from ftgrasp.errors import ConfigError, DriverError
from ftgrasp.hal import DriverContext
from ftgrasp.quantities import Frequency, Length, Mass, Number

Array = NDArray[np.float64]
GRAVITY = -9.80665  # m/s², along base Z
TIME_STEP = 0.001  # s: the physics runs at 1 kHz
SETTLE_TIME = 1.0  # s of physics run before time 0, so a session starts with the arm at rest on its servos
#: PyBullet's position motors hold a static load with about 0.9 times the deflection M⁻¹τ/ω² predicts (measured
#: on every joint at the start pose), so the gravity feed-forward is scaled to match.
FF_SCALE = 0.9


def _pybullet() -> Any:
    """The pybullet module, imported on first use so that only the twin needs it (its import prints a build
    banner on stderr)."""
    try:
        import pybullet
    except ImportError as exc:  # pragma: no cover - pybullet is a dependency of the twin
        raise DriverError(f"the PyBullet twin needs pybullet ({exc}); install it with `pip install pybullet`") from exc
    return pybullet


class TwinArmOptions(BaseModel):
    """Options of ``twin-arm``: the start pose and the joint servos.

    The default start puts S 0.70 m in front of the base at 0.30 m height, tool pointing straight down, in the
    right-arm / elbow-up / no-flip configuration: q ≈ (12, 17, −156, 0, −42, −168)°. There the wrist is 42°
    from its singularity (q5 = 0) and the elbow 68° from stretched, so ±30° tilts about the tool's X axis and
    ±20° about any axis stay clear of both (at (0.55, 0, 0.25) q5 is only −20°).

    With the default servos (see `ArmServo`) a 5 mm step of the setpoint is 31 % done after one 28 ms tick,
    82 % after two and 98 % after three (90 % at 65 ms), with 2 % overshoot; a ramp is followed without lag
    once the integral has caught up. Before the integral acts the tool yields about 30 N/mm (with as much
    sideways as along a vertical push: the joint-space compliance is not isotropic) and 1000 N·m/rad in twist.
    """

    model_config = ConfigDict(extra="forbid")

    start_xyz: tuple[Length, Length, Length] = Field((0.70, 0.0, 0.30),
                                                     description="tool frame S at start, base frame")
    configuration: str = Field("run", description="IK configuration kept throughout: [l|r][u|d][f|n]")
    servo_frequency: Frequency = Field(9.0, description="natural frequency of each joint's position servo")
    servo_damping: Number = Field(1.0, description="damping ratio of the position servos")
    servo_integral_frequency: Frequency = Field(0.2, description="integral action on the residual error")
    interpolate: bool = Field(True, description="ramp joint targets over each period (the controller's "
                                                "1 kHz interpolation of 28 ms setpoints) instead of a step")


class TwinSensorOptions(BaseModel):
    """Options of ``twin-ft``: the tool the sensor carries and the scene's physical parameters.

    ``tool_com`` is in the sensor frame, as ``payload.com`` is. ``model`` is what the sensor reports:
    ``testbed`` the LORD sensor of the testbed (`drivers.twin.sensor_model`: 104/83 Hz internal rate,
    window filter, delivery latency, speed-dependent noise, 1 FTU counts; its parameters in ``testbed``),
    ``ideal`` the true wrench at the end of each control period (the physics tests use it). ``seed`` seeds the
    noise (else ``twin.seed``, else 0).
    """

    model_config = ConfigDict(extra="forbid")

    model: ModelName = Field("testbed", description="sensor model: testbed (the LORD sensor) or ideal")
    testbed: TestbedSensorOptions = Field(default_factory=TestbedSensorOptions)
    seed: int | None = Field(None, description="noise seed of the testbed model (default: twin.seed, else 0)")

    tool_mass: Mass = Field(1.0, ge=0.0, description="mass below the gauges: plate, stem and the sensor's tool side")
    tool_com: tuple[Length, Length, Length] = Field((0.0, 0.0, 0.09), description="tool COM, sensor frame")
    scene: SceneOptions = Field(default_factory=SceneOptions)


def _frame(d: dict[str, Any] | None) -> Array:
    d = d or {}
    xyz = d.get("xyz", (0.0, 0.0, 0.0))
    rpy = d.get("rpy", (0.0, 0.0, 0.0))
    return spatial.transform(spatial.rpy(*rpy), np.asarray(xyz, dtype=float))


def _pose_of(position: Any, quaternion: Any, p: Any) -> Array:
    T = np.eye(4)
    T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(quaternion), (3, 3))
    T[:3, 3] = position
    return T


class ArmServo:
    """The six joint position servos: PyBullet ``POSITION_CONTROL`` (the PD part), gravity feed-forward and a
    slow integral term, with the PUMA's torque limits.

    PyBullet's position motor is a velocity constraint solved within the joint's torque limit, aiming each step at
    the velocity kp·e/dt + (1 − kd)·v (e the position error, v the velocity), the six rows together, so its
    impulse scales with the joint-space mass matrix M: an inertia-normalised PD, e'' + (kd/dt) e' + (kp/dt²) e =
    M⁻¹τ_load, whose stiffness matrix is M·diag(kp)/dt² (measured: the static sag under gravity is 0.9 times
    what this predicts, `FF_SCALE`).

    Gains. A real joint servo of bandwidth ω = 2π·``servo_frequency`` acts on the link inertia plus the rotor's
    reflected inertia a_j = Jm·G² (`puma_urdf.ARMATURE`; 0.2 kg·m² on a wrist joint against a few 1e-3 of link
    and tool), so its stiffness is (M_jj + a_j)·ω². PyBullet has no armature, so each joint gets ω_j =
    ω·√(1 + a_j / M_jj(q)), recomputed at every command: the same diagonal stiffness, reached on the lighter
    model joint by a faster servo. ω_j is capped at 2π·60 Hz (kd < 1 keeps the 1 kHz update stable), which
    leaves the wrist joints softer than the real ones (joint 6 gets about a third of its stiffness). kp_j =
    (ω_j dt)², kd_j = 2ζω_j dt. Joints 1-3 carry most of the lag of a Cartesian move; their ω_j is 1.1-1.4 ω
    at the start pose (9.8, 12.0, 12.5 Hz with the default 9 Hz).

    Holding. Being a PD it sags under a static load by diag(dt²/kp) M⁻¹τ: gravity alone sagged joint 2 by
    0.4° (3.6 mm at the tool) with 8 Hz on joint 2. A PUMA's servo holds position, so (1) each motor target
    carries the gravity feed-forward FF_SCALE · diag(dt²/kp) M⁻¹g, by PyBullet's inverse dynamics at each
    commanded pose, and (2) an integral
    term z, z' = ω_i·e (ω_i = 2π·``servo_integral_frequency``, |z| ≤ 0.05 rad against wind-up) removes the rest
    and steady contact loads. Per joint the characteristic polynomial is s³ + 2ζω_j s² + ω_j² s + ω_j² ω_i:
    stable for ω_i < 2ζω_j. Torques are limited to `puma_urdf.TORQUE_LIMITS`: there inertia and gravity win.
    """

    INTEGRAL_LIMIT = 0.05  # rad
    OMEGA_MAX = 2.0 * math.pi * 60.0  # rad/s

    def __init__(self, world: TwinWorld, options: TwinArmOptions, q0: Array) -> None:
        self.world = world
        self.omega = 2.0 * math.pi * options.servo_frequency
        self.zeta = options.servo_damping
        self.ki = 2.0 * math.pi * options.servo_integral_frequency * TIME_STEP  # per step
        self.interpolate = options.interpolate
        # The per-step work is on plain lists of six floats: numpy's per-call overhead would dominate it.
        self._target = [float(v) for v in q0]  # the last commanded joint vector (rad)
        self._reference = list(self._target)  # the ramped reference of the current step (rad)
        self._from = list(self._target)
        self._integral = [0.0] * 6
        self._ramp = 0  # physics steps taken since the last command
        self._ramp_steps = 1
        self._joints = list(puma_urdf.ARM_JOINTS)
        self._forces = list(puma_urdf.TORQUE_LIMITS)
        self._kp = [0.0] * 6
        self._kd = [0.0] * 6
        self._feedforward = [0.0] * 6
        self._tune(self._target)
        world.pre_step.append(self._before_step)

    @property
    def target(self) -> Array:
        """The last commanded joint vector (rad)."""
        return np.array(self._target)

    @property
    def reference(self) -> Array:
        """The ramped joint reference of the latest step (rad)."""
        return np.array(self._reference)

    @property
    def integral(self) -> Array:
        """The integral term's motor-target offsets (rad)."""
        return np.array(self._integral)

    @property
    def frequencies(self) -> Array:
        """Each joint's servo natural frequency ω_j / 2π (Hz) at the last command."""
        hz: Array = np.sqrt(np.array(self._kp)) / TIME_STEP / (2.0 * math.pi)
        return hz

    def command(self, q: Array, steps: int) -> None:
        """Move to joint vector ``q`` (rad) over the next ``steps`` physics steps (ramped, or at once)."""
        self._from = list(self._reference)
        self._target = [float(v) for v in q]
        self._ramp = 0
        self._ramp_steps = max(1, steps) if self.interpolate else 1
        self._tune(self._target)

    def _tune(self, q: list[float]) -> None:
        """Gains and gravity feed-forward for the pose ``q`` (rad), from M(q) and g(q)."""
        p, cid, robot = self.world.p, self.world.client, self.world.robot
        if self.world.fingers is not None:  # the fingers are two more degrees of freedom, held where they are
            q = list(q) + list(self.world.finger_half_gaps())
        zero = [0.0] * len(q)
        M = np.asarray(p.calculateMassMatrix(robot, q, physicsClientId=cid), dtype=float)[:6, :6]
        g = np.asarray(p.calculateInverseDynamics(robot, q, zero, zero, physicsClientId=cid), dtype=float)[:6]
        diag = np.diag(M)
        omega = np.minimum(self.omega * np.sqrt(1.0 + np.asarray(puma_urdf.ARMATURE) / diag), self.OMEGA_MAX)
        self._kp = [float(v) for v in (omega * TIME_STEP) ** 2]
        self._kd = [float(v) for v in 2.0 * self.zeta * omega * TIME_STEP]
        self._feedforward = [float(v) for v in FF_SCALE * np.linalg.solve(M, g) / omega**2]

    def _before_step(self) -> None:
        ref = self._reference
        if self._ramp < self._ramp_steps:
            self._ramp += 1
            s = self._ramp / self._ramp_steps
            ref = self._reference = [a + s * (b - a) for a, b in zip(self._from, self._target, strict=True)]
        w = self.world
        states = w.p.getJointStates(w.robot, self._joints, physicsClientId=w.client)
        ki, lim, integral, ff = self.ki, self.INTEGRAL_LIMIT, self._integral, self._feedforward
        motor = [0.0] * 6
        for j in range(6):
            z = integral[j] + ki * (ref[j] - states[j][0])
            z = lim if z > lim else -lim if z < -lim else z
            integral[j] = z
            motor[j] = ref[j] + ff[j] + z
        w.p.setJointMotorControlArray(w.robot, self._joints, w.p.POSITION_CONTROL, targetPositions=motor,
                                      forces=self._forces, positionGains=self._kp, velocityGains=self._kd,
                                      physicsClientId=w.client)


class TwinWorld:
    """One PyBullet world: the arm, the sensor and tool, a scene, and the sim clock's `advance`.

    Built from the options the three drivers registered (see `world_for`). ``context.settings`` gives the
    tool frames (``tool.flange_to_sensor``, ``tool.flange_to_tool``) and the scene (``twin``).
    """

    def __init__(self, sensor: TwinSensorOptions, arm: TwinArmOptions, context: DriverContext) -> None:
        self.p = _pybullet()
        self.sensor_options = sensor
        self.arm_options = arm
        tool = context.settings.get("tool", {}) or {}
        self.E = _frame(tool.get("flange_to_tool", {"xyz": (0.0, 0.0, 0.1624)}))
        self.flange_to_sensor = _frame(tool.get("flange_to_sensor"))
        cx, cy, cz = (float(v) for v in sensor.tool_com)
        self.tool_body = puma_urdf.ToolBody.plate(sensor.tool_mass, (cx, cy, cz), float(np.linalg.norm(self.E[:3, 3])))
        self.pre_step: list[Callable[[], None]] = []  # called before every physics step (servo ramps)
        self.post_step: list[Callable[[], None]] = []  # called after every physics step (sensor models)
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
        p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, physicsClientId=cid)
        twin = context.settings.get("twin", {}) or {}
        self.fingers: FingerGeometry | None = None
        self._gripper_rest = "closed"
        if twin.get("scene", "block") == "lug":
            gripper = context.shared.get("twin.options.gripper", TwinGripperOptions())
            self._gripper_rest = gripper.rest
            try:
                self.fingers = finger_geometry(self.sensor_options.scene.lug, float(gripper.stroke))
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
            self._fit_fingers()
        p.enableJointForceTorqueSensor(self.robot, puma_urdf.FT_JOINT, True, physicsClientId=cid)
        self.tool_start = spatial.transform(spatial.rot_x(math.pi), np.asarray(self.arm_options.start_xyz))
        self.flange_start = self.tool_start @ spatial.inverse(self.E)
        try:
            self.q_start = puma560.ikine(self.flange_start, self.arm_options.configuration)
        except ValueError as exc:
            raise DriverError(f"twin-arm: configuration {self.arm_options.configuration!r}: {exc}") from exc
        except puma560.KinematicsError as exc:
            raise DriverError(f"twin-arm: start_xyz {tuple(self.arm_options.start_xyz)} m: {exc}") from exc
        for j, q in zip(puma_urdf.ARM_JOINTS, self.q_start, strict=True):
            p.resetJointState(self.robot, j, float(q), 0.0, physicsClientId=cid)
        self.servo = ArmServo(self, self.arm_options, self.q_start)
        self._settle()
        self.scene: Scene = build_scene(self, twin, self.sensor_options.scene)
        if twin.get("start", "approach") == "seated":
            self._start_seated()
        self.wrench = self.read_reaction()
        if context.gui:
            p.resetDebugVisualizerCamera(cameraDistance=1.6, cameraYaw=60.0, cameraPitch=-25.0,
                                         cameraTargetPosition=self.tool_start[:3, 3].tolist(), physicsClientId=cid)

    def _fit_fingers(self) -> None:
        """Fingers where the valve's rest state puts them (open or closed), held there until the gripper driver
        drives them (`drive_fingers`)."""
        p, cid, f = self.p, self.client, self.fingers
        assert f is not None
        start = f.q_open if self._gripper_rest == "open" else f.q_closed  # where the spring-return valve holds them
        for link in puma_urdf.FINGER_LINKS:
            p.resetJointState(self.robot, link, start, 0.0, physicsClientId=cid)
            p.changeDynamics(self.robot, link, lateralFriction=1.0, linearDamping=0.0, angularDamping=0.0,
                             collisionMargin=COLLISION_MARGIN, physicsClientId=cid)
        # Pressed on their stop by the pressurised cylinder until the gripper driver drives them.
        self._fingers_locked: float | None = None
        self._lock_fingers(start)

    def _lock_fingers(self, stop: float) -> None:
        """Hold both jaws on the end stop ``stop`` (half gap, m) by their joint limits, motors off.

        A jaw the cylinder presses on its stop sits there whatever the arm does, as if the stop were rigid, and
        so does a joint whose limits are both the stop. The limit rows are in PyBullet's solver anyway and the
        motors' two rows cost about 3 µs a step, a tenth of a physics step: jaws spend most of a session on a
        stop. The locked joints' constraint forces stay inside the tool, as the motors' do.
        """
        p, cid = self.p, self.client
        for link in puma_urdf.FINGER_LINKS:
            p.setJointMotorControl2(self.robot, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0,
                                    physicsClientId=cid)
            p.changeDynamics(self.robot, link, jointLowerLimit=stop, jointUpperLimit=stop, physicsClientId=cid)
        self._fingers_locked = stop

    def _unlock_fingers(self) -> None:
        """The jaws' joint range back to the whole stroke, for the motors to drive them."""
        f = self.fingers
        assert f is not None
        for link in puma_urdf.FINGER_LINKS:
            self.p.changeDynamics(self.robot, link, jointLowerLimit=f.q_closed, jointUpperLimit=f.q_open,
                                  physicsClientId=self.client)
        self._fingers_locked = None

    @property
    def fingers_locked(self) -> bool:
        """Whether the jaws are held on an end stop by their joint limits (`_lock_fingers`)."""
        return self.fingers is not None and self._fingers_locked is not None

    def finger_half_gaps(self) -> tuple[float, float]:
        """Each finger's measured half gap (m): its inner face's distance from S's Z axis."""
        states = self.p.getJointStates(self.robot, puma_urdf.FINGER_LINKS, physicsClientId=self.client)
        return float(states[0][0]), float(states[1][0])

    #: The rack that synchronises the jaws: each jaw's speed is corrected by this (1/s) times its lead on the other.
    SYNC_GAIN = 200.0
    #: The jaw motors may push up to this many times the cylinder's force: the rack's strength, not the drive's.
    RACK_STRENGTH = 10.0
    #: End-of-stroke cushion (1/s): near an end stop a jaw's speed is at most this times the distance left.
    CUSHION = 50.0
    #: A jaw at rest within this of an end stop (m) is on it (`_lock_fingers`).
    STOP_BAND = 1e-6

    def drive_fingers(self, cylinder: Callable[[float], tuple[float, float]]) -> bool:
        """The cylinder drives the jaws: ``cylinder(opening)`` gives, for the measured opening (m), the speed
        ``velocity`` (m/s of half gap, + opening) the flow allows and the force ``force`` (N per jaw) it stalls at.

        A pneumatic cylinder behind a flow restrictor slows as its load grows and stalls at p·A: the common speed
        is ``velocity`` · (1 − push / ``force``), push being what the jaw motors pushed with in the last step
        along the drive (a jaw on the lug stops and presses with the cylinder's force; a larger load drives it
        back). The jaws of a parallel gripper are synchronised by a rack and pinion, so one that is held back holds
        the other: each jaw's speed is corrected by ``SYNC_GAIN`` times its lead on the other, and the motors may
        push up to ``RACK_STRENGTH`` × ``force`` to keep them together. All of it is done with the jaws' velocity
        motors: PyBullet's gear constraint and TORQUE_CONTROL joint forces both leak into the wrist sensor's joint
        reaction although they are internal to the tool (measured: 0.3 N holding and 10 N on an end stop with the
        gear; the whole applied force with TORQUE_CONTROL, bullet3 #2966's kin), the motors' constraint forces do
        not. End-of-stroke cushions slow a jaw near its stop. Jaws at rest on a stop the cylinder presses them
        on are held there by their joint limits, motors off (`_lock_fingers`), until it stops pressing them on it
        (the valve switched, the supply lost). Returns whether the jaws are at rest and held.
        """
        f = self.fingers
        assert f is not None
        p, cid, robot = self.p, self.client, self.robot
        (qr, vr, _, fr), (ql, vl, _, fl) = p.getJointStates(robot, puma_urdf.FINGER_LINKS, physicsClientId=cid)
        velocity, force = cylinder(f.opening(0.5 * (qr + ql)))
        if self._fingers_locked is not None:
            toward = 1.0 if self._fingers_locked == f.q_open else -1.0
            if force > 1e-6 and velocity * toward > 0.0:
                return True  # still pressed on its stop
            self._unlock_fingers()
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
        p.setJointMotorControlArray(robot, list(puma_urdf.FINGER_LINKS), p.VELOCITY_CONTROL, targetVelocities=targets,
                                    forces=[limit, limit], physicsClientId=cid)
        # At rest: held still (on an end stop, or stalled on a part) by the motors as they are now set.
        held = bool(targets[0] == 0.0 and targets[1] == 0.0 and abs(vr) < 1e-4 and abs(vl) < 1e-4)
        if held and force > 1e-6:
            for stop, toward in ((f.q_open, 1.0), (f.q_closed, -1.0)):
                if velocity * toward > 0.0 and min(toward * (qr - stop), toward * (ql - stop)) > -self.STOP_BAND:
                    self._lock_fingers(stop)  # both jaws pressed on this stop
        return held

    def _start_seated(self) -> None:
        """Start with the fingers closed on the lug at its true seat (``twin.start: seated``, for a release)."""
        seat = getattr(self.scene, "seat", None)
        if seat is None or self.fingers is None:
            raise ConfigError("twin.start=seated needs the lug scene (--set twin.scene=lug)")
        try:
            q = puma560.ikine(seat @ spatial.inverse(self.E), self.arm_options.configuration, self.q_start)
        except puma560.KinematicsError as exc:
            raise DriverError(f"twin: the lug's seat is out of reach: {exc}") from exc
        p, cid = self.p, self.client
        for j, v in zip(puma_urdf.ARM_JOINTS, q, strict=True):
            p.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=cid)
        self._unlock_fingers()
        for link in puma_urdf.FINGER_LINKS:
            p.resetJointState(self.robot, link, self.fingers.q_seat, 0.0, physicsClientId=cid)
            # Held where they are until the gripper driver presses them on the lug.
            p.setJointMotorControl2(self.robot, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=50.0,
                                    physicsClientId=cid)
        self.pre_step.remove(self.servo._before_step)
        self.q_start = q
        self.servo = ArmServo(self, self.arm_options, q)
        self._settle()

    def _settle(self) -> None:
        """Let the servos take up the arm's weight before time 0 (the integral term needs about a second)."""
        for _ in range(round(SETTLE_TIME / TIME_STEP)):
            for hook in self.pre_step:
                hook()
            self.p.stepSimulation(physicsClientId=self.client)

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
        for _ in range(n):
            for hook in self.pre_step:
                hook()
            step(physicsClientId=cid)
            self._steps += 1
            for hook in self.post_step:
                hook()
        self.wrench = self.read_reaction()
        self.seq += 1

    # --- measurements -----------------------------------------------------------------------------------
    def read_reaction(self) -> Array:
        """The wrist wrench now (N, N·m), sensor frame, as the sensor reports it (see the module doc).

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
        return _pose_of(s[4], s[5], self.p)

    def tool_velocity(self) -> tuple[Array, Array]:
        """The tool link frame's linear (m/s) and angular (rad/s) velocity, base frame."""
        s = self.p.getLinkState(self.robot, puma_urdf.TOOL_LINK, computeLinkVelocity=1, computeForwardKinematics=True,
                                physicsClientId=self.client)
        return np.asarray(s[6], dtype=float), np.asarray(s[7], dtype=float)

    def tool_rotation_and_velocity(self) -> tuple[Array, Array]:
        """The tool link frame's rotation (3x3) and linear velocity (m/s), base frame, from one link query."""
        s = self.p.getLinkState(self.robot, puma_urdf.TOOL_LINK, computeLinkVelocity=1, computeForwardKinematics=True,
                                physicsClientId=self.client)
        R = np.reshape(self.p.getMatrixFromQuaternion(s[5]), (3, 3))
        return R, np.asarray(s[6], dtype=float)

    def tool_contact_force(self) -> Array:
        """Sum of the contact forces the scene exerts on the tool (N, base frame), normal and friction."""
        total = np.zeros(3)
        for c in self.p.getContactPoints(bodyA=self.robot, linkIndexA=puma_urdf.TOOL_LINK,
                                         physicsClientId=self.client):
            # contactNormalOnB points from B to A: the force on A (the tool) is along it.
            total += c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        return total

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
        world = TwinWorld(sensor, arm, context)
        context.shared["twin.world"] = world
    context.simulation = world
    return world
