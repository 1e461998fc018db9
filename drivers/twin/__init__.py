"""The PyBullet twin of the testbed: a PUMA 560 from the standard DH table, a wrist F/T sensor that feels the
tool, a gripper, and scenes (``block`` and ``pin`` now). Drivers ``twin-ft``, ``twin-arm``, ``twin-gripper`` share one
`world.TwinWorld` per session. pybullet is imported only here, and only when a world is built."""
