# Every sign combination of ± 1.0 × the Table 3.1 bound on all six axes at once (64 grasps).
name: corners-1.0
command: grasp
design: {kind: corners, fraction: 1.0}
