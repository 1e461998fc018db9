"""The ``ftgrasp`` command line: the only place that prints or exits.

Library code raises `FtgraspError`s; here they become one-line messages on stderr with exit code 2 for
usage/profile errors and 1 for runtime faults.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import sys
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import click
import yaml

from ftgrasp import __version__, stopping  # stopping first: in the command, it handles signals from here on
from ftgrasp.errors import ConfigError, DriverError, FtgraspError, OutputError, ProfileError
from ftgrasp.profile import DEFAULT_PROFILE, Profile, load_profile

F = TypeVar("F", bound=Callable[..., Any])


class _FlowListDumper(yaml.SafeDumper):
    """Writes short lists of scalars inline (``xyz: [0 mm, 0 mm, 162.4 mm]``) so profiles stay readable."""


def _represent_list(dumper: yaml.SafeDumper, data: Any) -> yaml.Node:
    flow = all(not isinstance(v, dict | list | tuple) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowListDumper.add_representer(list, _represent_list)
_FlowListDumper.add_representer(tuple, _represent_list)


#: The longest error line printed: a message that quotes what a user wrote is cut there, never a megabyte.
MAX_ERROR_LINE = 300


def one_line(message: str, limit: int = MAX_ERROR_LINE) -> str:
    """``message`` as one line (its lines joined by "; ") of at most ``limit`` characters."""
    text = "; ".join(part.strip() for part in str(message).splitlines() if part.strip())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class FtgraspClickError(click.ClickException):
    """An `FtgraspError` on its way out: message and exit code preserved."""

    def __init__(self, exc: FtgraspError) -> None:
        super().__init__(str(exc))
        self.exit_code = exc.exit_code  # type: ignore[misc]

    def show(self, file: Any = None) -> None:
        kind = "error" if self.exit_code == 2 else "fault"  # README, exit codes: error 2, fault 1
        click.echo(f"ftgrasp: {kind}: {one_line(self.format_message())}", err=True)


class FtgraspUsageError(click.UsageError):
    """A click usage error (an unknown option, a missing argument, a value out of range) in ftgrasp's one-line
    form, with the command whose ``--help`` says more, instead of click's usage block."""

    def __init__(self, exc: click.UsageError) -> None:
        super().__init__(exc.format_message(), exc.ctx)  # exit code 2, as every usage error

    def show(self, file: Any = None) -> None:
        where = f" (see `{self.ctx.command_path} --help`)" if self.ctx is not None else ""
        click.echo(f"ftgrasp: error: {one_line(self.format_message(), 300)}{where}", err=True)


def _usage(exc: click.UsageError) -> click.UsageError:
    # click's "no arguments: show the help" is a usage error too; that one stays the help text.
    if isinstance(exc, click.exceptions.NoArgsIsHelpError | FtgraspUsageError):
        return exc
    return FtgraspUsageError(exc)


def warn(line: str) -> None:
    """A warning for people, on stderr, in ftgrasp's one-line form."""
    click.echo(f"ftgrasp: warning: {one_line(line)}", err=True)


def profile_options(func: F) -> F:
    """``--profile`` and ``--set`` for every command that loads a profile."""
    func = click.option("--set", "overrides", multiple=True, metavar="KEY.PATH=VALUE",
                        help="override one profile value, e.g. --set motions.approach.speed='3.6 mm/s'")(func)
    func = click.option("--profile", "-p", "profile_name", default=DEFAULT_PROFILE, show_default=True,
                        metavar="NAME|FILE", help="a shipped profile name or a YAML file")(func)
    return func


def _load(profile_name: str, overrides: tuple[str, ...]) -> Profile:
    return load_profile(profile_name, list(overrides))


class FiniteRange(click.FloatRange):
    """click's FloatRange, refusing NaN (which compares false with both bounds, so FloatRange lets it through)."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        out = super().convert(value, param, ctx)
        if out is not None and not math.isfinite(out):
            self.fail(f"{value!r} is not a finite number of seconds", param, ctx)
        return out


class StoppedExit(click.ClickException):
    """A signal that stopped a command outside any session: its one line, exit 1 (a session records its own)."""

    exit_code = 1

    def __init__(self, exc: stopping.Stopped) -> None:
        super().__init__(str(exc))

    def show(self, file: Any = None) -> None:
        click.echo(f"ftgrasp: fault: {self.format_message()}", err=True)


class FtgraspGroup(click.Group):
    """A click group that turns `FtgraspError`s from any subcommand into clean exits, and click's usage errors
    (its own options' and every subcommand's) into ftgrasp's one-line form. Its subgroups are FtgraspGroups."""

    group_class = type

    def make_context(self, info_name: str | None, args: list[str], parent: click.Context | None = None,
                     **extra: Any) -> click.Context:
        try:
            return super().make_context(info_name, args, parent, **extra)
        except click.UsageError as exc:
            raise _usage(exc) from exc

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except FtgraspError as exc:
            raise FtgraspClickError(exc) from exc
        except click.UsageError as exc:
            raise _usage(exc) from exc
        except stopping.Stopped as exc:  # before a session opened (a command's imports): click would say "Aborted!"
            raise StoppedExit(exc) from exc
        except BrokenPipeError:  # the reader of stdout went away (`| head`): nothing more to say, to anyone
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
            raise SystemExit(1) from None
        except OSError as exc:  # a figure, a table, a report that cannot be written: a full disk, a folder in the way
            where = f"{exc.filename}" if exc.filename else "an output file"
            raise FtgraspClickError(OutputError(f"cannot write {where}: {exc.strerror or exc}")) from exc


