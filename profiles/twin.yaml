# The default profile: the PyBullet twin of the testbed, with the testbed's parameters.
# Everything not set here comes from thesis.yaml, then from the built-in defaults (`ftgrasp profile show`).
extends: thesis
name: twin
description: the PyBullet twin of the JPL testbed (PUMA 560, wrist F/T sensor, pneumatic gripper, lug)
drivers:
  ft: {driver: twin-ft}
  arm: {driver: twin-arm}
  gripper: {driver: twin-gripper}
loop:
  clock: sim
filter:
  kind: none       # the twin's sensor runs the LORD window filter itself, at its internal 83 Hz (thesis 6.5.1)
motions:
  # The appendix's back_drive and rot_drive (0.0001 mm and rad per sample) were typed-in defaults; at 28 ms they
  # take minutes. The twin runs them at speeds that finish in seconds, still well inside the noise limits.
  backdrive:
    speed: 1.8 mm/s
    max_ticks: 2000
  level:
    angular_speed: 1 deg/s
    max_ticks: 2000
  approach:
    max_ticks: 20000
twin:
  scene: block     # also: pin (Table 6.1's experiment); the lug scene arrives with the rest of the twin
