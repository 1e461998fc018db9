"""The design file's computed engagement (`ftgrasp.design`) against the twin's, measured in the physics.

Three comparisons, one JSON object:

- **Single-axis tolerances.** ``ftgrasp design designs/twin-lug.yaml`` computes each one from the geometry
  (the tool held still until each apex reaches its face); ``bench/twin_tolerance.py`` measures the same cases on
  the twin (bisection per case and sign, the features' engagement from the twin's ground truth). This runs that
  bench (``--steps``, ``--cases``, ``--workers``) or reads its JSON output from an earlier run (``--twin FILE``).
  ``tolerance_error_pct_max`` is the largest |computed − measured| / measured over the cases, in %; each case
  carries the bisection's resolution (the measured value is the last engaged probe, up to one resolution below
  the true boundary).
- **Capture maps.** For each pair of axes (``--pairs dx:rz,dz:ry``) a ``--grid`` × ``--grid`` grid spanning
  ± ``--span`` × the design's single-axis tolerances of the pair (the other axes zero) is run on the twin, each
  point a trial of ``bench/twin_tolerance.py``'s own (`twin_tolerance.capture`: the same procedure as the
  tolerances, the feet out of the collision) through ``ftgrasp sweep`` (design ``points``, one folder per pair
  under ``--capture-out``, so a stopped run resumes). A point is *inside* when it lies in the design's capture
  polygon (`ftgrasp.design.capture`, `ftgrasp.design.inside`). ``capture_agreement`` is the fraction of all grid
  points where inside agrees with the twin having seated the lug (the trial's seated verdict: within 0.5 mm and
  0.5° of the true seat after the center step); per pair, ``capture`` gives that fraction, the fraction that
  agrees with the features' engagement alone (the polygon's own claim), and the points that disagree.
  ``--capture FILE`` reads an earlier run's ``capture`` object instead of running the twin.
- **Closure and slip.** When ``bench/design_twin_checks.py`` can be imported and exposes ``closure_cases(design)``
  and ``slip_cases(design)`` (lists of cases, each with ``agree``: True, False or None when not decided), their
  disagreements are counted (``--checks``); otherwise they are reported as not measured.

    python bench/design_vs_twin.py [--design designs/twin-lug.yaml] [--twin twin.json | --steps 7 --cases I,...]
                                   [--pairs dx:rz,dz:ry --grid 7 --span 1.3 | --capture capture.json]
                                   [--checks] [--workers 1]

Measured on 2 workers (7-step bisection, each feature judged as its apex reaches its face; 7 x 7 grids at ± 1.3 x
for dx:rz, dy:rz and dz:ry; the checks; 10 min in all on a shared 2-core host): ``tolerance_error_pct_max`` 3.42
(case V, ry: 6.21° computed, 6.01° measured; the others within 1.6 %); ``capture_agreement`` 0.925 over 147
points: dx:rz 1.0, dy:rz 0.939, dz:ry 0.837, every disagreement a point outside the polygon that the whole law
still seated (``capture_agreement_engaged``, against the features' engagement alone: 1.0);
``closure_disagreements`` 0 in 24 (the jaws pressed with the cylinder's force, the contacts the finger plate's
stiffness, the friction the pyramid; the twin's own jaws, 13); ``slip_disagreements`` 0 in 12 (the free lug on its
guide at 0.5, 0.8, 1.25 and 1.5 × each pair's flip, held 30 s, the friction the pyramid;
``bench/design_twin_checks.py`` gives the readings under Bullet's default cone and with the arm following the
flanks). Judged at the fingers' first stop instead (``bench/twin_tolerance.py --judge first-stop``), about Z the
twin takes 10.1-10.8°: past 9° the arm's accommodation slides the ridges' apexes across the faces into their
notches, and with a 3000-tick budget for the inward step the twin engaged the lug turned 16.5°.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ftgrasp.design import (
    UNITS,
    Design,
    Geometry,
    capture,
    inside,
    load_design,
    parse_pair,
    shipped_design,
    tolerances,
)

HERE = Path(__file__).resolve().parent
CASE_AXIS = {"I": "dx", "II": "dy", "III": "dz", "IV": "rx", "V": "ry", "VI": "rz"}
NOT_MEASURED = "not measured"
#: How the twin's trials judge engagement (``bench/twin_tolerance.py --judge``): each feature as its apex reaches
#: its face, the criterion `ftgrasp.design` computes.
JUDGE = "first-reach"


def earlier_run(path: str, option: str) -> dict[str, Any]:
    """An earlier run's JSON output (``option``'s file), refused unless its trials were judged by `JUDGE`."""
    data: dict[str, Any] = json.loads(Path(path).read_text())
    if data.get("judge") != JUDGE:
        judged = data.get("judge") or "at the first stop (no judge recorded)"
        raise SystemExit(f"{path}: judged {judged}, not {JUDGE}: rerun it, or leave out {option}")
    return data


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The twin's tolerances: ``--twin``'s file, else a run of ``bench/twin_tolerance.py``."""
    if args.twin:
        return earlier_run(args.twin, "--twin")
    cmd = [sys.executable, str(HERE / "twin_tolerance.py"), "--steps", str(args.steps), "--cases", args.cases,
           "--judge", JUDGE]
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    run = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        raise SystemExit(f"twin_tolerance.py exited {run.returncode}: {run.stderr.strip()[-400:]}")
    data = json.loads(run.stdout.strip().splitlines()[-1])
    return data