@click.group(cls=FtgraspGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="ftgrasp")
def cli() -> None:
    """Force-accommodation grasp controller with a wrist F/T sensor (thesis: Greiner, MIT; JPL Telerobot Testbed)."""


@cli.command("drivers")
def drivers_cmd() -> None:
    """List every registered driver, its role, and whether it can load here."""
    from ftgrasp.registry import describe

    infos = describe()
    if not infos:
        click.echo("no drivers registered")
        return
    width = max(len(i.name) for i in infos)
    for info in infos:
        status = "ok" if info.loadable else f"cannot load: {info.problem}"
        click.echo(f"{info.name:<{width}}  {info.role or '?':<7}  {info.origin:<9}  {status}")


@cli.group("profile")
def profile_group() -> None:
    """Show or check parameter profiles."""


@profile_group.command("show")
@click.argument("name", required=False, default=DEFAULT_PROFILE, metavar="[NAME|FILE]")
@click.option("--set", "overrides", multiple=True, metavar="KEY.PATH=VALUE", help="override one value")
@click.option("--si", is_flag=True, help="plain SI numbers instead of quantities with units")
@click.option("--drivers", "with_drivers", is_flag=True,
              help="also every driver option with its default, as each driver reads it (loads the drivers)")
def profile_show(name: str, overrides: tuple[str, ...], si: bool, with_drivers: bool) -> None:
    """Print the fully resolved profile (extends and overrides applied), with units."""
    profile = _load(name, overrides)
    data = profile.dump(units=not si)
    if with_drivers:
        from ftgrasp.profile import as_written
        from ftgrasp.registry import driver_options

        for role, _, options in driver_options(profile, name):
            shown = options.model_dump(mode="json", context={"units": not si})
            if not si:  # each in the unit it was written in, as the profile's own keys
                as_written(shown, options.model_dump(mode="json"), profile.written_units, ("drivers", role, "options"))
            data["drivers"][role]["options"] = shown
    click.echo(yaml.dump(data, Dumper=_FlowListDumper, sort_keys=False, allow_unicode=True, width=110), nl=False)


@profile_group.command("check")
@click.argument("file", metavar="FILE")
@click.option("--set", "overrides", multiple=True, metavar="KEY.PATH=VALUE", help="override one value")
def profile_check(file: str, overrides: tuple[str, ...]) -> None:
    """Validate a profile, including each driver's name and options, without opening any device."""
    from ftgrasp.registry import check_drivers

    profile = _load(file, overrides)
    lines = [f"  {role:<8} {driver}" for role, driver in check_drivers(profile, file)]
    for line in profile.widened():
        warn(f"{file}: {line}")
    click.echo(f"{file}: ok ({profile.name}, period {profile.loop.period * 1e3:g} ms)")
    for line in lines:
        click.echo(line)


def _tare_state(profile: Profile) -> tuple[dict[str, Any] | None, str]:
    """The tare kept for the profile's sensor, as data and as a line ("tare: none kept ..." when there is none)."""
    from ftgrasp.tare import describe_age, load_tare

    try:
        tare = load_tare(profile)
    except ConfigError as exc:
        return None, f"tare: unreadable ({exc})"
    if tare is None:
        return None, "tare: none kept (`ftgrasp tare` takes one)"
    force = ", ".join(f"{v:.3f}" for v in tare.bias[:3])
    return tare.as_dict(), f"tare: kept {describe_age(tare.age())} ago (force [{force}] N; contact checked against " \
                           f"{tare.check})"


@cli.command("check")
@profile_options
@click.option("--seconds", type=FiniteRange(min=0.05, max=3600), default=2.0, show_default=True,
              help="how long to measure the F/T sensor")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def check_cmd(profile_name: str, overrides: tuple[str, ...], seconds: float, as_json: bool) -> None:
    """Open each configured driver (moving nothing): identity, F/T sample rate and noise, arm and gripper state."""
    from dataclasses import asdict

    from ftgrasp.check import check_profile
    from ftgrasp.registry import require_consistent

    profile = _load(profile_name, overrides)
    require_consistent(profile)
    for line in profile.widened():
        warn(f"{profile.name}: {line}")
    reports = check_profile(profile, seconds=seconds)
    ok = all(r.ok for r in reports)
    tare, tare_line = _tare_state(profile)
    if as_json:
        click.echo(json.dumps({"ok": ok, "profile": profile.name, "roles": [asdict(r) for r in reports],
                               "tare": tare}))
    else:
        for r in reports:
            click.echo(f"{r.role:<8} {r.driver:<16} {'ok' if r.ok else 'FAILED'}")
            for key, value in {**r.identity, **r.measured}.items():
                if key != "driver":
                    click.echo(f"    {key}: {value}")
            if r.problem:
                click.echo(f"    problem: {r.problem}")
            if r.role == "ft":
                click.echo(f"    {tare_line}")
    if not ok:
        bad = max((r for r in reports if not r.ok), key=lambda r: r.exit_code)
        error = DriverError(f"check failed for {bad.role} ({bad.driver}): {bad.problem}")
        error.exit_code = max(1, bad.exit_code)
        raise FtgraspClickError(error)


@cli.command("monitor")
@profile_options
@click.option("--seconds", type=FiniteRange(min=0.05), default=None,
              help="stop after this long (default: until q or Ctrl-C)")
def monitor_cmd(profile_name: str, overrides: tuple[str, ...], seconds: float | None) -> None:
    """Live wrench display of the F/T sensor (keys: b bias, u unbias, q quit). Nothing moves."""
    from rich.console import Console

    from ftgrasp.monitor import monitor

    profile = _load(profile_name, overrides)
    last = monitor(profile, Console(), seconds=seconds)
    rates = ", ".join(f"{name} {last[k]:.1f} Hz" for name, k in (("sensor", "rate_hz"), ("redraw", "redraw_hz"))
                      if last[k] is not None)
    click.echo(f"{last['samples']} samples in {last['seconds']:g} s" + (f" ({rates})" if rates else ""))


