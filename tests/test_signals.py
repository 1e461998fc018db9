"""SIGINT and SIGTERM (and SIGHUP, the terminal closed) stop the controller safely in every phase, from start-up
to exit.

Each case runs ``ftgrasp approach`` on the kinematic cell in a child process and sends the signal to itself
from a hook at one exact phase (never after a timed sleep): while the profile is loaded, once the drivers are
open, inside a motion, between motions, at a gripper command, while the figures are drawn, and a second signal
while the first stop is being recorded. The child notes how many ticks were logged and setpoints written when
the signal went, and at exit the state of every driver. The stop must leave: exit 1 (README, "Exit codes and
signals"), exactly one stderr line naming the signal, no traceback, the fault in events.jsonl and
summary.json, no setpoint and no logged tick after the signal, every driver closed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ftgrasp import stopping
from ftgrasp.errors import Interrupted
from ftgrasp.profile import load_profile
from ftgrasp.record import read_session
from ftgrasp.session import Session
from ftgrasp.strategy.approach import approach

ROOT = Path(__file__).resolve().parent.parent

#: The child: hooks at one phase, then the command line's own entry point. What it saw goes to $FTGRASP_SEEN.
CHILD = r'''
import atexit, json, os, signal, sys
phase, sig = sys.argv[1], getattr(signal, sys.argv[2])
import ftgrasp.cli as cli
import ftgrasp.plot as plot
from ftgrasp.session import Session

seen = {"fired": 0}
sessions = []

def fire(session=None):
    if session is not None and "rows" not in seen:
        seen["rows"] = session.recorder.rows if session.recorder is not None else 0
        seen["writes"] = getattr(session.arm, "writes", 0) if session.drivers else 0
    seen["fired"] += 1
    os.kill(os.getpid(), sig)

def at_exit():
    if sessions:
        s = sessions[0]
        seen["writes_at_exit"] = getattr(s.arm, "writes", 0)
        seen["states"] = [d.state.value for d in s.drivers]
    with open(os.environ["FTGRASP_SEEN"], "w") as f:
        json.dump(seen, f)

atexit.register(at_exit)

if phase == "startup":
    load = cli._run_profile
    def hooked(*a, **k):
        fire()
        return load(*a, **k)
    cli._run_profile = hooked
elif phase == "figures":
    def drawing(folder):
        fire()
        raise AssertionError("the drawing went on after the signal")
    plot.write_figures = drawing

opened = Session.open
def hooked_open(self):
    sessions.append(self)
    out = opened(self)
    if phase == "opened":
        fire(self)
    elif phase in ("motion", "second"):
        def observe(info):
            if info.motion == "approach" and info.tick == 5:
                fire(self)
        self.observers.append(observe)
    if phase == "between":
        def between(kind, data):
            if kind == "motion end" and data.get("motion") == "hold" and not seen["fired"]:
                fire(self)
        self.listeners.append(between)
    elif phase == "gripper":
        def gripper(kind, data):
            if kind == "gripper":
                fire(self)
        self.listeners.append(gripper)
    elif phase == "second":
        def again(kind, data):
            if kind == "fault":
                fire(self)  # a second signal while the first stop is being recorded and the drivers closed
        self.listeners.append(again)
    return out
Session.open = hooked_open

cli.main(sys.argv[3:])
'''

PHASES = ("startup", "opened", "motion", "between", "gripper", "figures", "second")
# "Inside a motion" is the approach's tick 5 (CHILD): any tick before contact would do; the approach on the
# kinematic cell runs some 200 ticks (20 mm at 0.1 mm a tick) before it touches the plane (profiles/sim.yaml).


def _run_child(tmp_path: Path, phase: str, signame: str, inherit_ignored: bool = False,
               extra: tuple[str, ...] = ()) -> tuple[subprocess.CompletedProcess[str], dict[str, Any], Path]:
    """The child run, signalled with ``signame`` at ``phase``; ``inherit_ignored``: that signal is ignored in the
    disposition it inherits (a job started with ``&`` from a script for SIGINT, ``nohup`` for SIGHUP)."""
    out = tmp_path / "sessions"
    seen_path = tmp_path / "seen.json"
    env = {**os.environ, "FTGRASP_SEEN": str(seen_path),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}

    def disposition() -> None:
        # ignored: what a shell does for a job started with `&` from a script (SIGINT), or nohup (SIGHUP);
        # otherwise the default, whatever this test run inherited (a run under nohup ignores SIGHUP)
        signal.signal(getattr(signal, signame), signal.SIG_IGN if inherit_ignored else signal.SIG_DFL)

    # Twenty-second cap on a run that takes about two: a hung stop fails the test instead of the suite.
    proc = subprocess.run([sys.executable, "-c", CHILD, phase, signame, "approach", "--profile", "sim",
                           "--out", str(out), *extra],
                          capture_output=True, text=True, env=env, timeout=20,
                          preexec_fn=disposition)
    seen = json.loads(seen_path.read_text()) if seen_path.is_file() else {}
    return proc, seen, out


def _assert_one_line(proc: subprocess.CompletedProcess[str], signame: str) -> None:
    assert proc.returncode == 1, proc.stderr  # README, "Exit codes and signals": a stop by a signal exits 1
    assert "Traceback" not in proc.stderr + proc.stdout and "Aborted" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"ftgrasp: fault: stopped by {signame}"], proc.stderr


def _assert_recorded_stop(out: Path, seen: dict[str, Any], signame: str) -> None:
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    log = read_session(folder)
    assert log.summary is not None and log.summary["ok"] is False
    assert log.summary["fault"]["message"] == f"stopped by {signame}"
    assert log.summary["fault"]["evidence"]["signal"] == signame
    assert [e["message"] for e in log.events if e["kind"] == "fault"] == [f"stopped by {signame}"]
    # Nothing after the signal: no tick logged, no setpoint written (the kinematic arm counts its writes).
    assert len(log) == seen["rows"]
    assert seen["writes_at_exit"] == seen["writes"]
    assert seen["states"] and set(seen["states"]) == {"closed"}
    assert not list(folder.glob("*.tmp"))
    assert (folder / "session.mcap").is_file()  # README: every session writes one, a stop before its first tick too


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("phase", PHASES)
def test_a_signal_stops_safely_in_every_phase(tmp_path: Path, phase: str, signame: str) -> None:
    extra = ("--set", "record.figures=true") if phase == "figures" else ()
    proc, seen, out = _run_child(tmp_path, phase, signame, extra=extra)
    _assert_one_line(proc, signame)
    assert seen["fired"] == (2 if phase == "second" else 1)
    if phase == "startup":  # before the session: nothing opened, nothing recorded
        assert not out.exists() or not any(out.iterdir())
        assert "states" not in seen
        return
    if phase == "figures":  # the session had ended well; the stop is recorded after it
        (folder,) = list(out.iterdir())
        log = read_session(folder)
        assert log.summary is not None and log.summary["fault"]["message"] == f"stopped by {signame}"
        assert log.summary["ok"] is False and "figures" not in log.summary
        assert [e["kind"] for e in log.events][-1] == "fault"
        assert set(seen["states"]) == {"closed"} and not list(folder.glob("*.tmp"))
        return
    _assert_recorded_stop(out, seen, signame)
    log = read_session(next(out.iterdir()))
    if phase in ("opened", "gripper"):
        assert len(log) == 0  # the gripper command is the approach's first act; nothing ran after it
    if phase == "opened":
        assert "gripper" not in [e["kind"] for e in log.events]  # the gripper was never commanded
    if phase in ("motion", "second"):
        assert log.motion[-1] == "approach" and log.ticks[-1] == 5
    if phase == "between":
        assert set(log.motion) == {"hold"}
    close = [e for e in log.events if e["kind"] == "close"]
    assert close and set(close[-1]["drivers"].values()) == {"closed"}


def test_a_sigint_inherited_as_ignored_still_stops(tmp_path: Path) -> None:
    proc, seen, out = _run_child(tmp_path, "motion", "SIGINT", inherit_ignored=True)
    _assert_one_line(proc, "SIGINT")
    _assert_recorded_stop(out, seen, "SIGINT")


@pytest.mark.parametrize("phase", ["motion", "figures"])
def test_a_sighup_stops_as_the_others_do(tmp_path: Path, phase: str) -> None:
    """The terminal a run was started from closed (SIGHUP, whose default ends the process on the spot, the
    drivers left open and the session unrecorded): the same safe stop."""
    extra = ("--set", "record.figures=true") if phase == "figures" else ()
    proc, seen, out = _run_child(tmp_path, phase, "SIGHUP", extra=extra)
    _assert_one_line(proc, "SIGHUP")
    if phase == "motion":
        _assert_recorded_stop(out, seen, "SIGHUP")


def test_a_sighup_inherited_as_ignored_is_left_ignored(tmp_path: Path) -> None:
    """``nohup ftgrasp ...`` asks for a run that outlives its terminal: the hangup is ignored, the run ends well."""
    proc, seen, out = _run_child(tmp_path, "motion", "SIGHUP", inherit_ignored=True)
    assert proc.returncode == 0 and seen["fired"] == 1, proc.stderr
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    log = read_session(folder)
    assert log.summary is not None and log.summary["ok"] is True and log.summary.get("fault") is None


def test_a_stop_python_cannot_pass_on_is_dropped_silently_and_raised_at_the_next_safe_point() -> None:
    """A signal that lands in a garbage collector's callback or a ``__del__`` (a figure being drawn) raises there,
    where Python prints "Exception ignored" and goes on: printed nothing, and the stop is raised at `check`."""
    code = ("import os, signal, sys\n"
            "from ftgrasp import stopping\n"
            "stopping.install()\n"
            "class Dropping:\n"
            "    def __del__(self):\n"
            "        os.kill(os.getpid(), signal.SIGTERM)\n"
            "x = Dropping(); del x\n"
            "print('went on')\n"
            "try:\n"
            "    stopping.check()\n"
            "except stopping.Stopped as exc:\n"
            "    print(exc)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.split("\n")[:2] == ["went on", "stopped by SIGTERM"], (proc.stdout, proc.stderr)
    assert proc.stderr == ""


def test_a_library_session_handles_sigterm_for_its_lifetime_only(tmp_path: Path) -> None:
    """A script that uses `Session` directly gets the same stop, and its own handlers back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("Python handles signals in the main thread only; a SIGTERM here would end the worker")
    before = signal.getsignal(signal.SIGTERM)
    s = Session(load_profile("sim", ["drivers.ft.options.noise_force=0"]), "approach", out=tmp_path)
    fired: list[int] = []

    def observe(info: Any) -> None:
        if info.motion == "approach" and info.tick == 3 and not fired:
            fired.append(s.recorder.rows if s.recorder is not None else -1)
            os.kill(os.getpid(), signal.SIGTERM)

    s.observers.append(observe)
    with pytest.raises(Interrupted, match="stopped by SIGTERM"), s:
        approach(s)
    assert signal.getsignal(signal.SIGTERM) is before and stopping.requested() is None
    log = read_session(s.folder)
    assert len(log) == fired[0] and log.motion[-1] == "approach" and log.ticks[-1] == 3
    assert np.all([d.state.value == "closed" for d in s.drivers])


