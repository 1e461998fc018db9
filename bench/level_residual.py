"""Levelling on the twin's block from tilts up to 80 % of Table 3.1's rotation bounds (8.9° about X, 5.0°
about Y), with gravity compensation of the 1 kg tool on (its payload as `ftgrasp calibrate` identifies it)
and off (bias only, as on the testbed). Prints one JSON object: the largest residual tilt against the true
block top each way, and how far the pivot — the tool point at the identified contact — moved in the base
frame while the tool turned about it (the drift the thesis saw in 6.5.4).

    python bench/level_residual.py [--trials 10] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np

from ftgrasp import spatial
from ftgrasp.profile import load_profile
from ftgrasp.record import read_session
from ftgrasp.session import Session
from ftgrasp.strategy.level import level, residual_tilt_deg

PAYLOAD = ["payload.mass=1.0 kg", "payload.com=[0 mm, 0 mm, 90 mm]"]  # what calibrate finds on the twin


def trial(rx: float, ry: float, compensate: bool, out: str) -> tuple[float, float, bool]:
    """One levelling run: (residual tilt deg, pivot drift m, all steps ok)."""
    overrides = [f"twin.error.rx={rx} deg", f"twin.error.ry={ry} deg"]
    overrides += PAYLOAD if compensate else ["gravity.compensate=false"]
    with Session(load_profile("twin", overrides), "level", out=out) as s:
        steps = level(s)
        tilt = residual_tilt_deg(s)
    ok = bool(steps) and all(st.ok for st in steps) and steps[-1].reason == "level"
    ident = next((st for st in steps if st.step == "identify"), None)
    drift = 0.0
    if ok and ident is not None and s.folder is not None:
        point = np.array(ident.evidence["point_mm"]) / 1e3
        log = read_session(s.folder)
        rows = np.flatnonzero(np.array(log.motion) == "level")
        ends = []
        for k in (rows[0], rows[-1]):  # the measured tool pose relative to the start, first and last tick
            t = np.array([log.columns[f"ms_{a}"][k] for a in ("x", "y", "z")])
            r = np.array([log.columns[f"ms_{a}"][k] for a in ("rx", "ry", "rz")])
            ends.append(spatial.exp_so3(r) @ point + t)
        drift = float(np.linalg.norm(ends[1] - ends[0]))
    return (tilt if tilt is not None else float("nan")), drift, ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    tilts = [(rng.uniform(-8.9, 8.9), rng.uniform(-5.0, 5.0)) for _ in range(a.trials)]
    res: dict[bool, list[tuple[float, float, bool]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as out:
        for rx, ry in tilts:
            for comp in (True, False):
                res[comp].append(trial(rx, ry, comp, out))

    def worst(comp: bool, i: int) -> float:
        return round(max(r[i] for r in res[comp]), 4)
    print(json.dumps({"trials": a.trials, "residual_deg_max_comp": worst(True, 0),
                      "residual_deg_max_nocomp": worst(False, 0),
                      "pivot_drift_mm_comp": round(worst(True, 1) * 1e3, 3),
                      "pivot_drift_mm_nocomp": round(worst(False, 1) * 1e3, 3),
                      "succeeded_comp": sum(r[2] for r in res[True]),
                      "succeeded_nocomp": sum(r[2] for r in res[False])}))


if __name__ == "__main__":
    main()
