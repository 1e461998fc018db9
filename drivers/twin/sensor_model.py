"""What the twin's wrist sensor hands the controller: a `SensorModel` turns the world's true wrench into a
`ftgrasp.hal.WrenchSample`. `IdealSensorModel` hands over the true wrench at the end of each control period;
`AtiSensorModel` is a fast ATI-class sensor (an Ethernet Axia80 at 7912 Hz inside, 288 μs RDT latency, white
noise and counts from ATI's documents, an optional firmware low-pass: see its doc and the sources above it), for
control periods down to 1 ms; `TestbedSensorModel`, the testbed's LORD wrist sensor (thesis 6.1.1, 6.5.1), runs on
the world's 1 kHz physics steps (called by the world after the step of each internal sample, `SensedWorld.at_step`):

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
from collections.abc import Callable, Sequence
from typing import Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.twin.physics import TIME_STEP
from ftgrasp import spatial
from ftgrasp.hal import WrenchSample
from ftgrasp.quantities import Force, Frequency, Length, Mass, Number, Time, Torque

Array = NDArray[np.float64]
FTU = 1.3901  # N: 5 ounce-force
LTU = 8.828e-3  # N·m: FTU·in / 4
_BLOCK = 4096  # random numbers drawn per block (per axis)

ModelName = Literal["ideal", "testbed", "ati"]


class SensedWorld(Protocol):
    """What a sensor model reads of the world: its clock, the sensor's mounting, the reaction and the tool's motion,
    the hooks run after every physics step, and a call after a chosen one (`at_step`)."""

    E: Array
    flange_to_sensor: Array
    post_step: list[Callable[[], None]]

    def at_step(self, step: int, callback: Callable[[], None]) -> None: ...

    @property
    def time(self) -> float: ...

    @property
    def steps(self) -> int: ...

    def read_reaction(self) -> Array: ...

    def tool_motion(self) -> tuple[Sequence[float], Sequence[float]]: ...


#: What a model that does not read the truth it is given (`SensorModel.reads_truth` False) is given instead.
NO_WRENCH: Array = np.zeros(6)
NO_WRENCH.flags.writeable = False


class SensorModel(Protocol):
    """How the twin's sensor turns the true wrench into what it reports (extension point: rate, window filter,
    delivery latency, speed-dependent noise). ``sample`` gets the true wrench at the end of the latest advance (N,
    N·m, sensor frame), the world time (s) and the advance's number, and returns the sample the sensor delivers
    with its own stamp and sequence number."""

    description: str
    #: Whether `sample` reads the ``wrench`` it is given (the truth at the advance's end); a model that samples
    #: the world itself says False, and is then given zeros instead of a wrench computed for nothing.
    reads_truth: bool

    def sample(self, wrench: Array, time: float, seq: int) -> WrenchSample: ...


class IdealSensorModel:
    """Reports the true wrench at the end of each control period, stamped with the world time, one new sample per
    advance."""

    description = "ideal sensor"
    reads_truth = True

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

    The process is computed a block of `_BLOCK` steps at a time, when a sample first needs a step of the block
    (`at`), from the block's draws and the two values before it: the recursion a per-step update runs, from the
    same draws in the same order (to rounding), at a fraction of its cost (a sample only indexes it). With the poles
    p, p̄ the recursion is the first-order complex one y[n] = p·y[n−1] + gain·w[n] of y[n] = x[n] − p̄·x[n−1], and
    x[n] = Im(p·y[n]) / Im(p); over a chunk of L steps y[n0+m] = p^m·(y[n0] + gain·Σ_{j≤m} p^−j·w[n0+j]), a
    cumulative sum, with L short enough that |p|^−L stays under e^10 (rounding grows by at most that). Written out
    on numpy because ``scipy.signal.lfilter``, as fast, costs 0.45 s of import at every session's start.
    """

    #: |p|^−L, the growth of the chunk's terms, is kept under e^this.
    CHUNK_GROWTH = 10.0
    #: A pole closer than this to the real axis (|Im p|) is stepped (a band within about 0.016 Hz of 0 or of the
    #: step's Nyquist rate).
    MIN_IMAG = 1e-4

    def __init__(self, rng: np.random.Generator, frequency: float, damping: float, dt: float, step: int = 0) -> None:
        self.rng = rng
        w = 2.0 * math.pi * frequency * dt
        decay = damping * 2.0 * math.pi * frequency * dt
        r = math.exp(-decay)
        self.a1 = 2.0 * r * math.cos(w)
        self.a2 = -r * r
        a1, a2 = self.a1, self.a2
        var = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1**2))
        self.gain = 1.0 / math.sqrt(var)  # the unit-RMS normalisation of the recursion's variance
        self._pole = complex(r * math.cos(w), r * math.sin(w))
        # Near the real axis Im(p) is small and x = Im(p·y)/Im(p) loses digits (about eps/|Im p|): there, and for a
        # pole r that underflows, the recursion is stepped one step at a time instead.
        self._stepped = abs(self._pole.imag) < self.MIN_IMAG or r == 0.0
        self._chunk = max(1, min(_BLOCK, int(self.CHUNK_GROWTH / decay))) if decay > 0.0 else _BLOCK
        if not self._stepped:
            m = np.arange(1, self._chunk + 1)
            self._up = self._pole ** m  # p^m
            self._down = self._pole ** (-m.astype(float))  # p^−m
        # x from physics step ``_first`` on (one block), and the two values before it (x[first−1], x[first−2])
        self._first = step + 1
        self._x = np.zeros((0, 6))
        self._before = np.zeros((2, 6))
        self._asked = step  # the latest step asked for

    def _extend(self) -> None:
        """The next block of the process, from the block's draws and the last two values."""
        if len(self._x):
            self._first += len(self._x)
            self._before = self._x[[-1, -2]]  # (a block is _BLOCK steps long)
        draws = self.rng.standard_normal((_BLOCK, 6))
        p, g = self._pole, self.gain
        x = np.empty((_BLOCK, 6))
        if self._stepped:  # a pole on or near the real axis (see MIN_IMAG): step by step
            x1, x2 = self._before
            for n in range(_BLOCK):
                x1, x2 = self.a1 * x1 + self.a2 * x2 + g * draws[n], x1
                x[n] = x1
        else:
            y = self._before[0] - p.conjugate() * self._before[1]  # y[first − 1]
            L = self._chunk
            for start in range(0, _BLOCK, L):
                k = min(L, _BLOCK - start)
                ys = self._up[:k, None] * (y + g * np.cumsum(self._down[:k, None] * draws[start:start + k], axis=0))
                x[start:start + k] = (p * ys).imag / p.imag
                y = ys[-1]
        self._x = x

    def at(self, step: int) -> Array:
        """The vibration (unit RMS, 6 axes) at physics step ``step`` (not before the latest asked for)."""
        step = self._asked = max(step, self._asked)
        i = step - self._first
        while i >= len(self._x):
            self._extend()
            i = step - self._first
        out: Array = self._x[i] if i >= 0 else self._before[-1 - i]
        return out


