"""The lab cell played over its wire formats, for a hardware-in-the-loop dry run with no hardware.

On one CAN bus: six CiA 402 drives (`Cia402ArmEmulator`), a CiA 401 valve node with its pneumatic cylinder
(`Cia401ValveEmulator`), and an ATI Net CAN OEM sensor (`AtiCanEmulator`) whose wrench is a spring plane under
the tool that moves with the emulated arm: the tool pose is the forward kinematics of the drives' joints, so
the real drivers, over their real frames, see contact where the arm really pushes.

``ftgrasp emulate cell`` runs it on ``udp_multicast`` (other processes can join); tests run it on ``virtual``.
With ``--physics twin`` (`drivers.emulators.twin_cell.TwinCell`) the PyBullet twin is the physics instead of the
spring plane: its joints follow the drives, its wrist sensor model feeds the ATI node, its gripper model is the
valve node's cylinder, and ``--scene``, ``--dx`` … ``--rz``, ``--seed`` stage its scene.
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import numpy as np

from drivers.arm import puma560
from drivers.emulators.atican import AtiCanEmulator
from drivers.emulators.base import EmulatorContext, Parser, non_negative, positive
from drivers.emulators.cia401 import Cia401ValveEmulator, PneumaticCylinder
from drivers.emulators.cia402 import DEFAULT_UDP_GROUP, START_JOINTS, Cia402ArmEmulator
from drivers.emulators.sources import SpringContact
from ftgrasp import spatial

TOOL = spatial.transform(p=[0.0, 0.0, 0.1624])  # flange → tool frame S (the thesis's plate tool)


class EmulatedCell(EmulatorContext):
    """Arm, gripper and F/T sensor emulators on ``bus_config``, the sensor feeling a spring plane
    ``surface_below`` (m) under the tool's start position, of ``stiffness`` (N/m)."""

    def __init__(self, bus_config: Mapping[str, Any], *, arm_nodes: Sequence[int] = (1, 2, 3, 4, 5, 6),
                 valve_node: int = 10, ft_base_id: int = 0x0A, surface_below: float = 0.02,
                 stiffness: float = 2.0e4, start_joints: Sequence[float] = START_JOINTS,
                 tool: np.ndarray = TOOL) -> None:
        self.bus_config = dict(bus_config)
        self.tool = np.asarray(tool, dtype=float)
        self.arm = Cia402ArmEmulator(self.bus_config, arm_nodes, start_joints=start_joints)
        self.cylinder = PneumaticCylinder()
        self.valve = Cia401ValveEmulator(self.bus_config, valve_node, self.cylinder)
        start_tool = puma560.fkine(np.asarray(start_joints, dtype=float)) @ self.tool
        self.surface_z = float(start_tool[2, 3]) - surface_below
        self.spring = SpringContact(stiffness, lever=tuple(self.tool[:3, 3]))
        self.spring.follow(self.probe_height)
        self.ft = AtiCanEmulator(self.bus_config, ft_base_id, self.spring)

    def tool_pose(self) -> np.ndarray:
        pose: np.ndarray = puma560.fkine(self.arm.joints()) @ self.tool
        return pose

    def probe_height(self, t: float) -> float:
        """Height (m) of the tool's bottom face above the spring plane; negative when pressing in."""
        return float(self.tool_pose()[2, 3]) - self.surface_z

    def start(self) -> Self:
        self.arm.start()
        self.valve.start()
        self.ft.start()
        return self

    def stop(self) -> None:
        for emulator in (self.ft, self.valve, self.arm):
            emulator.stop()


_AXES = ("dx", "dy", "dz", "rx", "ry", "rz")
# The twin behind the wires must keep up with the wall clock: with the jaws clamping the lug a step costs about
# 1 ms at PyBullet's 50 solver iterations on a 2-core host, which fell 0.5 s behind in every hardware-in-the-loop
# grasp tried there; at 10, the same grasps stayed within 0.1 s (drivers/emulators/twin_process.py).
SOLVER_ITERATIONS = 10


def _parser() -> argparse.ArgumentParser:
    ap = Parser(prog="ftgrasp emulate cell", description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface")
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP, help="python-can channel")
    ap.add_argument("--physics", choices=["spring", "twin"], default="spring",
                    help="spring: a spring plane under the tool (default); twin: the PyBullet twin of the cell")
    ap.add_argument("--surface-below", type=positive, default=0.02, help="spring: plane below the tool at start, m")
    ap.add_argument("--scene", choices=["lug", "pin", "block"], default="lug", help="twin: the scene")
    for axis in _AXES:
        ap.add_argument(f"--{axis}", metavar="QTY", help=f"twin: the fixture's pose error {axis}, with a unit "
                                                         f"(e.g. {'3mm' if axis[0] == 'd' else '2deg'})")
    ap.add_argument("--seed", type=int, help="twin: draw the pose error (± error-fraction × Table 3.1 per axis)")
    ap.add_argument("--error-fraction", type=non_negative, help="twin: with --seed, the fraction of Table 3.1 (0.5)")
    ap.add_argument("--approach-height", metavar="QTY", help="twin lug: lug top below the tool at start (50 mm); "
                    "the profile's strategy.approach_height must be the same")
    ap.add_argument("--stroke-time", metavar="QTY", default="2 s",
                    help="twin: the gripper's full stroke time (2 s, twin.yaml's slow close)")
    ap.add_argument("--valve-rest", choices=["closed", "open"], default="closed",
                    help="twin: the single-solenoid valve's rest (the fingers start there); the profile's "
                         "drivers.gripper.options.rest must be the same")
    ap.add_argument("--sensor-model", choices=["testbed", "ideal"], default="testbed", help="twin: sensor model")
    ap.add_argument("--solver-iterations", type=int, default=SOLVER_ITERATIONS, metavar="N",
                    help=f"twin: the contact solver's iterations a step ({SOLVER_ITERATIONS}; the twin in-process "
                         "keeps PyBullet's 50): fewer keep the jaws' clamp at 1 kHz in real time")
    ap.add_argument("--physics-thread", action="store_true",
                    help="twin: step the world in a thread of the emulator's process, not in a process of its own")
    ap.add_argument("--truth", metavar="FILE", help="twin: write what really happened (JSON) here on exit, and "
                                                    "to FILE.N (N = 1, 2, ...) at each SIGUSR1 (the truth then)")
    ap.add_argument("--realtime", action="store_true",
                    help="run the emulators under SCHED_FIFO (priority 10, below the control loop's) when permitted")
    ap.add_argument("--for", dest="duration", type=non_negative, help="stop after this many seconds")
    return ap


