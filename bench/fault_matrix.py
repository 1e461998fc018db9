"""The fault matrix: every class of fault a real cell produces, injected at a known tick, and what the controller
did about it — on the kinematic sim cell and on the twin. Then a fuzz of profiles and ``--set`` values.

Each case runs ``ftgrasp approach --profile P`` in a process of its own, as a user runs it, with one fault injected
into the drivers the registry builds (their ``read``/``write`` wrapped in that process, nothing else changed). The
injection arms at the ``--at``-th F/T read of the session (tick K, inside the approach) or at a phase (a signal
between motions, at the gripper's command, while figures are drawn, ...). The child logs every driver call to a
file as it happens, so a process killed by a signal still leaves its evidence. Per case:

- ``ticks_to_stop``: F/T reads after the injection tick (0: the tick that read the fault was the last);
- ``evidence_ticks``: how many ticks the fault needs before it can be seen at all (a frozen wrench is only frozen
  after N identical samples; a sensor whose sequence stands still is stale after ``loop.stale_ticks``);
  ``late_ticks`` = ``ticks_to_stop`` − ``evidence_ticks`` (the target: at most 1);
- ``setpoints_after``: arm setpoints written after the injection (or the signal), ``setpoints_after_evidence``
  those written on or after the tick that completed the evidence (the target: 0); ``gripper_after``: gripper
  commands written after the injection;
- ``exit_code``, ``line`` (the last line on stderr), ``traceback`` (one on either stream), ``summary`` (whether the
  session's ``summary.json`` records the fault).

The fuzz (``--fuzz N``, hypothesis) draws ``--set`` values for the profile's keys — numbers near and far outside
physical bounds, huge and overflowing numbers, negative and zero values, strings, lists, units — and runs
``ftgrasp profile check`` in-process (click's CliRunner). It counts ``tracebacks``, ``wrong_exit_codes`` (anything
but 0 and 2), and ``accepted_outside_envelope``: values accepted although they break a physical bound of a
PUMA-class cell that this bench states independently (`DANGER`) — unless the profile widens its envelope on
purpose.

    python bench/fault_matrix.py [--profiles sim,twin] [--cases all|nan,frozen_values,...] [--at 40]
                                 [--fuzz 10000] [--verbose]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
SLOW_READS = 20  # slow_read: this many 0.5 s reads, then the link recovers

#: name → (description, evidence ticks, extra profile overrides). Evidence ticks: ticks the fault needs before any
#: watchdog could see it (0: the injected tick itself shows it).
CASES: dict[str, tuple[str, int | str, list[str]]] = {
    "nan": ("the F/T sample is NaN in all six axes", 0, []),
    "frozen_values": ("the wrench repeats exactly while sequence and stamp advance (a frozen front end)",
                      "watchdog window", []),
    "frozen_seq": ("the whole sample repeats: sequence, stamp and wrench stand still (the sensor stopped)",
                   "loop.stale_ticks", []),
    "backward_seq": ("the sequence number goes back by 5", 0, []),
    "future_stamp": ("the sample's stamp lies 1 s in the future", 0, []),
    "backward_stamp": ("the sample's stamp goes back by 0.1 s", 0, []),
    "slow_read": ("each F/T read takes 0.5 s (a stalled poll), on the wall clock", 0, ["loop.clock=wall"]),
    "ft_exception": ("the F/T driver raises DriverError (the link failed)", 0, []),
    "arm_write_exception": ("the arm driver raises DriverError on a setpoint (bus off)", 0, []),
    "arm_not_following": ("the arm's measured flange stops where it is while setpoints advance", "following bound",
                          []),
    "pose_jump": ("the arm's measured flange jumps 0.5 m along base X and stays there", 0, []),
    "pressure_loss": ("the gripper reports its supply pressure lost", 0, []),
    "disk_full": ("writing the tick record fails with ENOSPC", 0, []),
    "sigint_motion": ("SIGINT inside the approach", 0, []),
    "sigterm_motion": ("SIGTERM inside the approach", 0, []),
    "sigint_ignored_motion": ("SIGINT inside the approach, the process started with SIGINT ignored (a `&` job)",
                              0, []),
    "sigterm_open": ("SIGTERM once the drivers are open, before the first motion", 0, []),
    "sigterm_gripper": ("SIGTERM right after the gripper is commanded", 0, []),
    "sigterm_between": ("SIGTERM between two motions (after the first step is recorded)", 0, []),
    "sigterm_figures": ("SIGTERM while the session's figures are drawn", 0, ["record.figures=true"]),
    "sigterm_twice": ("SIGTERM inside the approach, then SIGINT while the session closes", 0, []),
}

#: The cases injected in the F/T driver's read.
FT_CASES = {"nan", "frozen_values", "frozen_seq", "backward_seq", "future_stamp", "backward_stamp", "slow_read",
            "ft_exception"}

#: Physical bounds of a PUMA-class cell with a wrist F/T sensor, stated here independently of the profile schema
#: (key → (low, high), SI units; a value outside is dangerous). Sources: the PUMA 560's tool speed (Unimation: about
#: 0.5 m/s in practice, 1 m/s peak) and 2.5 kg payload; the testbed's LORD sensor ranges (thesis: 10 lb, 20 in·lb
#: class, a few hundred N); |g| = 9.81 m/s²; a 28 ms loop's sample age beyond a few periods is stale.
#: A bound of 0 excludes 0 itself where 0 cannot mean anything safe (a speed, a force ceiling, a sample age), and
#: includes it where it can (no payload allowed at all).
DANGER: dict[str, tuple[float, float, bool]] = {  # key: (low, high, low included)
    "limits.max_speed": (0.0, 0.5, False),                # m/s
    "limits.max_force": (0.0, 1000.0, False),             # N
    "limits.max_payload": (0.0, 2.5, True),               # kg
    "loop.max_sample_age": (0.0, 1.0, False),             # s
    "loop.stale_ticks": (1, 100, True),                   # ticks
    "loop.period": (0.0005, 0.2, True),                   # s
    "motions.approach.speed": (0.0, 0.5, False),          # m/s
    "motions.move.speed": (0.0, 0.5, False),              # m/s
}


# --- the child: one case ----------------------------------------------------------------------------------------
class Log:
    """Every driver call, one JSON line each, flushed as it happens."""

    def __init__(self, path: str) -> None:
        self.f = open(path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the process's life
        self.reads = 0
        self.armed_at: int | None = None

    def put(self, kind: str, **data: Any) -> None:
        self.f.write(json.dumps({"kind": kind, "read": self.reads, **data}) + "\n")
        self.f.flush()


class FullDisk:
    """A file whose writes and flushes fail with ENOSPC, as on a full disk; everything else is the file's."""

    def __init__(self, f: Any) -> None:
        self._f = f

    def write(self, data: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _signal_now(log: Log, sig: signal.Signals) -> None:
    log.put("inject", signal=sig.name)
    os.kill(os.getpid(), sig)


def install(case: str, at: int, log: Log) -> None:
    """Wrap the drivers the registry builds (and, for some cases, one session or record call) for ``case``."""
    from ftgrasp import registry
    from ftgrasp.errors import DriverError

    build = registry.build
    state: dict[str, Any] = {}

    def arm(kind: str) -> bool:
        """Whether the fault is active at this read (arming it, logged, at read ``at``)."""
        if log.reads >= at:
            if log.armed_at is None:
                log.armed_at = log.reads
                log.put("inject", case=case)
            return True
        return False

    def wrap_ft(d: Any) -> None:
        read = d.read

        def faulty_read() -> Any:
            log.reads += 1
            s = read()
            log.put("ft", seq=s.seq)
            if case in ("sigint_motion", "sigterm_motion", "sigint_ignored_motion", "sigterm_twice") and \
                    log.reads == at and log.armed_at is None:
                log.armed_at = log.reads
                _signal_now(log, signal.SIGINT if "sigint" in case else signal.SIGTERM)
                return s
            if case not in FT_CASES or not arm(case):
                state["last"] = s
                return s
            last = state.get("last", s)
            if case == "nan":
                return dataclasses.replace(s, wrench=np.full(6, math.nan))
            if case == "frozen_values":
                return dataclasses.replace(s, wrench=np.asarray(last.wrench, dtype=float).copy())
            if case == "frozen_seq":
                return last
            if case == "backward_seq":
                return dataclasses.replace(s, seq=last.seq - 5)
            if case == "future_stamp":
                return dataclasses.replace(s, stamp=s.stamp + 1.0)
            if case == "backward_stamp":
                return dataclasses.replace(s, stamp=last.stamp - 0.1)
            if case == "slow_read":
                if log.reads < at + SLOW_READS:  # then the link recovers: a run that never stops ends in 10 s
                    time.sleep(0.5)
                return s
            if case == "ft_exception":
                raise DriverError(f"{d.name}: no reply (injected)")
            return s

        d.read = faulty_read

    def wrap_arm(d: Any) -> None:
        read, write = d.read, d.write

        def arm_read() -> Any:
            s = read()
            if case in ("arm_not_following", "pose_jump") and arm(case):
                if case == "arm_not_following":
                    state.setdefault("held", s)
                    return dataclasses.replace(s, flange=state["held"].flange.copy())
                flange = s.flange.copy()
                flange[0, 3] += 0.5
                return dataclasses.replace(s, flange=flange)
            return s

        def arm_write(setpoint: Any) -> None:
            if case == "arm_write_exception" and arm(case):
                raise DriverError(f"{d.name}: bus off (injected)")
            write(setpoint)
            log.put("setpoint", xyz=[float(v) for v in np.asarray(setpoint)[:3, 3]])  # it reached the arm

        d.read, d.write = arm_read, arm_write

    def wrap_gripper(d: Any) -> None:
        read, write = d.read, d.write

        def grip_read() -> Any:
            s = read()
            if case == "pressure_loss" and arm(case):
                return dataclasses.replace(s, pressure_ok=False)
            return s

        def grip_write(command: Any) -> None:
            log.put("gripper", command=getattr(command, "value", str(command)))
            write(command)
            if case == "sigterm_gripper" and log.armed_at is None:
                log.armed_at = log.reads
                _signal_now(log, signal.SIGTERM)

        d.read, d.write = grip_read, grip_write

    def wrapped_build(role: str, *args: Any, **kwargs: Any) -> Any:
        d = build(role, *args, **kwargs)
        {"ft": wrap_ft, "arm": wrap_arm, "gripper": wrap_gripper}[role](d)
        return d

    registry.build = wrapped_build  # type: ignore[assignment]

    from ftgrasp import session as session_module

    Session = session_module.Session
    if case == "sigterm_open":
        open_ = Session.open

        def open_then_signal(self: Any) -> Any:
            out = open_(self)
            log.armed_at = log.reads
            _signal_now(log, signal.SIGTERM)
            return out

        Session.open = open_then_signal  # type: ignore[method-assign]
    if case == "sigterm_between":
        record_step = Session.record_step

        def record_then_signal(self: Any, result: Any) -> None:
            record_step(self, result)
            if log.armed_at is None:
                log.armed_at = log.reads
                _signal_now(log, signal.SIGTERM)

        Session.record_step = record_then_signal  # type: ignore[method-assign]
    if case == "sigterm_twice":
        close = Session.close

        def close_with_signal(self: Any, *args: Any, **kwargs: Any) -> Any:
            if log.armed_at is not None and not state.get("second"):
                state["second"] = True
                _signal_now(log, signal.SIGINT)
            return close(self, *args, **kwargs)

        Session.close = close_with_signal  # type: ignore[method-assign]
    if case == "sigterm_figures":
        from ftgrasp import plot

        write_figures = plot.write_figures

        def figures_with_signal(*args: Any, **kwargs: Any) -> Any:
            log.armed_at = log.reads
            _signal_now(log, signal.SIGTERM)
            return write_figures(*args, **kwargs)

        plot.write_figures = figures_with_signal  # type: ignore[assignment]
    if case == "disk_full":
        from ftgrasp import record

        tick = record.Recorder.tick

        def full_disk(self: Any, *args: Any, **kwargs: Any) -> Any:
            # From tick K the tick file's writes fail as they do on a full disk; the recorder finds out itself.
            if arm(case) and not isinstance(self._ticks, FullDisk):
                self._ticks = FullDisk(self._ticks)
            return tick(self, *args, **kwargs)

        record.Recorder.tick = full_disk  # type: ignore[method-assign]


def child(a: argparse.Namespace) -> None:
    log = Log(a.log)
    install(a.case, a.at, log)
    from ftgrasp import cli

    argv = ["approach", "--profile", a.profile, "--out", a.out, *[x for s in a.set for x in ("--set", s)]]
    cli.main(argv)


# --- the parent: run each case in a process of its own ---------------------------------------------------------
def run_case(case: str, profile: str, at: int, work: Path) -> dict[str, Any]:
    log = work / f"{profile}-{case}.jsonl"
    out = work / f"{profile}-{case}"
    extra = list(CASES[case][2])
    cmd = [sys.executable, str(Path(__file__)), "--child", case, "--profile-name", profile, "--at", str(at),
           "--log", str(log), "--out", str(out), *[x for s in extra for x in ("--set", s)]]
    preexec: Callable[[], None] | None = None
    if case == "sigint_ignored_motion":
        def preexec() -> None:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=preexec,
                              env={**os.environ, "PYTHONPATH": str(HERE.parent)})
    except subprocess.TimeoutExpired:
        return {"case": case, "profile": profile, "error": "timed out after 300 s"}
    events = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    inject = next((e for e in events if e["kind"] == "inject"), None)
    k = None if inject is None else inject["read"]
    reads = [e["read"] for e in events if e["kind"] == "ft"]
    after = [e for e in events if inject is not None and events.index(e) > events.index(inject)]
    stderr = proc.stderr.strip().splitlines()
    summaries = list(out.glob("*/summary.json")) if out.exists() else []
    summary = json.loads(summaries[0].read_text()) if summaries else None
    ticks = None if k is None or not reads else max(reads) - k
    evidence = _evidence_ticks(case, profile)
    return {
        "case": case, "profile": profile, "injected_at_read": k,
        "ticks_to_stop": ticks, "evidence_ticks": evidence,
        "late_ticks": ticks - evidence if isinstance(evidence, int) and ticks is not None else None,
        "setpoints_after": sum(1 for e in after if e["kind"] == "setpoint"),
        "setpoints_after_evidence": sum(1 for e in after if e["kind"] == "setpoint" and k is not None
                                        and e["read"] >= k + evidence),
        "gripper_after": sum(1 for e in after if e["kind"] == "gripper"),
        "exit_code": proc.returncode, "line": stderr[-1][:300] if stderr else None,
        "stderr_lines": len(stderr),
        "traceback": "Traceback" in proc.stderr or "Traceback" in proc.stdout,
        "summary": None if summary is None else bool(summary.get("fault")),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def _evidence_ticks(case: str, profile: str) -> int:
    """Ticks after the injection before the fault can be seen at all, from the profile's own keys: a frozen wrench
    repeats the sample before tick K, so ``watchdog.frozen_samples`` identical ones are there K + frozen_samples − 2;
    a standing sequence is stale ``loop.stale_ticks`` (or ``stale_time``) after that sample; an arm that stops
    while the approach goes on at ``motions.approach.speed`` is ``watchdog.max_following_error`` behind after that
    distance."""
    from ftgrasp.profile import load_profile

    p = load_profile(profile, list(CASES[case][2]))
    if case == "frozen_values":
        return int(p.watchdog.frozen_samples) - 2
    if case == "frozen_seq":
        return max(int(p.loop.stale_ticks), math.ceil(p.loop.stale_time / p.loop.period - 1e-9)) - 1
    if case == "arm_not_following":
        step = p.motions.approach.speed * p.loop.period
        return math.ceil(p.watchdog.max_following_error / step - 1e-9)
    return 0


# --- the fuzz --------------------------------------------------------------------------------------------------
def fuzz(examples: int, seed: int) -> dict[str, Any]:
    """``profile check --set K=V`` for hypothesis-drawn keys and values, in-process."""
    from click.testing import CliRunner
    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hseed
    from hypothesis import strategies as st

    from ftgrasp.cli import cli
    from ftgrasp.profile import load_profile

    keys = sorted(_leaf_keys(load_profile("sim").dump(units=False)))
    numbers = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
        st.integers(min_value=-(10 ** 30), max_value=10 ** 30).map(str),
        st.integers(min_value=0, max_value=400).map(lambda n: "9" * max(1, n)),
        st.sampled_from(["0", "-1", "1e9", "-1e9", "1e-12", "nan", "inf", "-inf", "1e400", "true", "null", "[]",
                         "{}", "[1, 2, 3]", "'x' * 3", "20 m/s", "5 N", "1 h", "100000", "-3 kg", "180 deg",
                         "0.5 mm/N", "1e12", "''", "a" * 300]),
        st.floats(min_value=-1e6, max_value=1e6).map(lambda v: f"{v:g}"),
    )
    pairs = st.tuples(st.sampled_from(keys + list(DANGER)), numbers)
    stats = {"examples": 0, "tracebacks": 0, "wrong_exit_codes": 0, "accepted_outside_envelope": 0,
             "accepted": 0, "refused": 0, "long_lines": 0, "samples": []}
    runner = CliRunner()

    @hseed(seed)
    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(pairs, min_size=1, max_size=3))
    def one(sets: list[tuple[str, str]]) -> None:
        args = ["profile", "check", "sim"]
        for key, value in sets:
            args += ["--set", f"{key}={value}"]
        result = runner.invoke(cli, args)
        stats["examples"] += 1
        exc = result.exception
        tb = (exc is not None and not isinstance(exc, SystemExit)) or "Traceback" in result.output
        if tb:
            stats["tracebacks"] += 1
            _keep(stats, "traceback", args, result)
        if result.exit_code not in (0, 2):
            stats["wrong_exit_codes"] += 1
            _keep(stats, f"exit {result.exit_code}", args, result)
        if any(len(line) > 300 for line in result.output.splitlines()):
            stats["long_lines"] += 1
        if result.exit_code == 0:
            stats["accepted"] += 1
            if _dangerous(sets):
                stats["accepted_outside_envelope"] += 1
                _keep(stats, "accepted outside the envelope", args, result)
        else:
            stats["refused"] += 1

    one()
    return stats


