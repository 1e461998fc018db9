"""Figures of a session folder: force, torques, tilt and path against time, as PNG files beside the records.

`write_figures` reads a folder written by `ftgrasp.record` (``ticks.csv``, and when present ``profile.yaml``,
``events.jsonl``, ``summary.json``) and writes:

- ``force.png``: the normal force w_fz (N) with the approach's contact threshold and the backdrive's relief
  threshold, like the thesis's force-vs-sample plots (Figs. 6-3 to 6-9); a top axis gives the sample count.
- ``torques.png``: the three torques w_tx, w_ty, w_tz (N·m) with ± the levelling torque threshold.
- ``tilt.png``: the tilt of tool Z from its start orientation (deg), measured and commanded, the levelling
  motion's span shaded; skipped for a session with no rotation at all.
- ``path.png``: the setpoint path x, y, z (mm) with the measured pose dashed.

Every figure marks where each motion starts (a dotted line and the motion's name) and any recorded fault (red).

matplotlib is imported inside the functions, never at import time, and only through its object-oriented API
with the Agg canvas (``matplotlib.figure.Figure`` + ``FigureCanvasAgg``): no pyplot, no GUI backend, no global
state changed, so figures can be written headless, from a thread, or from a program that uses pyplot itself.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ftgrasp import stopping
from ftgrasp.errors import ConfigError
from ftgrasp.record import SessionLog, check_session_folder, read_session, write_whole

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

Array = NDArray[np.float64]

__all__ = ["FIGURES", "Segment", "Thresholds", "motion_segments", "read_thresholds", "tilt_deg", "write_figures"]

#: The file names `write_figures` may write, in order.
FIGURES = ("force.png", "torques.png", "tilt.png", "path.png")

DPI = 100
FIGSIZE = (10.0, 6.0)        # in: 1000 x 600 px at DPI
PATH_FIGSIZE = (10.0, 7.5)   # three stacked axes
#: A setpoint rotation component below this (rad) is no rotation (the log holds round-off like 1e-19).
NO_ROTATION_RAD = 1e-9
#: A measured tilt below this (deg) is arm and sensor noise, not a rotation (the twin shows ~0.002 deg).
NOISE_TILT_DEG = 0.01
_LABEL_GAP = 0.022           # axes fraction between two motion labels before the later one is shifted right


@dataclass(frozen=True)
class Segment:
    """Rows ``start`` to ``stop`` (exclusive) of the tick log, run by one motion called ``name``."""

    name: str
    start: int
    stop: int


@dataclass(frozen=True)
class Thresholds:
    """Stopping thresholds from a session's profile, SI; None when the profile does not give them.

    ``approach_force``: motions.approach.force_threshold (N, > 0; contact when the force along the approach
    direction u has changed by −this). ``backdrive_force``: motions.backdrive.force_threshold (N, ≤ 0; relieved
    when the force along u has risen to this). ``level_torque``: motions.level.torque_threshold (N·m, > 0).
    ``approach_direction``: motions.approach.direction, normalised (tool frame).
    """

    approach_force: float | None = None
    backdrive_force: float | None = None
    level_torque: float | None = None
    approach_direction: tuple[float, float, float] | None = None
    period: float | None = None


# --- reading ----------------------------------------------------------------------------------------------
def motion_segments(motion: Sequence[str], ticks: ArrayLike | None = None) -> list[Segment]:
    """Split the tick log into motions: a new one starts where the ``motion`` name changes, or where the
    per-motion ``tick`` counter does not advance (it restarts at 0 with every motion, so two motions of the
    same name in a row, e.g. two holds, are told apart)."""
    names = list(motion)
    tk = None if ticks is None else np.asarray(ticks).reshape(-1)
    if tk is not None and len(tk) != len(names):
        raise ValueError(f"motion has {len(names)} rows but ticks has {len(tk)}")
    segments: list[Segment] = []
    start = 0
    for i in range(1, len(names)):
        if names[i] != names[i - 1] or (tk is not None and tk[i] <= tk[i - 1]):
            segments.append(Segment(names[start], start, i))
            start = i
    if names:
        segments.append(Segment(names[start], start, len(names)))
    return segments


def _get(data: Any, *keys: str) -> Any:
    for key in keys:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    return data


def _si(value: Any, kind: str) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    from ftgrasp.errors import FtgraspError
    from ftgrasp.units import to_si

    try:
        return to_si(value, kind)
    except (FtgraspError, ValueError, TypeError):
        return None


def read_thresholds(profile: Mapping[str, Any] | None) -> Thresholds:
    """The thresholds a session ran with, from its ``profile.yaml`` (quantities with units, or SI numbers)."""
    if not isinstance(profile, Mapping):
        return Thresholds()
    direction: tuple[float, float, float] | None = None
    raw = _get(profile, "motions", "approach", "direction")
    if isinstance(raw, list | tuple) and len(raw) == 3:
        try:
            u = np.asarray([float(v) for v in raw])
        except (TypeError, ValueError):
            u = np.zeros(3)
        n = float(np.linalg.norm(u))
        if math.isfinite(n) and n > 0:
            direction = (float(u[0] / n), float(u[1] / n), float(u[2] / n))
    return Thresholds(
        approach_force=_si(_get(profile, "motions", "approach", "force_threshold"), "force"),
        backdrive_force=_si(_get(profile, "motions", "backdrive", "force_threshold"), "force"),
        level_torque=_si(_get(profile, "motions", "level", "torque_threshold"), "torque"),
        approach_direction=direction,
        period=_si(_get(profile, "loop", "period"), "time"),
    )


def tilt_deg(rx: ArrayLike, ry: ArrayLike, rz: ArrayLike | None = None) -> Array:
    """The angle (deg) between tool Z and its start direction for rotation vectors (rx, ry, rz) (rad) of the
    tool relative to its start: acos(R_zz) of R = exp([r]×). ``rz`` alone does not tilt Z; without it, the
    tilt is |(rx, ry)|. NaN in, NaN out."""
    x = np.asarray(rx, dtype=np.float64)
    y = np.asarray(ry, dtype=np.float64)
    z = np.zeros_like(x) if rz is None else np.asarray(rz, dtype=np.float64)
    theta = np.sqrt(x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        kz2 = np.where(theta > 0, (z / np.where(theta > 0, theta, 1.0)) ** 2, 0.0)
        r_zz = np.cos(theta) + (1.0 - np.cos(theta)) * kz2
        tilt = np.arccos(np.clip(r_zz, -1.0, 1.0))
        # acos loses precision near 1: for small angles use the exact small-angle form instead
        small = np.hypot(x, y)
        tilt = np.where(theta < 1e-3, small, tilt)
    return np.degrees(tilt)


def _command(log: SessionLog) -> str:
    cmd = _get(log.summary, "command")
    if isinstance(cmd, str) and cmd:
        return cmd
    m = re.fullmatch(r"\d{8}-\d{6}-(.+?)(?:-\d+)?", log.folder.name)
    return m.group(1) if m else "session"


def _period(log: SessionLog, thr: Thresholds) -> float | None:
    if thr.period and thr.period > 0:
        return thr.period
    for ev in log.events:
        p = ev.get("period") if isinstance(ev, dict) else None
        if isinstance(p, int | float) and p > 0:
            return float(p)
    t = log.columns["t"]
    t = t[np.isfinite(t)]
    if len(t) >= 2:
        dt = float(np.median(np.diff(t)))
        if dt > 0:
            return dt
    return None


def _faults(log: SessionLog) -> list[tuple[float, str]]:
    out = []
    for ev in log.events:
        if isinstance(ev, dict) and ev.get("kind") == "fault" and isinstance(ev.get("t"), int | float):
            out.append((float(ev["t"]), str(ev.get("message", "fault"))))
    return out


def _fixture_tilt_deg(log: SessionLog) -> float | None:
    """Twin truth (`ftgrasp.report.fixture_tilt_deg`): the fixture top's tilt from the tool's start orientation,
    from summary.json's ground truth and the last measured rotation; None when unknown."""
    from ftgrasp.report import fixture_tilt_deg

    try:
        r = np.array([log.columns[c][-1] for c in ("ms_rx", "ms_ry", "ms_rz")], dtype=np.float64)
    except (KeyError, IndexError, TypeError, ValueError):
        return None
    return fixture_tilt_deg(log.summary, r)


