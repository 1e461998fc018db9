"""Session records: rows written as they happen, a torn last line dropped on reading, events and summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ftgrasp.errors import ConfigError
from ftgrasp.record import Recorder, new_session_dir, read_session


def _write(folder: Path, n: int) -> Recorder:
    rec = Recorder(folder, {"name": "t"})
    for i in range(n):
        rec.tick(i * 0.028, i, 0.0001 * i, "approach", i + 1, np.full(6, i * 1e-4), np.zeros(6),
                 np.arange(6.0) + i, -np.arange(6.0), None if i % 2 else 0.04)
    return rec


def test_rows_are_on_disk_before_close(tmp_path: Path) -> None:
    rec = _write(tmp_path, 5)
    log = read_session(tmp_path)  # not closed yet: everything written so far is readable
    assert len(log) == 5
    assert log.columns["sp_x"][4] == pytest.approx(4 * 1e-4)  # row 4's setpoint, i·1e-4
    assert log.columns["lateness_ms"][3] == pytest.approx(0.0001 * 3 * 1e3)  # row 3: written in s, read in ms
    assert np.isnan(log.columns["opening"][1]) and log.columns["opening"][2] == pytest.approx(0.04)  # odd rows: None
    rec.event("fault", 0.14, message="x", evidence={"force_N": np.float64(412.0)})
    rec.close({"ok": False})
    rec.close()
    log = read_session(tmp_path)
    assert log.events[0]["evidence"]["force_N"] == 412.0
    assert log.summary == {"ok": False}


def test_a_torn_last_line_is_dropped(tmp_path: Path) -> None:
    _write(tmp_path, 3).close()
    with open(tmp_path / "ticks.csv", "a") as f:
        f.write("0.084,3,0.0,approach,4,1e-4,2e-4")  # killed mid-row
    with open(tmp_path / "events.jsonl", "a") as f:
        f.write('{"t": 0.1, "kind": "mot')
    log = read_session(tmp_path)
    assert len(log) == 3 and list(log.ticks) == [0, 1, 2]


def test_not_a_session_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a session folder"):
        read_session(tmp_path)
    (tmp_path / "ticks.csv").write_text("a,b\n")
    with pytest.raises(ConfigError, match="unexpected header"):
        read_session(tmp_path)


def test_session_dirs_are_unique_and_errors_are_clear(tmp_path: Path) -> None:
    a = new_session_dir(tmp_path, "approach")
    b = new_session_dir(tmp_path, "approach")
    assert a != b and a.is_dir() and b.is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match="cannot create the session folder"):
        new_session_dir(blocker / "x", "approach")
