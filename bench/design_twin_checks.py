"""The design file's closure and slip verdicts (`ftgrasp.design`) against the twin, each as an experiment.

**Closure.** The session starts seated on the lug (``drivers.arm.options.start: seated``) with the lug a free body
that only the fingers hold (``drivers.ft.options.scene.free_part``: `part_mass`, weight cancelled at each step).
The design's grasp is two rigid fingers pressed together with the cylinder's force, free only in their common
closing travel, on rigid flanks with Coulomb friction. The twin is made to match it where its grasp model does not:
- the jaws are pressed with the cylinder's force itself (`press_with_cylinder`): the twin's velocity-driven jaws
  press with what PyBullet's iterative solver reaches, 62-64 N against the cylinder's 157 N, yet resist opening up
  to the full 157 N, which no single closing force describes;
- the contacts are anchored (``scene.friction_anchors``), their friction the linearised Coulomb law
  (``scene.friction_model: pyramid``, `FRICTION_MODEL`; see Slip: Bullet's default cone lets a held contact creep), and
  as stiff as `CLOSURE_STIFFNESS`, the finger plate's own (the twin's 200 N/mm is the arm's and wrist's compliance
  in series with the contact: with it and the twin's own jaws, the loads that must hold moved the lug up to 3.4 mm
  or 3.1°).
After `SETTLE` s an external force or torque along one axis of the lug frame L is applied to the part, ramped over
`RAMP` s and held for `HOLD` s (1.5 s of sim in all): forces at the seated contacts' centroid (the point
`ftgrasp.design.resisted` takes torques about), torques as pure couples, both turning with the part. The same
wrench, opposite, is applied to the palm (the tool link) at the same point, so the grasp carries the load and the
arm none: the arm's position servos hold the tool still, as the design's "fingers rigid but for their common closing
travel" assumes, instead of yielding (about 30 N/mm) or saturating (the PUMA's wrist joints are limited to 20-24
N·m, 100 N on the part 0.2 m below the wrist). Each axis and sign is loaded at `FRACTIONS` of the computed resisted
value (0.8: the grasp must hold; 1.5: it must not), and apart at `NEAR_LIMIT` (0.9-1.1:
``closure_cases_near_limit``). The part *holds* when, at the end, it has moved by less than `BOUND_MM` and
`BOUND_DEG` relative to the tool from where the clamp had settled it: the grasp's own seated criterion
(``bench/twin_tolerance.py``'s 0.5 mm and 0.5°): a part moved further no longer counts as seated. A force pushing
the lug towards the palm (`ftgrasp.design.feet_stop`: +Fz) is held by the flanks up to the resisted value; past it
the lug rises by the 0.5 mm seat gap onto the feet (feature C), which hold it: that case agrees when the part rose
at least half the seat gap, no more than the gap plus the bound, and came to rest. Each case also gives a second
reading, ``slipped_at_full_load`` and ``agree_by_creep``: the part slipped when it kept moving while the full load
was held (``creep_mm``/``_deg`` at least the bound, or not at rest at the end, under `REST_MM_S`: ``arrested``); a
part that slid during the ramp and stopped on something else reads as held there. Each case reports the squeeze the
fingers really exerted before the load (the mean of the two fingers' contact forces along their closing direction
over the last 0.2 s of the settle). The cases are run again with the twin's gripper and contacts as every grasp has
them (``closure_cases_motor_jaws``, ``jaws="motors"``), the reading that shows why the experiment needs the above.

**Slip.** The two-finger condition is the mechanics of a part squeezed between two fingers: whether the squeeze
slides it along the flanks into the seat, or friction holds it where it first touched. For the groove pair (A, dz)
and the cutout pairs (B, dy and rz) the lug is a free body (weight cancelled, as for closure) put off its nominal
pose so that both wedges land on their upper flanks (dz = `SLIP_OFFSETS`), both ridges on their +y flanks (dy) or
on opposite flanks (rz). It sits on an ideal guide that leaves it the one degree of freedom the pair would move it
in (``scene.guide``: a frictionless slide along L's Z or Y, or a pivot about L's Z, a joint of its multibody): the
planar problem the condition is stated for, without the free block's tipping about the other axes, which a lug
on its satellite does not have. Its contacts are anchored (``scene.friction_anchors``) and their friction is the
pyramid (``scene.friction_model``, `FRICTION_MODEL`): each of the contact's two tangent axes bounded by μN apart, the
linearised Coulomb law, exact along either axis (Bullet picks them from the normal; on these flanks one runs down
the slope the part slides along). Bullet's default is its implicit cone, and under it a contact held below its
friction limit creeps: unanchored, the guided part crept into the seat over 3-13 s at 1.05-1.5 × the friction
that holds it, against about 1 s for a slide; anchored, the ridges held 4.2 mm along their flanks at 1.25 and
1.5 × crept to 1.8-2.0 mm in 30 s, and the lug turned 4° at 1.25 × let go after 2.4 s. With 200 solver
iterations that lug let go after 16 s; with 500 and no early exit the fingers' opening closed from 55.6 to
53.1 mm in the 30 s and it ended 2.9° off, still out of the window; the friction ERP (0 or 0.8) and split
impulses did not change it. Under the pyramid it creeps far less (4.27° off at the stop, 4.15° 30 s later).
The experiments with the twin as its grasps have it (``jaws="motors"``, ``mode="arm"``) keep the cone; each case
says which law it ran under (``friction_model``). The friction of the lug's
faces is set to μ (the fingers' is 1: Bullet multiplies them, so μ is the pair's) at `SLIP_FACTORS` × the computed
flip: below 1 the design says the part slides into the seat,
above it jams. The arm holds the open fingers at the pre-grasp pose (where they would be seated on a lug at its
nominal pose) and the gripper closes (`wait_gripper`, for up to `CLOSE_S` s); then the gripper and the arm are held
`OBSERVE_S` s more, for a part held by friction must stay held. The part is *drawn into the seat* when the fingers
end with the opening in ``strategy.opening_window`` (47-50 mm around the seated 48.5 mm; a wedge held on a flank
3 mm off the groove's centre line leaves about 6 mm more). Each case also reports the part's remaining error from
its seat (``seat_mm``, ``seat_deg``), the opening and the error when the fingers stopped (``*_at_stop``) and when
the opening was first in the window (``drawn_after_s``, from the stop). A case whose μ is above the twin's friction
limit (`MU_LIMIT`), or whose fingers were still moving after `CLOSE_S`, has no verdict (``agree`` None; counted in
``slip_undecided``). The same is run at `NEAR_FLIP` × the flip (``slip_cases_near_flip``, counted apart): how
closely the twin resolves the flip.

The same pairs are also run the way a grasp meets them (``slip_cases_arm``): the lug static, the grasp's inward
step closing the fingers with its direct force feedback on all six axes (thesis 5.4; ``motions.grasp``), the arm
giving way to the wrench it feels, so the *tool* follows the flanks (``mode="arm"``). The grasp's Z tracking
(``motions.grasp.follow``, 1 in the profile) is off for those: it moves the arm along Z by the fingers' travel
whenever the Z force passes ``engage_force``, a kinematic feed-forward that drags the wedges down flanks friction
would hold them on; they are run again with it on (``slip_cases_z_tracking``), as a grasp runs. That reading tests
the controller as much as the contact: the arm's turn about Z stops about 1° short whatever μ (measured on the
shipped design: 1.04° left at 0.8 × the flip, 1.19° at 1.25 ×), so the turned pair's opening ends 0.5-1.5 mm
above the window on either side of the flip. Its disagreements are counted apart (``slip_disagreements_arm``).
The sensor is the ideal model in both experiments (the true wrench, no noise).

    python bench/design_twin_checks.py [--design designs/twin-lug.yaml] [--only closure|slip] [--axes Fx,Tz]

Prints a table (stderr) and one JSON object (stdout): ``closure_cases``, ``slip_cases``, ``closure_disagreements``,
``slip_disagreements``, and the second readings and runs above with their disagreement counts.

Measured on the shipped design (about 8 min): closure, 0 disagreements in 24: every load of 0.8 × held within
0.07 mm and 0.13°, every one of 1.5 × moved the lug past the bound (0.9° to metres), and +Fz at 1.5 × lifted it
0.51 mm onto the feet. Near the limit (0.9, 0.95, 1.05 and 1.1 ×) 8 in 48, all on the safe side: the torques about
Y and Z still hold at 1.05 and 1.1 × (0.03-0.49°; at 1.5 × they turn 1-29° and come to rest), as they did under
Bullet's cone: the design is conservative there, under either law. The pyramid changed one case: under the cone
at PyBullet's 50 solver iterations, -Fy at 0.95 × turned the lug 0.81°, past the bound; under the cone solved to
500 iterations with no early exit it held (0.37°) and at 1.05 × moved (0.83°), as under the pyramid at 50 (0.04°
held, 0.70° moved): the unconverged cone's, not the design's. With the twin's own jaws and contacts (and its cone),
13 in 24.

Slip: 0 disagreements in 12. The guided part drawn in at 0.5 and 0.8 × each pair's flip (within 0.22 mm or 0.05°
of the seat) and stopped where it touched at 1.25 and 1.5 ×, where it stayed the 30 s: the wedges 3.0 mm up their
flanks, the ridges 4.25 mm along theirs, the turned lug 4.15-4.24° off (at most 0.12° or 0.08 mm of creep). Near
the flip (0.95 and 1.05 ×) 0 in 6: drawn in at 0.95 ×, held at 1.05 × 2.8 mm, 4.2 mm and 3.9° off, after creeping
0.24 mm, 0.01 mm and 0.27° in the 30 s. With the lug put off the other way or nearer the
seat (dz -2 and +4.5 mm, dy +6 and -2 mm, rz -6.5° and 2°), 24 of 24 agree: all below the flip slid in, all above
it stayed where they touched. The arm's reading (the twin's cone, as a grasp has it) disagrees once in 6.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.twin import puma_urdf
from drivers.twin.gripper import JawDrive
from drivers.twin.lug import finger_geometry, options_from_design
from drivers.twin.options import SceneOptions
from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.design import (
    WRENCH_AXES,
    Design,
    Geometry,
    contacts,
    feet_stop,
    load_design,
    resisted,
    shipped_design,
    slip,
)
from ftgrasp.errors import DriverError, FtgraspError
from ftgrasp.hal import GripperCommand
from ftgrasp.profile import Profile, load_profile
from ftgrasp.report import seat_error
from ftgrasp.session import Hold, Session
from ftgrasp.strategy.grasp import inward, wait_gripper

#: Loads as fractions of the computed resisted value: held, and beyond; and, counted apart, near the limit.
FRACTIONS = (0.8, 1.5)
NEAR_LIMIT = (0.9, 0.95, 1.05, 1.1)
#: The grasp's seated criterion (bench/twin_tolerance.py SEATED_MM, SEATED_DEG): a part moved less still sits.
BOUND_MM, BOUND_DEG = 0.5, 0.5
#: A part moving slower than this at the end (mm/s, or deg/s) has stopped.
REST_MM_S = 1.0
#: Closure timing (s): the clamp settles, the load ramps up, then holds; 1.5 s of sim per case.
SETTLE, RAMP, HOLD = 0.5, 0.3, 0.7
#: The lug's mass when free (kg): a steel block of its 114 x 90 x 50 mm outline (5.13e-4 m3 x 7850 kg/m3).
PART_MASS = 4.0
#: The flat-face contact stiffness of the closure experiment (N/m, each face): finger on lug, with no arm between.
#: The twin's 200 N/mm (`drivers.twin.options.SceneOptions.stiffness`) is what the tool feels pressing the lug, the
#: PUMA's wrist and the plate tool in series with the contact; loaded palm against part, only the fingers and the
#: contact are in the path. 20 N/µm is the twin's finger plate as a steel cantilever from the palm to the wedge:
#: E w t³ / (4 L³) with E 200 GPa, w 66 mm, t 10 mm and L 55.5 mm (`drivers.twin.lug.finger_geometry`: the plate
#: reaches 30 mm above S, the wedge's line is 25.5 mm below it) is 19 N/µm. Like the scene's, it is per flat face,
#: split among the face's contact points, so a finger on its four flanks is stiffer along X than its plate alone.
#: Measured: 5 and 50 N/µm give the same verdicts; at 100 N/µm Ty+ at 1.5 × holds (0.46°).
CLOSURE_STIFFNESS = 2.0e7
#: The rack's strength (N): the gear constraint that keeps the pressed jaws' half gaps equal.
RACK_FORCE = 1.0e4
#: Friction as multiples of the computed flip: below it the design says the pair slides, above it jams. The guided
#: part is run at `SLIP_FACTORS` and, apart, at `NEAR_FLIP`; the arm's reading (`slip_case` ``mode="arm"``) at
#: `ARM_FACTORS`.
SLIP_FACTORS = (0.5, 0.8, 1.25, 1.5)
NEAR_FLIP = (0.95, 1.05)
ARM_FACTORS = (0.8, 1.25)
#: The largest friction coefficient the twin's scene takes (``drivers.ft.options.scene.friction``).
MU_LIMIT = next(float(m.le) for m in SceneOptions.model_fields["friction"].metadata if hasattr(m, "le"))
#: How long the guided part's close may take (s): a part still moving when the gripper's wait ends has no verdict.
CLOSE_S = 30.0
#: How long the closed gripper and the arm are then held before the verdict (s): a part held by friction must
#: stay held (under Bullet's default cone friction a loaded contact crept or let go within it).
OBSERVE_S = 30.0
#: The pose error that puts each pair in contact (SI): both wedges on the upper flanks (the lug 3 mm lower than
#: believed, about half the groove's 6.35 mm half-mouth), both ridges on the +y flanks (the lug 4 mm along -Y,
#: under half the cutout's 9 mm), the ridges on opposite flanks (4 deg about Z, under half of its 9 deg).
SLIP_OFFSETS = {"dz": ("dz", -0.003, "-3 mm"), "dy": ("dy", -0.004, "-4 mm"), "rz": ("rz", math.radians(4.0), "4 deg")}
IDEAL = "drivers.ft.options.model=ideal"
#: The friction law of the closure experiment with the cylinder's jaws and of the guided slip experiment
#: (``scene.friction_model``): under the pyramid, the linearised Coulomb law, a contact below its limit creeps far
#: less than under Bullet's default cone (see the module doc).
FRICTION_MODEL = "pyramid"


def design_overrides(design: Design, friction: float | None = None) -> list[str]:
    """Profile overrides that build the twin's lug, fingers and gripper from ``design`` (SI values)."""
    lug = options_from_design(design).model_dump()
    out = [f"drivers.ft.options.scene.lug.{k}={v!r}" for k, v in lug.items() if isinstance(v, float)]
    g = design.gripper
    bore = float(g.bore) if g.bore is not None else 0.020
    pressure = float(g.pressure) if g.pressure is not None else g.closing_force() / (math.pi * bore**2 / 4.0)
    mu = float(design.friction if friction is None else friction)
    out += [f"drivers.gripper.options.bore={bore!r}", f"drivers.gripper.options.pressure={pressure!r}",
            f"drivers.gripper.options.stroke={float(g.stroke)!r}", f"drivers.ft.options.scene.friction={mu!r}"]
    return out