def grid(tol: Mapping[str, float], pair: tuple[str, str], n: int, span: float) -> list[dict[str, float]]:
    """The ``n`` × ``n`` points (SI) spanning ± ``span`` × each axis's tolerance ``tol``."""
    u, v = pair
    steps = [-1.0 + 2.0 * i / (n - 1) for i in range(n)]
    return [{u: span * tol[u] * a, v: span * tol[v] * b} for a in steps for b in steps]


def _key(error: Mapping[str, float]) -> tuple[float, ...]:
    return tuple(round(float(error.get(a, 0.0)) * UNITS[a][1], 6) for a in UNITS)


def twin_capture(points: list[dict[str, float]], folder: Path, workers: int | None) -> list[dict[str, Any]]:
    """Each point run as `twin_tolerance.capture` through a sweep in ``folder``: per point, engaged and seated."""
    sys.path.insert(0, str(HERE))
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH", "")) if p)
    from twin_tolerance import THESIS_5_4, TRIALS

    from ftgrasp.sweep import run_sweep, spec_from_dict

    spec = {"name": folder.name, "command": "grasp", "trial": TRIALS[JUDGE], "seed": 1, "table": "csv",
            "set": ["drivers.ft.options.scene.lug.colliding_feet=false", f"motions.grasp.select={THESIS_5_4}"],
            "design": {"kind": "points", "points": points}}
    rows = run_sweep(spec_from_dict(spec), folder, workers=workers).rows
    by_key = {}
    for r in rows:
        error = {a: (r[f"{a}_mm"] / 1e3 if a[0] == "d" else r[f"{a}_deg"] / UNITS[a][1]) for a in UNITS}
        by_key[_key(error)] = r
    out = []
    for p in points:
        r = by_key.get(_key(p))
        if r is None or r.get("crashed"):
            out.append({"engaged": None, "seated": None})
            continue
        reason = str(r.get("reason") or "")
        out.append({"engaged": bool(r["ok"]), "seated": reason.startswith("seated"),
                    "fault": r.get("fault")})
    return out


def compare_capture(design: Design, pairs: list[tuple[str, str]], n: int, span: float, folder: Path,
                    workers: int | None) -> dict[str, Any]:
    """Per pair: the grid, the design's inside verdicts, the twin's outcomes and the agreement fractions."""
    g = Geometry.of(design)
    tol = {a: t.value for a, t in tolerances(g).items()}
    out: dict[str, Any] = {}
    for pair in pairs:
        name = f"{pair[0]}:{pair[1]}"
        poly = capture(g, pair, {pair[0]: tol[pair[0]], pair[1]: tol[pair[1]]})
        points = grid(tol, pair, n, span)
        t0 = time.perf_counter()
        twin = twin_capture(points, folder / f"capture-{pair[0]}-{pair[1]}", workers)
        judged = [(p, inside(poly, (p[pair[0]], p[pair[1]])), t) for p, t in zip(points, twin, strict=True)
                  if t["seated"] is not None]
        seated_agree = sum(1 for _, ins, t in judged if ins == t["seated"])
        engaged_agree = sum(1 for _, ins, t in judged if ins == t["engaged"])
        out[name] = {
            "grid": f"{n}x{n}", "span": span, "points": len(points), "judged": len(judged),
            "agreement": round(seated_agree / len(judged), 4) if judged else None,
            "agreement_engaged": round(engaged_agree / len(judged), 4) if judged else None,
            "inside": sum(1 for _, ins, _ in judged if ins), "twin_seated": sum(1 for *_, t in judged if t["seated"]),
            "twin_engaged": sum(1 for *_, t in judged if t["engaged"]),
            "seated_agree": seated_agree, "engaged_agree": engaged_agree,
            "disagreements": [{pair[0]: round(p[pair[0]] * UNITS[pair[0]][1], 3),
                               pair[1]: round(p[pair[1]] * UNITS[pair[1]][1], 3),
                               "inside": ins, "seated": t["seated"], "engaged": t["engaged"]}
                              for p, ins, t in judged if ins != t["seated"]],
            "wall_s": round(time.perf_counter() - t0, 1),
        }
    return out


