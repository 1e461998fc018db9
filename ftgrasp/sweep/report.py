"""What a person looks at after a sweep, written into its folder (``report.json`` and ``figures/``) and redrawn
from the table by ``ftgrasp sweep report DIR``:

- ``success_vs_fraction.png``: the share of trials that succeeded (reported and true) against the error's size,
  the largest |fraction of its bound| over the axes, with every false success marked;
- ``capture_maps.png``: for each pair of the axes the sweep varied, its trials at their two fractions, success
  or failure (and false success), the ±1 bound box drawn; where trials share a point (`stacked`: a corner design
  puts 16 of 64 on each corner of a pair) one marker coloured by the share seated, labelled seated/trials;
- ``failing_steps.png``: how many trials each step ended, and faults;
- ``tolerances.png`` (bisection sweeps): the measured single-axis tolerance per axis and sign beside Table 3.1.

A *success* is the controller's verdict where the twin's truth agrees (``ok`` and ``true_ok`` not False).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

from ftgrasp import stopping
from ftgrasp.errors import OutputError
from ftgrasp.record import write_whole
from ftgrasp.sweep.design import bisection_rounds
from ftgrasp.sweep.spec import AXES, TABLE_3_1, SweepSpec
from ftgrasp.sweep.table import read_rows

DPI = 110
UNITS = {a: ("mm", 1e3) if a[0] == "d" else ("deg", 180.0 / math.pi) for a in AXES}


def success(row: dict[str, Any]) -> bool:
    return bool(row.get("ok")) and row.get("true_ok") is not False


def summarize(spec: SweepSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The sweep's figures as one JSON-able dict."""
    n = len(rows)
    wins = [r for r in rows if success(r)]
    fractions: dict[float, list[dict[str, Any]]] = {}
    for r in rows:
        fractions.setdefault(round(float(r.get("fraction") or 0.0), 3), []).append(r)
    failed = Counter(str(r.get("failed_step") or ("fault" if r.get("fault") else "crashed" if r.get("crashed")
                                                    else "goal not reached")) for r in rows if not success(r))
    wall = [float(r["wall_s"]) for r in rows if r.get("wall_s") is not None]
    out: dict[str, Any] = {
        "name": spec.name, "command": spec.command, "design": spec.design.kind, "trials": n,
        "success": len(wins), "success_rate": round(len(wins) / n, 4) if n else None,
        "reported_ok": sum(1 for r in rows if r.get("ok")),
        "false_success": sum(1 for r in rows if r.get("false_success")),
        "false_success_rows": [int(r["row"]) for r in rows if r.get("false_success")],
        "crashed": sum(1 for r in rows if r.get("crashed")),
        "needed_retry": sum(1 for r in wins if int(r.get("attempts") or 1) > 1),
        "failed_steps": dict(failed.most_common()),
        "by_fraction": {str(f): {"trials": len(v), "success": sum(1 for r in v if success(r)),
                                 "rate": round(sum(1 for r in v if success(r)) / len(v), 4)}
                        for f, v in sorted(fractions.items())},
        "trial_wall_s_mean": round(sum(wall) / len(wall), 3) if wall else None,
    }
    if spec.design.kind == "bisect":
        _, state = bisection_rounds(spec, rows)
        bounds = spec.bounds_si()
        tol: dict[str, Any] = {}
        for axis in spec.design.axes:
            unit, scale = UNITS[axis]
            entry: dict[str, Any] = {"unit": unit, "table_3_1": round(TABLE_3_1[axis] * scale, 3)}
            for sign in "+-":
                s = state.get(f"{axis}{sign}", {})
                low, high = s.get("low"), s.get("high")
                entry[sign] = {"fraction": low, "value": None if low is None else round(low * bounds[axis] * scale, 3),
                               "fails_at": None if high is None else round(high * bounds[axis] * scale, 3),
                               "status": s.get("status")}
            tol[axis] = entry
        out["tolerances"] = tol
    return out


