"""The lab cell played over its wire formats, for a hardware-in-the-loop dry run with no hardware.

On one CAN bus: six CiA 402 drives (`Cia402ArmEmulator`), a CiA 401 valve node with its pneumatic cylinder
(`Cia401ValveEmulator`), and an ATI Net CAN OEM sensor (`AtiCanEmulator`) whose wrench is a spring plane under
the tool that moves with the emulated arm: the tool pose is the forward kinematics of the drives' joints, so
the real drivers, over their real frames, see contact where the arm really pushes.

``ftgrasp emulate cell`` runs it on ``udp_multicast`` (other processes can join); tests run it on ``virtual``.
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import numpy as np

from drivers.arm import puma560
from drivers.emulators.atican import AtiCanEmulator
from drivers.emulators.base import EmulatorContext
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


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    """``ftgrasp emulate cell [--interface udp_multicast] [--channel GROUP] [--for S]``"""
    ap = argparse.ArgumentParser(prog="ftgrasp emulate cell", description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface")
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP, help="python-can channel")
    ap.add_argument("--surface-below", type=float, default=0.02, help="spring plane below the tool at start, m")
    ap.add_argument("--for", dest="duration", type=float, help="stop after this many seconds")
    a = ap.parse_args(argv)
    stop = threading.Event()
    if a.duration is not None:
        threading.Timer(a.duration, stop.set).start()
    with EmulatedCell({"interface": a.interface, "channel": a.channel}, surface_below=a.surface_below) as cell:
        echo(f"emulated cell on {a.interface} {a.channel}: CiA 402 drives 1-6, CiA 401 valve node 10, "
             f"ATI Net CAN OEM base id 0x0A; spring plane {a.surface_below * 1e3:g} mm under the tool")
        echo("run against it:  ftgrasp approach --profile lab-emulated"
             + ("" if a.interface == "udp_multicast" and a.channel == DEFAULT_UDP_GROUP else
                f" --set drivers.ft.options.interface={a.interface} ... (match interface and channel)"))
        echo("Ctrl-C to stop")
        try:
            while not stop.wait(0.2):
                for emu in (cell.arm, cell.valve, cell.ft):
                    err = getattr(emu, "error", None)
                    if err is not None:
                        echo(f"emulator stopped: {err}")
                        return 1
        except KeyboardInterrupt:
            pass
    return 0
