"""How much faster than real time the PyBullet twin runs on the sim clock.

A 20 s scenario at 28 ms control ticks with 1 kHz physics: the arm holds still for the first half, then the tool
moves slowly (a 10 mm, 0.1 Hz circle in the horizontal plane plus a 5 mm vertical sway). Every tick reads the
F/T sensor and the arm and writes a flange setpoint through the drivers, as a session does. The time inside
``stepSimulation`` is measured separately, so the report says what dominates: each repeat runs the scenario
twice, in fresh worlds, one after the other: once with ``stepSimulation`` wrapped in a timer (``inside``) and
once as it is (the wall time, so the timer's own cost, about 0.3 µs a step, is not counted as the twin's); the
two runs take the same physics steps (the same scenario, no randomness but the sensor's seeded noise). The
gripper rests, as it does through a session's approach and levelling (its jaws on the open or closed stop).
``ratio_to_stepSimulation`` is the twin's time per physics step over the time inside ``stepSimulation``.

The scenario runs ``--repeat`` times, each in a fresh world, and the figures are those of the median run (this
machine is shared: one run can be slowed by another process); ``runs`` lists every run's factor. Prints one JSON
object:

    python bench/twin_speed.py [--seconds 20] [--period 0.028] [--scene lug|pin|block] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from drivers.twin.drivers import TwinArm, TwinForceTorqueSensor, TwinGripper
from ftgrasp.hal import DriverContext


def run(seconds: float, period: float, scene: str = "lug") -> dict[str, Any]:
    """One repeat: the scenario timed as it is, then again with ``stepSimulation`` timed; the figures of both."""
    plain = _run(seconds, period, scene, timed=False)
    timed = _run(seconds, period, scene, timed=True)
    steps = timed["physics_steps"]
    if plain["physics_steps"] != steps or plain["final_tracking_error_mm"] != timed["final_tracking_error_mm"]:
        raise RuntimeError("the timed and the plain run of the scenario differ: the comparison would not hold")
    wall = plain["wall_seconds"]
    return {
        **plain,
        "realtime_factor": round(plain["sim_seconds"] / wall, 1),
        "us_per_physics_step": round(wall / steps * 1e6, 1),
        "us_in_stepSimulation": timed["us_in_stepSimulation"],
        "fraction_in_stepSimulation": round(timed["inside_seconds"] / wall, 3),
        "ratio_to_stepSimulation": round(wall / timed["inside_seconds"], 3),
        "timed_run_us_per_physics_step": timed["us_per_physics_step"],
    }


def _run(seconds: float, period: float, scene: str, timed: bool) -> dict[str, Any]:
    context = DriverContext()
    options = TwinForceTorqueSensor.Options.model_validate({"scene": {"name": scene}})
    ft, arm, gripper = TwinForceTorqueSensor(options, context), TwinArm(None, context), TwinGripper(None, context)
    t_build = time.perf_counter()
    for d in (ft, arm, gripper):
        d.configure()
    for d in (ft, arm, gripper):
        d.activate()
    build = time.perf_counter() - t_build
    world = arm.world
    p = world.p
    # Time spent inside pybullet's stepSimulation, by wrapping the function the world calls.
    inside = [0.0]
    real_step = p.stepSimulation

    def timed_step(**kw: Any) -> Any:
        t = time.perf_counter()
        out = real_step(**kw)
        inside[0] += time.perf_counter() - t
        return out

    if timed:
        p.stepSimulation = timed_step
    start = arm.read().flange.copy()
    ticks = round(seconds / period)
    t0 = time.perf_counter()
    sim0 = world.time
    for k in range(ticks):
        t = k * period
        setpoint = start.copy()
        if t >= seconds / 2:
            s = t - seconds / 2
            setpoint[0, 3] += 0.010 * (math.cos(2 * math.pi * 0.1 * s) - 1.0)
            setpoint[1, 3] += 0.010 * math.sin(2 * math.pi * 0.1 * s)
            setpoint[2, 3] += 0.005 * math.sin(2 * math.pi * 0.05 * s)
        world.advance(period)
        ft.read()
        arm.read()
        gripper.read()
        arm.write(setpoint)
    wall = time.perf_counter() - t0
    sim = world.time - sim0
    tracking = float(np.linalg.norm(arm.read().flange[:3, 3] - setpoint[:3, 3]))
    p.stepSimulation = real_step
    for d in (gripper, arm, ft):
        d.close()
    steps = round(sim / 0.001)
    return {
        "realtime_factor": round(sim / wall, 1),
        "sim_seconds": round(sim, 3), "wall_seconds": round(wall, 3), "ticks": ticks, "physics_steps": steps,
        "us_per_physics_step": round(wall / steps * 1e6, 1),
        "us_in_stepSimulation": round(inside[0] / steps * 1e6, 1),
        "inside_seconds": inside[0],
        "build_seconds": round(build, 3),
        "final_tracking_error_mm": round(tracking * 1e3, 3),
        "jaws_locked_on_a_stop": bool(getattr(world, "fingers_locked", False)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--period", type=float, default=0.028)
    parser.add_argument("--scene", choices=("lug", "pin", "block"), default="lug",
                        help="the scene in the world (the lug has the fingers as bodies)")
    parser.add_argument("--repeat", type=int, default=3, help="runs, each in a fresh world (the median is shown)")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    runs = sorted((run(args.seconds, args.period, args.scene) for _ in range(args.repeat)),
                  key=lambda r: r["realtime_factor"])
    median = runs[len(runs) // 2]
    median.pop("inside_seconds", None)
    print(json.dumps({"scene": args.scene, **median, "runs": [r["realtime_factor"] for r in runs],
                      "ratios": [r["ratio_to_stepSimulation"] for r in runs]}))


if __name__ == "__main__":
    main()
