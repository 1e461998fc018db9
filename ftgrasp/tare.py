"""The kept tare: a sensor bias taken at rest by ``ftgrasp tare`` and kept for the commands after it.

A tare is the mean of ``bias.samples`` readings held still (`ftgrasp.strategy.tare.take_tare`), refused as a bias
is when their spread shows motion (`ftgrasp.sensing.bias.compute_bias`), refused too when the arm's measured pose
moved during the hold (`MOVING_TRAVEL`, `MOVING_TURN`), and refused as *in contact* when the reading differs from
what the sensor should read there by more than ``bias.contact_force`` / ``bias.contact_torque``. What it should
read is known from one of:

1. the profile's payload model (gravity compensation on, with a payload of non-zero mass, e.g. from
   ``ftgrasp calibrate``): the payload's weight at the sensor's orientation plus the identified offsets;
2. the tare kept before, taken in the same orientation (within `SAME_ORIENTATION`);

and with neither, the contact check cannot be made, and the tare says so.

It is kept in a small JSON file (`store_path`: ``$FTGRASP_STATE_DIR/tare.json``, else
``$XDG_STATE_HOME/ftgrasp/tare.json``, else ``~/.local/state/ftgrasp/tare.json``), one entry per sensor: the sensor
is the F/T driver's name and its options (the port, the node, the address), so a tare of one sensor is never
applied to another. Each entry holds the bias (N, N·m, sensor frame), the sensor's orientation in the base frame
when it was taken (the tool's weight is in the bias, so it holds only in that orientation, unless the payload
model moves it: `ftgrasp.sensing.gravity.GravityCompensator.rebias`), the wall time and the profile.

``ftgrasp check``, ``ftgrasp monitor`` and every session show its age; ``ftgrasp move`` starts from it. The
approach still biases again at its own start, at rest above the fixture (thesis 6.4.3).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ftgrasp.errors import ConfigError, SafetyFault

if TYPE_CHECKING:
    from ftgrasp.profile import Profile

Array = NDArray[np.float64]

STORE_NAME = "tare.json"
#: The tool's measured motion during the hold above which the arm is moving, whatever the readings' spread:
#: a tenth of a millimetre and a twentieth of a degree, well above a servo's standstill dither (the twin's is
#: under 1 µm) and well below any commanded motion over the hold.
MOVING_TRAVEL = 1e-4  # m
MOVING_TURN = math.radians(0.05)  # rad
#: Two orientations this close are the same for a tare without a payload model: the weight of a 2.27 kg payload
#: (limits.max_payload, the PUMA's 5 lb) turns by m·g·sin 1° = 0.39 N over it, under the contact limits.
SAME_ORIENTATION = math.radians(1.0)  # rad


class TareRefused(SafetyFault):
    """The tare was not taken: the arm moved, or the sensor is in contact."""


@dataclass(frozen=True)
class Tare:
    """A kept tare: the bias (N, N·m, sensor frame), the sensor's orientation then (3×3, base), when (Unix s)."""

    bias: Array
    orientation: Array
    wall_time: float
    sensor: str
    profile: str
    check: str  # how contact was ruled out: "payload model", "kept tare", or "none"

    def age(self, now: float | None = None) -> float:
        """Seconds since it was taken."""
        return max(0.0, (time.time() if now is None else now) - self.wall_time)

    def as_dict(self, now: float | None = None) -> dict[str, Any]:
        return {"sensor": self.sensor, "profile": self.profile, "wall_time": self.wall_time,
                "age_s": round(self.age(now), 3), "bias": [float(v) for v in self.bias],
                "orientation": np.asarray(self.orientation, dtype=float).tolist(), "contact_check": self.check}


def describe_age(seconds: float) -> str:
    """``seconds`` for people: 42 s, 7.5 min, 3.2 h, 2.0 days."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def store_path() -> Path:
    """Where tares are kept (see the module doc)."""
    root = os.environ.get("FTGRASP_STATE_DIR")
    if root is not None and root and not root.strip():  # " " is a folder named so, in the working folder
        raise ConfigError(f"FTGRASP_STATE_DIR={root!r} names no folder; give a folder for the kept tares, or unset it")
    if root:
        return Path(root).expanduser() / STORE_NAME
    state = os.environ.get("XDG_STATE_HOME")
    base = Path(state).expanduser() if state else Path("~/.local/state").expanduser()
    return base / "ftgrasp" / STORE_NAME


def sensor_key(profile: Profile) -> str:
    """The sensor a tare belongs to: the F/T driver's name and a digest of its options (which device it is)."""
    ft = profile.drivers.ft
    options = json.dumps(ft.options, sort_keys=True, default=str)
    return f"{ft.driver}:{hashlib.sha256(options.encode()).hexdigest()[:12]}"


