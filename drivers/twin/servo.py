"""The twin arm's six joint position servos (`ArmServo`), run before every physics step by the world.

The servo acts on a robot already loaded in a PyBullet client (``p``, ``client``, ``robot``): the PUMA 560 of
`puma_urdf`, its joints `puma_urdf.ARM_JOINTS`, whose rotor inertias (`puma_urdf.ARMATURE`) and torque limits
(`puma_urdf.TORQUE_LIMITS`) it uses.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.twin import puma_urdf
from drivers.twin.options import TwinArmOptions
from drivers.twin.physics import TIME_STEP

Array = NDArray[np.float64]
#: PyBullet's position motors hold a static load with about 0.9 times the deflection M⁻¹τ/ω² predicts (measured
#: on every joint at the start pose), so the gravity feed-forward is scaled to match.
FF_SCALE = 0.9


class ArmServo:
    """The six joint position servos: PyBullet ``POSITION_CONTROL`` (the PD part), gravity feed-forward and a
    slow integral term, with the PUMA's torque limits. The world calls `before_step` before every physics step;
    ``held`` gives the positions of the robot's further joints (the lug scene's fingers) where M(q) and g(q) are
    evaluated.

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
    #: The integral term is updated every this many physics steps (250 Hz), from the error then, when its gain
    #: per update ω_i·Δt stays under `INTEGRAL_STEP_GAIN` (the default 0.2 Hz gives 0.005); a faster integral is
    #: updated every step. (Every 8 or 16 steps the updates' steps in the motor targets shake the arm enough to
    #: show: a static wrist torque off by 1.5-2 % of the tool's weight torque, against 0.8 % here.)
    INTEGRAL_STEPS = 4
    INTEGRAL_STEP_GAIN = 0.02
    #: While commands stream in, the integral is updated at each command instead (when `INTEGRAL_STEPS` have passed
    #: since its last update), from the error then, and its change is ramped in over the command's period with the
    #: reference, so the motor targets take no step; a period whose update would be more than this gain (ω_i·T) is
    #: left to the per-step updates. The default 0.2 Hz gives 0.035 a 28 ms tick.
    INTEGRAL_TICK_GAIN = 0.1
    #: The ramped reference is set on the motors every this many physics steps (250 Hz), to the mean of the
    #: per-step references over those steps: it follows the ramp with no lag and a ripple of ± 1.5 steps' travel
    #: (75 µm at the tool at limits.max_speed, 50 mm/s; 9 µm on twin_speed's circle), at 4 times the servos' 60 Hz
    #: cap, whose response takes it down to a few µm. Measured against every 2 steps: the same tracking of
    #: twin_speed's circle (a mean lag of 0.083 mm), the same static wrist readings (0.3 % of the tool's weight
    #: torque), 0.4 µs a physics step less. Once the ramp has ended, the motors hold the target.
    RAMP_BLOCK = 4
    #: A ramp of the integral alone (the target held, as while a streamed pose holds still) is set on the motors
    #: every this many steps, twice in a 28 ms period: its change over a period is at most
    #: `INTEGRAL_TICK_GAIN` of the error then (a few µrad), far under what shook the arm (see `INTEGRAL_STEPS`).
    HOLD_BLOCK = 14
    #: M(q) and g(q), for the gains and the feed-forward, are evaluated again when a command's joints (or the
    #: fingers' positions, m) are this far from where they last were. g(q) is a sum of sines and cosines of the
    #: joints, so over 0.005 rad the feed-forward moves by at most 0.5 % of its largest value (0.002° of joint 2's
    #: 0.4° sag), which the integral takes up; an evaluation costs about a quarter of a millisecond.
    RETUNE = 0.005

    def __init__(self, p: Any, client: int, robot: int, options: TwinArmOptions, q0: Array,
                 held: Callable[[], tuple[float, ...]] | None = None) -> None:
        self.p, self.client, self.robot = p, client, robot
        self.held = held
        self.omega = 2.0 * math.pi * options.servo_frequency
        self.zeta = options.servo_damping
        self.ki = 2.0 * math.pi * options.servo_integral_frequency * TIME_STEP  # per step
        self._integral_steps = self.INTEGRAL_STEPS if self.ki * self.INTEGRAL_STEPS <= self.INTEGRAL_STEP_GAIN else 1
        self.interpolate = options.interpolate
        # The per-step work is on plain lists of six floats: numpy's per-call overhead would dominate it.
        self._target = [float(v) for v in q0]  # the last commanded joint vector (rad)
        self._reference = list(self._target)  # where the ramp under way ends, or stood when it was cut short (rad)
        self._from = list(self._target)
        self._span = [0.0] * 6
        self._integral = [0.0] * 6  # the integral term (rad); while a ramp runs, its value at the ramp's start
        self._zspan = [0.0] * 6  # its change over the ramp under way (rad)
        self._motor_z = list(self._integral)  # the integral on the motors
        self._ramp = 0  # physics steps taken since the last command
        self._ramp_steps = 1
        self._block = 0  # steps left of the current block of the ramp (`RAMP_BLOCK`)
        self._block_steps = self.RAMP_BLOCK
        self._tick = False  # the integral updated at each command (`command`)
        self._due_after = self._integral_steps  # steps since its last update after which it is updated per step
        self._motor_ref = list(self._target)  # the reference on the motors
        self._joints = list(puma_urdf.ARM_JOINTS)
        self._forces = list(puma_urdf.TORQUE_LIMITS)
        self._kp = [0.0] * 6
        self._kd = [0.0] * 6
        self._feedforward = [0.0] * 6
        self._tuned: list[float] | None = None  # the joints (and fingers) M and g were last evaluated at
        self._count = 0  # physics steps since the integral's last update
        self._tune(self._target)

    @property
    def target(self) -> Array:
        """The last commanded joint vector (rad)."""
        return np.array(self._target)

    def command(self, q: Array, steps: int) -> None:
        """Move to joint vector ``q`` (rad) over the next ``steps`` physics steps (ramped, or at once)."""
        z = self._integral
        dz = self._zspan
        ahead = [z[j] + dz[j] for j in range(6)]  # where the integral's ramp under way goes
        if self._ramp < self._ramp_steps:  # from where the ramp under way is now
            s = self._ramp / self._ramp_steps
            a, span = self._from, self._span
            self._reference = [a[j] + s * span[j] for j in range(6)]
            z = self._integral = [z[j] + s * dz[j] for j in range(6)]
        else:
            z = self._integral = ahead
        ramp_steps = max(1, steps) if self.interpolate else 1
        # The integral at each command while its gain over a period is small (else at every INTEGRAL_STEPS steps,
        # ramps or not), from the error now, ramped in over the period from where it is, the part of the last
        # update not yet ramped in kept.
        self._tick = self.ki * ramp_steps <= self.INTEGRAL_TICK_GAIN
        # per step: every INTEGRAL_STEPS, or with the updates at the commands, once a ramp and INTEGRAL_STEPS more
        # have passed without one
        self._due_after = self._integral_steps + (ramp_steps if self._tick else 0)
        znew = ahead
        if self._tick and self._count >= self._integral_steps:
            states = self.p.getJointStates(self.robot, self._joints, physicsClientId=self.client)
            ki, lim, ref = self.ki * self._count, self.INTEGRAL_LIMIT, self._reference
            znew = []
            for j in range(6):
                v = ahead[j] + ki * (ref[j] - states[j][0])
                znew.append(lim if v > lim else -lim if v < -lim else v)
            self._count = 0
        self._zspan = [b - a for a, b in zip(z, znew, strict=True)]
        self._from = list(self._reference)
        self._target = [float(v) for v in q]
        self._span = [b - a for a, b in zip(self._from, self._target, strict=True)]
        self._ramp = 0
        self._block = 0
        self._ramp_steps = ramp_steps
        # a ramp of the integral alone (the target held) is set on the motors every HOLD_BLOCK steps
        self._block_steps = self.HOLD_BLOCK if self._target == self._from else self.RAMP_BLOCK
        if self._target == self._from and znew == z:
            self._ramp = self._ramp_steps  # held where it is: nothing to ramp
            if self._motor_ref == self._target:
                self._motor_ref = self._target
        else:
            self._reference = list(self._target)  # where the ramp ends
        self._tune(self._target)

    def _tune(self, q: list[float]) -> None:
        """Gains and gravity feed-forward for the pose ``q`` (rad), from M(q) and g(q); kept while the pose stays
        within `RETUNE` of the last one evaluated."""
        p, cid, robot = self.p, self.client, self.robot
        if self.held is not None:  # more degrees of freedom (the fingers), held where they are
            q = list(q) + list(self.held())
        last = self._tuned
        if (last is not None and len(last) == len(q)
                and max(abs(a - b) for a, b in zip(q, last, strict=True)) < self.RETUNE):
            return
        self._tuned = list(q)
        zero = [0.0] * len(q)
        M = np.asarray(p.calculateMassMatrix(robot, q, physicsClientId=cid), dtype=float)[:6, :6]
        g = np.asarray(p.calculateInverseDynamics(robot, q, zero, zero, physicsClientId=cid), dtype=float)[:6]
        diag = np.diag(M)
        omega = np.minimum(self.omega * np.sqrt(1.0 + np.asarray(puma_urdf.ARMATURE) / diag), self.OMEGA_MAX)
        self._kp = [float(v) for v in (omega * TIME_STEP) ** 2]
        self._kd = [float(v) for v in 2.0 * self.zeta * omega * TIME_STEP]
        self._feedforward = [float(v) for v in FF_SCALE * np.linalg.solve(M, g) / omega**2]

    def before_step(self) -> None:
        """The servos' work before a physics step (the world's ``pre_step`` hook): the ramp's reference every block,
        the integral every `INTEGRAL_STEPS`; the motors' targets are set again when either changed."""
        self._count += 1
        ramp, steps = self._ramp, self._ramp_steps
        if ramp >= steps and self._motor_ref is self._target and self._count < self._due_after:
            return  # held, between the integral's updates: the motors keep their targets
        moved = False
        ramping = ramp < steps
        if ramping:
            self._ramp = ramp = ramp + 1
            if self._block > 0:
                self._block -= 1
            else:  # a new block of up to RAMP_BLOCK (HOLD_BLOCK) steps: the mean of its steps' references, integrals
                n = min(self._block_steps, steps - ramp + 1)
                self._block = n - 1
                a, span, z, dz = self._from, self._span, self._integral, self._zspan
                s = 1.0 if n == 1 and ramp == steps else (ramp + 0.5 * (n - 1)) / steps
                if s == 1.0:  # a block of the last step alone: the target itself
                    self._motor_ref = list(self._target)
                    self._motor_z = [z[j] + dz[j] for j in range(6)]
                else:
                    self._motor_ref = [a[0] + s * span[0], a[1] + s * span[1], a[2] + s * span[2],
                                       a[3] + s * span[3], a[4] + s * span[4], a[5] + s * span[5]]
                    self._motor_z = [z[0] + s * dz[0], z[1] + s * dz[1], z[2] + s * dz[2],
                                     z[3] + s * dz[3], z[4] + s * dz[4], z[5] + s * dz[5]]
                moved = True
            if ramp == steps:  # the ramp's end: the integral where it ramped to
                z, dz = self._integral, self._zspan
                self._integral = [z[j] + dz[j] for j in range(6)]
                self._zspan = [0.0] * 6
        elif self._motor_ref is not self._target:  # the ramp's last block ended: the target itself
            self._motor_ref = self._target
            self._motor_z = list(self._integral)
            moved = True
        ref = self._motor_ref
        p = self.p
        # The integral per step: every INTEGRAL_STEPS when it is not updated at the commands, else once commands
        # have stopped coming (a ramp's length and INTEGRAL_STEPS more without one), catching up the steps since.
        if self._count >= self._due_after and (not ramping or not self._tick):
            integral = self._integral = [self._integral[j] + self._zspan[j] for j in range(6)]
            self._zspan = [0.0] * 6
            states = p.getJointStates(self.robot, self._joints, physicsClientId=self.client)
            ki, lim = self.ki * self._count, self.INTEGRAL_LIMIT
            if ramping:  # the error against this step's reference
                s = ramp / steps
                a, span = self._from, self._span
                exact = [a[j] + s * span[j] for j in range(6)]
            else:
                exact = self._target
            for j in range(6):
                z = integral[j] + ki * (exact[j] - states[j][0])
                integral[j] = lim if z > lim else -lim if z < -lim else z
            self._count = 0
            self._motor_z = list(integral)
            if not ramping:
                self._tick = False  # commands have stopped: every INTEGRAL_STEPS from now on
                self._due_after = self._integral_steps
        elif not moved:
            return  # the motors keep their targets
        ff, iz = self._feedforward, self._motor_z
        motor = [ref[0] + ff[0] + iz[0], ref[1] + ff[1] + iz[1], ref[2] + ff[2] + iz[2],
                 ref[3] + ff[3] + iz[3], ref[4] + ff[4] + iz[4], ref[5] + ff[5] + iz[5]]
        p.setJointMotorControlArray(self.robot, self._joints, p.POSITION_CONTROL, targetPositions=motor,
                                    forces=self._forces, positionGains=self._kp, velocityGains=self._kd,
                                    physicsClientId=self.client)
