"""Running a sweep on Dask: a local cluster of worker processes by default, or an existing cluster's scheduler.

Each pending trial is one Dask task (`ftgrasp.sweep.trial.run_trial`, pure=False: a twin session is not cached);
rows are written to the table as their tasks finish, in whatever order, so a sweep stopped at any moment (a
signal, a killed process, a lost machine) resumes from the rows it has: the trials whose key is in the table are
not run again. A trial's own failure is its row; a worker lost under a task makes Dask run it again elsewhere,
and a task that fails outright becomes a row with ``crashed`` set.

A remote cluster's workers need ftgrasp installed (the same version) and run trials in their own processes; the
rows come back to this process, which alone writes the table.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ftgrasp import stopping
from ftgrasp.errors import ConfigError
from ftgrasp.sweep.design import Trial, bisection_rounds, trials
from ftgrasp.sweep.spec import SweepSpec, load_spec, read_yaml_file, spec_from_dict
from ftgrasp.sweep.table import Table, read_rows
from ftgrasp.sweep.trial import run_trial, trial_row

SPEC_FILE = "spec.yaml"
CONNECT_TIMEOUT_S = 30.0


class SweepError(ConfigError):
    """The sweep could not start: no scheduler answers, Dask is missing (exit 2: nothing ran)."""


@dataclass
class Progress:
    """What a progress display is told: trials done (this run and before), failed, the total, the rate."""

    total: int
    done: int = 0
    failed: int = 0
    resumed: int = 0
    started: float = field(default_factory=time.monotonic)
    ran: int = 0  # finished in this run

    @property
    def rate_per_min(self) -> float:
        elapsed = time.monotonic() - self.started
        return 60.0 * self.ran / elapsed if elapsed > 0 else 0.0


@dataclass
class SweepResult:
    folder: Path
    rows: list[dict[str, Any]]
    ran: int
    resumed: int
    wall_s: float
    workers: int


def prepare(spec: SweepSpec | str | Path, folder: str | Path) -> tuple[SweepSpec, Path]:
    """The spec (read if a path) and the sweep's folder, created with the spec in it; a folder that holds a
    different sweep is refused (resuming it would mix two designs in one table)."""
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    out = Path(folder)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the sweep's folder: {exc.strerror or exc}") from None
    stored = out / SPEC_FILE
    data = spec.model_dump(mode="json")
    if stored.exists():
        try:
            previous = read_yaml_file(stored, "sweep spec")
        except ConfigError as exc:
            raise ConfigError(f"cannot read the sweep this folder holds: {exc}") from None
        if previous != data:
            raise ConfigError(f"{out} holds another sweep ({SPEC_FILE} differs from this spec); give another "
                              "folder, or delete it to start over")
    else:
        try:
            tmp = stored.with_suffix(".tmp")
            tmp.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
            tmp.replace(stored)
        except OSError as exc:
            raise ConfigError(f"{stored}: cannot write: {exc.strerror or exc}") from None
    return spec, out


def folder_spec(folder: str | Path) -> SweepSpec:
    """The spec a sweep's folder holds."""
    path = Path(folder) / SPEC_FILE
    if not path.exists():
        raise ConfigError(f"{folder}: no sweep here ({SPEC_FILE} is missing)")
    data = read_yaml_file(path, "sweep spec")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: not a sweep spec (a mapping: name, command, design, ...)")
    return spec_from_dict(data, str(path))


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                connect_timeout: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A Dask client: on ``scheduler`` (``tcp://HOST:8786``, a cluster started with ``dask scheduler`` and
    ``dask worker``), else on a local cluster of ``workers`` processes (default: every core), one thread each."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - a dependency
        raise SweepError("the sweep needs Dask's distributed scheduler: pip install 'dask[distributed]'") from None
    for name in ("distributed", "distributed.scheduler", "distributed.worker", "distributed.nanny",
                 "distributed.core", "distributed.http.proxy", "distributed.shuffle"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler is not None:
        _reachable(scheduler, connect_timeout)
        try:
            client = Client(scheduler, timeout=connect_timeout)  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"no Dask scheduler answers at {scheduler} ({exc}); start one with `dask scheduler` "
                             "and workers with `dask worker SCHEDULER`, or leave out --scheduler for a local "
                             "cluster") from None
        except ValueError as exc:
            raise ConfigError(f"--scheduler {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            with contextlib.suppress(Exception):
                client.close()  # type: ignore[no-untyped-call]
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"--workers {n}: give at least 1")
    # A stop while the cluster starts waits until it has (a second or two; nothing moves): interrupted half-way,
    # the cluster's own exit handler found it neither started nor closed and printed its tracebacks.
    with stopping.deferred():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,  # type: ignore[no-untyped-call]
                               dashboard_address=":0", silence_logs=logging.ERROR)
        try:
            local = Client(cluster)  # type: ignore[no-untyped-call]
        except BaseException:
            with contextlib.suppress(Exception):
                cluster.close()
            raise
    try:
        try:
            stopping.check()
            yield local
        finally:
            with stopping.deferred(), contextlib.suppress(Exception):
                local.close()  # type: ignore[no-untyped-call]
    finally:
        with stopping.deferred(), contextlib.suppress(Exception):
            cluster.close()


