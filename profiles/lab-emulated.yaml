# The lab cell with every role on its emulator, over the real drivers' wire formats, in the wall-clock 28 ms
# loop: a hardware-in-the-loop dry run with no hardware. Start the emulators first, in another terminal:
#     ftgrasp emulate cell
# then:
#     ftgrasp check --profile lab-emulated
#     ftgrasp approach --profile lab-emulated
extends: thesis
name: lab-emulated
description: lab-example's real drivers pointed at `ftgrasp emulate cell` (CAN over UDP multicast)
drivers:
  ft:
    driver: ati-netcanoem
    options: {interface: udp_multicast, channel: 239.74.163.2, base_id: 10, timeout_s: 10 ms}
  arm:
    driver: cia402-puma
    options: {interface: udp_multicast, channel: 239.74.163.2, node_ids: [1, 2, 3, 4, 5, 6]}
  gripper:
    driver: cia401-valve
    options: {interface: udp_multicast, channel: 239.74.163.2, node_id: 10}
loop:
  clock: wall
  realtime: true
filter:
  kind: window
  window: 4
limits:
  max_speed: 20 mm/s
motions:
  backdrive:
    speed: 1.8 mm/s          # the appendix's 0.0001 mm per sample would take minutes
    max_ticks: 2000
  approach:
    max_ticks: 5000
