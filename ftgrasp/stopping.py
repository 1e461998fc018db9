"""SIGINT and SIGTERM, from start-up to exit: a stop at a safe point, never a half-done write.

The handlers go in whatever the process inherited — a job started with ``&`` from a script inherits SIGINT as
ignored, and a controller that cannot be stopped by it is not safe — and as early as can be: when the process is
the ``ftgrasp`` command (its console script, or ``python -m ftgrasp.cli``), importing this module installs them,
and `ftgrasp.cli` imports it before its heavy modules (the units registry alone takes about a second). Until
`ftgrasp.cli.main` calls `started`, a signal only sets the flag — an exception raised inside an import would end
in a traceback — and `started` then stops the command with its one line. `ftgrasp.cli.main` installs them in
any other process that runs it, and a `Session` installs them itself for its lifetime when nobody has (a
library user's script), and puts back what was there when it closes. Importing this module anywhere else
changes nothing.

The first signal is remembered; what happens next depends on where the process is:

- inside a `deferred` region (an open session: drivers open, motions running, the stop being recorded) the
  handler only sets the flag, and the session looks at it at its safe points — every tick before the setpoint
  is written, before every gripper command, between motions — and raises `Stopped` there, so a signal never
  lands in the middle of a driver's write or a record's line;
- anywhere else (start-up, the profile being loaded, the figures being drawn) nothing can move, and the handler
  raises `Stopped` at once.

Every later signal is only counted: the stop that is under way — closing the drivers, recording the fault —
runs to its end, and the command still prints its one line.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType
from typing import Any

#: The signals that stop the controller.
SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)

_lock = threading.Lock()
_signum: int | None = None  # the first signal received, None until one arrives
_count = 0  # every signal received, the first included
_deferred = 0  # depth of the regions where the handler only sets the flag
_previous: dict[int, Any] | None = None  # the dispositions found when the handlers were installed
_startup = False  # installed while the command's modules are imported: deferred until `started`


class Stopped(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: the run stops at the next safe point.

    A KeyboardInterrupt, so that no ``except Exception`` on the way out — a driver's, a figure's — swallows the
    stop, and so that code written for Ctrl-C (the monitor's and the emulators' clean exit) ends the same way on
    SIGTERM. The controller's commands catch it themselves, before click would print ``Aborted!``."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"stopped by {signal_name(signum)}")

    @property
    def name(self) -> str:
        return signal_name(self.signum)


def signal_name(signum: int) -> str:
    """``SIGINT``, ``SIGTERM``, ... (the number when the platform has no name for it)."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _handler(signum: int, frame: FrameType | None) -> None:
    global _signum, _count
    _count += 1
    if _signum is not None:
        return  # a stop is under way: counted, and it runs to its end
    _signum = signum
    if _deferred == 0:
        raise Stopped(signum)


def installed() -> bool:
    """Whether the handlers of this module are the process's handlers for SIGINT and SIGTERM now."""
    return all(signal.getsignal(s) is _handler for s in SIGNALS)


def install() -> bool:
    """Handle SIGINT and SIGTERM from now on, even when they were inherited as ignored; True if this call
    installed them (False when they already were, or off the main thread, where Python allows no handler)."""
    global _previous
    if threading.current_thread() is not threading.main_thread() or installed():
        return False
    previous = {int(s): signal.signal(s, _handler) for s in SIGNALS}
    with _lock:
        _previous = previous
    return True


def uninstall() -> None:
    """Put back the dispositions `install` found and forget any signal received (a library user's next
    session starts afresh)."""
    global _previous, _signum, _count
    if threading.current_thread() is not threading.main_thread():
        return
    with _lock:
        previous, _previous = _previous, None
    if previous is not None:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
    _signum, _count = None, 0


def started() -> None:
    """The command line's `main` has begun: a signal received while it was imported stops it now (`Stopped`),
    and from here on the handlers raise outside `deferred` regions."""
    global _startup, _deferred
    if _startup:
        _startup = False
        _deferred -= 1
    check()


def _is_the_command() -> bool:
    """Whether this process is the ``ftgrasp`` command: its console script, or ``python -m ftgrasp.cli``."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and getattr(spec, "name", None) == "ftgrasp.cli":
        return True
    argv0 = sys.argv[0] if sys.argv else ""
    return argv0.replace("\\", "/").rsplit("/", 1)[-1] in ("ftgrasp", "ftgrasp.exe")


def requested() -> int | None:
    """The first signal received (its number), or None."""
    return _signum


def count() -> int:
    """How many signals were received, the first included."""
    return _count


def check() -> None:
    """A safe point: raise `Stopped` if a signal has arrived."""
    if _signum is not None:
        raise Stopped(_signum)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """While inside, a first signal only sets the flag; the code inside calls `check` at its safe points."""
    global _deferred
    _deferred += 1
    try:
        yield
    finally:
        _deferred -= 1


if _is_the_command() and install():  # the command's own process, while its modules are still being imported
    _startup = True
    _deferred += 1


def finishing() -> None:
    """The command is done (its records written, its line printed): in the command's own process, ignore SIGINT
    and SIGTERM from here to the process's end. Nothing is left to stop, and the interpreter's shutdown puts back
    the default disposition of every signal that has a Python handler — one arriving then would kill the process
    (exit −2 or −15) after a clean stop, or after a clean run, with no line. Ignored dispositions it leaves alone."""
    if not _is_the_command():
        return
    for sig in SIGNALS:
        with contextlib.suppress(OSError, ValueError):
            signal.signal(sig, signal.SIG_IGN)