#: The command's own process (its console script's name), signalled while its modules are still to be imported.
IMPORTING = r'''
import os, signal, sys
sys.argv[0] = os.path.join(os.path.dirname(sys.executable), "ftgrasp")
import ftgrasp.stopping  # the first module ftgrasp.cli imports: in the command's process it installs the handlers
os.kill(os.getpid(), getattr(signal, sys.argv[1]))
import ftgrasp.cli  # the heavy part of the start-up (the units registry, pydantic, click)
ftgrasp.cli.main(sys.argv[2:])
'''


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_command_imports_its_modules(tmp_path: Path, signame: str) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", IMPORTING, signame, "approach", "--profile", "sim",
                           "--out", str(tmp_path / "sessions")],
                          capture_output=True, text=True, env=env, timeout=20)
    _assert_one_line(proc, signame)
    assert not (tmp_path / "sessions").exists()  # stopped before the command ran: nothing opened


def test_a_stop_while_a_command_prepares_is_its_fault_line_not_clicks_aborted(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A signal noted while a command loads its profile and modules, before a session opens (nothing can move):
    the one fault line and exit 1, as everywhere else — click would print "Aborted!" for a KeyboardInterrupt."""
    import signal as signals

    from click.testing import CliRunner

    from ftgrasp import cli as cli_module
    from ftgrasp import stopping

    def stopped(*args: object, **kwargs: object) -> None:
        raise stopping.Stopped(signals.SIGTERM)

    monkeypatch.setattr(cli_module, "_run_profile", stopped)
    result = CliRunner().invoke(cli_module.cli, ["approach", "--profile", "sim", "--out", str(tmp_path)])
    assert result.exit_code == 1, result.output
    assert result.stderr.strip().splitlines() == ["ftgrasp: fault: stopped by SIGTERM"]
    assert "Aborted" not in result.output


def test_a_signal_after_the_command_is_done_does_not_kill_it() -> None:
    """Once the command is done (`stopping.finishing`), a signal has nothing to stop: the interpreter's shutdown,
    which puts back the default disposition of a signal with a Python handler, must not die of it (exit -15)."""
    code = ("import os, signal, sys; sys.argv = ['ftgrasp']; from ftgrasp import stopping; stopping.install(); "
            "stopping.finishing(); os.kill(os.getpid(), signal.SIGTERM); print('done')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", (proc.returncode, proc.stderr)


def test_two_sessions_keep_the_handlers_until_the_last_one_closes(tmp_path: Path) -> None:
    """Two cells open at once in a script: closing the first put back Python's default handler while the second
    still ran, and a Ctrl-C then landed in its close's MCAP write, a traceback and the MCAP lost."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("Python handles signals in the main thread only")
    before = signal.getsignal(signal.SIGINT)
    a = Session(load_profile("sim"), "approach", out=tmp_path / "a").open()
    b = Session(load_profile("sim"), "approach", out=tmp_path / "b").open()
    a.close()
    assert stopping.installed()  # b still open: still handled
    b.close()
    assert signal.getsignal(signal.SIGINT) is before and stopping.requested() is None


def test_a_listener_that_raises_keyboardinterrupt_is_dropped_and_the_session_closes(tmp_path: Path) -> None:
    """A listener's own KeyboardInterrupt (not a Ctrl-C: that is a signal, handled by the session) left the
    drivers active, the record open and the handlers installed; it is a listener error like any other."""
    s = Session(load_profile("sim"), "approach", out=tmp_path)

    def listener(kind: str, data: dict[str, Any]) -> None:
        raise KeyboardInterrupt

    with s:
        s.listeners.append(listener)
        s.note("probe")
    assert s.listeners == [] and {d.state.value for d in s.drivers} == {"closed"}
    log = read_session(s.folder)
    assert [e["kind"] for e in log.events].count("listener error") == 1 and (s.folder / "session.mcap").is_file()
