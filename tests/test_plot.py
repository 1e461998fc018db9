"""Session figures: `ftgrasp.plot.write_figures` and `ftgrasp plot SESSION` on synthetic session folders."""

from __future__ import annotations

import itertools
import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.errors import ConfigError
from ftgrasp.plot import (
    DPI,
    FIGSIZE,
    FIGURES,
    PATH_FIGSIZE,
    Segment,
    motion_segments,
    read_thresholds,
    tilt_deg,
    write_figures,
)
from ftgrasp.profile import load_profile
from ftgrasp.record import Recorder, read_session

PERIOD = 0.028
#: (motion, ticks, setpoint rotation rate about X (rad per tick)); two holds in a row on purpose
PLAN = [("hold", 4, 0.0), ("approach", 30, 0.0), ("hold", 5, 0.0), ("hold", 3, 0.0), ("backdrive", 6, 0.0),
        ("level", 12, 0.002)]


def _profile() -> dict[str, object]:
    return load_profile("sim").dump(units=True)


def _session(folder: Path, plan: list[tuple[str, int, float]] = PLAN, *, nan_row: int | None = None,
             opening: bool = True, summary: dict[str, object] | None = None) -> Path:
    """A session folder written through `Recorder` as `Session` writes one: rows, motion events, summary."""
    folder.mkdir(parents=True, exist_ok=True)
    rec = Recorder(folder, _profile())
    rec.event("open", 0.0, period=PERIOD)
    row, z, rx = 0, 0.0, 0.0
    for name, n, rate in plan:
        rec.event("motion start", row * PERIOD, motion=name)
        for i in range(n):
            row += 1
            if name == "approach":
                z += 1e-4
            elif name == "backdrive":
                z -= 1e-4
            rx += rate
            fz = -min(60.0, max(0.0, z - 0.002) * 2e4)
            sp = np.array([0.0, 0.0, z, rx, 0.0, 0.0])
            w = np.array([0.1, -0.1, fz, 0.01 * fz, -0.02 * fz, 0.0])
            if nan_row == row:
                sp[:] = np.nan
                w[:] = np.nan
            rec.tick(row * PERIOD, i, 0.0, name, row, sp, sp + 1e-6, w, w, 0.04 if opening else None)
        rec.event("motion end", row * PERIOD, motion=name, reason="done", ok=True)
    rec.close(summary if summary is not None else {"command": "level", "ok": True, "fault": None,
                                                   "residual_tilt_deg": 0.25})
    return folder


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _session(tmp_path_factory.mktemp("plot") / "20260101-120000-level")


def test_four_figures_are_written_as_readable_pngs(session: Path) -> None:
    from matplotlib.image import imread

    # through the command line, which prints one line per figure written (write_figures' own list is
    # checked by the other tests)
    result = CliRunner().invoke(cli, ["plot", str(session)])
    assert result.exit_code == 0, result.output
    paths = [Path(line) for line in result.stdout.splitlines()]
    assert paths == [session / name for name in FIGURES]
    for path in paths:
        # the size ftgrasp.plot declares: FIGSIZE (PATH_FIGSIZE for the three stacked axes of path.png) at DPI
        size = PATH_FIGSIZE if path.name == "path.png" else FIGSIZE
        width, height = _png_size(path)
        assert (width, height) == (round(size[0] * DPI), round(size[1] * DPI)), path.name
        image = imread(path)
        assert image.shape[:2] == (height, width)
        # not a blank canvas: both matplotlib's white figure and its black text and axes (rcParams defaults)
        rgb = image[..., :3]
        assert rgb.max() == 1.0 and rgb.min() == 0.0, path.name


def test_motion_boundaries_are_the_motion_changes_in_the_ticks(session: Path) -> None:
    log = read_session(session)
    segments = motion_segments(log.motion, log.ticks)
    assert [(s.name, s.stop - s.start) for s in segments] == [(name, n) for name, n, _ in PLAN]
    # the same boundaries from the rows directly: a name change, or the per-motion tick counter restarting
    changes = [0] + [i for i in range(1, len(log)) if log.motion[i] != log.motion[i - 1] or log.ticks[i] == 0]
    assert [s.start for s in segments] == changes
    assert segments[-1].stop == len(log)
    assert all(a.stop == b.start for a, b in itertools.pairwise(segments))


def test_motion_segments_small_cases() -> None:
    assert motion_segments([]) == []
    assert motion_segments(["approach"]) == [Segment("approach", 0, 1)]
    # names alone cannot tell two holds apart; the tick counter can
    assert motion_segments(["hold", "hold", "hold"]) == [Segment("hold", 0, 3)]
    assert motion_segments(["hold", "hold", "hold"], [0, 1, 0]) == [Segment("hold", 0, 2), Segment("hold", 2, 3)]
    with pytest.raises(ValueError, match="rows"):
        motion_segments(["a", "b"], [0])


