# Chapter V: total angle 0 -> 120 -> 0 deg in steps, with dwell, at the session's pre-tension.
name: sweep
phases:
  - {kind: rest, duration_s: 3.0}
  - {kind: sweep, total_deg: [0.0, 120.0], step_deg: 5.0, cycles: 2, dwell_s: 0.5}
