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
    d = direction_from_flexor_mm(x, deadband_mm=0.05, slip_mm=0.0)
    assert (d[:195] == 1).all() and (d[210:] == -1).all()
    assert np.count_nonzero(np.diff(d)) == 1


def test_direction_turns_over_the_travel_after_a_reversal() -> None:
    up, down = np.linspace(0, 4, 401), np.linspace(4, 0, 401)[1:]
    d = direction_from_flexor_mm(np.concatenate([up, down]), deadband_mm=0.03, slip_mm=0.2)
    turn = d[401:]
    assert (d[:401] == 1).all()
    assert np.all(np.diff(turn) <= 0)  # from loading, never back
    travel = 4 - down
    # Once flipped, the state is the Dahl law of the whole travel from the extreme.
    past = travel > 0.031
    np.testing.assert_allclose(turn[past], -1 + 2 * np.exp(-travel[past] / 0.2), atol=1e-9)
    assert (turn[~past] == 1).all()  # inside the deadband: still loading
    assert turn[-1] == pytest.approx(-1.0, abs=1e-6)


def test_a_direction_without_a_travel_is_refused() -> None:
    for kwargs in ({"slip_mm": -0.1}, {"slip_mm": float("nan")}, {"deadband_mm": -1.0}):
        with pytest.raises(ValueError, match="must be a travel >= 0 mm"):
            direction_from_flexor_mm([0.0, 1.0], **kwargs)


def test_direction_depends_on_the_travel_not_the_sampling() -> None:
    path = np.concatenate([np.linspace(0, 3, 61), np.linspace(3, 1, 41)[1:]])
    fine = np.interp(np.linspace(0, len(path) - 1, 4 * len(path) - 3), np.arange(len(path)), path)
    coarse_d = direction_from_flexor_mm(path, slip_mm=0.15)
    fine_d = direction_from_flexor_mm(fine, slip_mm=0.15)
    np.testing.assert_allclose(fine_d[::4], coarse_d, atol=1e-9)
    with_gap = path.copy()
    with_gap[70] = np.nan  # a missing reading leaves the state where it was
    gap_d = direction_from_flexor_mm(with_gap, slip_mm=0.15)
    assert gap_d[70] == gap_d[69]


def test_front_end_passes_motor_loads_through_as_features() -> None:
    from rig.estimator.front_end import StreamingFrontEnd

    fe = StreamingFrontEnd()
    fe.rezero(0, 0, i0_counts=800.0)
    fe.update_photodiode(700, t_s=0.0)
    fe.update_motors(10, 20, t_s=0.0)
    f = fe.features(0.0)
    assert np.isnan(f["flexor_load"]) and np.isnan(f["extensor_load"])  # not read: NaN
    fe.update_motors(10, 20, t_s=0.02, flexor_load=153, extensor_load="bad")
    f = fe.features(0.02)
    assert f["flexor_load"] == 153.0 and np.isnan(f["extensor_load"])


def test_stretch_is_the_load_change_times_the_compliance_and_the_front_end_agrees() -> None:
    from rig.estimator.front_end import StreamingFrontEnd
    from rig.features import rest_loads_from_samples, tendon_stretch_mm_from_loads
    from rig.kinematics import load_units_from_tendon_n, tendon_n_from_load_units

    rig = default_rig()
    c = rig.finger.tendon_compliance_mm_per_n
    # One load unit is 0.1 % of the stall torque on the pulley radius, both from the config.
    unit_n = rig.motor.stall_torque_nmm / 1000.0 / rig.motor.pulley_radius_mm
    assert float(tendon_n_from_load_units(1.0, rig.motor)) == pytest.approx(unit_n)
    assert float(load_units_from_tendon_n(tendon_n_from_load_units(37.0))) == pytest.approx(37.0)
    rest = rest_loads_from_samples([8, 9, 9, np.nan, 400], [-7, -7, -8])
    assert rest == (9.0, -7.0)  # medians: a glitch and a missing read do not move them
    f, e = tendon_stretch_mm_from_loads(np.array([9, 29]), np.array([-7, 3]), rest, c)
    np.testing.assert_allclose(f, [0.0, c * 20 * unit_n])
    np.testing.assert_allclose(e, [0.0, -c * 10 * unit_n])  # the extensor slackened
    fe = StreamingFrontEnd(tendon_compliance_mm_per_n=c)
    fe.rezero(0, 0, i0_counts=800.0)
    fe.update_photodiode(700, t_s=0.0)
    fe.update_motors(10, 20, t_s=0.0, flexor_load=29, extensor_load=3)
    assert np.isnan(fe.features(0.0)["flexor_stretch_mm"])  # no rest loads given: NaN
    fe.rezero(0, 0, i0_counts=800.0, rest_loads=rest)
    fe.update_photodiode(700, t_s=0.0)
    fe.update_motors(10, 20, t_s=0.0, flexor_load=29, extensor_load=3)
    got = fe.features(0.0)
    assert got["flexor_stretch_mm"] == pytest.approx(f[1])
    assert got["extensor_stretch_mm"] == pytest.approx(e[1])