# --- drawing ----------------------------------------------------------------------------------------------
class _Plot:
    """What every figure of one session shares: data, time axis, title and motion marks."""

    def __init__(self, log: SessionLog) -> None:
        self.log = log
        self.n = len(log)
        self.col = {k: np.where(np.isfinite(v), v, np.nan) for k, v in log.columns.items()}
        self.t = self.col["t"]
        self.thr = read_thresholds(log.profile)
        self.period = _period(log, self.thr)
        self.xlabel = "time t (s)"
        if self.n and not np.any(np.isfinite(self.t)):  # no usable time stamps: plot against the row
            self.t = np.arange(1, self.n + 1, dtype=np.float64)
            self.period = None
            self.xlabel = "sample (row of ticks.csv; no time stamps)"
        self.segments = motion_segments(log.motion, log.ticks)
        self.faults = _faults(log)
        self.command = _command(log)
        finite_t = self.t[np.isfinite(self.t)]
        lo, hi = (float(finite_t.min()), float(finite_t.max())) if len(finite_t) else (0.0, 1.0)
        if hi <= lo:
            half = (self.period or 0.028) / 2
            lo, hi = lo - half, hi + half
        pad = 0.01 * (hi - lo)
        self.xlim = (lo - pad, hi + pad)
        self.style: dict[str, Any] = {"marker": "o", "markersize": 3} if self.n < 3 else {}

    def title(self, what: str) -> str:
        period = f" at {self.period * 1e3:g} ms" if self.period else ""
        fault = " — FAULT" if self.faults or _get(self.log.summary, "fault") else ""
        samples = f"{self.n} sample{'' if self.n == 1 else 's'}"
        return f"{what}: ftgrasp {self.command}, {self.log.folder.name} ({samples}{period}){fault}"

    def figure(self, nrows: int = 1, size: tuple[float, float] = FIGSIZE) -> tuple[Figure, list[Axes]]:
        from matplotlib.figure import Figure

        fig = Figure(figsize=size, dpi=DPI, layout="constrained")
        axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
        return fig, list(axes)

    def time_axes(self, axes: Sequence[Axes]) -> None:
        """x limits, the time label on the bottom axes, the sample count on top, motion marks on every axes."""
        for i, ax in enumerate(axes):
            ax.set_xlim(*self.xlim)
            ax.grid(True, alpha=0.3)
            self.mark_motions(ax, labels=i == 0)
        axes[-1].set_xlabel(self.xlabel)
        if self.period:
            p = self.period

            def to_sample(t: ArrayLike) -> ArrayLike:
                return np.asarray(t, dtype=np.float64) / p

            def to_time(s: ArrayLike) -> ArrayLike:
                return np.asarray(s, dtype=np.float64) * p

            top = axes[0].secondary_xaxis("top", functions=(to_sample, to_time))
            top.set_xlabel(f"sample (t / {p * 1e3:g} ms)")

    def start_time(self, seg: Segment) -> float | None:
        ts = self.t[seg.start:seg.stop]
        ts = ts[np.isfinite(ts)]
        if not len(ts):
            return None
        # the boundary lies half a period before the motion's first row (rows are stamped at the tick's end)
        first = float(ts[0])
        return first - self.period / 2 if self.period and seg.start > 0 else first

    def mark_motions(self, ax: Axes, labels: bool) -> None:
        from matplotlib.transforms import blended_transform_factory

        trans = blended_transform_factory(ax.transData, ax.transAxes)
        lo, hi = self.xlim
        last_frac = -1.0
        for seg in self.segments:
            x = self.start_time(seg)
            if x is None:
                continue
            ax.axvline(x, color="0.45", linestyle=":", linewidth=1.0, zorder=1)
            if labels:
                frac = max((x - lo) / (hi - lo), last_frac + _LABEL_GAP)
                last_frac = frac
                ax.text(lo + frac * (hi - lo), 0.98, f" {seg.name}", transform=trans, rotation=90, va="top",
                        ha="left", fontsize=8, color="0.25", clip_on=True,
                        bbox={"facecolor": "white", "alpha": 0.6, "edgecolor": "none", "pad": 1})
        for i, (t, message) in enumerate(self.faults):
            ax.axvline(t, color="red", linestyle="-", linewidth=1.2, zorder=1,
                       label=f"fault: {message[:60]}" if labels and i == 0 else None)

    def span(self, ax: Axes, name: str, label: str) -> bool:
        """Shade every motion called ``name``; True if there was one."""
        any_span = False
        for seg in self.segments:
            if seg.name != name:
                continue
            a = self.start_time(seg)
            ts = self.t[seg.start:seg.stop]
            ts = ts[np.isfinite(ts)]
            if a is None or not len(ts):
                continue
            b = float(ts[-1])
            if b <= a:
                b = a + (self.period or 0.028) / 2
            ax.axvspan(a, b, color="tab:green", alpha=0.12, zorder=0, label=None if any_span else label)
            any_span = True
        return any_span


