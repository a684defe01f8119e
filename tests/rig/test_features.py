"""The shared feature code: the same numbers offline (align) and online (estimator)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import default_rig
from rig.features import (
    direction_from_flexor_mm,
    features_from_raw,
    i0_from_rest_counts,
    photodiode_v_from_counts,
)
from rig.kinematics import ticks_from_mm


def test_features_invert_the_tick_conversion_and_normalise_by_i0() -> None:
    rig = default_rig()
    mm = np.array([0.0, 1.5, 6.0])
    ticks = ticks_from_mm(mm, rig.motor) + 7.0
    flex, ext, ratio = features_from_raw(
        ticks, -ticks, [800, 700, 600], i0_counts=800.0, rest_ticks=(7.0, -7.0), motor=rig.motor
    )
    np.testing.assert_allclose(flex, mm, atol=1e-12)
    np.testing.assert_allclose(ext, -mm, atol=1e-12)
    np.testing.assert_allclose(ratio, [1.0, 0.875, 0.75])


def test_photodiode_volts_use_the_board_adc() -> None:
    board = default_rig().board
    assert photodiode_v_from_counts(1 << board.adc_bits, board) == pytest.approx(board.vref_v)


def test_i0_is_robust_to_a_glitch_and_refuses_a_dark_led() -> None:
    assert i0_from_rest_counts([800, 801, 799, 0, 800, np.nan]) == 800.0
    with pytest.raises(ValueError, match="LED off"):
        i0_from_rest_counts([0, 0, 0])
    with pytest.raises(ValueError, match="no photodiode samples"):
        i0_from_rest_counts([])


def test_direction_ignores_noise_within_the_deadband() -> None:
    rng = np.random.default_rng(0)
    up = np.linspace(0, 5, 200)
    x = np.concatenate([up, up[::-1]]) + rng.normal(0, 0.005, 400)
    d = direction_from_flexor_mm(x, deadband_mm=0.05)
    assert (d[:195] == 1).all() and (d[210:] == -1).all()
    assert np.count_nonzero(np.diff(d)) == 1


def test_front_end_passes_motor_loads_through_as_features() -> None:
    from rig.front_end import StreamingFrontEnd

    fe = StreamingFrontEnd()
    fe.rezero(0, 0, i0_counts=800.0)
    fe.update_photodiode(700, t_s=0.0)
    fe.update_motors(10, 20, t_s=0.0)
    f = fe.features(0.0)
    assert np.isnan(f["flexor_load"]) and np.isnan(f["extensor_load"])  # not read: NaN
    fe.update_motors(10, 20, t_s=0.02, flexor_load=153, extensor_load="bad")
    f = fe.features(0.02)
    assert f["flexor_load"] == 153.0 and np.isnan(f["extensor_load"])
