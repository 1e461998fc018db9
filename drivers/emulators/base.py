"""What every emulator does the same way: run the device in a background thread, start and stop it (also
with ``with``), record what killed the thread, sit on a pty, and serve from the command line until stopped.

A subclass implements `ThreadedEmulator._run` (the device's loop, until ``self._stop`` is set) and, where the
device has them, `ThreadedEmulator._open` (a bus to open before the thread starts; raise `DriverError` when it
will not) and `ThreadedEmulator._close` (what to release after the thread has stopped).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import threading
import time
import tty
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any, ClassVar, NoReturn, Self

from ftgrasp.errors import DriverError


class EmulatorContext:
    """``with emulator:`` starts it and stops it on the way out, whatever happened."""

    def start(self) -> Self:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


class ThreadedEmulator(EmulatorContext):
    """A device played in a daemon thread. ``error`` is the exception that ended the thread (None while it
    runs, or when it ended normally), for `serve_until_stopped` and tests: the thread must not die silently."""

    record_errors: ClassVar[bool] = True
    """False: an exception ends the thread unrecorded (Python prints it), as it did for this emulator before."""

    def __init__(self) -> None:
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Self:
        """Open the device (`_open`) and run it in a background thread; a second call does nothing."""
        if self._thread is not None:
            return self
        self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._main, name=self._thread_name(), daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (waiting up to 2 s) and release the device (`_close`); safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()

    def _main(self) -> None:
        if not self.record_errors:
            self._run()
            return
        try:
            self._run()
        except BaseException as exc:  # recorded for run_cli and tests; the thread must not die silently
            self.error = exc

    # --- for subclasses ------------------------------------------------------------------------------
    def _thread_name(self) -> str:
        return type(self).__name__

    def _open(self) -> None:
        """Called by `start` before the thread starts."""

    def _close(self) -> None:
        """Called by `stop` after the thread stopped (also when it never started)."""

    def _run(self) -> None:
        raise NotImplementedError


class PtyEmulator(ThreadedEmulator):
    """A `ThreadedEmulator` on a pseudo-terminal in raw mode: the driver opens `port` as it would a serial
    device, the emulator reads and writes ``self._master`` (non-blocking). `stop` closes the pty."""

    def __init__(self) -> None:
        super().__init__()
        self._master, self._slave = os.openpty()
        for fd in (self._master, self._slave):
            tty.setraw(fd)
        os.set_blocking(self._master, False)  # a port nobody reads fills up; frames are then dropped, not queued
        self._port = os.ttyname(self._slave)

    @property
    def port(self) -> str:
        """The pty slave's path (e.g. ``/dev/pts/7``): give it to the driver as its ``port``."""
        return self._port

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1


class OptionError(ValueError):
    """An emulator's option it cannot take (`Parser`): ``ftgrasp emulate`` shows it as its one-line error."""


class Parser(argparse.ArgumentParser):
    """An emulator's command line. A bad option is an `OptionError` when ``main`` was given its arguments
    (``ftgrasp emulate`` gives them, and prints one line); run as ``python -m`` it is one line (what was wrong,
    and where the help is) and exit 2, not argparse's usage block."""

    def parse_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        self._direct = args is None
        return super().parse_args(args, namespace)

    def error(self, message: str) -> NoReturn:
        if getattr(self, "_direct", True):
            self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")
        raise OptionError(message)


def finite(text: str) -> float:
    """An argparse ``type``: a finite number (``nan`` and ``inf`` are refused with what was given)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive(text: str) -> float:
    """An argparse ``type``: a finite number above 0 (a rate, a stiffness, a limit, a part's width)."""
    value = finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not above 0")
    return value


def non_negative(text: str) -> float:
    """An argparse ``type``: a finite number of at least 0 (a duration, a fraction)."""
    value = finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is below 0")
    return value


def profile_line(role: str, driver: str, options: str) -> str:
    """The profile snippet that points ``role`` at an emulator: ``  drivers: {ft: {driver: D, options: {..}}}``."""
    return f"  drivers: {{{role}: {{driver: {driver}, options: {{{options}}}}}}}"


def point_profile(echo: Callable[[str], None], role: str, driver: str, options: str) -> None:
    """Print how to point a profile at an emulator (`profile_line`), and how to stop it."""
    echo("point a profile at it with:")
    echo(profile_line(role, driver, options))
    echo("Ctrl-C to stop")


def serve_until_stopped(emulator: ThreadedEmulator, *, stop: threading.Event | None = None,
                        duration_s: float | None = None, label: str | None = None, poll_s: float = 0.2) -> None:
    """Block until Ctrl-C, ``stop`` is set or ``duration_s`` has passed (None: no limit), looking every
    ``poll_s`` seconds.

    With ``label``, a failed emulator thread ends the wait with `DriverError` ``"<label> stopped: <error>"``
    (caused by the error); without it, the thread's error is not looked at.
    """
    stop = stop if stop is not None else threading.Event()
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.wait(poll_s if end is None else max(0.0, min(poll_s, end - time.monotonic()))):
            if label is not None and emulator.error is not None:
                raise DriverError(f"{label} stopped: {emulator.error}") from emulator.error
            if end is not None and time.monotonic() >= end:
                break
    except KeyboardInterrupt:
        pass
