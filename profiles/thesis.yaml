# The testbed of the grasping thesis (Greiner, MIT; JPL Telerobot Testbed, PUMA 560 + LORD wrist sensor),
# every parameter written in the units the thesis uses. Sources: docs/thesis-numbers.md.
# This profile sets parameters only; `twin` extends it with the simulated drivers, `lab-example` with real ones.
name: thesis
description: the JPL testbed's parameters, as the thesis and its appendix code give them
drivers:
  ft: {driver: twin-ft}
  arm: {driver: twin-arm}
  gripper: {driver: twin-gripper}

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
    max_ticks: 536                 # the appendix's sample buffer: 536 samples, 15 s at 28 ms
  backdrive:                   # BACKDRIVE_MODE, thesis 4.4
    speed: 0.0001 mm / (28 ms)     # back_drive default per sample
    force_threshold: -8 FTU        # BACK_THRESHOLD
    max_ticks: 536
  level:                       # ROTATE_MODE, thesis 4.3 / 5.3.2
    angular_speed: 0.0001 rad / (28 ms)  # rot_drive default per sample
    torque_threshold: 200 LTU      # ROT_THRESHOLD 200 = 50 FTU*in = 1.766 N*m
    max_ticks: 536

strategy:
  approach_height: 5 cm        # the approach point is 5 cm above the lug frame (5.2)
  # Seated, the finger bottoms float above the lug top: the grooves, not the feet, set the height. The thesis gives
  # no number; 0.5 mm is the twin lug's (drivers.ft.options.scene.lug.seat_gap), which this profile's drivers use
  # and `ftgrasp profile check` holds it to. A real lug sets its own.
  seat_offset: 0.5 mm
  tolerances:                  # Table 3.1: beyond any of these the grasp is reported failed (3.3)
    dx: 0.37 in
    dy: 0.34 in
    dz: 0.25 in
    rx: 11.1 deg
    ry: 6.3 deg
    rz: 8.6 deg