@cli.command("emulate", context_settings={"ignore_unknown_options": True, "allow_interspersed_args": False})
@click.argument("device")
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def emulate_cmd(device: str, args: tuple[str, ...]) -> None:
    """Play a device over its own wire format so a profile can be tried with no hardware.

    DEVICE is one of the registered emulators (ft300, atican, ...); the options after it are the emulator's own
    (`ftgrasp emulate ft300 --help`). It prints how to point a profile at it and runs until Ctrl-C.
    """
    from ftgrasp.registry import emulator_main

    main_fn = emulator_main(device)
    try:
        code = main_fn(list(args))
    except KeyboardInterrupt:
        code = 0
    except (ValueError, OverflowError, ZeroDivisionError) as exc:  # an option value the emulator cannot take
        raise ConfigError(f"emulate {device}: {one_line(str(exc) or type(exc).__name__, 200)}; see `ftgrasp "
                          f"emulate {device} --help`") from None
    if code:
        raise SystemExit(code)


_SCENE_AXES = ("dx", "dy", "dz", "rx", "ry", "rz")


def run_options(func: F) -> F:
    """Options of every command that moves the arm: records, JSON, and what a simulated cell stages."""
    func = click.option("--gui", is_flag=True, help="simulated cell: open its window to watch")(func)
    func = click.option("--seed", type=int, default=None,
                        help="simulated cell: draw the fixture's pose error at random (the twin: per axis within "
                             "± error_fraction × Table 3.1)")(func)
    for axis in reversed(_SCENE_AXES):
        letter = axis[1].upper()
        what = f"position error along {letter}" if axis[0] == "d" else f"rotation error about {letter}"
        example = "3mm" if axis[0] == "d" else "2deg"
        func = click.option(f"--{axis}", axis, default=None, metavar="QTY",
                            help=f"simulated cell: the fixture's {what}, with a unit (e.g. {example})")(func)
    func = click.option("--scene", default=None, metavar="NAME",
                        help="simulated cell: the scene to stage (the twin: lug, pin, block)")(func)
    return _cell_options(func, gui=False)


def _cell_options(func: F, gui: bool = True) -> F:
    """Options of every command that opens the cell: records, JSON (and the twin's window, unless the caller has
    put it with its scene options)."""
    if gui:
        func = click.option("--gui", is_flag=True, help="simulated cell: open its window to watch")(func)
    func = click.option("--json", "as_json", is_flag=True, help="print one JSON object with the results")(func)
    # A plain string: the session proves the folder usable before any device opens (`ftgrasp.record.check_out`),
    # and refuses a file, an unwritable folder or '' in one line, exit 2.
    func = click.option("--out", default=None, metavar="DIR",
                        help="folder for session records [profile record.out, default sessions/]")(func)
    return profile_options(func)


def _scenario(kw: dict[str, Any], seated: bool = False) -> Any:
    """The `ftgrasp.hal.Scenario` the command line asks for (which refuses a pose error without its unit)."""
    from ftgrasp.hal import Scenario
    from ftgrasp.units import shown

    seed = kw.get("seed")
    # The scenario refuses a negative seed; the drivers' seeds are 32-bit (what a lab writes down and repeats).
    if seed is not None and seed >= 2**32:
        raise ConfigError(f"--seed {shown(seed)}: a seed is a whole number from 0 to {2**32 - 1}")
    scene = kw.get("scene")
    if scene is not None and (len(scene) > 80 or not scene.isprintable()):
        raise ConfigError(f"--scene {shown(scene)}: expected a scene name (the twin: lug, pin, block)")
    error = {axis: str(kw[axis]).strip() for axis in _SCENE_AXES if kw.get(axis) is not None}
    for axis, text in error.items():
        if len(text) > 80:
            raise ConfigError(f"--{axis} {shown(text)}: expected a quantity with its unit, e.g. 3mm or 2deg")
    return Scenario(scene=scene, error=error, seed=seed, seated=seated)


def _run_profile(kw: dict[str, Any], seated: bool = False) -> Profile:
    """The profile with the command line's overrides and, on a simulated cell, the scenario its drivers stage.

    The scene options and ``--gui`` are offered by drivers that declare them (`Driver.scenario_overrides`,
    `Driver.has_gui`); a profile of real devices refuses them. ``seated`` (release) is staged where a driver
    can stage it, and on a real cell the arm starts where it is."""
    from ftgrasp.registry import driver_class

    profile = _load(kw["profile_name"], kw["overrides"])
    for line in profile.widened():
        warn(f"{profile.name}: {line}")
    scenario = _scenario(kw, seated)
    classes = []
    for role in ("ft", "arm", "gripper"):
        settings = getattr(profile.drivers, role)
        if settings is not None:
            try:
                classes.append(driver_class(settings.driver, role))
            except FtgraspError as exc:
                raise ProfileError(f"{profile.name}: drivers.{role}.driver: {exc}") from None
    names = ", ".join(getattr(profile.drivers, r).driver for r in ("ft", "arm", "gripper")
                      if getattr(profile.drivers, r) is not None)
    if kw.get("gui") and not any(cls.has_gui for cls in classes):
        raise ConfigError(f"--gui opens a simulated cell's window, and profile {profile.name!r} drives {names}, "
                          "which have none; use --profile twin")
    if not scenario:
        return profile
    staged = [cls.scenario_overrides(scenario) for cls in classes]
    if all(o is None for o in staged):
        if scenario.scene is None and not scenario.error and scenario.seed is None:
            return profile  # only the seated start: a real cell starts where the arm is
        raise ConfigError(f"the scene options stage a simulated cell, and profile {profile.name!r} drives {names}, "
                          "which stage none; use --profile twin")
    if scenario.scene is not None or scenario.error or scenario.seed is not None:
        scene_only = type(scenario)(scene=scenario.scene, error=scenario.error, seed=scenario.seed)
        if not any(cls.scenario_overrides(scene_only) for cls in classes):
            raise ConfigError(f"the scene options stage a simulated cell's scene, and no driver of profile "
                              f"{profile.name!r} ({names}) stages one; use --profile twin")
    extra = [line for o in staged if o for line in o]
    return _load(kw["profile_name"], (*kw["overrides"], *extra))


