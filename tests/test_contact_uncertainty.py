"""The contact estimate's uncertainty: repeatability from the residuals, plus a model-consistency term, so that
the reported ``std_mm`` covers the error when the one-point-force model is violated and stays at the
repeatability when it holds."""

from __future__ import annotations

import math

import numpy as np

from ftgrasp.sensing.contact import estimate_contact

# One raw sample's noise: bench/contact_id.py's, the single-reading scatter of thesis Table 6.1 (tests/test_contact.py).
SIGMA = np.array([1.4] * 3 + [0.06] * 3)
N = 53  # samples in a hold: the twin profile's level.samples order of magnitude (1.5 s at 28 ms)


def _samples(rng: np.random.Generator, p: np.ndarray, f: np.ndarray, couple: np.ndarray | None = None,
             drift: np.ndarray | None = None) -> np.ndarray:
    """N noisy samples of the force ``f`` at ``p`` (t = p × f, thesis eq. 5.1), plus an unmodelled ``couple``
    (N·m) and a centre of pressure drifting linearly by ``drift`` (m) over the hold."""
    out = []
    for k in range(N):
        q = p if drift is None else p + drift * (k / (N - 1) - 0.5)
        t = np.cross(q, f) + (0.0 if couple is None else couple)
        out.append(np.concatenate([f, t]))
    return np.array(out) + rng.normal(size=(N, 6)) * SIGMA


def _contact(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    # A point on the 160 × 60 mm plate (puma_urdf.PLATE_SIZE), pressed with 20-80 N (the level hold's range on
    # the twin), leaning inside a 0.2 friction cone (the strategy's max_friction order).
    p = np.array([*rng.uniform([-0.06, -0.02], [0.06, 0.02]), 0.0])
    fn = rng.uniform(20.0, 80.0)
    f = np.array([*(rng.uniform(-0.2, 0.2, 2) * fn), -fn])
    return p, f


def test_clean_data_keep_the_uncertainty_at_the_repeatability() -> None:
    rng = np.random.default_rng(11)
    covered, inflation = 0, []
    for _ in range(40):
        p, f = _contact(rng)
        est = estimate_contact(_samples(rng, p, f))
        assert est.ok, est.reason
        err_mm = float(np.linalg.norm(est.point - p)) * 1e3
        covered += err_mm < 3.0 * est.std_mm
        inflation.append(est.std_mm / est.repeatability_mm)
        assert est.std_mm == math.hypot(est.repeatability_mm, est.model_mm)
    # A 2-D Gaussian error lies within 3 RMS-radial σ with probability 1 − e^(−9) ≈ 0.9999 (σ per axis = RMS/√2:
    # radius 3·√2 per-axis σ): allow 2 of 40 for the estimate of σ itself.
    assert covered >= 38
    # Under noise alone the sub-window spread is about √4 = 2 × the repeatability (four windows of a quarter of
    # the samples each) and the couple term about 0 (it counts its excess over its standard error), so the total
    # is about √(1 + 4) ≈ 2.2 × the repeatability: small, not a model error.
    assert 1.5 < float(np.median(inflation)) < 3.0


def test_an_unmodelled_couple_across_the_force_is_covered() -> None:
    """A couple (friction of a patch, a torque offset) is read as a moved point: its component across the force
    shifts the fit by |couple| / f_n. The part along the force is seen (the "couple" check's quantity), and the
    reported σ allows for the same size across it."""
    rng = np.random.default_rng(12)
    covered, repeatable, trials = 0, 0, 40
    for _ in range(trials):
        p, f = _contact(rng)
        # A torque offset of the same size on each axis, random signs, 0.02-0.08 N·m per axis (2-9 of the
        # testbed's torque units, LTU = 8.83e-3 N·m: docs/thesis-numbers.md); min_couple is raised so that the
        # couple check accepts them all. (An offset purely across the force would show nothing: see the
        # docstring of ContactEstimate.)
        c = rng.choice([-1.0, 1.0], size=3) * rng.uniform(0.02, 0.08)
        est = estimate_contact(_samples(rng, p, f, couple=c), min_couple=1.0)
        assert est.ok, est.reason
        err_mm = float(np.linalg.norm(est.point - p)) * 1e3
        covered += err_mm < 3.0 * est.std_mm
        repeatable += err_mm < 3.0 * est.repeatability_mm
    assert covered >= 0.95 * trials
    # The repeatability alone does not: the shift is |c_⊥| / f_n, up to some 6 mm at 20 N, against noise of
    # 1.4 N and 0.06 N·m averaged over the hold.
    assert repeatable < 0.5 * trials


def test_a_drifting_centre_of_pressure_is_covered() -> None:
    """A centre of pressure that moves during the hold (a settling load) by less than the "moves" check notices:
    the sub-windows disagree, and σ grows to cover the mean point's distance from any one moment's."""
    rng = np.random.default_rng(13)
    covered, grown, trials = 0, 0, 40
    for _ in range(trials):
        p, f = _contact(rng)
        drift = np.array([*rng.normal(size=2), 0.0])
        drift *= 0.002 / np.linalg.norm(drift)  # 2 mm over the hold
        est = estimate_contact(_samples(rng, p, f, drift=drift), residual_ratio=100.0)
        assert est.ok, est.reason
        # The truth to cover: where the contact was at the start of the hold (the drift's far end, 1 mm away).
        start = p - 0.5 * drift
        covered += float(np.linalg.norm(est.point - start)) * 1e3 < 3.0 * est.std_mm
        grown += est.spread_mm > est.repeatability_mm
    assert covered >= 0.95 * trials
    assert grown >= 0.9 * trials
