"""What every motion is: a small pure object stepped once per control tick.

A motion sees the processed wrench in its own frame M and the setpoint it has accumulated so far, and returns
either a `Step` — the change (dp, dr) of its accumulated translation p (m) and rotation vector r (rad), both in
M — or `Finished(reason, data)`. It does no I/O and reads no clock, so it can be tested with a list of wrenches.

The session composes the setpoint as RCCL does (thesis eq. 6.1): with the tool frame S at the motion's start
T_S0 and the motion frame M given relative to S (``frame``, e.g. a translation to the contact point),

    T_S = T_S0 · M · Δ(p, r) · M⁻¹,      T6 = T_S · E⁻¹.

So a rotation r turns the tool about M's origin (the contact point when levelling), and every motion's
setpoint goes through the same safety checks in the session.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(slots=True)
class Tick:
    """What a motion is given each tick.

    ``index`` counts ticks since the motion started (0 for the first call of `Motion.step`); ``dt`` is the
    measured period (s); ``wrench`` is the processed wrench (fx, fy, fz, tx, ty, tz; N, N·m) in the motion's
    frame M, torques about M's origin; ``p`` and ``r`` are the motion's accumulated translation (m) and
    rotation vector (rad) in M so far; ``gripper_opening`` is the finger opening (m) when known.
    ``p_measured`` is where the arm says the tool is, as a translation in M from the motion's start (m), given to
    motions whose ``wants_measured`` is true (else None); ``sample_age`` is how old the F/T sample is (s, the
    sensor's time base; NaN when unknown) and ``new_sample`` whether it is a new one (its sequence number moved).
    """

    index: int
    dt: float
    wrench: Array
    p: Array
    r: Array
    gripper_opening: float | None = None
    p_measured: Array | None = None
    sample_age: float = math.nan
    new_sample: bool = True


@dataclass(slots=True)
class Step:
    """Change of the accumulated setpoint this tick: translation ``dp`` (m) and rotation ``dr`` (rad), in M."""

    dp: Array
    dr: Array


@dataclass(frozen=True, slots=True)
class Finished:
    """The motion has ended. ``reason`` is a short word a strategy can branch on ("contact", "no contact",
    "relieved", "level", "settled", "budget", "arrived"); ``data`` holds the evidence (the wrench at contact,
    the distance travelled, ...). ``ok`` says whether the reason is the motion's goal."""

    reason: str
    ok: bool
    data: dict[str, Any] = field(default_factory=dict)


# --- the validators the laws share -------------------------------------------------------------------
def unit_vector(v: ArrayLike, name: str) -> Array:
    """``v`` (3,) scaled to unit length; ValueError for a wrong shape, a non-finite or a zero vector."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got {a.shape[0]}")
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"{name} must be a finite non-zero vector, got {a.tolist()}")
    return a / n


def positive(value: float, name: str) -> float:
    """``value`` as a float; ValueError unless it is finite and > 0."""
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v


def fraction(value: float, name: str) -> float:
    """``value`` as a float; ValueError unless it lies in [0, 1)."""
    v = float(value)
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name} must be in [0, 1), got {value!r}")
    return v


class Motion(ABC):
    """Base of every motion.

    ``name`` appears in logs; ``frame`` is M relative to the tool frame S at the start (4x4); ``max_ticks`` is
    the tick budget: a motion still running after it finishes with reason "budget" and ``ok`` false.
    """

    name: str = "motion"
    #: Whether the session is to give the motion the measured tool position (`Tick.p_measured`) every tick.
    wants_measured: bool = False

    def __init__(self, max_ticks: int, frame: Array | None = None) -> None:
        if max_ticks < 1:
            raise ValueError("max_ticks must be at least 1")
        self.max_ticks = int(max_ticks)
        self.frame: Array = np.eye(4) if frame is None else np.asarray(frame, dtype=float)

    def step(self, tick: Tick) -> Step | Finished:
        """One control tick: the law's `Step`, or `Finished` when a stopping condition holds."""
        if tick.index >= self.max_ticks:
            return Finished("budget", False, {"ticks": tick.index, **self.evidence(tick)})
        return self._step(tick)

    @abstractmethod
    def _step(self, tick: Tick) -> Step | Finished: ...

    def evidence(self, tick: Tick) -> dict[str, Any]:
        """What a budget stop reports; motions add their own measured values."""
        return {"wrench": tick.wrench.tolist(), "p": tick.p.tolist(), "r": tick.r.tolist()}