def _run(command: str, kw: dict[str, Any], body: Callable[[Any], list[Any]], goal: str | None = None,
         seated: bool = False) -> None:
    """Open a session, run ``body(session)`` (a strategy returning StepResults) under the live view, then write
    the summary and figures and exit 0 (every step ok, ending with ``goal``), 1 (a failed step or a fault)."""
    from ftgrasp.errors import SafetyFault
    from ftgrasp.report import Report
    from ftgrasp.session import Session

    try:
        profile = _run_profile(kw, seated)
        session = Session(profile, command, out=kw["out"], gui=kw["gui"])
        report = Report(session)
        view = _live_view(profile, command, kw["as_json"])
        steps: list[Any] = []
        # The session turns a signal into a recorded fault (SafetyFault) from the moment it opens.
        with contextlib.suppress(SafetyFault), session:
            if view is not None:
                session.observers.append(view.observe)
            with view if view is not None else contextlib.nullcontext():
                steps = body(session)
            report.measure()
        with stopping.deferred():
            # After a fault the body returned nothing: the steps it finished before it, with their evidence.
            summary, lines = report.finish(steps or list(session.steps), goal)
    except stopping.Stopped as stop:  # before the session opened: nothing moved, nothing is recorded
        raise _stopped(stop) from None
    _finish(summary, kw["as_json"], lines, session.folder, figures=profile.record.figures)


def _stopped(stop: BaseException) -> SystemExit:
    """A signal before any session opened (start-up, the profile being loaded): one line; raise what this
    returns to exit 1."""
    click.echo(f"ftgrasp: fault: {stop}", err=True)
    return SystemExit(1)


def _by_signal(summary: dict[str, Any]) -> str | None:
    """The signal that stopped the run (``SIGINT``, ``SIGTERM``), if one did."""
    fault = summary.get("fault") or {}
    evidence = fault.get("evidence") or {}
    signame = evidence.get("signal") if isinstance(evidence, dict) else None
    return str(signame) if signame else None


def _live_view(profile: Profile, command: str, as_json: bool) -> Any:
    """The rich live view on a terminal (None when printing JSON or when the view is not available)."""
    if as_json:
        return None
    try:
        from ftgrasp.liveview import LiveView
    except ImportError:  # pragma: no cover - the view ships with the package
        return None
    return LiveView(profile, command)


def _figures(folder: Any, lines: list[str]) -> list[str]:
    """Write the session's figures; a figure that cannot be drawn is a warning line, not a failed run.

    A signal while they are drawn is not such a failure: `ftgrasp.stopping.Stopped` is no ``Exception`` and
    ends the drawing at once (`_finish` records it)."""
    try:
        from ftgrasp.plot import write_figures

        return [str(p) for p in write_figures(folder)]
    except Exception as exc:
        lines.append(f"figures: not written ({exc}); try `ftgrasp plot {folder}`")
        return []


def _finish(summary: dict[str, Any], as_json: bool, lines: list[str], folder: Any = None,
            figures: bool = False) -> None:
    """Draw the figures (``figures``; not after a stop by a signal), write ``summary.json`` into ``folder``,
    print the outcome and exit: 0 on success, 1 on a failed step or a fault.

    The session has closed its drivers by now, so a signal here moves nothing: it stops the figures at once and
    is recorded as the run's fault (an event and the summary). Once the figures are done, further signals only
    set the flag, so the summary and the one line still come out. A summary that cannot be written is a fault
    too: one line, exit 1."""
    from ftgrasp.record import RecordError, append_event, finite, write_json

    if folder is not None and figures and _by_signal(summary) is None:
        try:
            stopping.check()
            summary["figures"] = _figures(folder, lines)
        except stopping.Stopped:
            pass  # the flag is set; recorded below
    late_fault = False
    with stopping.deferred():
        signum = stopping.requested()
        if signum is not None and not summary.get("fault"):  # it came after the session closed
            name = stopping.signal_name(signum)
            summary["fault"] = {"message": f"stopped by {name}", "type": "Interrupted",
                                "evidence": {"signal": name}}
            summary["ok"] = False
            if folder is not None:
                with contextlib.suppress(RecordError):
                    append_event(folder, "fault", None, **summary["fault"])
                late_fault = True
        if folder is not None and figures and "figures" not in summary and _by_signal(summary) is not None:
            lines.append(f"figures: not drawn after the stop; `ftgrasp plot {folder}` draws them")
        problem = None
        if folder is not None:
            try:
                write_json(folder / "summary.json", summary)
                if late_fault:  # the MCAP was written at the close, before this fault: again, with it
                    from ftgrasp.mcaplog import write_mcap

                    write_mcap(folder)
            except RecordError as exc:
                problem = exc
                if not summary.get("fault"):
                    summary["fault"] = {"message": str(exc), "type": type(exc).__name__, "evidence": exc.evidence}
                    summary["ok"] = False
                    problem = None
                else:
                    summary["record_error"] = str(exc)
        if as_json:
            click.echo(json.dumps(finite(summary), default=str, allow_nan=False))
        else:
            for line in lines:
                click.echo(line)
            if summary.get("folder"):
                click.echo(f"session: {summary['folder']}")
        fault = summary.get("fault")
        if fault:
            if not as_json:
                also = f"; {problem}" if problem is not None and str(problem) != fault["message"] else ""
                click.echo(f"ftgrasp: fault: {fault['message']}{also}", err=True)
            raise SystemExit(1)
        if not summary.get("ok"):
            raise SystemExit(1)


