"""The option schemas of ``twin-ft`` (the sensor, the tool it carries and the scene) and ``twin-arm`` (the start
and the servos), validated from the profile's ``drivers.<role>.options``. ``twin-gripper``'s are with its model
(`gripper.TwinGripperOptions`).

The scene is the sensor driver's: what the tool meets is what the sensor feels. ``scene.name`` picks it (``lug``,
``pin``, ``block``); ``scene.error`` is the fixture's pose error (dx, dy, dz with a length unit, rx, ry, rz with
an angle unit; SI when plain), or, with ``scene.seed``, an error drawn uniformly within ± ``error_fraction`` ×
``error_bounds`` per axis (`physics.draw_pose_error`); the bounds default to thesis Table 3.1.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.twin.lug import LugOptions
from drivers.twin.physics import AXES, draw_pose_error
from drivers.twin.puma_urdf import PLATE_SIZE
from drivers.twin.sensor_model import AtiSensorOptions, ModelName, TestbedSensorOptions
from ftgrasp.quantities import Frequency, Length, Mass, Number, PoseError, Stiffness

INCH = 0.0254  # m
SceneName = Literal["lug", "pin", "block"]
SCENES: tuple[SceneName, ...] = ("lug", "pin", "block")
#: The largest fixture rotation the twin stages (rad): the tool turns as far to level on it, and ± 20° about any
#: axis stays clear of the PUMA's singularities from the default start (`TwinArmOptions`); Table 3.1's largest
#: bound, rx 11.1°, is 0.56 of it.
MAX_TILT = math.radians(20.0)


def table_3_1() -> PoseError:
    """Thesis Table 3.1, in the thesis's units: the largest single-axis error the finger/lug design tolerates."""
    return PoseError(dx=0.37 * INCH, dy=0.34 * INCH, dz=0.25 * INCH,
                     rx=math.radians(11.1), ry=math.radians(6.3), rz=math.radians(8.6))


