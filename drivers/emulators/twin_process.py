"""`TwinPhysics` in a process of its own, for the twin-backed cell (`drivers.emulators.twin_cell.TwinCell`).

PyBullet keeps Python's global interpreter lock for the whole of a physics step. In one process with the bus
threads (six CiA 402 drives, the CiA 401 node, the ATI sensor, python-can's receive threads) the physics thread
gets the lock about 60 % of the time while the jaws clamp the lug, where a step costs 0.6-1.1 ms of CPU: a 1 kHz
world falls behind the wall clock although a core stands idle. Here the world steps in a child process, on a
core of its own, and the emulators exchange the same numbers with it as before:

- what the world measures (the joints, the sensor model's wrench, the gripper model's state) and the clock it
  keeps (the wall-clock time it counts from, the world step it was then) are published after every step into
  shared memory under a process-shared lock;
- commands (joint targets, the valve, the supply) are stamped here with the world step due now, by that clock,
  and sent down a pipe; the child queues them for that step (`TwinPhysics.post_at`), so a command waits for the
  physics time it was meant for, as in one process;
- the truth (for the bench, never the controller) is asked for over the same pipe.

The child ignores SIGINT (Ctrl-C in a terminal reaches the whole process group: the parent stops it), and stops
when the pipe closes, so it never outlives the emulator that started it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import signal
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from drivers.twin.physics import TIME_STEP
from ftgrasp.hal import GripperCommand

Array = NDArray[np.float64]

# The shared state: joints (6), wrench (6), the gripper (opening, open switch, closed switch, supply, valve, speed),
# the clock (t0, or NaN before the start; base step), the world's steps and its count of arm commands.
_JOINTS, _WRENCH, _GRIPPER, _CLOCK, _STEPS = slice(0, 6), slice(6, 12), slice(12, 18), slice(18, 20), 20
_SIZE = 22
_VALVES = {1.0: GripperCommand.OPEN, -1.0: GripperCommand.CLOSE}
START_TIMEOUT_S = 120.0  # building the world: imports, the URDF, a second of settling (2-5 s here)
REPLY_TIMEOUT_S = 20.0  # the truth, or the close


class PhysicsProcessError(RuntimeError):
    """The physics process failed or stopped answering."""


def _gripper_row(state: Mapping[str, Any]) -> list[float]:
    valve = state["valve"]
    return [float(state["opening"]), float(state["open_switch"]), float(state["closed_switch"]),
            float(state["supply_ok"]), 1.0 if valve is GripperCommand.OPEN else -1.0, float(state["speed"])]


def _serve(conn: multiprocessing.connection.Connection, shared: Any, lock: Any, factory: Callable[..., Any],
           kwargs: dict[str, Any]) -> None:
    """The child: build the world (``factory(**kwargs)``, a `TwinPhysics`), publish after every step, answer the
    pipe until told to close (or it closes)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        physics = factory(**kwargs)
    except BaseException as exc:
        conn.send(("error", "ValueError" if isinstance(exc, ValueError) else type(exc).__name__, str(exc)))
        return
    view = np.frombuffer(shared, dtype=np.float64)

    def publish() -> None:
        t0, base = physics.clock()
        joints, wrench, gripper = physics.joints(), physics.wrench(), physics.gripper_state()
        row = np.concatenate([joints, wrench, _gripper_row(gripper),
                              [np.nan if t0 is None else t0, float(base), float(physics.world.steps),
                               float(physics.commands)]])
        with lock:
            view[:] = row

    physics.on_step = publish
    publish()
    conn.send(("ready", {"q_start": physics.q_start, "gripper_options": physics.gripper_options,
                         "sensor_options": physics.sensor_options, "tool": physics.world.E.copy()}))
    try:
        while True:
            if not conn.poll(0.1):
                if physics.error is not None:
                    conn.send(("failed", f"{type(physics.error).__name__}: {physics.error}"))
                    break
                continue
            try:
                message = conn.recv()
            except EOFError:  # the emulator is gone
                break
            kind = message[0]
            if kind == "start":
                physics.start()
            elif kind == "post":
                physics.post_at(*message[1:])
            elif kind == "truth":
                conn.send(("truth", physics.truth()))
            elif kind == "close":
                physics.close()
                conn.send(("closed", physics.truth()))
                break
    finally:
        physics.close()