@cli.command("approach")
@run_options
def approach_cmd(**kw: Any) -> None:
    """Bias, approach along the tool Z axis until contact (translational accommodation), then relieve."""
    from ftgrasp.strategy.approach import approach
    from ftgrasp.strategy.grasp import after_opening

    def body(session: Any) -> list[Any]:
        return after_opening(session, approach)

    _run("approach", kw, body)


@cli.command("level")
@run_options
def level_cmd(**kw: Any) -> None:
    """Approach, identify the contact point, relieve, and rotate about it until the finger bottoms are flush."""
    from ftgrasp.strategy.grasp import after_opening
    from ftgrasp.strategy.level import level

    def body(session: Any) -> list[Any]:
        return after_opening(session, level)

    _run("level", kw, body, goal="level")


@cli.command("grasp")
@run_options
def grasp_cmd(**kw: Any) -> None:
    """The grasp from the approach point: open, approach, level, check, close with force feedback, center,
    verify (finger opening, settled wrench, plausible pose). Exit 0 only when the lug is seated."""
    from ftgrasp.strategy.grasp import grasp

    _run("grasp", kw, grasp, goal="verify")


@cli.command("release")
@run_options
def release_cmd(**kw: Any) -> None:
    """Open the fingers, back off along −Z of the tool and depart to the approach point above the lug.

    On a simulated cell the arm starts seated on the lug with the fingers closed (the twin's lug scene)."""
    from ftgrasp.strategy.grasp import release

    _run("release", kw, release, goal="depart", seated=True)


@cli.command("plot")
@click.argument("session", type=click.Path(path_type=str), metavar="SESSION")
@click.option("--json", "as_json", is_flag=True, help='print one JSON object {"figures": [paths]}')
def plot_cmd(session: str, as_json: bool) -> None:
    """Write PNG figures of a session folder into it: force, torques, tilt (if anything rotated), path.

    SESSION is a folder a run printed as `session: ...`. A missing folder or one without ticks.csv exits 2.
    """
    from pathlib import Path

    from ftgrasp.plot import write_figures

    # write_figures checks that SESSION exists and is a folder (not click.Path(exists=True, file_okay=False),
    # whose usage error spans several lines): a ConfigError becomes one `ftgrasp: error:` line, exit 2.
    figures = write_figures(Path(session))
    if as_json:
        click.echo(json.dumps({"figures": [str(f) for f in figures]}))
    else:
        for f in figures:
            click.echo(str(f))


@cli.command("export")
@click.argument("session", type=click.Path(path_type=str), metavar="SESSION")
@click.option("--mcap", "mcap", is_flag=True, help="write the session as an MCAP file (for Foxglove)")
@click.option("-o", "--output", type=click.Path(path_type=str), default=None,
              help="the file to write (default: SESSION/session.mcap)")
@click.option("--json", "as_json", is_flag=True, help='print one JSON object {"mcap": path, "messages": {...}}')
def export_cmd(session: str, mcap: bool, output: str | None, as_json: bool) -> None:
    """Write a session folder's record in another format: --mcap, the MCAP file a session writes when it closes
    (for a session killed before its close, or recorded before MCAP).

    SESSION is a folder a run printed as `session: ...`. A missing folder or one without ticks.csv exits 2.
    """
    from pathlib import Path

    from ftgrasp.mcaplog import read_counts, write_mcap
    from ftgrasp.record import check_session_folder

    if not mcap:
        raise click.UsageError("say which format: --mcap (the one export writes)")
    from ftgrasp.record import read_session

    check_session_folder(Path(session))
    skipped = read_session(Path(session)).skipped
    if skipped:
        warn(f"{session}: {skipped} row{'s' if skipped != 1 else ''} of ticks.csv could not be read (torn or "
             f"garbled) and {'are' if skipped != 1 else 'is'} left out of the MCAP")
    path = write_mcap(Path(session), output)
    counts = read_counts(path)
    if as_json:
        click.echo(json.dumps({"mcap": str(path), "messages": counts}))
    else:
        click.echo(f"mcap: {path} ({sum(counts.values())} messages on {len(counts)} channels)")


@cli.command("tare")
@_cell_options
@click.option("--forget", is_flag=True, help="forget the tare kept for the profile's sensor (nothing opens)")
def tare_cmd(forget: bool, **kw: Any) -> None:
    """Bias the F/T sensor at rest and keep it for the commands after this one (check, monitor and the sessions
    show its age; move starts from it). Refused while the arm moves or the sensor is in contact."""
    from ftgrasp.strategy.tare import tare_step
    from ftgrasp.tare import forget_tare, store_path

    if forget:
        profile = _load(kw["profile_name"], kw["overrides"])
        had = forget_tare(profile)
        if kw["as_json"]:
            click.echo(json.dumps({"forgotten": had, "file": str(store_path())}))
        else:
            click.echo(f"tare: {'forgotten' if had else 'none was kept'} for {profile.drivers.ft.driver} "
                       f"({store_path()})")
        return

    def body(session: Any) -> list[Any]:
        return [tare_step(session)]

    _run("tare", {**kw, **dict.fromkeys(_SCENE_AXES), "scene": None, "seed": None}, body, goal="tare")