class SceneOptions(BaseModel):
    """The scene (``drivers.ft.options.scene``): which one, where its fixture really is, its physical parameters.

    Contacts: PyBullet models a contact with ``contactStiffness``/``contactDamping`` as a spring-damper *per
    contact point*, so a flat face resting on the block, which PyBullet touches at four points, is four springs in
    parallel: ``stiffness`` is that of a flat face contact (the levelled tool on the block), each point gets a
    quarter. Friction is the product of both bodies' coefficients in Bullet; the tool's is 1, so ``friction`` is
    the coefficient of the pair.
    """

    model_config = ConfigDict(extra="forbid")

    name: SceneName = Field("lug", description="what the tool meets: lug (with the fingers), pin, block")
    error: PoseError = Field(default_factory=PoseError, description="the fixture's pose error (unless seed)")
    error_bounds: PoseError = Field(default_factory=table_3_1,
                                    description="Table 3.1 tolerances; a seeded error is drawn within")
    error_fraction: Number = Field(0.5, ge=0.0, le=3.0,
                                   description="a seeded error is uniform within ± this × error_bounds")
    seed: int | None = Field(None, ge=0, lt=2**32, description="draw the pose error at random (instead of error)")
    pin_position: tuple[Length, Length] = Field((0.0, 0.0), description="pin scene: the tip's x, y in S at start")

    # 50 mm: the thesis's approach point above the part (§5.2), the strategy's default approach_height, so that
    # the budget approach, which moves fast short of that distance less its tolerance, meets these scenes slowly.
    clearance: Length = Field(0.050, gt=0.0, le=0.3,
                              description="fixture top below the tool's bottom face at the start (the arm's "
                                          "300 mm approach reaches it); strategy.approach_height says where the "
                                          "approach expects it")
    block_size: tuple[Length, Length, Length] = Field((0.300, 0.300, 0.100), description="block x, y, z size")
    stiffness: Stiffness = Field(
        2.0e5, gt=0.0,
        description="flat-face contact stiffness: a steel block on a PUMA wrist and plate tool, 200 N/mm")
    damping: float = Field(2.0e3, ge=0.0, description="flat-face contact damping (N·s/m)")
    friction: Number = Field(0.4, ge=0.0, le=2.0,
                             description="friction coefficient of tool on fixture (dry steel; clean metals "
                                         "stay under 2)")
    pin_radius: Length = Field(0.003, gt=0.0, description="pin scene: radius of the pin's shank")
    pin_tip_radius: Length = Field(0.001, gt=0.0, description="pin scene: radius of the ball at the tapered tip")
    pin_length: Length = Field(0.030, gt=0.0, description="pin scene: how far the tip stands above the block")
    pin_block_size: tuple[Length, Length, Length] = Field((0.080, 0.080, 0.050),
                                                          description="pin scene: the block the pin stands in")
    pin_stiffness: Stiffness = Field(
        2.0e5, gt=0.0, description="pin scene: stiffness of the point contact (pin, block and plate), 200 N/mm")
    pin_damping: float = Field(2.0e3, ge=0.0, description="pin scene: contact damping (N·s/m)")
    lug: LugOptions = Field(default_factory=LugOptions, description="lug scene: the lug's and fingers' dimensions")
    # Off: the lug is static, fixed to the ORU, as in every grasp. On: a dynamic body, its weight cancelled, that
    # only the fingers hold: what a bench needs to load the grasped part itself (`scenes.LugScene`).
    free_part: bool = Field(False, description="lug scene: the lug a free body held only by the fingers "
                                               "(weight cancelled), not fixed to the ORU")
    # A steel block of the lug's 114 x 90 x 50 mm outline: 5.13e-4 m3 x 7850 kg/m3 = 4.0 kg.
    part_mass: Mass = Field(4.0, gt=0.0, le=50.0, description="lug scene, free_part: the lug's mass")
    # An ideal guide for the free lug: a frictionless joint to the world that leaves it one degree of freedom, the
    # translation along L's Z or Y or the turn about L's Z: the planar problem of a part squeezed between two
    # fingers, without a free block's tipping, which a lug on its ORU does not have.
    guide: Literal["dz", "dy", "rz"] | None = Field(
        None, description="lug scene, free_part: hold the lug on a frictionless slide along L's Z (dz) or Y (dy), "
                          "or a pivot about L's Z (rz)")
    # Under Bullet's default friction law, its cone (`friction_model`), a contact under a steady tangential load
    # below its friction limit creeps (measured: a guided free lug squeezed on 45° flanks at 1.05-1.5 x the friction
    # that should hold it crept into the seat over 3-13 s). Anchored contacts creep far less, but do not stop: at
    # 1.25 x, ridges held 4.2 mm along their flanks crept to 1.8 mm in 30 s, and a lug turned 4° let go after 2.4 s.
    friction_anchors: bool = Field(False, description="lug scene: anchor the lug's contacts (PyBullet's "
                                                      "frictionAnchor): a contact below its friction limit creeps "
                                                      "far less")
    # Bullet's default friction is its implicit cone: |f_t| <= mu N over the contact's two tangent axes together.
    # Solved at its 50 iterations a step, a contact held under a steady tangential load below that limit creeps
    # (above). The pyramid bounds each tangent axis apart, |f_1|, |f_2| <= mu N: the linearised Coulomb law, up to
    # sqrt 2 x mu across both axes and exact along one of them (Bullet picks them from the normal: for a flank
    # whose normal has no component along the flank's length, one runs down its slope). It creeps far less: the
    # lug turned 4° above, anchored, was 4.27° off when the fingers stopped and 4.15° off 30 s later (opening
    # 56.90 and 56.65 mm). Bullet solves no spinning friction under the pyramid (the twin sets none).
    # The twin keeps the cone, what its grasps are measured with.
    friction_model: Literal["cone", "pyramid"] = Field(
        "cone", description="PyBullet's friction law for every contact: its implicit cone (the default), or the "
                            "pyramid, each tangent axis bounded by mu N apart, under which a loaded contact "
                            "creeps far less")

    @model_validator(mode="after")
    def _plausible(self) -> SceneOptions:
        """A scene the twin can stage: one source of the pose error, a fixture below the tool at the start, a
        tilt the arm can follow, a pin under the plate."""
        if self.guide is not None and not (self.free_part and self.name == "lug"):
            raise ValueError(f"guide: {self.guide} holds a free lug on its guide: it needs scene.name lug and "
                             "scene.free_part true")
        if self.friction_anchors and self.name != "lug":
            raise ValueError("friction_anchors: the lug scene's option; this scene is " + repr(self.name))
        for key in ("block_size", "pin_block_size"):
            size = getattr(self, key)
            if not all(0.0 < v <= 2.0 for v in size):
                raise ValueError(f"{key} ({', '.join(f'{v * 1e3:g}' for v in size)} mm): each side above 0 and at "
                                 "most 2 m, what the PUMA's table holds")
        error = self.error.model_dump()
        if self.seed is not None and any(v != 0.0 for v in error.values()):
            given = ", ".join(f"{k}" for k, v in error.items() if v != 0.0)
            raise ValueError(f"seed draws the whole pose error; drop error ({given}) or seed")
        gap = self.lug.approach_height if self.name == "lug" else self.clearance
        if error["dz"] >= gap:
            raise ValueError(f"error.dz {error['dz'] * 1e3:g} mm raises the fixture to or above the tool's face at "
                             f"the start ({gap * 1e3:g} mm below it): the tool would start inside it")
        for axis in ("rx", "ry", "rz"):
            if abs(error[axis]) > MAX_TILT:
                raise ValueError(f"error.{axis} {math.degrees(error[axis]):g} deg is beyond ± "
                                 f"{math.degrees(MAX_TILT):g} deg, the tilts the twin arm's start keeps clear of "
                                 "its singularities")
        x, y = self.pin_position
        reach_x, reach_y = 0.5 * PLATE_SIZE[0] - self.pin_tip_radius, 0.5 * PLATE_SIZE[1] - self.pin_tip_radius
        if self.name == "pin" and not (abs(x) <= reach_x and abs(y) <= reach_y):
            raise ValueError(f"pin_position ({x * 1e3:g} mm, {y * 1e3:g} mm) is not under the plate's face: within "
                             f"± {reach_x * 1e3:g} mm in x and ± {reach_y * 1e3:g} mm in y of S")
        return self

    def pose_error(self) -> dict[str, float]:
        """The fixture's pose error: drawn from ``seed`` when set, else ``error``."""
        if self.seed is not None:
            return draw_pose_error(self.seed, self.error_bounds.model_dump(), float(self.error_fraction))
        error = self.error.model_dump()
        return {k: float(error[k]) for k in AXES}


