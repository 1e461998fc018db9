"""``ftgrasp monitor``: a live wrench display of the profile's F/T sensor, biased on a key press.

Nothing moves: only the F/T driver is opened. Keys (on a terminal): ``b`` biases at the current reading, ``u``
removes the bias, ``q`` quits; Ctrl-C quits too. A simulated cell is advanced in real time.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from ftgrasp import registry
from ftgrasp.hal import ForceTorqueSensor
from ftgrasp.profile import Profile

AXES = (("Fx", "N"), ("Fy", "N"), ("Fz", "N"), ("Tx", "N·m"), ("Ty", "N·m"), ("Tz", "N·m"))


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


def _view(w: np.ndarray, bias_on: bool, rate: float, seq: int, ceiling: float) -> Group:
    table = Table(title="wrist wrench" + (" (biased)" if bias_on else " (raw)"), expand=False)
    table.add_column("axis")
    table.add_column("value", justify="right")
    table.add_column("", min_width=32)
    for i, (name, unit) in enumerate(AXES):
        scale = ceiling if i < 3 else ceiling / 10.0
        n = int(min(16, abs(w[i]) / scale * 16)) if scale > 0 else 0
        bar = ("█" * n).rjust(16) + "│" if w[i] < 0 else " " * 16 + "│" + "█" * n
        table.add_row(name, f"{w[i]:+9.3f} {unit}", bar)
    f = float(np.linalg.norm(w[:3]))
    status = Text(f"|F| = {f:7.2f} N   rate {rate:6.1f} Hz   seq {seq}   keys: b bias, u unbias, q quit")
    return Group(table, status)


def monitor(profile: Profile, console: Console, seconds: float | None = None,
            refresh_hz: float = 10.0) -> dict[str, Any]:
    """Run the display until ``q``, Ctrl-C or ``seconds``; returns the last reading and statistics."""
    cell = registry.build_cell(profile, roles=("ft",))
    context = cell.context
    ft = cell.drivers["ft"]
    assert isinstance(ft, ForceTorqueSensor)
    bias = np.zeros(6)
    w = np.zeros(6)
    seqs = 0
    last_seq = -1
    start = last = time.monotonic()
    with ft, _keys() as key:
        ft.activate()
        sim = context.simulation
        with Live(console=console, refresh_per_second=refresh_hz, transient=False) as live:
            try:
                while seconds is None or time.monotonic() - start < seconds:
                    now = time.monotonic()
                    if sim is not None:
                        sim.advance(now - last)
                    last = now
                    sample = ft.read()
                    if sample.seq != last_seq:
                        seqs += 1
                        last_seq = sample.seq
                    w = sample.wrench - bias
                    k = key()
                    if k == "b":
                        bias = sample.wrench.copy()
                    elif k == "u":
                        bias = np.zeros(6)
                    elif k == "q":
                        break
                    rate = seqs / max(1e-9, now - start)
                    live.update(_view(w, bool(np.any(bias)), rate, sample.seq, profile.limits.max_force))
                    time.sleep(1.0 / max(refresh_hz * 2, 1.0))
            except KeyboardInterrupt:
                pass
    return {"wrench": w.tolist(), "samples": seqs, "seconds": round(time.monotonic() - start, 3)}
