"""Hydra overrides the tests share: a tiny model and short protocols."""

from __future__ import annotations

#: A tiny model so every fit takes a fraction of a second.
TINY = [
    "model=fibercal",
    "model.targets=[theta_total_deg,force_n]",
    "model.features=[flexor_mm,extensor_mm,intensity_ratio,direction]",
    "model.hidden_units=3",
    "model.n_restarts=1",
    "model.epochs=15",
    "model.train_stride=2",
    "model.prior=none",
    "model.per_target={}",
    "train.n_jobs=1",
    "train.progress=false",
]

#: A short sweep: 3 s rest, then 0 -> 120 -> 0 in 40 deg steps (about 10 simulated seconds).
SHORT_CAPTURE = [
    "protocol.phases.0.duration_s=2",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=40",
    "protocol.phases.1.dwell_s=0.3",
    "protocol.phases.1.move_s=0.6",
]

#: Rest 1 s, then 0 -> 60 -> 120 -> 60 -> 0 deg: about 3.5 s of protocol.
SHORT_LIVE = [
    "protocol.phases.0.duration_s=1.0",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=60",
    "protocol.phases.1.dwell_s=0.1",
    "protocol.phases.1.move_s=0.5",
]
