"""`ftgrasp sweep`: the designs (corners, grid, Latin hypercube, Sobol, bisection), the resumable table, and real
runs on a Dask `LocalCluster` with two worker processes, killed mid-way and resumed."""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.errors import ConfigError
from ftgrasp.sweep import load_spec, run_sweep, spec_from_dict, write_report
from ftgrasp.sweep.design import bisection_rounds, design_points, tolerance, trials
from ftgrasp.sweep.run import SweepError, dask_client, rerun
from ftgrasp.sweep.spec import AXES, TABLE_3_1
from ftgrasp.sweep.table import Table, read_rows
from ftgrasp.sweep.trial import COLUMNS
from tests.fixtures.waiting import wait_until

ROOT = Path(__file__).resolve().parents[1]
# A short twin session for the engine's tests: the approach onto the flat block (2-3 s each), its X position and
# yaw errors corners of ± 0.5 × Table 3.1 (the block is flat: any of them is met).
TINY = {"name": "tiny", "command": "approach", "set": ["drivers.ft.options.scene.name=block"],
        "design": {"kind": "corners", "axes": ["dx", "rz"], "fraction": 0.5}}


# --- designs ----------------------------------------------------------------------------------------------------
def test_corners_are_every_sign_combination_at_the_fraction() -> None:
    spec = spec_from_dict({"design": {"kind": "corners", "fraction": 0.6}})
    points = design_points(spec.design)
    assert len(points) == 2**6
    assert len({tuple(np.sign(p[a]) for a in AXES) for p in points}) == 64
    assert all(abs(p[a]) == pytest.approx(0.6) for p in points for a in AXES)
    t = trials(spec)
    assert [x.row for x in t] == list(range(64))
    assert len({x.key for x in t}) == 64  # the key tells trials apart: a resume matches on it
    assert t[5].seed == spec.seed + 5
    # The error is the fraction of Table 3.1 (thesis): 0.6 × 0.37 in along X.
    assert abs(t[0].error["dx"]) == pytest.approx(0.6 * 0.37 * 0.0254)


def test_grid_lhs_and_sobol_stay_in_the_box() -> None:
    grid = design_points(spec_from_dict({"design": {"kind": "grid", "axes": ["dx", "dy"], "levels": 5,
                                                    "fraction": 0.8}}).design)
    assert len(grid) == 25 and sorted({round(p["dx"], 9) for p in grid}) == pytest.approx([-0.8, -0.4, 0.0, 0.4, 0.8])
    n = 32
    lhs = design_points(spec_from_dict({"design": {"kind": "lhs", "n": n, "fraction": 0.8}}).design)
    values = np.array([[p[a] for a in AXES] for p in lhs])
    assert np.all(np.abs(values) <= 0.8)
    # A Latin hypercube: on every axis, each of the n equal strata of [-0.8, 0.8] holds exactly one point.
    strata = np.floor((values + 0.8) / 1.6 * n).astype(int)
    assert all(sorted(strata[:, k]) == list(range(n)) for k in range(6))
    sobol = design_points(spec_from_dict({"design": {"kind": "sobol", "n": 16, "fraction": 1.0}}).design)
    assert len(sobol) == 16 and all(abs(p[a]) <= 1.0 for p in sobol for a in AXES)


def test_points_take_units_and_parameters_multiply() -> None:
    spec = spec_from_dict({"design": {"kind": "points", "points": [{"dx": "3 mm", "rz": "2 deg"}]},
                           "parameters": {"motions.approach.speed": ["1.8 mm/s", "3.6 mm/s"]}, "repeats": 2})
    t = trials(spec)
    assert len(t) == 4
    assert t[0].error == pytest.approx({"dx": 0.003, "rz": math.radians(2.0)})
    assert t[0].fractions["dx"] == pytest.approx(0.003 / TABLE_3_1["dx"])
    assert {x.parameters["motions.approach.speed"] for x in t} == {"1.8 mm/s", "3.6 mm/s"}
    words = shlex.split(t[0].command_line(spec))  # a shell command that says the same as the trial's overrides
    assert words[:4] == ["ftgrasp", "grasp", "--profile", "twin"]
    assert words[5::2] == t[0].overrides(spec) and "motions.approach.speed=1.8 mm/s" in words


