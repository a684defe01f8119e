"""The twin's tendon load cell: the flexor tension plus the cell's noise, recorded per sample."""

from __future__ import annotations

import dataclasses

import numpy as np

from rig.config import load_rig_config
from rig.sim import make_sim_rig, run_sweep


def test_tendon_cell_reads_the_flexor_tension() -> None:
    cfg = load_rig_config("sim")
    assert cfg.board.tendon_load_cell
    rig = make_sim_rig(cfg)
    out = run_sweep(rig, np.linspace(0, 120, 6), dwell_s=0.2, control_hz=50.0)
    steps = [r for r in out.truth if r["source"] == "step"]
    cell = np.array([s.tendon_force_n for s in out.board])
    truth = np.array([r["flexor_tension_n"] for r in steps])[: cell.size]
    noise = cfg.sim.contact.tendon_load_cell_noise_n
    assert truth.max() - truth.min() > 0.5  # the sweep loads the tendon
    resid = cell - truth
    assert abs(resid.mean()) < 4 * noise / np.sqrt(resid.size)
    assert 0.7 * noise < resid.std() < 1.3 * noise


def test_no_tendon_cell_gives_none() -> None:
    cfg = load_rig_config("sim")
    cfg = dataclasses.replace(cfg, board=dataclasses.replace(cfg.board, tendon_load_cell=False))
    rig = make_sim_rig(cfg)
    out = run_sweep(rig, [0.0, 30.0], dwell_s=0.1, control_hz=50.0)
    assert out.board and all(s.tendon_force_n is None for s in out.board)
