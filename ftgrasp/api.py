"""The Python API: script a custom sequence on a cell, with what the command line does around each step.

    from ftgrasp.api import open_cell

    with open_cell("twin", ["drivers.ft.options.scene.error.dx=2 mm"], out="sessions") as cell:
        steps = cell.approach()          # opens the fingers first, as `ftgrasp approach` does
        if cell.ok(steps):
            cell.move(dz=-0.010)         # 10 mm back up the tool's Z, guarded
    print(cell.summary["ok"], cell.folder)
    log = cell.record()                  # ticks.csv and events.jsonl read back (`ftgrasp.record.SessionLog`)

`open_cell` loads the profile (a shipped name or a YAML file, with ``--set``-style overrides), opens a
`ftgrasp.session.Session` (drivers configured and activated, the record started) and returns a `Cell`. Its
methods run the strategy's steps as the commands do and return the `StepResult` of each step taken:

==================  ===================================================================================
``approach()``      open the fingers (if there is a gripper), bias, approach until contact, relieve
``level()``         open the fingers, then approach, identify the contact point, level (``ftgrasp level``)
``grasp()``         the whole grasp (``ftgrasp grasp``: it opens the fingers itself)
``release()``       open, back off, depart (``ftgrasp release``)
``tare()``          take a tare at rest and keep it (``ftgrasp tare``)
``move(...)``       a guarded move by a relative step, ``move_to(name)`` to a profile pose (``ftgrasp move``)
``run(motion)``     one motion of `ftgrasp.control` through the loop: its `ftgrasp.control.base.Finished`
==================  ===================================================================================

Faults raise as they do in a session (`ftgrasp.errors.SafetyFault` and its kinds: the motion stopped, the drivers
closed, the fault recorded); leaving the ``with`` block closes the cell and writes ``summary.json`` and the MCAP.
``cell.summary`` is then the same summary the command line writes (with the cell's truth on a simulated cell),
and ``cell.record()`` reads the record back. ``cell.session`` is the session itself, for what this does not wrap.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from ftgrasp.control.base import Finished, Motion
from ftgrasp.errors import ConfigError, FtgraspError, SafetyFault
from ftgrasp.profile import Profile, load_profile
from ftgrasp.record import SessionLog, read_session, write_json
from ftgrasp.report import Report
from ftgrasp.session import Session
from ftgrasp.strategy.approach import StepResult

__all__ = ["Cell", "StepResult", "open_cell"]


class Cell:
    """An open cell: a session and its report (see the module doc). Make one with `open_cell`."""

    def __init__(self, profile: Profile, command: str = "script", out: str | Path | None = None,
                 gui: bool = False) -> None:
        self.profile = profile
        self.session = Session(profile, command, out=out, gui=gui)
        self.report = Report(self.session)
        self.steps: list[StepResult] = []
        self.summary: dict[str, Any] = {}
        self._goal: str | None = None
        self._opened = False
        self._closed = False

    # --- lifetime -----------------------------------------------------------------------------------------
    def __enter__(self) -> Cell:
        if self._closed:
            raise ConfigError("this cell is closed; open a new one with open_cell(...)")
        if self._opened:
            raise ConfigError("this cell is open already")
        self._opened = True
        self.session.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self._opened or self._closed:
            return
        try:
            if exc is None:
                with contextlib.suppress(Exception):  # the truth, while the drivers are open
                    self.report.measure()
            try:
                self.session.__exit__(exc_type, exc, tb)
            except SafetyFault as fault:
                # The script's own error (not ftgrasp's): recorded as the session's fault, the drivers closed,
                # and it goes on as itself, not as a fault of the control tick.
                if exc is None or isinstance(exc, FtgraspError) or fault.__cause__ is not exc:
                    raise
        finally:
            self._finish()

    def close(self) -> None:
        """Close the cell (as leaving the ``with`` block does); safe twice, and nothing to do if never opened."""
        if self._opened and not self._closed:
            self.__exit__(None, None, None)
        self._closed = True

    def _require_open(self) -> None:
        if not self._opened:
            raise ConfigError("open the cell first: `with open_cell(...) as cell:`")
        if self._closed:
            raise ConfigError("this cell is closed; open a new one with open_cell(...)")

    def _finish(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.summary, _ = self.report.finish(self.steps or list(self.session.steps), self._goal)
        if self.session.folder is not None:
            with contextlib.suppress(Exception):  # the session's own summary is there already
                write_json(self.session.folder / "summary.json", self.summary)

    @property
    def folder(self) -> Path | None:
        """The session's record folder."""
        return self.session.folder

    def record(self) -> SessionLog:
        """The session's record read back (ticks, events, summary, profile)."""
        if self.session.folder is None:
            raise ConfigError("the cell has no record yet: open it first")
        return read_session(self.session.folder)

    @staticmethod
    def ok(steps: Sequence[StepResult]) -> bool:
        """Whether every step of ``steps`` ended ok."""
        return bool(steps) and all(s.ok for s in steps)

    def _took(self, steps: list[StepResult], goal: str | None) -> list[StepResult]:
        self.steps.extend(steps)
        self._goal = goal
        return steps

    # --- the steps ----------------------------------------------------------------------------------------
    def approach(self) -> list[StepResult]:
        """Open the fingers (if there is a gripper), bias, approach until contact, relieve."""
        self._require_open()
        from ftgrasp.strategy.approach import approach
        from ftgrasp.strategy.grasp import after_opening

        return self._took(after_opening(self.session, approach), None)

    def level(self) -> list[StepResult]:
        """Open the fingers, approach, identify the contact point, relieve and level."""
        self._require_open()
        from ftgrasp.strategy.grasp import after_opening
        from ftgrasp.strategy.level import level

        return self._took(after_opening(self.session, level), "level")

    def grasp(self) -> list[StepResult]:
        """The whole grasp, from the approach point to the verified seat."""
        self._require_open()
        from ftgrasp.strategy.grasp import grasp

        return self._took(grasp(self.session), "verify")

    def release(self) -> list[StepResult]:
        """Open the fingers, back off along −Z of the tool, depart to the approach point."""
        self._require_open()
        from ftgrasp.strategy.grasp import release

        return self._took(release(self.session), "depart")

    def tare(self) -> list[StepResult]:
        """Take a tare at rest and keep it for this sensor (`ftgrasp.tare`)."""
        self._require_open()
        from ftgrasp.strategy.tare import tare_step

        return self._took([tare_step(self.session)], "tare")

    def move(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, rx: float = 0.0, ry: float = 0.0,
             rz: float = 0.0) -> list[StepResult]:
        """A guarded move by a step in the tool frame now (m; rad, a rotation vector)."""
        self._require_open()
        from ftgrasp.strategy.move import move, relative_target

        return self._took(move(self.session, relative_target(self.session, (dx, dy, dz, rx, ry, rz))), "move")

    def move_to(self, name: str) -> list[StepResult]:
        """A guarded move to the profile's pose ``name`` (``poses.NAME``)."""
        self._require_open()
        from ftgrasp.strategy.move import move, named_pose

        return self._took(move(self.session, named_pose(self.session, name)), "move")

    def run(self, motion: Motion) -> Finished:
        """Run one motion through the loop to its end."""
        self._require_open()
        return self.session.run(motion)


def open_cell(profile: str | Path | Profile = "twin", overrides: Sequence[str] = (), out: str | Path | None = None,
              gui: bool = False, command: str = "script") -> Cell:
    """A `Cell` for ``profile`` (a shipped name, a YAML file or a loaded `Profile`; ``overrides`` as ``--set``),
    recording into ``out`` (default the profile's ``record.out``). Use it in a ``with`` block: it opens there."""
    loaded = profile if isinstance(profile, Profile) else load_profile(profile, list(overrides))
    if isinstance(profile, Profile) and overrides:
        raise ValueError("overrides go with a profile's name or file, not with a loaded Profile")
    return Cell(loaded, command, out=out, gui=gui)