class Output(NamedTuple):
    """One internal output of the testbed sensor: when it was taken (s), the wrench (sensor frame) and its number."""

    time: float
    wrench: Array
    number: int


class TestbedSensorModel:
    """The LORD sensor of the testbed on the twin: see the module doc. The world calls it after the physics step
    of each internal sample (`SensedWorld.at_step`)."""

    __test__ = False  # not a pytest class
    description = "testbed LORD sensor model"
    reads_truth = False  # its internal samples read the world at their own steps

    def __init__(self, world: SensedWorld, options: TestbedSensorOptions, seed: int | None = None) -> None:
        self.world = world
        self.options = options
        self.rng = np.random.default_rng(0 if seed is None else int(seed))
        self.period = 1.0 / options.rate
        self._window: deque[list[float]] = deque(maxlen=options.window if options.window_filter else 1)
        self._outputs: deque[Output] = deque(maxlen=64)
        self.dt = TIME_STEP
        self.vibration = Vibration(self.rng, options.vibration_frequency, options.vibration_damping, TIME_STEP,
                                   world.steps)
        self._quantum = np.array([FTU] * 3 + [LTU] * 3)
        self._quantum_inverse = 1.0 / self._quantum
        self._drift = np.zeros(3)
        self._speed = 0.0
        self._velocity: Sequence[float] | None = None
        self._velocity_time = world.time
        self._accel: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # The sensor frame's orientation relative to the tool link's (constant): one link query per sample.
        self._R_tool_sensor = (spatial.inverse(world.E) @ world.flange_to_sensor)[:3, :3]
        self._R_ts = tuple(float(v) for v in self._R_tool_sensor.reshape(9))
        self._window_total = [0.0] * 6  # the window's running sum, per axis
        self._quantum_list = [float(v) for v in self._quantum]
        self.samples = 0  # internal samples taken
        self.delivered_time = world.time  # internal time of the output last delivered
        self.delivered_seq = 0  # its internal sample number: a sensor's own sequence counter
        self._next = world.time
        self._next_step = world.steps  # the physics step of the next internal sample
        self._sample(world.time)  # a first output, so that a read before any step has something

    @property
    def ramp_lag(self) -> float:
        """How far (s) the window filter's output trails a steadily rising force: (n − 1)/2 internal periods
        (18 ms for the LORD's window of 4 at 83 Hz; 0 with the filter off). The sample's age is in its stamp."""
        return 0.5 * (self._window.maxlen - 1) * self.period if self._window.maxlen else 0.0

    # --- the internal samples, each after its physics step ------------------------------------------------
    def _due(self) -> None:
        self._sample(self.world.time)

    def _sample(self, t: float) -> None:
        o, w = self.options, self.world
        self._next += self.period
        while self._next <= t + 1e-9:  # (never more than one sample per step at these rates)
            self._next += self.period
        self._next_step = math.ceil(self._next / self.dt - 1e-6)
        w.at_step(self._next_step, self._due)
        # Plain float arithmetic on the few values of a sample: numpy's per-call cost on 3- and 6-vectors was most
        # of the sample's time. The draws are the same, in the same order, as with the arrays.
        vib = self.vibration.at(w.steps).tolist()
        r, lin = w.tool_motion()  # the tool link's rotation (row-major) and velocity
        vx, vy, vz = lin
        if self._velocity is not None and t > self._velocity_time:
            inv = 1.0 / (t - self._velocity_time)
            v0 = self._velocity
            self._accel = ((vx - v0[0]) * inv, (vy - v0[1]) * inv, (vz - v0[2]) * inv)
        self._velocity, self._velocity_time = lin, t
        speed = self._speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        # The tool's acceleration in the sensor frame: R_tool_sensorᵀ · R_toolᵀ · a
        ax, ay, az = self._accel
        u0 = r[0] * ax + r[3] * ay + r[6] * az
        u1 = r[1] * ax + r[4] * ay + r[7] * az
        u2 = r[2] * ax + r[5] * ay + r[8] * az
        c = self._R_ts  # R_tool_sensor, row-major
        a_s = (c[0] * u0 + c[3] * u1 + c[6] * u2, c[1] * u0 + c[4] * u1 + c[7] * u2, c[2] * u0 + c[5] * u1 + c[8] * u2)
        x = w.read_reaction().tolist()
        noise = self.rng.standard_normal(6).tolist()
        gain = o.vibration_gain * speed
        m, fn, tn, lever = o.start_mass, o.force_noise, o.torque_noise, o.vibration_lever
        lg = lever * gain
        x = [x[0] + fn * noise[0] + gain * vib[0] - m * a_s[0], x[1] + fn * noise[1] + gain * vib[1] - m * a_s[1],
             x[2] + fn * noise[2] + gain * vib[2] - m * a_s[2], x[3] + tn * noise[3] + lg * vib[3],
             x[4] + tn * noise[4] + lg * vib[4], x[5] + tn * noise[5] + lg * vib[5]]
        if o.bias_drift > 0.0:
            self._drift += o.bias_drift * math.sqrt(self.period) * self.rng.standard_normal(3)
            for i in range(3):
                x[i] += float(self._drift[i])
        window = self._window
        total = self._window_total
        if len(window) == window.maxlen:
            oldest = window[0]
            total = [total[i] - oldest[i] + x[i] for i in range(6)]
        else:
            total = [total[i] + x[i] for i in range(6)]
        self._window_total = total
        window.append(x)
        n = len(window)
        if o.quantise:
            q = self._quantum_list
            y = [round(total[i] / n / q[i]) * q[i] for i in range(6)]
        else:
            y = [total[i] / n for i in range(6)]
        self.samples += 1
        self._outputs.append(Output(t, np.array(y), self.samples))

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


