"""A sweep's specification (``ftgrasp sweep SPEC.yaml``): which command, on which profile, over which design.

A sweep runs one twin session per trial. A trial is a point of the *design* — the fixture's pose error on the
axes ``dx dy dz rx ry rz``, each as a fraction of its bound (by default the thesis's Table 3.1 tolerances, the
largest single-axis error the finger and lug design takes) — times a combination of *parameters* (profile values,
full factorial), times ``repeats`` noise seeds. Trial ``k`` draws its sensor noise from ``seed + k``.

Designs (``design.kind``):

- ``corners``: every sign combination of ± ``fraction`` on ``axes`` (2ⁿ points; with ``fractions``, each);
- ``grid``: ``levels`` evenly spaced fractions in [-``fraction``, +``fraction``] per axis, full factorial;
- ``uniform``: ``n`` points uniform in the box ± ``fraction`` (numpy's generator, ``design.seed``);
- ``lhs`` / ``sobol``: ``n`` Latin hypercube or scrambled Sobol points in the box (`scipy.stats.qmc`);
- ``points``: the listed errors (``points: [{dx: 3 mm, rz: 2 deg}, ...]``, quantities with units);
- ``bisect``: per axis and sign, the largest fraction that still succeeds, found by bisection between
  ``low`` (which must succeed) and ``high`` (which must not), ``steps`` halvings; the other axes at zero.

A fraction outside ± 1 is an error outside the bound: ``fraction: 1.5`` probes where the design guarantees no grasp
(a success there must still be a true one).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator

from ftgrasp.errors import ConfigError, UnitError
from ftgrasp.quantities import CountsAreNumbers
from ftgrasp.units import to_si

Axis = Literal["dx", "dy", "dz", "rx", "ry", "rz"]
AXES: tuple[Axis, ...] = ("dx", "dy", "dz", "rx", "ry", "rz")
INCH = 0.0254
#: Thesis Table 3.1 (SI): the largest single-axis error the finger/lug design tolerates (0.37 in, 0.34 in, 0.25 in,
#: 11.1°, 6.3°, 8.6°). The twin's lug is built to it (drivers/twin/options.py ``table_3_1``).
TABLE_3_1 = {"dx": 0.37 * INCH, "dy": 0.34 * INCH, "dz": 0.25 * INCH,
             "rx": math.radians(11.1), "ry": math.radians(6.3), "rz": math.radians(8.6)}
COMMANDS = ("grasp", "level", "approach")
MAX_TRIALS = 100_000


def _si(axis: str, value: Any, where: str) -> float:
    """An error on ``axis`` in SI (m or rad) from a quantity with a unit (``3 mm``, ``2 deg``) or a plain SI number."""
    kind = "length" if axis[0] == "d" else "angle"
    try:
        return float(to_si(value, kind, where))
    except UnitError as exc:
        raise ValueError(str(exc)) from None


class Design(CountsAreNumbers):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    kind: Literal["corners", "grid", "uniform", "lhs", "sobol", "points", "bisect"]
    axes: list[Axis] = Field(default_factory=lambda: list(AXES))
    fraction: float = Field(0.5, gt=0.0, le=5.0, description="the box's half width, as a fraction of each bound")
    fractions: list[float] | None = Field(None, description="corners: one set of corners at each of these")
    levels: int = Field(3, ge=2, le=50, description="grid: points per axis")
    n: int = Field(16, ge=1, le=MAX_TRIALS, description="uniform / lhs / sobol: how many points")
    seed: int = Field(1, ge=0, lt=2**32, description="uniform / lhs / sobol: the draw's seed")
    points: list[dict[str, Any]] = Field(default_factory=list, description="points: errors with units")
    low: float = Field(0.0, ge=0.0, le=5.0, description="bisect: a fraction that succeeds")
    high: float = Field(2.0, gt=0.0, le=5.0, description="bisect: a fraction that fails")
    steps: int = Field(5, ge=1, le=20, description="bisect: halvings of [low, high]")

    @field_validator("axes")
    @classmethod
    def _distinct(cls, axes: list[Axis]) -> list[Axis]:
        if not axes:
            raise ValueError("name at least one axis (dx dy dz rx ry rz)")
        if len(set(axes)) != len(axes):
            raise ValueError(f"an axis is named twice: {axes}")
        return axes

    @field_validator("fractions")
    @classmethod
    def _fractions(cls, values: list[float] | None) -> list[float] | None:
        if values is not None and (not values or any(not (0.0 < v <= 5.0) for v in values)):
            raise ValueError("fractions: each must be above 0 and at most 5")
        return values

    @field_validator("points")
    @classmethod
    def _points(cls, points: list[dict[str, Any]]) -> list[dict[str, Any]]:
        for i, point in enumerate(points):
            unknown = sorted(set(point) - set(AXES))
            if unknown:
                raise ValueError(f"points[{i}]: unknown axis {unknown[0]!r}; axes are {' '.join(AXES)}")
            for axis, value in point.items():
                _si(axis, value, f"points[{i}].{axis}")
        return points

    @model_validator(mode="after")
    def _consistent(self) -> Design:
        if self.kind == "points":
            # No further out than any other design may go (5 × a bound): beyond it the error is a unit slip.
            for i, point in enumerate(self.points):
                for axis, value in point.items():
                    if abs(_si(axis, value, f"points[{i}].{axis}")) > 5.0 * TABLE_3_1[axis]:
                        raise ValueError(f"points[{i}].{axis}: {value} is more than 5 × Table 3.1's bound")
        if self.kind == "points" and not self.points:
            raise ValueError("kind points: list the errors under points")
        if self.kind == "bisect" and self.low >= self.high:
            raise ValueError(f"bisect: low ({self.low}) must be below high ({self.high})")
        if self.kind == "corners" and 2 ** len(self.axes) * len(self.fractions or [self.fraction]) > MAX_TRIALS:
            raise ValueError("corners: too many points")
        if self.kind == "grid" and self.levels ** len(self.axes) > MAX_TRIALS:
            raise ValueError(f"grid: {self.levels}^{len(self.axes)} points is more than {MAX_TRIALS}")
        return self


class SweepSpec(CountsAreNumbers):
    """What ``SPEC.yaml`` holds (see the module doc)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: str = Field("sweep", min_length=1, max_length=100, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
                      description="the sweep's name, also its default folder sweeps/NAME: letters, digits, _ . -")
    command: Literal["grasp", "level", "approach"] = "grasp"
    profile: str = "twin"
    set: list[str] = Field(default_factory=list, description="profile overrides for every trial (KEY.PATH=VALUE)")
    design: Design
    parameters: dict[str, list[Any]] = Field(default_factory=dict,
                                             description="profile values swept, full factorial: KEY.PATH: [values]")
    repeats: int = Field(1, ge=1, le=1000, description="noise seeds per point")
    seed: int = Field(1, ge=0, lt=2**31, description="trial k's sensor noise seed is seed + k")
    bounds: dict[str, Any] = Field(default_factory=dict,
                                   description="the error bounds fractions count in (default Table 3.1), with units")
    table: Literal["parquet", "csv"] = "parquet"
    keep_sessions: bool = Field(False, description="keep each trial's session folder (its log and figures)")
    trial: str | None = Field(None, pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
                              description="a trial of one's own instead of the command: MODULE:FUNCTION, called "
                                          "with (profile, out) and returning the row's verdict (ok, true_ok, "
                                          "failed_step, reason, seat_position_mm, ...); importable on every worker")

    @field_validator("set")
    @classmethod
    def _overrides(cls, values: list[str]) -> list[str]:
        for v in values:
            if "=" not in v:
                raise ValueError(f"set: {v!r} is not KEY.PATH=VALUE")
        return values

    @field_validator("parameters")
    @classmethod
    def _parameters(cls, values: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, options in values.items():
            if not options:
                raise ValueError(f"parameters.{key}: give at least one value")
        return values

    @field_validator("bounds")
    @classmethod
    def _bounds(cls, values: dict[str, Any]) -> dict[str, Any]:
        for axis, value in values.items():
            if axis not in AXES:
                raise ValueError(f"bounds: unknown axis {axis!r}; axes are {' '.join(AXES)}")
            if _si(axis, value, f"bounds.{axis}") <= 0.0:
                raise ValueError(f"bounds.{axis}: must be above zero")
        return values

    @model_validator(mode="after")
    def _size(self) -> SweepSpec:
        d = self.design
        if d.kind == "bisect" and self.parameters:
            raise ValueError("bisect: one bisection per profile; sweep parameters with another design, or run a "
                             "bisection per value (set)")
        points = {"corners": 2 ** len(d.axes) * len(d.fractions or [d.fraction]), "grid": d.levels ** len(d.axes),
                  "points": len(d.points), "bisect": 2 * len(d.axes) * (2 + d.steps)}.get(d.kind, d.n)
        combos = math.prod(len(v) for v in self.parameters.values()) if self.parameters else 1
        total = points * combos * self.repeats
        if total > MAX_TRIALS:
            raise ValueError(f"{points} points × {combos} parameter combinations × {self.repeats} repeats is "
                             f"{total} trials, more than {MAX_TRIALS}")
        return self

    def bounds_si(self) -> dict[str, float]:
        """The bound of each axis (m, rad): ``bounds`` where given, Table 3.1 elsewhere."""
        out = dict(TABLE_3_1)
        for axis, value in self.bounds.items():
            out[axis] = _si(axis, value, f"bounds.{axis}")
        return out


def load_spec(path: str | Path) -> SweepSpec:
    """``path`` read and checked; anything wrong is one `ConfigError` line naming the file and the field."""
    p = Path(path)
    data = read_yaml_file(p, "sweep spec")
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: a sweep spec is a mapping (name, command, design, ...)")
    return spec_from_dict(data, str(p))


def read_yaml_file(path: Path, kind: str) -> Any:
    """The YAML document of the ``kind`` file ``path``, read as profiles are (`ftgrasp.profile.read_limited`, then
    its loader's budget: depth, aliases, nodes, no duplicate key); anything wrong is one `ConfigError` line."""
    from ftgrasp.profile import read_limited, safe_load

    try:
        return safe_load(read_limited(path, kind), str(path), kind=kind)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" line {mark.line + 1}:" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}:{at} YAML: {problem}") from None


def spec_from_dict(data: dict[str, Any], where: str = "sweep spec") -> SweepSpec:
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "(top)"
        raise ConfigError(f"{where}: {field}: {first['msg']}") from None
