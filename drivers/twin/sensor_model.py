"""What the twin's wrist sensor hands the controller: a `SensorModel` turns the world's true wrench into a
`ftgrasp.hal.WrenchSample`. `IdealSensorModel` hands over the true wrench at the end of each control period;
`TestbedSensorModel`, the testbed's LORD wrist sensor (thesis 6.1.1, 6.5.1), runs on the world's 1 kHz physics
steps (a ``post_step`` hook of the world, which it sees as a `SensedWorld`):

- **internal rate**: the sensor controller samples the true wrench (PyBullet's fixed-joint reaction) at
  ``raw_rate`` (104 Hz), or ``filtered_rate`` (83 Hz) when its window filter is on (the filter's processing time);
- **window filter** (``window_filter``, ``window`` = 4): the average of the last ``window`` internal samples,
  computed at the internal rate — faster than the 28 ms control period, the point of thesis chapter 7;
- **delivery**: once per control tick the controller gets the newest internal output at least ``latency`` old,
  so the sample handed over is up to one internal period + ``latency`` stale;
- **noise**: white force/torque noise per internal sample (``force_noise``, ``torque_noise``), plus the arm's
  vibration: a narrow-band random process (`Vibration`: resonance ``vibration_frequency``, damping
  ``vibration_damping``, unit RMS) scaled by ``vibration_gain`` × the tool's speed. Its band lies near the
  window's first notch (83 Hz / 4 ≈ 21 Hz multiples), which is why the window filter cut the spikes by far more
  than the √4 of white noise (Figs. 6-3/6-4, 6-5 vs 6-6);
- **start-of-motion spike** (Fig. 6-6): PyBullet's reaction already holds the payload's inertial force m·a (the
  tool's COM, to 0.05 N, see `TwinWorld.read_reaction`), but with a 1 kg tool and the servos' smooth start that
  is well under 1 FTU. What the testbed showed is the arm's own vibration excited by the acceleration: it is added
  as −``start_mass`` · a (a the tool's acceleration, from its velocity at the internal samples), same sign as
  the payload's reaction (opposite to the motion);
- **quantisation** (``quantise``): the delivered force to 1 FTU (1.3901 N), torque to 1 LTU (8.828e-3 N·m);
- **bias drift** (``bias_drift``): a random walk of the force offset, N/√s per axis (0: none; the thesis gives
  no figure).

Calibration (bench/twin_fidelity.py, 5 s free-space moves along the tool's Z, default profile): peak |δFz| with
the filter 2-3 FTU at 3.6 mm/s and about 9 FTU at 18 mm/s; without it about 2-3 times that at 3.6 mm/s and
about 45 FTU at 18 mm/s. Deterministic for a given ``seed``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers.twin.physics import TIME_STEP
from ftgrasp import spatial
from ftgrasp.hal import WrenchSample
from ftgrasp.quantities import Force, Frequency, Length, Mass, Number, Time, Torque

Array = NDArray[np.float64]
FTU = 1.3901  # N: 5 ounce-force
LTU = 8.828e-3  # N·m: FTU·in / 4
_BLOCK = 4096  # random numbers drawn per block (per axis)

ModelName = Literal["ideal", "testbed"]


class SensedWorld(Protocol):
    """What a sensor model reads of the world: its clock, the sensor's mounting, the reaction and the tool's motion,
    and the hooks run after every physics step."""

    E: Array
    flange_to_sensor: Array
    post_step: list[Callable[[], None]]

    @property
    def time(self) -> float: ...

    @property
    def steps(self) -> int: ...

    def read_reaction(self) -> Array: ...

    def tool_rotation_and_velocity(self) -> tuple[Array, Array]: ...


class SensorModel(Protocol):
    """How the twin's sensor turns the true wrench into what it reports (extension point: rate, window filter,
    delivery latency, speed-dependent noise). ``sample`` gets the true wrench at the end of the latest advance (N,
    N·m, sensor frame), the world time (s) and the advance's number, and returns the sample the sensor delivers
    with its own stamp and sequence number."""

    description: str

    def sample(self, wrench: Array, time: float, seq: int) -> WrenchSample: ...


class IdealSensorModel:
    """Reports the true wrench at the end of each control period, stamped with the world time, one new sample per
    advance."""

    description = "ideal sensor"

    def sample(self, wrench: Array, time: float, seq: int) -> WrenchSample:
        return WrenchSample(wrench.copy(), stamp=time, seq=seq)


class TestbedSensorOptions(BaseModel):
    """The testbed model's parameters (``drivers.ft.options.testbed``); see the module doc."""

    model_config = ConfigDict(extra="forbid")

    raw_rate: Frequency = Field(104.0, gt=0.0, description="sensor controller rate, window filter off")
    filtered_rate: Frequency = Field(83.0, gt=0.0, description="sensor controller rate, window filter on")
    window_filter: bool = Field(True, description="the LORD window smoothing, run at the internal rate")
    window: int = Field(4, ge=1, description="window size (internal samples)")
    latency: Time = Field(0.002, ge=0.0, description="fixed delivery latency (serial transfer; assumed)")
    force_noise: Force = Field(0.45, ge=0.0, description="white force noise per internal sample (std, per axis)")
    torque_noise: Torque = Field(0.004, ge=0.0, description="white torque noise per internal sample (std)")
    vibration_gain: Number = Field(1100.0, ge=0.0, description="vibration force RMS per tool speed (N per m/s)")
    vibration_lever: Length = Field(0.1, ge=0.0, description="vibration torque = force vibration × this")
    vibration_frequency: Frequency = Field(40.0, gt=0.0, description="centre of the arm vibration's band")
    vibration_damping: Number = Field(0.08, gt=0.0, lt=1.0, description="damping ratio of that band")
    start_mass: Mass = Field(8.0, ge=0.0, description="arm reaction to acceleration seen at the wrist (kg)")
    quantise: bool = Field(True, description="deliver whole FTU and LTU counts")
    bias_drift: Number = Field(0.0, ge=0.0, description="force bias random walk (N/√s per axis)")

    @property
    def rate(self) -> float:
        return self.filtered_rate if self.window_filter else self.raw_rate


