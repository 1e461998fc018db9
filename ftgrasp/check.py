"""``ftgrasp check``: open every driver of a profile and report what it is and how it behaves, moving nothing.

For the F/T sensor: its identity, the measured rate of new samples and the noise (standard deviation per axis)
over a short window, the samples' age and the device's declared filtering, and their sum, the sensing delay the
budget approach allows for (``motions.approach.sensing_delay``). For the arm and the gripper: their identity and
the state they report; for the gripper also what it measures (`GripperCapabilities.describe`: end switches, and
an opening readout or none). Actuators are configured but never activated, so no command can reach them. A
simulated cell is advanced in real time while it is measured.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftgrasp import registry
from ftgrasp.errors import DriverError, FtgraspError
from ftgrasp.hal import Arm, Driver, DriverContext, ForceTorqueSensor, Gripper
from ftgrasp.profile import Profile


@dataclass
class RoleReport:
    role: str
    driver: str
    ok: bool
    identity: dict[str, Any] = field(default_factory=dict)
    measured: dict[str, Any] = field(default_factory=dict)
    problem: str | None = None
    exit_code: int = 0  # of the error behind ``problem``: 2 for a profile/driver-name problem, 1 for a device


def measure_sensor(ft: ForceTorqueSensor, seconds: float, context: DriverContext) -> dict[str, Any]:
    """Sample ``ft`` for ``seconds``: new-sample rate (Hz), noise std per axis (N, N·m), sample age p99 (ms)."""
    seqs: list[int] = []
    wrenches: list[np.ndarray] = []
    ages: list[float] = []
    saturated = 0
    sim = context.simulation
    start = last = time.monotonic()
    while (now := time.monotonic()) - start < seconds:
        if sim is not None:
            sim.advance(now - last)
        last = now
        sample = ft.read()
        if not seqs or sample.seq != seqs[-1]:
            seqs.append(sample.seq)
            wrenches.append(sample.wrench.copy())
            saturated += bool(sample.saturated)
            stamp_now = sim.time if sim is not None and ft.simulated else time.monotonic()
            ages.append(stamp_now - sample.stamp)
        time.sleep(0.001)
    elapsed = time.monotonic() - start
    w = np.array(wrenches) if wrenches else np.zeros((0, 6))
    finite = np.all(np.isfinite(w), axis=1) if len(w) else np.zeros(0, dtype=bool)
    peak = np.abs(w[finite]).max(axis=0) if finite.any() else np.zeros(6)
    w = w[finite] if len(w) else w
    rate = (len(seqs) - 1) / elapsed if len(seqs) > 1 else 0.0
    return {
        "rate_hz": round(rate, 1),
        "samples": len(seqs),
        # what the loop refuses (`ftgrasp.watchdog`): a saturated gauge, a NaN or inf, a value beyond the range
        "saturated_samples": saturated,
        "nonfinite_samples": int(len(finite) - int(finite.sum())),
        "peak_force": round(float(peak[:3].max()), 3),
        "peak_torque": round(float(peak[3:].max()), 4),
        "noise_std": [round(float(v), 4) for v in (w.std(axis=0) if len(w) > 1 else np.zeros(6))],
        "mean": [round(float(v), 3) for v in (w.mean(axis=0) if len(w) else np.zeros(6))],
        "age_ms_p99": round(float(np.percentile(ages, 99)) * 1e3, 2) if ages else None,
        "filter_delay_ms": round(ft.filter_delay * 1e3, 2),
        # What the budget approach allows for between a force at the tool and the sample that shows it: a loop
        # reading at its own rate finds the newest sample on average half an interval older than when it came (the
        # 5th percentile of the ages here, read every millisecond), plus the device's own filtering. A profile may
        # give it as motions.approach.sensing_delay; without it the approach measures the age itself.
        "sensing_delay_ms": (round((float(np.percentile(ages, 5)) + 0.5 / rate + ft.filter_delay) * 1e3, 2)
                             if ages and rate > 0 else None),
    }


def check_profile(profile: Profile, seconds: float = 2.0, min_rate_hz: float = 1.0) -> list[RoleReport]:
    """Open each configured driver in turn and report; never raises for a device problem (it is reported)."""
    reports: list[RoleReport] = []
    cell = registry.build_cell(profile, keep_going=True)
    context = cell.context
    built: list[tuple[str, str, Driver]] = [(role, getattr(profile.drivers, role).driver, driver)
                                            for role, driver in cell.drivers.items()]
    for role, exc in cell.errors.items():
        reports.append(RoleReport(role, getattr(profile.drivers, role).driver, False, problem=str(exc),
                                  exit_code=exc.exit_code))
    try:
        for _, _, driver in built:
            with contextlib.suppress(DriverError):
                driver.configure()  # failures are reported below, per role
        for role, name, driver in built:
            reports.append(_check_one(role, name, driver, context, seconds, min_rate_hz, profile))
    finally:
        for _, _, driver in built:
            with contextlib.suppress(Exception):
                driver.close()
    order = {"ft": 0, "arm": 1, "gripper": 2}
    return sorted(reports, key=lambda r: order[r.role])


def _refused(measured: dict[str, Any], profile: Profile) -> str | None:
    """What would stop every motion on its first ticks, as the loop judges samples (`ftgrasp.watchdog`): a
    saturated gauge, a NaN or inf, a reading beyond the sensor's range, samples older than
    ``loop.max_sample_age``, or new ones further apart than the sequence number may stand still
    (``loop.stale_ticks`` ticks and ``loop.stale_time``); None when none of these."""
    loop, lim = profile.loop, profile.limits
    n = measured.get("samples") or 0
    if measured.get("saturated_samples"):
        return (f"the sensor reports a saturated gauge in {measured['saturated_samples']} of {n} samples: every "
                "motion would stop on the first; unload it, or check its range and calibration")
    if measured.get("nonfinite_samples"):
        return (f"{measured['nonfinite_samples']} of {n} samples hold NaN or inf: every motion would stop on the "
                "first; check the sensor and its cable")
    if measured.get("peak_force", 0.0) > lim.sensor_force_range or measured.get("peak_torque", 0.0) > \
            lim.sensor_torque_range:
        return (f"readings up to {measured['peak_force']:g} N and {measured['peak_torque']:g} N*m, beyond the "
                f"sensor's range (limits.sensor_force_range {lim.sensor_force_range:g} N, sensor_torque_range "
                f"{lim.sensor_torque_range:g} N*m): every motion would stop on them; unload the sensor, or give "
                "the range of the sensor fitted")
    age = measured.get("age_ms_p99")
    if age is not None and age > loop.max_sample_age * 1e3:
        return (f"samples arrive {age:g} ms old (p99), older than loop.max_sample_age "
                f"{loop.max_sample_age * 1e3:g} ms: every motion would stop on a stale sample; check the link's "
                "latency, or raise loop.max_sample_age")
    rate = float(measured.get("rate_hz") or 0.0)
    allowed = max(loop.stale_ticks * loop.period, loop.stale_time)
    if rate > 0.0 and 1.0 / rate > allowed:
        return (f"new samples {1e3 / rate:.0f} ms apart ({rate:g} Hz), longer than the loop lets the sequence "
                f"number stand still ({allowed * 1e3:g} ms: loop.stale_ticks x loop.period, loop.stale_time): "
                "every motion would stop as if the sensor had; check the sensor's output rate")
    return None


def _check_one(role: str, name: str, driver: Driver, context: DriverContext, seconds: float,
               min_rate_hz: float, profile: Profile | None = None) -> RoleReport:
    report = RoleReport(role, name, True)
    try:
        if driver.state.value == "unconfigured":
            driver.configure()  # raises the driver's own message
        report.identity = driver.identity()
        if isinstance(driver, ForceTorqueSensor):
            driver.activate()
            report.measured = measure_sensor(driver, seconds, context)
            if report.measured["rate_hz"] < min_rate_hz:
                report.ok = False
                report.exit_code = 1
                report.problem = (f"no new samples ({report.measured['rate_hz']} Hz over {seconds:g} s): "
                                  "the sensor is not streaming; check its link and power")
            elif profile is not None:
                refused = _refused(report.measured, profile)
                if refused is not None:
                    report.ok, report.exit_code, report.problem = False, 1, refused
        elif isinstance(driver, Arm):
            state = driver.read()
            report.measured = {"flange_xyz_mm": [round(float(v) * 1e3, 2) for v in state.flange[:3, 3]],
                               "joints_deg": None if state.joints is None else
                               [round(float(np.degrees(v)), 2) for v in state.joints]}
        elif isinstance(driver, Gripper):
            g = driver.read()
            report.measured = {"capabilities": driver.capabilities().describe(),
                               "opening_mm": None if g.opening is None else round(g.opening * 1e3, 2),
                               "open_switch": g.open_switch, "closed_switch": g.closed_switch,
                               "pressure_ok": g.pressure_ok}
    except FtgraspError as exc:
        report.ok = False
        report.problem = str(exc)
        report.exit_code = exc.exit_code
    return report
