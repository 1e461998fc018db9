# The kinematic cell: an ideal Cartesian arm over a spring plane 20 mm below the tool, exact and fast.
# For dry runs of the control core and for its tests; the PyBullet twin (twin.yaml) is the faithful cell.
extends: thesis
name: sim
description: kinematic spring cell (no physics engine) with the testbed's parameters
drivers:
  ft:
    driver: sim-ft
    options:
      stiffness: 20 N/mm
      noise_force: 0.3 N
      noise_torque: 0.005 N*m
  arm:
    driver: sim-arm
    options:
      start_xyz: [500 mm, 0 mm, 20 mm]
  gripper: {driver: sim-gripper}
loop:
  clock: auto
motions:
  # The kinematic cell keeps the thesis's approach law (constant speed, contact at 50 FTU): its tests check the
  # laws against closed-form numbers. The budget schedule and the force-rise detector run on the twin.
  approach:
    schedule: constant
    rate_detection: false
  backdrive:
    speed: 1.8 mm/s
    max_ticks: 2000
