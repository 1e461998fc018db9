"""Gravity: the payload's wrench, compensation after a bias (and without one), identification from static
poses with its accuracy and its refusals, the calibration poses, and the payload file round trip."""

from __future__ import annotations

import math
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ftgrasp import spatial
from ftgrasp.profile import GravitySettings, PayloadSettings, load_profile
from ftgrasp.sensing.gravity import (
    GravityCompensator,
    IdentificationError,
    Payload,
    generate_poses,
    gravity_wrench,
    identify_payload,
    load_payload,
    save_payload,
)
from ftgrasp.sensing.pipeline import WrenchPipeline
from tests.fixtures import MINIMAL

G = np.array([0.0, 0.0, -9.80665])  # standard gravity (3rd CGPM, 1901)
PAYLOAD = Payload(1.5, np.array([0.004, -0.003, 0.055]), np.array([1.2, -2.5, 0.7]), np.array([0.11, -0.05, 0.02]))
TOOL_DOWN = spatial.rot_x(math.pi)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return spatial.exp_so3(rng.normal(size=3))


def readings(payload: Payload, Rs: np.ndarray) -> np.ndarray:
    offsets = np.concatenate([payload.force_offset, payload.torque_offset])
    return np.array([gravity_wrench(payload, R) + offsets for R in Rs])


def gravity_in_sensor(Rs: np.ndarray) -> np.ndarray:
    """u_i = R_iᵀ g, gravity in the sensor frame at each pose (N×3, m/s²)."""
    return np.array([R.T @ G for R in Rs])


def scaled_condition(Rs: np.ndarray) -> float:
    """The condition number of the identification's regressor, built here from the statics: per pose the force
    is m·u + f0 and the torque (m·c) × u + t0 = −[u]×·(m·c) + t0, unknowns (m, m·c, f0, t0); columns scaled to
    unit norm, as `PayloadFit.condition` documents."""
    rows = []
    for u in gravity_in_sensor(Rs):
        rows.append(np.hstack([u[:, None], np.zeros((3, 3)), np.eye(3), np.zeros((3, 3))]))
        rows.append(np.hstack([np.zeros((3, 1)), -spatial.skew(u), np.zeros((3, 3)), np.eye(3)]))
    A = np.vstack(rows)
    sv = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    return float(sv[0] / sv[-1])


def expected_std(Rs: np.ndarray, sigma_f: float, sigma_t: float, payload: Payload) -> tuple[float, np.ndarray]:
    """Standard errors of the least-squares mass and centre of mass for readings of noise σ_f, σ_t (N, N·m) per
    component: the offsets are intercepts, so with d_i = u_i − ū, var(m) = σ_f² / Σ|d_i|² and
    cov(m·c) = σ_t² (Σ [d_i]×ᵀ[d_i]×)⁻¹ = σ_t² (Σ |d_i|² I − d_i d_iᵀ)⁻¹; c = (m·c)/m to first order."""
    d = gravity_in_sensor(Rs)
    d = d - d.mean(axis=0)
    var_m = sigma_f**2 / float(np.sum(d**2))
    cov_mc = sigma_t**2 * np.linalg.inv(sum(float(x @ x) * np.eye(3) - np.outer(x, x) for x in d))
    var_c = (np.diag(cov_mc) + payload.com**2 * var_m) / payload.mass**2
    return math.sqrt(var_m), np.sqrt(var_c)


# --- the gravity wrench -----------------------------------------------------------------------------------
def test_gravity_wrench_of_a_hanging_tool() -> None:
    p = Payload(2.0, np.array([0.0, 0.0, 0.1]))
    # Sensor Z down: the weight pulls along the sensor's +Z, and the centre of mass on Z makes no torque.
    assert gravity_wrench(p, TOOL_DOWN) == pytest.approx([0, 0, 2 * 9.80665, 0, 0, 0], abs=1e-12)
    # Tool horizontal (sensor Z along base X): the weight is across the tool, 0.1 m out: 1.96 N·m.
    w = gravity_wrench(p, spatial.rot_y(math.pi / 2))
    assert w[:3] == pytest.approx([2 * 9.80665, 0, 0], abs=1e-12)
    assert w[3:] == pytest.approx([0, 0.1 * 2 * 9.80665, 0], abs=1e-12)


def test_gravity_wrench_is_the_weight_moved_from_the_centre_of_mass() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = random_rotation(rng)
        weight_at_com = np.concatenate([PAYLOAD.mass * R.T @ G, np.zeros(3)])
        expected = spatial.wrench_transform(spatial.transform(p=PAYLOAD.com), weight_at_com)
        assert gravity_wrench(PAYLOAD, R) == pytest.approx(expected, abs=1e-12)