def _world(session: Session) -> Any:
    return session.context.shared["twin.world"]


def _relative(world: Any) -> Any:
    """The lug frame in the tool frame S now (4x4)."""
    return spatial.inverse(world.link_pose(puma_urdf.TOOL_LINK)) @ world.scene.part_pose()


def _moved(before: Any, after: Any) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) from ``before`` to ``after`` (both 4x4)."""
    d = spatial.inverse(before) @ after
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(d[:3, :3])) - 1.0) / 2.0))))
    return float(np.linalg.norm(d[:3, 3])) * 1e3, angle


def _squeeze(world: Any) -> float:
    """The mean of the two fingers' contact forces along their closing direction (N): what they clamp with."""
    p, cid, robot = world.p, world.client, world.robot
    R = world.link_pose(puma_urdf.TOOL_LINK)[:3, :3]
    pushes = []
    for link, side in zip(puma_urdf.FINGER_LINKS, (1.0, -1.0), strict=True):
        f = np.zeros(3)
        for c in p.getContactPoints(bodyA=robot, linkIndexA=link, physicsClientId=cid):
            f += c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        pushes.append(side * float((R.T @ f)[0]))  # the lug pushes the +X finger along +X
    return 0.5 * sum(pushes)


def press_with_cylinder(world: Any, force: float) -> None:
    """Drive the twin's jaws with the cylinder's force itself: each jaw's joint pushed closed with ``force`` (N)
    before every physics step (TORQUE_CONTROL), the jaws' motors and the gripper's flow model taken off them, and
    a gear constraint between the two joints for the rack that keeps their half gaps equal. A pneumatic cylinder
    presses with p·A however its jaws are loaded, which the twin's velocity-driven jaws do not (they press with
    what PyBullet's iterative solver reaches, about 40 % of it, yet resist opening up to all of it)."""
    p, cid, robot, jaws = world.p, world.client, world.robot, world.jaws
    drives = [hook for hook in world.pre_step if isinstance(hook, JawDrive)]
    if len(drives) != 1:
        raise DriverError(f"twin: expected one jaw drive before the physics step, found {len(drives)}")
    world.pre_step.remove(drives[0])
    jaws.unlock()
    for link in jaws.links:
        p.setJointMotorControl2(robot, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0, physicsClientId=cid)
    rack = p.createConstraint(robot, jaws.links[0], robot, jaws.links[1], p.JOINT_GEAR, [1.0, 0.0, 0.0],
                              [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)
    p.changeConstraint(rack, gearRatio=-1.0, maxForce=RACK_FORCE, erp=0.2, physicsClientId=cid)

    def press() -> None:
        p.setJointMotorControlArray(robot, jaws.links, p.TORQUE_CONTROL, forces=[-force, -force],
                                    physicsClientId=cid)

    world.scene.loads.insert(0, press)


def closure_case(design: Design, axis: str, sign: float, fraction: float, computed: float,
                 centroid: Sequence[float], out: str, basis: str = "design", jaws: str = "cylinder") -> dict[str, Any]:
    """One closure experiment: ``fraction`` × ``computed`` (N or N·m) along ``sign`` × ``axis`` of L; with
    ``basis`` ``"twin"`` ``computed`` is first scaled by the squeeze measured in the settle over the design's
    closing force (the resisted value at the clamp the twin really exerts). ``jaws`` ``"cylinder"``: the jaws
    pressed with the cylinder's force (`press_with_cylinder`), the contacts anchored and as stiff as
    `CLOSURE_STIFFNESS`; ``"motors"``: the twin's gripper and contacts as every grasp has them."""
    overrides = [IDEAL, "drivers.arm.options.start=seated", "drivers.gripper.options.rest=closed",
                 "drivers.ft.options.scene.free_part=true", f"drivers.ft.options.scene.part_mass={PART_MASS!r}",
                 *design_overrides(design)]
    friction = FRICTION_MODEL if jaws == "cylinder" else "cone"  # the motor jaws' reading: the twin as grasps run
    if jaws == "cylinder":  # no arm in the load path: the grasp's force-gain check on the stiffness does not apply
        overrides += ["drivers.ft.options.scene.friction_anchors=true",
                      f"drivers.ft.options.scene.friction_model={friction}",
                      f"drivers.ft.options.scene.stiffness={CLOSURE_STIFFNESS!r}",
                      "envelope.widen=[motions.grasp.force_gain]"]
    force = design.gripper.closing_force()
    g = Geometry.of(design)
    feet = feet_stop(g) == (axis, "+" if sign > 0 else "-")
    k = WRENCH_AXES.index(axis)
    unit = np.zeros(3)
    unit[k % 3] = sign
    state = {"scale": 0.0, "load": fraction * computed}
    with Session(load_profile("twin", overrides), "closure", out=out) as session:
        world = _world(session)
        scene, p, cid = world.scene, world.p, world.client
        body = scene.bodies[0]
        if jaws == "cylinder":
            press_with_cylinder(world, force)

        def push() -> None:
            if state["scale"] == 0.0:
                return
            L = scene.part_pose()
            v = (L[:3, :3] @ unit) * state["load"] * state["scale"]
            if k < 3:
                at = (L @ np.array([*centroid, 1.0]))[:3].tolist()
                p.applyExternalForce(body, -1, v.tolist(), at, p.WORLD_FRAME, physicsClientId=cid)
                p.applyExternalForce(world.robot, puma_urdf.TOOL_LINK, (-v).tolist(), at, p.WORLD_FRAME,
                                     physicsClientId=cid)
            else:
                p.applyExternalTorque(body, -1, v.tolist(), p.WORLD_FRAME, physicsClientId=cid)
                p.applyExternalTorque(world.robot, puma_urdf.TOOL_LINK, (-v).tolist(), p.WORLD_FRAME,
                                      physicsClientId=cid)

        scene.loads.append(push)
        squeezes = []
        period = 0.01
        for i in range(round(SETTLE / period)):
            world.advance(period)
            if (i + 1) * period > SETTLE - 0.2 + 1e-9:
                squeezes.append(_squeeze(world))
        squeeze = float(np.mean(squeezes))
        reference = computed * squeeze / force if basis == "twin" else computed
        state["load"] = load = fraction * reference
        start = _relative(world)
        steps = round((RAMP + HOLD) / period)
        peak = (0.0, 0.0)
        last = start
        speed = (0.0, 0.0)
        ramp_end = start
        for i in range(steps):
            state["scale"] = min(1.0, (i + 1) * period / RAMP)
            world.advance(period)
            now = _relative(world)
            if i + 1 == round(RAMP / period):
                ramp_end = now
            moved = _moved(start, now)
            peak = (max(peak[0], moved[0]), max(peak[1], moved[1]))
            step = _moved(last, now)
            speed = (step[0] / period, step[1] / period)
            last = now
        moved = _moved(start, last)
        elastic = _moved(start, ramp_end)
        creep = _moved(ramp_end, last)
    held = moved[0] < BOUND_MM and moved[1] < BOUND_DEG
    arrested = speed[0] < REST_MM_S and speed[1] < REST_MM_S
    crept = creep[0] >= BOUND_MM or creep[1] >= BOUND_DEG or not arrested
    expect_held = fraction < 1.0
    verdict, outcome = ("holds" if expect_held else "does not hold"), ("holds" if held else "moved beyond the bound")
    agree = held == expect_held
    if feet and not expect_held:  # past the flanks' limit the lug rises by the seat gap onto the feet, which hold it
        gap_mm = g.seat_gap * 1e3
        # off the flanks (it rose at least half the gap) and no further than the feet (the gap and the bound)
        on_feet = 0.5 * gap_mm <= moved[0] < gap_mm + BOUND_MM and moved[1] < BOUND_DEG and arrested
        verdict = f"lifts {gap_mm:g} mm onto the feet (C), held there"
        outcome = "held within the seat gap" if on_feet else "moved beyond the seat gap"
        agree = on_feet
    unit_name = "N" if k < 3 else "N*m"
    return {"axis": axis, "sign": "+" if sign > 0 else "-", "fraction": fraction, "unit": unit_name, "basis": basis,
            "jaws": jaws, "friction_model": friction,
            "computed_resisted": round(computed, 3), "reference": round(reference, 3),
            "load": round(load, 3), "computed_verdict": verdict, "twin_outcome": outcome,
            "moved_mm": round(moved[0], 4), "moved_deg": round(moved[1], 4),
            "peak_mm": round(peak[0], 4), "peak_deg": round(peak[1], 4),
            "at_full_load_mm": round(elastic[0], 4), "at_full_load_deg": round(elastic[1], 4),
            "creep_mm": round(creep[0], 4), "creep_deg": round(creep[1], 4), "arrested": bool(arrested),
            "slipped_at_full_load": bool(crept), "agree_by_creep": (not crept) == expect_held,
            "end_speed_mm_s": round(speed[0], 3), "end_speed_deg_s": round(speed[1], 3),
            "twin_squeeze_N": round(squeeze, 2), "design_force_N": round(force, 2),
            "fraction_at_twin_squeeze": round(load / (computed * squeeze / force), 3) if squeeze > 0 else None,
            "agree": agree}


def closure_cases(design: Design, axes: Sequence[str] = WRENCH_AXES,
                  fractions: Sequence[float] = FRACTIONS, signs: Sequence[float] = (1.0, -1.0),
                  out: str | None = None, basis: str = "design", jaws: str = "cylinder") -> list[dict[str, Any]]:
    """Every closure experiment of ``axes`` × ``signs`` × ``fractions`` (see the module doc), the loads fractions
    of the computed resisted value (``basis`` ``"design"``) or of it scaled to the twin's measured squeeze
    (``"twin"``). An axis whose computed resisted value is unbounded (wedged) has no load to scale and is
    reported as not loaded."""
    g = Geometry.of(design)
    limits = resisted(g)
    pts = np.array([c.point for c in contacts(g, "AB")])
    centroid = pts.mean(axis=0).tolist()
    cases: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="design_twin_") as folder:
        for axis in axes:
            for sign in signs:
                computed = limits[axis]["+" if sign > 0 else "-"]
                for fraction in fractions:
                    if not math.isfinite(computed):
                        cases.append({"axis": axis, "sign": "+" if sign > 0 else "-", "fraction": fraction,
                                      "computed_resisted": None, "computed_verdict": "holds any load",
                                      "twin_outcome": "not loaded: no finite load to scale", "agree": None})
                        continue
                    cases.append(closure_case(design, axis, sign, fraction, computed, centroid, out or folder,
                                              basis, jaws))
    return cases


