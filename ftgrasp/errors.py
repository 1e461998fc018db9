"""The one exception tree of ftgrasp.

Library code raises these; only `ftgrasp.cli` turns them into messages and exit codes. Each class says when it
is raised, so a driver author can pick the right one. Messages are one or two lines: what went wrong and how to
fix it. Vendor exceptions are chained with ``raise ... from exc``.
"""

from __future__ import annotations


class FtgraspError(Exception):
    """Base of every error ftgrasp raises on purpose.

    ``exit_code`` is what the command line exits with: 2 for usage and configuration errors (nothing moved),
    1 for runtime faults.
    """

    exit_code = 1


class ConfigError(FtgraspError):
    """A usage or configuration problem found before anything moves.

    Examples: a ``--set`` override without ``=``, an output folder that cannot be created.
    """

    exit_code = 2


class ProfileError(ConfigError):
    """A profile that cannot be loaded or does not validate.

    Examples: a YAML syntax error, an unknown key (a typo), ``period: 28 mm`` (wrong dimension), a negative
    period, an ``extends:`` naming a profile that does not exist or extends itself.
    """


class UnitError(ConfigError):
    """A quantity string that does not parse, or a quantity of the wrong dimension.

    Example: ``"3.6 mm"`` where a speed (``mm/s``) is expected.
    """


class DriverError(FtgraspError):
    """A driver failed: it could not load, open, configure, read or write its device.

    Examples: an unknown driver name, a driver whose module fails to import (missing vendor package), a serial
    port that does not exist, a CAN node that does not answer. The message names the driver and what to check.
    """


class DriverNotFound(DriverError):
    """The profile names a driver the registry does not know (built in or via entry points)."""

    exit_code = 2


class DriverLoadError(DriverError):
    """A known driver whose module could not be imported; the message names the module and the cause."""

    exit_code = 2


class DeviceTimeout(DriverError):
    """A device stopped answering, or no valid data arrived within its deadline."""


class SafetyFault(FtgraspError):
    """A safety limit was violated or the loop found bad data; the motion was stopped where it was.

    Examples: the contact force exceeded the force ceiling, the setpoint left the workspace box, the F/T sample
    sequence number stopped advancing, a NaN in a sample. ``evidence`` holds the measured values.
    """

    def __init__(self, message: str, evidence: dict[str, object] | None = None) -> None:
        super().__init__(message)
        self.evidence: dict[str, object] = dict(evidence or {})


class Interrupted(SafetyFault):
    """The user pressed Ctrl-C (SIGINT) or the process got SIGTERM; handled as a fault: motion stops."""


class OutputError(FtgraspError):
    """A figure, a table or a report that could not be written (a full disk, a folder where a file goes, no
    permission): the run it reports on is over; what was written before is kept."""


class StrategyFailure(FtgraspError):
    """A grasp step ended without reaching its goal (no contact, tilt not removed, lug not seated)."""