class Vibration:
    """The arm's vibration: per axis (6) a narrow-band random process of unit RMS, an AR(2) recursion at the physics
    step ``dt`` with poles r·e^{±jωdt} (ω = 2π·``frequency``, r = e^{−ζω·dt}, ζ = ``damping``):
    x[n+1] = a1·x[n] + a2·x[n−1] + gain·w[n+1], w unit-normal draws from ``rng``.

    The state is brought up to date only when a sample needs it (`at`): k steps of the recursion at once, from the
    same unit-normal draws in the same order, so the process is the one a per-step update gives (to rounding) at a
    fraction of the cost.
    """

    def __init__(self, rng: np.random.Generator, frequency: float, damping: float, dt: float, step: int = 0) -> None:
        self.rng = rng
        w = 2.0 * math.pi * frequency * dt
        r = math.exp(-damping * 2.0 * math.pi * frequency * dt)
        self.a1 = 2.0 * r * math.cos(w)
        self.a2 = -r * r
        a1, a2 = self.a1, self.a2
        var = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1**2))
        self.gain = 1.0 / math.sqrt(var)  # the unit-RMS normalisation of the recursion's variance
        # The state (x[n], x[n − 1]) per axis, as a 2x6 array, at physics step ``_step``.
        self._state = np.zeros((2, 6))
        self._step = step
        self._noise = np.empty((0, 6))
        self._i = 0
        self._A = np.array([[self.a1, self.a2], [1.0, 0.0]])  # s[n+1] = A·s[n] + b·w[n+1]
        self._b = np.array([[self.gain], [0.0]])
        self._powers: list[tuple[Array, Array]] = [(np.eye(2), np.zeros((2, 0)))]  # (A^k, gains of k draws)

    def propagator(self, k: int) -> tuple[Array, Array]:
        """(A^k, G_k): k steps of s[n+1] = A·s[n] + b·w[n+1] give s[n+k] = A^k·s[n] + G_k·(w[n+1] … w[n+k])."""
        A, b = self._A, self._b
        while len(self._powers) <= k:
            Ak, G = self._powers[-1]
            self._powers.append((A @ Ak, np.hstack([A @ G, b])))
        return self._powers[k]

    def _draws(self, k: int) -> Array:
        """The next k unit-normal rows of the noise, drawn in blocks of `_BLOCK`."""
        parts = []
        while k > 0:
            if self._i >= len(self._noise):
                self._noise = self.rng.standard_normal((_BLOCK, 6))
                self._i = 0
            take = min(k, len(self._noise) - self._i)
            parts.append(self._noise[self._i:self._i + take])
            self._i += take
            k -= take
        return parts[0] if len(parts) == 1 else np.vstack(parts)

    def at(self, step: int) -> Array:
        """The vibration (unit RMS, 6 axes) at physics step ``step`` (not before the latest asked for)."""
        k = step - self._step
        if k > 0:
            Ak, G = self.propagator(k)
            self._state = Ak @ self._state + G @ self._draws(k)
            self._step += k
        x: Array = self._state[0]
        return x


