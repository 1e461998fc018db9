"""A kinematic cell: an ideal (or lagging) Cartesian arm, a spring-contact F/T sensor and a two-state gripper.

No physics engine: contacts are linear springs against a plane, so results are exact and fast. It is the cell
the control core's tests and dry runs use; the PyBullet twin (``drivers/twin``) is the high-fidelity one.
"""
