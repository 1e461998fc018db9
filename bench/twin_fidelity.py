"""How close the twin's sensor model comes to the testbed's measured behaviour (thesis 6.5.1-6.5.2).

Prints one JSON object:

- ``noise_ftu_3_6`` / ``noise_ftu_18`` (window filter on) and ``..._unfiltered`` (``window_filter: false``): the
  peak |δFz| (sensor Z = the approach axis, after the bias) in FTU of the samples the sensor delivers during a
  free-space move of ``--seconds`` along the tool's −Z (up, away from the block) from rest, start spike included
  (thesis Figs. 6-3 to 6-7: the LSI-11's samples, not further filtered);
- ``guarded_overshoot_pct``: a guarded move (constant 3.6 mm/s along tool Z until |δFz| ≥ 50 FTU, then stop)
  onto the block; (peak δFz − threshold) / threshold × 100 (thesis: about 500 %);
- ``static_weight_error_pct``: |‖mean F‖ − m·g| / m·g over 1 s at rest, ideal and testbed model.

Usage: ``python bench/twin_fidelity.py [--stiffness 2e5] [--seconds 5] [--set key=value ...]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ftgrasp.control.base import Finished, Motion, Step, Tick
from ftgrasp.profile import load_profile
from ftgrasp.session import Hold, Session

Array = NDArray[np.float64]
FTU = 1.3901
G = 9.80665


class Drive(Motion):
    """Constant speed along the tool's Z (``speed`` < 0: up) until ``stop()`` says so or the budget ends."""

    name = "drive"

    def __init__(self, speed: float, max_ticks: int, stop: Any = None) -> None:
        super().__init__(max_ticks)
        self.speed = speed
        self.stop = stop

    def _step(self, tick: Tick) -> Step | Finished:
        if self.stop is not None and self.stop():
            return Finished("threshold", True, {"ticks": tick.index})
        return Step(np.array([0.0, 0.0, self.speed * tick.dt]), np.zeros(3))


def _profile(extra: list[str]) -> Any:
    return load_profile("twin", ["drivers.ft.options.scene.name=block", *extra])


def free_space_noise(speed: float, seconds: float, extra: list[str]) -> float:
    """Peak |δFz| (FTU) of the delivered samples during a move up at ``speed`` (m/s) from rest."""
    with tempfile.TemporaryDirectory() as out, Session(_profile(extra), "bench", out=out) as s:
        bias = s.take_bias()
        peak = 0.0

        def collect(w: Array, flange: Array) -> None:
            nonlocal peak
            peak = max(peak, abs(float(w[2] - bias[2])))

        s.run(Drive(-speed, round(seconds / s.profile.loop.period)), on_sample=collect)
    return peak / FTU


def guarded_overshoot(speed: float, threshold_ftu: float, extra: list[str]) -> dict[str, float]:
    """A guarded move onto the block: the overshoot (%) of the delivered δFz and of the true contact force."""
    threshold = threshold_ftu * FTU
    with tempfile.TemporaryDirectory() as out, Session(_profile(extra), "bench", out=out) as s:
        bias = s.take_bias()
        world = s.context.shared["twin.world"]
        state = {"f": 0.0, "peak": 0.0, "true": 0.0}

        def collect(w: Array, flange: Array) -> None:
            f = abs(float(w[2] - bias[2]))
            state["f"] = f
            state["peak"] = max(state["peak"], f)
            state["true"] = max(state["true"], float(np.linalg.norm(world.tool_contact_force())))  # type: ignore[union-attr]

        s.run(Drive(speed, round(15.0 / s.profile.loop.period), stop=lambda: state["f"] >= threshold),
              on_sample=collect)
        s.run(Hold(40), on_sample=collect)
    return {"sensor": (state["peak"] - threshold) / threshold * 100.0,
            "true_contact": (state["true"] - threshold) / threshold * 100.0}


def static_weight_error(model: str, extra: list[str]) -> float:
    """|‖mean F‖ − m·g| / m·g (%) over 1 s at rest."""
    acc: list[Array] = []
    with tempfile.TemporaryDirectory() as out, Session(_profile([f"drivers.ft.options.model={model}", *extra]),
                                                       "bench", out=out) as s:
        s.run(Hold(round(1.0 / s.profile.loop.period)), on_sample=lambda w, f: acc.append(w[:3].copy()))
        mass = float(s.ft.options.tool_mass)  # type: ignore[attr-defined]
    return abs(float(np.linalg.norm(np.mean(acc, axis=0))) - mass * G) / (mass * G) * 100.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stiffness", default="3e6", help="block contact stiffness (N/m, units accepted)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--set", action="append", default=[], help="extra profile overrides")
    a = ap.parse_args()
    nofilter = ["drivers.ft.options.testbed.window_filter=false"]
    # The overshoot is what is measured: the force ceiling (400 N) is raised out of its way, past the envelope's
    # bound for it (widened on purpose: docs/envelope.md); nothing closes on the stiff block, so the closing
    # motion's loop gain against it is not checked either.
    overshoot = guarded_overshoot(0.0036, 50.0, [f"drivers.ft.options.scene.stiffness={a.stiffness}",
                                                 "envelope.widen=[limits.max_force, motions.grasp.force_gain]",
                                                 "limits.max_force=2000 N", *a.set])
    result = {
        "noise_ftu_3_6": free_space_noise(0.0036, a.seconds, a.set),
        "noise_ftu_18": free_space_noise(0.018, a.seconds, a.set),
        "noise_ftu_3_6_unfiltered": free_space_noise(0.0036, a.seconds, nofilter + a.set),
        "noise_ftu_18_unfiltered": free_space_noise(0.018, a.seconds, nofilter + a.set),
        "guarded_overshoot_pct": overshoot["sensor"],
        "guarded_overshoot_true_contact_pct": overshoot["true_contact"],
        "block_stiffness": float(a.stiffness),
        "static_weight_error_pct": {"ideal": static_weight_error("ideal", a.set),
                                    "testbed": static_weight_error("testbed", a.set)},
    }
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in result.items()}))


if __name__ == "__main__":
    main()
