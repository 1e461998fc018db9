"""A record that cannot be written is a fault like any other; an unusable output is refused before anything moves.

A full disk is the kernel's own ENOSPC: the write goes to /dev/full (a log file swapped for it, or a symlink where
a file is about to be created). A removed folder is removed for real, mid-run. Permissions are not used: the
tests may run as root, which ignores them.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from ftgrasp.cli import cli
from ftgrasp.errors import SafetyFault
from ftgrasp.record import RecordError, write_json
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach
from tests.test_session import sim_profile

FULL = Path("/dev/full")  # every write fails with ENOSPC (Linux, mem(4))
pytestmark = pytest.mark.skipif(not FULL.exists(), reason="needs /dev/full")


def _at_approach_tick(session: Session, tick: int, action: Callable[[], None]) -> None:
    def observe(info: Any) -> None:
        if info.motion == "approach" and info.tick == tick:
            action()

    session.observers.append(observe)


def _disk_fills(session: Session) -> None:
    """From now on the tick log's writes fail as on a full disk."""
    assert session.recorder is not None
    session.recorder._ticks = open(FULL, "w", buffering=1 << 16)  # noqa: SIM115 - closed by the recorder


def test_a_full_disk_stops_the_motion_as_a_fault(tmp_path: Path) -> None:
    s = Session(sim_profile(), "approach", out=tmp_path)
    seen: dict[str, int] = {}

    def fill() -> None:
        seen["writes"] = s.arm.writes  # type: ignore[attr-defined]
        _disk_fills(s)

    with pytest.raises(SafetyFault) as info, s:
        _at_approach_tick(s, 5, fill)
        approach(s)
    assert isinstance(info.value, RecordError) and "No space left on device" in str(info.value)
    # The tick after the disk filled wrote its setpoint (act comes before record in every tick) and failed to
    # log it: that is the last setpoint; nothing is written after the failure.
    assert s.arm.writes == seen["writes"] + 1  # type: ignore[attr-defined]
    assert all(d.state.value == "closed" for d in s.drivers)
    assert s.folder is not None
    summary = json.loads((s.folder / "summary.json").read_text())  # the summary's own file still fits
    assert summary["fault"]["type"] == "RecordError" and summary["ok"] is False
    assert not list(s.folder.glob("*.tmp"))


def test_a_removed_folder_stops_the_motion_as_a_fault(tmp_path: Path) -> None:
    s = Session(sim_profile(), "approach", out=tmp_path)
    seen: dict[str, int] = {}

    def remove() -> None:
        seen["writes"] = s.arm.writes  # type: ignore[attr-defined]
        assert s.folder is not None
        shutil.rmtree(s.folder)

    with pytest.raises(RecordError, match="removed"), s:
        _at_approach_tick(s, 5, remove)
        approach(s)
    assert s.arm.writes == seen["writes"] + 1  # type: ignore[attr-defined]  # as for the full disk
    assert all(d.state.value == "closed" for d in s.drivers)
    assert s.fault is not None and s.fault["type"] == "RecordError"
    assert s.folder is not None and not s.folder.exists()


def _one_fault_line(result: Any, *words: str) -> None:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftgrasp: fault: "), result.stderr
    for word in words:
        assert word in lines[0]


def _hook_open(monkeypatch: pytest.MonkeyPatch, after_open: Callable[[Session], None]) -> None:
    opened = Session.open

    def hooked(self: Session) -> Session:
        out = opened(self)
        after_open(self)
        return out

    monkeypatch.setattr(Session, "open", hooked)


def test_a_summary_on_a_full_disk_after_a_good_approach_is_a_fault(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    folders: list[Path] = []

    def full_summary(s: Session) -> None:
        assert s.folder is not None
        folders.append(s.folder)
        (s.folder / "summary.json.tmp").symlink_to(FULL)  # where write_json creates its temporary file

    _hook_open(monkeypatch, full_summary)
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path)])
    _one_fault_line(result, "summary.json", "No space left on device")
    (folder,) = folders
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp") or p.is_symlink()]
    # The disk had room again for the command's own summary (the full file was removed with the failed write):
    # it holds the failure as the run's fault.
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["ok"] is False and summary["fault"]["type"] == "RecordError"


def test_a_folder_removed_mid_run_is_one_fault_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def remove_later(s: Session) -> None:
        _at_approach_tick(s, 5, lambda: shutil.rmtree(s.folder or "missing"))

    _hook_open(monkeypatch, remove_later)
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path)])
    _one_fault_line(result, "removed")
    assert not any(tmp_path.iterdir())


def test_write_json_on_a_full_disk_leaves_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    path.with_suffix(".json.tmp").symlink_to(FULL)
    with pytest.raises(RecordError, match="No space left on device"):
        write_json(path, {"ok": True})
    assert list(tmp_path.iterdir()) == []


# NAME_MAX is 255 bytes on Linux file systems, so 300 characters is no folder name; "~nobody-here" has no home to
# expand; /dev holds device nodes (a devtmpfs), no place for records.
@pytest.mark.parametrize("out", ["", "a-file", "/proc/ftgrasp-sessions", "a" * 300, "~nobody-here/x", "/dev"])
def test_an_unusable_out_is_refused_before_anything_opens(tmp_path: Path, out: str) -> None:
    (tmp_path / "a-file").write_text("not a folder\n")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", out])
    finally:
        os.chdir(cwd)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftgrasp: error: ") and "--out" in lines[0], result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # no session folder anywhere


def test_calibrate_proves_its_output_writable_before_moving(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["calibrate", "--profile", "sim", "--out", str(tmp_path / "s"),
                                      "-o", "/proc/ftgrasp-payload.yaml"])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "payload file" in lines[0], result.stderr
    assert not (tmp_path / "s").exists()  # no session opened: the arm never moved


def test_a_disk_that_stays_full_is_still_one_fault_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import ftgrasp.record

    real = ftgrasp.record.write_json
    written: list[Path] = []

    def always_full(path: Path, data: dict[str, Any]) -> None:
        written.append(path)
        tmp = path.with_suffix(".json.tmp")
        if not tmp.is_symlink():
            tmp.symlink_to(FULL)  # every attempt meets a full disk: the session's and the command's own
        real(path, data)

    monkeypatch.setattr(ftgrasp.record, "write_json", always_full)
    result = CliRunner().invoke(cli, ["approach", "--profile", "sim", "--out", str(tmp_path)])
    _one_fault_line(result, "summary.json", "No space left on device")
    assert result.stderr.count("No space left on device") == 1  # said once, not once per attempt
    assert len(written) == 2  # the session's summary at its close, and the command's with the steps
    (folder,) = list(tmp_path.iterdir())
    assert sorted(p.name for p in folder.iterdir()) == ["events.jsonl", "profile.yaml", "ticks.csv"]


def test_a_record_that_cannot_start_is_its_own_error_not_a_missing_session(tmp_path: Path) -> None:
    """profile.yaml cannot be written (a folder in its place): the error names that file, and the MCAP writer,
    which would read the folder as a session, is not asked to."""
    from ftgrasp.mcaplog import write_mcap
    from ftgrasp.record import Recorder, RecordError

    (tmp_path / "profile.yaml").mkdir()
    with pytest.raises(RecordError, match=r"profile\.yaml"):
        Recorder(tmp_path, {}, after_close=write_mcap)
