"""The finger chain's M, C, N (seed appendix A): the properties any correct Lagrangian model has."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from rig.config import ConfigError, default_rig
from rig.controllers.chain.loop import torque_limits
from rig.dynamics import FingerDynamics, rk4_step
from rig.kinematics import forward_kinematics

pytestmark = pytest.mark.numerics


@pytest.fixture(scope="module")
def dyn() -> FingerDynamics:
    return FingerDynamics.from_config(default_rig().finger)


def _random_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, 4), rng.uniform(-4.0, 4.0, 4)


def _fd(f: Callable[[np.ndarray], Any], q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of ``f`` along each joint, stacked on the first axis."""
    return np.array([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(4)])


def test_masses_come_from_config(dyn: FingerDynamics) -> None:
    # The thesis's 28 g finger, link lengths 60/48/30/27 mm.
    assert sum(dyn.link_masses_kg) == pytest.approx(0.028)
    assert dyn.link_lengths_m == pytest.approx((0.060, 0.048, 0.030, 0.027))


@pytest.mark.parametrize("seed", range(5))
def test_mass_matrix_symmetric_positive_definite(dyn: FingerDynamics, seed: int) -> None:
    q, _ = _random_state(seed)
    m = dyn.mass_matrix(q)
    np.testing.assert_allclose(m, m.T, rtol=0, atol=1e-18)
    assert np.linalg.eigvalsh(m).min() > 0


def test_mass_matrix_matches_rigid_body_formula_when_straight(dyn: FingerDynamics) -> None:
    # Straight finger turning about the abduction (z) axis at the base: the moment of inertia is
    # sum m_i (c_i^2 + (3 r^2 + L_i^2) / 12), parallel-axis theorem on solid cylinders.
    lengths = np.array(dyn.link_lengths_m)
    masses = np.array(dyn.link_masses_kg)
    centres = np.cumsum(lengths) - lengths / 2
    r = dyn.link_radius_m
    expected = np.sum(masses * (centres**2 + (3 * r**2 + lengths**2) / 12))
    # The closed form and the code sum the same terms in another order.
    assert dyn.mass_matrix(np.zeros(4))[0, 0] == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_mass_matrix_derivative_matches_finite_differences(dyn: FingerDynamics, seed: int) -> None:
    q, _ = _random_state(seed)
    _, dm = dyn.mass_matrix_derivatives(q)
    np.testing.assert_allclose(dm, _fd(dyn.mass_matrix, q), rtol=0, atol=1e-9 * np.abs(dm).max())


@pytest.mark.parametrize("seed", range(5))
def test_mdot_minus_2c_is_skew_symmetric(dyn: FingerDynamics, seed: int) -> None:
    q, qd = _random_state(seed)
    _, dm = dyn.mass_matrix_derivatives(q)
    mdot = np.einsum("kij,k->ij", dm, qd)
    s = mdot - 2 * dyn.coriolis_matrix(q, qd)
    scale = np.abs(mdot).max()
    np.testing.assert_allclose(s, -s.T, rtol=0, atol=1e-12 * scale)
    # ... and not trivially: C itself is not skew and not zero.
    assert np.abs(dyn.coriolis_matrix(q, qd)).max() > 1e-3 * scale