def test_the_front_end_smooths_the_loads_as_align_does() -> None:
    """The stretch the live front end gives, sample by sample, is align's rule on the same
    series (rig.features.smooth_loads, then the stretch), and the smoothing narrows the read
    noise of a held load."""
    from rig.estimator.front_end import StreamingFrontEnd
    from rig.features import LOAD_TAU_S, smooth_loads, tendon_stretch_mm_from_loads

    rng = np.random.default_rng(3)
    t = np.arange(200) * 0.02  # the motors' 50 Hz
    flexor = 40.0 + 1.5 * rng.standard_normal(t.size)  # one held load, its read noise
    extensor = -8.0 + 1.5 * rng.standard_normal(t.size)
    flexor[50] = np.nan  # a read that failed: skipped, as align skips it
    c, rest = 0.35, (10.0, -8.0)
    fe = StreamingFrontEnd(tendon_compliance_mm_per_n=c, load_tau_s=LOAD_TAU_S)
    fe.rezero(0, 0, i0_counts=800.0, rest_loads=rest)
    fe.update_photodiode(700, t_s=0.0)
    live = []
    for ti, f, e in zip(t, flexor, extensor, strict=True):
        fe.update_motors(0, 0, t_s=ti, flexor_load=f, extensor_load=e)
        live.append(fe.features(ti)["flexor_stretch_mm"])
    off_f, _ = tendon_stretch_mm_from_loads(
        smooth_loads(t, flexor, LOAD_TAU_S), smooth_loads(t, extensor, LOAD_TAU_S), rest, c
    )
    np.testing.assert_allclose(live, off_f, rtol=0, atol=1e-12)
    raw_f, _ = tendon_stretch_mm_from_loads(flexor, extensor, rest, c)
    assert np.nanstd(off_f[20:]) < 0.6 * np.nanstd(raw_f[20:])
    assert np.array_equal(smooth_loads(t, flexor, 0.0), flexor, equal_nan=True)


def test_stretch_prior_removes_most_of_the_twins_stretch_error() -> None:
    """On twin sessions the stretch-corrected geometry is nearer the truth than the travels'."""
    from pipeline.dataset.twin import twin_session
    from rig.features import KinematicPrior

    plain, stretch = (
        KinematicPrior("theta_total_deg"),
        KinematicPrior("theta_total_deg", stretch=True),
    )
    err_plain, err_stretch = [], []
    # One sweep 0 -> 120 -> 0 deg in 20 deg steps: the whole range, a third of the default's rows.
    short = ["protocol.phases.1.cycles=1", "protocol.phases.1.step_deg=20"]
    for seed in (3, 5):
        df = twin_session(seed, "sweep", overrides=short)
        truth = df["true_theta_total_deg"].to_numpy()
        err_plain.append(plain(df["flexor_mm"], df["extensor_mm"]) - truth)
        err_stretch.append(stretch(*(df[c] for c in stretch.inputs)) - truth)
    rms = [float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for e in (err_plain, err_stretch)]
    assert rms[1] < 0.8 * rms[0], rms


@pytest.mark.parametrize("target", ["theta_total_deg", "theta_dip_deg", "theta_mcp_deg"])
@pytest.mark.parametrize("stretch", [False, True])
def test_the_priors_scalar_form_is_the_array_form(target: str, stretch: bool) -> None:
    from rig.features import KinematicPrior

    prior = KinematicPrior(target, stretch=stretch)
    rng = np.random.default_rng(5)
    # Past both ends of the tables too (they clamp), and a NaN travel.
    cols = [rng.uniform(-3, 25, 500), rng.uniform(-3, 25, 500)]
    cols += [rng.uniform(0, 0.6, 500) for _ in prior.inputs[2:]]
    cols[0][0] = np.nan
    want = prior(*cols)
    got = np.array([prior.scalar(*(float(c[i]) for c in cols)) for i in range(500)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)  # bisect vs np.interp


def test_priors_sharing_the_last_inverse_still_give_their_own_target() -> None:
    from rig.features import KinematicPrior

    # The scalar form remembers the last travels per geometry; interleaved targets and kinds
    # (stretch or not) must each still get their own number.
    priors = [
        KinematicPrior("theta_total_deg", stretch=True),
        KinematicPrior("theta_pip_deg", stretch=True),
        KinematicPrior("theta_dip_deg"),
        KinematicPrior("theta_mcp_deg", stretch=True),
    ]
    rng = np.random.default_rng(6)
    for _ in range(50):
        f, e, sf, se = rng.uniform(0, 12), rng.uniform(0, 11), rng.uniform(0, 0.5), 0.1
        for p in priors + priors[::-1]:
            args = (f, e, sf, se)[: len(p.inputs)]
            assert p.scalar(*args) == pytest.approx(float(p(*args)), rel=1e-12, abs=1e-12)