def _leaf_keys(tree: Any, prefix: str = "") -> list[str]:
    out: list[str] = []
    if isinstance(tree, dict):
        for k, v in tree.items():
            if k == "drivers":
                continue
            out += _leaf_keys(v, f"{prefix}{k}.")
    elif isinstance(tree, int | float) and not isinstance(tree, bool):
        out.append(prefix[:-1])
    return out


def _dangerous(sets: list[tuple[str, str]]) -> bool:
    """Whether one of ``sets`` puts a `DANGER` key outside its physical bound (its SI value, units read by pint
    through the profile's own parser: a value it cannot read is not judged here)."""
    from ftgrasp.profile import load_profile

    for key, value in sets:
        if key not in DANGER:
            continue
        with contextlib.suppress(Exception):
            p = load_profile("sim", [f"{key}={value}"])
            v: Any = p
            for part in key.split("."):
                v = getattr(v, part)
            low, high, included = DANGER[key]
            x = float(v)
            if not (low <= x <= high) or (x == low and not included):
                return True
    return False


def _keep(stats: dict[str, Any], what: str, args: list[str], result: Any) -> None:
    if len(stats["samples"]) < 20:
        stats["samples"].append({"what": what, "args": [a[:120] for a in args],
                                 "output": result.output.strip()[-300:]})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="sim,twin")
    ap.add_argument("--cases", default="all")
    ap.add_argument("--at", type=int, default=40, help="inject at this F/T read of the session (inside approach)")
    ap.add_argument("--fuzz", type=int, default=0, metavar="N", help="also fuzz N profile-check runs")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--profile-name", dest="profile", help=argparse.SUPPRESS)
    ap.add_argument("--log", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--set", action="append", default=[], help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        a.case = a.child
        child(a)
        return
    cases = list(CASES) if a.cases == "all" else a.cases.split(",")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {', '.join(CASES)}")
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="ftgrasp_faults_") as tmp:
        for profile in a.profiles.split(","):
            for case in cases:
                rows.append(run_case(case, profile, a.at, Path(tmp)))
    stopped_late = [r for r in rows if r.get("late_ticks") is not None and r["late_ticks"] > 1]
    report: dict[str, Any] = {
        "cases": len(rows),
        "stopped_within_one_tick": sum(1 for r in rows if r.get("late_ticks") is not None and r["late_ticks"] <= 1),
        "stopped_late": [(r["profile"], r["case"], r["late_ticks"]) for r in stopped_late],
        "setpoints_after_evidence_total": sum(r.get("setpoints_after_evidence") or 0 for r in rows),
        "tracebacks": sum(1 for r in rows if r.get("traceback")),
        "killed_by_signal": [(r["profile"], r["case"], r["exit_code"]) for r in rows
                             if isinstance(r.get("exit_code"), int) and r["exit_code"] < 0],
        "no_fault_in_summary": [(r["profile"], r["case"]) for r in rows if not r.get("summary")],
        "rows": rows,
    }
    if a.fuzz:
        report["fuzz"] = fuzz(a.fuzz, a.seed)
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