# --- a fast, ATI-class sensor -------------------------------------------------------------------------------
# The figures below are ATI's, each with the document it is in (all public: www.ati-ia.com):
#
# [S1] ATI, "F/T System Interfaces" (www.ati-ia.com/products/ft/ft_SystemInterfaces.aspx), latency row: Net F/T
#      "latency between actual event and Ethernet output is 288 μs (using the RDT UDP protocol)"; a UDP *request*
#      answered up to 5 ms later (not modelled: the twin streams); EtherCAT F/T up to 1 ms; Digital F/T streams at
#      a constant 7000 Hz.
# [S2] ATI, Manual, F/T Sensor, Ethernet Axia, document 9620-05-C-Ethernet Axia-02, §5.3 Table 5.5: internal sample
#      rates 488, 976, 1953, 3906 and 7912 Hz ("0.5 ... 8 kHz"); §5.3.1: a data (output) rate above the sample
#      rate repeats samples, one below it skips samples, and the low-pass filter runs at the internal sample rate;
#      §5.4: the power-on default is "no filtering".
# [S3] ATI, Manual, F/T Sensor, Ethernet Axia, document 9610-05-Ethernet Axia-09: Table 4.8, Axia80-M20
#      calibration range 0 (SI-500-20): Fx, Fy 500 N, Fz 900 N, Tx, Ty, Tz 20 N·m; Table 14.5 ("Noise"): with the
#      sensor unloaded, jumps in the readings greater than 0.05 % of full-scale counts are abnormal; Table 8.3:
#      1 000 000 counts per N and per N·m (the example's cpf, cpt); §4.8 / Table 4.7 bit 30: "Force/Torque Out of
#      Range" when the summed percentages of calibrated range of Fxy and Tz, or of Fz and Txy, pass 105 % (this
#      model flags saturation per axis beyond 100 %: stricter for one axis alone, laxer for loads on several).
# [S4] The same manual as [S2], Table 5.8: an Axia90-M50, calibration range 0: Fx, Fy 1000 N, Fz 2000 N, Tx, Ty,
#      Tz 50 N·m (profiles/twin-fast.yaml uses it: an Axia80-M20's 20 N·m saturates on the lug).
# ([S2]-[S4] were read in copies of ATI's manuals on manualshive.com and easymanua.ls, [S1] on ati-ia.com.)
#
# From them: white noise whose ±3σ band is the 0.05 % of full scale of [S3] (σ = FS · 0.0005 / 3: 0.083 N on
# Fx, Fy, 0.15 N on Fz, 3.3e-3 N·m on the torques; that the bound is three standard deviations is this model's
# reading of "abnormal", an assumption), delivered counts of 1e-6 N and 1e-6 N·m [S3], a sample taken 288 μs
# before it leaves the sensor [S1], 7912 Hz internally [S2], and no filter unless one is set [S2].
AXIA80_RANGE = (500.0, 500.0, 900.0, 20.0, 20.0, 20.0)  # [S3] Table 4.8, SI-500-20
AXIA80_NOISE_FRACTION = 0.0005  # [S3] Table 14.5: 0.05 % of full scale
_NOISE = [r * AXIA80_NOISE_FRACTION / 3.0 for r in AXIA80_RANGE]
ATI_FORCE_NOISE = (_NOISE[0], _NOISE[1], _NOISE[2])
ATI_TORQUE_NOISE = (_NOISE[3], _NOISE[4], _NOISE[5])
ATI_COUNTS = 1.0e6  # [S3] Table 8.3: counts per N and per N·m
AXIA_RATES = (488.0, 976.0, 1953.0, 3906.0, 7912.0)  # [S2] Table 5.5
ATI_LATENCY = 288e-6  # [S1]: event to Ethernet output, RDT UDP


