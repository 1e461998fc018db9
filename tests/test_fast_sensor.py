"""The twin's fast ATI-class sensor model (drivers.twin.sensor_model.AtiSensorModel) against ATI's published
figures, and the 2 ms profile that uses it (profiles/twin-fast.yaml).

The figures, from ATI's public documents (the model's docstring cites the same):
- [S1] ATI, "F/T System Interfaces" (ati-ia.com/products/ft/ft_SystemInterfaces.aspx): Net F/T, "latency between
  actual event and Ethernet output is 288 μs (using the RDT UDP protocol)".
- [S2] ATI, Manual, F/T Sensor, Ethernet Axia, 9620-05-C-Ethernet Axia-02, Table 5.5: sample rates 488, 976,
  1953, 3906, 7912 Hz; §5.4: power-on default "no filtering".
- [S3] ATI, Manual, F/T Sensor, Ethernet Axia, 9610-05-Ethernet Axia-09: Table 4.8, Axia80-M20 calibration range 0
  (SI-500-20) Fx, Fy 500 N, Fz 900 N, Tx, Ty, Tz 20 N·m; Table 14.5, unloaded jumps beyond 0.05 % of full scale
  are abnormal; Table 8.3, 1 000 000 counts per N and per N·m.

Most tests run the model on a stand-in world (a clock of 1 ms steps and a settable true wrench), so that they take
milliseconds; one builds the real twin to see the driver select the model.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.twin.options import TwinSensorOptions
from drivers.twin.sensor_model import AtiSensorModel, AtiSensorOptions

STEP = 0.001  # s: the twin's physics step (drivers/twin/physics.py TIME_STEP)

# [S3] Table 4.8, SI-500-20: full scale per axis.
FULL_SCALE = np.array([500.0, 500.0, 900.0, 20.0, 20.0, 20.0])
# [S3] Table 14.5: unloaded readings stay within 0.05 % of full scale.
NOISE_BOUND = 0.0005 * FULL_SCALE
# [S1]: event to Ethernet output.
LATENCY = 288e-6
# [S2] Table 5.5: the fastest sample rate.
AXIA_MAX_RATE = 7912.0
# [S3] Table 8.3: counts per N and per N·m.
COUNTS = 1_000_000


class World:
    """The part of `TwinWorld` a sensor model reads: its clock, the post-step hooks and the true wrench."""

    def __init__(self, truth: np.ndarray | None = None) -> None:
        self.steps = 0
        self.post_step: list[Callable[[], None]] = []
        self.truth = np.zeros(6) if truth is None else np.asarray(truth, dtype=float)

    @property
    def time(self) -> float:
        return self.steps * STEP

    def read_reaction(self) -> np.ndarray:
        return self.truth.copy()

    def advance(self, n: int = 1) -> None:
        for _ in range(n):
            self.steps += 1
            for hook in self.post_step:
                hook()


def model(world: World | None = None, seed: int = 1, **options: object) -> tuple[World, AtiSensorModel]:
    w = world or World()
    return w, AtiSensorModel(w, AtiSensorOptions(**options), seed)  # type: ignore[arg-type]


def read(w: World, m: AtiSensorModel) -> tuple[np.ndarray, float, int]:
    s = m.sample(w.read_reaction(), w.time, w.steps)  # as the twin driver does: the wrench the world computed now
    return s.wrench, s.stamp, s.seq


@pytest.mark.parametrize("rate", [976.0, 1953.0, AXIA_MAX_RATE])  # [S2] Table 5.5
def test_internal_rate_is_the_axia_sample_rate(rate: float) -> None:
    w, m = model(sample_rate=rate)
    n0 = m.samples
    w.advance(1000)  # 1 s of physics
    assert abs((m.samples - n0) - rate) <= 1


def test_the_default_rate_is_the_axias_fastest_and_above_the_physics_step() -> None:
    assert AtiSensorOptions().sample_rate == AXIA_MAX_RATE
    assert AtiSensorOptions().sample_rate > 1.0 / STEP


def test_delivered_sample_is_288_us_to_one_internal_period_older() -> None:
    w, m = model()
    ages, seqs = [], []
    for _ in range(500):  # 1 s read every 2 ms
        w.advance(2)
        _, stamp, seq = read(w, m)
        ages.append(w.time - stamp)
        seqs.append(seq)
    ages_a = np.array(ages)
    assert ages_a.min() >= LATENCY - 1e-9
    assert ages_a.max() <= LATENCY + 1.0 / AXIA_MAX_RATE + 1e-9
    # A new sample on every 2 ms tick: about 2 ms × 7912 Hz = 15.8 internal samples apart.
    assert np.all(np.diff(seqs) >= 15) and np.all(np.diff(seqs) <= 17)


def test_a_slower_data_rate_adds_up_to_one_packet_period() -> None:
    w, m = model(data_rate=1000.0)
    ages = []
    for _ in range(200):
        w.advance(1)
        _, stamp, _ = read(w, m)
        ages.append(w.time - stamp)
    assert min(ages) >= LATENCY - 1e-9
    assert max(ages) <= LATENCY + 1.0 / AXIA_MAX_RATE + 1.0 / 1000.0 + 1e-9


def test_a_true_change_shows_after_the_latency() -> None:
    w, m = model(force_noise=(0.0, 0.0, 0.0), torque_noise=(0.0, 0.0, 0.0))
    w.advance(10)
    w.truth = np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0])
    w.advance(1)  # the step that carries the new wrench: its samples lie in (t − 1 ms, t]
    wrench, stamp, _ = read(w, m)
    assert wrench[2] == pytest.approx(100.0)
    assert stamp > w.time - STEP


def test_noise_at_rest_is_within_atis_bound_and_white() -> None:
    w, m = model(seed=7)
    rows = []
    for _ in range(6000):  # one delivered sample every 1 ms step, each a fresh internal sample
        w.advance(1)
        rows.append(read(w, m)[0])
    x = np.array(rows)
    # ATI's bound [S3] read as ±3 σ (the model's assumption, stated in its docstring): σ = bound / 3.
    assert np.allclose(x.std(axis=0), NOISE_BOUND / 3.0, rtol=0.05)
    # Readings beyond the 0.05 % bound are "abnormal" [S3]: at 3 σ, 0.27 % of Gaussian samples; at most 0.6 %.
    assert np.mean(np.abs(x) > NOISE_BOUND, axis=0).max() < 0.006
    assert np.all(np.abs(x.mean(axis=0)) < 5.0 * (NOISE_BOUND / 3.0) / np.sqrt(len(x)))  # zero mean
    # White: successive delivered samples are uncorrelated.
    for axis in range(6):
        r = np.corrcoef(x[:-1, axis], x[1:, axis])[0, 1]
        assert abs(r) < 0.05


def test_counts_are_one_millionth_of_a_newton_and_a_newton_metre() -> None:
    w, m = model(world=World(np.array([3.14159265, -2.0, 41.0, 0.123456789, 0.0, -0.5])))
    for _ in range(20):
        w.advance(1)
        counts = read(w, m)[0] * COUNTS
        assert np.allclose(counts, np.round(counts), atol=1e-6)


def test_no_filter_by_default_and_the_low_pass_runs_at_the_internal_rate() -> None:
    assert AtiSensorOptions().low_pass is None  # [S2] §5.4: power-on default, no filtering
    w, m = model(low_pass=100.0, force_noise=(0.0, 0.0, 0.0), torque_noise=(0.0, 0.0, 0.0), force_resolution=0.0)
    w.truth = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    w.advance(10)
    wrench, stamp, _ = read(w, m)
    # A single pole at 100 Hz: 1 − exp(−2π·100·t) of a step, t from the step's first sample to this one.
    t = stamp - (m.sample_time(1) + 1.0 / AXIA_MAX_RATE)
    assert wrench[2] == pytest.approx(1.0 - np.exp(-2.0 * np.pi * 100.0 * t), abs=0.02)
    assert wrench[2] < 1.0


def test_saturation_is_flagged_beyond_the_calibrated_range() -> None:
    w, m = model(world=World(np.array([0.0, 0.0, 950.0, 0.0, 0.0, 0.0])))  # Fz beyond SI-500-20's 900 N [S3]
    w.advance(2)
    assert m.sample(w.truth, w.time, 0).saturated
    w.truth = np.array([0.0, 0.0, 850.0, 0.0, 0.0, 0.0])
    w.advance(2)
    assert not m.sample(w.truth, w.time, 0).saturated


def test_deterministic_per_seed() -> None:
    def run(seed: int) -> np.ndarray:
        w, m = model(seed=seed, low_pass=500.0)
        out = []
        for _ in range(50):
            w.advance(2)
            out.append(read(w, m)[0])
        return np.array(out)

    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_reading_the_world_every_step_gives_the_same_samples() -> None:
    """The model reads the world's wrench after every step only when it must (a filter, or a sample older than a
    step); with the defaults it uses the wrench of the read. Forced either way it delivers the same samples."""

    class Moving(World):
        def read_reaction(self) -> np.ndarray:
            return np.array([0.1, -0.2, 10.0 + self.steps, 0.0, 0.01 * self.steps, 0.0])

    out = []
    for per_step in (True, False):
        w = Moving()
        m = AtiSensorModel(w, AtiSensorOptions(), 5, per_step=per_step)  # type: ignore[arg-type]
        rows = []
        for n in [1, 2, 3, 1, 2] * 250:  # 2.25 s: 17 800 samples, across blocks of draws
            w.advance(n)
            rows.append(np.concatenate([read(w, m)[0], [read(w, m)[1]]]))
        out.append(np.array(rows))
    assert AtiSensorModel(World(), AtiSensorOptions()).per_step is False  # type: ignore[arg-type]
    assert AtiSensorModel(World(), AtiSensorOptions(low_pass=100.0)).per_step is True  # type: ignore[arg-type]
    assert np.array_equal(out[0], out[1])


def test_options_are_strict_with_clear_errors() -> None:
    with pytest.raises(ValidationError, match="sample_rte"):
        AtiSensorOptions(sample_rte=1000)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="Nyquist"):
        AtiSensorOptions(sample_rate=976.0, low_pass=600.0)
    with pytest.raises(ValidationError, match="standard deviations"):
        AtiSensorOptions(force_noise=(0.1, -0.1, 0.1))
    with pytest.raises(ValidationError, match="latency"):
        AtiSensorOptions(latency="0.2 s")
    o = TwinSensorOptions(model="ati", ati={"sample_rate": "976 Hz", "latency": "1 ms", "low_pass": "50 Hz"})
    assert (o.ati.sample_rate, o.ati.latency, o.ati.low_pass) == (976.0, 0.001, 50.0)
    with pytest.raises(ValidationError, match="ati"):
        TwinSensorOptions(model="fast")


def test_the_twin_driver_selects_the_model() -> None:
    pytest.importorskip("pybullet")
    from drivers.twin.drivers import TwinArm, TwinForceTorqueSensor, TwinGripper
    from ftgrasp.hal import DriverContext

    context = DriverContext()
    ft = TwinForceTorqueSensor(TwinForceTorqueSensor.Options(model="ati", seed=2, scene={"name": "block"}), context)
    drivers = (ft, TwinArm(TwinArm.Options(), context), TwinGripper(None, context))
    try:
        for d in drivers:
            d.configure()
        assert isinstance(ft.model, AtiSensorModel)
        world = ft.world
        world.advance(0.002)
        s = ft.read()
        assert world.time - s.stamp >= LATENCY - 1e-9
        # At rest it feels the 1 kg tool's weight (TwinSensorOptions.tool_mass), within the noise.
        assert np.linalg.norm(s.wrench[:3]) == pytest.approx(9.80665, abs=0.5)
    finally:
        for d in drivers:
            d.close()


def test_the_fast_profile_loads_and_keeps_the_twins_time_spans() -> None:
    from ftgrasp.profile import load_profile

    fast, twin = load_profile("twin-fast"), load_profile("twin")
    assert fast.loop.period == pytest.approx(0.002)
    assert fast.drivers.ft.options["model"] == "ati"
    ratio = twin.loop.period / fast.loop.period  # 14
    counts = ["bias.samples", "motions.approach.max_ticks", "motions.backdrive.max_ticks", "motions.level.max_ticks",
              "motions.level.samples", "motions.level.flush_window", "motions.grasp.max_ticks",
              "motions.grasp.settle_ticks", "motions.force_feedback.max_ticks", "motions.force_feedback.settle_ticks",
              "motions.move.max_ticks", "calibrate.samples"]

    def value(p: object, key: str) -> float:
        for part in key.split("."):
            p = getattr(p, part)
        return p  # type: ignore[return-value]

    for key in counts:
        assert value(fast, key) == round(value(twin, key) * ratio), key
    # The watchdog's stand-still span: max(stale_ticks, stale_time / period) ticks, the same time.
    span = {p.loop.period * max(p.loop.stale_ticks, np.ceil(p.loop.stale_time / p.loop.period - 1e-9))
            for p in (fast, twin)}
    assert max(span) - min(span) < 1e-9
    # Per-tick gains: the same gain per second.
    for key in ("motions.grasp.force_gain", "motions.grasp.torque_gain", "motions.force_feedback.force_gain",
                "motions.force_feedback.torque_gain"):
        assert np.allclose(np.array(value(fast, key)) * ratio, value(twin, key), rtol=1e-5), key
