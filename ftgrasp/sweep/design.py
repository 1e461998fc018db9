"""A sweep's trials from its spec: the design's points (fractions of each axis's bound) times the parameters'
combinations times the repeats, numbered in a fixed order so that a resumed sweep finds the same trial under the
same number. Bisection is sequential: `bisection_rounds` replays the rows already run and says what to run next.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftgrasp.sweep.spec import AXES, Design, SweepSpec, _si


@dataclass(frozen=True)
class Trial:
    """One twin session of a sweep: ``row`` (its number), the pose error as fractions of each bound and in SI,
    the profile values it sets, its noise seed, and for bisection the axis, sign and round it belongs to."""

    row: int
    fractions: dict[str, float]
    error: dict[str, float]
    parameters: dict[str, Any] = field(default_factory=dict)
    repeat: int = 0
    seed: int = 0
    probe: str | None = None  # bisect: "dx+", "rz-", ...
    round: int = 0

    @property
    def key(self) -> str:
        """What the trial is, independent of its number: resuming matches rows on it."""
        body = {"f": {k: round(v, 9) for k, v in sorted(self.fractions.items())}, "p": self.parameters,
                "r": self.repeat, "probe": self.probe, "round": self.round}
        return hashlib.sha1(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def overrides(self, spec: SweepSpec) -> list[str]:
        """The profile overrides that make this trial (after the spec's own ``set``)."""
        out = list(spec.set)
        out += [f"drivers.ft.options.scene.error.{axis}={value!r}" for axis, value in self.error.items()]
        out.append(f"drivers.ft.options.seed={self.seed}")
        out += [f"{key}={value}" for key, value in self.parameters.items()]
        return out

    def command_line(self, spec: SweepSpec) -> str:
        """The ``ftgrasp`` command that runs this trial on its own."""
        parts = ["ftgrasp", spec.command, "--profile", spec.profile]
        for override in self.overrides(spec):
            parts += ["--set", _quote(override)]
        return " ".join(parts)


def _quote(text: str) -> str:
    return text if all(c.isalnum() or c in "._=-+/:" for c in text) else "'" + text.replace("'", "'\\''") + "'"


def design_points(design: Design) -> list[dict[str, float]]:
    """The design's points as fractions per axis (not for ``bisect``, which `bisection_rounds` drives)."""
    axes = design.axes
    if design.kind == "corners":
        out: list[dict[str, float]] = []
        for fraction in design.fractions or [design.fraction]:
            for signs in itertools.product((1.0, -1.0), repeat=len(axes)):
                out.append({str(a): s * fraction for a, s in zip(axes, signs, strict=True)})
        return out
    if design.kind == "grid":
        levels = np.linspace(-design.fraction, design.fraction, design.levels)
        return [{a: float(v) for a, v in zip(axes, combo, strict=True)}
                for combo in itertools.product(levels, repeat=len(axes))]
    if design.kind in ("uniform", "lhs", "sobol"):
        unit = _unit_cube(design.kind, design.n, len(axes), design.seed)
        box = (2.0 * unit - 1.0) * design.fraction
        return [{a: float(v) for a, v in zip(axes, row, strict=True)} for row in box]
    if design.kind == "points":
        return [dict(p) for p in design.points]  # in SI with units: `trials` converts
    raise ValueError(f"design kind {design.kind!r} has no fixed points")


def _unit_cube(kind: str, n: int, d: int, seed: int) -> Any:
    if kind == "uniform":
        return np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, d))
    from scipy.stats import qmc

    if kind == "lhs":
        return qmc.LatinHypercube(d=d, seed=seed).random(n)
    sampler = qmc.Sobol(d=d, scramble=True, seed=seed)
    m = math.ceil(math.log2(max(n, 1)))
    return sampler.random_base2(m)[:n] if 2**m == n else sampler.random(n)


def _combinations(parameters: Mapping[str, list[Any]]) -> list[dict[str, Any]]:
    if not parameters:
        return [{}]
    keys = list(parameters)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(parameters[k] for k in keys))]


