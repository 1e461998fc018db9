"""``ftgrasp monitor``: a live wrench display of the profile's F/T sensor, biased on a key press.

Nothing moves: only the F/T driver is opened. It starts tared with the tare kept for the sensor (``ftgrasp tare``,
`ftgrasp.tare`), its age shown, or raw when none is kept. Keys (on a terminal): ``b`` biases at the current reading
(for this display only: a kept tare needs the arm at rest, which ``ftgrasp tare`` checks), ``t`` goes back to the
kept tare, ``u`` removes the bias, ``q`` quits; Ctrl-C quits too. A simulated cell is advanced in real time.

One row per axis of the sensor's frame: the reading, a centred bar (negative to the left), the reading as a
share of the axis's threshold and which threshold that is (`axis_limits`). Each half bar runs from zero to the
threshold, marked ``┃``; a reading beyond it runs on past the mark in red (``▶`` more than a quarter beyond), and
a reading at the axis's ceiling, where a motion would fault, is flagged. The thresholds are the approach's: the
axis the approach moves along (``motions.approach.direction``, taken into the sensor's frame) against its contact
threshold ``motions.approach.force_threshold``, the two across it against ``motions.approach.max_lateral_force``,
where the approach fails on a side force; the torques against ``motions.level.torque_threshold`` (the level turn
stops each of X and Y there; Z shares its scale). The ceilings are ``limits.max_force`` and ``limits.max_torque``.

Below the table: the sensor's own sample rate — new samples per second from the samples' sequence numbers and
stamps over the last `RATE_WINDOW` seconds, ``(seq_n − seq_0) / (stamp_n − stamp_0)``, whatever the display's
rate (a sensor that only answers polls makes one sample a read: its rate is the reads') — and, apart, the
display's redraw rate. A sensor whose sequence has not moved for `STALL_AFTER` s is shown as stalled.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from rich import box
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from ftgrasp import registry, spatial
from ftgrasp.hal import ForceTorqueSensor, WrenchSample
from ftgrasp.liveview import share, signed_bar
from ftgrasp.profile import Profile
from ftgrasp.tare import Tare, describe_age, load_tare

AXES = (("Fx", "N"), ("Fy", "N"), ("Fz", "N"), ("Tx", "N·m"), ("Ty", "N·m"), ("Tz", "N·m"))
#: Cells of each half bar from zero to the threshold, and beyond its mark.
BAR_CELLS = 12
OVER_CELLS = 3
#: Seconds of the sensor's own stamps the sample rate is measured over.
RATE_WINDOW = 2.0
#: Seconds (the monitor's clock) without a new sample before the sensor is shown as stalled.
STALL_AFTER = 0.5
#: Redraws a second.
REFRESH_HZ = 16.0


@contextlib.contextmanager
def _keys() -> Iterator[Any]:
    """Yield a function returning the pressed key or None, without blocking (cbreak mode on a terminal)."""
    if not sys.stdin.isatty():
        yield lambda: None
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)

    def poll() -> str | None:
        ready, _, _ = select.select([fd], [], [], 0)
        return os.read(fd, 1).decode(errors="ignore") if ready else None

    try:
        yield poll
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


@dataclass(frozen=True)
class AxisLimit:
    """An axis's bar: its ``threshold`` (the profile value ``key``, ``what`` happens there) and its ``ceiling``
    (``ceiling_key``)."""

    threshold: float
    what: str
    key: str
    ceiling: float
    ceiling_key: str


def axis_limits(profile: Profile) -> tuple[AxisLimit, ...]:
    """The six axes' thresholds and ceilings (see the module doc), Fx … Tz in the sensor's frame."""
    m, lim, tool = profile.motions, profile.limits, profile.tool
    # the approach direction is the tool's; the sensor's axes turn from it by flange_to_sensor⁻¹ · flange_to_tool
    R = spatial.rpy(*tool.flange_to_sensor.rpy).T @ spatial.rpy(*tool.flange_to_tool.rpy)
    along = int(np.argmax(np.abs(R @ np.asarray(m.approach.direction, dtype=float))))
    forces = tuple(
        AxisLimit(m.approach.force_threshold, "contact", "motions.approach.force_threshold", lim.max_force,
                  "limits.max_force") if i == along else
        AxisLimit(m.approach.max_lateral_force, "side", "motions.approach.max_lateral_force", lim.max_force,
                  "limits.max_force") for i in range(3))
    torques = tuple(AxisLimit(m.level.torque_threshold, "level" if i < 2 else "scale",
                              "motions.level.torque_threshold", lim.max_torque, "limits.max_torque")
                    for i in range(3))
    return forces + torques


class SampleRate:
    """The sensor's own sample rate: new samples per second from the samples' sequence numbers and stamps over
    the last ``window`` seconds of stamps (see the module doc). A sequence or stamp that goes back (the sensor
    restarted) starts the measurement again."""

    def __init__(self, window: float = RATE_WINDOW) -> None:
        self.window = float(window)
        self._seen: deque[tuple[int, float]] = deque()
        self.first: int | None = None  # the first sequence number seen, and the newest
        self.last: int | None = None

    def add(self, sample: WrenchSample) -> bool:
        """Note ``sample``; True when it is a new one (its sequence number moved)."""
        seq, stamp = int(sample.seq), float(sample.stamp)
        if self._seen:
            last_seq, last_stamp = self._seen[-1]
            if seq == last_seq:
                return False
            if seq < last_seq or stamp < last_stamp:
                self._seen.clear()
                self.first = None
        self._seen.append((seq, stamp))
        while len(self._seen) > 2 and stamp - self._seen[1][1] >= self.window:
            self._seen.popleft()
        if self.first is None:
            self.first = seq
        self.last = seq
        return True

    @property
    def hz(self) -> float | None:
        """New samples per second, None before two samples with distinct stamps."""
        if len(self._seen) < 2:
            return None
        (s0, t0), (s1, t1) = self._seen[0], self._seen[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else None

    @property
    def samples(self) -> int:
        """New samples the sensor made since the first one seen (by its sequence numbers)."""
        return 0 if self.first is None or self.last is None else self.last - self.first + 1


def _row(value: float, unit: str, limit: AxisLimit) -> tuple[Text, Text, Text, Text]:
    ratio = share(value, limit.threshold)
    at_ceiling = math.isfinite(value) and abs(value) >= limit.ceiling
    style = "bold red reverse" if at_ceiling else "bold red" if ratio > 1.0 else ""
    what = Text(f"{limit.threshold:.3g} {unit} {limit.what}", style="dim")
    if at_ceiling:
        what = Text(f"{limit.ceiling:.3g} {unit} ceiling", style="bold red reverse")
    return (Text(f"{value:+.3f} {unit}", style=style), signed_bar(value, limit.threshold, BAR_CELLS, OVER_CELLS),
            Text(f"{ratio * 100:4.0f} %" if math.isfinite(ratio) else "   - %", style=style), what)


def view(w: np.ndarray, biased: bool | str, limits: tuple[AxisLimit, ...], rate: float | None, seq: int,
         redraw: float | None, stalled: float | None = None, saturated: int = 0) -> Group:
    """One frame: the wrench ``w`` against ``limits``, the sensor's sample ``rate`` (Hz) and newest ``seq``,
    the display's ``redraw`` rate (Hz), ``stalled``: seconds without a new sample, when stalled, and
    ``saturated``: how many of the samples read in a row the sensor has flagged as saturated (0: the newest is
    not). ``biased`` names the bias in use (e.g. "tared 5.0 min ago"); True is "biased", False "raw"."""
    how = biased if isinstance(biased, str) else "biased" if biased else "raw"
    table = Table(title=f"wrist wrench ({how})", expand=False, box=box.SIMPLE_HEAD,
                  pad_edge=False, show_edge=False, collapse_padding=True)
    table.add_column("axis", no_wrap=True, min_width=2)
    table.add_column("value", justify="right", no_wrap=True, min_width=11)
    table.add_column("", no_wrap=True, min_width=2 * (BAR_CELLS + OVER_CELLS + 2) + 1)
    table.add_column("share", justify="right", no_wrap=True, min_width=6)
    table.add_column("of", no_wrap=True, min_width=15)
    for i, (name, unit) in enumerate(AXES):
        table.add_row(name, *_row(float(w[i]), unit, limits[i]))
    f = float(np.linalg.norm(w[:3]))
    sensor = (f"sensor: no new sample for {stalled:.1f} s" if stalled is not None else
              f"sensor {rate:5.1f} Hz" if rate is not None else "sensor   - Hz")
    shown = f"redraw {redraw:4.1f} Hz" if redraw is not None else "redraw  - Hz"
    status = Text(f"|F| = {f:7.2f} N   {sensor} (seq {seq})   {shown}")
    parts: list[Any] = [table, status]
    if saturated:
        # What the sensor flags it cannot measure: every motion and `check` refuse such a sample (ftgrasp.watchdog).
        parts.append(Text(f"SATURATED: the sensor flags a gauge at its limit ({saturated} reading"
                          f"{'s' if saturated != 1 else ''} in a row); these values are not the load",
                          style="bold red reverse"))
    parts.append(Text("keys: b bias here, t kept tare, u unbias, q quit", style="dim"))
    return Group(*parts)


def watch(ft: Any, limits: tuple[AxisLimit, ...], live: Any, *, seconds: float | None = None,
          refresh_hz: float = REFRESH_HZ, key: Callable[[], str | None] = lambda: None, simulation: Any = None,
          clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
          tare: Tare | None = None) -> dict[str, Any]:
    """The display's loop: read ``ft`` (anything with ``read() -> WrenchSample``), redraw on ``live`` (its
    ``update(renderable, refresh=True)``) ``refresh_hz`` times a second by ``clock`` until ``q`` from ``key``,
    Ctrl-C or ``seconds``, advancing a ``simulation`` by the time that passed. Returns the last reading, the
    sensor's samples and rate, the redraw rate and how many of the readings the sensor flagged saturated."""
    period = 1.0 / max(0.5, float(refresh_hz))
    bias = np.zeros(6) if tare is None else np.asarray(tare.bias, dtype=float).copy()
    how = "raw" if tare is None else f"tared {describe_age(tare.age())} ago"
    w = np.zeros(6)
    rate = SampleRate()
    redraws: deque[float] = deque(maxlen=max(2, round(RATE_WINDOW / period) + 1))
    start = last = clock()
    new_at = start
    due = start
    saturated_run = saturated_reads = 0
    try:
        while seconds is None or clock() - start < seconds:
            now = clock()
            if simulation is not None:
                simulation.advance(now - last)
            last = now
            sample = ft.read()
            if rate.add(sample):
                new_at = now
            saturated_run = saturated_run + 1 if sample.saturated else 0
            saturated_reads += bool(sample.saturated)
            w = sample.wrench - bias
            k = key()
            if k == "b":
                bias, how = sample.wrench.copy(), "biased here"
            elif k == "t" and tare is not None:
                bias, how = np.asarray(tare.bias, dtype=float).copy(), f"tared {describe_age(tare.age())} ago"
            elif k == "u":
                bias, how = np.zeros(6), "raw"
            elif k == "q":
                break
            redraws.append(now)
            shown = (len(redraws) - 1) / (redraws[-1] - redraws[0]) if redraws[-1] > redraws[0] else None
            stalled = now - new_at if now - new_at >= STALL_AFTER else None
            live.update(view(w, how, limits, rate.hz, sample.seq, shown, stalled, saturated_run), refresh=True)
            due += period
            pause = due - clock()
            if pause > 0:
                sleep(pause)
            else:
                due = clock()  # late: the next redraw a period from now, no burst to catch up
    except KeyboardInterrupt:
        pass
    redraw = (len(redraws) - 1) / (redraws[-1] - redraws[0]) if len(redraws) > 1 and redraws[-1] > redraws[0] \
        else None
    return {"wrench": w.tolist(), "samples": rate.samples, "rate_hz": rate.hz, "redraw_hz": redraw,
            "seconds": round(clock() - start, 3), "bias": how, "saturated_reads": saturated_reads}


def monitor(profile: Profile, console: Console, seconds: float | None = None,
            refresh_hz: float = REFRESH_HZ) -> dict[str, Any]:
    """Run the display until ``q``, Ctrl-C or ``seconds``; returns the last reading and statistics (`watch`)."""
    cell = registry.build_cell(profile, roles=("ft",))
    ft = cell.drivers["ft"]
    assert isinstance(ft, ForceTorqueSensor)
    with ft, _keys() as key:
        ft.activate()
        with Live(console=console, auto_refresh=False, transient=False) as live:
            last = watch(ft, axis_limits(profile), live, seconds=seconds, refresh_hz=refresh_hz, key=key,
                         simulation=cell.context.simulation, tare=load_tare(profile))
    if not console.is_terminal:
        console.line()  # off a terminal the display's one frame ends without a line break
    return last
