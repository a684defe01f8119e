"""The thesis's relations hold on the twin (chapters V-VI), each effect isolated by its switch."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rig.config import JOINTS, load_rig_config
from rig.fibre import FibreTendon
from rig.twin import run_sweep
from rig.twin.optics import stretch_transmission
from tests.helpers.twin_rig import QUIET, started_rig, twin_config

SWEEP_UP = np.arange(0.0, 121.0, 10.0)
SWEEP_UP_DOWN = np.r_[SWEEP_UP, SWEEP_UP[::-1]]


def _settled(result, key: str) -> np.ndarray:
    """Value of a truth field at the end of each dwell (one per commanded angle)."""
    cmd = np.asarray(result.commanded_total_deg)
    values = result.steps(key)
    ends = np.flatnonzero(np.r_[cmd[1:] != cmd[:-1], True])
    return values[ends]


def _r2(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    slope, icpt = np.polyfit(x, y, 1)
    resid = y - (slope * x + icpt)
    return float(slope), 1.0 - float(resid.var() / y.var())


def test_bend_loss_over_the_sweep_is_10_to_40_percent() -> None:
    # Ch. V Figure 43 / ch. VI 4: 10-40 % loss over the 0-120 deg motion (all optics on).
    rig = started_rig(twin_config(3, **QUIET))
    res = run_sweep(rig, SWEEP_UP, dwell_s=0.4, control_hz=50, start=False)
    t = _settled(res, "transmission")
    loss = 1.0 - t[-1] / t[0]
    assert 0.10 <= loss <= 0.40
    # More bending, less light. Over the first steps the extensor's release can relax the
    # total stretch by more than the ~0.5 % that 7 deg of bending costs (sheath friction
    # calibrated to the thesis's RMSE; the finger's weight stretches the extensor at rest), so
    # monotony is asserted from where the stretch grows again, within the first 20 deg.
    stretch = _settled(res, "stretch_mm")
    first = int(np.argmax(np.diff(stretch) > 0))
    assert first <= 2 and np.all(np.diff(stretch[first:]) > 0)
    assert np.all(np.diff(t[first:]) < 0)
    assert t.max() - t[0] < 0.01
    # Bending alone, too, falls monotonically.
    assert np.all(np.diff(_settled(res, "transmission_bend")) < 0)


def test_measured_voltage_shows_the_same_loss() -> None:
    rig = started_rig(twin_config(4))
    res = run_sweep(rig, SWEEP_UP, dwell_s=0.4, control_hz=50, start=False)
    counts = res.board_counts()
    cmd = np.asarray(res.commanded_total_deg)
    rest, bent = np.nanmean(counts[cmd == 0.0]), np.nanmean(counts[cmd == 120.0])
    assert 3.5 <= rest * 5.0 / 1024 <= 4.5  # I0 around 3.8-4.4 V, below the 5 V full scale
    assert 0.10 <= 1 - bent / rest <= 0.40


def _area_mm2(diameter_mm: float) -> float:
    return math.pi * diameter_mm**2 / 4.0


def test_elongation_follows_the_tensile_tests_modulus() -> None:
    # Ch. V 3: E falls from 168.52 to 109.90 MPa over 0-5 N; 1.8 mm of TPU; 1 N ~ 0.35 mm.
    fibre = load_rig_config("twin").finger.fibre
    rig = started_rig(twin_config(0, **QUIET))
    res = run_sweep(rig, SWEEP_UP, dwell_s=0.2, control_hz=50, start=False)
    tension, stretch = res.steps("flexor_tension_n"), res.steps("flexor_stretch_mm")
    assert np.all(tension < 5.0) and np.all(res.steps("extensor_tension_n") < 5.0)
    # Secant compliance e / F = L / (E(F) A), E linear in F between the thesis's two figures.
    e_of_f = 168.52 + (109.90 - 168.52) * tension / 5.0
    expected = tension * fibre.length_mm / (e_of_f * _area_mm2(1.8))
    np.testing.assert_allclose(stretch, expected, rtol=1e-9, atol=1e-12)
    # At 1 N it is the thesis's measured ~0.35 mm (within 8 %), and the fibre softens: more
    # stretch per newton at the top of the sweep than at the bottom.
    order = np.argsort(tension)
    assert np.interp(1.0, tension[order], stretch[order]) == pytest.approx(0.35, rel=0.08)
    low, high = tension < 1.5, tension > 0.8 * tension.max()
    assert _r2(tension[high], stretch[high])[0] > 1.05 * _r2(tension[low], stretch[low])[0]


def test_the_tension_law_inverts_the_stretch_law() -> None:
    tendon = FibreTendon(load_rig_config("twin").finger.fibre)
    for force in (0.3, 1.0, 3.0, 5.0, 7.0):
        e = tendon.stretch_mm(force)
        assert tendon.tension_n(e) == pytest.approx(force, rel=1e-12)
        # The tangent the statics' Newton steps use is the law's derivative.
        h = 1e-6
        slope = (tendon.tension_n(e + h) - tendon.tension_n(e - h)) / (2 * h)
        assert tendon.stiffness_n_per_mm(e) == pytest.approx(slope, rel=1e-5)
    assert tendon.tension_n(-0.1) == 0.0 and tendon.stiffness_n_per_mm(0.0) == 0.0


def test_stretch_loss_follows_figure_52_on_its_30_mm_sample() -> None:
    # Figure 52: a 30 mm sample, 28 N stretching it ~2 mm at E = 168.5 MPa (its caption), loses
    # ~30 % of the light; below 1 mm, less than 15 % (ch. VI 2.2).
    cfg = load_rig_config("twin")
    sample = dataclasses.replace(cfg.finger.fibre, length_mm=30.0, young_modulus_mpa=[168.5] * 2)
    elongation = FibreTendon(sample).stretch_mm(28.0)
    assert elongation == pytest.approx(2.0, abs=0.05)
    nu = cfg.finger.fibre.poisson_ratio
    loss = 1.0 - float(stretch_transmission(elongation / 30.0, cfg.twin.optics, nu))
    assert loss == pytest.approx(0.30, abs=0.02)
    assert 1.0 - float(stretch_transmission(1.0 / 30.0, cfg.twin.optics, nu)) < 0.15
    assert 1.0 - float(stretch_transmission(0.0, cfg.twin.optics, nu)) == 0.0
    # On the 150 mm tendon the tendon's largest force, 5 N, strains the fibre five times less
    # than Figure 52's 2 mm on 30 mm, so it costs less than 15 % (the thesis's bound).
    tendon = FibreTendon(cfg.finger.fibre)
    assert tendon.strain(5.0) < 0.3 * (2.0 / 30.0)
    assert 1.0 - float(stretch_transmission(tendon.strain(5.0), cfg.twin.optics, nu)) < 0.15


def _press(surface: str, seed: int, **over) -> tuple[np.ndarray, np.ndarray, object]:
    cfg = twin_config(seed, **{**QUIET, "twin__optics__viscoelastic_enabled": False, **over})
    rig = started_rig(cfg)
    # Finger at rest, the stage ramps 0 -> 4 mm at its max speed, then back.
    res = run_sweep(
        rig, [0.0] * 4, dwell_s=2.2, control_hz=50, surface=surface,
        stage_mm=[0.0, 4.0, 0.0, 0.0], start=False,
    )  # fmt: skip
    return res.steps("force_n"), res.steps("intensity_ratio_true"), res


def test_force_attenuation_is_linear_and_hard_is_steeper() -> None:
    # Ch. VI 3.1: roughly proportional attenuation with force; hard PLA clearly steeper than
    # soft silicone (Figure 59).
    slopes = {}
    for surface in ("soft", "hard"):
        force, ratio, _ = _press(surface, seed=5)
        loaded = force > 0.2
        slope, r2 = _r2(force[loaded], ratio[loaded])
        assert slope < 0 and r2 > 0.98
        # The thesis's largest tip force is 3 N over the 0-4 mm press (ch. VI; abstract).
        assert 2.5 < force.max() <= 3.05, (surface, force.max())
        slopes[surface] = slope
        if surface == "hard":
            # Deep enough for Figure 64's largest target, 25 % lost, on the surface the
            # attenuation controller presses (configs/controller/attenuation.yaml).
            assert 1.0 - ratio[loaded].min() / ratio[0] > 0.25
    assert abs(slopes["hard"]) > 1.2 * abs(slopes["soft"])


def test_the_hard_pinch_slope_is_ch6_section_2_3() -> None:
    # 0.1 N pinches the fibre 0.01 mm (Figure 55); 0.1 mm of radius loses about 10 % of the light:
    # 0.10 of the light per newton, the hard surface's slope (no buffer to dissipate the force).
    twin = load_rig_config("twin").twin
    per_n = (0.10 / 0.1) * (0.01 / 0.1)
    assert twin.optics.pinch_loss_per_n.hard == pytest.approx(per_n)
    # Figures 59-61: the surface shows beyond the posture, hard at MCP 0 steeper than soft at 30.
    soft_at_30 = twin.optics.pinch_loss_per_n.soft * (
        1 + 30 * twin.optics.pinch_posture_gain_per_deg
    )
    assert soft_at_30 < twin.optics.pinch_loss_per_n.hard


def test_load_cells_read_the_force_with_noise() -> None:
    _, _, res = _press("hard", seed=6, twin__contact__noise_enabled=True)
    fx = np.array([s.force_x_n for s in res.board])
    fz = np.array([s.force_z_n for s in res.board])
    idle = np.hypot(fx, fz) < 0.1
    assert 0.005 < np.std(fx[idle]) < 0.03
    measured = np.hypot(fx, fz).max()
    assert measured == pytest.approx(res.steps("force_n").max(), abs=0.1)


def _loop_area(x: np.ndarray, y: np.ndarray) -> float:
    """Area enclosed by a closed path (shoelace), in units of x * y."""
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def test_friction_makes_loading_and_unloading_differ() -> None:
    areas = {}
    for friction in (True, False):
        cfg = twin_config(2, **QUIET, twin__friction__enabled=friction)
        res = run_sweep(started_rig(cfg), SWEEP_UP_DOWN, dwell_s=0.3, control_hz=50, start=False)
        x, theta = _settled(res, "flexor_mm"), _settled(res, "theta_total_deg")
        areas[friction] = _loop_area(x, theta)
    assert areas[True] > 5.0  # deg * mm: a visible loop
    assert areas[False] < 0.2 * areas[True]


def test_viscoelastic_lag_opens_an_intensity_force_loop() -> None:
    # Figure 63: loading/unloading at 0.1 Hz (5 s up, 5 s down, the stage at a slow speed).
    areas = {}
    for visco in (True, False):
        cfg = twin_config(7, **QUIET, twin__optics__viscoelastic_enabled=visco)
        cfg.stage.max_speed_mm_s = 0.8
        rig = started_rig(cfg)
        res = run_sweep(
            rig, [0.0, 0.0], dwell_s=5.0, control_hz=50, surface="soft", stage_mm=[4.0, 0.0],
            start=False,
        )  # fmt: skip
        areas[visco] = _loop_area(res.steps("force_n"), res.steps("intensity_ratio_true"))
    assert areas[True] > 0.01  # N * ratio
    assert areas[False] < 0.1 * areas[True]


def test_sessions_differ_in_pretension_and_angle_curves() -> None:
    finals, pretensions = [], []
    for seed in (11, 12, 13):
        rig = started_rig(twin_config(seed, **QUIET))
        res = run_sweep(rig, [0.0, 60.0, 120.0], dwell_s=0.5, control_hz=50, start=False)
        truth = res.truth
        pretensions.append(truth[0]["pretension_n"])
        finals.append(_settled(res, "theta_total_deg"))
    assert all(1.0 <= p <= 1.5 for p in pretensions) and len(set(pretensions)) == 3
    spread = np.ptp(np.asarray(finals), axis=0)
    assert spread[-1] > 0.3  # degrees at 120 deg commanded


def test_joints_stay_inside_their_hard_stops() -> None:
    cfg = twin_config(1, **QUIET)
    rig = started_rig(cfg)
    # Far beyond the sweep: the stops hold (commands clamp at safe travel first).
    res = run_sweep(rig, [0.0, 160.0, 220.0], dwell_s=1.0, control_hz=50, start=False)
    stops = cfg.finger.hard_stops_deg
    for joint in JOINTS:
        angle = res.steps(f"theta_{joint}_deg")
        lo, hi = getattr(stops, joint)
        assert angle.min() >= lo - 1e-9 and angle.max() <= hi + 1e-9


def test_tip_force_loads_the_joints_only_when_torque_is_on() -> None:
    angles = {}
    for torque in (True, False):
        cfg = twin_config(8, **QUIET, twin__contact__torque_enabled=torque)
        rig = started_rig(cfg)
        res = run_sweep(
            rig, [60.0, 60.0], dwell_s=2.5, control_hz=50, surface="hard", stage_mm=[0.0, 4.0],
            start=False,
        )  # fmt: skip
        angles[torque] = res.steps("theta_total_deg")[-1]
        stops = cfg.finger.hard_stops_deg
        for joint in JOINTS:
            lo, hi = getattr(stops, joint)
            angle = res.steps(f"theta_{joint}_deg")
            assert angle.min() >= lo - 1e-9 and angle.max() <= hi + 1e-9
    # The load moves the finger only when its torque is on (thesis: it barely does, ch. VI 3.1).
    assert abs(angles[True] - angles[False]) > 1.0
