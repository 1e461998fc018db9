"""Where an emulated sensor's wrench comes from: a replayed signal or a spring contact that follows a probe.

A source is a callable ``source(t) -> wrench`` (t in s since the emulator started; wrench (6,) in N, N·m in
the sensor frame). Sources are shared by every F/T emulator, so a dry run feeds all sensors the same way.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
WrenchSource = Callable[[float], Array]


class ConstantWrench:
    """Always the same wrench (a sensor at rest carrying a payload)."""

    def __init__(self, wrench: Array | None = None) -> None:
        self.value = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float).copy()

    def __call__(self, t: float) -> Array:
        return self.value.copy()


class ReplayWrench:
    """Replays a recorded signal: ``times`` (N,) s and ``wrenches`` (N×6), linearly interpolated.

    ``loop``: start again at the end; otherwise the last value holds. `from_csv` reads a file with columns
    t, fx, fy, fz, tx, ty, tz (a header line is allowed).
    """

    def __init__(self, times: Array, wrenches: Array, loop: bool = False) -> None:
        self.t = np.asarray(times, dtype=float)
        self.w = np.asarray(wrenches, dtype=float).reshape(-1, 6)
        if len(self.t) != len(self.w) or len(self.t) < 1 or np.any(np.diff(self.t) <= 0):
            raise ValueError("a replay needs increasing times and one wrench (6 values) per time")
        self.loop = loop

    @classmethod
    def from_csv(cls, path: str | Path, loop: bool = False) -> ReplayWrench:
        data = np.genfromtxt(path, delimiter=",", skip_header=0, dtype=float)
        data = data[~np.isnan(data).any(axis=1)] if data.ndim == 2 else data
        if data.ndim != 2 or data.shape[1] < 7:
            raise ValueError(f"{path}: expected columns t, fx, fy, fz, tx, ty, tz")
        return cls(data[:, 0], data[:, 1:7], loop)

    def __call__(self, t: float) -> Array:
        span = self.t[-1] - self.t[0]
        if self.loop and span > 0:
            t = self.t[0] + (t - self.t[0]) % span
        return np.array([np.interp(t, self.t, self.w[:, i]) for i in range(6)])


class SpringContact:
    """A linear spring plane under a probe: force k·depth along +z of the sensor while the probe is below it.

    ``probe_z(t)`` gives the probe's height above the surface (m; negative = pressing in). By default the probe
    descends from ``start_height`` at ``speed`` (m/s); `follow` hands it to a moving emulated arm instead.
    ``offset`` is added (the payload's weight at rest). The contact point is at ``lever`` (m, sensor frame), so
    the torque is lever × force.
    """

    def __init__(self, stiffness: float = 2.0e4, start_height: float = 0.01, speed: float = 0.0036,
                 lever: tuple[float, float, float] = (0.0, 0.0, 0.1624), offset: Array | None = None) -> None:
        self.k = float(stiffness)
        self.lever = np.asarray(lever, dtype=float)
        self.offset = np.zeros(6) if offset is None else np.asarray(offset, dtype=float)
        self._lock = threading.Lock()
        self._probe: Callable[[float], float] = lambda t: start_height - speed * t

    def follow(self, probe_z: Callable[[float], float]) -> None:
        """Take the probe's height from ``probe_z(t)`` (e.g. an emulated arm's tool height)."""
        with self._lock:
            self._probe = probe_z

    def __call__(self, t: float) -> Array:
        with self._lock:
            z = self._probe(t)
        f = np.array([0.0, 0.0, self.k * max(0.0, -z)])
        # The reaction pushes the tool back up its own approach axis: −Z of a sensor whose Z points at the part.
        f = -f
        w: Array = np.concatenate([f, np.cross(self.lever, f)]) + self.offset
        return w