# --- compensation ------------------------------------------------------------------------------------------
def test_compensate_after_a_bias_removes_the_gravity_change_exactly() -> None:
    rng = np.random.default_rng(1)
    offsets = np.concatenate([PAYLOAD.force_offset, PAYLOAD.torque_offset])
    for _ in range(50):
        R_bias, R = random_rotation(rng), random_rotation(rng)
        contact = rng.normal(size=6) * 10
        bias = offsets + gravity_wrench(PAYLOAD, R_bias)  # what the sensor reads at rest at R_bias
        raw = contact + offsets + gravity_wrench(PAYLOAD, R)
        w = raw - bias
        GravityCompensator(PAYLOAD, G, R_bias).compensate(w, R)
        assert w == pytest.approx(contact, abs=1e-12)


def test_compensate_without_a_bias_removes_offsets_and_the_whole_weight() -> None:
    rng = np.random.default_rng(2)
    comp = GravityCompensator(PAYLOAD, G)
    offsets = np.concatenate([PAYLOAD.force_offset, PAYLOAD.torque_offset])
    for _ in range(50):
        R, contact = random_rotation(rng), rng.normal(size=6)
        w = contact + offsets + gravity_wrench(PAYLOAD, R)
        comp.compensate(w, R)
        assert w == pytest.approx(contact, abs=1e-12)


def test_rebias_follows_a_new_bias_and_the_pipeline_uses_the_compensator() -> None:
    R1, R2, R = spatial.rpy(0.1, 0.2, 0.3), spatial.rpy(-0.3, 0.1, 1.0), spatial.rpy(0.4, -0.2, 0.0)
    offsets = np.concatenate([PAYLOAD.force_offset, PAYLOAD.torque_offset])
    comp = GravityCompensator(PAYLOAD, G, R1)
    pipe = WrenchPipeline(np.eye(4), gravity=comp)
    pipe.set_bias(offsets + gravity_wrench(PAYLOAD, R2))
    comp.rebias(R2)
    contact = np.array([0.0, 0.0, -20.0, 0.5, -0.2, 0.0])
    assert pipe.process(contact + offsets + gravity_wrench(PAYLOAD, R), R) == pytest.approx(contact, abs=1e-12)
    # Rebiased to R1 while the bias holds the weight at R2: the pipe is off by the weight's change between them.
    comp.rebias(R1)
    stale = pipe.process(contact + offsets + gravity_wrench(PAYLOAD, R), R) - contact
    assert stale == pytest.approx(gravity_wrench(PAYLOAD, R1) - gravity_wrench(PAYLOAD, R2), abs=1e-12)


def test_from_settings_honours_compensate_off() -> None:
    settings = PayloadSettings(mass="1.2 kg", com=["0 mm", "0 mm", "40 mm"])
    assert GravityCompensator.from_settings(settings, GravitySettings(compensate=False)) is None
    comp = GravityCompensator.from_settings(settings, GravitySettings())
    assert comp is not None and comp.payload.mass == pytest.approx(1.2)
    assert comp.payload.com == pytest.approx([0, 0, 0.04])


def test_compensate_allocates_nothing() -> None:
    comp, w, R = GravityCompensator(PAYLOAD, G, np.eye(3)), np.zeros(6), spatial.rpy(0.1, 0.2, 0.3)

    def peak(fn: Callable[[], object]) -> int:
        fn()
        tracemalloc.start()
        try:
            tracemalloc.reset_peak()
            start = tracemalloc.get_traced_memory()[0]
            for _ in range(500):
                fn()
            return tracemalloc.get_traced_memory()[1] - start
        finally:
            tracemalloc.stop()

    assert peak(lambda: comp.compensate(w, R)) <= peak(lambda: None)


# --- identification ----------------------------------------------------------------------------------------
def test_noiseless_identification_is_exact() -> None:
    Rs = generate_poses(6, math.radians(30), TOOL_DOWN)
    fit = identify_payload(Rs, readings(PAYLOAD, Rs))
    assert fit.mass == pytest.approx(PAYLOAD.mass, rel=1e-12)
    assert fit.com == pytest.approx(PAYLOAD.com, abs=1e-12)
    assert fit.force_offset == pytest.approx(PAYLOAD.force_offset, abs=1e-10)
    assert fit.torque_offset == pytest.approx(PAYLOAD.torque_offset, abs=1e-12)
    assert fit.force_rms < 1e-12 and fit.torque_rms < 1e-12
    assert fit.n_poses == 6 and fit.condition == pytest.approx(scaled_condition(Rs), rel=1e-9)


