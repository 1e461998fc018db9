"""Compute time of one control tick without I/O: wrench processing + the motion's law + the safety limits.

For each motion, a synthetic stream of wrenches is fed through the same objects the session uses
(`WrenchPipeline`, the motion, `SafetyLimits` and the setpoint composition), and each tick is timed with
perf_counter_ns. Prints one JSON object: overall median and p99 in µs, and the same per motion.

    python bench/tick.py [--ticks 20000] [--profile twin]
"""

from __future__ import annotations

import argparse
import gc
import json
import time

import numpy as np

from ftgrasp import spatial
from ftgrasp.control.backdrive import Backdrive
from ftgrasp.control.base import Motion, Step, Tick
from ftgrasp.control.force_feedback import DirectForceFeedback
from ftgrasp.control.limits import SafetyLimits
from ftgrasp.control.move import PositionMove
from ftgrasp.control.rotational import RotationalAccommodation
from ftgrasp.control.translational import TranslationalAccommodation
from ftgrasp.profile import load_profile
from ftgrasp.sensing.filters import make_filter
from ftgrasp.sensing.gravity import GravityCompensator, Payload
from ftgrasp.sensing.pipeline import WrenchPipeline
from ftgrasp.session import frame_matrix


def motions(profile_name: str, ticks: int) -> dict[str, Motion]:
    p = load_profile(profile_name, [f"motions.{m}.max_ticks={ticks + 10}" for m in
                                    ("approach", "backdrive", "level", "force_feedback", "move")])
    m, period = p.motions, p.loop.period
    return {
        "translational": TranslationalAccommodation.from_settings(m.approach, period),
        # A reference 50 N above the contact-free wrench keeps backdrive from relieving during the run.
        "backdrive": Backdrive.from_settings(m.backdrive, period, direction=m.approach.direction,
                                             reference_wrench=np.array([0.0, 0.0, 50.0, 0.0, 0.0, 0.0])),
        "rotational": RotationalAccommodation.from_settings(m.level, period, point=(0.03, 0.01, 0.0)),
        "force_feedback": DirectForceFeedback.from_settings(m.force_feedback, period),
        "move": PositionMove.from_settings(m.move, period, target_p=(0.0, 0.0, 0.05)),
    }


def bench_motion(motion: Motion, profile_name: str, ticks: int, extra: list[str]) -> np.ndarray:
    # The limits are raised out of the way of a compute-time measurement, past the envelope (widened on purpose).
    widen = ("limits.max_force, limits.max_torque, limits.max_speed, limits.max_angular_speed, limits.tilt_cone, "
             "limits.workspace.x, limits.workspace.y, limits.workspace.z")
    p = load_profile(profile_name, [*extra, f"envelope.widen=[{widen}]",
                                    "limits.max_force=1e6", "limits.max_torque=1e6",
                                    "limits.workspace.z=[-1, 1]", "limits.workspace.x=[-1, 1]",
                                    "limits.workspace.y=[-1, 1]",
                                    "limits.max_speed=100", "limits.max_angular_speed=100", "limits.tilt_cone=3"])
    E = frame_matrix(p.tool.flange_to_tool)
    E_inv = spatial.inverse(E)
    # The full compute pipeline: bias → filter (the profile's) → gravity compensation of a 1.2 kg payload.
    payload = Payload(1.2, np.array([0.005, -0.003, 0.06]), np.zeros(3), np.zeros(3))
    gravity = GravityCompensator(payload, p.gravity.g)
    pipeline = WrenchPipeline(E_inv @ frame_matrix(p.tool.flange_to_sensor), make_filter(p.filter, p.loop.period),
                              gravity)
    pipeline.set_bias(np.array([0.1, -0.2, 0.3, 0.01, 0.02, -0.01]))
    pipeline.set_motion_frame(motion.frame)
    tool0 = spatial.transform(spatial.rot_x(np.pi), np.array([0.5, 0.0, 0.3]))
    gravity.rebias(tool0[:3, :3])
    limits = SafetyLimits(p.limits, p.loop.period, tool0)
    rng = np.random.default_rng(1)
    raws = rng.normal(0.0, [1.0, 1.0, 1.0, 0.02, 0.02, 0.02], size=(ticks, 6))
    R = tool0[:3, :3]
    M, M_inv = motion.frame, spatial.inverse(motion.frame)
    p_acc, r_acc = np.zeros(3), np.zeros(3)
    tick = Tick(0, p.loop.period, pipeline.motion, p_acc, r_acc)
    cmd = tool0.copy()
    out = np.zeros(ticks)
    gc.collect()
    for i in range(ticks):
        t0 = time.perf_counter_ns()
        pipeline.process(raws[i], R)
        limits.check_wrench(pipeline.tool)
        tick.index = i
        step = motion.step(tick)
        if isinstance(step, Step):
            p_new = p_acc + step.dp
            r_new = r_acc + step.dr
            candidate = tool0 @ M @ spatial.delta_exact(p_new, r_new) @ M_inv
            limits.check_setpoint(candidate, cmd)
            _ = candidate @ E_inv
            p_acc[:] = p_new
            r_acc[:] = r_new
            cmd = candidate
        out[i] = (time.perf_counter_ns() - t0) / 1e3
        if not isinstance(step, Step):
            return out[: i + 1]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--profile", default="twin")
    ap.add_argument("--filter", choices=["none", "window", "lowpass", "kalman"], default=None,
                    help="override the profile's filter")
    args = ap.parse_args()
    per: dict[str, dict[str, float]] = {}
    everything = []
    for name, motion in motions(args.profile, args.ticks).items():
        us = bench_motion(motion, args.profile, args.ticks, [f"filter.kind={args.filter}"] if args.filter else [])
        everything.append(us)
        per[name] = {"median": round(float(np.median(us)), 2), "p99": round(float(np.percentile(us, 99)), 2),
                     "ticks": len(us)}
    allus = np.concatenate(everything)
    print(json.dumps({"filter": args.filter or "profile", "tick_us_median": round(float(np.median(allus)), 2),
                      "tick_us_p99": round(float(np.percentile(allus, 99)), 2),
                      "ticks": len(allus), "per_motion": per}))


if __name__ == "__main__":
    main()
