"""Protocols from YAML to setpoint timelines."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.capture.protocols import build_timeline, total_for_mcp_deg
from pipeline.config import compose, validate_config
from rig.kinematics import joint_angles_from_total


def _timeline(protocol: str, *overrides: str, seed: int = 0):
    cfg = validate_config(compose([f"protocol={protocol}", *overrides]))
    return cfg, build_timeline(cfg.protocol, cfg.rig.finger, seed)


def test_every_protocol_starts_at_rest() -> None:
    for name in ("sweep", "random", "press"):
        cfg, tl = _timeline(name)
        first = tl.segments[0]
        assert first.kind == "rest"
        assert first.end_s - first.start_s >= cfg.protocol.phases[0].duration_s
        for t in np.linspace(first.start_s, first.end_s, 7):
            sp = tl.setpoint_at(t)
            assert sp.total_deg == 0.0 and sp.depth_mm == 0.0


def test_sweep_goes_up_and_back_with_dwell() -> None:
    cfg, tl = _timeline("sweep", "protocol.phases.1.cycles=1", "protocol.phases.1.step_deg=30")
    sweep = cfg.protocol.phases[1]
    levels = tl.total_deg[tl.t_s > tl.segments[1].start_s]
    assert levels.max() == pytest.approx(120.0)
    # 0 30 60 90 120 90 60 30 0, each reached by a ramp then held for the dwell.
    plateaus = [v for i, v in enumerate(levels[1:], 1) if v == levels[i - 1]]
    np.testing.assert_allclose(plateaus, [0, 30, 60, 90, 120, 90, 60, 30, 0])
    expected = 9 * (sweep.move_s + sweep.dwell_s)
    assert tl.segments[1].end_s - tl.segments[1].start_s == pytest.approx(expected)
    mid = tl.setpoint_at(tl.segments[1].start_s + sweep.move_s + sweep.dwell_s + sweep.move_s / 2)
    assert mid.total_deg == pytest.approx(15.0)


def test_random_postures_are_reachable_and_seeded() -> None:
    cfg, a = _timeline("random", seed=1)
    _, b = _timeline("random", seed=1)
    _, c = _timeline("random", seed=2)
    np.testing.assert_array_equal(a.total_deg, b.total_deg)
    assert not np.array_equal(a.total_deg, c.total_deg)
    lo, hi = cfg.protocol.phases[1].total_deg
    assert a.total_deg.min() >= lo and a.total_deg.max() <= hi
    assert len(np.unique(a.total_deg)) > cfg.protocol.phases[1].n_postures // 2


def test_press_cycles_each_surface_and_frequency_at_each_posture() -> None:
    cfg, tl = _timeline("press")
    press = cfg.protocol.phases[1]
    loaded = [s for s in tl.segments if s.surface != "none"]
    combos = {(s.surface, s.frequency_hz) for s in loaded}
    assert combos == {(s, f) for s in press.surfaces for f in press.frequencies_hz}
    assert len(loaded) == len(press.mcp_deg) * len(press.surfaces) * len(press.frequencies_hz)
    for s in loaded:
        # A full triangle cycle at f lasts 1/f, plus the dwell after it.
        assert s.end_s - s.start_s == pytest.approx(press.cycles / s.frequency_hz + press.dwell_s)
        peak = tl.setpoint_at(s.start_s + 0.5 / s.frequency_hz)
        assert peak.depth_mm == pytest.approx(press.depth_mm[1])
        assert peak.segment == s
    # Postures are MCP angles reached through the coupling.
    totals = sorted({round(tl.setpoint_at(s.start_s).total_deg, 9) for s in loaded})
    mcp = joint_angles_from_total(np.array(totals), cfg.rig.finger)[:, 2]
    np.testing.assert_allclose(mcp, sorted(press.mcp_deg), atol=1e-9)
    assert total_for_mcp_deg(0.0, cfg.rig.finger) == 0.0


def test_segments_tile_the_timeline() -> None:
    for name in ("sweep", "random", "press"):
        _, tl = _timeline(name)
        ends = [s.end_s for s in tl.segments[:-1]]
        starts = [s.start_s for s in tl.segments[1:]]
        np.testing.assert_allclose(ends, starts)
        assert tl.segments[-1].end_s == pytest.approx(tl.duration_s)
