"""The soft tactile pad's twin (ch. I physics: gap optics, normal response, hysteresis, 3 Hz,
noise) and its calibration."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import ConfigError, TactileConfig, default_rig, load_rig_config, validate
from rig.controllers.grasp.tactile import TactileTiltLine
from rig.grasp_model import deformation_from_tilt_mm, tilt_from_deformation_rad, tilt_rad_scalar
from rig.twin.tactile import (
    TactileSensor,
    _tilt_transmittance_scalar,
    face_overlap,
    gap_transmittance,
    tilt_transmittance,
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
        assert tilt_rad_scalar(zz, 15.0) == pytest.approx(
            float(tilt_from_deformation_rad(zz, 15.0)), abs=1e-9
        )


def test_calibration_inverts_its_own_model(cfg: TactileConfig) -> None:
    cal = TactileTiltLine(cfg)
    for force in (1.0, 2.5, 5.0):
        assert cal.normal_force_n(cal.ratio(force, 0.0)) == pytest.approx(force, rel=1e-9)
        for z in (0.0, 0.4, 1.3):
            r = cal.reading(cal.ratio(force, z), force)
            assert r.valid and r.deformation_mm == pytest.approx(z, abs=1e-9)
    # The thesis's line: 10 deg of tilt costs 0.3871 of the untilted intensity (1.002).
    z10 = float(deformation_from_tilt_mm(math.radians(10.0), cfg.pad_height_mm))
    assert cal.ratio(0.0, z10) == pytest.approx((1.002 - 0.3871) / 1.002, rel=1e-9)


def test_the_gap_curve_is_flat_below_4_mm_and_falls_beyond(cfg: TactileConfig) -> None:
    # Fig. 3e: transmittance falls as the fibre faces part; the thesis keeps the initial gap below
    # 4 mm, on the flat part. Flat here: within 10 % of touching up to 4 mm.
    o = cfg.optics
    gaps = np.linspace(0.0, 20.0, 201)
    g = gap_transmittance(gaps, o)
    assert np.all(np.diff(g) < 0)
    assert g[gaps <= 4.0].min() >= 0.9 - 1e-12
    assert g[-1] < 0.3
    assert o.initial_gap_mm < 4.0


def test_the_overlap_of_offset_cores_is_the_circle_lens_area() -> None:
    # Monte Carlo check of the closed form: share of one disc's points inside the other.
    rng = np.random.default_rng(0)
    d = 1.75
    pts = rng.uniform(-d / 2, d / 2, size=(200_000, 2))
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= d / 2]
    for shift in (0.0, 0.3, 0.9, 1.5):
        inside = np.hypot(pts[:, 0] - shift, pts[:, 1]) <= d / 2
        assert float(face_overlap(shift, d)) == pytest.approx(inside.mean(), abs=0.01)


def test_the_physics_gives_the_seed_line_over_0_to_10_deg(cfg: TactileConfig) -> None:
    # The gap and face-shift model, swept like the thesis's tilt test: a least-squares line
    # through it has the thesis's slope; its own misfit is a small part of the thesis's 0.007.
    tilt = np.linspace(0.0, 10.0, 201)
    t = tilt_transmittance(np.radians(tilt), cfg.optics) * cfg.tilt_offset
    p1, p2 = np.polyfit(tilt, t, 1)
    assert p1 == pytest.approx(cfg.tilt_slope_per_deg, rel=0.01)
    assert p2 == pytest.approx(cfg.tilt_offset, abs=0.01)
    assert float(np.sqrt(np.mean((t - np.polyval([p1, p2], tilt)) ** 2))) < 0.3 * cfg.tilt_fit_rmse
    # Symmetric (bilateral detection), and the scalar path agrees with the vectorised one.
    for th in (-0.3, -0.05, 0.0, 0.1, 0.6):
        v = float(tilt_transmittance(th, cfg.optics))
        assert _tilt_transmittance_scalar(th, cfg.optics) == pytest.approx(v, abs=1e-12)
        assert float(tilt_transmittance(-th, cfg.optics)) == pytest.approx(v, abs=1e-12)


def test_normal_response_is_linear_over_1_to_5_n_for_both_materials(cfg: TactileConfig) -> None:
    forces = np.linspace(1.0, 5.0, 9)
    slopes = {}
    for material in ("dragon_skin_10", "mold_star_20t"):
        sensor = TactileSensor(cfg.with_material(material), np.random.default_rng(0))
        r = np.array([sensor.static_ratio(f, 0.0) for f in forces])
        p = np.polyfit(forces, r, 1)
        assert np.max(np.abs(r - np.polyval(p, forces))) < 1e-9  # linear
        slopes[material] = -p[0]
    # Dragon Skin 10 is the more sensitive (ch. I 3), and spans the wider range of output.
    assert slopes["dragon_skin_10"] > slopes["mold_star_20t"] > 0
    with pytest.raises(ConfigError, match=r"rig\.tactile\.material: 'ecoflex'"):
        cfg.with_material("ecoflex")


def _sine_run(cfg: TactileConfig, freq_hz: float, cycles: int = 4) -> tuple[np.ndarray, ...]:
    quiet = dataclasses.replace(cfg, noise_std=0.0)
    sensor = TactileSensor(quiet, np.random.default_rng(0))
    dt = 1e-3
    t = np.arange(0.0, cycles / freq_hz, dt)
    force = 3.0 + 2.0 * np.sin(2 * np.pi * freq_hz * t)  # 1-5 N, the thesis's range
    out = np.empty_like(t)
    for i, (ti, fi) in enumerate(zip(t, force, strict=True)):
        sensor.advance(ti, dt, fi, 0.0)
        out[i] = sensor._y
    return t, force, out


def _sine_gain(cfg: TactileConfig, freq_hz: float) -> float:
    t, _, out = _sine_run(cfg, freq_hz, cycles=max(6, int(6 * freq_hz)))
    late = t > t[-1] / 2
    amp_in = cfg.force_slope_per_n * 2.0
    return float((out[late].max() - out[late].min()) / 2 / amp_in)


def test_bandwidth_is_3_hz(cfg: TactileConfig) -> None:
    # Fig. 5f: it responds from 1 to 3 Hz; -3 dB at 3 Hz (the creep share included).
    assert _sine_gain(cfg, 3.0) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert _sine_gain(cfg, 1.0) > 0.85
    assert _sine_gain(cfg, 2.0) > _sine_gain(cfg, 3.0)


def test_hysteresis_at_0_5_hz_is_open_yet_linear_and_reproducible(cfg: TactileConfig) -> None:
    # Fig. 5d-e: loading and unloading differ, each branch stays close to a line in force, and
    # cycle after cycle the loop is the same.
    f = 0.5
    _, force, out = _sine_run(cfg, f, cycles=4)
    period = round(1.0 / f / 1e-3)
    cyc3, cyc4 = slice(2 * period, 3 * period), slice(3 * period, 4 * period)
    np.testing.assert_allclose(out[cyc3], out[cyc4], atol=1e-4)
    fc, oc = force[cyc4], out[cyc4]
    rising = np.gradient(fc) > 0
    grid = np.linspace(1.5, 4.5, 13)
    load = np.interp(grid, fc[rising][np.argsort(fc[rising])], oc[rising][np.argsort(fc[rising])])
    unload = np.interp(
        grid, fc[~rising][np.argsort(fc[~rising])], oc[~rising][np.argsort(fc[~rising])]
    )
    span = float(oc.max() - oc.min())
    gap = float(np.max(np.abs(load - unload)))
    assert 0.03 * span < gap < 0.3 * span, (gap, span)
    for branch in (load, unload):
        p = np.polyfit(grid, branch, 1)
        assert np.max(np.abs(branch - np.polyval(p, grid))) < 0.05 * span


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
    cal = TactileTiltLine(cfg)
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
    cal = TactileTiltLine(cfg)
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