def slip_case(design: Design, offset: str, factor: float, out: str, follow: float = 0.0,
              mode: str = "guided", friction: str = FRICTION_MODEL) -> dict[str, Any]:
    """One slip experiment: the pair ``offset`` puts in contact, friction ``factor`` × the computed flip. ``mode``
    ``"guided"``: the free part on its guide, its contacts anchored, the arm still, the gripper closing; ``"arm"``:
    the static lug, the grasp's inward step, its Z tracking scaled by ``follow`` (0: force feedback alone; the
    guided part's close has none); ``friction`` the guided part's friction law (``scene.friction_model``; the arm's
    reading keeps the twin's cone)."""
    g = Geometry.of(design)
    computed = next(s for s in slip(g) if s.offset == offset)
    mu = factor * computed.flip_mu
    verdict = next(s for s in slip(g, mu) if s.offset == offset)
    axis, value, shown = SLIP_OFFSETS[offset]
    row: dict[str, Any] = {"pair": computed.pair, "offset": f"{offset} {shown}", "mode": mode, "mu": round(mu, 4),
                           "flip_mu": round(computed.flip_mu, 4), "factor": factor,
                           "z_tracking": follow if mode == "arm" else None,
                           "friction_model": friction if mode == "guided" else "cone",
                           "computed_verdict": verdict.verdict, "computed_slides": verdict.slides}
    if mu > MU_LIMIT * (1.0 + 1e-9):
        return {**row, "twin_outcome": f"not run: mu {mu:.3g} is above the twin's {MU_LIMIT:g}", "agree": None}
    overrides = [IDEAL, *design_overrides(design, mu), f"drivers.ft.options.scene.error.{axis}={value!r}"]
    if mode == "guided":
        overrides += ["drivers.ft.options.scene.free_part=true", f"drivers.ft.options.scene.part_mass={PART_MASS!r}",
                      f"drivers.ft.options.scene.guide={offset}", "drivers.ft.options.scene.friction_anchors=true",
                      f"drivers.ft.options.scene.friction_model={friction}",
                      f"strategy.gripper_timeout={CLOSE_S!r}",
                      "drivers.ft.options.scene.lug.colliding_feet=false"]  # the feet would brush the floating top
    else:
        overrides.append(f"motions.grasp.follow={follow!r}")
    profile: Profile = load_profile("twin", overrides)
    s = profile.strategy
    lo, hi = s.opening_window
    seated_opening = finger_geometry(options_from_design(design), float(design.gripper.stroke))
    row.update({"seated_opening_mm": round(seated_opening.opening(seated_opening.q_seat) * 1e3, 3),
                "opening_window_mm": [round(lo * 1e3, 3), round(hi * 1e3, 3)]})
    try:
        with Session(profile, "slip", out=out) as session:
            opened = wait_gripper(session, GripperCommand.OPEN, "open")
            if not opened.ok:
                return {**row, "twin_outcome": f"could not open: {opened.reason}", "agree": None}
            session.take_bias()
            down = PositionMove.from_settings(profile.motions.move, profile.loop.period,
                                              (0.0, 0.0, s.approach_height - s.seat_offset))
            end = session.run(down)
            if not end.ok:
                return {**row, "twin_outcome": f"pre-grasp move failed: {end.reason}", "agree": None}
            closed = wait_gripper(session, GripperCommand.CLOSE, "close") if mode == "guided" else inward(session)
            seat = seat_error(session)
            state = session.gripper.read() if session.gripper is not None else None
            watched: dict[str, Any] = {}
            if mode == "guided" and closed.ok and state is not None and state.opening is not None:
                watched = _watch(session, state.opening, seat, lo, hi)
                seat, state = seat_error(session), session.gripper.read() if session.gripper is not None else None
    except FtgraspError as exc:
        return {**row, "twin_outcome": f"fault: {str(exc)[:200]}", "agree": None}
    opening = state.opening if state is not None else None
    if mode == "guided" and not closed.ok:
        return {**row, "twin_outcome": f"no verdict: {closed.reason} after {CLOSE_S:g} s",
                "opening_mm": None if opening is None else round(opening * 1e3, 3), "agree": None}
    row.update(watched)
    drawn = opening is not None and lo <= opening <= hi
    row.update({"twin_outcome": "drawn into the seat" if drawn else "held off the seat",
                "twin_slides": drawn, "opening_mm": None if opening is None else round(opening * 1e3, 3),
                "closed": closed.reason, "closed_evidence": {k: v for k, v in closed.evidence.items()
                                                            if k in ("opening", "z_followed", "ticks", "after_s")},
                "seat_mm": None if seat is None else seat["position_mm"],
                "seat_deg": None if seat is None else seat["rotation_deg"],
                "agree": drawn == verdict.slides})
    return row


