# Every sign combination of ± 0.6 × the Table 3.1 bound on all six axes at once (64 grasps).
name: corners-0.6
command: grasp
design: {kind: corners, fraction: 0.6}
