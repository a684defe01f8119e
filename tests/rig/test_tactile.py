"""The soft tactile pad's twin (tilt/force -> intensity, 3 Hz, noise) and its calibration."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import ConfigError, TactileConfig, default_rig, load_rig_config, validate
from rig.controllers.tactile import (
    TactileCalibration,
    TactileSensor,
    _tilt_rad_scalar,
    deformation_from_tilt_mm,
    tilt_from_deformation_rad,
)


@pytest.fixture
def cfg() -> TactileConfig:
    c = default_rig().tactile
    assert c is not None
    return c


def test_eq1_inverts_and_is_odd(cfg: TactileConfig) -> None:
    theta = np.linspace(-2.0, 2.0, 401)
    z = deformation_from_tilt_mm(theta, cfg.pad_height_mm)
    np.testing.assert_allclose(tilt_from_deformation_rad(z, cfg.pad_height_mm), theta, atol=1e-9)
    np.testing.assert_allclose(z, -deformation_from_tilt_mm(-theta, cfg.pad_height_mm))
    # Small tilts: the ridge tip moves l theta / 2.
    assert float(deformation_from_tilt_mm(1e-3, 15.0)) == pytest.approx(15.0 * 1e-3 / 2, rel=1e-6)
    # The 1 kHz loop's scalar inverse agrees with the vectorised one.
    for zz in (0.0, 0.01, 0.5, 1.3, -0.7, 5.0):
        assert _tilt_rad_scalar(zz, 15.0) == pytest.approx(
            float(tilt_from_deformation_rad(zz, 15.0)), abs=1e-9
        )


def test_calibration_inverts_its_own_model(cfg: TactileConfig) -> None:
    cal = TactileCalibration(cfg)
    for force in (1.0, 2.5, 5.0):
        assert cal.normal_force_n(cal.ratio(force, 0.0)) == pytest.approx(force, rel=1e-9)
        for z in (0.0, 0.4, 1.3):
            r = cal.reading(cal.ratio(force, z), force)
            assert r.valid and r.deformation_mm == pytest.approx(z, abs=1e-9)
    # The seed's line: 10 deg of tilt costs 0.3871 of the untilted intensity (1.002).
    z10 = float(deformation_from_tilt_mm(math.radians(10.0), cfg.pad_height_mm))
    assert cal.ratio(0.0, z10) == pytest.approx((1.002 - 0.3871) / 1.002, rel=1e-9)


def test_the_twin_pad_misses_the_seed_line_by_its_rmse(cfg: TactileConfig) -> None:
    sensor = TactileSensor(cfg, np.random.default_rng(0))
    tilt = np.linspace(0.0, 10.0, 2001)
    z = deformation_from_tilt_mm(np.radians(tilt), cfg.pad_height_mm)
    twin = np.array([sensor.static_ratio(0.0, v) for v in z]) * cfg.tilt_offset
    line = cfg.tilt_slope_per_deg * tilt + cfg.tilt_offset
    rmse = float(np.sqrt(np.mean((twin - line) ** 2)))
    assert rmse == pytest.approx(cfg.tilt_fit_rmse, rel=0.05)
    # ... and a least-squares line through the twin's curve recovers the seed's fit.
    p1, p2 = np.polyfit(tilt, twin, 1)
    assert p1 == pytest.approx(cfg.tilt_slope_per_deg, rel=1e-3)
    assert p2 == pytest.approx(cfg.tilt_offset, rel=1e-3)


def _sine_gain(cfg: TactileConfig, freq_hz: float) -> float:
    quiet = dataclasses.replace(cfg, noise_std=0.0)
    sensor = TactileSensor(quiet, np.random.default_rng(0))
    dt = 1e-3
    t = np.arange(0.0, 6.0, dt)
    force = 3.0 + 1.0 * np.sin(2 * np.pi * freq_hz * t)
    out = np.empty_like(t)
    for i, (ti, fi) in enumerate(zip(t, force, strict=True)):
        sensor.advance(ti, dt, fi, 0.0)
        out[i] = sensor.static_ratio(fi, 0.0) if i == 0 else sensor._y
    late = t > 3.0
    amp_in = cfg.force_slope_per_n * 1.0
    return float((out[late].max() - out[late].min()) / 2 / amp_in)


def test_bandwidth_is_3_hz(cfg: TactileConfig) -> None:
    assert _sine_gain(cfg, 3.0) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    # First order: |H| = 1 / sqrt(1 + (f / 3 Hz)^2), 0.949 at 1 Hz.
    assert _sine_gain(cfg, 1.0) == pytest.approx(1 / math.sqrt(1 + (1 / 3) ** 2), rel=0.02)


def test_samples_come_at_the_board_rate_with_the_configured_noise(cfg: TactileConfig) -> None:
    sensor = TactileSensor(cfg, np.random.default_rng(1))
    dt = 1e-3
    times, values = [], []
    for i in range(1, 10001):
        sensor.advance(i * dt, dt, 2.0, 0.3)
        ts, v = sensor.sample()
        if not times or ts > times[-1]:
            times.append(ts)
            values.append(v)
    assert np.median(np.diff(times)) == pytest.approx(1.0 / cfg.rate_hz, rel=1e-6)
    assert np.std(values) == pytest.approx(cfg.noise_std, rel=0.1)
    assert np.mean(values) == pytest.approx(sensor.static_ratio(2.0, 0.3), abs=3e-4)


def test_faults_stale_invalid_dark_saturated(cfg: TactileConfig) -> None:
    sensor = TactileSensor(cfg, np.random.default_rng(2))
    sensor.stale_after_s = 0.5
    for i in range(1, 1001):
        sensor.advance(i * 1e-3, 1e-3, 2.0, 0.3)
    assert sensor.sample()[0] < 0.5  # the board went quiet: the newest sample is old
    cal = TactileCalibration(cfg)
    for kind, check in [
        ("invalid", math.isnan),
        ("dark", lambda v: v == 0.0),
        ("saturated", lambda v: v == cfg.saturation_ratio),
    ]:
        sensor = TactileSensor(cfg, np.random.default_rng(2))
        sensor.fault_after_s, sensor.fault_kind = 0.5, kind
        for i in range(1, 1001):
            sensor.advance(i * 1e-3, 1e-3, 2.0, 0.3)
        value = sensor.sample()[1]
        assert check(value), (kind, value)
        problem = cal.sample_problem(value) or ""
        assert ("non-finite" if kind == "invalid" else f"photodiode {kind}") in problem
        # The message names the config key the threshold comes from.
        if kind != "invalid":
            assert f"rig.tactile.{'dark' if kind == 'dark' else 'saturation'}_ratio" in problem


def test_readings_that_cannot_be_trusted_are_invalid(cfg: TactileConfig) -> None:
    cal = TactileCalibration(cfg)
    assert not cal.reading(math.nan, 2.0).valid
    assert not cal.reading(0.0, 2.0).valid
    assert not cal.reading(1.5, 2.0).valid
    far = cal.reading(0.2, 2.0)  # ~ 21 deg of tilt: past the extrapolation limit
    assert not far.valid and "beyond" in far.reason
    assert cal.reading(cal.ratio(2.0, 0.5), 2.0).valid


def test_tactile_config_is_checked(cfg: TactileConfig) -> None:
    with pytest.raises(ConfigError, match=r"rig\.tactile\.tilt_slope_per_deg"):
        validate(dataclasses.replace(cfg, tilt_slope_per_deg=0.01), "rig.tactile")
    with pytest.raises(ConfigError, match=r"rig\.tactile\.max_valid_tilt_deg"):
        validate(dataclasses.replace(cfg, max_valid_tilt_deg=30.0), "rig.tactile")
    # Every rig config carries the sections; the hardware rig shares them with the twin.
    hw = load_rig_config("hardware")
    assert hw.tactile == cfg and hw.gripper is not None
