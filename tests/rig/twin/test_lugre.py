"""LuGre pad contact (eq. 2 with its bristle state) and the thesis's reduced plant (eqs. 3-6)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rig.config import ConfigError, LuGreContactConfig, default_rig, validate
from rig.grasp_model import GRAVITY_M_S2, reduced_plant
from rig.twin.lugre import GraspContact, LuGreParams, friction_limit_n


@pytest.fixture
def params() -> LuGreParams:
    tactile = default_rig().tactile
    assert tactile is not None
    return LuGreParams.from_config(tactile.contact)


def _hold(p: LuGreParams, mass_kg: float, grip_n: float, dt_s: float, t_s: float) -> GraspContact:
    c = GraspContact(p)
    for _ in range(round(t_s / dt_s)):
        c.step(dt_s, mass_kg, grip_n)
    return c


def test_below_breakaway_the_object_rests_on_the_bristles(params: LuGreParams) -> None:
    # Load a 400 g object slowly (2 s ramp) into jaws pressing 2 N each, then hold it.
    m, grip, dt = 0.4, 2.0, 1e-3
    c = GraspContact(params)
    for i in range(3000):
        c.step(dt, min(1.0, i * dt / 2.0) * m, grip)
    load = m * GRAVITY_M_S2 / 2  # per pad
    limit = params.mu_static * grip  # 3 N > 1.96 N
    assert c.z_m == pytest.approx(load / params.sigma0, rel=1e-3)
    assert abs(c.v_m_s) < 1e-6
    assert c.friction_n == pytest.approx(load, rel=1e-3)
    # Pre-sliding (LuGre, quasi-static loading): z' = v (1 - sigma0 z / g), so the object slips
    # s = -(g / sigma0) ln(1 - F / g), more than the bristle bends.
    s_expected = -(limit / params.sigma0) * np.log(1.0 - load / limit)
    assert c.slip_m == pytest.approx(s_expected, rel=0.05)
    assert c.slip_m > 1.3 * c.z_m


def test_past_breakaway_it_slides_with_coulomb_and_viscous_friction(params: LuGreParams) -> None:
    m, grip = 0.5, 1.5  # 2 x 1.5 x 1.5 = 4.5 N < 4.9 N: it cannot be held
    c = GraspContact(params)
    dt = 1e-3
    vs, fs = [], []
    for _ in range(400):
        c.step(dt, m, grip)
        vs.append(c.v_m_s)
        fs.append(c.friction_n)
    assert c.slip_m > 0.02
    # Sliding well past the Stribeck velocity: one pad carries mu_c F_n + sigma2 v.
    assert c.v_m_s > 20 * params.stribeck_velocity_m_s
    expected = params.mu_coulomb * grip + params.sigma2 * c.v_m_s
    assert c.friction_n == pytest.approx(expected, rel=0.02)
    # Newton: the acceleration is what gravity leaves over.
    acc = (vs[-1] - vs[-2]) / dt
    assert acc == pytest.approx(GRAVITY_M_S2 - 2 * fs[-1] / m, rel=0.02)


def test_the_semi_implicit_step_is_stable_and_converges_with_the_step(params: LuGreParams) -> None:
    fine = _hold(params, 0.4, 2.0, 1e-4, 1.0)
    # 20 ms is 3x explicit Euler's limit for the damped bristle spring (2 zeta / omega = 6.7 ms
    # with omega = sqrt(2 sigma0 / m) = 122 rad/s, zeta = 0.41).
    coarse = _hold(params, 0.4, 2.0, 2e-2, 1.0)
    assert np.isfinite(coarse.z_m) and abs(coarse.v_m_s) < 1e-3
    assert coarse.z_m == pytest.approx(fine.z_m, rel=0.01)
    # Sliding at a coarse step stays bounded too.
    slide = _hold(params, 0.5, 1.5, 2e-2, 0.5)
    assert 0 < slide.v_m_s < GRAVITY_M_S2 * 0.5


def test_stribeck_curve_falls_from_static_to_coulomb(params: LuGreParams) -> None:
    v = np.linspace(0.0, 10 * params.stribeck_velocity_m_s, 50)
    g = np.array([friction_limit_n(x, 2.0, params) for x in v])
    assert g[0] == pytest.approx(params.mu_static * 2.0)
    assert g[-1] == pytest.approx(params.mu_coulomb * 2.0, rel=1e-6)
    assert np.all(np.diff(g) <= 1e-12)
    # Symmetric in the slip direction, and nothing without a normal force.
    assert friction_limit_n(-0.001, 2.0, params) == friction_limit_n(0.001, 2.0, params)
    assert friction_limit_n(0.0, 0.0, params) == 0.0


def test_reduced_plant_is_eq_5() -> None:
    s0, s3, k, mu, alpha = 15.0, 10.0, 14.0, 1.5, 0.014
    p = reduced_plant(s0, s3, k, mu, alpha)
    for z, y in [(0.001, 0.0), (-0.002, 0.003), (0.0, -0.001)]:
        eq5 = -(s0 / s3) * z + (mu * k / s3) * y + mu * alpha / s3
        # The plant's rate and eq. 5 group the same products differently: to rounding.
        assert p.rate(z, y) == pytest.approx(eq5, rel=1e-10, abs=1e-15)
    with pytest.raises(ValueError, match="sigma3 and k"):
        reduced_plant(s0, 0.0, k, mu, alpha)


def test_contact_config_rejects_sliding_friction_above_static() -> None:
    tactile = default_rig().tactile
    assert tactile is not None
    bad = dataclasses.replace(tactile.contact, mu_coulomb=2.0)
    with pytest.raises(ConfigError, match=r"rig\.tactile\.contact\.mu_coulomb"):
        validate(bad, "rig.tactile.contact")
    assert isinstance(bad, LuGreContactConfig)