class Output(NamedTuple):
    """One internal output of the testbed sensor: when it was taken (s), the wrench (sensor frame) and its number."""

    time: float
    wrench: Array
    number: int


class TestbedSensorModel:
    """The LORD sensor of the testbed on the twin: see the module doc. Registers itself on ``world.post_step``."""

    __test__ = False  # not a pytest class
    description = "testbed LORD sensor model"

    def __init__(self, world: SensedWorld, options: TestbedSensorOptions, seed: int | None = None) -> None:
        self.world = world
        self.options = options
        self.rng = np.random.default_rng(0 if seed is None else int(seed))
        self.period = 1.0 / options.rate
        self._window: deque[Array] = deque(maxlen=options.window if options.window_filter else 1)
        self._outputs: deque[Output] = deque(maxlen=64)
        self.dt = TIME_STEP
        self.vibration = Vibration(self.rng, options.vibration_frequency, options.vibration_damping, TIME_STEP,
                                   world.steps)
        self._quantum = np.array([FTU] * 3 + [LTU] * 3)
        self._quantum_inverse = 1.0 / self._quantum
        self._drift = np.zeros(3)
        self._speed = 0.0
        self._velocity: Array | None = None
        self._velocity_time = world.time
        self._accel = np.zeros(3)
        # The sensor frame's orientation relative to the tool link's (constant): one link query per sample.
        self._R_tool_sensor = (spatial.inverse(world.E) @ world.flange_to_sensor)[:3, :3]
        self._window_sum = np.zeros(6)
        self.samples = 0  # internal samples taken
        self.delivered_time = world.time  # internal time of the output last delivered
        self.delivered_seq = 0  # its internal sample number: a sensor's own sequence counter
        self._next = world.time
        self._next_step = world.steps  # the physics step of the next internal sample
        self._sample(world.time)  # a first output, so that a read before any step has something
        world.post_step.append(self._after_step)

    # --- the 1 kHz hook ---------------------------------------------------------------------------------
    def _after_step(self) -> None:
        if self.world.steps >= self._next_step:
            self._sample(self.world.time)

    def _sample(self, t: float) -> None:
        o, w = self.options, self.world
        self._next += self.period
        while self._next <= t + 1e-9:  # (never more than one sample per step at these rates)
            self._next += self.period
        self._next_step = math.ceil(self._next / self.dt - 1e-6)
        vibration = self.vibration.at(w.steps)
        R_tool, lin = w.tool_rotation_and_velocity()
        if self._velocity is not None and t > self._velocity_time:
            self._accel = (lin - self._velocity) / (t - self._velocity_time)
        self._velocity, self._velocity_time = lin, t
        self._speed = math.sqrt(float(lin @ lin))
        R = R_tool @ self._R_tool_sensor
        x = w.read_reaction()
        noise = self.rng.standard_normal(6)
        vib = o.vibration_gain * self._speed * vibration
        x[:3] += o.force_noise * noise[:3] + vib[:3] - o.start_mass * (R.T @ self._accel)
        x[3:] += o.torque_noise * noise[3:] + o.vibration_lever * vib[3:]
        if o.bias_drift > 0.0:
            self._drift += o.bias_drift * math.sqrt(self.period) * self.rng.standard_normal(3)
            x[:3] += self._drift
        window = self._window
        if len(window) == window.maxlen:
            self._window_sum -= window[0]
        window.append(x)
        self._window_sum += x
        y = self._window_sum / len(window)
        if o.quantise:
            y *= self._quantum_inverse
            np.round(y, out=y)
            y *= self._quantum
        self.samples += 1
        self._outputs.append(Output(t, y, self.samples))

    # --- what it shows ----------------------------------------------------------------------------------
    @property
    def outputs(self) -> tuple[Output, ...]:
        """The latest internal outputs (up to 64), oldest first."""
        return tuple(self._outputs)

    # --- delivery (SensorModel protocol) ----------------------------------------------------------------
    def sample(self, wrench: Array, time: float, seq: int) -> WrenchSample:
        """The newest internal output at least ``latency`` old at ``time``, stamped with the time it was taken and
        numbered by the sensor's own counter, so repeats and staleness show as on a real 83 Hz sensor read every
        28 ms (``wrench``, the truth now, and ``seq`` are unused)."""
        limit = time - self.options.latency + 1e-9
        chosen = self._outputs[0]
        for item in reversed(self._outputs):
            if item.time <= limit:
                chosen = item
                break
        self.delivered_time = chosen.time
        self.delivered_seq = chosen.number
        return WrenchSample(chosen.wrench.copy(), stamp=chosen.time, seq=chosen.number)
