# An example for a real cell: a Robotiq FT 300 on RS-485, a PUMA 560 retrofitted with six CiA 402 drives on
# CAN, and a pneumatic gripper on a CiA 401 I/O node. Copy it and change ports, node ids and the tool frame.
extends: thesis
name: lab-example
description: real drivers over their own protocols (edit the ports and ids for your cell)
drivers:
  ft:
    driver: robotiq-ft300
    options:
      port: /dev/ttyUSB0        # any pyserial URL: /dev/ttyUSB0, socket://host:port, rfc2217://host:port
      slave_id: 9
  arm:
    driver: cia402-puma
    options:
      interface: socketcan
      channel: can0
      bitrate: 1000000
      node_ids: [1, 2, 3, 4, 5, 6]
  gripper:
    driver: cia401-valve
    options:
      interface: socketcan
      channel: can0
      node_id: 10
      # A position sensor on the cylinder, wired to the node's first analog input (0x6401 sub 1, INTEGER16), gives
      # the finger opening: read its counts closed and fully open and put them here. Without it the gripper has
      # reed switches only (`ftgrasp check` says which), and the grasp decides from the switches, the wrench and
      # the arm's pose instead of the opening window.
      # opening: {counts: [1200, 29800], mm: [0 mm, 80 mm]}
loop:
  clock: wall
  realtime: true
tool:
  flange_to_sensor: {xyz: [0 mm, 0 mm, 0 mm]}
  flange_to_tool: {xyz: [0 mm, 0 mm, 162.4 mm]}
payload:
  mass: 0.9 kg                  # replace with `ftgrasp calibrate` output: payload: {file: payload.yaml}
  com: [0 mm, 0 mm, 60 mm]
limits:
  max_force: 300 N
  max_torque: 20 N*m
  max_speed: 20 mm/s
motions:
  approach:
    # ftgrasp's approach: free_speed until the band the part can be in, then the contact speed the peak budget
    # allows (docs/design.md, Making contact). It moves fast for strategy.approach_height less the Z tolerance:
    # set strategy.approach_height to the nominal distance from the start to the part, and contact_stiffness to
    # your fixture's (the default 3e6 N/m assumes steel on steel); `ftgrasp check` prints the sensing delay.
    # The thesis's constant-speed law: schedule: constant, rate_detection: false.
    schedule: budget
    rate_detection: true
    free_speed: 20 mm/s
