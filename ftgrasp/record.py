"""Session records: a folder per run with the resolved profile, a per-tick log, events and a summary.

The tick log ``ticks.csv`` and the event log ``events.jsonl`` are written line by line and flushed to the
operating system after every tick, so a process that is killed (even with SIGKILL) loses at most the tick it
was writing; `read_session` ignores a torn last line. ``summary.json`` is written at the end, also after a
fault, through a temporary file that is removed when the write fails, so a reader finds either the whole
summary or none.

A record is part of the safety envelope: a run whose record cannot be written (a full disk, a removed folder, a
lost permission) cannot be explained afterwards, so such a failure is a `RecordError`, a fault like any other —
the motion stops, the drivers are closed, the command exits 1 with one line. `check_out` proves an output folder
usable before anything opens.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml
from numpy.typing import NDArray

from ftgrasp.errors import ConfigError, OutputError, SafetyFault

Array = NDArray[np.float64]

AXES6 = ("fx", "fy", "fz", "tx", "ty", "tz")
#: Columns of ticks.csv, in order (the file's header adds each one's unit, `HEADER`). Setpoint and measured pose
#: are the tool frame S relative to its start pose (translation in m, rotation vector in rad, both in the start
#: tool frame); ``raw_*`` is the sensor's wrench in the sensor frame, ``w_*`` the processed wrench in the active
#: motion's frame (N, N·m); ``lateness_ms`` is the tick's wake-up lateness in ms; ``opening`` the fingers' (m).
COLUMNS: tuple[str, ...] = (
    "t", "tick", "lateness_ms", "motion", "seq",
    "sp_x", "sp_y", "sp_z", "sp_rx", "sp_ry", "sp_rz",
    "ms_x", "ms_y", "ms_z", "ms_rx", "ms_ry", "ms_rz",
    *(f"raw_{a}" for a in AXES6), *(f"w_{a}" for a in AXES6),
    "opening",
)
_FLOAT_COLUMNS = tuple(c for c in COLUMNS if c not in ("tick", "motion", "seq"))


def column_unit(name: str) -> str:
    """The unit of a ticks.csv column ("" for the tick and sample counters and the motion's name)."""
    if name == "t":
        return "s"
    if name == "lateness_ms":
        return "ms"
    if name in ("tick", "motion", "seq"):
        return ""
    if name == "opening":
        return "m"
    kind, axis = name.split("_", 1)
    if kind in ("sp", "ms"):
        return "rad" if axis.startswith("r") else "m"
    if kind in ("raw", "w"):
        return "N" if axis.startswith("f") else "N*m"
    raise ValueError(f"no unit for the column {name!r}")


#: The header line of ticks.csv: each column with its unit in brackets, as plotting tools show it ("fz [N]").
HEADER: tuple[str, ...] = tuple(f"{c} [{column_unit(c)}]" if column_unit(c) else c for c in COLUMNS)


class RecordError(SafetyFault):
    """A session record could not be written (disk full, folder removed, permission): a fault, exit 1."""


def _record_error(what: str, path: Path, exc: OSError) -> RecordError:
    reason = exc.strerror or str(exc)
    return RecordError(f"cannot write the session record {what} in {path.parent}: {reason}",
                       {"file": str(path), "errno": exc.errno, "error": reason})


def check_out(out: str | Path) -> Path:
    """Refuse (`ConfigError`, exit 2) an output folder that cannot hold session records, before anything opens.

    The folder is created if missing and proved writable by creating and removing a file in it, which also
    catches what a permission test cannot (a read-only mount, /proc, a folder root may not write to)."""
    if not str(out).strip():
        raise ConfigError("--out '' names no folder; give a folder for the session records (default sessions/)")
    shown = str(out) if len(str(out)) <= 80 else str(out)[:77] + "..."
    try:
        root = Path(out).expanduser()  # "~nobody/x": RuntimeError, no such home
        if root.exists() and not root.is_dir():
            raise ConfigError(f"cannot record sessions under {shown}: it is not a folder; choose another --out")
    except (OSError, RuntimeError, ValueError) as exc:  # a name too long for the file system, a NUL, no home
        raise ConfigError(f"cannot record sessions under {shown}: {getattr(exc, 'strerror', None) or exc}; "
                          "choose another --out") from exc
    if str(root).startswith("/dev/") or str(root) == "/dev":
        raise ConfigError(f"cannot record sessions under {shown}: a device folder is no place for records; "
                          "choose another --out")
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=root, prefix=".ftgrasp-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"cannot record sessions under {shown}: {exc.strerror or exc}; choose another --out"
                          ) from exc
    return root


def new_session_dir(out: str | Path, command: str) -> Path:
    """Create ``out/<YYYYmmdd-HHMMSS>-<command>[-n]`` and return it; a clear error when it cannot be made."""
    root = Path(out).expanduser()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        root.mkdir(parents=True, exist_ok=True)
        for n in range(1000):
            folder = root / (f"{stamp}-{command}" + (f"-{n}" if n else ""))
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            return folder
    except OSError as exc:
        raise ConfigError(
            f"cannot create the session folder under {root}: {exc.strerror}; choose another --out") from exc
    raise ConfigError(f"cannot create a new session folder under {root}: too many sessions this second")