@pytest.mark.parametrize("seed", [3, 17, 2024])
def test_noisy_identification_meets_1_percent_and_2_mm(seed: int) -> None:
    """6 poses in a 30° cone; each reading the mean of 150 samples of σ 0.5 N / 0.02 N·m (bench/gravity_id.py)."""
    rng = np.random.default_rng(seed)
    Rs = generate_poses(6, math.radians(30), TOOL_DOWN @ spatial.rot_y(rng.uniform(-0.1, 0.1)))
    sigma = np.array([0.5] * 3 + [0.02] * 3)
    noisy = readings(PAYLOAD, Rs) + rng.normal(size=(6, 150, 6)).mean(axis=1) * sigma
    fit = identify_payload(Rs, noisy)
    mass_err = abs(fit.mass - PAYLOAD.mass)
    sigma_m, sigma_c = expected_std(Rs, 0.5 / math.sqrt(150), 0.02 / math.sqrt(150), PAYLOAD)
    # calibrate's 1 % target (CalibrateSettings.samples: 6 poses × 150 samples): 15 g, about 4 σ_m (σ_m = 3.8 g)
    assert mass_err / PAYLOAD.mass < 0.01
    assert mass_err < 4 * sigma_m  # within 4 of the standard errors expected from the poses and the noise
    # each axis within 3.29 σ_c (the normal distribution's two-sided 99.9 % point): a box of diagonal < 1 mm
    assert np.all(np.abs(fit.com - PAYLOAD.com) < 3.29 * sigma_c)
    # The reported uncertainties are honest: the errors are within 4 standard errors (a normal deviate: p < 1e-4).
    assert mass_err < 4 * fit.mass_std
    assert np.all(np.abs(fit.com - PAYLOAD.com) < 4 * fit.com_std + 1e-12)
    # RMS of the force residuals: σ/√150 per reading times √(14/18) (18 force rows, 4 unknowns m, f0), and a χ
    # with 14 degrees of freedom spreads by 1/√28 = 19 %: rel 0.5 is over two of those either way
    assert fit.force_rms == pytest.approx(0.5 / math.sqrt(150), rel=0.5)


def test_poses_tilted_about_one_axis_are_refused_naming_the_missing_roll() -> None:
    Rs = np.array([TOOL_DOWN @ spatial.rot_y(a) for a in np.radians([0, 10, 20, -15, 30])])
    with pytest.raises(IdentificationError) as info:
        identify_payload(Rs, readings(PAYLOAD, Rs))
    msg = str(info.value)
    assert msg.startswith("all 5 poses tilt about the sensor's Y axis only")
    assert "never moves along Y" in msg
    assert msg.endswith("add a pose tilted about X (roll)")


def test_poses_rolled_only_are_refused_naming_the_missing_pitch() -> None:
    Rs = np.array([TOOL_DOWN @ spatial.rot_x(a) for a in np.radians([0, 25, -25, 12])])
    with pytest.raises(IdentificationError, match=r"tilt about the sensor's X axis only .* add a pose tilted "
                                                  r"about Y \(pitch\)$"):
        identify_payload(Rs, readings(PAYLOAD, Rs))


def test_yaw_only_poses_are_refused_as_one_gravity_direction() -> None:
    Rs = np.array([TOOL_DOWN @ spatial.rot_z(a) for a in np.radians([0, 90, 180, 270])])
    with pytest.raises(IdentificationError) as info:
        identify_payload(Rs, readings(PAYLOAD, Rs))
    msg = str(info.value)
    assert "all 4 poses see gravity from the same direction" in msg
    assert "rotating about Z, along gravity, does not help" in msg
    assert msg.endswith("add poses tilted about X (roll) and Y (pitch)")


def test_with_the_tool_horizontal_the_missing_rotation_can_be_yaw() -> None:
    # Sensor Z horizontal (along base X), gravity along the sensor's X: pitching moves gravity along Z only.
    base = spatial.rot_y(math.pi / 2)
    Rs = np.array([base @ spatial.rot_y(a) for a in np.radians([0, 20, -20])])
    with pytest.raises(IdentificationError, match=r"add a pose tilted about Z \(yaw\)$"):
        identify_payload(Rs, readings(PAYLOAD, Rs))
    # generate_poses knows: it uses the tool's Z there, and the fit works.
    Rs = generate_poses(6, math.radians(30), base)
    fit = identify_payload(Rs, readings(PAYLOAD, Rs))
    assert fit.mass == pytest.approx(PAYLOAD.mass, rel=1e-12)


