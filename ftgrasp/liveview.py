"""A live terminal view of a running session (rich): the step, the contact force and torque against their
thresholds, the finger opening and the loop's lateness.

`LiveView.observe` is a `Session` observer: it runs in the control tick (every loop period, and in a simulation
many times faster than real time), so it only keeps the latest values; rich's `Live` renders them from its own
refresh thread at most ``refresh_per_second`` times a second. Use it around the session::

    view = LiveView(profile, "grasp")
    session.observers.append(view.observe)
    with view, session:
        ...

and print the command's summary after the ``with``: leaving it stops the display (its last frame stays on the
screen), so nothing printed later is overdrawn. Off a terminal (a pipe, a file, ``--json``) it does nothing.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console, RenderableType
    from rich.live import Live
    from rich.progress_bar import ProgressBar

    from ftgrasp.profile import Profile
    from ftgrasp.session import TickInfo

BAR_WIDTH = 36


class LiveView:
    """A context manager showing a session's progress on ``console`` (default: a new `rich.console.Console`).

    ``enabled``: True or False to force it; None (the default) shows it only when the console is a terminal.
    Disabled, every method is a cheap no-op and nothing is written.
    """

    def __init__(self, profile: Profile, command: str, console: Console | None = None,
                 enabled: bool | None = None, refresh_per_second: float = 8.0) -> None:
        self.profile = profile
        self.command = command
        if enabled is False:
            self.console = console
            self.enabled = False
        else:
            if console is None:
                from rich.console import Console

                console = Console()
            self.console = console
            self.enabled = console.is_terminal if enabled is None else bool(enabled)
        self.refresh_per_second = min(10.0, max(0.5, float(refresh_per_second)))
        m = profile.motions
        self.force_threshold = float(m.approach.force_threshold)
        self.torque_threshold = float(m.level.torque_threshold)
        self._live: Live | None = None
        # Latest state, written by `observe` in the control tick and read by the refresh thread.
        self._info: TickInfo | None = None
        self._motion = ""
        self._motion_t0 = 0.0
        self._worst_ms = 0.0
        self._ticks = 0

    # --- the control tick's side --------------------------------------------------------------------------
    def observe(self, info: TickInfo) -> None:
        """Keep ``info`` as the latest tick (a `Session` observer); nothing is rendered here."""
        if not self.enabled:
            return
        if info.tick == 0 or info.motion != self._motion:
            self._motion = info.motion
            self._motion_t0 = info.t
        if info.lateness_ms > self._worst_ms:
            self._worst_ms = info.lateness_ms
        self._ticks += 1
        self._info = info

    @property
    def latest(self) -> TickInfo | None:
        """The latest tick kept (None before the first, and always for a disabled view)."""
        return self._info

    # --- the display's side -------------------------------------------------------------------------------
    @property
    def showing(self) -> bool:
        """Whether the display is running (between entering the view and `stop`)."""
        return self._live is not None

    def __enter__(self) -> LiveView:
        if self.enabled and self._live is None:
            from rich.live import Live

            self._live = Live(console=self.console, refresh_per_second=self.refresh_per_second, transient=False,
                              get_renderable=self.render)
            self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop the display, leaving its last frame on the screen; safe to call twice."""
        live, self._live = self._live, None
        if live is not None:
            live.stop()

    def render(self) -> RenderableType:
        """The current frame: a table of the latest values (called by the refresh thread, or directly)."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        info = self._info
        title = Text.assemble("ftgrasp ", (self.command, "bold cyan"), f"  profile {self.profile.name}")
        grid = Table.grid(padding=(0, 1))
        grid.add_column(style="bold", no_wrap=True)
        grid.add_column(no_wrap=True)
        grid.add_column(no_wrap=True)
        view = Group(title, grid)
        if info is None:
            grid.add_row("step", Text("waiting for the first tick", style="dim"), "")
            return view
        grid.add_row("step", Text(info.motion, style="bold"), f"{max(0.0, info.t - self._motion_t0):.2f} s")
        w = info.wrench
        force = -float(w[2])  # contact pushes back along the tool's −Z
        torque = math.sqrt(float(w[3]) ** 2 + float(w[4]) ** 2 + float(w[5]) ** 2)
        grid.add_row("force", self._bar(force, self.force_threshold),
                     f"{force:.1f} / {self.force_threshold:.1f} N")
        grid.add_row("|torque|", self._bar(torque, self.torque_threshold),
                     f"{torque:.3f} / {self.torque_threshold:.3f} N·m")
        if info.opening is not None:
            grid.add_row("opening", f"{info.opening * 1e3:.1f} mm", "")
        grid.add_row("loop", f"tick {self._ticks} ({info.tick} in step)",
                     f"lateness {info.lateness_ms:.2f} ms, worst {self._worst_ms:.2f} ms")
        return view

    @staticmethod
    def _bar(value: float, threshold: float) -> ProgressBar:
        from rich.progress_bar import ProgressBar

        total = threshold if threshold > 0 else 1.0
        done = min(max(value, 0.0), total) if math.isfinite(value) else 0.0
        # Full (the threshold reached) it turns yellow.
        return ProgressBar(total=total, completed=done, width=BAR_WIDTH, finished_style="bold yellow")