def _read_store(path: Path) -> dict[str, Any]:
    if path.parent.exists() and not path.parent.is_dir():
        raise ConfigError(f"{path.parent}: is not a folder, so no tare can be kept in it; set FTGRASP_STATE_DIR to "
                          "a folder")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, RecursionError) as exc:  # unreadable, not UTF-8, not JSON, nested past the stack
        reason = getattr(exc, "strerror", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: cannot read the kept tares ({reason}); remove the file to start afresh") \
            from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: not a tare file (expected a JSON object); remove it to start afresh")
    return data


def _parse(entry: Any, key: str, path: Path) -> Tare:
    try:
        if isinstance(entry.get("wall_time"), bool):
            raise ValueError("the time is not a number")
        bias = np.array(entry["bias"], dtype=float)
        orientation = np.array(entry["orientation"], dtype=float)
        wall_time = float(entry["wall_time"])
        if bias.shape != (6,) or orientation.shape != (3, 3) or not (
                np.all(np.isfinite(bias)) and np.all(np.isfinite(orientation)) and math.isfinite(wall_time)):
            raise ValueError("bias, orientation or time malformed")
        if np.abs(orientation.T @ orientation - np.eye(3)).max() > 1e-6 or np.linalg.det(orientation) < 0.0:
            raise ValueError("the orientation is not a rotation")
        return Tare(bias, orientation, wall_time, key, str(entry.get("profile", "")),
                    str(entry.get("contact_check", "none")))
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as exc:
        raise ConfigError(f"{path}: the tare kept for {key} is malformed ({exc}); take it again with "
                          "`ftgrasp tare`") from None


def load_tare(profile: Profile, path: Path | None = None) -> Tare | None:
    """The tare kept for this profile's sensor, or None."""
    where = store_path() if path is None else path
    key = sensor_key(profile)
    entry = _read_store(where).get(key)
    return None if entry is None else _parse(entry, key, where)


@contextlib.contextmanager
def _store_lock(where: Path) -> Iterator[None]:
    """The tare file held for one read-change-write (an advisory lock on ``<file>.lock`` beside it), so that two
    runs keeping tares at once, for two cells that share a state folder, keep both. Where no lock can be had (no
    fcntl, a folder that cannot hold the lock file), the write goes on unlocked and says its own error."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = None
    with contextlib.suppress(OSError):
        where.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(where.with_name(where.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        if fd is not None:
            os.close(fd)  # releases the lock


def save_tare(tare: Tare, path: Path | None = None) -> Path:
    """Keep ``tare`` for its sensor (others kept as they were); written whole or not at all."""
    where = store_path() if path is None else path
    with _store_lock(where):
        data = _read_store(where)
        entry = tare.as_dict()
        entry.pop("age_s")
        data[tare.sensor] = entry
        _write_store(where, data)
    return where


def _write_store(where: Path, data: dict[str, Any]) -> None:
    """Write the tare file whole or not at all (a temporary file beside it, renamed over it)."""
    text = json.dumps(data, indent=2) + "\n"
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=where.parent, prefix=f".{where.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, where)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError as exc:
        raise ConfigError(f"cannot keep the tare in {where}: {exc.strerror or exc}; set FTGRASP_STATE_DIR to a "
                          "writable folder") from None


def forget_tare(profile: Profile, path: Path | None = None) -> bool:
    """Remove the tare kept for this profile's sensor; True if there was one."""
    where = store_path() if path is None else path
    if not where.exists():
        _read_store(where)  # a state "folder" that is a file says so; nothing kept, nothing to forget
        return False
    with _store_lock(where):
        data = _read_store(where)
        if data.pop(sensor_key(profile), None) is None:
            return False
        _write_store(where, data)
    return True


__all__ = ["MOVING_TRAVEL", "MOVING_TURN", "SAME_ORIENTATION", "Tare", "TareRefused", "describe_age", "forget_tare",
           "load_tare", "save_tare", "sensor_key", "store_path"]