def test_thresholds_are_the_profiles_values(session: Path) -> None:
    profile = load_profile("sim")
    thr = read_thresholds(read_session(session).profile)
    assert thr.approach_force == pytest.approx(profile.motions.approach.force_threshold, rel=1e-12)
    assert thr.backdrive_force == pytest.approx(profile.motions.backdrive.force_threshold, rel=1e-12)
    assert thr.level_torque == pytest.approx(profile.motions.level.torque_threshold, rel=1e-12)
    assert thr.period == pytest.approx(profile.loop.period)
    assert thr.approach_direction == pytest.approx((0.0, 0.0, 1.0))
    # plain SI numbers, and a profile that lacks them or cannot be parsed
    si = read_thresholds({"motions": {"approach": {"force_threshold": 12.5}, "level": {"torque_threshold": "oops"}}})
    assert si.approach_force == 12.5 and si.level_torque is None and si.backdrive_force is None
    assert read_thresholds(None) == read_thresholds({}) == read_thresholds({"motions": "x"})


def test_tilt_is_the_angle_of_tool_z() -> None:
    assert tilt_deg([0.1], [0.0], [0.0])[0] == pytest.approx(math.degrees(0.1))
    assert tilt_deg([0.03], [0.04])[0] == pytest.approx(math.degrees(0.05))  # |(0.03, 0.04)| = 0.05 rad
    assert tilt_deg([0.0], [0.0], [0.7])[0] == pytest.approx(0.0, abs=1e-9)  # a turn about Z does not tilt Z
    # exact for a combined rotation: tilt = acos(R_zz)
    r = np.array([0.2, -0.1, 0.5])
    theta = float(np.linalg.norm(r))
    r_zz = math.cos(theta) + (1 - math.cos(theta)) * (r[2] / theta) ** 2
    assert tilt_deg([r[0]], [r[1]], [r[2]])[0] == pytest.approx(math.degrees(math.acos(r_zz)))
    assert np.isnan(tilt_deg([math.nan], [0.0], [0.0])[0])


def test_a_nan_row_an_empty_opening_and_no_events_or_summary_still_plot(tmp_path: Path) -> None:
    folder = _session(tmp_path / "s", nan_row=20, opening=False)
    (folder / "events.jsonl").unlink()
    (folder / "summary.json").unlink()
    log = read_session(folder)
    assert np.isnan(log.columns["w_fz"][19]) and np.all(np.isnan(log.columns["opening"]))
    assert [p.name for p in write_figures(folder)] == list(FIGURES)


def test_a_single_tick_and_a_missing_profile_still_plot(tmp_path: Path) -> None:
    folder = _session(tmp_path / "s", [("approach", 1, 0.0)], summary={"fault": {"message": "x"}})
    (folder / "profile.yaml").unlink()
    assert [p.name for p in write_figures(folder)] == ["force.png", "torques.png", "path.png"]


def test_a_fault_is_marked_and_an_empty_log_plots(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    rec = Recorder(folder, _profile())
    rec.event("fault", 0.0, message="the F/T sensor sent a sample with NaN or inf")
    rec.close({"fault": {"message": "nan"}})
    assert [p.name for p in write_figures(folder)] == ["force.png", "torques.png", "path.png"]


def test_folders_that_are_not_sessions_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such session folder"):
        write_figures(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"no ticks\.csv"):
        write_figures(tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        write_figures(tmp_path / "f")


# --- the command line ----------------------------------------------------------------------------------------
def test_cli_plot_json_and_no_rotation_means_no_tilt_figure(tmp_path: Path) -> None:
    folder = _session(tmp_path / "s", [("hold", 4, 0.0), ("approach", 20, 0.0), ("backdrive", 5, 0.0)])
    result = CliRunner().invoke(cli, ["plot", "--json", str(folder)])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {"figures": [str(folder / n) for n in ("force.png", "torques.png",
                                                                             "path.png")]}
    assert not (folder / "tilt.png").exists()


@pytest.mark.parametrize("kind", ["missing", "empty"])
def test_cli_plot_of_a_non_session_exits_2_with_one_line(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "nowhere" if kind == "missing" else tmp_path
    result = CliRunner().invoke(cli, ["plot", str(target)])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftgrasp: error: ") and str(target) in lines[0]
    assert "Traceback" not in result.output and result.stdout == ""


def _full_disk(*args: object, **kwargs: object) -> None:
    raise OSError(28, "No space left on device")  # errno ENOSPC, what PIL's write gets on a full file system


def test_a_figure_that_cannot_be_written_is_one_fault_line_and_leaves_no_part_behind(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    folder = _session(tmp_path / "s", [("hold", 4, 0.0), ("approach", 20, 0.0)])
    monkeypatch.setattr(Figure, "savefig", _full_disk)
    result = CliRunner().invoke(cli, ["plot", str(folder)])
    assert result.exit_code == 1, result.output  # README: a record that cannot be written is a fault
    assert result.stderr.splitlines() == [f"ftgrasp: fault: {folder / 'force.png'}: cannot write the figure (No "
                                          "space left on device)"]
    assert not list(folder.glob("*.png")) and not list(folder.glob(".*.tmp"))


def test_a_design_plot_that_cannot_be_written_is_one_fault_line(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    from ftgrasp.design import shipped_design

    monkeypatch.setattr(Figure, "savefig", _full_disk)
    result = CliRunner().invoke(cli, ["design", str(shipped_design()), "--plot", "dx:rz", "-o", str(tmp_path)])
    assert result.exit_code == 1, result.output
    assert result.stderr.splitlines() == [f"ftgrasp: fault: {tmp_path / 'capture-dx-rz.png'}: cannot write the "
                                          "figure (No space left on device)"]
