"""SIGINT, SIGTERM and SIGHUP, from start-up to exit: a stop at a safe point, never a half-done write.

SIGINT and SIGTERM are handled whatever the process inherited — a job started with ``&`` from a script inherits
SIGINT as ignored, and a controller that cannot be stopped by it is not safe; SIGHUP (the terminal closed) unless
it was inherited as ignored, which is what ``nohup`` asks for. The handlers go in as early as can be: when the
process is the ``ftgrasp`` command (its console script, or ``python -m ftgrasp.cli``), importing this module
installs them before it imports anything but `signal` and `sys`, and `ftgrasp` imports it before anything else
(the units registry alone takes about a second). Until then the interpreter's defaults hold: a signal in the
interpreter's own start-up (its first 10-30 ms) ends the process as Python ends it, before any of ftgrasp runs. Until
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
  raises `Stopped` at once. Where Python cannot pass an exception on (a garbage collector's callback, a
  ``__del__``) it would print it as ignored and go on: that one is dropped silently instead, and the stop, still
  requested, is raised at the next `check` (the figures call it before each one).

Every later signal is only counted: the stop that is under way — closing the drivers, recording the fault —
runs to its end, and the command still prints its one line.
"""

from __future__ import annotations

import signal
import sys

# What the handler needs is defined before anything else is imported, so that the command's process handles a
# signal from its first milliseconds in ftgrasp (see the module doc).

#: The signals that stop the controller. SIGHUP only where the platform has it.
SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM,
                                       *((signal.SIGHUP,) if hasattr(signal, "SIGHUP") else ()))
#: The ones handled even when inherited as ignored (SIGHUP ignored is ``nohup``'s request, and is kept).
ALWAYS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)

_signum: int | None = None  # the first signal received, None until one arrives
_count = 0  # every signal received, the first included
_deferred = 0  # depth of the regions where the handler only sets the flag
_previous: dict[int, Any] | None = None  # the dispositions found when the handlers were installed
_startup = False  # installed while the command's modules are imported: deferred until `started`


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
    return all(signal.getsignal(s) is _handler for s in ALWAYS)


def install() -> bool:
    """Handle SIGINT and SIGTERM from now on, even when they were inherited as ignored, and SIGHUP unless it was;
    True if this call installed them (False when they already were, or off the main thread, where Python allows
    no handler)."""
    global _previous
    if installed():
        return False
    previous: dict[int, Any] = {}
    try:
        for s in SIGNALS:
            if s not in ALWAYS and signal.getsignal(s) is signal.SIG_IGN:
                continue
            previous[int(s)] = signal.signal(s, _handler)
    except ValueError:  # not the main thread: Python lets only the main thread set handlers
        for num, handler in previous.items():
            signal.signal(num, handler)
        return False
    _previous = previous
    return True


def _is_the_command() -> bool:
    """Whether this process is the ``ftgrasp`` command: its console script, or ``python -m ftgrasp.cli``."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and getattr(spec, "name", None) == "ftgrasp.cli":
        return True
    argv0 = sys.argv[0] if sys.argv else ""
    return argv0.replace("\\", "/").rsplit("/", 1)[-1] in ("ftgrasp", "ftgrasp.exe")


if _is_the_command() and install():  # the command's own process, while its modules are still being imported
    _startup = True
    _deferred += 1

import contextlib  # noqa: E402 - after the handlers, on purpose
import threading  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from types import FrameType  # noqa: E402
from typing import Any  # noqa: E402


def _unraisable(hook: Any) -> Any:
    """``sys.unraisablehook`` that drops a `Stopped` Python could not pass on (it stays requested: `check`
    raises it at the next safe point) and hands everything else to ``hook``."""

    def unraisable(info: Any) -> None:
        if isinstance(info.exc_value, Stopped):
            return
        hook(info)

    unraisable.ftgrasp_stopping = True  # type: ignore[attr-defined]
    return unraisable


if not getattr(sys.unraisablehook, "ftgrasp_stopping", False):
    sys.unraisablehook = _unraisable(sys.unraisablehook)


class Stopped(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP arrived: the run stops at the next safe point.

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


_holders = 0  # sessions open in this process that asked for the handlers (`hold`)
_held = False  # whether `hold` installed them (the command installs its own, which stay)


def hold() -> None:
    """A session opens: the handlers are in place until the last session that asked for them releases them
    (`release`); installed now unless they already are (the command's, or another session's)."""
    global _holders, _held
    if threading.current_thread() is not threading.main_thread():
        return
    _holders += 1
    if _holders == 1 and install():
        _held = True


def release() -> None:
    """A session closed: when it was the last one holding the handlers that `hold` installed, put back what was
    there (`uninstall`); two cells open at once keep them until both are closed."""
    global _holders, _held
    if threading.current_thread() is not threading.main_thread() or _holders == 0:
        return
    _holders -= 1
    if _holders == 0 and _held:
        _held = False
        uninstall()


def uninstall() -> None:
    """Put back the dispositions `install` found and forget any signal received (a library user's next
    session starts afresh)."""
    global _previous, _signum, _count
    if threading.current_thread() is not threading.main_thread():
        return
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


def finishing() -> None:
    """The command is done (its records written, its line printed): in the command's own process, ignore
    `SIGNALS` from here to the process's end. Nothing is left to stop, and the interpreter's shutdown puts back
    the default disposition of every signal that has a Python handler — one arriving then would kill the process
    (exit −2 or −15) after a clean stop, or after a clean run, with no line. Ignored dispositions it leaves alone."""
    if not _is_the_command():
        return
    for sig in SIGNALS:
        with contextlib.suppress(OSError, ValueError):
            signal.signal(sig, signal.SIG_IGN)