class Recorder:
    """Writes one session folder. Use as a context manager; `close` is safe twice.

    A write that fails raises `RecordError` and marks the record `failed`; after that `tick` keeps raising (a
    motion must not go on unrecorded) while `event` tries and stays silent, so that the fault being handled can
    still be recorded if the disk allows it, and never hides behind a second error."""

    def __init__(self, folder: Path, profile: dict[str, Any],
                 after_close: Callable[[Path], Any] | None = None) -> None:
        self.folder = folder
        self.after_close = after_close
        self.rows = 0
        self.closed = False
        self.failed: RecordError | None = None
        self._ticks: TextIO | None = None
        self._events: TextIO | None = None
        self._started = False  # profile.yaml, ticks.csv's header and events.jsonl all written and open
        self._line = io.StringIO()
        path = folder / "profile.yaml"
        try:
            path.write_text(yaml.safe_dump(profile, sort_keys=False, allow_unicode=True))
            path = folder / "ticks.csv"
            self._ticks = open(path, "w", newline="", buffering=1 << 16)  # noqa: SIM115
            path = folder / "events.jsonl"
            self._events = open(path, "w", buffering=1 << 12)  # noqa: SIM115
            path = folder / "ticks.csv"
            self._ticks.write(",".join(HEADER) + "\n")
            self._ticks.flush()
            self._started = True
        except OSError as exc:
            self.close()
            raise _record_error(path.name, path, exc) from exc

    def _fail(self, name: str, exc: OSError) -> RecordError:
        error = _record_error(name, self.folder / name, exc)
        if self.failed is None:
            self.failed = error
        return error

    def _check_linked(self, f: TextIO, name: str) -> None:
        """A file whose folder was removed still takes writes, into nothing: that is a lost record too."""
        if os.fstat(f.fileno()).st_nlink == 0:
            raise FileNotFoundError(2, "the file or its folder was removed", str(self.folder / name))

    def tick(self, t: float, tick: int, lateness: float, motion: str, seq: int, setpoint: Array, measured: Array,
             raw: Array, processed: Array, opening: float | None) -> None:
        """One row: times in s (lateness in s, logged in ms), poses as 6-vectors (m, rad), wrenches (N, N·m)."""
        parts = [f"{t:.6f}", str(tick), f"{lateness * 1e3:.4f}", motion, str(seq)]
        parts.extend(f"{v:.9g}" for v in setpoint)
        parts.extend(f"{v:.9g}" for v in measured)
        parts.extend(f"{v:.6g}" for v in raw)
        parts.extend(f"{v:.6g}" for v in processed)
        parts.append("" if opening is None else f"{opening:.6g}")
        if self.failed is not None:
            raise self.failed
        if self._ticks is None or self.closed:
            raise RecordError(f"the session record in {self.folder} is closed; no tick can be recorded")
        try:
            self._ticks.write(",".join(parts) + "\n")
            self._ticks.flush()
            self._check_linked(self._ticks, "ticks.csv")
        except OSError as exc:
            raise self._fail("ticks.csv", exc) from exc
        self.rows += 1

    def event(self, kind: str, t: float, **data: Any) -> None:
        """An event (motion start/end, fault, warning) with its evidence; flushed at once. Raises `RecordError`
        when it cannot be written, unless the record has failed already (then it is tried, silently)."""
        line = json.dumps(finite({"t": t, "kind": kind, **data}), default=_jsonable, allow_nan=False) + "\n"
        if self._events is None or self.closed:
            return
        try:
            self._events.write(line)
            self._events.flush()
            self._check_linked(self._events, "events.jsonl")
        except OSError as exc:
            error = self._fail("events.jsonl", exc)
            if self.failed is not error:
                return
            raise error from exc

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Close the logs, write ``summary`` (if given), then call ``after_close(folder)`` (the session writes its
        MCAP there, `ftgrasp.mcaplog`); `RecordError` if either cannot be written."""
        if self.closed:
            return
        self.closed = True
        for f in (self._ticks, self._events):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()
        if summary is not None:
            write_json(self.folder / "summary.json", summary)
        if self.after_close is not None and self._started:
            # every session whose record started, a first-tick fault too (its events and summary); not one whose
            # record could not start: its error is that, not that the folder holds no session
            self.after_close(self.folder)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, so the JSON written is standard JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, np.generic):
        return finite(value.item())
    return value


def _replace_whole(path: Path, tmp: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)``, then rename ``tmp`` over ``path``: whole or not at all; whatever stops the write (a full
    disk, a removed folder, a signal) removes the temporary file and is raised as it was."""
    try:
        write(tmp)
        tmp.replace(path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` whole or not at all (`_replace_whole`, through ``<name>.tmp``); an `OSError`
    becomes a `RecordError`."""
    text = json.dumps(finite(data), indent=2, default=_jsonable, allow_nan=False) + "\n"
    try:
        _replace_whole(path, path.with_suffix(".json.tmp"), lambda tmp: tmp.write_text(text))
    except OSError as exc:
        raise _record_error(path.name, path, exc) from exc


def write_whole(path: Path, write: Callable[[Path], object], what: str) -> Path:
    """``write(tmp)`` a temporary file beside ``path`` (``.<name>.tmp``), renamed over it once written
    (`_replace_whole`); an `OSError` becomes an `OutputError` naming ``path`` and ``what`` it is."""
    try:
        _replace_whole(path, path.with_name(f".{path.name}.tmp"), write)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write {what} ({exc.strerror or exc})") from exc
    return path


def append_event(folder: Path, kind: str, t: float | None = None, **data: Any) -> None:
    """Append one event to the ``events.jsonl`` of a closed session folder (a stop that came after the session
    closed, while its figures were drawn); `RecordError` when it cannot be written."""
    path = folder / "events.jsonl"
    line = json.dumps(finite({"t": t, "kind": kind, **data}), default=_jsonable, allow_nan=False) + "\n"
    try:
        if not path.is_file():
            raise FileNotFoundError(2, "no such file", str(path))
        with open(path, "a") as f:
            f.write(line)
    except OSError as exc:
        raise _record_error(path.name, path, exc) from exc


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, Path):
        return str(value)
    return str(value)


@dataclass
class SessionLog:
    """A session read back: ``columns`` name → array (one entry per tick), ``motion`` names per tick."""

    folder: Path
    columns: dict[str, Array]
    motion: list[str]
    ticks: NDArray[np.int64]
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None
    profile: dict[str, Any] | None = None
    seq: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # the samples' numbers
    skipped: int = 0  # rows of ticks.csv that did not parse (a torn last line, a garbled one) and are left out

    def __len__(self) -> int:
        return len(self.motion)


def check_session_folder(folder: str | Path) -> Path:
    """``folder`` as a path, or `ConfigError` (exit 2) saying why it is no session folder."""
    root = Path(folder)
    if not root.exists():
        raise ConfigError(f"{root}: no such session folder; give a folder printed as `session: ...` by a run")
    if not root.is_dir():
        raise ConfigError(f"{root}: is a file, not a session folder; give the folder that holds ticks.csv")
    if not (root / "ticks.csv").is_file():
        raise ConfigError(f"{root}: not a session folder (no ticks.csv); give a folder written by a run such as "
                          "`ftgrasp approach` (it prints `session: ...`)")
    return root


def read_session(folder: str | Path) -> SessionLog:
    """Load a session folder. A row that does not parse (a torn last line of a killed process, a garbled one) is
    left out and counted (``skipped``); so is an event line that is no JSON object. A ``summary.json`` or
    ``profile.yaml`` that cannot be read is taken as absent. A ``ticks.csv`` that is not UTF-8 text, or whose
    header is not ftgrasp's, is a `ConfigError`."""
    root = check_session_folder(folder)
    path = root / "ticks.csv"
    values: dict[str, list[float]] = {c: [] for c in _FLOAT_COLUMNS}
    motion: list[str] = []
    ticks: list[int] = []
    seqs: list[int] = []
    skipped = 0
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or tuple(header) not in (HEADER, COLUMNS):  # COLUMNS: older records, no units
                raise ConfigError(f"{path}: unexpected header; written by another version of ftgrasp?")
            for row in reader:
                if len(row) != len(COLUMNS):
                    skipped += 1  # a torn or garbled line
                    continue
                try:
                    rec = dict(zip(COLUMNS, row, strict=True))
                    floats = {c: float(rec[c]) if rec[c] != "" else math.nan for c in _FLOAT_COLUMNS}
                    tick = int(rec["tick"])
                    seq = int(rec["seq"]) if rec["seq"] != "" else -1
                except ValueError:
                    skipped += 1
                    continue
                for c, v in floats.items():
                    values[c].append(v)
                motion.append(rec["motion"])
                ticks.append(tick)
                seqs.append(seq)
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; not a tick log ftgrasp wrote") from None
    except csv.Error as exc:
        raise ConfigError(f"{path}: cannot read it as CSV ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    events: list[dict[str, Any]] = []
    for line in _text(root / "events.jsonl").splitlines():
        try:
            event = json.loads(line)
        except ValueError:  # a torn last line, a garbled one, a number too long to read
            continue
        if isinstance(event, dict):
            events.append(event)
    summary: Any = None
    with contextlib.suppress(ValueError):
        summary = json.loads(_text(root / "summary.json")) if (root / "summary.json").is_file() else None
    profile: Any = None
    with contextlib.suppress(yaml.YAMLError, ValueError, RecursionError):
        profile = yaml.safe_load(_text(root / "profile.yaml")) if (root / "profile.yaml").is_file() else None
    log = SessionLog(root, {c: np.asarray(v) for c, v in values.items()}, motion,
                     np.asarray(ticks, dtype=np.int64), events, summary if isinstance(summary, dict) else None,
                     profile if isinstance(profile, dict) else None, np.asarray(seqs, dtype=np.int64))
    log.skipped = skipped
    return log


def _text(path: Path) -> str:
    """A record file's text ("" when it is missing, unreadable or not UTF-8)."""
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""
