# Random reachable postures, for coverage of the joint space.
name: random
phases:
  - {kind: rest, duration_s: 3.0}
  - {kind: random, n_postures: 40, dwell_s: 0.8}