@pytest.mark.parametrize("seed", range(5))
def test_two_derivations_of_the_velocity_product_agree(dyn: FingerDynamics, seed: int) -> None:
    # Christoffel symbols of dM/dq (eq. 44) vs the Newton-Euler recursion the simulator uses.
    q, qd = _random_state(seed)
    christoffel = dyn.coriolis_matrix(q, qd) @ qd
    recursion = dyn.velocity_product(q, qd)
    np.testing.assert_allclose(recursion, christoffel, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("seed", range(5))
def test_gravity_torque_is_the_gradient_of_potential_energy(dyn: FingerDynamics, seed: int) -> None:
    q, _ = _random_state(seed)
    np.testing.assert_allclose(
        dyn.gravity_torque(q), _fd(dyn.potential_energy, q), rtol=1e-6, atol=1e-12
    )


def test_gravity_flexes_the_straight_finger(dyn: FingerDynamics) -> None:
    # Palm down, gravity -z: the holding torque at MCP is the weight of the distal links times
    # their lever arms, and it acts towards flexion (N > 0 means tau must be negative to hold).
    lengths = np.array(dyn.link_lengths_m)
    masses = np.array(dyn.link_masses_kg)
    centres = np.cumsum(lengths) - lengths / 2
    expected_mcp = 9.81 * np.sum(masses[1:] * (centres[1:] - lengths[0]))
    assert dyn.gravity_torque(np.zeros(4))[1] == pytest.approx(-expected_mcp, rel=1e-9)


def test_energy_is_conserved_without_torque(dyn: FingerDynamics) -> None:
    q = np.radians([3.0, 40.0, 30.0, 20.0])
    qd = np.array([0.5, -2.0, 3.0, 1.0])
    e0 = dyn.kinetic_energy(q, qd) + dyn.potential_energy(q)
    energies, kinetic = [], []
    for _ in range(500):  # 0.5 s of free swinging under gravity
        q, qd = rk4_step(dyn, q, qd, np.zeros(4), 1e-3)
        kinetic.append(dyn.kinetic_energy(q, qd))
        energies.append(kinetic[-1] + dyn.potential_energy(q))
    # Energy is exchanged (the motion is not trivial) ...
    assert np.ptp(kinetic) > 0.3 * max(kinetic)
    # ... and conserved to the integrator's accuracy.
    assert np.abs(np.array(energies) - e0).max() < 1e-6 * max(kinetic)


def test_forward_and_inverse_dynamics_are_inverses(dyn: FingerDynamics) -> None:
    q, qd = _random_state(7)
    qdd = np.array([10.0, -5.0, 20.0, 3.0])
    tau = dyn.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(dyn.forward_dynamics(q, qd, tau), qdd, rtol=1e-9)


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (10.0, 20.0, 30.0), (70.0, 65.0, 80.0)])
def test_chain_agrees_with_rig_kinematics_without_abduction(
    dyn: FingerDynamics, angles: tuple[float, float, float]
) -> None:
    dip, pip, mcp = angles
    pose = forward_kinematics(dip, pip, mcp)
    q = np.radians([0.0, mcp, pip, dip])
    state = dyn.chain_state(q)
    np.testing.assert_allclose(state.p * 1e3, np.stack([pose.base, pose.mcp, pose.pip, pose.dip]))
    np.testing.assert_allclose(state.tip * 1e3, pose.tip, atol=1e-9)


def test_abduction_swings_the_tip_sideways(dyn: FingerDynamics) -> None:
    tip = dyn.tip_position(np.radians([10.0, 0.0, 0.0, 0.0]))
    assert tip[1] == pytest.approx(0.165 * np.sin(np.radians(10.0)))
    assert tip[2] == pytest.approx(0.0)


def test_tip_jacobian_and_its_derivative_match_finite_differences(dyn: FingerDynamics) -> None:
    q, qd = _random_state(3)
    np.testing.assert_allclose(dyn.tip_jacobian(q), _fd(dyn.tip_position, q).T, atol=1e-9)
    h = 1e-6
    jdot = (dyn.tip_jacobian(q + h * qd) - dyn.tip_jacobian(q - h * qd)) / (2 * h)
    np.testing.assert_allclose(dyn.tip_jacobian_dot_qd(q, qd), jdot @ qd, atol=1e-7)


def test_torque_limits_are_tendon_force_times_moment_arm() -> None:
    rig = default_rig()
    limits = torque_limits(rig)
    f_max = rig.motor.max_tendon_force_n
    r = rig.finger.tendon.r_mm
    expected = [rig.finger.abduction_moment_arm_mm, r.mcp, r.pip, r.dip]
    for lim, arm_mm in zip(limits, expected, strict=True):
        assert lim.high == pytest.approx(f_max * arm_mm * 1e-3)
        assert lim.low == pytest.approx(-lim.high)
    assert limits[1].high == pytest.approx(5.0 * 6.90e-3)  # MCP: 5 N x 6.9 mm


def test_config_without_masses_is_refused_by_name() -> None:
    finger = dataclasses.replace(default_rig().finger, link_masses_g=None)
    with pytest.raises(ConfigError, match=r"rig\.finger\.link_masses_g: missing"):
        FingerDynamics.from_config(finger)


def test_bad_configuration_shape_is_refused(dyn: FingerDynamics) -> None:
    with pytest.raises(ValueError, match=r"q_rad: expected shape \(4,\)"):
        dyn.mass_matrix(np.zeros(3))