def _watch(session: Session, opening: float, seat: dict[str, float] | None, lo: float, hi: float) -> dict[str, Any]:
    """Hold the closed gripper and the arm for `OBSERVE_S` s after the fingers stopped, and say what the part did
    meanwhile: the opening and the seat error at the stop (``*_at_stop``), and when the opening was first in the
    window [``lo``, ``hi``] (``drawn_after_s``, from the stop; None: never)."""
    period = session.profile.loop.period
    chunk = max(1, round(0.1 / period))
    first = 0.0 if lo <= opening <= hi else None
    ticks = 0
    while ticks * period < OBSERVE_S:
        session.run(Hold(chunk))
        ticks += chunk
        now = session.gripper.read().opening if session.gripper is not None else None
        if first is None and now is not None and lo <= now <= hi:
            first = ticks * period
    return {"opening_at_stop_mm": round(opening * 1e3, 3),
            "seat_mm_at_stop": None if seat is None else seat["position_mm"],
            "seat_deg_at_stop": None if seat is None else seat["rotation_deg"],
            "drawn_after_s": None if first is None else round(first, 3), "observed_s": round(ticks * period, 3)}


def slip_cases(design: Design, offsets: Sequence[str] = ("dz", "dy", "rz"),
               factors: Sequence[float] | None = None, out: str | None = None,
               follow: float = 0.0, mode: str = "guided") -> list[dict[str, Any]]:
    """Every slip experiment of ``offsets`` × ``factors`` (see the module doc; `SLIP_FACTORS` guided, `ARM_FACTORS`
    with the arm), in ``mode``, with Z tracking ``follow`` (the arm's)."""
    chosen = factors if factors is not None else SLIP_FACTORS if mode == "guided" else ARM_FACTORS
    with tempfile.TemporaryDirectory(prefix="design_twin_") as folder:
        return [slip_case(design, offset, factor, out or folder, follow, mode) for offset in offsets
                for factor in chosen]