class AtiSensorOptions(BaseModel):
    """The ATI-class model's parameters (``drivers.ft.options.ati``); the defaults are an Ethernet Axia80-M20
    (SI-500-20) at its fastest rate, streamed over RDT; see `AtiSensorModel` and the sources above it."""

    model_config = ConfigDict(extra="forbid")

    sample_rate: Frequency = Field(7912.0, ge=100.0, le=20000.0,
                                   description="internal sample rate (Axia: 488, 976, 1953, 3906 or 7912 Hz)")
    data_rate: Frequency | None = Field(None, gt=0.0, le=20000.0,
                                        description="RDT output rate; null: every internal sample is sent")
    latency: Time = Field(ATI_LATENCY, ge=0.0, le=0.05,
                          description="a sample's age when it leaves the sensor (Net F/T RDT: 288 us)")
    force_noise: tuple[Force, Force, Force] = Field(
        ATI_FORCE_NOISE, description="white force noise per internal sample, std per axis (0.05 % FS / 3)")
    torque_noise: tuple[Torque, Torque, Torque] = Field(
        ATI_TORQUE_NOISE, description="white torque noise per internal sample, std per axis (0.05 % FS / 3)")
    force_resolution: Force = Field(1.0 / ATI_COUNTS, ge=0.0, description="one force count (0: unquantised)")
    torque_resolution: Torque = Field(1.0 / ATI_COUNTS, ge=0.0, description="one torque count (0: unquantised)")
    low_pass: Frequency | None = Field(None, gt=0.0,
                                       description="-3 dB cutoff of the firmware low-pass at the internal rate; "
                                                   "null: no filter (ATI's power-on default)")
    sensing_range: tuple[Force, Force, Force, Torque, Torque, Torque] = Field(
        AXIA80_RANGE, description="calibrated range per axis; beyond it a sample is flagged saturated")

    @model_validator(mode="after")
    def _consistent(self) -> AtiSensorOptions:
        if any(v < 0.0 for v in (*self.force_noise, *self.torque_noise)):
            raise ValueError("force_noise and torque_noise are standard deviations: none may be negative")
        if any(v <= 0.0 for v in self.sensing_range):
            raise ValueError("sensing_range: every axis's range must be above 0")
        if self.low_pass is not None and self.low_pass >= 0.5 * self.sample_rate:
            raise ValueError(f"low_pass ({self.low_pass:g} Hz) must lie below the Nyquist frequency of "
                             f"sample_rate ({0.5 * self.sample_rate:g} Hz): the filter runs at the internal rate")
        return self


