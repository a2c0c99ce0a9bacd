"""control.followers: the one builder and bumpless start of the DMRAC laws (agent and fast simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.control.dmrac import (
    AdaptiveConfig,
    FollowerFollowerLaw,
    LeaderFollowerLaw,
    follower_follower_matching_gains,
    leader_follower_matching_gains,
)
from swarmctl.control.followers import adaptive_config, make_follower_law, start_follower_law
from swarmctl.control.thrust import ThrustMap
from swarmctl.model import nominal_companion_model

CFG = AdaptiveConfig.second_order(u_min_n=-4.0, u_max_n=4.0)


def test_saturation_is_the_thrust_maps_not_infinity():
    """The configured +-4 N meets the thrust map's reach (0.05..0.9 of 9.05 N): the law saturates,
    and freezes its adaptation, where the thrust really saturates."""
    lo, hi = ThrustMap(0.4614, 0.5, 0.05, 0.9).dfz_limits()
    assert lo == pytest.approx(-3.62, abs=0.01) and hi == pytest.approx(4.07, abs=0.01)
    law = make_follower_law("eq6a", CFG, lo, hi)
    assert (law.config.u_min_n, law.config.u_max_n) == (pytest.approx(lo), 4.0)
    law.reset_bias(-10.0, np.zeros(2), 0.0)
    assert law.step(np.zeros(2), np.zeros(2), 0.0, 0.02) == pytest.approx(lo)
    with pytest.raises(ValueError, match="finite"):
        make_follower_law("eq6a", AdaptiveConfig.second_order(), -np.inf, np.inf)


def test_kinds_and_nominal_gains():
    a, b = nominal_companion_model()
    lf = make_follower_law("eq6a", CFG, -4.0, 4.0)
    assert isinstance(lf, LeaderFollowerLaw) and isinstance(make_follower_law("mrac", CFG, -4, 4), LeaderFollowerLaw)
    np.testing.assert_allclose(lf.theta, leader_follower_matching_gains(CFG, a, b))
    ff = make_follower_law("eq10", CFG, -4.0, 4.0)
    assert isinstance(ff, FollowerFollowerLaw)
    np.testing.assert_allclose(ff.theta, follower_follower_matching_gains(CFG, a, b, a, b))
    other = nominal_companion_model((0.0, 20.0), (1.0, 21.0, 1.0))  # e.g. a SIH-like airframe
    np.testing.assert_allclose(make_follower_law("eq6a", CFG, -4, 4, nominal=other).theta,
                               leader_follower_matching_gains(CFG, *other))
    assert np.all(make_follower_law("eq6a", CFG, -4, 4, theta0="zeros").theta == 0.0)
    with pytest.raises(ValueError, match="kind"):
        make_follower_law("pid", CFG, -4, 4)


def test_bumpless_start_eq6a_and_eq10():
    x = np.array([0.01, -0.02])
    lf = make_follower_law("eq6a", CFG, -4.0, 4.0)
    start_follower_law(lf, -0.9, x)
    assert lf.theta @ lf.regressor(x, 0.0) == pytest.approx(-0.9)  # at reference 0: the hover left
    ff = make_follower_law("eq10", CFG, -4.0, 4.0)
    start_follower_law(ff, -0.7, x, u1_hover_n=-1.1)
    assert ff.theta @ ff.regressor(x, x, -1.1) == pytest.approx(-0.7)  # zero error, neighbour's hover u
    with pytest.raises(ValueError, match="u1_hover_n"):
        start_follower_law(ff, -0.7, x)


def test_a_zero_start_keeps_the_nominal_gains_as_the_guards_prior():
    """theta0 zeros: the law starts at zero, but what the drift guards bound or pull towards is the
    nominal matching gains, and the start must lie inside the projection's ellipsoid about them:
    sqrt(2 (3.2387^2 + 3.3422^2) + 1000 * 0.06584^2) = 6.903 at gamma 0.5 (0.001 on a_z)."""
    a, b = nominal_companion_model()
    gamma = {"default": 0.5, "k_x_az": 0.001}
    cfg = AdaptiveConfig.second_order(gamma=gamma, guard="projection", theta_max=7.0, u_min_n=-4.0, u_max_n=4.0)
    law = make_follower_law("eq6a", cfg, -4.0, 4.0, theta0="zeros")
    nominal = leader_follower_matching_gains(cfg, a, b)
    assert np.all(law.theta == 0.0)
    np.testing.assert_allclose(law.theta_ref, nominal)
    assert law.prior_distance() == pytest.approx(6.903, abs=1e-3)
    assert make_follower_law("eq6a", cfg, -4.0, 4.0).prior_distance() == 0.0
    # the edge in both directions: a radius of exactly the distance holds the start, a hair less does not
    edge = law.prior_distance()
    make_follower_law("eq6a", AdaptiveConfig.second_order(gamma=gamma, guard="projection", theta_max=edge), -4, 4,
                      theta0="zeros")
    with pytest.raises(ValueError, match=r"^theta0 'zeros' lies 6\.903 from the nominal matching gains in the "
                                         r"projection's metric \(Gamma\^-1\), outside its radius theta_max = 6\.90\d+: "
                                         r"raise theta_max above 6\.903, or gamma$"):
        make_follower_law("eq6a", AdaptiveConfig.second_order(gamma=gamma, guard="projection",
                                                              theta_max=edge * (1 - 1e-9)), -4, 4, theta0="zeros")
    with pytest.raises(ValueError, match=r"lies 20\.92 "):  # the default gamma 0.05
        make_follower_law("eq6a", AdaptiveConfig.second_order(guard="projection", theta_max=7.0), -4, 4,
                          theta0="zeros")
    # sigma-modification from a zero start leaks towards the nominal gains, not back to zero
    leaky = make_follower_law("eq6a", AdaptiveConfig.second_order(gamma=gamma, guard="sigma", sigma=1.0), -4, 4,
                              theta0="zeros")
    leaky.step(np.zeros(2), np.zeros(2), 0.0, 0.02)  # no error: only the leakage moves theta
    np.testing.assert_allclose(leaky.theta[:3], 0.02 * np.array([0.5, 0.001, 0.5]) * nominal[:3])


def test_adaptive_config_maps_every_key_of_the_dmrac_section():
    """control.dmrac -> AdaptiveConfig, each key to its field, the saturation the intersection of the
    configured range and the one given (the thrust map's)."""
    from types import SimpleNamespace

    dm = SimpleNamespace(a_m=[[0.0, 1.0], [-4.0, -3.0]], b_m=[0.0, 4.0], q=[[2.0, 0.0], [0.0, 3.0]], gamma=0.25,
                         gamma_az=0.002, bias=False, drift_guard="e_mod", sigma=0.5, e_mod=1.5, theta_max=9.0,
                         dead_zone=0.125, u_min_n=-3.0, u_max_n=2.0, adaptation="composite", effectiveness_memory_s=7.0,
                         effectiveness_delay_s=0.06, effectiveness_min=0.5, effectiveness_max=2.5)
    cfg = adaptive_config(SimpleNamespace(control=SimpleNamespace(dmrac=dm)), -2.5, 3.5)
    np.testing.assert_array_equal(cfg.a_m, dm.a_m)
    np.testing.assert_array_equal(cfg.b_m, dm.b_m)
    np.testing.assert_array_equal(cfg.q, dm.q)
    assert cfg.gamma == {"default": 0.25, "k_x_az": 0.002, "k_21_az": 0.002, "k_m2_az": 0.002}
    assert (cfg.bias, cfg.guard, cfg.sigma, cfg.e_mod, cfg.theta_max, cfg.dead_zone) == (
        False, "e_mod", 0.5, 1.5, 9.0, 0.125)
    assert (cfg.u_min_n, cfg.u_max_n) == (-2.5, 2.0)  # the tighter end of each
    assert (cfg.adaptation, cfg.effectiveness_memory_s, cfg.effectiveness_delay_s, cfg.effectiveness_range) == (
        "composite", 7.0, 0.06, (0.5, 2.5))
    cfg = adaptive_config(SimpleNamespace(control=SimpleNamespace(dmrac=dm)), -3.5, 1.5)
    assert (cfg.u_min_n, cfg.u_max_n) == (-3.0, 1.5)


def test_the_builder_refuses_what_it_cannot_fly_and_saturates_at_the_tighter_limit():
    unbounded = AdaptiveConfig.second_order()
    with pytest.raises(ValueError, match=r"^theta0 must be 'nominal' or 'zeros', got 'ones'$"):
        make_follower_law("eq6a", CFG, -4.0, 4.0, theta0="ones")
    for lo, hi in ((-4.0, np.inf), (-np.inf, 4.0), (1.0, 1.0), (2.0, 1.0)):
        with pytest.raises(ValueError, match=r"^need a finite saturation range"):
            make_follower_law("eq6a", unbounded, lo, hi)
    law = make_follower_law("eq10", CFG, -3.0, 3.0)  # the thrust map's range inside the configured +-4 N
    assert (law.config.u_min_n, law.config.u_max_n) == (-3.0, 3.0)
    with pytest.raises(ValueError, match=r"^eq\. 10 needs the in-neighbour's hover control u1_hover_n$"):
        start_follower_law(law, -0.7, np.zeros(2))


def test_an_eq10_zero_start_keeps_the_nominal_gains_as_the_guards_prior():
    a, b = nominal_companion_model()
    law = make_follower_law("eq10", AdaptiveConfig.second_order(gamma=0.5, guard="projection", theta_max=7.0),
                            -4.0, 4.0, theta0="zeros")
    nominal = follower_follower_matching_gains(CFG, a, b, a, b)
    assert np.all(law.theta == 0.0)
    np.testing.assert_allclose(law.theta_ref, nominal)
    # sqrt((3.2387^2 + 1) / 0.5 + 0.06584^2 / 0.5): k_m2_az at gamma 0.5 here (no per-name gamma)
    assert law.prior_distance() == pytest.approx(np.sqrt((nominal[2] ** 2 + nominal[3] ** 2 + 1.0) / 0.5))