def checks(design: Design) -> tuple[Any, Any]:
    """Closure and slip disagreements from ``bench/design_twin_checks.py``, or not measured without it."""
    sys.path.insert(0, str(HERE))
    try:
        module = importlib.import_module("design_twin_checks")
    except Exception as exc:  # an absent or broken module: the comparison is not made, and says why
        return f"{NOT_MEASURED} ({type(exc).__name__})", f"{NOT_MEASURED} ({type(exc).__name__})"
    results = []
    for name in ("closure_cases", "slip_cases"):
        fn = getattr(module, name, None)
        if fn is None:
            results.append(f"{NOT_MEASURED} (no {name})")
            continue
        cases = fn(design)
        if isinstance(cases, Mapping):
            cases = list(cases.values()) if "agree" not in cases else [cases]
        results.append(sum(1 for c in cases if isinstance(c, Mapping) and c.get("agree") is False))
    return results[0], results[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(shipped_design()), help="the design file (default: the twin's lug)")
    ap.add_argument("--twin", default=None, help="bench/twin_tolerance.py's JSON output, instead of running it")
    ap.add_argument("--steps", type=int, default=7, help="bisection steps per case and sign (twin_tolerance.py)")
    ap.add_argument("--cases", default="I,II,III,IV,V,VI", help="which of Table 3.1's cases")
    ap.add_argument("--pairs", default="dx:rz,dz:ry", help="capture maps: pairs U:V, comma-separated ('' for none)")
    ap.add_argument("--grid", type=int, default=7, help="capture maps: points per axis")
    ap.add_argument("--span", type=float, default=1.3, help="capture maps: ± this × the single-axis tolerances")
    ap.add_argument("--capture", default=None, help="an earlier run's JSON output: its capture maps, not rerun")
    ap.add_argument("--capture-out", default="sweeps/design-vs-twin", help="the capture sweeps' folders")
    ap.add_argument("--checks", action="store_true", help="closure and slip from bench/design_twin_checks.py")
    ap.add_argument("--workers", type=int, default=1, help="local Dask workers for the twin's trials")
    args = ap.parse_args()
    if args.grid < 2:
        raise SystemExit("--grid: at least 2 points per axis")
    design = load_design(args.design)
    tol = tolerances(Geometry.of(design))
    t0 = time.perf_counter()
    twin = measure(args)
    rows: dict[str, Any] = {}
    for case, entry in twin.get("cases", {}).items():
        axis = CASE_AXIS[case]
        unit, k = UNITS[axis]
        computed = tol[axis].value * k
        measured = float(entry["measured"])
        rows[case] = {"axis": axis, "unit": unit, "computed": round(computed, 3), "measured": measured,
                      "resolution": entry.get("resolution"), "table_3_1": entry.get("thesis"),
                      "limit": tol[axis].limit, "seated": entry.get("seated"),
                      "error_pct": round(100.0 * abs(computed - measured) / measured, 2) if measured > 0 else None}
    print(f"{'case':<5}{'axis':<5}{'computed':>10}{'measured':>10}{'resol.':>8}{'Table 3.1':>11}{'error %':>9}  "
          "limiting feature", file=sys.stderr)
    for case, r in rows.items():
        print(f"{case:<5}{r['axis']:<5}{r['computed']:>10.3f}{r['measured']:>10.3f}{r['resolution'] or 0:>8.3f}"
              f"{r['table_3_1'] or 0:>11.3f}{r['error_pct'] if r['error_pct'] is not None else '-':>9}  "
              f"{r['limit']}", file=sys.stderr)
    errors = [r["error_pct"] for r in rows.values() if r["error_pct"] is not None]
    if args.capture:
        maps: dict[str, Any] = earlier_run(args.capture, "--capture")["capture"]
    else:
        pairs = [parse_pair(p) for p in args.pairs.split(",") if p.strip()]
        maps = compare_capture(design, pairs, args.grid, args.span, Path(args.capture_out), args.workers)
    for name, m in maps.items():
        print(f"capture {name} ({m['grid']}, ± {m['span']} x): agrees with seated {m['agreement']}, with "
              f"engaged {m['agreement_engaged']}; inside {m['inside']}, seated {m['twin_seated']}, engaged "
              f"{m['twin_engaged']} of {m['judged']}", file=sys.stderr)
    judged = sum(m["judged"] for m in maps.values())
    agreement = round(sum(m["seated_agree"] for m in maps.values()) / judged, 4) if judged else NOT_MEASURED
    closure_dis, slip_dis = checks(design) if args.checks else (NOT_MEASURED, NOT_MEASURED)
    print(json.dumps({"design": args.design, "judge": JUDGE, "cases": rows,
                      "tolerance_error_pct_max": max(errors) if errors else NOT_MEASURED,
                      "capture_agreement": agreement,
                      "capture_agreement_engaged": (round(sum(m["engaged_agree"] for m in maps.values()) / judged, 4)
                                                    if judged else NOT_MEASURED),
                      "capture": maps, "closure_disagreements": closure_dis, "slip_disagreements": slip_dis,
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