class AtiSensorModel:
    """A fast ATI-class six-axis F/T sensor on the twin (defaults: an Ethernet Axia80-M20 at 7912 Hz over RDT).

    - **internal rate** ``sample_rate``: sample n (from 1) is taken at t0 + (n − 1) / ``sample_rate``. The physics
      resolves 1 ms (`physics.TIME_STEP`), so the true wrench is the same for every sample inside one step: each
      sample in (t − 1 ms, t] gets the wrench of the step that ends at t (PyBullet's constraint force acts over
      that step), its own noise draw and its own filter update. Rates above 1 kHz therefore average more noise
      through a filter, as on the sensor, but carry no content above 500 Hz: the twin cannot exceed its step.
    - **noise**: white, Gaussian, per axis and per internal sample (``force_noise``, ``torque_noise``): row n of
      one stream of unit-normal draws from ``seed``, whatever is read when.
    - **low-pass** (``low_pass``, off by default): a single-pole IIR at the internal rate,
      y ← y + α (x − y), α = 1 − exp(−2π f_c / f_s). ATI gives cutoffs per rate but not the filter's order in the
      pages cited; single-pole is this model's assumption.
    - **resolution**: the output in whole counts (``force_resolution``, ``torque_resolution``).
    - **delivery**: a read at time t gets the newest packet sent at or before t (packets every 1 / ``data_rate``,
      or every internal sample); a packet sent at t_p carries the newest internal sample at least ``latency``
      old, so the delivered sample is ``latency`` to ``latency`` + one internal period (+ one packet period) old.
      It is stamped with its own sample time and numbered by its internal sample counter.
    - **saturation**: a sample beyond ``sensing_range`` on any axis is flagged ``saturated``.

    Cost: without the filter, and with the latency and a packet period inside one physics step (the defaults),
    the delivered sample always lies in the step that ends at the read, so its truth is the wrench the world
    computed for the read (``sample``'s ``wrench``) and the model needs nothing per step. Otherwise it reads the
    world's wrench after every step (``world.post_step``) and keeps a ring of its outputs; both give the same
    samples (tests/test_fast_sensor.py). Deterministic for a given ``seed``.
    """

    description = "ATI-class fast sensor model"
    reads_truth = True

    def __init__(self, world: SensedWorld, options: AtiSensorOptions, seed: int | None = None, *,
                 per_step: bool | None = None) -> None:
        self.world = world
        self.options = o = options
        self.rng = np.random.default_rng(0 if seed is None else int(seed))
        self.rate = float(o.sample_rate)
        self.period = 1.0 / self.rate
        self._sigma = np.array([*o.force_noise, *o.torque_noise], dtype=float)
        quantum = np.array([o.force_resolution] * 3 + [o.torque_resolution] * 3, dtype=float)
        self._quantum = np.where(quantum > 0.0, quantum, 1.0)
        self._quantise = quantum > 0.0
        self._range = np.array(o.sensing_range, dtype=float)
        self._alpha = (1.0 - math.exp(-2.0 * math.pi * float(o.low_pass) / self.rate)
                       if o.low_pass is not None else 1.0)
        self._packet = 1.0 / float(o.data_rate) if o.data_rate is not None else 0.0
        reach = float(o.latency) + self._packet + self.period  # the oldest a delivered sample can be
        #: True: the wrench is read after every physics step (a filter, or a sample older than one step).
        self.per_step = (o.low_pass is not None or reach >= TIME_STEP) if per_step is None else bool(per_step)
        # The unit-normal stream, drawn in blocks: row n − 1 is sample n's.
        self._draws = np.empty((0, 6))
        self._drawn = 0  # sample number of the block's first row, minus 1
        # Ring of the latest internal outputs (per-step mode): the reach and two reads' steps.
        self._size = math.ceil((reach + 3.0 * TIME_STEP) * self.rate) + 16
        self._wrench = np.zeros((self._size, 6))
        self._t0 = world.time
        self._taken = 0  # per-step mode: internal samples computed
        self._state: Array | None = None  # the filter's state
        self._first = world.read_reaction()  # the truth at t0, for sample 1
        self.delivered_time = world.time
        self.delivered_seq = 0
        if self.per_step:
            self._take(self._first, 1)
            world.post_step.append(self._after_step)

    @property
    def samples(self) -> int:
        """Internal samples taken by now: those with a time at or before the world's."""
        return math.floor((self.world.time - self._t0) * self.rate + 1e-9) + 1

    def sample_time(self, number: int) -> float:
        """When internal sample ``number`` (from 1) was taken (world time, s)."""
        return self._t0 + (number - 1) * self.period

    def _noise(self, first: int, n: int) -> Array:
        """Noise rows of samples ``first`` … ``first + n − 1`` (not before those asked for last)."""
        end = first - 1 + n
        if end > self._drawn + len(self._draws):
            keep = self._draws[max(0, first - 1 - self._drawn):]
            drop = len(self._draws) - len(keep)
            more = end - self._drawn - len(self._draws)
            self._draws = np.vstack([keep, self.rng.standard_normal((max(more, _BLOCK), 6))])
            self._drawn += drop
        i = first - 1 - self._drawn
        rows: Array = self._draws[i:i + n] * self._sigma
        return rows

    def _counts(self, x: Array) -> Array:
        q = self._quantum
        out: Array = np.where(self._quantise, np.round(x / q) * q, x)
        return out

    # --- per-step mode: the 1 kHz hook ------------------------------------------------------------------
    def _after_step(self) -> None:
        due = self.samples
        if due > self._taken:
            self._take(self.world.read_reaction(), due - self._taken)

    def _take(self, truth: Array, n: int) -> None:
        x = truth + self._noise(self._taken + 1, n)
        if self._alpha < 1.0:
            y = self._state if self._state is not None else x[0]
            a = self._alpha
            for i in range(n):
                y = y + a * (x[i] - y)
                x[i] = y
            self._state = y.copy()
        x = self._counts(x)
        for i in range(n):
            self._wrench[(self._taken + i) % self._size] = x[i]
        self._taken += n

    # --- delivery (SensorModel protocol) ----------------------------------------------------------------
    def sample(self, wrench: Array, time: float, seq: int) -> WrenchSample:
        """The sample the newest packet at ``time`` carries (see the class doc). ``wrench`` is the true wrench at
        ``time`` (the world's, computed for this read); ``seq`` is unused."""
        o = self.options
        sent = time
        if o.data_rate is not None:
            sent = self._t0 + math.floor((time - self._t0) * float(o.data_rate) + 1e-9) / float(o.data_rate)
        number = math.floor((sent - float(o.latency) - self._t0) * self.rate + 1e-9) + 1
        if self.per_step:
            number = max(min(number, self._taken), self._taken - self._size + 1, 1)
            w = self._wrench[(number - 1) % self._size].copy()
        else:
            number = max(min(number, self.samples), self.delivered_seq, 1)
            truth = self._first if number == 1 else wrench
            w = self._counts(truth + self._noise(number, 1)[0])
        stamp = self.sample_time(number)
        self.delivered_time, self.delivered_seq = stamp, number
        saturated = bool(np.any(np.abs(w) > self._range))
        return WrenchSample(w, stamp=stamp, seq=number, saturated=saturated)
