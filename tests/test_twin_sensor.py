"""The twin's testbed sensor model (drivers.twin.sensor_model): internal rate, window filter delay, delivery
staleness, quantisation, noise at rest and with speed, determinism, the vibration process and its seed."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("pybullet")

from drivers.twin.drivers import TwinArm, TwinForceTorqueSensor, TwinGripper
from drivers.twin.options import TwinSensorOptions
from drivers.twin.physics import TIME_STEP
from drivers.twin.sensor_model import FTU, LTU, TestbedSensorModel, Vibration
from ftgrasp import spatial
from ftgrasp.hal import DriverContext

PERIOD = 0.028


class Cell:
    def __init__(self, testbed: dict[str, Any] | None = None, seed: int | None = 1) -> None:
        self.context = DriverContext()
        opts = {"model": "testbed", "testbed": testbed or {}, "seed": seed, "scene": {"name": "block"}}
        self.ft = TwinForceTorqueSensor(TwinForceTorqueSensor.Options(**opts), self.context)
        self.arm = TwinArm(TwinArm.Options(), self.context)
        self.gripper = TwinGripper(None, self.context)
        for d in (self.ft, self.arm, self.gripper):
            d.configure()
            d.activate()
        self.world = self.ft.world
        self.model = self.ft.model
        assert isinstance(self.model, TestbedSensorModel)
        self.tool = self.arm.tool_pose()

    def tick(self) -> np.ndarray:
        self.world.advance(PERIOD)
        return self.ft.read().wrench.copy()

    def move_up(self, speed: float, seconds: float) -> list[np.ndarray]:
        out = []
        T = self.tool.copy()
        for _ in range(round(seconds / PERIOD)):
            T = T @ spatial.transform(None, (0.0, 0.0, -speed * PERIOD))
            self.arm.write(T @ spatial.inverse(self.world.E))
            out.append(self.tick())
        return out

    def close(self) -> None:
        for d in (self.ft, self.arm, self.gripper):
            d.close()


@pytest.mark.parametrize(("window_filter", "rate"), [(False, 104), (True, 83)])
def test_internal_rate(window_filter: bool, rate: int) -> None:
    c = Cell({"window_filter": window_filter})
    try:
        n0 = c.model.samples
        for _ in range(round(1.0 / PERIOD)):
            c.tick()
        elapsed = round(1.0 / PERIOD) * PERIOD
        assert abs((c.model.samples - n0) / elapsed - rate) <= 2
    finally:
        c.close()


def test_window_filter_step_reaches_90_percent_after_4_internal_samples() -> None:
    c = Cell({"force_noise": 0.0, "torque_noise": 0.0, "quantise": False, "start_mass": 0.0})
    try:
        m = c.model
        base = m.outputs[-1].wrench[2]
        n0 = m.samples
        step = 100.0  # a step of the true wrench: 100 N more along the sensor Z, held
        real = c.world.read_reaction
        c.world.read_reaction = lambda: real() + np.array([0.0, 0.0, step, 0.0, 0.0, 0.0])  # type: ignore[method-assign]
        c.tick()
        c.tick()
        levels = [(o.wrench[2] - base) / step for o in m.outputs[-(m.samples - n0):]]
        first = next(i for i, v in enumerate(levels) if v >= 0.9) + 1
        assert first == 4, levels
    finally:
        c.close()


def test_delivered_sample_is_at_most_one_internal_period_plus_latency_old() -> None:
    c = Cell({"latency": 0.005})
    try:
        worst = 0.0
        seqs = []
        for _ in range(60):
            c.tick()
            sample = c.ft.read()
            # The sample carries the sensor's own stamp and counter: the internal sample it is.
            assert (sample.stamp, sample.seq) == (c.model.delivered_time, c.model.delivered_seq)
            seqs.append(sample.seq)
            worst = max(worst, c.world.time - sample.stamp)
        assert worst <= 1.0 / 83.0 + 0.005 + 1e-6
        assert worst >= 0.005
        # 83 internal samples a second read every 28 ms: 2 or 3 new ones per read (83 × 0.028 = 2.3).
        assert set(np.diff(seqs)) <= {2, 3}
    finally:
        c.close()


def test_quantisation_to_whole_ftu_and_ltu() -> None:
    c = Cell({"quantise": True})
    try:
        for _ in range(10):
            w = c.tick()
            assert np.allclose(w[:3] / FTU, np.round(w[:3] / FTU), atol=1e-9)
            assert np.allclose(w[3:] / LTU, np.round(w[3:] / LTU), atol=1e-9)
    finally:
        c.close()


def test_noise_at_rest_within_3_ftu_filtered() -> None:
    c = Cell()
    try:
        w = np.array([c.tick() for _ in range(150)])
        dev = np.abs(w[:, :3] - w[:, :3].mean(axis=0)).max()
        assert dev <= 3 * FTU
    finally:
        c.close()


def test_noise_grows_with_speed() -> None:
    peaks = []
    for speed in (0.0036, 0.018):
        c = Cell()
        try:
            bias = np.mean([c.tick() for _ in range(4)], axis=0)
            w = np.array(c.move_up(speed, 3.0))
            peaks.append(float(np.abs(w[:, 2] - bias[2]).max()))
        finally:
            c.close()
    assert peaks[0] <= 3 * FTU
    assert peaks[1] > 2 * peaks[0], peaks


def test_deterministic_with_a_seed() -> None:
    runs = []
    for seed in (7, 7, 8):
        c = Cell(seed=seed)
        try:
            runs.append(np.array(c.move_up(0.018, 0.5)))
        finally:
            c.close()
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_the_noise_seed_falls_back_to_the_scenes_seed_then_0() -> None:
    assert TwinSensorOptions(seed=4, scene={"seed": 9}).noise_seed == 4
    assert TwinSensorOptions(scene={"seed": 9}).noise_seed == 9
    assert TwinSensorOptions().noise_seed == 0


def _vibration(seed: int = 1) -> Vibration:
    o = TwinSensorOptions().testbed  # the default model: 40 Hz band, damping 0.08
    return Vibration(np.random.default_rng(seed), o.vibration_frequency, o.vibration_damping, TIME_STEP)


@pytest.mark.parametrize(("frequency", "damping"), [
    (None, None),  # the default model: 40 Hz, 0.08
    (400.0, 0.9),  # a heavily damped high band: chunks of 4 steps
    (500.0, 0.08),  # the band at the 1 kHz step's Nyquist rate: a real pole, stepped one by one
    (499.9999, 0.01),  # a pole 6e-7 off the real axis, where Im(p·y)/Im(p) would lose digits: stepped too
    (0.01, 0.5),  # the same near 0 Hz
    (1.0, 0.01),  # a slow, lightly damped one: one chunk a block
])
def test_the_vibration_at_the_samples_is_the_per_step_recursion_across_blocks(frequency: float | None,
                                                                              damping: float | None) -> None:
    """The process computed a block at a time and asked for at sample steps (every 12th, as the 83 Hz sensor
    does, past two block ends) is the AR(2) recursion x[n+1] = a1·x[n] + a2·x[n−1] + gain·w[n+1] run step by step
    from zero on the same draws in the same order."""
    o = TwinSensorOptions().testbed
    v = Vibration(np.random.default_rng(5), frequency or o.vibration_frequency, damping or o.vibration_damping,
                  TIME_STEP)
    rng = np.random.default_rng(5)  # the same stream the process draws from, a block of 4096 rows at a time
    n = 9000
    draws = np.vstack([rng.standard_normal((4096, 6)) for _ in range(3)])[:n]
    x1, x2 = np.zeros(6), np.zeros(6)
    expected = []
    for w in draws:
        x1, x2 = v.a1 * x1 + v.a2 * x2 + v.gain * w, x1
        expected.append(x1)
    for step in range(0, n + 1, 12):
        got = v.at(step)
        want = np.zeros(6) if step == 0 else expected[step - 1]
        assert np.abs(got - want).max() < 1e-9 * max(1.0, float(np.abs(want).max())), step
    # never back in time: an earlier step gives the latest one asked for
    assert np.array_equal(v.at(12), v.at(n - n % 12))


def test_the_vibration_has_unit_rms_and_its_band_at_the_set_frequency() -> None:
    v = _vibration()
    n = 40_000
    x = np.array([v.at(step)[0] for step in range(1, n + 1)])
    assert np.sqrt(np.mean(x**2)) == pytest.approx(1.0, rel=0.1)
    spectrum = np.abs(np.fft.rfft(x)) ** 2
    freqs = np.fft.rfftfreq(n, d=TIME_STEP)
    smooth = np.convolve(spectrum, np.ones(200) / 200, mode="same")
    assert freqs[np.argmax(smooth)] == pytest.approx(TwinSensorOptions().testbed.vibration_frequency, abs=4.0)