def twin_cell_from_args(a: argparse.Namespace) -> Any:
    """The `TwinCell` the command line asks for; a bad scene is pydantic's `ValueError`, naming the field."""
    from drivers.emulators.twin_cell import TwinCell

    scene: dict[str, Any] = {"name": a.scene}
    error = {axis: getattr(a, axis) for axis in _AXES if getattr(a, axis) is not None}
    if error:
        scene["error"] = error
    if a.seed is not None:
        scene["seed"] = a.seed
    if a.error_fraction is not None:
        scene["error_fraction"] = a.error_fraction
    if a.approach_height is not None:
        scene["lug"] = {"approach_height": a.approach_height}
    return TwinCell({"interface": a.interface, "channel": a.channel}, scene=scene,
                    gripper={"stroke_time": a.stroke_time, "rest": a.valve_rest}, sensor_model=a.sensor_model,
                    truth_path=a.truth, process=not a.physics_thread, solver_iterations=a.solver_iterations)


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """``ftgrasp emulate cell [--interface udp_multicast] [--channel GROUP] [--physics twin --scene lug --dx 3mm]
    [--for S]``"""
    a = _parser().parse_args(argv)
    stop = threading.Event()
    if a.duration is not None:
        timer = threading.Timer(a.duration, stop.set)
        timer.daemon = True
        timer.start()
    snapshot = threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())  # a bench's terminate(): stop cleanly, write truth
        if a.physics == "twin" and a.truth is not None:
            signal.signal(signal.SIGUSR1, lambda *_: snapshot.set())  # the truth between two commands
    if a.realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))  # threads started from here inherit it
        except (OSError, AttributeError) as exc:
            echo(f"warning: could not switch to SCHED_FIFO ({exc}); running without")
    if a.physics == "twin":
        from drivers.emulators.twin_cell import describe

        # The physics thread holds the GIL for a few physics steps at a time; let the bus threads in sooner.
        sys.setswitchinterval(0.0005)
        try:
            cell: Any = twin_cell_from_args(a)
        except ValueError as exc:  # an option pydantic or the twin refused: one line, as every command's
            from pydantic import ValidationError

            from ftgrasp.profile import format_validation_error

            text = format_validation_error("emulate cell", exc) if isinstance(exc, ValidationError) else str(exc)
            echo(f"error: {' '.join(text.split())[:400]}")
            return 2
        what = describe(cell)
    else:
        cell = EmulatedCell({"interface": a.interface, "channel": a.channel}, surface_below=a.surface_below)
        what = f"spring plane {a.surface_below * 1e3:g} mm under the tool"
    with cell:
        # What is alive now lives as long as the emulators: out of the collector's way, so that a full collection
        # (tens of ms with every thread stopped) does not hold up a reply the drivers wait 10-20 ms for.
        gc.collect()
        gc.freeze()
        echo(f"emulated cell on {a.interface} {a.channel}: CiA 402 drives 1-6, CiA 401 valve node 10, "
             f"ATI Net CAN OEM base id 0x0A; {what}")
        echo("run against it:  ftgrasp approach --profile lab-emulated"
             + ("" if a.interface == "udp_multicast" and a.channel == DEFAULT_UDP_GROUP else
                f" --set drivers.ft.options.interface={a.interface} ... (match interface and channel)")
             + ("" if a.approach_height is None or a.physics != "twin"
                else f" --set strategy.approach_height='{a.approach_height}'")
             + ("" if a.valve_rest == "closed" or a.physics != "twin" else " --set drivers.gripper.options.rest=open"))
        echo("Ctrl-C to stop")
        snapshots = 0
        try:
            while not stop.wait(0.05):
                if snapshot.is_set():
                    snapshot.clear()
                    snapshots += 1
                    try:
                        cell.write_truth(f"{a.truth}.{snapshots}")
                    except OSError as exc:
                        echo(f"warning: could not write the truth to {a.truth}.{snapshots}: {exc}")
                parts = [cell] if a.physics == "twin" else [cell.arm, cell.valve, cell.ft]
                for emu in parts:
                    err = getattr(emu, "error", None)
                    if err is not None:
                        echo(f"emulator stopped: {err}")
                        return 1
        except KeyboardInterrupt:
            pass
    return 0