def write_report(folder: str | Path, spec: SweepSpec) -> dict[str, Any]:
    """Summarize the table in ``folder`` and draw its figures; returns the summary (also ``report.json``)."""
    folder = Path(folder)
    skipped: list[str] = []
    rows = read_rows(folder, skipped)
    summary = summarize(spec, rows)
    if skipped:  # cut short by a kill, or damaged: left out here, and run again when the sweep resumes
        summary["unreadable_rows"] = skipped
    summary["figures"] = []
    _write_json(folder / "report.json", summary)  # first: a figure that cannot be drawn does not take it along
    figures = folder / "figures"
    draws: list[tuple[Any, tuple[Any, ...], Path]] = [
        (_success_vs_fraction, (rows,), figures / "success_vs_fraction.png"),
        (_capture_maps, (spec, rows), figures / "capture_maps.png"),
        (_failing_steps, (summary,), figures / "failing_steps.png")]
    if "tolerances" in summary:
        draws.append((_tolerances, (summary["tolerances"],), figures / "tolerances.png"))
    failed: list[str] = []
    try:
        figures.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        failed.append(f"{figures}: {exc.strerror or exc}")
        draws = []
    for draw, args, path in draws:
        try:
            drawn = draw(*args, path)
        except OutputError as exc:  # `write_whole`'s: the path and why
            failed.append(str(exc))
            continue
        if drawn is not None:
            summary["figures"].append(str(drawn))
    if failed:
        summary["figures_not_written"] = failed
    _write_json(folder / "report.json", summary)
    return summary


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """``data`` into ``path`` through a temporary file renamed over it (a full disk leaves the old one whole)."""
    write_whole(path, lambda tmp: tmp.write_text(json.dumps(data, indent=1, default=str), encoding="utf-8"),
                "the sweep's report")


def _figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _save(fig: Any, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    stopping.check()  # a stop Python dropped inside a callback of the drawing ends it here (`ftgrasp.stopping`)
    FigureCanvasAgg(fig)
    return write_whole(path, lambda tmp: fig.savefig(tmp, dpi=DPI, format="png"), "the figure")


def _success_vs_fraction(rows: list[dict[str, Any]], path: Path) -> Path | None:
    if not rows:
        return None
    groups: dict[float, list[dict[str, Any]]] = {}
    sizes = [float(r.get("fraction") or 0.0) for r in rows]
    # A few sizes (corners, grids): one point each; many (random designs): bins a tenth of the range wide.
    width = 0.0 if len({round(v, 3) for v in sizes}) <= 12 else max(1e-6, (max(sizes) - min(sizes)) / 10.0)
    for r, v in zip(rows, sizes, strict=True):
        key = round(v, 3) if width == 0.0 else round(min(sizes) + (math.floor((v - min(sizes)) / width) + 0.5)
                                                      * width, 3)
        groups.setdefault(key, []).append(r)
    xs = sorted(groups)
    fig = _figure(6.5, 3.8)
    ax = fig.add_subplot()
    rate = [sum(1 for r in groups[x] if success(r)) / len(groups[x]) for x in xs]
    reported = [sum(1 for r in groups[x] if r.get("ok")) / len(groups[x]) for x in xs]
    ax.plot(xs, rate, "o-", color="tab:green", label="succeeded (the twin's truth agrees)")
    ax.plot(xs, reported, "x--", color="tab:blue", alpha=0.7, label="reported done")
    for x in xs:
        ax.annotate(f"n={len(groups[x])}", (x, 0.02), fontsize=7, ha="center", color="0.4")
    false = [(x, sum(1 for r in groups[x] if r.get("false_success"))) for x in xs]
    if any(k for _, k in false):
        ax.scatter([x for x, k in false if k], [1.02] * sum(1 for _, k in false if k), marker="v", color="red",
                   label="false success")
    ax.axvline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("error size: largest |fraction of its bound| over the axes (1 = Table 3.1)"
                  + ("" if width == 0.0 else f", bins {width:.2f} wide"))
    ax.set_ylabel("share of trials")
    ax.set_ylim(0.0, 1.08)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"success against error size ({len(rows)} trials)", fontsize=10)
    return _save(fig, path)


def stacked(rows: list[dict[str, Any]], a: str, b: str) -> list[tuple[float, float, int, int]]:
    """The trials projected onto the pair of axes ``a``, ``b`` (their error fractions), grouped where they land on
    one point (a corner design puts 2ⁿ⁻² trials on each corner of every pair): per point (x, y, seated, trials),
    in the order first met."""
    groups: dict[tuple[float, float], list[int]] = {}
    for r in rows:
        key = (round(float(r[f"f_{a}"]), 6), round(float(r[f"f_{b}"]), 6))
        count = groups.setdefault(key, [0, 0])
        count[0] += int(success(r))
        count[1] += 1
    return [(x, y, won, n) for (x, y), (won, n) in groups.items()]