def test_bisection_finds_a_tolerance_within_its_resolution() -> None:
    """Fed rows of a synthetic grasp that succeeds up to 0.7 of the bound on +dx and 0.45 on −dx, bisection over
    [0, 2] with 6 halvings brackets each within 2/2^6."""
    spec = spec_from_dict({"design": {"kind": "bisect", "axes": ["dx"], "low": 0.0, "high": 2.0, "steps": 6}})
    limit = {"+": 0.7, "-": 0.45}
    rows: list[dict[str, Any]] = []
    for _ in range(20):
        pending, state = bisection_rounds(spec, rows)
        if not pending:
            break
        for t in pending:
            f = abs(t.fractions["dx"])
            rows.append({"row": t.row, "key": t.key, "probe": t.probe, "round": t.round, "fraction_probe": f,
                         "ok": f <= limit[t.probe[2]], "true_ok": None})
    assert not pending
    got = tolerance(state, "dx")
    for sign in "+-":
        assert got[sign] is not None and limit[sign] - 2 / 2**6 <= got[sign] <= limit[sign]
    assert len({r["row"] for r in rows}) == len(rows)


@pytest.mark.parametrize(("data", "field"), [
    ({"design": {"kind": "star"}}, "design.kind"),
    ({"design": {"kind": "corners", "axes": ["dq"]}}, "design.axes"),
    ({"design": {"kind": "points", "points": [{"dx": "three mm"}]}}, "design.points"),
    ({"design": {"kind": "bisect", "low": 1.0, "high": 0.5}}, "design"),
    ({"design": {"kind": "corners"}, "set": ["no-equals"]}, "set"),
    ({"design": {"kind": "corners"}, "bounds": {"dx": "-1 mm"}}, "bounds"),
    ({"design": {"kind": "corners"}, "command": "dance"}, "command"),
    ({"design": {"kind": "grid", "levels": 50}}, "design"),
])
def test_a_bad_spec_is_one_line_naming_the_field(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        spec_from_dict(data, "s.yaml")
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"s.yaml: {field}")


