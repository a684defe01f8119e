"""The twin's tendon load cell and its stage XL430: what the board and the stage report."""

from __future__ import annotations

import dataclasses

import numpy as np

from rig.config import load_rig_config
from rig.twin import make_twin_rig, run_sweep


def test_tendon_cell_reads_the_flexor_tension() -> None:
    cfg = load_rig_config("twin")
    assert cfg.board.tendon_load_cell
    rig = make_twin_rig(cfg)
    out = run_sweep(rig, np.linspace(0, 120, 6), dwell_s=0.2, control_hz=50.0)
    steps = [r for r in out.truth if r["source"] == "step"]
    cell = np.array([s.tendon_force_n for s in out.board])
    truth = np.array([r["flexor_tension_n"] for r in steps])[: cell.size]
    noise = cfg.twin.contact.tendon_load_cell_noise_n
    assert truth.max() - truth.min() > 0.5  # the sweep loads the tendon
    resid = cell - truth
    assert abs(resid.mean()) < 4 * noise / np.sqrt(resid.size)
    assert 0.7 * noise < resid.std() < 1.3 * noise


def test_no_tendon_cell_gives_none() -> None:
    cfg = load_rig_config("twin")
    cfg = dataclasses.replace(cfg, board=dataclasses.replace(cfg.board, tendon_load_cell=False))
    rig = make_twin_rig(cfg)
    out = run_sweep(rig, [0.0, 30.0], dwell_s=0.1, control_hz=50.0)
    assert out.board and all(s.tendon_force_n is None for s in out.board)


def test_twin_stage_reads_whole_lead_screw_ticks() -> None:
    cfg = load_rig_config("twin")
    rig = make_twin_rig(cfg)
    rig.start()
    rig.stage.set_surface("soft")
    rig.stage.move_to(3.0)
    rig.clock.sleep_until_ns(rig.clock.now_ns() + 234_567_891)  # part of the way there
    state = rig.stage.read_state()
    ticks_per_mm = cfg.motor.ticks_per_rev / cfg.stage.lead_screw_pitch_mm
    assert 0.0 < state.position_mm < 3.0
    assert state.position_mm * ticks_per_mm == round(state.position_mm * ticks_per_mm)
    assert abs(state.position_mm - rig.world.stage.position_mm) <= 0.5 / ticks_per_mm
    assert 0 <= state.device_time_ms < cfg.stage.clock_wrap_ms == 32768  # the XL430's tick
