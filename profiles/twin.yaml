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
  gripper: {driver: twin-gripper}   # a slow 2 s stroke and open at rest: thesis.yaml's options
loop:
  clock: sim
filter:
  kind: none       # the twin's sensor runs the LORD window filter itself, at its internal 83 Hz (thesis 6.5.1)
motions:
  # The appendix's rot_drive (0.0001 rad per sample) was a typed-in default; at 28 ms it takes minutes. The twin
  # runs it at a speed that finishes in seconds, still well inside the noise limits. The backdrive's speed, the
  # finger motion's gains, the center step's settle test and the opening window are in thesis.yaml: the thesis
  # profile needs them to grasp on the twin. Longer budgets here let the twin's benches run far-off poses.
  backdrive:
    max_ticks: 2000
  level:
    angular_speed: 1 deg/s
    max_ticks: 2000
  approach:
    max_ticks: 20000
    # ftgrasp's approach, not the thesis's: free speed to the band the lug can be in, then the contact speed the
    # peak budget allows, contact on a rise of the force (docs/design.md, Making contact)
    schedule: budget
    rate_detection: true
    # Both finger feet flat on the lug's top, as the contact hold measures it (1.39e6 N/m; the schema's 3e6 N/m
    # is the stiffest contact a PUMA-class cell meets): the contact speed the peak budget allows follows from it.
    contact_stiffness: 1.4e6 N/m
    # The twin's faces: drivers.ft.options.scene.damping, 2e3 N·s/m per flat face (7 N at 3.6 mm/s).
    contact_damping: 2000
    # How far the twin's PUMA runs on past the brake into a 3e6 N/m block, over its speed: 9-18 µm at 3.6 and
    # 5.1 mm/s on the 2 ms loop (bench/contact_transient.py), about 4 ms.
    run_on: 4 ms
strategy:
  # Recovery (ftgrasp's, not the thesis's): a capture that failed in a way its evidence explains (a wedge met the
  # lug sideways on the approach, a finger came down on its top; the close moved the tool toward the lug but did
  # not seat it) is tried again from the approach point re-positioned by what was learnt, at most three times (the
  # envelope's most), never beyond Table 3.1's X, Y and Z-turn tolerances: a move asked past them stops there
  # (docs/design.md, Recovery). A finger's re-position is 5 mm, about half the X tolerance, so that two reach the
  # bound: at the corners of the error box at 1.0 x every bound a lug off 9.4 mm and turned 8.6 deg puts a
  # finger's wedge 6 mm onto its top. Measured on the 64 corners at 1.0 x (bench/capture_region.py), before the
  # contact hold's limit-cycle guard: 2 retries of 3 mm seated 10, 3 of 5 mm held at the bound 41; with it 53.
  retries: 3
  retry_shift: 5 mm
  # Fingers that stopped wider than a seated lug gives (a wedge or ridge held on a face or flank by friction, the
  # arm already complied toward the lug) are opened and closed again from there, at most twice, before a retry.
  recloses: 2
# Named tool poses for `ftgrasp move NAME` (the tool frame S in the base frame): the approach point the twin
# starts at (drivers.arm.options.start_xyz, the tool pointing down), and 50 mm above it.
poses:
  approach: {xyz: [700 mm, 0 mm, 300 mm], rpy: [180 deg, 0 deg, 0 deg]}
  home: {xyz: [700 mm, 0 mm, 350 mm], rpy: [180 deg, 0 deg, 0 deg]}