def test_the_command_line_refuses_a_missing_or_malformed_spec(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("design: [1, 2\n")
    for path in (tmp_path / "missing.yaml", bad):
        result = CliRunner().invoke(cli, ["sweep", str(path), "--out", str(tmp_path / "o")])
        assert result.exit_code == 2
        assert result.output.count("\n") == 1 and result.output.startswith("ftgrasp: error:"), result.output


# --- the table ---------------------------------------------------------------------------------------------------
def _row(n: int, **kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {c: None for c in COLUMNS}
    row.update(row=n, key=f"k{n}", ok=True, true_ok=False, fraction=0.5, wall_s=1.25, steps='["open"]', **kw)
    return row


@pytest.mark.parametrize("kind", ["csv", "parquet"])
def test_the_table_keeps_every_whole_row_and_drops_a_cut_one(tmp_path: Path, kind: str) -> None:
    table = Table(tmp_path, kind)
    table.append(_row(0))
    table.append(_row(1, reason="a, comma"))
    if kind == "csv":  # a kill in the middle of a line
        with open(tmp_path / "results.csv", "a", encoding="utf-8") as f:
            f.write("2,k2,,0,0,3,0.5")
    else:  # a kill before a part's rename leaves a temporary file
        (tmp_path / "results" / "row-000002.tmp").write_bytes(b"PAR1 cut")
    rows = read_rows(tmp_path)
    assert [r["row"] for r in rows] == [0, 1]
    assert rows[1]["reason"] == "a, comma" and rows[0]["ok"] is True and rows[0]["true_ok"] is False
    assert rows[0]["wall_s"] == 1.25 and rows[0]["probe"] is None
    table.append(_row(2))  # the trial run again: a whole row now
    assert [r["row"] for r in read_rows(tmp_path)] == [0, 1, 2]


def test_a_report_says_which_rows_it_could_not_read_and_keeps_its_json_when_a_figure_fails(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A damaged part (a copy cut short, a disk error) is left out of the report, which names it; a figure that
    cannot be written (a full disk) leaves report.json whole, and `sweep report`, whose work it is, exits 1."""
    import yaml
    from matplotlib.figure import Figure

    from ftgrasp.sweep.run import SPEC_FILE

    spec = spec_from_dict({"name": "r", "design": {"kind": "points", "points": [{"dx": "1 mm"}]}})
    (tmp_path / SPEC_FILE).write_text(yaml.safe_dump(spec.model_dump(mode="json")), encoding="utf-8")
    table = Table(tmp_path, "parquet")
    table.append(_row(0))
    table.append(_row(1))
    (tmp_path / "results" / "row-000001.parquet").write_bytes(b"")  # a part that is no longer whole
    ok = CliRunner().invoke(cli, ["sweep", "report", str(tmp_path)])
    assert ok.exit_code == 0, ok.output
    assert ok.stderr.splitlines() == ["ftgrasp: warning: 1 rows could not be read and are left out "
                                      "(row-000001.parquet); `ftgrasp sweep run` on this folder's spec runs their "
                                      "trials again"]

    drawn = len(json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))["figures"])
    assert drawn >= 2  # success against error size, the failing steps (one axis: no capture map)

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full)
    failed = CliRunner().invoke(cli, ["sweep", "report", str(tmp_path)])
    assert failed.exit_code == 1 and "Traceback" not in failed.output
    assert failed.stderr.splitlines()[-1].startswith(f"ftgrasp: fault: {drawn} figures not written: ")
    report = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    assert report["trials"] == 1 and report["figures"] == [] and len(report["figures_not_written"]) == drawn


# --- on Dask --------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client() -> Any:
    """A real local Dask cluster: two worker processes, one thread each."""
    with dask_client(workers=2) as c:
        yield c


@pytest.mark.long  # a local cluster and real twin sessions: CI's long step
def test_a_tiny_sweep_on_two_workers(tmp_path: Path, client: Any) -> None:
    spec = spec_from_dict(TINY)
    result = run_sweep(spec, tmp_path / "s", client=client)
    rows = result.rows
    assert result.workers == 2 and result.ran == 4 and len(rows) == 4
    assert {r["key"] for r in rows} == {t.key for t in trials(spec)}
    assert all(r["ok"] and not r["false_success"] and r["crashed"] is None for r in rows), rows
    assert len({r["worker"] for r in rows}) == 2  # both worker processes ran trials
    # Each trial's sensor noise seed is the spec's seed plus its row number.
    assert [r["seed"] for r in rows] == [spec.seed + r["row"] for r in rows]
    summary = write_report(result.folder, spec)
    assert summary["trials"] == 4 and summary["success_rate"] == 1.0 and summary["false_success"] == 0
    for figure in summary["figures"]:
        assert Path(figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # A row run again on its own gives the same verdict.
    again = rerun(result.folder, 1)
    assert again["ok"] is True and again["row"] == 1
    assert (result.folder / "rerun" / "row-1").is_dir()


@pytest.mark.long  # a local cluster and real twin sessions: CI's long step
def test_a_folder_with_another_sweep_is_refused(tmp_path: Path, client: Any) -> None:
    run_sweep(spec_from_dict({**TINY, "design": {"kind": "points", "points": [{"dx": "1 mm"}]}}), tmp_path,
              client=client)
    with pytest.raises(ConfigError, match="holds another sweep"):
        run_sweep(spec_from_dict(TINY), tmp_path, client=client)


def test_no_scheduler_is_one_clear_error() -> None:
    with pytest.raises(SweepError, match=r"no Dask scheduler answers at tcp://127\.0\.0\.1:9"), \
            dask_client("tcp://127.0.0.1:9", connect_timeout=1.0):
        pass


@pytest.mark.long  # a local cluster and real twin sessions: CI's long step
def test_a_killed_sweep_resumes_without_redoing_finished_trials(tmp_path: Path, client: Any) -> None:
    """The command killed outright (SIGKILL, its local cluster with it) after two rows: the same command again
    runs only the rest, and the two rows it had stay as they were written."""
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(json.dumps({**TINY, "name": "killed", "table": "csv",
                                     "design": {"kind": "corners", "axes": ["dx", "dy", "rz"], "fraction": 0.4}}))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "ftgrasp.cli", "sweep", str(spec_file), "--out", str(out),
                             "--workers", "1"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        wait_until(lambda: len(read_rows(out)) >= 2, "two finished rows", timeout=180.0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    before = {r["key"]: r for r in read_rows(out)}
    assert 2 <= len(before) < 8
    result = run_sweep(load_spec(spec_file), out, client=client)
    after = {r["key"]: r for r in result.rows}
    assert result.ran == 8 - len(before) and result.resumed == len(before)
    assert len(after) == 8
    for key, row in before.items():
        assert after[key]["worker"] == row["worker"] and after[key]["wall_s"] == row["wall_s"]


# --- what a hostile reading found ------------------------------------------------------------------------------------
def _bisect_rows(spec: Any, success: Any, stop_after: int | None = None, rows: list[dict[str, Any]] | None = None,
                 order: Any = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Drive a bisection with a synthetic verdict; ``stop_after`` rows then stop (a kill); ``order`` shuffles."""
    rows = list(rows or [])
    ran = 0
    while True:
        pending, state = bisection_rounds(spec, rows)
        if not pending:
            return rows, state
        for t in (order(pending) if order else pending):
            if stop_after is not None and ran >= stop_after:
                return rows, state
            f = abs(t.fractions[t.probe[:2]])
            rows.append({"row": t.row, "key": t.key, "probe": t.probe, "round": t.round, "repeat": t.repeat,
                         "seed": t.seed, "fraction_probe": f, "ok": success(t.probe, f, t.repeat), "true_ok": None})
            ran += 1


def test_a_bisection_stopped_anywhere_resumes_to_the_same_trials_and_answer() -> None:
    """Killed after any number of rows (mid-round included), in any order, the resumed bisection runs exactly the
    trials the uninterrupted one runs, under the same row numbers and seeds, and finds the same brackets."""
    spec = spec_from_dict({"design": {"kind": "bisect", "axes": ["dx", "ry"], "high": 2.0, "steps": 4},
                           "repeats": 2})

    def success(probe: str, f: float, repeat: int) -> bool:  # repeat 1 fails a little earlier on dx+
        return f <= (0.6 if (probe == "dx+" and repeat == 1) else 0.9)

    whole, state = _bisect_rows(spec, success)
    rng = np.random.default_rng(5)
    for stop in (1, 3, 7, 13, 21):
        part, _ = _bisect_rows(spec, success, stop_after=stop,
                               order=lambda p: [p[i] for i in rng.permutation(len(p))])
        resumed, again = _bisect_rows(spec, success, rows=part)
        assert sorted((r["row"], r["key"], r["seed"]) for r in resumed) == \
            sorted((r["row"], r["key"], r["seed"]) for r in whole)
        assert again == state
    assert len({r["row"] for r in whole}) == len(whole)
    assert 0.6 - 2 / 2**4 <= state["dx+"]["low"] <= 0.6  # every repeat must succeed
    spec_bad = {"design": {"kind": "bisect"}, "parameters": {"motions.approach.speed": ["1 mm/s", "2 mm/s"]}}
    with pytest.raises(ConfigError, match="bisect"):
        spec_from_dict(spec_bad)


def test_a_bisection_row_at_zero_is_rerun_as_itself() -> None:
    from ftgrasp.sweep.run import trial_of

    spec = spec_from_dict({"design": {"kind": "bisect", "axes": ["rz"], "low": 0.0}})
    first = bisection_rounds(spec, [])[0][0]
    row = {"row": first.row, "key": first.key, "probe": first.probe, "round": 0, "repeat": 0, "seed": first.seed,
           "fraction_probe": 0.0, **{f"f_{a}": 0.0 for a in AXES}}
    assert trial_of(spec, row).key == first.key


def test_multi_line_text_and_foreign_tables(tmp_path: Path) -> None:
    table = Table(tmp_path / "a", "csv")
    table.append(_row(0, reason="first line\nsecond line"))
    assert read_rows(tmp_path / "a")[0]["reason"] == "first line\nsecond line"
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "results.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ConfigError, match="another version"):
        read_rows(tmp_path / "b")


@pytest.mark.parametrize(("data", "match"), [
    ({"name": "../escaped", "design": {"kind": "corners"}}, "name"),
    ({"design": {"kind": "grid", "levels": 10, "axes": ["dx", "dy", "dz", "rx", "ry"]}, "repeats": 1000},
     "more than"),
    ({"design": {"kind": "points", "points": [{"dx": "1e300 mm"}]}}, "5 ×"),
])
def test_specs_that_would_escape_or_explode_are_refused(data: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        spec_from_dict(data)


def test_a_bad_parameter_value_is_refused_before_anything_runs(tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(json.dumps({**TINY, "parameters": {"no.such.key": [1]}}))
    binary = tmp_path / "b.yaml"
    binary.write_bytes(b"design: {kind: corners}\n\xff\xfe")
    for path in (spec, binary):
        result = CliRunner().invoke(cli, ["sweep", str(path), "--out", str(tmp_path / "o")])
        assert result.exit_code == 2 and result.output.startswith("ftgrasp: error:"), result.output
        assert result.output.count("\n") == 1
    assert not (tmp_path / "o" / "results.csv").exists() and not (tmp_path / "o" / "results").exists()


def test_a_refused_scheduler_is_said_at_once() -> None:
    import time

    t0 = time.monotonic()
    with pytest.raises(SweepError, match="no Dask scheduler answers"), dask_client("tcp://127.0.0.1:9"):
        pass
    assert time.monotonic() - t0 < 10.0  # a refused connection needs no 30 s timeout


def test_a_sweep_whose_profile_cannot_stage_a_trial_is_refused_before_any_runs(tmp_path: Path) -> None:
    """A trial is a twin session whose pose error and seed are the twin's scene options: the kinematic cell
    (sim) stages no scene, so every trial would fault the same way; one line and exit 2 instead."""
    spec = tmp_path / "s.yaml"
    spec.write_text("name: a\nprofile: sim\ndesign: {kind: points, points: [{dx: 1 mm}]}\n", encoding="utf-8")
    result = CliRunner().invoke(cli, ["sweep", "run", str(spec), "--out", str(tmp_path / "out"), "--workers", "1"])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("ftgrasp: error: sweep: a trial's profile does not load (profile sim: "
                                    "drivers.ft.options: scene: unknown key") and len(result.stderr.splitlines()) == 1
    assert not (tmp_path / "out").exists()  # nothing written: the same folder takes the corrected spec


def test_a_sweep_with_a_crashed_trial_exits_1_naming_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A crash is no grasp's outcome but a trial that could not run (a bench's trial function that does not take
    a profile and a folder): the sweep says which and how to run it again, and exits 1."""
    import ftgrasp.sweep as sweep_package
    from ftgrasp.sweep.run import SweepResult, prepare

    spec_path = tmp_path / "s.yaml"
    spec_path.write_text("name: a\ndesign: {kind: points, points: [{dx: 1 mm}, {dx: 2 mm}]}\n", encoding="utf-8")
    out = tmp_path / "out"
    spec, _ = prepare(load_spec(spec_path), out)
    table = Table(out, spec.table)
    table.append(_row(0))
    crashed = {**_row(1), "ok": False, "crashed": "TypeError: system() takes at most 1 argument (2 given)"}
    table.append(crashed)

    def ran(*args: object, **kwargs: object) -> SweepResult:
        return SweepResult(out, read_rows(out), 2, 0, 1.0, 1)

    monkeypatch.setattr(sweep_package, "run_sweep", ran)
    result = CliRunner().invoke(cli, ["sweep", "run", str(spec_path), "--out", str(out)])
    assert result.exit_code == 1, result.output
    assert result.stderr.splitlines()[-1] == (
        f"ftgrasp: fault: 1 of 2 trials crashed (row 1: TypeError: system() takes at most 1 argument (2 given)); "
        f"`ftgrasp sweep rerun {out} 1` runs it again on its own")



def test_a_cut_line_whose_trial_ran_again_is_no_longer_reported_unreadable(tmp_path: Path) -> None:
    table = Table(tmp_path, "csv")
    table.append(_row(0))
    with open(tmp_path / "results.csv", "a", encoding="utf-8") as f:
        f.write("1,k1,,0,0\n")  # row 1 cut short by a kill (then a newline from a later append)
    skipped: list[str] = []
    assert [r["row"] for r in read_rows(tmp_path, skipped)] == [0] and skipped == ["results.csv line 3"]
    table.append(_row(1))  # the sweep resumed: row 1's trial ran again
    skipped = []
    assert [r["row"] for r in read_rows(tmp_path, skipped)] == [0, 1] and skipped == []


def test_the_capture_map_counts_the_trials_that_share_a_corner() -> None:
    """The 64 corners of six axes land 16 on each corner of a pair's map (2⁶ / 2²): drawn one over another, a
    seated marker on top hid the failures under it. `stacked` counts them: with the trials that have +dx and +dz
    failing 5 of 16 times (as the corners at 1.0 × did), that corner reads 11/16, the others 16/16, and the
    counts add up to the 64 trials."""
    import itertools

    from ftgrasp.sweep.report import stacked

    rows = []
    for signs in itertools.product((-1.0, 1.0), repeat=6):
        row = {f"f_{a}": s for a, s in zip(AXES, signs, strict=True)}
        corner = signs[0] > 0 and signs[2] > 0
        index = sum(1 for r in rows if r["f_dx"] > 0 and r["f_dz"] > 0) if corner else 0
        row.update(ok=not (corner and index < 5), true_ok=True)
        rows.append(row)
    points = {(x, y): (won, n) for x, y, won, n in stacked(rows, "dx", "dz")}
    assert points == {(1.0, 1.0): (11, 16), (1.0, -1.0): (16, 16), (-1.0, 1.0): (16, 16), (-1.0, -1.0): (16, 16)}
    assert sum(n for *_, n in stacked(rows, "rx", "rz")) == 64
