"""ftgrasp: a force-accommodation grasp controller.

A wrist force/torque sensor turns contact into information: ftgrasp approaches a fixture until contact,
identifies the contact point, rotates about it until the fingers sit flush, closes the gripper while the arm
complies, centres, verifies the grasp, and can release and depart.
"""

# First of all: when this process is the ftgrasp command, SIGINT and SIGTERM are handled from here on (the
# module says how; imported anywhere else it changes nothing).
from ftgrasp import stopping as _stopping  # noqa: F401, I001 - before any other import, on purpose

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ftgrasp")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
