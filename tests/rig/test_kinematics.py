"""Kinematics against values worked by hand from Table 6 and the thesis's Figure 24 posture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.config import default_rig
from rig.kinematics import (
    clip_to_limits,
    forward_kinematics,
    joint_angles_from_total,
    joint_limits_deg,
    mm_from_ticks,
    tendon_commands_from_total,
    tendon_excursions,
    tendon_jacobian_mm_per_rad,
    ticks_from_mm,
)


def test_extensor_release_is_eq30_by_hand() -> None:
    # DIP 30, PIP 20, MCP 10 deg: 3.40*pi/6 + 4.20*pi/9 + 6.90*pi/18 = 1.7802 + 1.4661 + 1.2043
    _, extensor = tendon_excursions(30.0, 20.0, 10.0)
    assert float(extensor) == pytest.approx(4.45059, abs=1e-4)


def test_flexor_take_up_is_eq31_by_hand() -> None:
    # d_i(0) = 9.2707, 10.0399, 14.3144 mm; d_i(theta_i) = 7.2026, 8.3674, 13.2236 mm at
    # DIP 30, PIP 20, MCP 10 deg (law of cosines with Table 6); take-up = sum of differences.
    flexor, _ = tendon_excursions(30.0, 20.0, 10.0)
    expected = (9.2707 - 7.2026) + (10.0399 - 8.3674) + (14.3144 - 13.2236)
    assert float(flexor) == pytest.approx(expected, abs=5e-4)


def test_straight_finger_needs_no_travel() -> None:
    flexor, extensor = tendon_excursions(0.0, 0.0, 0.0)
    assert float(flexor) == 0.0
    assert float(extensor) == 0.0


def test_excursions_are_vectorised_and_broadcast() -> None:
    dip = np.linspace(0, 70, 8).reshape(2, 4)
    flexor, extensor = tendon_excursions(dip, 10.0, np.zeros((2, 4)))
    assert flexor.shape == extensor.shape == (2, 4)
    one_f, one_e = tendon_excursions(dip[1, 2], 10.0, 0.0)
    assert flexor[1, 2] == pytest.approx(float(one_f))
    assert extensor[1, 2] == pytest.approx(float(one_e))


@given(st.floats(0, 70), st.floats(0, 65), st.floats(0, 80), st.floats(0.01, 5.0))
def test_flexion_takes_up_flexor_and_releases_extensor(
    dip: float, pip: float, mcp: float, step: float
) -> None:
    f0, e0 = tendon_excursions(dip, pip, mcp)
    f1, e1 = tendon_excursions(dip + step, pip, mcp)
    assert f1 > f0
    assert e1 > e0


def test_jacobian_matches_finite_differences() -> None:
    angles = np.array([25.0, 35.0, 45.0])
    jac = tendon_jacobian_mm_per_rad(*angles)
    h = 1e-6
    for j in range(3):
        up, down = angles.copy(), angles.copy()
        up[j] += h
        down[j] -= h
        fu, eu = tendon_excursions(*up)
        fd, ed = tendon_excursions(*down)
        scale = math.degrees(1.0) / (2 * h)  # per degree -> per radian
        assert jac[0, j] == pytest.approx(float(fu - fd) * scale, rel=1e-6)
        assert jac[1, j] == pytest.approx(float(eu - ed) * scale, rel=1e-6)


def test_ticks_and_mm_for_the_8mm_pulley() -> None:
    # One revolution (4096 ticks) winds 2*pi*8 = 50.2655 mm; 1 mm is 4096 / 50.2655 = 81.487 ticks.
    assert float(mm_from_ticks(4096)) == pytest.approx(50.26548, abs=1e-5)
    assert float(ticks_from_mm(1.0)) == pytest.approx(81.48733, abs=1e-4)
    ticks = np.array([-2048, 0, 100, 4096])
    np.testing.assert_allclose(ticks_from_mm(mm_from_ticks(ticks)), ticks, atol=1e-9)


def test_forward_kinematics_of_figure24_posture() -> None:
    # Figure 24: theta = (0, 30, 20, 10) deg from the base joint out, i.e. MCP 30, PIP 20, DIP 10.
    # Planar by hand with links 60/48/30/27 mm: the tip is at
    # x = 60 + 48 cos30 + 30 cos50 + 27 cos60 = 134.3528, z = -(48 sin30 + 30 sin50 + 27 sin60).
    lengths = default_rig().finger.link_lengths_mm.as_tuple()
    assert lengths == (60.0, 48.0, 30.0, 27.0)
    pose = forward_kinematics(dip_deg=10.0, pip_deg=20.0, mcp_deg=30.0, abduction_deg=0.0)
    np.testing.assert_allclose(pose.tip, [134.35285, 0.0, -70.36402], atol=1e-4)
    np.testing.assert_allclose(pose.mcp, [60.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        pose.pip, [60 + 48 * math.cos(math.radians(30)), 0, -48 * math.sin(math.radians(30))]
    )


def test_forward_kinematics_keeps_link_lengths_and_abduction() -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 60, size=(50, 3))
    pose = forward_kinematics(q[:, 0], q[:, 1], q[:, 2], abduction_deg=15.0).stacked()
    assert pose.shape == (50, 5, 3)
    seg = np.linalg.norm(np.diff(pose, axis=1), axis=-1)
    np.testing.assert_allclose(seg, np.broadcast_to([60.0, 48.0, 30.0, 27.0], (50, 4)))
    # theta1 is abduction about the palm normal: it swings the metacarpal sideways, in x-y,
    # and leaves the tip's height (the flexion) as it was.
    a = math.radians(15)
    np.testing.assert_allclose(pose[0, 1], [60 * math.cos(a), 60 * math.sin(a), 0], atol=1e-12)
    flat = forward_kinematics(q[:, 0], q[:, 1], q[:, 2]).stacked()
    np.testing.assert_allclose(pose[:, 4, 2], flat[:, 4, 2], atol=1e-9)
    # The same chain as the dynamics' (q = abduction, MCP, PIP, DIP; metres).
    from rig.dynamics import FingerDynamics

    dyn = FingerDynamics.from_config(default_rig().finger)
    qd = np.radians([15.0, q[0, 2], q[0, 1], q[0, 0]])
    np.testing.assert_allclose(1e3 * dyn.tip_position(qd), pose[0, 4], atol=1e-9)


def test_joint_limits_from_config() -> None:
    np.testing.assert_array_equal(joint_limits_deg(hard=True), [[0, 80], [0, 65], [0, 90]])
    op = joint_limits_deg()
    clipped = clip_to_limits([[100.0, -5.0, 40.0]])
    np.testing.assert_array_equal(clipped, [[op[0, 1], 0.0, 40.0]])


@given(st.floats(0.0, 120.0))
def test_total_angle_is_spread_by_coupling(total: float) -> None:
    joints = joint_angles_from_total(total)
    assert joints.sum() == pytest.approx(total, abs=1e-9)
    c = default_rig().finger.coupling.as_tuple()
    np.testing.assert_allclose(joints, total * np.array(c) / sum(c), atol=1e-9)


def test_total_beyond_one_joints_range_is_handed_to_the_others() -> None:
    lim = joint_limits_deg()
    top = lim[:, 1].sum()
    joints = joint_angles_from_total([top - 1.0, top + 50.0])
    assert joints[0].sum() == pytest.approx(top - 1.0)
    np.testing.assert_allclose(joints[1], lim[:, 1])
    assert np.all(joints <= lim[:, 1] + 1e-12)


def test_tendon_commands_follow_the_inverse() -> None:
    totals = np.linspace(0, 120, 7)
    joints, flexor, extensor = tendon_commands_from_total(totals)
    f, e = tendon_excursions(joints[:, 0], joints[:, 1], joints[:, 2])
    np.testing.assert_allclose(flexor, f)
    np.testing.assert_allclose(extensor, e)
    assert np.all(np.diff(flexor) > 0) and np.all(np.diff(extensor) > 0)


def test_total_from_tendons_inverts_the_commands_over_the_calibration_range() -> None:
    from rig.kinematics import tendon_commands_from_total, total_from_tendons_deg

    total = np.linspace(0.0, 120.0, 61)
    _, flexor, extensor = tendon_commands_from_total(total)
    np.testing.assert_allclose(total_from_tendons_deg(flexor, extensor), total, atol=0.05)
    # Travel the tendons disagree on is averaged, not trusted to one of them.
    est = total_from_tendons_deg(flexor[30], extensor[40])
    assert total[30] < est < total[40]


def test_joint_spread_is_joint_angles_from_total_for_one_float() -> None:
    from rig.kinematics import JointSpread

    spread = JointSpread()
    # Below, inside and above the range, and every saturation in between.
    totals = np.r_[np.random.default_rng(4).uniform(-30, 260, 3000), 0.0, 215.0, math.nan]
    want = joint_angles_from_total(totals)
    got = np.array([spread(float(t)) for t in totals])
    # The same rule in the same order, but numpy may pair the sums differently: to rounding.
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.isnan(got[-1]).all()
