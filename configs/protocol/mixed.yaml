# The default data set of `make all`: one session covers the thesis's three experiments in about a
# minute — a total-angle sweep (ch. V), random reachable postures, and presses of the tip on both
# surfaces at two postures (ch. VI), so every target (angles and force) has data in every session.
name: mixed
phases:
  - {kind: rest, duration_s: 2.0}
  - {kind: sweep, total_deg: [0.0, 120.0], step_deg: 10.0, cycles: 1, dwell_s: 0.3, move_s: 0.6}
  - {kind: random, n_postures: 9, dwell_s: 0.4, move_s: 0.8}
  - kind: press
    mcp_deg: [10.0, 30.0]
    surfaces: [soft, hard]
    depth_mm: [0.0, 4.0]
    frequencies_hz: [0.2]
    dwell_s: 0.3
