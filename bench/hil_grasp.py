"""Hardware-in-the-loop grasps: the real drivers (ATI Net CAN OEM, CiA 402 arm, CiA 401 valve) over their wire
formats, in the wall-clock 28 ms loop, against the PyBullet twin behind the wires (`ftgrasp emulate cell
--physics twin`), each trial as a user runs it: the emulator in a process of its own on UDP multicast CAN, then
``ftgrasp <command> --profile lab-emulated --json`` in another.

Trial k stages the lug with a pose error drawn with seed ``--seed + k`` (uniform per axis within ± ``--fraction``
× Table 3.1, the twin's draw). The controller reports success or failure; the emulator writes the twin's truth at
exit (``--truth``), from which the bench judges what really happened — the controller never sees it:

- ``grasp``: a success is a grasp reported seated; a false success one reported seated whose tool is not within
  0.5 mm and 0.5° of the lug's true seat;
- ``level`` / ``approach``: a success is every step reported ok; for ``level`` a false success is one reported
  level whose tool's Z is more than 0.5° off the lug top's true normal.

    python bench/hil_grasp.py [--trials 20] [--seed 1] [--fraction 0.5] [--command grasp|level|approach]
                              [--opening] [--no-release]

After each grasp (seated or not: a user leaves the lug either way) the emulator writes its truth (SIGUSR1), and
``ftgrasp release`` runs against the same cell: it succeeds when reported ok, and falsely when the twin's fingers
are not really open (their open switch) or the tool is not really back at the approach point (`DEPARTED_MM` from
the seat). ``--opening`` gives
the driver the node's analog opening (0x6401) and its calibration; without it the gripper is switches only.

The emulator asks for SCHED_FIFO (priority 10, below the control loop's 50; ``--plain-emulator`` not to), and the
profile's loop for its own (``loop.realtime: true``): on a loaded machine an emulator thread that waits for a
core misses the drivers' 10 ms reply timeouts.

Prints one JSON object: ``trials``, ``success_rate``, ``false_success``, ``release_success_rate``,
``release_false_success``, ``lateness_ms_p99`` (the worst trial's
p99), ``overruns`` (all trials), the failures with their step and reason, the physics' worst lag behind the wall
clock during the trials, and the wall time per trial.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

SEATED_MM, SEATED_DEG, LEVEL_DEG = 0.5, 0.5, 0.5
# A release backs off and departs to the approach point: lab-emulated's strategy.approach_height (50 mm) less its
# seat_offset (0.5 mm) above the seat; departed is at least 90 % of that.
DEPARTED_MM = 0.9 * 49.5
ROLES = ("ft", "arm", "gripper")
# The emulated CiA 401 node's analog opening (drivers/emulators/cylinder.py AnalogScaling: 0-16000 counts over 0-80 mm)
OPENING = "{counts: [0, 16000], mm: [0 mm, 80 mm]}"


def _cli() -> list[str]:
    return [sys.executable, "-m", "ftgrasp.cli"]


def tilt_deg(truth: dict[str, Any]) -> float | None:
    """The angle between the tool's approach axis (Z of S, pointing at the lug) and the lug top's true inward
    normal, from the emulator's truth (deg)."""
    pose, normal = truth.get("tool_pose"), truth.get("top_normal")
    if pose is None or normal is None:
        return None
    z = np.asarray(pose, dtype=float)[:3, 2]
    n = -np.asarray(normal, dtype=float)
    c = float(np.dot(z, n) / (np.linalg.norm(z) * np.linalg.norm(n)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _run(command: str, a: argparse.Namespace, work: Path, channel: str) -> tuple[dict[str, Any] | None, str, int]:
    """``ftgrasp <command> --profile ... --json`` on ``channel``: (its JSON or None, what it printed, exit code)."""
    sets = []
    for role in ROLES:
        sets += ["--set", f"drivers.{role}.options.channel={channel}"]
    if a.opening:
        sets += ["--set", f"drivers.gripper.options.opening={OPENING}"]
    for item in a.set:
        sets += ["--set", item]
    run = subprocess.run([*_cli(), command, "--profile", a.profile, "--json", "--out", str(work / "sessions"), *sets],
                         capture_output=True, text=True, timeout=a.timeout)
    try:
        return json.loads(run.stdout), "", run.returncode
    except json.JSONDecodeError:
        return None, (run.stderr or run.stdout).strip()[-500:], run.returncode


def _snapshot(proc: subprocess.Popen[str], path: Path, deadline_s: float = 10.0) -> dict[str, Any]:
    """The emulator's truth now: SIGUSR1 makes it write ``path`` (see ``ftgrasp emulate cell --truth``)."""
    proc.send_signal(signal.SIGUSR1)
    end = time.monotonic() + deadline_s
    while not path.exists() and time.monotonic() < end and proc.poll() is None:
        time.sleep(0.05)
    return json.loads(path.read_text()) if path.exists() else {}


def _loop(out: dict[str, Any]) -> dict[str, Any]:
    loop = out.get("loop") or {}
    return {"lateness_ms_p99": loop.get("lateness_ms_p99"), "lateness_ms_max": loop.get("lateness_ms_max"),
            "overruns": loop.get("overruns"), "ticks": loop.get("ticks"), "tick_io_us_p99": loop.get("compute_us_p99")}


def trial(k: int, a: argparse.Namespace, work: Path) -> dict[str, Any]:
    """One trial: the emulator process, the command (and release after a grasp), the emulator's truth."""
    t0 = time.perf_counter()
    channel = f"239.74.{a.group}.{1 + k % 250}"
    truth_path = work / f"truth-{k}.json"
    emulator = [*_cli(), "emulate", "cell", "--physics", "twin", "--scene", "lug", "--seed", str(a.seed + k),
                "--error-fraction", str(a.fraction), "--channel", channel, "--truth", str(truth_path),
                *([] if a.plain_emulator else ["--realtime"]), *a.emulator_arg]
    proc = subprocess.Popen(emulator, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    result: dict[str, Any] = {"trial": k, "seed": a.seed + k}
    release: dict[str, Any] | None = None
    after: dict[str, Any] = {}
    try:
        assert proc.stdout is not None
        banner = ""
        while "emulated cell" not in banner:  # the emulators are up (pybullet may print a line before)
            line = proc.stdout.readline()
            if not line:
                break
            banner = line
        if "emulated cell" not in banner:
            result.update(error=f"emulator did not start: {banner.strip()} {proc.stdout.read()[-500:]}")
            return result
        out, error, code = _run(a.command, a, work, channel)
        result["exit_code"] = code
        if out is None:
            result.update(error=error)
            return result
        if a.command == "grasp" and a.release:
            after = _snapshot(proc, Path(f"{truth_path}.1"))
            release, error, code = _run("release", a, work, channel)
            result["release_exit_code"] = code
            if release is None:
                result["release_error"] = error
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    steps = out.get("steps", [])
    failed = next((s for s in steps if not s.get("ok")), None)
    final = json.loads(truth_path.read_text()) if truth_path.exists() else {}
    truth = after if (a.command == "grasp" and a.release) else final
    result.update(ok=bool(out.get("ok")), steps=[s["step"] for s in steps],
                  failed_step=None if failed is None else failed["step"],
                  reason=None if failed is None else failed.get("reason"),
                  fault=(out.get("fault") or {}).get("message"), **_loop(out),
                  seat=truth.get("seat_error"), tilt_deg=tilt_deg(truth), pose_error=final.get("pose_error"),
                  physics_lag_ms=final.get("lag_max_ms"), slips=final.get("slips"))
    seat = result["seat"]
    if a.command == "grasp":
        result["really"] = bool(seat and seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG)
    elif a.command == "level":
        result["really"] = result["tilt_deg"] is not None and result["tilt_deg"] <= LEVEL_DEG
    else:
        result["really"] = result["ok"]
    if release is not None or result.get("release_error"):
        r = release or {}
        gone = final.get("seat_error") or {}
        gripper = final.get("gripper") or {}
        # Departed: reported ok, the fingers really open (their open switch) and the tool really off the seat.
        result["release"] = {"ok": bool(r.get("ok")), "error": result.pop("release_error", None),
                             "fault": (r.get("fault") or {}).get("message"), **_loop(r),
                             "tool_from_seat_mm": gone.get("position_mm"),
                             "open_switch": gripper.get("open_switch")}
        result["release"]["really"] = bool(gripper.get("open_switch") and (gone.get("position_mm") or 0.0)
                                           >= DEPARTED_MM)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fraction", type=float, default=0.5, help="pose errors within ± this × Table 3.1")
    ap.add_argument("--command", choices=["grasp", "level", "approach"], default="grasp")
    ap.add_argument("--profile", default="lab-emulated")
    ap.add_argument("--no-release", dest="release", action="store_false",
                    help="grasp only (by default each grasp is followed by `ftgrasp release` on the same cell)")
    ap.add_argument("--opening", action="store_true",
                    help="the gripper with its analog opening (the CiA 401 node's 0x6401), not switches only")
    ap.add_argument("--set", action="append", default=[], metavar="K=V", help="a profile override (repeatable)")
    ap.add_argument("--emulator-arg", action="append", default=[], metavar="ARG",
                    help="an argument for `ftgrasp emulate cell` (repeatable, e.g. --emulator-arg=--realtime)")
    ap.add_argument("--plain-emulator", action="store_true",
                    help="run the emulator without SCHED_FIFO (by default it asks for it, below the loop's priority)")
    ap.add_argument("--timeout", type=float, default=240.0, help="s per command")
    ap.add_argument("--group", type=int, default=200 + os.getpid() % 50,
                    help="third byte of the multicast groups (239.74.G.k)")
    ap.add_argument("--verbose", action="store_true", help="every trial's result too")
    a = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        results = [trial(k, a, Path(tmp)) for k in range(a.trials)]
    wins = [r for r in results if r.get("ok")]
    p99 = [r["lateness_ms_p99"] for r in results if r.get("lateness_ms_p99") is not None]
    report: dict[str, Any] = {
        "command": a.command, "profile": a.profile, "trials": len(results),
        "success_rate": round(len(wins) / len(results), 4) if results else None,
        "false_success": sum(1 for r in wins if not r.get("really")),
        "lateness_ms_p99": max(p99, default=None),
        "lateness_ms_p99_median": float(np.median(p99)) if p99 else None,
        "lateness_ms_max": max((r["lateness_ms_max"] for r in results if r.get("lateness_ms_max") is not None),
                               default=None),
        "overruns": sum(r.get("overruns") or 0 for r in results),
        "tick_io_us_p99_max": max((r["tick_io_us_p99"] for r in results if r.get("tick_io_us_p99") is not None),
                                  default=None),
        "release_success_rate": None, "release_false_success": None,
        "gripper": "opening readout" if a.opening else "switches only",
        "fraction": a.fraction,
        "seat_pos_mm_max": max((r["seat"]["position_mm"] for r in wins if r.get("seat")), default=None),
        "tilt_deg_max": max((r["tilt_deg"] for r in wins if r.get("tilt_deg") is not None), default=None),
        "failures": [{k: r.get(k) for k in ("trial", "seed", "failed_step", "reason", "fault", "error", "pose_error")}
                     for r in results if not r.get("ok")],
        "wall_s_per_trial": round((time.perf_counter() - t0) / max(1, len(results)), 1),
    }
    released = [r["release"] for r in results if "release" in r]
    if released:
        report["release_success_rate"] = round(sum(1 for r in released if r["ok"]) / len(released), 4)
        report["release_false_success"] = sum(1 for r in released if r["ok"] and not r["really"])
        report["failures"] += [{"trial": r["trial"], "seed": r["seed"], "failed_step": "release",
                                "reason": r["release"]["error"], "fault": r["release"]["fault"]}
                               for r in results if "release" in r and not r["release"]["ok"]]
    if a.verbose:
        report["results"] = results
    print(json.dumps(report))


if __name__ == "__main__":
    main()