@cli.command("move")
@_cell_options
@click.argument("name", required=False, metavar="[NAME]")
@click.option("--dx", default=None, metavar="QTY", help="relative step along the tool's X, with a unit (e.g. 10mm)")
@click.option("--dy", default=None, metavar="QTY", help="relative step along the tool's Y, with a unit")
@click.option("--dz", default=None, metavar="QTY", help="relative step along the tool's Z, with a unit")
@click.option("--rx", default=None, metavar="QTY", help="relative turn about the tool's X, with a unit (e.g. 2deg)")
@click.option("--ry", default=None, metavar="QTY", help="relative turn about the tool's Y, with a unit")
@click.option("--rz", default=None, metavar="QTY", help="relative turn about the tool's Z, with a unit")
def move_cmd(name: str | None, dx: str | None, dy: str | None, dz: str | None, rx: str | None, ry: str | None,
             rz: str | None, **kw: Any) -> None:
    """A guarded position move of the tool: to the profile's pose NAME (poses.NAME, e.g. home, approach), or by
    a relative step in the tool frame (--dz 10mm --rz 2deg). It stops on an unexpected force
    (motions.move.guard_force, guard_torque) and is refused beyond limits.workspace."""
    from ftgrasp.hal import require_unit
    from ftgrasp.strategy.move import move, named_pose, relative_target
    from ftgrasp.units import to_si

    steps = {"dx": dx, "dy": dy, "dz": dz, "rx": rx, "ry": ry, "rz": rz}
    given = {k: v for k, v in steps.items() if v is not None}
    if name is None and not given:
        raise click.UsageError("say where: a pose NAME of the profile (e.g. home), or a step such as --dz 10mm")
    if name is not None and given:
        raise click.UsageError(f"either a pose NAME or a relative step, not both ({name} and "
                               f"{', '.join('--' + k for k in given)})")
    for k, text in given.items():
        require_unit(k, text)
    step = tuple(to_si(steps[k], "length" if k[0] == "d" else "angle", f"--{k}") if steps[k] is not None else 0.0
                 for k in ("dx", "dy", "dz", "rx", "ry", "rz"))

    def body(session: Any) -> list[Any]:
        target = named_pose(session, name) if name is not None else relative_target(session, step)  # type: ignore[arg-type]
        return move(session, target)

    _run("move", {**kw, **dict.fromkeys(_SCENE_AXES), "scene": None, "seed": None}, body, goal="move")


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """Warnings (e.g. SCHED_FIFO refused) as one line for people, not a source location."""
    click.echo(f"ftgrasp: warning: {message}", err=True)


@cli.command("calibrate")
@run_options
@click.option("--output", "-o", type=click.Path(dir_okay=False), default="payload.yaml", show_default=True,
              help="payload file to write (use it with `payload: {file: ...}` in a profile)")
def calibrate_cmd(output: str, **kw: Any) -> None:
    """Identify the payload (mass, centre of mass, sensor offsets) by turning the tool through several poses."""
    import os
    import tempfile
    from pathlib import Path

    from ftgrasp.errors import SafetyFault
    from ftgrasp.report import Report
    from ftgrasp.session import Session
    from ftgrasp.strategy.calibrate import Calibration, calibrate, check_output

    try:
        profile = _run_profile(kw)
        as_json = kw["as_json"]
        check_output(Path(output))
        # Prove the payload file writable before the arm moves, by doing what writing it needs: a file created
        # and removed beside it (which a permission test cannot tell for /proc, a read-only mount or root), and
        # an existing file opened for writing without changing it.
        target = Path(output).expanduser()
        try:
            fd, probe = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".probe")
            os.close(fd)
            os.unlink(probe)
            if target.exists():
                with open(target, "a"):
                    pass
        except OSError as exc:
            raise ConfigError(f"cannot write the payload file {output}: {exc.strerror or exc}; "
                              "choose another -o") from exc
        session = Session(profile, "calibrate", out=kw["out"], gui=kw["gui"])
        report = Report(session)
        result: Calibration | None = None
        with contextlib.suppress(SafetyFault), session:
            result = calibrate(session, Path(output))
        with stopping.deferred():
            summary = report.summary()
    except stopping.Stopped as stop:  # before the session opened: nothing moved, nothing is recorded
        raise _stopped(stop) from None
    lines: list[str] = []
    if result is not None:
        f = result.fit
        summary["payload"] = {"mass_kg": f.mass, "com_m": list(f.com), "force_offset_N": list(f.force_offset),
                              "torque_offset_Nm": list(f.torque_offset), "force_rms_N": f.force_rms,
                              "torque_rms_Nm": f.torque_rms, "condition": f.condition, "mass_std_kg": f.mass_std,
                              "com_std_m": list(f.com_std), "file": str(result.file)}
        lines = [f"mass {f.mass:.4f} kg (± {f.mass_std:.4f}), centre of mass "
                 f"({', '.join(f'{v * 1e3:.2f}' for v in f.com)}) mm in the sensor frame",
                 f"residual {f.force_rms:.3f} N, {f.torque_rms:.4f} N*m over {f.n_poses} poses; "
                 f"condition number {f.condition:.1f}",
                 f"written: {result.file}"]
    _finish(summary, as_json, lines, session.folder)


