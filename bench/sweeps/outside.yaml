# Outside the bounds: 32 points uniform within ± 2 × every Table 3.1 bound at once (numpy's generator, seed 7),
# so the largest error of nearly every point is 1.2-2 × its bound. A success there must be a true one.
name: outside
command: grasp
design: {kind: uniform, fraction: 2.0, n: 32, seed: 7}