def trials(spec: SweepSpec) -> list[Trial]:
    """Every trial of a fixed design, numbered from 0 (point-major, then parameters, then repeats)."""
    bounds = spec.bounds_si()
    out: list[Trial] = []
    for point in design_points(spec.design):
        if spec.design.kind == "points":
            error = {a: _si(a, v, f"design.points.{a}") for a, v in point.items()}
            fractions = {a: error[a] / bounds[a] for a in error}
        else:
            fractions = point
            error = {a: f * bounds[a] for a, f in fractions.items()}
        for parameters in _combinations(spec.parameters):
            for repeat in range(spec.repeats):
                row = len(out)
                out.append(Trial(row, fractions, error, parameters, repeat, spec.seed + row))
    return out


# --- bisection ------------------------------------------------------------------------------------------------
def probes(design: Design) -> list[str]:
    return [f"{a}{s}" for a in design.axes for s in "+-"]


def bisection_rounds(spec: SweepSpec, done: Iterable[Mapping[str, Any]]) -> tuple[list[Trial], dict[str, Any]]:
    """The trials a ``bisect`` design still needs now, given the rows already run (any order, any subset), and
    the state: per probe (axis and sign) its bracket [succeeds, fails] so far. No trials: the bisection is done.

    Round 0 runs both ends of every probe (``low`` must succeed, ``high`` must not); round k ≥ 1 the midpoint of
    the bracket the earlier rounds left, ``steps`` rounds in all. A round decides only once every one of its
    trials (each repeat) has a row, and succeeds only if every one succeeded; a round cut short by a stop is
    completed first. A trial's row number, and so its noise seed, is fixed by what it is — (round, probe, end,
    repeat) — never by when it ran, so a resumed bisection runs exactly the trials it would have."""
    d = spec.design
    bounds = spec.bounds_si()
    names = probes(d)
    reps = spec.repeats
    rows: dict[tuple[str, int, float], list[Mapping[str, Any]]] = {}
    for r in done:
        if r.get("probe"):
            rows.setdefault((str(r["probe"]), int(r["round"]), round(float(r["fraction_probe"]), 9)), []).append(r)
    state: dict[str, Any] = {}
    out: list[Trial] = []

    def want(probe: str, k: int, end: int, fraction: float) -> bool | None:
        """Whether the round's trials at ``fraction`` all succeeded (None: some not run yet, now pending)."""
        got = rows.get((probe, k, round(fraction, 9)), [])
        have = {int(r.get("repeat") or 0) for r in got}
        missing = [rep for rep in range(reps) if rep not in have]
        if missing:
            axis, sign = probe[:2], 1.0 if probe[2] == "+" else -1.0
            p_index = names.index(probe)
            for rep in missing:
                row = ((k * len(names) + p_index) * 2 + end) * reps + rep
                out.append(Trial(row, {axis: sign * fraction}, {axis: sign * fraction * bounds[axis]}, {}, rep,
                                 spec.seed + row, probe, k))
            return None
        return all(_success(r) for r in got)

    for probe in names:
        lo, hi = d.low, d.high
        ok_low, ok_high = want(probe, 0, 0, lo), want(probe, 0, 1, hi)
        if ok_low is None or ok_high is None:
            state[probe] = {"low": lo, "high": hi, "status": "bracketing"}
            continue
        if not ok_low:
            state[probe] = {"low": None, "high": lo, "status": "fails at low"}
            continue
        if ok_high:
            state[probe] = {"low": hi, "high": None, "status": "succeeds at high"}
            continue
        status = "done"
        for k in range(1, d.steps + 1):
            mid = 0.5 * (lo + hi)
            ok = want(probe, k, 0, mid)
            if ok is None:
                status = "bisecting"
                break
            lo, hi = (mid, hi) if ok else (lo, mid)
        state[probe] = {"low": lo, "high": hi, "status": status}
    return out, state


def _success(row: Mapping[str, Any]) -> bool:
    """A trial that counts as a success: reported done and, where the twin's truth says, truly so."""
    return bool(row.get("ok")) and row.get("true_ok") is not False


def tolerance(state: Mapping[str, Any], axis: str) -> dict[str, float | None]:
    """The measured single-axis tolerance (fractions) from a finished bisection: per sign the largest fraction
    known to succeed."""
    return {sign: (state.get(f"{axis}{sign}") or {}).get("low") for sign in "+-"}


AXIS_ORDER = AXES
