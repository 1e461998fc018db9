# Uniform within ± 0.8 × every Table 3.1 bound at once (64 grasps, numpy's generator, seed 1).
name: uniform-0.8
command: grasp
design: {kind: uniform, fraction: 0.8, n: 64, seed: 1}