def _reachable(scheduler: str, timeout: float) -> None:
    """A refused or unroutable ``tcp://HOST:PORT`` is said at once (Dask's client would retry until its timeout)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(scheduler)
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if parts.scheme != "tcp" or not host or port is None:
        raise ConfigError(f"--scheduler {scheduler}: give the scheduler's address as tcp://HOST:PORT "
                          "(dask scheduler prints it; 8786 by default)")
    try:
        socket.create_connection((host, port), timeout=min(timeout, 10.0)).close()
    except OSError as exc:
        raise SweepError(f"no Dask scheduler answers at {scheduler} ({exc.strerror or exc}); start one with "
                         "`dask scheduler` and workers with `dask worker SCHEDULER`, or leave out --scheduler for "
                         "a local cluster") from None


def check_profiles(spec: SweepSpec) -> None:
    """Every parameter combination loads as a profile (one line naming the bad value, before anything runs).
    Beyond 200 combinations each value is checked on its own."""
    from ftgrasp.profile import load_profile
    from ftgrasp.registry import check_drivers
    from ftgrasp.sweep.design import _combinations

    combos = _combinations(spec.parameters)
    if len(combos) > 200:
        combos = [{k: v} for k, values in spec.parameters.items() for v in values]
    for combo in combos:
        load_profile(spec.profile, [*spec.set, *(f"{k}={v}" for k, v in combo.items())])
    # and one trial's whole profile, its pose error and seed as the twin's scene options: a profile whose drivers
    # stage no scene (sim, real devices) refuses them here, once, not in every trial
    first = trials(spec)[:1] if spec.design.kind != "bisect" else bisection_rounds(spec, [])[0][:1]
    for trial in first:
        try:
            check_drivers(load_profile(spec.profile, trial.overrides(spec)), f"profile {spec.profile}")
        except ConfigError as exc:
            raise ConfigError(f"sweep: a trial's profile does not load ({exc}); a trial is a twin session whose "
                              "pose error and seed are the twin's scene options (drivers.ft.options.scene), so the "
                              "profile's drivers must be the twin's") from None


def _workers(client: Any) -> int:
    with contextlib.suppress(Exception):
        return len(client.scheduler_info().get("workers", {}))
    return 0


def run_sweep(spec: SweepSpec | str | Path, folder: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, on_progress: Callable[[Progress, dict[str, Any] | None], None] | None = None,
              client: Any = None, connect_timeout: float = CONNECT_TIMEOUT_S) -> SweepResult:
    """Run (or resume) the sweep ``spec`` into ``folder`` on Dask (see the module doc) and return its rows.
    ``client``: an open `distributed.Client` to use instead of making one."""
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    check_profiles(spec)  # before the folder holds the spec: a refused sweep leaves nothing to refuse its fix
    spec, out = prepare(spec, folder)
    _FOLDER[id(spec)] = out.resolve()
    table = Table(out, spec.table)
    t0 = time.monotonic()
    rows = {r["key"]: r for r in table.rows()}
    fixed = spec.design.kind != "bisect"
    total = len(trials(spec)) if fixed else _bisect_total(spec)
    progress = Progress(total=total, done=len(rows), resumed=len(rows),
                        failed=sum(1 for r in rows.values() if not r.get("ok")))
    if on_progress is not None:
        on_progress(progress, None)
    ran = 0
    n_workers = 0
    if fixed and all(t.key in rows for t in trials(spec)):  # nothing left: no cluster to start
        return SweepResult(out, read_rows(out), 0, progress.resumed, time.monotonic() - t0, 0)
    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(dask_client(scheduler, workers, connect_timeout))
        n_workers = _workers(client)
        while True:
            if fixed:
                pending = [t for t in trials(spec) if t.key not in rows]
            else:
                pending, _ = bisection_rounds(spec, rows.values())
                pending = [t for t in pending if t.key not in rows]
            if not pending:
                break
            for row in _run_batch(client, spec, pending):
                with stopping.deferred():  # a signal lands between rows, never inside one's write
                    table.append(row)
                rows[row["key"]] = row
                ran += 1
                progress.done, progress.ran = len(rows), ran
                progress.failed += 0 if row.get("ok") else 1
                if on_progress is not None:
                    on_progress(progress, row)
                stopping.check()
            if fixed:
                break
    return SweepResult(out, read_rows(out), ran, progress.resumed, time.monotonic() - t0, n_workers)


def _bisect_total(spec: SweepSpec) -> int:
    d = spec.design
    per = math.prod(len(v) for v in spec.parameters.values()) if spec.parameters else 1
    return 2 * len(d.axes) * (2 + d.steps) * per * spec.repeats


_FOLDER: dict[int, Path] = {}


def _session_folder(spec: SweepSpec, trial: Trial) -> str | None:
    """Where a kept trial's session goes (``keep_sessions``): FOLDER/sessions/row-N, on the worker's disk."""
    folder = _FOLDER.get(id(spec))
    if not spec.keep_sessions or folder is None:
        return None
    return str(folder / "sessions" / f"row-{trial.row:06d}")


def _run_batch(client: Any, spec: SweepSpec, pending: list[Trial]) -> Iterator[dict[str, Any]]:
    """Submit ``pending`` and yield each row as its task finishes; on the way out, whatever has not finished is
    cancelled."""
    from distributed import as_completed

    data = spec.model_dump(mode="json")
    futures = {client.submit(run_trial, data, t, _session_folder(spec, t), pure=False,
                             key=f"ftgrasp-{spec.name}-{t.row}-{t.key}"): t for t in pending}
    try:
        for future in as_completed(list(futures)):  # type: ignore[no-untyped-call]
            trial = futures[future]
            try:
                row: dict[str, Any] = future.result()
            except Exception as exc:  # the task itself failed (a worker lost twice, a pickling error)
                row = trial_row(spec, trial)
                row.update(ok=False, false_success=False, crashed=f"{type(exc).__name__}: {exc}"[:300])
            yield row
    finally:
        with contextlib.suppress(Exception):
            client.cancel([f for f in futures if not f.done()])


def rerun(folder: str | Path, row_number: int, out: str | Path | None = None) -> dict[str, Any]:
    """Run one row of a sweep again, in this process, keeping its session folder (``out``, default
    ``FOLDER/rerun/row-N``); returns the new row (the table is not changed)."""
    spec = folder_spec(folder)
    found = next((r for r in read_rows(folder) if int(r["row"]) == row_number), None)
    if found is None:
        raise ConfigError(f"{folder}: no row {row_number} in the sweep's table")
    trial = trial_of(spec, found)
    session_out = Path(out) if out is not None else Path(folder) / "rerun" / f"row-{row_number}"
    kept = spec.model_copy(update={"keep_sessions": True})
    return run_trial(kept.model_dump(mode="json"), trial, str(session_out))


def trial_of(spec: SweepSpec, row: dict[str, Any]) -> Trial:
    """The trial a table row was made from (the fixed designs' from the design itself, by key)."""
    if spec.design.kind != "bisect":
        for t in trials(spec):
            if t.key == row["key"]:
                return t
        raise ConfigError(f"row {row['row']} is not a trial of this sweep's design")
    probe = str(row.get("probe") or "")
    if len(probe) != 3 or probe[:2] not in spec.design.axes or probe[2] not in "+-":
        raise ConfigError(f"row {row['row']} is not a trial of this bisection (probe {probe!r})")
    axis, sign = probe[:2], 1.0 if probe[2] == "+" else -1.0
    fraction = sign * float(row.get("fraction_probe") or 0.0)
    return Trial(int(row["row"]), {axis: fraction}, {axis: fraction * spec.bounds_si()[axis]}, {},
                 int(row.get("repeat") or 0), int(row["seed"]), probe, int(row.get("round") or 0))
