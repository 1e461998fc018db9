"""Payload calibration (thesis chapter 7's missing piece): identify mass, centre of mass and sensor offsets.

The arm turns the tool about its own origin through generated orientations inside a cone around the start
(`ftgrasp.sensing.gravity.generate_poses`), holds still at each, averages the raw readings, and fits the ten
unknowns by linear least squares (`identify_payload`). Every move is a position move through the same loop and
safety limits as any other motion; the arm returns to the start pose at the end.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ftgrasp import spatial
from ftgrasp.control.move import PositionMove
from ftgrasp.errors import ConfigError, OutputError, StrategyFailure
from ftgrasp.sensing.gravity import PayloadFit, generate_poses, identify_payload, save_payload
from ftgrasp.session import Hold, Session

Array = NDArray[np.float64]


@dataclass
class Calibration:
    fit: PayloadFit
    orientations: Array  # (N, 3, 3) sensor orientations measured at each pose
    readings: Array  # (N, 6) averaged raw wrenches
    file: Path | None


def check_output(output: Path) -> None:
    """Refuse, before anything moves, a payload file that could not be written."""
    parent = output.expanduser().resolve().parent
    unwritable = parent.is_dir() and not os.access(parent, os.W_OK)
    if output.is_dir() or (parent.exists() and not parent.is_dir()) or unwritable:
        raise ConfigError(f"cannot write the payload file {output}: choose another -o")


def calibrate(session: Session, output: Path | None = None) -> Calibration:
    """Run the calibration on an open session; writes the payload file to ``output`` when given."""
    p = session.profile
    c = p.calibrate
    if c.cone >= p.limits.tilt_cone * (1 - 1e-6):
        raise ConfigError(f"calibrate.cone {math.degrees(c.cone):.1f} deg is as wide as or wider than limits.tilt_cone "
                          f"{math.degrees(p.limits.tilt_cone):.1f} deg; narrow the cone or widen the limit")
    period = p.loop.period
    if c.lift > 0:  # a 120 mm plate tilted 20° drops its edge 20 mm: clear the part before turning
        from ftgrasp.strategy.move import check_target, relative_target

        try:  # refused before anything moves, as a move beyond the workspace is
            check_target(session, relative_target(session, (0.0, 0.0, -c.lift, 0.0, 0.0, 0.0)))
        except ConfigError as exc:
            raise ConfigError(f"calibrate.lift {c.lift * 1e3:g} mm: {str(exc).removeprefix('move: ')}; lift "
                              "less, or widen limits.workspace") from None
        _translate(session, (0.0, 0.0, -c.lift))
    R_tool0 = session.tool_cmd[:3, :3].copy()
    targets = generate_poses(c.poses, c.cone, base_R=R_tool0, g=p.gravity.g)
    settle = max(1, round(c.settle / period))
    orientations = np.zeros((len(targets), 3, 3))
    readings = np.zeros((len(targets), 6))
    for i, R_target in enumerate(targets):
        _move_to(session, R_target)
        session.run(Hold(settle))
        average = _Average(session.flange_to_sensor)
        session.run(Hold(c.samples), on_sample=average)
        orientations[i] = average.R_sensor
        readings[i] = average.mean()
    _move_to(session, R_tool0)
    if c.lift > 0:
        _translate(session, (0.0, 0.0, c.lift))
    fit = identify_payload(orientations, readings, p.gravity.g)
    file = None
    if output is not None:
        try:
            file = save_payload(output, fit)
        except OSError as exc:  # after the poses were driven: a fault (exit 1), with the fit to write down by hand
            com = ", ".join(f"{float(v) * 1e3:.2f}" for v in fit.com)
            raise OutputError(f"cannot write the payload file {output}: {exc.strerror}; the fit was mass "
                              f"{fit.mass:.4f} kg, centre of mass [{com}] mm") from exc
    return Calibration(fit, orientations, readings, file)


class _Average:
    """Averages the raw readings of a static pose and keeps the sensor orientation they were taken at."""

    def __init__(self, flange_to_sensor: Array) -> None:
        self.flange_to_sensor = flange_to_sensor
        self.sum = np.zeros(6)
        self.count = 0
        self.R_sensor = np.eye(3)

    def __call__(self, w: Array, flange: Array) -> None:
        self.sum += w
        self.count += 1
        self.R_sensor = (flange @ self.flange_to_sensor)[:3, :3]

    def mean(self) -> Array:
        out: Array = self.sum / max(self.count, 1)
        return out


def _translate(session: Session, dp: tuple[float, float, float]) -> None:
    """Move the tool by ``dp`` (m, tool frame) with a position move."""
    move = PositionMove.from_settings(session.profile.motions.move, session.profile.loop.period, target_p=dp)
    end = session.run(move)
    if not end.ok:
        raise StrategyFailure(f"calibration move did not arrive ({end.reason}); raise motions.move.max_ticks")


def _move_to(session: Session, R_target: Array) -> None:
    """Rotate the tool about its own origin to ``R_target`` (base frame) with a position move."""
    r = spatial.log_so3(session.tool_cmd[:3, :3].T @ R_target)
    if float(np.linalg.norm(r)) < 1e-12:
        return
    move = PositionMove.from_settings(session.profile.motions.move, session.profile.loop.period,
                                      target_p=(0.0, 0.0, 0.0), target_r=tuple(r))
    end = session.run(move)
    if not end.ok:
        raise StrategyFailure(f"calibration move did not arrive ({end.reason}); raise motions.move.max_ticks")
