# The testbed of the grasping thesis (Greiner, MIT; JPL Telerobot Testbed, PUMA 560 + LORD wrist sensor),
# every parameter written in the units the thesis uses. Sources: docs/thesis-numbers.md.
# `twin` extends it with the twin's run settings, `lab-example` with real drivers. `ftgrasp grasp --profile thesis`
# grasps on the twin: where an appendix value cannot, the value that does is here with its reason ("twin:").
name: thesis
description: the JPL testbed's parameters, as the thesis and its appendix code give them
drivers:
  ft: {driver: twin-ft}
  arm: {driver: twin-arm}
  gripper:
    driver: twin-gripper
    options:
      rest: open           # the fingers start open, above the lug (the approach opens them anyway)
      # twin: flow controls set for a slow close, each jaw at 20 mm/s. The cylinder's own 0.3 s stroke slams the
      # jaws onto the flanks faster than the arm can follow: the torque ceiling (limits.max_torque) faults.
      stroke_time: 2 s

loop:
  period: 28 ms                # RCCL/MOPER sample period (35.7 Hz); about 20 ms of it free for F/T work

tool:
  flange_to_tool:
    xyz: [0 mm, 0 mm, 162.4 mm]  # appendix: tool_length 162.4 mm, flange to the plate tool's bottom surface
  surface: {shape: plane}        # contact points are sought on the flat bottom (5.3.1)

filter:
  kind: window                 # LORD window smoothing, average of the last 4 readings (6.5.1)
  window: 4

bias:
  samples: 4                   # appendix: initforce from one filtered (4-averaged) reading

limits:
  max_payload: 5 lb            # PUMA payload in motion, with gripper, fingers and ORU

motions:
  approach:                    # FOR_DRIVE_MODE, thesis 4.2
    direction: [0.0, 0.0, 1.0]     # appendix default direction, tool frame
    speed: 3.6 mm/s                # for_drive: 0.1 mm per 28 ms sample, "3.6 mm/sec" in 6.5.1
    force_threshold: 50 FTU        # FOR_THRESHOLD
    max_distance: 300 mm           # maxdist default
    position_tolerance: 0.01 mm    # POS_THRESHOLD
    max_ticks: 536                 # the appendix's sample buffer: 536 samples, 15 s at 28 ms (53.6 mm free)
    schedule: constant             # one speed from the start to the contact, contact at the threshold only
    rate_detection: false
    # Not in the appendix (it looked at fdiff along dir only): a sideways force of FOR_THRESHOLD fails the approach.
    max_lateral_force: 50 FTU
  backdrive:                   # BACKDRIVE_MODE, thesis 4.4
    # twin: the appendix's back_drive, 0.0001 mm per sample, backs 0.054 mm in its 536 samples: 11 N of relief on
    # the twin's 200 N/mm contact, so the relieve fails with the tool pressing about 216 N. 1.8 mm/s (0.05 mm a
    # sample, half the approach's for_drive) relieves it in a few dozen samples, inside the 536.
    speed: 1.8 mm/s
    force_threshold: -8 FTU        # BACK_THRESHOLD
    max_ticks: 536
    max_lateral_force: 100 FTU     # twice FOR_THRESHOLD: the 500 % overshoot (6.5.2) on an 11.1° tilt leans 49 FTU
  level:                       # ROTATE_MODE, thesis 4.3 / 5.3.2
    angular_speed: 0.0001 rad / (28 ms)  # rot_drive default per sample
    torque_threshold: 200 LTU      # ROT_THRESHOLD 200 = 50 FTU*in = 1.766 N*m
    max_ticks: 536
  # Inward finger motion and center (5.4, 4.5): the thesis gives no gains. twin: the jaws press the lug's 45°
  # flanks with a constant pneumatic force, a stiff clamp (about 7e5 N/m) seen through a sensor two ticks late, so
  # the gains stay small: K·k·lag < 0.5. 3e-7 m/N per tick moves 0.03 mm a tick under 100 N. About X and Y,
  # 1e-4 rad/(N·m) against the clamp's rigid-body 4500 N·m/rad is a loop gain of 0.45 (2e-4, 0.9, rocked the tool
  # about Y at 17.9 Hz, half the tick rate, with the twin's jaws made to press with the cylinder's whole 157 N,
  # and the fingers never came to rest; they hold with about 64 N now: drivers/twin/gripper.py). About Z the faces (A) align the lug anyway. The schema's defaults (5e-6 m/N, 5e-5
  # rad/(N·m)) fault on the torque ceiling.
  grasp:
    force_gain: [3e-7 m/N, 3e-7 m/N, 3e-7 m/N]
    torque_gain: [1e-4 rad/(N*m), 1e-4 rad/(N*m), 3e-5 rad/(N*m)]
    max_ticks: 1000
  # The center step: the residual averaged over settle_ticks. twin: the clamp chatters by a few newtons about the
  # seat (a pneumatic jaw on a flank is a relay), so the schema's 2 N / 0.05 N·m never settles.
  force_feedback:
    settle_force: 8 N
    settle_torque: 0.3 N*m
    settle_ticks: 20
    max_ticks: 500

strategy:
  approach_height: 5 cm        # the approach point is 5 cm above the lug frame (5.2)
  # Seated, the finger bottoms float above the lug top: the grooves, not the feet, set the height. The thesis gives
  # no number; 0.5 mm is the twin lug's (drivers.ft.options.scene.lug.seat_gap), which this profile's drivers use
  # and `ftgrasp profile check` holds it to. A real lug sets its own.
  seat_offset: 0.5 mm
  # Verify's opening check (3.3): without it (the schema's 0 to 1 m) a wedge resting on a face would pass. The thesis
  # gives no number; the twin's lug (drivers/twin/lug.py): 114 mm between the grooved faces, 0.15 mm fit each
  # side, so a seated lug leaves the fingers 48.5 mm open; one wedge on a face leaves 54.9 mm, one ridge 57.7.
  opening_window: [47.0 mm, 50.0 mm]
  tolerances:                  # Table 3.1: beyond any of these the grasp is reported failed (3.3)
    dx: 0.37 in
    dy: 0.34 in
    dz: 0.25 in
    rx: 11.1 deg
    ry: 6.3 deg
    rz: 8.6 deg
  # A reading is within a tolerance when within it plus this: its own uncertainty. Seated, the fingers locate the
  # lug to its 0.15 mm fit each side; the two fits taken opposite ways across the 114 mm between its grooved faces
  # turn it by 0.15 deg. A lug exactly on a bound
  # read 0.003-0.08 mm and 0.01-0.04 deg past it on the twin; without the allowance each axis on its bound refused
  # it about half the time, all six (a corner of Table 3.1's box) nearly always.
  tolerance_allowance: {dx: 0.15 mm, dy: 0.15 mm, dz: 0.15 mm, rx: 0.15 deg, ry: 0.15 deg, rz: 0.15 deg}
