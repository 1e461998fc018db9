"""The PyBullet twin of the testbed: a PUMA 560 from the standard DH table, a wrist F/T sensor that feels the
tool, a pneumatic gripper, and scenes (``lug`` with the fingers as bodies, ``pin``, ``block``). Drivers
``twin-ft``, ``twin-arm``, ``twin-gripper`` share one `world.TwinWorld` per session. pybullet is imported only
here, and only when a world is built."""