def test_too_few_poses_and_no_mass_are_refused() -> None:
    Rs = generate_poses(3, math.radians(30), TOOL_DOWN)
    with pytest.raises(IdentificationError, match="need at least 3 poses to identify the payload, got 2"):
        identify_payload(Rs[:2], readings(PAYLOAD, Rs[:2]))
    assert identify_payload(Rs, readings(PAYLOAD, Rs)).mass == pytest.approx(1.5)  # three are enough
    empty = Payload(0.0, force_offset=np.array([1.0, 2.0, 3.0]))
    with pytest.raises(IdentificationError, match="not above its noise"):
        identify_payload(Rs, readings(empty, Rs))
    assert IdentificationError.exit_code == 1


def test_shapes_are_checked() -> None:
    Rs = generate_poses(4, 0.3)
    with pytest.raises(ValueError, match="N×6"):
        identify_payload(Rs, np.zeros((3, 6)))


# --- calibration poses -------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 6, 9, 17, 25])
def test_generated_poses_stay_in_the_cone_and_spread(n: int) -> None:
    cone = math.radians(30)
    base = TOOL_DOWN @ spatial.rot_z(0.7)
    Rs = generate_poses(n, cone, base)
    assert Rs.shape == (n, 3, 3)
    assert Rs[0] == pytest.approx(base)
    for R in Rs:
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
        assert spatial.rotation_angle(base.T @ R) <= cone + 1e-12  # so every tool axis tilts ≤ 30°
    angles = [spatial.rotation_angle(Rs[i].T @ Rs[j]) for i in range(n) for j in range(i)]
    # no two poses closer than the gravity spread identify_payload needs (min_spread, 3° by default)
    assert min(angles) > math.radians(3)
    condition = identify_payload(Rs, readings(PAYLOAD, Rs)).condition
    assert condition == pytest.approx(scaled_condition(Rs), rel=1e-9)
    # more poses are never conditioned worse than the three the fit needs at least, in the same cone
    assert condition <= scaled_condition(generate_poses(3, cone, base)) * (1 + 1e-12)


def test_six_poses_are_the_start_the_four_tilts_and_a_diagonal() -> None:
    Rs = generate_poses(6, math.radians(20))  # base = identity: gravity along −Z of the frame
    tilts = [spatial.log_so3(R) for R in Rs[1:]]
    axes = [r / np.linalg.norm(r) for r in tilts]
    assert all(np.linalg.norm(r) == pytest.approx(math.radians(20)) for r in tilts)
    assert axes[0] == pytest.approx([1, 0, 0]) and axes[2] == pytest.approx([-1, 0, 0])
    assert abs(axes[1][1]) == pytest.approx(1) and abs(axes[3][1]) == pytest.approx(1)
    assert np.abs(axes[4]) == pytest.approx([math.sqrt(0.5), math.sqrt(0.5), 0])


# --- the payload file --------------------------------------------------------------------------------------
def test_payload_file_round_trips_through_a_profile(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    Rs = generate_poses(6, math.radians(30), TOOL_DOWN)
    fit = identify_payload(Rs, readings(PAYLOAD, Rs) + rng.normal(size=(6, 6)) * 0.01)
    path = save_payload(tmp_path / "cal" / "payload.yaml", fit)
    text = path.read_text(encoding="utf-8")
    assert "mass: 1.5" in text and " kg" in text and " mm" in text and "fit:" in text
    profile_path = tmp_path / "p.yaml"
    profile_path.write_text(MINIMAL + "payload: {file: cal/payload.yaml}\n", encoding="utf-8")
    p = load_profile(str(profile_path))
    # save_payload writes 6 significant digits: a relative error of at most 5e-6
    assert p.payload.mass == pytest.approx(fit.mass, rel=1e-5)
    assert p.payload.com == pytest.approx(tuple(fit.com), rel=1e-5, abs=1e-9)
    assert p.payload.force_offset == pytest.approx(tuple(fit.force_offset), rel=1e-5, abs=1e-9)
    assert p.payload.torque_offset == pytest.approx(tuple(fit.torque_offset), rel=1e-5, abs=1e-9)
    loaded = load_payload(path)
    assert loaded.mass == p.payload.mass and tuple(loaded.com) == p.payload.com
    # Saving what was loaded writes the same values again.
    again = load_payload(save_payload(tmp_path / "again.yaml", loaded))
    assert again.mass == loaded.mass and np.array_equal(again.com, loaded.com)
