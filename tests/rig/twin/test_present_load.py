"""Present load as the XL430 reports it: from current, with gear friction, offset and noise."""

from __future__ import annotations

import numpy as np
import pytest

from rig.kinematics import load_units_from_tendon_n, ticks_from_mm
from tests.helpers.twin_rig import QUIET, started_rig, twin_config


def _hold(rig, flexor_mm: float, extensor_mm: float, hold_s: float = 1.5, reads: int = 60):
    """Move both tendons, wait until they arrive, then read the motors ``reads`` times."""
    rig.motors.write_goal(
        round(float(ticks_from_mm(flexor_mm))), round(float(ticks_from_mm(extensor_mm)))
    )
    rig.clock.advance_s(hold_s)
    out = []
    for _ in range(reads):
        rig.clock.advance_s(0.02)
        state = rig.motors.read_state()
        world = rig.world
        true_units = float(load_units_from_tendon_n(world.state.flexor_n, world.cfg.motor))
        out.append((state.flexor_load, true_units))
    return np.asarray(out, dtype=float)


def test_off_gives_the_exact_load_rounded() -> None:
    rig = started_rig(twin_config(3, **QUIET, twin__motors__present_load__enabled=False))
    got = _hold(rig, 3.0, 4.0)
    np.testing.assert_array_equal(got[:, 0], np.round(got[:, 1]))


def test_loading_reads_high_and_unloading_low_at_the_same_travel() -> None:
    # No noise, no offset: what remains is the gear friction's band around the true load.
    cfg = twin_config(
        3, **QUIET, twin__motors__present_load__noise_units=0.0,
        twin__motors__present_load__offset_units=0.0,
    )  # fmt: skip
    p = cfg.twin.motors.present_load
    rig = started_rig(cfg)
    up = _hold(rig, 3.0, 4.0)
    _hold(rig, 5.0, 6.0)
    down = _hold(rig, 3.0, 4.0)
    band_up = p.deadband_units + p.deadband_load_fraction * up[:, 1]
    band_down = p.deadband_units + p.deadband_load_fraction * down[:, 1]
    assert np.all(np.abs(up[:, 0] - (up[:, 1] + band_up)) <= 0.5 + 1e-9)
    assert np.all(np.abs(down[:, 0] - (down[:, 1] - band_down)) <= 0.5 + 1e-9)


def test_noise_and_offset_as_configured() -> None:
    p = twin_config(0).twin.motors.present_load
    offsets, noise = [], []
    for seed in range(12):
        rig = started_rig(
            twin_config(
                seed,
                twin__motors__present_load__deadband_units=0.0,
                twin__motors__present_load__deadband_load_fraction=0.0,
            )
        )
        got = _hold(rig, 2.0, 3.0, reads=200)
        err = got[:, 0] - got[:, 1]
        offsets.append(err.mean())
        noise.append(err.std())
    # The read noise (plus the register's rounding) and the per-session zero offset.
    assert np.median(noise) == pytest.approx(np.hypot(p.noise_units, 12**-0.5), rel=0.2)
    assert np.std(offsets) == pytest.approx(p.offset_units, rel=0.5)


def test_the_load_stream_leaves_the_other_streams_alone() -> None:
    # Its own random stream: switching the model's noise off changes no position read.
    a = started_rig(twin_config(5))
    b = started_rig(twin_config(5, twin__motors__present_load__noise_units=0.0))
    ra, rb = _hold(a, 2.0, 3.0, reads=5), _hold(b, 2.0, 3.0, reads=5)
    np.testing.assert_allclose(ra[:, 1], rb[:, 1], rtol=0, atol=1e-9)
    sa, sb = a.motors.read_state(), b.motors.read_state()
    assert (sa.flexor_ticks, sa.extensor_ticks) == (sb.flexor_ticks, sb.extensor_ticks)
