# The twin with a fast wrist sensor and a 2 ms loop: an ATI-class sensor (drivers.ft.options.model: ati, an
# Ethernet Axia at 7912 Hz inside, 288 us RDT latency; drivers/twin/sensor_model.py AtiSensorModel, with its
# sources) read every 2 ms instead of the testbed's LORD sensor every 28 ms. Everything else is twin.yaml's.
#
# Every parameter counted in ticks is set so that it spans the same time as in twin.yaml (through thesis.yaml and
# the schema's defaults) at 28 ms: N ticks there are 14 N here. Rates per second (speeds, stopped_speed) and the
# laws written per period (approach, backdrive, level: increment = speed × period) scale by themselves; the gains
# written per tick (motions.grasp, motions.force_feedback) do not, and are 2/28 of theirs here, so that the arm
# moves as fast per newton as it did: the same loop in continuous time (on the lug, --seed 1/2/3, the closing
# peaks 127/147/129 N against 122/142/129 N at 28 ms; thesis.yaml's gains unscaled, 14 times faster per second,
# also grasp at 2 ms, with 69/82/72 N, in a third of the ticks).
extends: twin
name: twin-fast
description: the PyBullet twin with a fast ATI-class wrist sensor (7.9 kHz inside) and a 2 ms control loop
drivers:
  ft:
    options:
      model: ati       # the model's defaults are an Ethernet Axia80-M20 (SI-500-20); options under .ati
      # An Axia80-M20 reads at most 20 N*m, and on the lug the closing jaws push the tool sideways by up to 130 N
      # 168 mm below the sensor: 20.3 N*m at 28 ms on a Table 3.1-bounded pose (--seed 1), saturated. This cell
      # takes the larger Axia90-M50 (ATI 9620-05-C-Ethernet Axia-02, Table 5.8, calibration range 0: Fx, Fy 1000
      # N, Fz 2000 N, T 50 N*m), same electronics and rates (Table 5.5), and its noise by the same reading of ATI's
      # 0.05 % of full scale (9610-05-Ethernet Axia-09, Table 14.5) as +-3 sigma.
      ati:
        sensing_range: [1000 N, 1000 N, 2000 N, 50 N*m, 50 N*m, 50 N*m]
        force_noise: [0.1667 N, 0.1667 N, 0.3333 N]
        torque_noise: [0.008333 N*m, 0.008333 N*m, 0.008333 N*m]
loop:
  period: 2 ms
  # 4 ticks at 28 ms were 112 ms; the watchdog waits max(stale_ticks, stale_time / period) ticks, so 112 ms here.
  # (stale_ticks 56 would do the same, but its envelope bound, 10, is counted in 28 ms ticks.)
  stale_time: 112 ms
bias:
  samples: 56          # thesis 4 × 28 ms = 112 ms
motions:
  approach:
    max_ticks: 280000  # twin 20000 × 28 ms = 560 s
    rate_window: 448   # 32 new samples: one a tick at 28 ms (the LORD's 83 Hz), 0.9 s; one a tick here too
  backdrive:
    max_ticks: 28000   # twin 2000 × 28 ms = 56 s
  level:
    max_ticks: 28000   # twin 2000 × 28 ms = 56 s
    samples: 560       # 40 × 28 ms = 1.12 s of static samples for the contact point
    flush_window: 140  # 10 × 28 ms = 280 ms
  grasp:
    max_ticks: 14000   # thesis 1000 × 28 ms = 28 s
    settle_ticks: 140  # 10 × 28 ms = 280 ms
    # thesis.yaml's per-tick gains × 2/28 (3e-7 m/N; 1e-4, 1e-4, 3e-5 rad/(N*m) per 28 ms tick)
    force_gain: [2.142857e-8 m/N, 2.142857e-8 m/N, 2.142857e-8 m/N]
    torque_gain: [7.142857e-6 rad/(N*m), 7.142857e-6 rad/(N*m), 2.142857e-6 rad/(N*m)]
  force_feedback:
    max_ticks: 7000    # thesis 500 × 28 ms = 14 s
    settle_ticks: 280  # thesis 20 × 28 ms = 560 ms
    # the schema's per-tick gains (2e-5 m/N, 2e-3 rad/(N*m) per 28 ms tick) × 2/28
    force_gain: [1.428571e-6 m/N, 1.428571e-6 m/N, 1.428571e-6 m/N]
    torque_gain: [1.428571e-4 rad/(N*m), 1.428571e-4 rad/(N*m), 1.428571e-4 rad/(N*m)]
  move:
    max_ticks: 140000  # 10000 × 28 ms = 280 s
watchdog:
  # 10 new samples at 28 ms were 280 ms; 140 here would be too, but the envelope caps the count at 100 (its bound
  # is "2.8 s at 28 ms", counted in ticks). 100 is 200 ms, a stricter check, and it cannot fire on this sensor
  # moving: with counts of 1e-6 N and 0.17 N of noise, six axes never repeat exactly. The check also wants
  # frozen_travel (0.5 mm).
  frozen_samples: 100
calibrate:
  samples: 2100        # 150 × 28 ms = 4.2 s per pose
