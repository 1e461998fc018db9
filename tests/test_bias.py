"""Bias at rest: the mean of N samples, refused (with the spread) when the samples show motion or contact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ftgrasp.errors import SafetyFault
from ftgrasp.profile import load_profile
from ftgrasp.sensing.bias import BiasRefused, compute_bias
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach


def test_bias_is_the_mean_at_rest() -> None:
    rng = np.random.default_rng(0)
    true = np.array([1.0, -2.0, 11.8, 0.05, -0.03, 0.001])
    sigma = np.array([0.3, 0.3, 0.3, 0.005, 0.005, 0.005])
    samples = true + rng.normal(0, sigma, size=(200, 6))
    b = compute_bias(samples, max_force_spread=1.0, max_torque_spread=0.02)
    # the mean of 200 samples has standard error σ/√200; 3.29 is the normal distribution's two-sided 99.9 % point
    assert np.allclose(b, true, rtol=0, atol=3.29 * sigma / np.sqrt(200))


def test_bias_refused_when_moving_or_touching() -> None:
    ramp = np.zeros((20, 6))
    ramp[:, 2] = np.linspace(0.0, 30.0, 20)  # pressing on something
    with pytest.raises(BiasRefused) as info:
        compute_bias(ramp, max_force_spread=2.0, max_torque_spread=0.05)
    assert "not at rest" in str(info.value)
    assert info.value.evidence["force_spread_N"] == pytest.approx(np.std(ramp[:, 2]), rel=1e-9)
    # The message names the quantity that failed and the key that governs it, and only that one.
    assert f"force spread {np.std(ramp[:, 2]):.3g} N" in str(info.value)  # a 0-30 N ramp's std: 9.1 N
    assert "raise bias.max_force_spread" in str(info.value)
    assert "torque" not in str(info.value) and info.value.evidence["failed"] == ["bias.max_force_spread"]
    twisted = np.zeros((20, 6))
    twisted[:, 5] = np.linspace(0.0, 1.0, 20)  # a torque that changes: the tool turning against something
    with pytest.raises(BiasRefused) as info:
        compute_bias(twisted, max_force_spread=2.0, max_torque_spread=0.05)
    assert f"torque spread {np.std(twisted[:, 5]):.3g} N*m" in str(info.value)
    assert str(info.value).endswith("raise bias.max_torque_spread")
    assert "force spread" not in str(info.value)
    with pytest.raises(BiasRefused, match="NaN"):
        compute_bias(np.full((3, 6), np.nan), 2.0, 0.05)


def test_session_refuses_to_bias_a_noisy_sensor(tmp_path: Path) -> None:
    profile = load_profile("sim", ["drivers.ft.options.noise_force=5 N", "bias.samples=30"])
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault, match="bias refused"), s:
        approach(s)


def test_an_out_of_range_sample_is_never_used(tmp_path: Path) -> None:
    profile = load_profile("sim", ["limits.sensor_force_range=40 N", "drivers.ft.options.noise_force=0"])
    s = Session(profile, "approach", out=tmp_path)
    with pytest.raises(SafetyFault, match="out of the sensor's range") as info, s:
        approach(s)
    assert abs(info.value.evidence["wrench"][2]) > 40.0  # the range set above
