"""Levelling on the twin's block from tilts up to 80 % of Table 3.1's rotation bounds (8.9° about X, 5.0°
about Y), with gravity compensation of the tool on (its payload as `ftgrasp calibrate` identifies it) and off
(bias only, as on the testbed). Prints one JSON object: the largest residual tilt against the true block top
each way, and the drift of the rotation point the thesis saw in 6.5.4, measured two ways:

- ``pivot_drift_mm``: how far the tool point the first stage turned about (the identified contact point) moved
  in the base frame between the first and last tick of that turn, from the measured tool poses — what an
  observer watching the plate sees;
- ``pivot_shift_mm``: how far the readings put the rotation point off that point, at the end of the turn:
  |Δt_xy| / F_n, Δt the torque about the point the uncompensated change of the tool's weight adds (the weight
  at the logged orientation minus the weight at the bias, from the tool the twin really carries) and F_n the
  pressing force read at that tick: where a re-identification of the contact from those readings would put it.
  With compensation on it is zero by construction here (the compensator is given the twin's true tool), so
  only the uncompensated runs report it.

The same trials run a second time with a heavier tool (``HEAVY``, printed under ``heavy_tool``): the twin's
default tool is 1 kg with its centre of mass on the tool axis 72 mm above the face, whose weight turns the
torque about the face by only 0.11 N·m at 8.9°.

    python bench/level_residual.py [--trials 10] [--seed 1] [--no-heavy]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from typing import Any

import numpy as np

from ftgrasp import spatial
from ftgrasp.profile import load_profile
from ftgrasp.record import read_session
from ftgrasp.report import residual_tilt_deg
from ftgrasp.sensing.gravity import Payload, gravity_wrench
from ftgrasp.session import Session
from ftgrasp.strategy.level import level

#: the twin's default tool (drivers.twin.options.TwinSensorOptions) as calibrate finds it on the twin
TOOL = {"mass": 1.0, "com": (0.0, 0.0, 0.090)}
#: a heavier gripper: 2 kg (the PUMA's 5 lb payload limit is 2.27 kg) with its mass just below the sensor,
#: 122 mm above the face; comp runs compensate it with its true payload
HEAVY = {"mass": 2.0, "com": (0.0, 0.0, 0.040)}


def _tool_overrides(tool: dict[str, Any], compensate: bool, twin_tool: bool) -> list[str]:
    com = ", ".join(f"{v * 1e3:g} mm" for v in tool["com"])
    out = [f"drivers.ft.options.tool_mass={tool['mass']} kg", f"drivers.ft.options.tool_com=[{com}]"]
    out = out if twin_tool else []
    if compensate:
        return [*out, f"payload.mass={tool['mass']} kg", f"payload.com=[{com}]"]
    return [*out, "gravity.compensate=false"]


def _pivot(log: Any, k: int, point: np.ndarray) -> np.ndarray:
    """The tool point ``point`` (S) in the start tool frame at log row ``k``, from the measured pose."""
    t = np.array([log.columns[f"ms_{a}"][k] for a in ("x", "y", "z")])
    r = np.array([log.columns[f"ms_{a}"][k] for a in ("rx", "ry", "rz")])
    out: np.ndarray = spatial.exp_so3(r) @ point + t
    return out


def _sensor_R(s: Session, log: Any, k: int) -> np.ndarray:
    """The sensor's orientation in the base at log row ``k``, from the measured tool pose."""
    r = np.array([log.columns[f"ms_{a}"][k] for a in ("rx", "ry", "rz")])
    R: np.ndarray = s.tool_start[:3, :3] @ spatial.exp_so3(r) @ s.E_inv[:3, :3] @ s.flange_to_sensor[:3, :3]
    return R


def trial(rx: float, ry: float, compensate: bool, out: str, tool: dict[str, Any] = TOOL,
          twin_tool: bool = False) -> dict[str, Any]:
    """One levelling run: residual tilt (deg), pivot drift and shift (m), all steps ok."""
    overrides = ["drivers.ft.options.scene.name=block", f"drivers.ft.options.scene.error.rx={rx} deg",
                 f"drivers.ft.options.scene.error.ry={ry} deg"]
    overrides += _tool_overrides(tool, compensate, twin_tool)
    profile = load_profile("twin", overrides)
    with Session(profile, "level", out=out) as s:
        steps = level(s)
        tilt = residual_tilt_deg(s)
    ok = bool(steps) and all(st.ok for st in steps) and steps[-1].step == "level" and steps[-1].reason == "level"
    ident = next((st for st in steps if st.step == "identify"), None)
    turned = any(st.step == "turn" for st in steps)
    drift = shift = 0.0
    if ok and turned and ident is not None and s.folder is not None:
        point = np.array(ident.evidence["point_mm"]) / 1e3
        log = read_session(s.folder)
        rows = np.flatnonzero(np.array(log.motion) == "level")  # the turn about the contact point
        drift = float(np.linalg.norm(_pivot(log, rows[-1], point) - _pivot(log, rows[0], point)))
        # The weight change the bias does not hold, at the turn's last tick, moved to the contact point.
        k = int(rows[-1])
        dt = np.zeros(3)
        if not compensate:  # compensation subtracts the payload it is given: here the twin's tool itself
            bias_k = int(np.flatnonzero(np.array(log.motion) == "hold")[0])
            true = Payload(tool["mass"], np.array(tool["com"]))
            d = gravity_wrench(true, _sensor_R(s, log, k)) - gravity_wrench(true, _sensor_R(s, log, bias_k))
            w = s.pipeline.X_tool @ d                     # from the sensor frame to S, torque about S
            dt = w[3:] - np.cross(point, w[:3])           # about the contact point
        fn = -log.columns["w_fz"][k]
        shift = math.hypot(float(dt[0]), float(dt[1])) / fn if fn > 0 else math.nan
    return {"tilt": tilt if tilt is not None else math.nan, "drift": drift, "shift": shift, "ok": ok}


def run(tilts: list[tuple[float, float]], tool: dict[str, Any], twin_tool: bool) -> dict[str, Any]:
    res: dict[bool, list[dict[str, Any]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as out:
        for rx, ry in tilts:
            for comp in (True, False):
                res[comp].append(trial(rx, ry, comp, out, tool, twin_tool))

    def worst(comp: bool, key: str, scale: float = 1.0) -> float:
        return round(max((r[key] for r in res[comp] if math.isfinite(r[key])), default=math.nan) * scale, 4)
    return {"residual_deg_max_comp": worst(True, "tilt"), "residual_deg_max_nocomp": worst(False, "tilt"),
            "pivot_drift_mm_comp": worst(True, "drift", 1e3), "pivot_drift_mm_nocomp": worst(False, "drift", 1e3),
            "pivot_shift_mm_nocomp": worst(False, "shift", 1e3),
            "succeeded_comp": sum(r["ok"] for r in res[True]), "succeeded_nocomp": sum(r["ok"] for r in res[False])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-heavy", action="store_true", help="skip the second series with the heavier tool")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    tilts = [(rng.uniform(-8.9, 8.9), rng.uniform(-5.0, 5.0)) for _ in range(a.trials)]
    result: dict[str, Any] = {"trials": a.trials, **run(tilts, TOOL, False)}
    if not a.no_heavy:
        result["heavy_tool"] = {"set": _tool_overrides(HEAVY, False, True)[:2], **run(tilts, HEAVY, True)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
