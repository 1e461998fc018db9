# The lab cell with every role on its emulator, over the real drivers' wire formats, in the wall-clock 28 ms
# loop: a hardware-in-the-loop dry run with no hardware. Start the emulators first, in another terminal:
#     ftgrasp emulate cell                                  # a spring plane under the tool
#     ftgrasp emulate cell --physics twin --scene lug --dx 3mm   # or the PyBullet twin of the cell behind the wires
# then:
#     ftgrasp check --profile lab-emulated
#     ftgrasp approach --profile lab-emulated      (also level, grasp, release)
# The values below that the twin also states agree with it: the tool (thesis.yaml's flange_to_tool 162.4 mm, the
# sensor frame at the flange, as `drivers.emulators.twin_cell` builds the twin), strategy.approach_height 50 mm
# and seat_offset 0.5 mm (the twin lug's approach_height and seat_gap; thesis.yaml), the opening window of its lug.
extends: thesis
name: lab-emulated
description: the lab cell's CAN drivers (ati-netcanoem, cia402-puma, cia401-valve) pointed at `ftgrasp emulate cell` (CAN over UDP multicast)
drivers:
  ft:
    driver: ati-netcanoem
    # 20 ms, not 10: the emulators are Python threads, and a loaded machine (or VM) delays a reply by milliseconds;
    # a reply that late makes that tick an overrun rather than a fault
    options: {interface: udp_multicast, channel: 239.74.163.2, base_id: 10, timeout_s: 20 ms}
  arm:
    driver: cia402-puma
    # The twin's wrist servos are softer than a real PUMA's (drivers/twin/servo.py): levelling on the lug bends
    # joint 5 by ~10 mrad and the jaws clamping it by 30 or more, so the following error limit is 0.1 rad here
    # rather than the driver's 0.01 (the twin's own arm driver has none).
    options: {interface: udp_multicast, channel: 239.74.163.2, node_ids: [1, 2, 3, 4, 5, 6],
              following_error_limit: 0.1 rad, pdo_timeout_s: 20 ms}
  gripper:
    driver: cia401-valve
    # the twin's jaws take 2 s for a full stroke (twin.yaml's slow close): wait for the switches that long
    options: {interface: udp_multicast, channel: 239.74.163.2, node_id: 10, open_time: 3 s, close_time: 3 s}
loop:
  clock: wall
  realtime: true
filter:
  # The twin behind the wires serves its LORD sensor model, which runs the window filter itself at 83 Hz (as
  # twin.yaml); a second one here would only add lag to the grasp's force feedback.
  kind: none
limits:
  max_speed: 20 mm/s
motions:
  backdrive:
    speed: 1.8 mm/s          # the appendix's 0.0001 mm per sample would take minutes
    max_ticks: 2000
  approach:
    max_ticks: 5000
  # As twin.yaml, for the twin behind the wires (see there).
  level:
    angular_speed: 1 deg/s
    max_ticks: 2000
  grasp:
    force_gain: [3e-7 m/N, 3e-7 m/N, 3e-7 m/N]
    torque_gain: [1e-4 rad/(N*m), 1e-4 rad/(N*m), 3e-5 rad/(N*m)]  # as thesis.yaml (see there)
    max_ticks: 1000
  force_feedback:
    settle_force: 8 N
    settle_torque: 0.3 N*m
    settle_ticks: 20
    max_ticks: 500
strategy:
  opening_window: [47.0 mm, 50.0 mm]   # the twin's lug seated (twin.yaml); needs a gripper with an opening readout