def _disagreements(cases: list[dict[str, Any]]) -> int:
    return sum(1 for c in cases if c.get("agree") is False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(shipped_design()), help="the design file (default: the twin's lug)")
    ap.add_argument("--only", choices=("closure", "slip"), default=None, help="run one experiment only")
    ap.add_argument("--axes", default=",".join(WRENCH_AXES), help="closure: which wrench axes")
    ap.add_argument("--offsets", default="dz,dy,rz", help="slip: which flank pairs")
    args = ap.parse_args()
    design = load_design(args.design)
    axes, offsets = args.axes.split(","), args.offsets.split(",")
    closure_rows = [] if args.only == "slip" else closure_cases(design, axes)
    closure_near = [] if args.only == "slip" else closure_cases(design, axes, NEAR_LIMIT)
    closure_motors = [] if args.only == "slip" else closure_cases(design, axes, jaws="motors")
    slip_rows = [] if args.only == "closure" else slip_cases(design, offsets)
    slip_near = [] if args.only == "closure" else slip_cases(design, offsets, NEAR_FLIP)
    slip_arm = [] if args.only == "closure" else slip_cases(design, offsets, mode="arm")
    slip_tracking = [] if args.only == "closure" else slip_cases(design, offsets, follow=1.0, mode="arm")
    err = sys.stderr
    for title, block in (("closure, loads of the computed resisted wrench", closure_rows),
                         ("closure, the same near the limit", closure_near),
                         ("closure, the twin's own jaws and contacts", closure_motors)):
        if not block:
            continue
        print(f"\n{title}", file=err)
        print(f"{'axis':<5}{'frac':>5}{'computed':>10}{'load':>9}  {'design':<14}{'twin':<24}{'mm':>8}{'deg':>8}"
              f"{'arrest':>7}{'creep':>7}{'squeeze N':>10}{'x twin':>7}  agree  by creep", file=err)
        for c in block:
            if c.get("load") is None:
                print(f"{c['sign']}{c['axis']:<4}{c['fraction']:>5}  {c['twin_outcome']}", file=err)
                continue
            print(f"{c['sign']}{c['axis']:<4}{c['fraction']:>5}{c['computed_resisted']:>10.1f}{c['load']:>9.1f}  "
                  f"{c['computed_verdict']:<14}{c['twin_outcome']:<24}{c['moved_mm']:>8.3f}{c['moved_deg']:>8.3f}"
                  f"{'yes' if c['arrested'] else 'no':>7}{'yes' if c['slipped_at_full_load'] else 'no':>7}"
                  f"{c['twin_squeeze_N']:>10.1f}{c['fraction_at_twin_squeeze']:>7.2f}  {c['agree']!s:<6} "
                  f"{c['agree_by_creep']}", file=err)
    for title, block in (("slip, the free part on its guide, the gripper closing", slip_rows),
                         ("slip, the same near the flip", slip_near),
                         ("slip, the arm following with force feedback alone", slip_arm),
                         ("slip, the arm following with the grasp's Z tracking", slip_tracking)):
        if not block:
            continue
        print(f"\n{title}", file=err)
        print(f"{'pair':<10}{'x flip':>7}{'mu':>7}{'flip':>7}  {'design':<50}{'twin':<20}{'opening mm':>11}"
              f"{'seat mm':>8}{'deg':>7}  agree", file=err)
        nan = float("nan")
        for r in block:
            seat_mm, seat_deg = r.get("seat_mm"), r.get("seat_deg")
            print(f"{r['offset']:<10}{r['factor']:>7.2f}{r['mu']:>7.3f}{r['flip_mu']:>7.3f}  "
                  f"{r['computed_verdict']:<50}{r['twin_outcome']:<20}"
                  f"{r.get('opening_mm') or nan:>11.3f}{nan if seat_mm is None else seat_mm:>8.3f}"
                  f"{nan if seat_deg is None else seat_deg:>7.3f}  {r['agree']}", file=err)
    print(json.dumps({"design": args.design, "closure_cases": closure_rows, "slip_cases": slip_rows,
                      "closure_disagreements": _disagreements(closure_rows),
                      "slip_disagreements": _disagreements(slip_rows),
                      "closure_disagreements_by_creep":
                          sum(1 for c in closure_rows if c.get("agree_by_creep") is False),
                      "closure_cases_near_limit": closure_near,
                      "closure_disagreements_near_limit": _disagreements(closure_near),
                      "closure_cases_motor_jaws": closure_motors,
                      "closure_disagreements_motor_jaws": _disagreements(closure_motors),
                      "slip_undecided": sum(1 for c in slip_rows if c.get("agree") is None),
                      "closure_undecided": sum(1 for c in closure_rows if c.get("agree") is None),
                      "slip_cases_near_flip": slip_near,
                      "slip_disagreements_near_flip": _disagreements(slip_near),
                      "slip_cases_arm": slip_arm,
                      "slip_disagreements_arm": _disagreements(slip_arm),
                      "slip_cases_z_tracking": slip_tracking,
                      "slip_disagreements_z_tracking": _disagreements(slip_tracking)}))


if __name__ == "__main__":
    main()