class TwinSensorOptions(BaseModel):
    """Options of ``twin-ft``: the sensor model, the tool the sensor carries and the scene.

    ``tool_com`` is in the sensor frame, as ``payload.com`` is. ``model`` is what the sensor reports:
    ``testbed`` the LORD sensor of the testbed (`drivers.twin.sensor_model`: 104/83 Hz internal rate,
    window filter, delivery latency, speed-dependent noise, 1 FTU counts; its parameters in ``testbed``),
    ``ati`` a fast ATI-class sensor (`drivers.twin.sensor_model.AtiSensorModel`: an Ethernet Axia80 at 7912 Hz
    inside, 288 us RDT latency, white noise from ATI's figures, 1e-6 counts, an optional firmware low-pass; its
    parameters in ``ati``), ``ideal`` the true wrench at the end of each control period (the physics tests use
    it). ``seed`` seeds the noise (else ``scene.seed``, else 0).
    """

    model_config = ConfigDict(extra="forbid")

    model: ModelName = Field("testbed", description="sensor model: testbed (the LORD sensor), ati (a fast "
                                                    "ATI-class sensor) or ideal")
    testbed: TestbedSensorOptions = Field(default_factory=TestbedSensorOptions)
    ati: AtiSensorOptions = Field(default_factory=AtiSensorOptions)
    seed: int | None = Field(None, ge=0, lt=2**32,
                             description="noise seed of the testbed and ati models (default: scene.seed, else 0)")

    # At most the PUMA 560's rated payload, 2.5 kg (datasheet).
    tool_mass: Mass = Field(1.0, ge=0.0, le=2.5,
                            description="mass below the gauges: plate, stem and the sensor's tool side")
    tool_com: tuple[Length, Length, Length] = Field((0.0, 0.0, 0.09), description="tool COM, sensor frame")
    scene: SceneOptions = Field(default_factory=SceneOptions)

    @property
    def noise_seed(self) -> int:
        """The sensor models' noise seed: ``seed``, else ``scene.seed``, else 0."""
        seed = self.seed if self.seed is not None else self.scene.seed
        return 0 if seed is None else int(seed)


class TwinArmOptions(BaseModel):
    """Options of ``twin-arm``: the start pose and the joint servos.

    The default start puts S 0.70 m in front of the base at 0.30 m height, tool pointing straight down, in the
    right-arm / elbow-up / no-flip configuration: q ≈ (12, 17, −156, 0, −42, −168)°. There the wrist is 42°
    from its singularity (q5 = 0) and the elbow 68° from stretched, so ±30° tilts about the tool's X axis and
    ±20° about any axis stay clear of both (at (0.55, 0, 0.25) q5 is only −20°). ``start: seated`` (the lug
    scene only) starts instead with the tool at the lug's true seat and the fingers closed on it: what a release
    needs.

    With the default servos (see `servo.ArmServo`) a 5 mm step of the setpoint is 31 % done after one 28 ms tick,
    82 % after two and 98 % after three (90 % at 65 ms), with 2 % overshoot; a ramp is followed without lag
    once the integral has caught up. Before the integral acts the tool yields about 30 N/mm (with as much
    sideways as along a vertical push: the joint-space compliance is not isotropic) and 1000 N·m/rad in twist.
    """

    model_config = ConfigDict(extra="forbid")

    start: Literal["approach", "seated"] = Field(
        "approach", description="where the arm starts: the approach point, or (lug) seated with the fingers closed")
    start_xyz: tuple[Length, Length, Length] = Field((0.70, 0.0, 0.30),
                                                     description="tool frame S at start, base frame")
    configuration: str = Field("run", description="IK configuration kept throughout: [l|r][u|d][f|n]")
    # Servos: above 0 (a servo with no bandwidth or damping holds nothing); below 100 Hz, which the 1 kHz physics
    # step still resolves by ten steps a period.
    servo_frequency: Frequency = Field(9.0, gt=0.0, le=100.0,
                                       description="natural frequency of each joint's position servo")
    servo_damping: Number = Field(1.0, gt=0.0, le=10.0, description="damping ratio of the position servos")
    servo_integral_frequency: Frequency = Field(0.2, ge=0.0, le=100.0,
                                                description="integral action on the residual error")
    interpolate: bool = Field(True, description="ramp joint targets over each period (the controller's "
                                                "1 kHz interpolation of 28 ms setpoints) instead of a step")
