"""Where a whole default grasp's wall time goes: start-up, physics, control, figures.

Runs ``ftgrasp grasp`` (the default twin profile, the lug without pose error) once in this fresh process, with
timers around the parts: **start-up** is the command's imports and the session's opening (the profile, the
drivers, the twin's world built and settled); **physics** is the time inside the twin world's ``advance`` (PyBullet's
``stepSimulation`` and the twin's per-step hooks: servos, jaws, the wrist balance; ``in_stepSimulation`` says how
much of it is PyBullet's own step); **figures** is drawing the session's figures; **control** is the rest of the
run (every tick's sensing, motion law, limits, the record, the strategy between motions).

    python bench/grasp_walltime.py

Prints one JSON object: the seconds of each part, their shares, and the physics' time per step against the time
inside ``stepSimulation`` (the sweep's unit cost).
"""

from __future__ import annotations

import time

T0 = time.perf_counter()

import contextlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from typing import Any  # noqa: E402


def main() -> None:
    import drivers.twin.world as world_module
    import ftgrasp.cli as cli
    import ftgrasp.session as session_module

    imported = time.perf_counter() - T0
    spent = {"physics": 0.0, "step": 0.0, "figures": 0.0, "open": 0.0}
    steps = [0]
    advance = world_module.TwinWorld.advance

    def timed_advance(self: Any, dt: float) -> None:
        p = self.p
        real = p.stepSimulation

        def step(**kw: Any) -> Any:
            s0 = time.perf_counter()
            out = real(**kw)
            spent["step"] += time.perf_counter() - s0
            steps[0] += 1
            return out

        t = time.perf_counter()
        with _patched(self, "p", _Proxy(p, step)):
            advance(self, dt)
        spent["physics"] += time.perf_counter() - t

    enter = session_module.Session.__enter__

    def timed_enter(self: Any) -> Any:
        t = time.perf_counter()
        try:
            return enter(self)
        finally:
            spent["open"] += time.perf_counter() - t

    figures = cli._figures

    def timed_figures(folder: Any, lines: list[str]) -> list[str]:
        t = time.perf_counter()
        try:
            return figures(folder, lines)
        finally:
            spent["figures"] += time.perf_counter() - t

    world_module.TwinWorld.advance = timed_advance  # type: ignore[method-assign]
    session_module.Session.__enter__ = timed_enter  # type: ignore[method-assign]
    cli._figures = timed_figures
    with tempfile.TemporaryDirectory() as out:
        t_run = time.perf_counter()
        code = 0
        with contextlib.redirect_stdout(sys.stderr):
            try:
                cli.cli.main(["grasp", "--out", out, "--json"], standalone_mode=False)
            except SystemExit as exc:
                code = int(exc.code or 0)
        run = time.perf_counter() - t_run
    total = time.perf_counter() - T0
    startup = imported + spent["open"]
    control = run - spent["open"] - spent["physics"] - spent["figures"]
    parts = {"startup_s": startup, "physics_s": spent["physics"], "control_s": control, "figures_s": spent["figures"]}
    print(json.dumps({
        "exit_code": code, "total_s": round(total, 2), **{k: round(v, 2) for k, v in parts.items()},
        "shares": {k[:-2]: round(v / total, 3) for k, v in parts.items()},
        "imports_s": round(imported, 2), "physics_steps": steps[0],
        "us_per_physics_step": round(1e6 * spent["physics"] / max(1, steps[0]), 1),
        "us_in_stepSimulation": round(1e6 * spent["step"] / max(1, steps[0]), 1),
        "step_ratio": round(spent["physics"] / spent["step"], 3) if spent["step"] else None,
    }))


class _Proxy:
    """The PyBullet module with ``stepSimulation`` timed."""

    def __init__(self, p: Any, step: Any) -> None:
        self._p, self.stepSimulation = p, step

    def __getattr__(self, name: str) -> Any:
        return getattr(self._p, name)


@contextlib.contextmanager
def _patched(obj: Any, name: str, value: Any) -> Any:
    old = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


if __name__ == "__main__":
    main()
