"""The contact transient: how hard each approach law hits, holds and how well it predicts it; and how well the
contact point is identified on the lug and the pin, against its stated uncertainty.

Part 1, the block scene (a flat face 50 mm below the tool at the start, the strategy told it lies at 50 mm
± 6.35 mm, Table 3.1's dz), for every contact stiffness {2e5, 1e6, 3e6 N/m} × nominal speed {3.6, 18 mm/s}
(``motions.approach.speed``; the thesis moved at both, §6.5.1) × loop {28 ms with the testbed's LORD sensor
model, 2 ms with the fast ATI-class model (profile twin-fast)}, both laws in the same run:

- ``thesis``: the thesis's law (``motions.approach.schedule: constant``, no force-rise detection): the nominal
  speed all the way, contact at the 50 FTU level;
- ``ftgrasp``: the budget schedule: ``free_speed`` to the band's edge, then the contact speed the peak budget
  allows, with force-rise detection. It is not told the block's stiffness: it assumes the profile's default
  (3e6 N/m) until its hold has measured one.

Each then holds the contact (`ftgrasp.strategy.approach.hold_contact`, 40 samples). Per case: the delivered force
at contact; the contact's peak (``peak``: the delivered samples of the approach and of the hold until its first
move, the transient the approach caused); the true contact force's largest over the run (the twin's truth,
through the report layer); the hold's peak over its identification samples (``hold_peak``) and on the way to them
(``hold_regulating_peak``); the overshoot (peak − threshold) / threshold; the peaks the approach predicted: a
priori with the stiffness it assumed (``predicted_peak``), and, with the stiffness the hold then measured, the
expected one (half a tick of phase) and the one from the force it read when it declared contact, whose tick
phase is in that reading (``predicted_peak_at_contact_measured_stiffness``: the prediction error is this one's);
the time from the start to contact; a fault if the run stopped on one (the limits: 400 N). Figure: force against
time for both laws on the 3e6 N/m, 3.6 mm/s, 28 ms case (``--out``).

Part 2, identification: ``--trials`` `level` runs on the lug (pose errors drawn within ± 0.5 × Table 3.1, the
twin profile's) and on the pin (tip positions across the plate): the identified point against the true one
(report layer) and whether it lies within 3 σ of the stated uncertainty (`ContactEstimate` ``std_mm``, radial).

The last line is one JSON object; its ``summary`` holds the figures the design is held to.

    python bench/contact_transient.py [--trials 20] [--out bench_out/contact_transient] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ftgrasp.errors import FtgraspError, SafetyFault
from ftgrasp.profile import load_profile
from ftgrasp.report import Report, truth_of
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach_motions, hold_contact
from ftgrasp.strategy.level import level

FTU = 1.3901  # N, the LORD sensor's unit (thesis §6.1.3)
THRESHOLD = 50 * FTU  # FOR_THRESHOLD (thesis appendix)
STIFFNESSES = (2e5, 1e6, 3e6)  # N/m: the twin's flat-face default, and two stiffer blocks
SPEEDS = (0.0036, 0.018)  # m/s: the thesis's 3.6 and 18 mm/s (§6.5.1)
PERIODS = {"28ms": ("twin", []), "2ms": ("twin-fast", [])}
# Nothing closes on the block: the closing loop's gain against its stiffness is not checked (docs/envelope.md).
BLOCK = ["drivers.ft.options.scene.name=block", "drivers.ft.options.scene.clearance=50 mm",
         "envelope.widen=[motions.grasp.force_gain]",
         "strategy.approach_height=50 mm", "strategy.contact_reach=[0 mm, 0 mm]",
         # not told the block's stiffness: the stiffest the bench has (the schema's default), as a lab would assume
         "motions.approach.contact_stiffness=3e6 N/m"]
LAWS = {"thesis": ["motions.approach.schedule=constant", "motions.approach.rate_detection=false"],
        "ftgrasp": ["motions.approach.schedule=budget"]}


def transient(period: str, stiffness: float, speed: float, law: str, keep: bool = False) -> dict[str, Any]:
    """One approach and hold on the block; see the module docstring."""
    name, extra = PERIODS[period]
    overrides = [*BLOCK, *extra, *LAWS[law], f"drivers.ft.options.scene.stiffness={stiffness!r}",
                 f"motions.approach.speed={speed!r}"]
    profile = load_profile(name, overrides)
    row: dict[str, Any] = {"period": period, "stiffness": stiffness, "speed_mm_s": speed * 1e3, "law": law}
    trace: list[tuple[float, float, float]] = []
    with tempfile.TemporaryDirectory() as out:
        try:
            with Session(profile, "bench", out=out) as s:
                truth = truth_of(s)
                watching = [False]

                def collect(info: Any) -> None:  # after every tick: the processed force, the true contact force
                    if watching[0]:
                        true = float(np.linalg.norm(truth.ground_truth()["contact_force"])) if truth else math.nan
                        trace.append((info.t, -float(info.wrench[2]), true))

                s.observers.append(collect)
                forward, _ = approach_motions(profile, s)
                s.take_bias()
                watching[0] = True
                t_start = s.clock.now()
                end = s.run(forward)
                row["time_to_contact_s"] = s.clock.now() - t_start
                row["contact"] = end.ok
                row["detected_by"] = end.data.get("detected_by")
                row["force_at_contact"] = -float(end.data.get("delta_force", math.nan))
                row["predicted_peak"] = end.data.get("predicted_peak")
                row["predicted_peak_at_contact"] = end.data.get("predicted_peak_at_contact")
                row["brake_um"] = 1e6 * float(end.data.get("brake", 0.0))
                row["contact_speed_mm_s"] = 1e3 * float(end.data.get("speed_at_contact") or speed)
                row["delay_ms"] = end.data.get("delays_ms", {}).get("delay")
                if end.ok:
                    step, hold, held = hold_contact(s, forward, end, profile.motions.level.samples)
                    row["hold_ok"] = held.ok
                    row["peak"] = step.evidence["peak_force"]
                    row["hold_settle_peak"] = hold.peak_settle
                    row["hold_regulating_peak"] = hold.peak_regulating
                    row["hold_peak"] = hold.peak_hold if held.ok else math.nan
                    row["stiffness_learned"] = hold.learned
                    row["predicted_peak_measured_stiffness"] = step.evidence.get("predicted_peak_measured_stiffness")
                    row["predicted_peak_at_contact_measured_stiffness"] = step.evidence.get(
                        "predicted_peak_at_contact_measured_stiffness")
        except SafetyFault as exc:
            row["fault"] = str(exc).splitlines()[0][:200]
        except FtgraspError as exc:
            row["error"] = str(exc)[:200]
    forces = np.array([t[1] for t in trace]) if trace else np.zeros(1)
    trues = np.array([t[2] for t in trace]) if trace else np.zeros(1)
    if "peak" not in row:  # a fault or no contact: the largest force seen
        row["peak"] = float(np.nanmax(forces))
    row["true_peak_run"] = float(np.nanmax(trues))
    row["overshoot_pct"] = (row["peak"] - THRESHOLD) / THRESHOLD * 100.0
    row["hold_peak_ratio"] = row.get("hold_peak", math.nan) / THRESHOLD  # the identification samples'
    row["settle_peak_ratio"] = row.get("hold_regulating_peak", math.nan) / THRESHOLD  # on the way to them
    for key, pred in (("prediction_error_pct", row.get("predicted_peak_at_contact_measured_stiffness")),
                      ("prediction_error_expected_pct", row.get("predicted_peak_measured_stiffness")),
                      ("prediction_error_prior_pct", row.get("predicted_peak"))):
        row[key] = abs(row["peak"] - pred) / row["peak"] * 100.0 if pred else None
    if keep:
        row["trace"] = trace
    return row


def identification(scene: str, trial: int) -> dict[str, Any]:
    """One `level` on the lug or the pin: the identified and the true contact point, the stated σ."""
    if scene == "lug":
        overrides = [f"drivers.ft.options.scene.seed={100 + trial}", f"drivers.ft.options.seed={100 + trial}"]
    else:
        rng = np.random.default_rng(1000 + trial)
        x, y = rng.uniform(-0.060, 0.060), rng.uniform(-0.020, 0.020)  # within the 160 × 60 mm plate, 10 mm in
        # levelling about the pin would tilt the plate some 20° to reach the block below it (the tilt cone): the
        # turn is cut at 10° (a failed turn, after the identification this measures)
        overrides = ["drivers.ft.options.scene.name=pin", f"drivers.ft.options.scene.pin_position=[{x!r}, {y!r}]",
                     f"drivers.ft.options.seed={1000 + trial}", "motions.level.max_angle=10 deg"]
    profile = load_profile("twin", overrides)
    row: dict[str, Any] = {"scene": scene, "trial": trial}
    with tempfile.TemporaryDirectory() as out:
        session = Session(profile, "bench", out=out)
        report = Report(session)
        try:
            with session as s:
                steps = level(s)
        except SafetyFault as exc:  # a fault later in the levelling: the identify step was recorded before it
            row["fault"] = str(exc).splitlines()[0][:200]
            steps = list(session.steps)
        summary, _ = report.finish(steps)
    ident = next((st for st in steps if st.step == "identify"), None)
    row["identified"] = ident is not None and ident.ok
    found, true = summary.get("contact_point_mm"), summary.get("true_contact_point_mm")
    if ident is None or found is None or true is None:
        return row
    err = float(np.hypot(found[0] - true[0], found[1] - true[1]))
    sigma = float(ident.evidence.get("std_mm", math.nan))
    row.update(error_mm=err, sigma_mm=sigma, within_3sigma=bool(err <= 3.0 * sigma))
    return row


def figure(rows: list[dict[str, Any]], out: Path) -> Path | None:
    """Force against time, both laws on the 3e6 N/m, 3.6 mm/s, 28 ms case, aligned at the contact."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for row, colour in zip(rows, ("tab:red", "tab:blue"), strict=False):
        tr = np.array(row["trace"])
        t_contact = tr[np.argmax(tr[:, 2] > 0.5), 0] if np.any(tr[:, 2] > 0.5) else tr[-1, 0]
        sel = (tr[:, 0] > t_contact - 0.3) & (tr[:, 0] < t_contact + 1.2)
        what = "the thesis's approach law" if row["law"] == "thesis" else "ftgrasp's approach"
        ax.plot(tr[sel, 0] - t_contact, tr[sel, 1], color=colour, label=f"{what}: sensor")
        ax.plot(tr[sel, 0] - t_contact, tr[sel, 2], color=colour, ls=":", label=f"{what}: true contact")
    ax.axhline(THRESHOLD, color="k", lw=0.8, ls="--", label="threshold 50 FTU")
    ax.set_xlabel("time from the first touch (s)")
    ax.set_ylabel("force along the approach (N)")
    ax.set_title("block 3e6 N/m, 3.6 mm/s nominal, 28 ms loop, testbed sensor; both then held by the contact hold",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "contact_transient.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="identification trials per scene (lug, pin)")
    ap.add_argument("--out", default="bench_out/contact_transient", help="folder for the figure")
    ap.add_argument("--quick", action="store_true", help="only the 28 ms cases and 5 trials")
    a = ap.parse_args()
    started = time.monotonic()
    rows: list[dict[str, Any]] = []
    periods = ["28ms"] if a.quick else list(PERIODS)
    for period in periods:
        for k in STIFFNESSES:
            for v in SPEEDS:
                for law in LAWS:
                    keep = period == "28ms" and k == 3e6 and v == 0.0036
                    row = transient(period, k, v, law, keep=keep)
                    rows.append(row)
                    print(json.dumps({x: (round(y, 3) if isinstance(y, float) else y) for x, y in row.items()
                                      if x != "trace"}), file=sys.stderr)
    fig = figure([r for r in rows if "trace" in r], Path(a.out))
    trials = 5 if a.quick else a.trials
    ident = []
    for scene in ("lug", "pin"):
        for t in range(trials):
            ident.append(identification(scene, t))
            print(json.dumps(ident[-1]), file=sys.stderr)

    def one(period: str, k: float, v: float, law: str) -> dict[str, Any]:
        return next(r for r in rows if (r["period"], r["stiffness"], r["speed_mm_s"], r["law"]) ==
                    (period, k, v * 1e3, law))

    def ratio(num: Any, den: Any) -> float | None:
        return None if num is None or den is None or not den else float(num) / float(den)

    ours = [r for r in rows if r["law"] == "ftgrasp"]
    lug = [r for r in ident if r["scene"] == "lug" and "error_mm" in r]
    pin = [r for r in ident if r["scene"] == "pin" and "error_mm" in r]
    both = lug + pin
    base = one("28ms", 3e6, 0.0036, "ftgrasp")
    thesis = one("28ms", 3e6, 0.0036, "thesis")
    fast18 = [r for r in ours if r["period"] == "28ms" and r["speed_mm_s"] == 18.0]
    summary: dict[str, Any] = {
        "overshoot_pct_28ms": base["overshoot_pct"],
        "thesis_overshoot_pct_28ms": thesis["overshoot_pct"],
        "time_ratio_28ms": ratio(base.get("time_to_contact_s"), thesis.get("time_to_contact_s")),
        "overshoot_pct_18mms": one("28ms", 3e6, 0.018, "ftgrasp")["overshoot_pct"],
        "faults_18mms": sum(1 for r in fast18 if "fault" in r or "error" in r),
        "overshoot_pct_2ms": one("2ms", 3e6, 0.0036, "ftgrasp")["overshoot_pct"] if "2ms" in periods else None,
        "hold_peak_ratio_max": max((r["hold_peak_ratio"] for r in rows if math.isfinite(r["hold_peak_ratio"])),
                                   default=None),
        "holds_failed": sum(1 for r in rows if r.get("contact") and not r.get("hold_ok") and "fault" not in r),
        "settle_peak_ratio_max_ftgrasp": max((r["settle_peak_ratio"] for r in ours
                                              if math.isfinite(r["settle_peak_ratio"])), default=None),
        "prediction_error_pct_max": max((r["prediction_error_pct"] for r in ours
                                         if r["prediction_error_pct"] is not None), default=None),
        "prediction_error_expected_pct_max": max((r["prediction_error_expected_pct"] for r in ours
                                                  if r["prediction_error_expected_pct"] is not None), default=None),
        "faults_ftgrasp": sum(1 for r in ours if "fault" in r or "error" in r),
        "faults_thesis": sum(1 for r in rows if r["law"] == "thesis" and ("fault" in r or "error" in r)),
        "lug_contact_id_mean_mm": float(np.mean([r["error_mm"] for r in lug])) if lug else None,
        "lug_contact_id_max_mm": float(np.max([r["error_mm"] for r in lug])) if lug else None,
        "pin_contact_id_mean_mm": float(np.mean([r["error_mm"] for r in pin])) if pin else None,
        "lug_within_3sigma_fraction": (sum(r["within_3sigma"] for r in lug) / len(lug)) if lug else None,
        "pin_within_3sigma_fraction": (sum(r["within_3sigma"] for r in pin) / len(pin)) if pin else None,
        "within_3sigma_fraction": (sum(r["within_3sigma"] for r in both) / len(both)) if both else None,
        "identification_failed": sum(1 for r in ident if "error_mm" not in r),
        "identification_faults": sum(1 for r in ident if "fault" in r),
        "trials_per_scene": trials,
    }
    table = [{x: (round(y, 3) if isinstance(y, float) else y) for x, y in r.items() if x != "trace"} for r in rows]
    print(json.dumps({"cases": table, "identification": ident, "figure": str(fig) if fig else None,
                      "seconds": round(time.monotonic() - started, 1),
                      "summary": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in summary.items()}}))


if __name__ == "__main__":
    main()