class PhysicsProcess:
    """`TwinPhysics`'s interface to the emulators (``command``, ``joints``, ``wrench``, ``command_gripper``,
    ``lose_pressure``, ``gripper_state``, ``truth``, ``start``, ``close``) over a child process that steps it
    (see the module doc). ``factory`` builds it there (`drivers.emulators.twin_cell.TwinPhysics`, handed in so
    that this module does not import the one that uses it); the other arguments are its. A bad scene or option
    is a `ValueError`, as there."""

    def __init__(self, factory: Callable[..., Any], scene: Mapping[str, Any] | None = None, *,
                 gripper: Mapping[str, Any] | None = None, arm: Mapping[str, Any] | None = None,
                 sensor_model: Literal["testbed", "ideal"] = "testbed", noise_seed: int | None = None,
                 solver_iterations: int | None = None) -> None:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with bus threads running
        self._shared = ctx.RawArray("d", _SIZE)
        self._shared_lock = ctx.Lock()
        self._view = np.frombuffer(self._shared, dtype=np.float64)
        self._conn, child = ctx.Pipe()
        kwargs = {"scene": dict(scene or {}), "gripper": dict(gripper or {}), "arm": dict(arm or {}),
                  "sensor_model": sensor_model, "noise_seed": noise_seed, "solver_iterations": solver_iterations}
        self._process = ctx.Process(target=_serve, args=(child, self._shared, self._shared_lock, factory, kwargs),
                                    name="twin-physics", daemon=True)
        self._pipe = threading.Lock()  # one message at a time, stamped in the order sent
        self._failed: str | None = None
        self._final: dict[str, Any] | None = None
        self.commands = 0
        self._process.start()
        child.close()

        reply = self._reply(START_TIMEOUT_S, "start")
        if reply[0] == "error":
            self._process.join(timeout=5.0)
            if reply[1] == "ValueError":
                raise ValueError(reply[2])
            raise PhysicsProcessError(f"the twin's physics did not start: {reply[1]}: {reply[2]}")
        info = reply[1]
        self.q_start: Array = np.asarray(info["q_start"], dtype=float)
        self.gripper_options = info["gripper_options"]
        self.sensor_options = info["sensor_options"]
        self.tool: Array = np.asarray(info["tool"], dtype=float)

    @property
    def pid(self) -> int:
        """The physics process's id."""
        return int(self._process.pid or 0)

    # --- the pipe --------------------------------------------------------------------------------------
    def _reply(self, timeout: float, what: str) -> tuple[Any, ...]:
        """The child's next message; one saying it failed is kept (`error`) and raised."""
        try:
            ready = self._conn.poll(timeout)
            message: tuple[Any, ...] = self._conn.recv() if ready else ()
        except (EOFError, OSError):
            message = ()
        if not message:
            self._failed = self._failed or f"the twin's physics process stopped answering ({what})"
            raise PhysicsProcessError(self._failed)
        if message[0] == "failed":
            self._failed = message[1]
            raise PhysicsProcessError(self._failed)
        return message

    def _send(self, *message: Any) -> None:
        try:
            self._conn.send(message)
        except (OSError, ValueError) as exc:  # the child is gone (broken pipe) or the pipe closed here
            self._failed = self._failed or f"the twin's physics process is gone: {exc}"

    def _post(self, kind: str, value: Any) -> None:
        with self._pipe:
            self._send("post", self._due_step(), kind, value)

    def _due_step(self) -> int:
        with self._shared_lock:
            t0, base = float(self._view[_CLOCK][0]), int(self._view[_CLOCK][1])
        return base if np.isnan(t0) else base + int((time.monotonic() - t0) / TIME_STEP)

    # --- TwinPhysics's interface ------------------------------------------------------------------------
    @property
    def error(self) -> BaseException | None:
        """Why the physics stopped (None while it runs)."""
        if self._failed is None and self._final is None and not self._process.is_alive():
            self._failed = f"the twin's physics process exited (code {self._process.exitcode})"
        if self._failed is None and self._final is None and self._pipe.acquire(blocking=False):
            try:  # an unasked message is the child saying it failed
                with contextlib.suppress(OSError, EOFError):
                    if self._conn.poll(0):
                        message = self._conn.recv()
                        if message and message[0] == "failed":
                            self._failed = str(message[1])
            finally:
                self._pipe.release()
        return None if self._failed is None else PhysicsProcessError(self._failed)

    def command(self, q: Array, period_s: float) -> None:
        """`JointPlant`: ramp the twin's joint servos to ``q`` (rad) over ``period_s``."""
        self._post("arm", (np.asarray(q, dtype=float).copy(), max(1, round(period_s / TIME_STEP))))
        self.commands += 1

    def joints(self) -> Array:
        with self._shared_lock:
            return self._view[_JOINTS].copy()

    def wrench(self, t: float = 0.0) -> Array:
        """A `WrenchSource`: what the twin's sensor model delivers now (N, N·m, sensor frame)."""
        with self._shared_lock:
            return self._view[_WRENCH].copy()

    def command_gripper(self, command: GripperCommand) -> None:
        self._post("valve", command)

    def lose_pressure(self) -> None:
        self._post("pressure", False)

    def gripper_state(self) -> dict[str, Any]:
        with self._shared_lock:
            g = self._view[_GRIPPER].copy()
        return {"opening": float(g[0]), "open_switch": bool(g[1]), "closed_switch": bool(g[2]),
                "supply_ok": bool(g[3]), "valve": _VALVES[float(g[4])], "speed": float(g[5])}

    def start(self) -> None:
        with self._pipe:
            self._send("start")

    def truth(self) -> dict[str, Any]:
        """`TwinPhysics.truth`, from the child (as it was at `close` once closed)."""
        if self._final is not None:
            return dict(self._final)
        with self._pipe:
            self._send("truth")
            while True:
                reply = self._reply(REPLY_TIMEOUT_S, "truth")
                if reply[0] == "truth":
                    return dict(reply[1])

    def close(self) -> None:
        """Stop the physics and the child, keeping its last truth; safe twice."""
        if self._final is not None:
            return
        if not self._process.is_alive():
            self._process.join(timeout=5.0)
            self._final = {"error": self.error and str(self.error)}
            return
        with self._pipe:
            self._send("close")
            try:
                while True:
                    reply = self._reply(REPLY_TIMEOUT_S, "close")
                    if reply[0] == "closed":
                        self._final = dict(reply[1])
                        break
            except PhysicsProcessError as exc:
                self._final = {"error": str(exc)}
            finally:
                self._conn.close()
        self._process.join(timeout=10.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=5.0)
