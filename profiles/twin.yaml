# The default profile: the PyBullet twin of the testbed, with the testbed's parameters.
# Everything not set here comes from thesis.yaml, then from the built-in defaults (`ftgrasp profile show`).
extends: thesis
name: twin
description: the PyBullet twin of the JPL testbed (PUMA 560, wrist F/T sensor, pneumatic gripper, lug)
drivers:
  ft:
    driver: twin-ft
    options:
      scene:
        name: lug      # also: pin (Table 6.1's experiment), block (levelling, 6.5.4)
  arm: {driver: twin-arm}
  gripper:
    driver: twin-gripper
    options:
      rest: open           # the fingers start open, above the lug
      stroke_time: 2 s     # flow controls set for a slow close: each jaw moves at 20 mm/s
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
  # Inward finger motion and center (5.4): the jaws press the lug's 45° flanks with a constant pneumatic force,
  # a stiff clamp (about 7e5 N/m in the twin) seen through a sensor two ticks late, so the gains stay small:
  # K·k·lag < 0.5. 3e-7 m/N per tick moves 0.03 mm a tick under 100 N. About Y, 2e-4 rad/(N·m) against the
  # clamp's rigid-body estimate of 4500 N·m/rad would be a loop gain of 0.9; the arm's wrist compliance in series
  # makes it less, no chatter shows in the twin, and it turns a lug tilted 5° into its seat as the jaws close.
  # About Z the faces (A) align the lug anyway; a faster gain there captures far beyond the notch.
  grasp:
    force_gain: [3e-7 m/N, 3e-7 m/N, 3e-7 m/N]
    torque_gain: [1e-4 rad/(N*m), 2e-4 rad/(N*m), 3e-5 rad/(N*m)]
    max_ticks: 1000
  force_feedback:              # the center step: the residual averaged over settle_ticks
    settle_force: 8 N
    settle_torque: 0.3 N*m
    settle_ticks: 20
    max_ticks: 500
strategy:
  # The twin's lug (drivers.twin.lug): 114 mm between the grooved faces, 0.15 mm fit each side, so a seated lug
  # leaves the fingers 48.5 mm open on the gripper's readout; one wedge on a face leaves 54.9 mm, one ridge 57.7.
  opening_window: [47.0 mm, 50.0 mm]