def _save(fig: Figure, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    stopping.check()  # a stop Python dropped inside a callback of the drawing (`ftgrasp.stopping`) ends it here
    FigureCanvasAgg(fig)
    # a full disk leaves no cut-off figure behind
    return write_whole(path, lambda tmp: fig.savefig(tmp, dpi=DPI, format="png"), "the figure")


def _legend(ax: Axes, outside: bool = True) -> None:
    """The legend below the axes (it never hides data or the motion names), or inside at the best place."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if outside:
        ax.figure.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    else:
        ax.legend(loc="best", fontsize=8, framealpha=0.85)


def _force(p: _Plot, path: Path) -> Path:
    fig, (ax,) = p.figure()
    ax.plot(p.t, p.col["w_fz"], color="tab:blue", linewidth=1.2, label="normal force w_fz (tool Z, on the tool)",
            **p.style)
    thr = p.thr
    u = thr.approach_direction or (0.0, 0.0, 1.0)
    along_z = abs(abs(u[2]) - 1.0) < 1e-6
    # Contact pushes the tool along −u: the force along u falls to −F_thr at contact, rises to the (negative)
    # backdrive threshold once relieved. Along Z that is w_fz = ∓F_thr for u = ±Z.
    sign = 1.0 if u[2] >= 0 else -1.0
    if along_z and thr.approach_force is not None:
        ax.axhline(-sign * thr.approach_force, color="tab:red", linestyle="--", linewidth=1.0,
                   label=f"approach contact threshold {-sign * thr.approach_force:.4g} N "
                         "(motions.approach.force_threshold)")
    if along_z and thr.backdrive_force is not None:
        ax.axhline(sign * thr.backdrive_force, color="tab:orange", linestyle="--", linewidth=1.0,
                   label=f"backdrive relief threshold {sign * thr.backdrive_force:.4g} N "
                         "(motions.backdrive.force_threshold)")
    if not along_z and (thr.approach_force is not None or thr.backdrive_force is not None):
        ax.text(0.01, 0.02, "approach direction is not along tool Z: its thresholds apply to the force along "
                f"u = {tuple(round(v, 3) for v in u)}, not to w_fz", transform=ax.transAxes, fontsize=8)
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.set_ylabel("force along tool Z (N)")
    ax.set_title(p.title("Normal force"), fontsize=10)
    p.time_axes([ax])
    _legend(ax)
    return _save(fig, path)


def _torques(p: _Plot, path: Path) -> Path:
    fig, (ax,) = p.figure()
    for c, color in (("tx", "tab:blue"), ("ty", "tab:orange"), ("tz", "tab:green")):
        ax.plot(p.t, p.col[f"w_{c}"], color=color, linewidth=1.1, label=f"w_{c}", **p.style)
    if p.thr.level_torque is not None:
        T = p.thr.level_torque
        ax.axhline(T, color="tab:red", linestyle="--", linewidth=1.0,
                   label=f"± levelling torque threshold {T:.4g} N·m (motions.level.torque_threshold)")
        ax.axhline(-T, color="tab:red", linestyle="--", linewidth=1.0)
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.set_ylabel("torque (N·m)")
    ax.set_title(p.title("Torques (tool axes; about the contact point while levelling)"), fontsize=10)
    p.time_axes([ax])
    _legend(ax)
    return _save(fig, path)


def _has_rotation(p: _Plot, measured: Array) -> bool:
    sp = np.stack([p.col[c] for c in ("sp_rx", "sp_ry", "sp_rz")])
    sp = sp[np.isfinite(sp)]
    if len(sp) and float(np.max(np.abs(sp))) > NO_ROTATION_RAD:
        return True
    if any(seg.name == "level" for seg in p.segments):
        return True
    ms = measured[np.isfinite(measured)]
    return bool(len(ms)) and float(np.max(ms)) > NOISE_TILT_DEG


def _tilt(p: _Plot, path: Path) -> Path | None:
    measured = tilt_deg(p.col["ms_rx"], p.col["ms_ry"], p.col["ms_rz"])
    if not _has_rotation(p, measured):
        return None
    setpoint = tilt_deg(p.col["sp_rx"], p.col["sp_ry"], p.col["sp_rz"])
    fig, (ax,) = p.figure()
    p.span(ax, "level", "levelling motion")
    ax.plot(p.t, setpoint, color="tab:blue", linewidth=1.1, label="setpoint tilt", **p.style)
    ax.plot(p.t, measured, color="tab:blue", linewidth=1.1, linestyle="--", label="measured tilt", **p.style)
    fixture = _fixture_tilt_deg(p.log)
    if fixture is not None:
        ax.axhline(fixture, color="tab:purple", linestyle="-.", linewidth=1.0,
                   label=f"fixture top's tilt from the tool's start orientation {fixture:.3g} deg (twin truth)")
    residual = _get(p.log.summary, "residual_tilt_deg")
    if isinstance(residual, int | float) and math.isfinite(residual):
        # a legend entry without a line: the number belongs to the end of the run, not to any time
        ax.plot([], [], " ", label=f"residual tilt against the true fixture at the end: {residual:.3g} deg "
                                   "(twin truth, summary.json)")
    ax.set_ylabel("tilt of tool Z from its start (deg)")
    ax.set_title(p.title("Tool tilt"), fontsize=10)
    p.time_axes([ax])
    _legend(ax)
    return _save(fig, path)


def _path(p: _Plot, path: Path) -> Path:
    fig, axes = p.figure(3, PATH_FIGSIZE)
    for ax, c, color in zip(axes, "xyz", ("tab:blue", "tab:orange", "tab:green"), strict=True):
        ax.plot(p.t, p.col[f"sp_{c}"] * 1e3, color=color, linewidth=1.2, label=f"setpoint {c}", **p.style)
        ax.plot(p.t, p.col[f"ms_{c}"] * 1e3, color="0.2", linewidth=1.0, linestyle="--", label=f"measured {c}",
                **p.style)
        ax.set_ylabel(f"{c} (mm)")
        _legend(ax, outside=False)
    axes[0].set_title(p.title("Tool path relative to its start (start tool frame)"), fontsize=10)
    p.time_axes(axes)
    return _save(fig, path)


def write_figures(folder: Path) -> list[Path]:
    """Write the session's figures (see `FIGURES`) into ``folder`` and return the paths written, in order.

    force.png shows ``w_fz``: the processed wrench (biased, filtered, gravity-compensated) in the active
    motion's frame M. Every motion ftgrasp runs has M oriented like the tool frame S (levelling only moves its
    origin to the contact point), so this is the force along tool Z on the tool, negative while pressing an
    object along +Z. A log with no ticks at all (a run that stopped before its first tick) gives empty axes.
    tilt.png is skipped (not written, not returned) when nothing rotated: no setpoint rotation,
    no levelling motion and a measured tilt below `NOISE_TILT_DEG`.

    Raises `ConfigError` (exit code 2) when ``folder`` does not exist, is not a folder, has no ticks.csv, or
    matplotlib is not installed. NaN values, a single tick, an empty opening column and a missing
    profile.yaml, events.jsonl or summary.json are plotted as far as they go.
    """
    root = check_session_folder(folder)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("plotting needs matplotlib, which is not installed; pip install 'matplotlib>=3.8'") \
            from None
    log = read_session(root)
    p = _Plot(log)
    written = [_force(p, root / "force.png"), _torques(p, root / "torques.png"),
               _tilt(p, root / "tilt.png"), _path(p, root / "path.png")]
    return [w for w in written if w is not None]
