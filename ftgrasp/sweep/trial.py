"""One trial of a sweep: a twin session run in whichever process the engine gives it (a Dask worker, or this one),
judged by what the controller reported and, through the report layer, by the twin's truth.

A trial's row is plain values only (it crosses processes and goes into a table). ``ok`` is the controller's own
verdict (every step ok, ending with the command's goal); ``true_ok`` is the truth's (for a grasp: the tool within
0.5 mm and 0.5° of the lug's true seat, the grasp's own criterion; for level: the residual tilt under 0.5°; for an
approach: None). A *false success* is ``ok`` where ``true_ok`` is False: the one outcome a sweep must never show.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

from ftgrasp.sweep.design import Trial
from ftgrasp.sweep.spec import AXES, SweepSpec

SEATED_MM, SEATED_DEG = 0.5, 0.5  # the grasp's criterion (verify): within 0.5 mm and 0.5° of the true seat
LEVEL_DEG = 0.5  # level: flush within 0.5° (the thesis's levelling criterion, thesis-numbers)
GOALS = {"grasp": "verify", "level": "level", "approach": None}
#: The columns of a sweep's table, in order.
COLUMNS = ("row", "key", "probe", "round", "repeat", "seed", "fraction", "fraction_probe",
           *(f"f_{a}" for a in AXES), "dx_mm", "dy_mm", "dz_mm", "rx_deg", "ry_deg", "rz_deg", "parameters",
           "ok", "true_ok", "false_success", "failed_step", "reason", "fault", "seat_position_mm",
           "seat_rotation_deg", "seat_lift_mm", "residual_tilt_deg", "attempts", "steps", "wall_s", "worker", "crashed")


def _body(command: str) -> Any:
    from ftgrasp.strategy.grasp import after_opening, grasp

    if command == "grasp":
        return grasp
    if command == "level":
        from ftgrasp.strategy.level import level

        return lambda session: after_opening(session, level)
    from ftgrasp.strategy.approach import approach

    return lambda session: after_opening(session, approach)


def trial_row(spec: SweepSpec, trial: Trial) -> dict[str, Any]:
    """The row's description of ``trial`` before it runs: its number, key, error, parameters."""
    f = trial.fractions
    row: dict[str, Any] = {c: None for c in COLUMNS}
    row.update(row=trial.row, key=trial.key, probe=trial.probe, round=trial.round, repeat=trial.repeat,
               seed=trial.seed, fraction=max((abs(v) for v in f.values()), default=0.0),
               fraction_probe=abs(f[trial.probe[:2]]) if trial.probe else None,
               parameters=json.dumps(trial.parameters, sort_keys=True, default=str))
    for a in AXES:
        row[f"f_{a}"] = float(f.get(a, 0.0))
        value = float(trial.error.get(a, 0.0))
        row[f"{a}_mm" if a[0] == "d" else f"{a}_deg"] = value * 1e3 if a[0] == "d" else math.degrees(value)
    return row


def run_trial(spec_data: dict[str, Any], trial: Trial, out: str | None = None) -> dict[str, Any]:
    """Run ``trial`` of the sweep ``spec_data`` (a `SweepSpec` as a dict: what crosses to a worker) in this process
    and return its row. Nothing raises: a trial that could not run is a row with ``crashed`` set."""
    from ftgrasp.errors import FtgraspError, SafetyFault
    from ftgrasp.profile import load_profile
    from ftgrasp.report import Report
    from ftgrasp.session import Session

    spec = SweepSpec.model_validate(spec_data)
    row = trial_row(spec, trial)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="ftgrasp-trial-"))
    steps: list[Any] = []
    measured: dict[str, Any] = {}
    try:
        profile = load_profile(spec.profile, trial.overrides(spec))
        if spec.trial is not None:  # a trial of the sweep's own (a bench's): it judges itself
            row.update(_own_trial(spec.trial)(profile, str(folder)))
            row["false_success"] = bool(row.get("ok") and row.get("true_ok") is False)
            return row
        session = Session(profile, spec.command, out=folder)
        report = Report(session)
        try:
            with contextlib.suppress(SafetyFault), session:
                steps = _body(spec.command)(session)
                measured = report.measure()
        finally:
            steps = steps or list(session.steps)
        fault = session.summary().get("fault")
        row["fault"] = None if fault is None else _line(str(fault.get("message", fault) if isinstance(fault, dict)
                                                             else fault))
    except FtgraspError as exc:
        row["fault"] = _line(str(exc))
    except Exception as exc:  # a trial's crash is a row, never a lost sweep
        row["crashed"] = _line(f"{type(exc).__name__}: {exc}")
    finally:
        if out is None or not spec.keep_sessions:
            shutil.rmtree(folder, ignore_errors=True)
        row["wall_s"] = round(time.perf_counter() - t0, 3)
    if spec.trial is None or row["crashed"] is not None or row["fault"] is not None:
        _judge(row, spec.command, steps, measured)
    return row


def _line(text: str, limit: int = 300) -> str:
    """``text`` on one line (its lines joined by "; "), at most ``limit`` characters."""
    out = "; ".join(part.strip() for part in text.splitlines() if part.strip())
    return out if len(out) <= limit else out[: limit - 3] + "..."


def _lift(steps: list[Any]) -> float | None:
    """verify's seat lift (mm): how far the tool rose from the contact as the fingers drew the lug in."""
    if not steps or steps[-1].step != "verify":
        return None
    value = steps[-1].evidence.get("seat_lift_mm")
    return None if value is None else float(value)


def _own_trial(path: str) -> Any:
    import importlib

    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def _judge(row: dict[str, Any], command: str, steps: list[Any], measured: dict[str, Any]) -> None:
    from ftgrasp.strategy.approach import RETRY_END, final_attempt

    goal = GOALS[command]
    last = final_attempt(steps)  # after a retry, the attempt that followed it decides
    ok = (bool(last) and all(s.ok for s in last) and row["fault"] is None and row["crashed"] is None
          and (goal is None or last[-1].step == goal))
    failed = None if ok else next((s for s in last if not s.ok), None) or next((s for s in steps if not s.ok), None)
    seat = measured.get("seat_error")
    tilt = measured.get("residual_tilt_deg")
    true_ok: bool | None = None
    if command == "grasp" and seat is not None:
        true_ok = seat["position_mm"] <= SEATED_MM and seat["rotation_deg"] <= SEATED_DEG
    elif command == "grasp" and measured:  # off the lug: no seat
        true_ok = False
    elif command == "level" and tilt is not None:
        true_ok = float(tilt) <= LEVEL_DEG
    row.update(ok=ok, true_ok=true_ok, false_success=bool(ok and true_ok is False),
               failed_step=None if failed is None else failed.step,
               reason=None if failed is None else _line(str(failed.reason)),
               seat_position_mm=None if seat is None else float(seat["position_mm"]),
               seat_rotation_deg=None if seat is None else float(seat["rotation_deg"]),
               residual_tilt_deg=None if tilt is None else float(tilt),
               seat_lift_mm=_lift(steps),
               attempts=1 + sum(1 for s in steps if s.step == RETRY_END and s.ok),
               steps=json.dumps([s.step for s in steps]))
