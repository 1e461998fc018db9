"""What the drivers of a simulated cell share (the kinematic cell in ``drivers/sim``, the twin in
``drivers/twin``): one world per session, built from every role's options when the first driver is configured."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel

from ftgrasp.hal import DriverContext


class SimulatedCellDriver:
    """Mixin placed before the role class (``class SimArm(SimulatedCellDriver, Arm)``).

    At construction each driver leaves its options in the driver context under ``<cell>.options.<role>``, so the
    cell's world can be built from all three roles' options whichever driver is configured first. Stamps are
    the simulation's time (``simulated``).
    """

    simulated: ClassVar[bool] = True
    cell: ClassVar[str] = ""
    role: ClassVar[str]
    context: DriverContext
    options: Any

    def __init__(self, options: BaseModel | None = None, context: DriverContext | None = None,
                 name: str | None = None) -> None:
        super().__init__(options, context, name)  # type: ignore[call-arg]
        self.context.shared[f"{self.cell}.options.{self.role}"] = self.options