class _SweepGroup(click.Group):
    """``ftgrasp sweep SPEC.yaml`` runs a sweep; ``ftgrasp sweep rerun|report ...`` are its other commands."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


@cli.group("sweep", cls=_SweepGroup)
def sweep_group() -> None:
    """Many twin sessions over a design of experiments (pose errors, profile values) on Dask, resumable:
    `ftgrasp sweep SPEC.yaml`, `ftgrasp sweep rerun DIR ROW`, `ftgrasp sweep report DIR`."""


def _sweep_lines(summary: dict[str, Any], folder: Any) -> list[str]:
    lines = [f"sweep {summary['name']}: {summary['trials']} trials, {summary['success']} succeeded "
             f"({100 * (summary['success_rate'] or 0):.1f} %), {summary['false_success']} false successes, "
             f"{summary['crashed']} crashed"]
    if summary["failed_steps"]:
        lines.append("unsuccessful, by step: " + ", ".join(f"{k} {v}" for k, v in summary["failed_steps"].items()))
    for axis, t in (summary.get("tolerances") or {}).items():
        lines.append(f"tolerance {axis}: +{t['+']['value']} / -{t['-']['value']} {t['unit']} "
                     f"(Table 3.1: {t['table_3_1']} {t['unit']})")
    lines += [f"figure: {f}" for f in summary.get("figures", [])]
    lines.append(f"folder: {folder}")
    return lines


def _progress_printer(stream: Any = None) -> Callable[[Any, dict[str, Any] | None], None]:
    """A progress display: a rich bar on a terminal, else a line every twentieth of the sweep."""
    import sys

    if stream is None:
        stream = sys.stderr
    isatty = getattr(stream, "isatty", None)
    if callable(isatty) and isatty():
        from rich.console import Console
        from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as Bar

        bar = Bar(TextColumn("sweep"), BarColumn(), TextColumn("{task.completed}/{task.total} done"),
                  TextColumn("{task.fields[failed]} failed"), TextColumn("{task.fields[rate]:.1f} trials/min"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=Console(file=stream), transient=False)
        task: list[Any] = []

        def show(p: Any, row: dict[str, Any] | None) -> None:
            if not task:
                bar.start()
                task.append(bar.add_task("sweep", total=p.total, completed=p.done, failed=p.failed, rate=0.0))
            bar.update(task[0], completed=p.done, failed=p.failed, rate=p.rate_per_min)
            if p.done >= p.total:
                bar.stop()

        return show

    step = 1

    def line(p: Any, row: dict[str, Any] | None) -> None:
        nonlocal step
        if row is None:
            step = max(1, (p.total - p.done) // 20)
            if p.resumed:
                click.echo(f"sweep: resuming, {p.resumed} of {p.total} trials already done", file=stream)
            return
        if p.ran % step == 0 or p.done >= p.total:
            click.echo(f"sweep: {p.done}/{p.total} done, {p.failed} failed, {p.rate_per_min:.1f} trials/min",
                       file=stream)

    return line


@sweep_group.command("run")
@click.argument("spec_file", metavar="SPEC.yaml", type=click.Path(dir_okay=False, path_type=str))
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=str), default=None,
              help="the sweep's folder (default sweeps/NAME); run again to resume")
@click.option("--scheduler", metavar="tcp://HOST:8786", default=None,
              help="an existing Dask cluster's scheduler (default: a local cluster)")
@click.option("--workers", type=click.IntRange(min=1, max=1024), default=None,
              help="local cluster: worker processes [every core]")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object with the sweep's figures")
def sweep_run(spec_file: str, out: str | None, scheduler: str | None, workers: int | None, as_json: bool) -> None:
    """Run (or resume) the sweep SPEC.yaml: one twin session per trial, rows appended as trials finish."""
    from pathlib import Path

    from ftgrasp.sweep import load_spec, run_sweep, write_report

    spec = load_spec(spec_file)
    folder = Path(out) if out is not None else Path("sweeps") / spec.name
    result = run_sweep(spec, folder, scheduler=scheduler, workers=workers, on_progress=_progress_printer())
    with stopping.deferred():
        summary = write_report(result.folder, spec)
    summary.update(folder=str(result.folder), ran=result.ran, resumed=result.resumed,
                   wall_s=round(result.wall_s, 2), workers=result.workers,
                   trials_per_min=round(60.0 * result.ran / result.wall_s, 2) if result.wall_s > 0 else None)
    click.echo(json.dumps(summary, default=str) if as_json else "\n".join(_sweep_lines(summary, result.folder)))
    for missing in summary.get("figures_not_written", []):
        click.echo(f"ftgrasp: warning: figure not written: {missing}; `ftgrasp sweep report {result.folder}` "
                   "draws it again", err=True)
    if summary.get("crashed"):  # not a grasp's outcome: the trial itself could not run
        first = next((r for r in result.rows if r.get("crashed")), {})
        click.echo(f"ftgrasp: fault: {summary['crashed']} of {summary['trials']} trials crashed (row "
                   f"{first.get('row')}: {one_line(str(first.get('crashed')), 200)}); `ftgrasp sweep rerun "
                   f"{result.folder} {first.get('row')}` runs it again on its own", err=True)
        raise SystemExit(1)
    if summary["false_success"]:
        click.echo(f"ftgrasp: fault: {summary['false_success']} false successes (rows "
                   f"{', '.join(map(str, summary['false_success_rows'][:10]))}): reported done, not so in truth",
                   err=True)
        raise SystemExit(1)


@sweep_group.command("rerun")
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=str))
@click.argument("row", type=click.IntRange(min=0))
@click.option("--json", "as_json", is_flag=True, help="print the new row as one JSON object")
def sweep_rerun(folder: str, row: int, as_json: bool) -> None:
    """Run row ROW of the sweep in DIR again, on its own, keeping its session (DIR/rerun/row-ROW)."""
    from ftgrasp.sweep import folder_spec, rerun
    from ftgrasp.sweep.run import trial_of
    from ftgrasp.sweep.table import read_rows

    spec = folder_spec(folder)
    old = next((r for r in read_rows(folder) if int(r["row"]) == row), None)
    if old is not None:
        click.echo(f"row {row}: {trial_of(spec, old).command_line(spec)}", err=True)
    new = rerun(folder, row)
    if as_json:
        click.echo(json.dumps(new, default=str))
        return
    keys = ("ok", "true_ok", "failed_step", "reason", "fault", "seat_position_mm", "seat_rotation_deg", "wall_s")
    click.echo(f"row {row} again: " + ", ".join(f"{k} {new.get(k)}" for k in keys if new.get(k) is not None))
    if old is not None and (bool(old.get("ok")), old.get("true_ok")) != (bool(new.get("ok")), new.get("true_ok")):
        click.echo(f"the table has: ok {old.get('ok')}, true_ok {old.get('true_ok')}")


@sweep_group.command("report")
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=str))
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def sweep_report(folder: str, as_json: bool) -> None:
    """Redraw the figures and report.json of the sweep in DIR from its table."""
    from ftgrasp.sweep import folder_spec, write_report

    summary = write_report(folder, folder_spec(folder))
    click.echo(json.dumps(summary, default=str) if as_json else "\n".join(_sweep_lines(summary, folder)))
    unreadable = summary.get("unreadable_rows", [])
    if unreadable:
        shown = ", ".join(unreadable[:5]) + (f" and {len(unreadable) - 5} more" if len(unreadable) > 5 else "")
        click.echo(f"ftgrasp: warning: {len(unreadable)} rows could not be read and are left out ({shown}); "
                   f"`ftgrasp sweep run` on this folder's spec runs their trials again", err=True)
    missing = summary.get("figures_not_written", [])
    if missing:  # drawing them is what this command is for
        raise OutputError(f"{len(missing)} figures not written: {'; '.join(missing)}")


@cli.command("design")
@click.argument("file", metavar="FILE", type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
@click.option("--plot", "plots", multiple=True, metavar="U:V",
              help="draw the capture region of a pair of axes (dx:rz, dy:rz, dz:rx, dz:ry, dx:ry, ...)")
@click.option("-o", "--out", "out", type=click.Path(file_okay=False, path_type=str), default=".",
              show_default=True, help="the folder the figures go to")
def design_cmd(file: str, as_json: bool, plots: tuple[str, ...], out: str) -> None:
    """The grasp's mechanics from a design file (designs/twin-lug.yaml: the twin's lug): the single-axis
    engagement tolerances and the feature limiting each (beside Table 3.1), force closure and its quality of the
    seated contacts, the wrench they resist at the gripper's closing force, the slip of the flank pairs the
    closing fingers ride. Computed from the geometry alone; nothing moves."""
    if not out.strip():
        raise click.UsageError("-o '' names no folder; give the folder the figures go to (default: here, .)")
    from pathlib import Path

    from ftgrasp.design import analyse, load_design, parse_pair, plot_capture, table_lines

    pairs = [parse_pair(p) for p in plots]
    result = analyse(load_design(file), pairs)
    figures = [str(plot_capture(result, f"{u}:{v}", Path(out))) for u, v in pairs]
    if as_json:
        summary = result.to_json()
        summary["figures"] = figures
        click.echo(json.dumps(summary))
        return
    for line in table_lines(result) + [f"figure: {f}" for f in figures]:
        click.echo(line)


#: Libraries whose log lines are their caller's business: the driver (or the sweep) turns a failure into its own
#: one-line error; printed, they were a dozen lines ("ERROR: 104", SDO aborts) around a dead bus's fault line.
QUIET_LIBRARIES = frozenset({"canopen", "can", "distributed", "dask", "tornado", "asyncio", "matplotlib", "PIL",
                             "urllib3", "pyarrow", "minimalmodbus", "serial", "pymodbus"})


def _own_records(record: logging.LogRecord) -> bool:
    """A log line reaches stderr unless a library in `QUIET_LIBRARIES` wrote it (ftgrasp's, its drivers' and a
    plug-in driver's do)."""
    return record.name.split(".", 1)[0] not in QUIET_LIBRARIES


def main(argv: list[str] | None = None) -> None:
    """Console entry point.

    SIGINT and SIGTERM are handled from the import of this module in the command's own process (from here on in
    any other), before any command imports its heavy modules, and even when the process inherited them ignored
    (`ftgrasp.stopping`): each stops the run safely in every phase, with one line naming the signal and exit
    code 1. A signal that came while the modules were imported stops the command here."""
    stopping.install()
    warnings.showwarning = _show_warning
    logging.basicConfig(format="ftgrasp: %(levelname)s: %(message)s", level=logging.WARNING)
    for handler in logging.getLogger().handlers:
        handler.addFilter(_own_records)
    logging.captureWarnings(False)
    try:
        stopping.started()
        cli.main(args=argv, prog_name="ftgrasp", standalone_mode=True)
    except KeyboardInterrupt as exc:  # outside any session (a session turns a signal into a recorded fault)
        click.echo(f"ftgrasp: fault: {exc}" if isinstance(exc, stopping.Stopped) else "ftgrasp: interrupted",
                   err=True)
        raise SystemExit(1) from None
    finally:
        stopping.finishing()  # a signal during the interpreter's shutdown must not kill a process that is done


if __name__ == "__main__":
    main()
