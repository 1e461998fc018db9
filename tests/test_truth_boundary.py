"""The controller never sees the simulator: checked on the source, by AST.

A strategy that looks at the simulator can pass on the twin and fail on a real cell. So the laws
(``ftgrasp/control``), sensing (``ftgrasp/sensing``), the strategy (``ftgrasp/strategy``), the session and the loop
may use a simulated world only as `ftgrasp.hal.Simulation` declares it — its ``time`` and ``advance`` — and never
the optional `ftgrasp.hal.GroundTruth` protocol, which only the reporting layer (``ftgrasp/report.py``) reads.
Beside the import rule of ``test_registry.py`` (``ftgrasp`` never imports ``drivers``), this is the rule that keeps
a twin result meaningful on hardware. It guards against a dependency on the simulator slipping in, not against
code written to evade it: Python can reach any object. What it knows of the ways in (the drivers' shared context,
their options, lookups by names made at run time, a driver asked for more than its role's API) is in the tests
below, each a way that once worked.
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONTROLLER = [*(path for package in ("control", "sensing", "strategy")
                for path in sorted((ROOT / "ftgrasp" / package).glob("*.py"))),
              ROOT / "ftgrasp" / "session.py", ROOT / "ftgrasp" / "loop.py", ROOT / "ftgrasp" / "watchdog.py"]

#: What a simulation may be asked for (`ftgrasp.hal.Simulation`).
ALLOWED = {"time", "advance"}
#: Names that only the truth has: the GroundTruth protocol, the twin's world and its scene; the drivers' shared
#: resources (the twin's world lives there) and their options (the twin's scene and pose error are options).
TRUTH = {"GroundTruth", "ground_truth", "true_contact_centre", "true_seat_error", "contact_centre", "seat_error",
         "scene", "world", "lug", "fingers", "report", "shared", "options", "summary_sources"}
#: Ways around the names: an object's own dictionary, a bound method's object, a function's globals.
DUNDERS = {"__self__", "__dict__", "__closure__", "__globals__", "__func__", "__wrapped__", "__code__"}
#: Calls that look things up by a name made at run time, or run code made at run time.
LOOKUPS = {"vars", "globals", "locals", "eval", "exec", "__import__", "import_module"}
#: What the controller may ask of a driver: the role's API (`ftgrasp.hal.Driver` and its roles).
ROLE_API = {"read", "write", "name", "state", "simulated", "role", "identity", "capabilities"}
ROLES = {"ft", "arm", "gripper"}
#: Calls that may be handed a simulation: the sim clock steps it.
PASS_TO = {"SimClock"}


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return f"{base}.{node.attr}" if base is not None else None
    return None


def _call_name(call: ast.Call) -> str:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""


def _mentions_self(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Name) and n.id == "self" for n in ast.walk(node))


def violations(source: str, filename: str = "<source>", owns_drivers: bool = False) -> list[str]:
    """Every place in ``source`` that reaches past ``Simulation.time/advance``, touches the truth, or asks a
    driver for more than its role's API. ``owns_drivers``: the module that builds the cell (the session) may
    hold the list of its drivers."""
    tree = ast.parse(source, filename)
    parents: dict[ast.AST, ast.AST] = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node
    found: list[str] = []

    def bad(node: ast.AST, what: str) -> None:
        found.append(f"{filename}:{getattr(node, 'lineno', '?')}: {what}")

    # 1. The truth by name: imports, attributes, names, and getattr/hasattr with a string.
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if module.endswith("report") or any(a.name in TRUTH for a in node.names):
                bad(node, f"imports {module}: {', '.join(a.name for a in node.names)}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.endswith(".report") or a.name.startswith("drivers"):
                    bad(node, f"imports {a.name}")
        elif isinstance(node, ast.Attribute) and node.attr in TRUTH | DUNDERS:
            bad(node, f"reads .{node.attr}")
        elif isinstance(node, ast.Attribute) and node.attr == "drivers" and not owns_drivers:
            bad(node, "reads .drivers (the strategy has the session's ft, arm and gripper)")
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
              and node.value.attr in ROLES and node.attr not in ROLE_API):
            bad(node, f"asks the {node.value.attr} driver for .{node.attr} (the role's API: "
                      f"{', '.join(sorted(ROLE_API))})")
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
              and node.value.attr == "context" and node.attr != "simulation"):
            bad(node, f"reads the drivers' context .{node.attr}")
        elif isinstance(node, ast.Call) and _call_name(node) in LOOKUPS:
            bad(node, f"calls {_call_name(node)}()")
        elif isinstance(node, ast.Name) and node.id == "GroundTruth":
            bad(node, "names GroundTruth")
        elif (isinstance(node, ast.Call) and _call_name(node) in {"getattr", "hasattr", "setattr"}
              and len(node.args) > 1 and isinstance(node.args[1], ast.Constant)
              and node.args[1].value in TRUTH | {"simulation"}):
            bad(node, f"{_call_name(node)}(..., {node.args[1].value!r})")
        elif (isinstance(node, ast.Call) and _call_name(node) in {"getattr", "hasattr", "setattr"}
              and len(node.args) > 1 and not isinstance(node.args[1], ast.Constant)
              and not (_mentions_self(node.args[0]) or _mentions_self(node.args[1]))):
            bad(node, f"{_call_name(node)}() with a name made at run time")

    # 2. A simulation, and whatever holds one, is used for time and advance only (or passed to the sim clock).
    tainted: set[str] = set()
    for _ in range(3):  # names holding a simulation can be copied to other names: iterate to a fixed point
        for node in ast.walk(tree):
            name = _dotted(node) if isinstance(node, ast.Name | ast.Attribute) else None
            is_source = (isinstance(node, ast.Attribute) and node.attr == "simulation") or name in tainted
            if not is_source or isinstance(getattr(node, "ctx", None), ast.Store):
                continue
            use: ast.AST = node
            parent = parents.get(use)
            while isinstance(parent, ast.IfExp | ast.BoolOp) and use is not getattr(parent, "test", None):
                use, parent = parent, parents.get(parent)
            if isinstance(parent, ast.Attribute):
                if parent.attr not in ALLOWED and not (name in tainted and parent.attr == "simulation"):
                    bad(parent, f"a simulation's .{parent.attr} (only {', '.join(sorted(ALLOWED))})")
            elif isinstance(parent, ast.Assign | ast.AnnAssign):
                targets = parent.targets if isinstance(parent, ast.Assign) else [parent.target]
                tainted.update(t for t in (_dotted(x) for x in targets) if t is not None)
            elif isinstance(parent, ast.Call):
                if parent.func is not use and _call_name(parent) not in PASS_TO:
                    bad(parent, f"a simulation handed to {_call_name(parent) or 'a call'}()")
            elif isinstance(parent, ast.keyword):
                call = parents.get(parent)
                if not (isinstance(call, ast.Call) and _call_name(call) in PASS_TO):
                    bad(parent, "a simulation handed to a call")
            elif isinstance(parent, ast.Compare | ast.If | ast.UnaryOp | ast.IfExp | ast.BoolOp | ast.While):
                pass  # `sim is None`, `if sim:`: whether there is one
            else:
                bad(use, f"a simulation used as {type(parent).__name__}")
    return sorted(set(found))


def test_no_controller_module_reads_the_truth_or_the_simulator_beyond_time_and_advance() -> None:
    assert len(CONTROLLER) > 15  # control, sensing, strategy, session, loop: the checker looked at them all
    found = [v for path in CONTROLLER
             for v in violations(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)),
                                 owns_drivers=path.name == "session.py")]
    assert found == []


def test_the_checker_finds_each_way_of_peeking() -> None:
    peeks = textwrap.dedent("""
        from ftgrasp.hal import GroundTruth
        from ftgrasp import report

        def ready(session):
            lug = session.context.simulation.scene.lug
            sim = session.context.simulation
            other = sim
            truth = getattr(other, "ground_truth", None)
            centre = sim.contact_centre()
            keep = [sim]
            return isinstance(sim, GroundTruth), vars(session.context.simulation), keep, lug, truth, centre
    """)
    found = violations(peeks)
    text = "\n".join(found)
    for what in ("imports ftgrasp.hal: GroundTruth", "imports ftgrasp: report", "reads .scene", "reads .lug",
                 "getattr(..., 'ground_truth')", "reads .contact_centre", "a simulation used as List",
                 "a simulation handed to isinstance()", "calls vars()"):
        assert what in text, what


def test_the_checker_finds_the_ways_around_the_simulation() -> None:
    # Each of these reached the twin's truth from a strategy's session once the simulation itself was guarded.
    around = textwrap.dedent("""
        def peek(session):
            world = session.context.shared["twin.world"]
            settings = session.context.settings
            error = session.profile.drivers.ft.options["scene"]["error"]
            own = vars(session.ft)
            report = session.listeners[0].__self__
            seat = getattr(session.ft, "_".join(["true", "seat", "error"]))
            pose = session.arm.tool_pose()
            truth = [d for d in session.drivers if hasattr(d, "ground_truth")]
            return world, settings, error, own, report, seat, pose, truth
    """)
    text = "\n".join(violations(around))
    for what in ("reads .shared", "reads the drivers' context .settings", "reads .options", "calls vars()",
                 "reads .__self__", "getattr() with a name made at run time", "asks the arm driver for .tool_pose",
                 "reads .drivers", "hasattr(..., 'ground_truth')"):
        assert what in text, what


def test_the_checker_lets_the_sim_clock_use_time_and_advance() -> None:
    fine = textwrap.dedent("""
        class Session:
            def clock(self):
                sim = self.context.simulation
                if sim is None:
                    return WallClock(1.0)
                self.rt = self.context.simulation if self.wall else None
                if self.rt is not None:
                    self.rt.advance(0.028)
                return SimClock(0.028, sim) if sim else SimClock(0.028, simulation=sim)

            def now(self):
                return self.context.simulation.time

            def tick(self, setpoint):
                sample = self.ft.read()
                self.arm.write(setpoint)
                return sample, getattr(self, self.ring + "_count"), self.gripper.name
    """)
    assert violations(fine) == []


def test_a_simulated_cell_shows_the_controller_only_its_clock(tmp_path: Path) -> None:
    # At run time too: what the session is given as the simulation has a time and an advance, and nothing of the
    # world behind it (its scene, its truth) to duck-type on.
    from ftgrasp.hal import SimulationClock
    from ftgrasp.profile import load_profile
    from ftgrasp.session import Session
    from tests.fixtures import world_of

    with Session(load_profile("sim"), "approach", out=tmp_path) as s:
        clock = s.context.simulation
        assert isinstance(clock, SimulationClock)
        assert {n for n in dir(clock) if not n.startswith("_")} == {"time", "advance"}
        world = world_of(s)
        t0 = clock.time
        clock.advance(0.028)  # one testbed period
        assert clock.time == world.time == pytest.approx(t0 + 0.028)
        with pytest.raises(AttributeError):
            clock.extra = 1  # type: ignore[attr-defined]
