"""The PyBullet twin of the testbed: a PUMA 560 from the standard DH table, a wrist F/T sensor that feels the
tool, a pneumatic gripper, and scenes (``lug`` with the fingers as bodies, ``pin``, ``block``). Drivers
``twin-ft``, ``twin-arm``, ``twin-gripper`` (`drivers`) share one `world.TwinWorld` per session.

The modules import each other as a DAG, leaves first: `physics` (constants, the lazy pybullet import, quaternions,
the pose error) and `lug` (the lug's geometry); `sensor_model`, `puma_urdf`; `options` (the sensor's and arm's
option schemas, the scene's); `servo` (the arm's joint servos), `gripper` (the pneumatic model and the jaws),
`scenes`; `world`; `drivers`. pybullet is imported only by `physics.pybullet`, and only when a world is built.
"""