def _capture_maps(spec: SweepSpec, rows: list[dict[str, Any]], path: Path) -> Path | None:
    varied = [a for a in AXES if any(abs(float(r.get(f"f_{a}") or 0.0)) > 0 for r in rows)]
    pairs = [(a, b) for i, a in enumerate(varied) for b in varied[i + 1:]]
    if not pairs:
        return None
    cols = min(5, len(pairs))
    nrows = math.ceil(len(pairs) / cols)
    fig = _figure(2.6 * cols, 2.5 * nrows + 0.4)
    shared = False
    for k, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(nrows, cols, k + 1)
        points = stacked(rows, a, b)
        if any(n > 1 for *_, n in points):
            # trials on one point: one marker coloured by the share seated, labelled seated/trials (drawn one
            # over another, a green marker on top would hide the red under it)
            shared = True
            ax.scatter([p[0] for p in points], [p[1] for p in points], c=[p[2] / p[3] for p in points],
                       cmap="RdYlGn", vmin=0.0, vmax=1.0, s=46, edgecolors="0.3", linewidths=0.5)
            for x, y, won, n in points:
                if n > 1:
                    ax.annotate(f"{won}/{n}", (x, y), xytext=(0, 5), textcoords="offset points", fontsize=6,
                                ha="center")
        else:
            for kind, colour, marker in (("fail", "tab:red", "x"), ("win", "tab:green", "o")):
                pick = [r for r in rows if (kind == "win" and success(r))
                        or (kind == "fail" and not success(r) and not r.get("false_success"))]
                if pick:
                    ax.scatter([float(r[f"f_{a}"]) for r in pick], [float(r[f"f_{b}"]) for r in pick], s=14,
                               c=colour, marker=marker, alpha=0.6, linewidths=0.8)
        false = [r for r in rows if r.get("false_success")]
        if false:  # on top, whatever shares their point
            ax.scatter([float(r[f"f_{a}"]) for r in false], [float(r[f"f_{b}"]) for r in false], s=30,
                       c="black", marker="*")
        ax.plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], color="0.5", lw=0.7, ls=":")
        ax.margins(0.12)
        ax.set_xlabel(f"{a} / bound", fontsize=8)
        ax.set_ylabel(f"{b} / bound", fontsize=8)
        ax.tick_params(labelsize=7)
    what = ("colour: the share of the trials on a point that seated (green all, red none), labelled seated/trials"
            if shared else "green succeeded, red failed")
    fig.suptitle(f"capture maps: {what}; black star false success (dotted: Table 3.1)", fontsize=9)
    return _save(fig, path)


def _failing_steps(summary: dict[str, Any], path: Path) -> Path | None:
    steps = summary["failed_steps"]
    fig = _figure(6.0, 3.2)
    ax = fig.add_subplot()
    if steps:
        names = list(steps)
        ax.barh(names, [steps[n] for n in names], color="tab:red", alpha=0.8)
        ax.invert_yaxis()
    else:  # nothing to draw: say so rather than leave empty axes
        ax.set_axis_off()
        ax.text(0.5, 0.5, "every trial succeeded" if summary["trials"] else "no trials", ha="center", va="center",
                fontsize=12, transform=ax.transAxes)
    ax.set_xlabel("trials")
    ax.set_title(f"where the {summary['trials'] - summary['success']} unsuccessful trials ended "
                 f"(of {summary['trials']})", fontsize=10)
    return _save(fig, path)


def _tolerances(tol: dict[str, Any], path: Path) -> Path:
    fig = _figure(7.0, 3.4)
    axes = list(tol)
    for k, unit in enumerate(("mm", "deg")):
        ax = fig.add_subplot(1, 2, k + 1)
        names = [a for a in axes if tol[a]["unit"] == unit]
        for i, a in enumerate(names):
            ax.bar(i - 0.2, tol[a]["+"]["value"] or 0.0, 0.2, color="tab:green", label="measured +" if i == 0 else None)
            ax.bar(i, tol[a]["-"]["value"] or 0.0, 0.2, color="tab:olive", label="measured −" if i == 0 else None)
            ax.bar(i + 0.2, tol[a]["table_3_1"], 0.2, color="0.6", label="Table 3.1" if i == 0 else None)
        ax.set_xticks(range(len(names)), names)
        ax.set_ylabel(unit)
        if names:
            ax.legend(fontsize=7)
    fig.suptitle("single-axis tolerances: bisection on the twin against Table 3.1", fontsize=10)
    return _save(fig, path)
