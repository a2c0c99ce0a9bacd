"""DMRAC laws on exact companion-form plants that satisfy the matching conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import linalg

from swarmctl.control.dmrac import (
    AdaptiveConfig,
    FollowerFollowerLaw,
    LeaderFollowerLaw,
    ReferenceModel,
    follower_follower_matching_gains,
    leader_follower_matching_gains,
    lyapunov_p,
)
from swarmctl.control.reference import SquareWave

DT = 0.02
A_NOM = np.array([[0.0, 1.0], [-3.099, -14.03]])
B_NOM = np.array([0.0, 29.92])
#: faster adaptation than the flight default: ideal plants (no delay) started from zero gains
GAMMA_IDEAL = {"default": 0.5, "k_x_az": 0.01, "k_21_az": 0.01, "k_m2_az": 0.01}


class LinearPlant:
    """``x' = A x + B (u + d)`` integrated exactly (ZOH) -- the test's own plant."""

    def __init__(self, a0: float, a1: float, b: float, d_n: float = 0.0) -> None:
        self.a = np.array([[0.0, 1.0], [-a0, -a1]])
        self.b = np.array([0.0, b])
        big = np.zeros((3, 3))
        big[:2, :2] = self.a * DT
        big[:2, 2] = self.b * DT
        e = linalg.expm(big)
        self.ad, self.bd = e[:2, :2], e[:2, 2]
        self.d = d_n
        self.x = np.zeros(2)

    def step(self, u: float) -> np.ndarray:
        self.x = self.ad @ self.x + self.bd * (u + self.d)
        return self.x


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def run_chain(cfg: AdaptiveConfig, plants: list[LinearPlant], duration_s: float,
              theta0: str = "zeros"):
    """Reference model as leader -> plants[0] (LF law) -> plants[1:] (FF law). Returns errors."""
    ref = cfg.reference_model
    sq = SquareWave(0.5, 4.0)
    laws = []
    for i, _p in enumerate(plants):
        if i == 0:
            th = leader_follower_matching_gains(cfg, A_NOM, B_NOM) if theta0 == "nominal" else None
            laws.append(LeaderFollowerLaw(cfg, th))
        else:
            laws.append(FollowerFollowerLaw(cfg))
    x_m = np.zeros(2)
    n = round(duration_s / DT)
    errs = np.zeros((len(plants), n))
    for k in range(n):
        r = sq.value(k * DT)
        prev_x, prev_u = x_m, None
        for i, (p, law) in enumerate(zip(plants, laws, strict=True)):
            u = law.step(p.x, x_m, r, DT) if i == 0 else law.step(p.x, prev_x, prev_u, DT)
            errs[i, k] = p.x[0] - prev_x[0]
            prev_x, prev_u = p.x.copy(), u
            p.step(u)
        x_m = ref.step(x_m, r, DT)
    return errs, laws


def test_lyapunov_p_solves_eq8():
    cfg = AdaptiveConfig.second_order(10.0, 0.8)
    q = np.diag([3.0, 0.5])
    p = lyapunov_p(cfg.a_m, q)
    np.testing.assert_allclose(p @ cfg.a_m + cfg.a_m.T @ p, -q, atol=1e-10)
    np.testing.assert_allclose(p, p.T)
    assert np.all(np.linalg.eigvalsh(p) > 0)
    # closed form for the companion matrix with Q = I: P22 = (1 + 1/wn^2) / (4 zeta wn)
    wn, z = 10.0, 0.8
    p_i = lyapunov_p(cfg.a_m)
    assert p_i[1, 1] == pytest.approx((1 + 1 / wn**2) / (4 * z * wn))
    assert p_i[0, 1] == pytest.approx(1 / (2 * wn**2))


def test_lyapunov_rejects_unstable():
    with pytest.raises(ValueError):
        lyapunov_p(np.array([[0.0, 1.0], [1.0, -1.0]]))


def test_reference_model_unit_dc_gain():
    ref = ReferenceModel.second_order(8.0, 0.7)
    x = np.zeros(2)
    for _ in range(500):
        x = ref.step(x, 0.3, DT)
    np.testing.assert_allclose(x, [0.3, 0.0], atol=1e-6)


def test_error_dynamics_with_ideal_gains_is_reference_model():
    """With theta = theta* the closed loop error obeys e' = A_m e exactly (derivation check)."""
    cfg = AdaptiveConfig.second_order(10.0, 0.8, gamma=0.0)
    p1 = LinearPlant(4.0, 10.0, 25.0, d_n=-0.5)
    p2 = LinearPlant(2.0, 18.0, 35.0, d_n=-1.0)
    th1 = leader_follower_matching_gains(cfg, p1.a, p1.b, d_n=p1.d)
    th2 = follower_follower_matching_gains(cfg, p1.a, p1.b, p2.a, p2.b, p1.d, p2.d)
    # continuous-time check of the algebra: A_2 x2 + B_2(u2*+d2) - A_1 x1 - B_1(u1+d1) = A_m e
    rng = np.random.default_rng(0)
    for _ in range(5):
        x1, x2, u1 = rng.normal(size=2), rng.normal(size=2), rng.normal()
        phi = np.array([*x2, *(x2 - x1), u1, 1.0])
        u2 = th2 @ phi
        lhs = p2.a @ x2 + p2.b * (u2 + p2.d) - p1.a @ x1 - p1.b * (u1 + p1.d)
        np.testing.assert_allclose(lhs, cfg.a_m @ (x2 - x1), atol=1e-12)
        x_m, r = rng.normal(size=2), rng.normal()
        u1s = th1 @ np.array([*x1, r, 1.0])
        lhs1 = p1.a @ x1 + p1.b * (u1s + p1.d) - cfg.a_m @ x_m - cfg.b_m * r
        np.testing.assert_allclose(lhs1, cfg.a_m @ (x1 - x_m), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    a0=st.floats(1.5, 6.0), a1=st.floats(9.0, 20.0), b=st.floats(20.0, 40.0),
    d=st.floats(-1.2, 0.0),
)
def test_leader_follower_synchronizes_heterogeneous(a0, a1, b, d):
    """Drag pole, motor pole, gain (1/mass) +-35 %, payload up to ~120 g; zero initial gains."""
    cfg = AdaptiveConfig.second_order(10.0, 0.8, gamma=GAMMA_IDEAL)
    errs, laws = run_chain(cfg, [LinearPlant(a0, a1, b, d)], 60.0)
    n10 = round(10.0 / DT)
    assert rms(errs[0, -n10:]) < 0.1 * rms(errs[0, :n10])
    assert math.isfinite(laws[0].gain_norm)


def test_three_drone_chain_synchronizes():
    cfg = AdaptiveConfig.second_order(10.0, 0.8, gamma=GAMMA_IDEAL)
    plants = [LinearPlant(3.0, 12.0, 30.0, -0.3), LinearPlant(6.0, 20.0, 22.0, -0.8)]
    errs, _laws = run_chain(cfg, plants, 60.0)
    n10 = round(10.0 / DT)
    for i in range(2):
        assert rms(errs[i, -n10:]) < 0.1 * rms(errs[i, :n10]), i
    assert rms(errs[1, -n10:]) < 0.01  # m/s, against 1 m/s reference steps


@pytest.mark.parametrize("bias", [True, False])
def test_payload_needs_bias_for_zero_steady_error(bias):
    """Constant input offset (payload weight); reference hover (r = 0) after a square wave."""
    cfg = AdaptiveConfig.second_order(10.0, 0.8, bias=bias)
    plant = LinearPlant(3.099, 14.03, 29.92 * 0.8, d_n=-1.0)  # ~100 g on a 0.46 kg airframe
    law = LeaderFollowerLaw(cfg, leader_follower_matching_gains(cfg, A_NOM, B_NOM))
    ref = cfg.reference_model
    x_m = np.zeros(2)
    n = round(60.0 / DT)
    e = np.zeros(n)
    for k in range(n):
        r = 0.5 if (k * DT) % 4.0 < 2.0 and k * DT < 30.0 else (-0.5 if k * DT < 30.0 else 0.0)
        u = law.step(plant.x, x_m, r, DT)
        e[k] = plant.x[0] - x_m[0]
        plant.step(u)
        x_m = ref.step(x_m, r, DT)
    steady = abs(float(np.mean(e[-round(5.0 / DT):])))
    if bias:
        assert steady < 1e-3
        assert law.gains["k_b"] == pytest.approx(1.0, rel=0.05)
    else:
        assert steady > 5e-3
        assert law.gains["k_b"] == 0.0


def test_non_finite_input_rejected_and_counted():
    cfg = AdaptiveConfig.second_order()
    law = LeaderFollowerLaw(cfg, leader_follower_matching_gains(cfg, A_NOM, B_NOM))
    u_good = law.step([0.1, 0.0], [0.0, 0.0], 0.2, DT)
    theta = law.theta.copy()
    bad_inputs = [
        ([math.nan, 0.0], [0.0, 0.0], 0.2, DT),
        ([0.1, 0.0], [math.inf, 0.0], 0.2, DT),
        ([0.1, 0.0], [0.0, 0.0], math.nan, DT),
        ([0.1, 0.0], [0.0, 0.0], 0.2, math.nan),
        ([0.1, 0.0], [0.0, 0.0], 0.2, 0.0),
        ([0.1], [0.0, 0.0], 0.2, DT),
        (None, [0.0, 0.0], 0.2, DT),
    ]
    for args in bad_inputs:
        assert law.step(*args) == u_good
    assert law.rejected_count == len(bad_inputs)
    np.testing.assert_array_equal(law.theta, theta)
    ff = FollowerFollowerLaw(cfg)
    assert math.isfinite(ff.step([0.0, 0.0], [0.0, 0.0], math.nan, DT))
    assert ff.rejected_count == 1


def test_output_never_non_finite_even_when_parameters_explode():
    cfg = AdaptiveConfig.second_order(gamma=1e300)
    law = LeaderFollowerLaw(cfg)
    for _ in range(50):
        u = law.step([1e5, 1e5], [-1e5, -1e5], 1e5, DT)
        assert math.isfinite(u)


def test_saturation_and_projection_guard():
    """Projection: the gains stay in the Gamma^-1 ellipsoid about theta_ref, the bias in [u_min, u_max]."""
    cfg = AdaptiveConfig.second_order(gamma=5.0, guard="projection", theta_max=3.0,
                                      u_min_n=-2.0, u_max_n=2.0)
    law = LeaderFollowerLaw(cfg)
    radius = []
    for _ in range(200):
        u = law.step([1.0, 0.0], [-1.0, 0.0], 0.5, DT)
        assert -2.0 <= u <= 2.0
        d = law.theta[:-1] - law.theta_ref[:-1]
        radius.append(math.sqrt(float(d @ d) / 5.0))
        assert radius[-1] <= 3.0 + 1e-9
        assert -2.0 <= law.theta[-1] <= 2.0
    assert radius[-1] == pytest.approx(3.0)  # it binds


@given(st.lists(st.floats(-20.0, 20.0), min_size=4, max_size=4),
       st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
@settings(max_examples=200, deadline=None)
def test_projection_never_moves_away_from_an_inside_theta_star(theta, frac):
    """The projection is in the metric of Gamma^-1 (the Lyapunov function's): for any theta* inside
    the set, the projected theta is no farther from it (Ioannou & Sun ch. 4.4.3)."""
    gamma = {"default": 0.05, "k_x_az": 0.001}
    cfg = AdaptiveConfig.second_order(gamma=gamma, guard="projection", theta_max=7.0, u_min_n=-4.0,
                                      u_max_n=4.0)
    law = LeaderFollowerLaw(cfg, theta0=[-3.2, -0.07, 3.3, 0.0])
    g = law._gamma
    # theta* inside: metric radius 7 |frac[3]| <= 7 along the direction frac[:3]; bias within +-4 N
    u = np.array(frac[:3])
    star = law.theta_ref.copy()
    star[:3] += u * np.sqrt(g[:3]) / max(float(np.linalg.norm(u)), 1e-9) * 7.0 * abs(frac[3])
    star[3] = 4.0 * frac[3]
    th = np.array(theta, dtype=float)
    dist = lambda v: float((v - star) @ ((v - star) / g))  # noqa: E731
    assert dist(np.array(law._project(th.tolist()))) <= dist(th) + 1e-9


def test_projection_leaves_the_static_matching_gains_free():
    """theta* of a 20 % heavier follower lies inside the shipped ellipsoid (theta_max 7): not clipped."""
    cfg = AdaptiveConfig.second_order(guard="projection", theta_max=7.0, u_min_n=-4.0, u_max_n=4.0)
    nominal = leader_follower_matching_gains(cfg, A_NOM, B_NOM)
    heavy = leader_follower_matching_gains(cfg, np.array([[0.0, 1.0], [-3.099 / 1.2, -14.03]]), B_NOM / 1.2,
                                           d_n=0.2 * 0.4614 * 9.80665)
    law = LeaderFollowerLaw(cfg, nominal)
    np.testing.assert_allclose(law._project(heavy.tolist()), heavy)
    assert heavy[-1] == pytest.approx(-0.2 * 0.4614 * 9.80665)  # k_b* = -dm g: more thrust


def test_saturation_freezes_adaptation_in_saturated_direction():
    cfg = AdaptiveConfig.second_order(gamma=1.0, u_min_n=-1.0, u_max_n=1.0)
    law = LeaderFollowerLaw(cfg, theta0=[0.0, 0.0, 10.0, 0.0])  # u = 10 r
    # follower too slow (e < 0): adaptation would raise u further -> frozen
    law.step([0.0, 0.0], [0.5, 0.0], 1.0, DT)
    assert law.saturated
    np.testing.assert_array_equal(law.theta, [0.0, 0.0, 10.0, 0.0])
    # follower too fast (e > 0): adaptation lowers u -> allowed
    law.step([1.0, 0.0], [0.0, 0.0], 1.0, DT)
    assert law.theta[2] < 10.0


def test_sigma_modification_leaks_to_the_prior_without_error():
    cfg = AdaptiveConfig.second_order(gamma=1.0, guard="sigma", sigma=0.5)
    law = LeaderFollowerLaw(cfg, theta0=[1.0, 1.0, 1.0, 1.0])
    law.theta = law.theta + 2.0
    for _ in range(500):
        law.step([0.0, 0.0], [0.0, 0.0], 0.0, DT)
    np.testing.assert_allclose(law.theta, [1.0, 1.0, 1.0, 1.0], atol=0.1)  # e^-5 of the offset left


def test_e_modification_leaks_only_with_error():
    cfg = AdaptiveConfig.second_order(gamma=1.0, guard="e_mod", e_mod=1.0)
    law = LeaderFollowerLaw(cfg, theta0=[1.0, 1.0, 1.0, 1.0])
    law.theta = law.theta + 2.0
    for _ in range(100):
        law.step([0.0, 0.0], [0.0, 0.0], 0.0, DT)
    np.testing.assert_allclose(law.theta, [3.0, 3.0, 3.0, 3.0])  # no error: no leakage
    law.step([0.01, 0.0], [0.0, 0.0], 0.0, DT)
    assert np.all(law.theta[:2] < 3.0)


def test_dead_zone_ignores_small_errors():
    cfg = AdaptiveConfig.second_order(gamma=1.0, guard="dead_zone", dead_zone=1.0)
    law = LeaderFollowerLaw(cfg, theta0=[1.0, 1.0, 1.0, 1.0])
    pb = float((cfg.p @ cfg.b_m)[0])  # B_m^T P e = pb e_vz for e = [e_vz, 0]
    law.step([0.5 / pb, 0.0], [0.0, 0.0], 0.0, DT)
    np.testing.assert_array_equal(law.theta, [1.0, 1.0, 1.0, 1.0])
    law.step([2.0 / pb, 0.0], [0.0, 0.0], 0.0, DT)
    assert law.theta[-1] == pytest.approx(1.0 - DT * 1.0 * (2.0 - 1.0))  # width subtracted outside


def test_reset_bias_moves_the_guards_prior_of_the_bias():
    cfg = AdaptiveConfig.second_order(guard="sigma", sigma=1.0)
    law = LeaderFollowerLaw(cfg, leader_follower_matching_gains(cfg, A_NOM, B_NOM))
    law.reset_bias(-1.2, np.zeros(2), 0.0)
    assert law.theta_ref[-1] == law.theta[-1] == pytest.approx(-1.2)
    np.testing.assert_array_equal(law.theta_ref[:-1], leader_follower_matching_gains(cfg, A_NOM, B_NOM)[:-1])


def test_reset_bias_bumpless():
    cfg = AdaptiveConfig.second_order()
    law = LeaderFollowerLaw(cfg, leader_follower_matching_gains(cfg, A_NOM, B_NOM))
    x1, r = np.array([0.2, -0.1]), 0.3
    law.reset_bias(-1.25, x1, r)
    assert law.theta @ law.regressor(x1, r) == pytest.approx(-1.25)
    ff = FollowerFollowerLaw(cfg)
    ff.reset_bias(0.7, x1, np.array([0.1, 0.0]), -0.4)
    assert ff.theta @ ff.regressor(x1, np.array([0.1, 0.0]), -0.4) == pytest.approx(0.7)
    assert set(ff.gains) == set(FollowerFollowerLaw.names)


def test_gamma_mapping_and_validation():
    cfg = AdaptiveConfig.second_order(gamma={"default": 0.5, "k_r": 2.0})
    law = LeaderFollowerLaw(cfg)
    np.testing.assert_allclose(law._gamma, [0.5, 0.5, 2.0, 0.5])
    with pytest.raises(ValueError):
        AdaptiveConfig.second_order(gamma={"k_nope": 1.0})
    with pytest.raises(ValueError):
        LeaderFollowerLaw(AdaptiveConfig.second_order(gamma=(1.0, 2.0)))


def _numpy_step(law, phi: np.ndarray, e: np.ndarray, dt_s: float) -> float:
    """The adaptive law written with numpy arrays (the laws' arithmetic before it moved to Python
    floats): the oracle of their per-sample float path."""
    cfg = law.config
    gamma = np.full(law.theta.size, float(cfg.gamma))  # the test's scalar gamma, from the config
    pb = cfg.p @ cfg.b_m
    u_unsat = float(law.theta @ phi)
    u = min(max(u_unsat, cfg.u_min_n), cfg.u_max_n)
    s = float(pb @ e)
    if not ((u_unsat >= cfg.u_max_n and s < 0.0) or (u_unsat <= cfg.u_min_n and s > 0.0)):
        if cfg.guard == "dead_zone":
            s = math.copysign(max(0.0, abs(s) - cfg.dead_zone), s)
        dtheta = -gamma * phi * s
        if cfg.guard == "sigma":
            dtheta -= cfg.sigma * gamma * (law.theta - law.theta_ref)
        elif cfg.guard == "e_mod":
            dtheta -= cfg.e_mod * abs(s) * gamma * (law.theta - law.theta_ref)
        theta = law.theta + dt_s * dtheta
        if cfg.guard == "projection":
            d = theta[:-1] - law.theta_ref[:-1]
            radius = math.sqrt(float(d @ (d / gamma[:-1])))
            if radius > cfg.theta_max:
                theta[:-1] = law.theta_ref[:-1] + d * (cfg.theta_max / radius)
            theta[-1] = min(max(theta[-1], cfg.u_min_n), cfg.u_max_n)
        law.theta = theta
    return u


@pytest.mark.parametrize("guard", ["none", "sigma", "e_mod", "projection", "dead_zone"])
@pytest.mark.parametrize("kind", ["eq6a", "eq10"])
def test_the_float_path_is_the_numpy_law_to_round_off(guard, kind):
    """Both laws, every guard, through saturation: outputs and parameters within 1e-12 of the
    numpy oracle over 2000 random samples (measured: ~1e-15, the dot products' summation order)."""
    cfg = AdaptiveConfig.second_order(10.0, 0.8, guard=guard, gamma=0.5, theta_max=0.3, dead_zone=0.01,
                                      sigma=0.5, e_mod=0.5, u_min_n=-1.0, u_max_n=1.0)
    law = (FollowerFollowerLaw if kind == "eq10" else LeaderFollowerLaw)(cfg, theta0=np.linspace(-1.0, 1.0,
                                                                                         6 if kind == "eq10" else 4))
    oracle = (FollowerFollowerLaw if kind == "eq10" else LeaderFollowerLaw)(cfg, theta0=law.theta)
    rng = np.random.default_rng(4)
    saturated = 0
    got, want = [], []  # per sample: (u, theta...) of the law and of the oracle, compared at the end
    for _ in range(2000):
        x, x_n = rng.normal(0.0, 0.5, 2), rng.normal(0.0, 0.5, 2)
        other = float(rng.normal(0.0, 1.0))
        if kind == "eq10":
            u = law.step(x, x_n, other, DT)
            u_ref = _numpy_step(oracle, oracle.regressor(x, x_n, other), x - x_n, DT)
        else:
            u = law.step(x, x_n, other, DT)
            u_ref = _numpy_step(oracle, oracle.regressor(x, other), x - x_n, DT)
        saturated += law.saturated
        got.append([u, *law.theta.tolist()])
        want.append([u_ref, *oracle.theta.tolist()])
    np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-12, atol=1e-12)
    assert 0 < saturated < 2000 and law.rejected_count == 0


def test_reference_model_step_is_the_zoh_matrices_to_round_off():
    model = ReferenceModel.second_order(10.0, 0.8)
    a_d, b_d = model.discretize(DT)
    x = np.array([0.3, -1.2])
    for r in (0.0, 0.5, -1.0):
        np.testing.assert_allclose(model.step(x, r, DT), a_d @ x + b_d * r, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(model.step([0.3, -1.2], np.float64(0.5), np.float32(DT)), a_d @ x + b_d * 0.5,
                               rtol=1e-6)

# ----------------------------------------------------------------------------- by hand
A_M = np.array([[0.0, 1.0], [-2.0, -3.0]])
B_M = np.array([0.0, 2.0])


def test_lyapunov_p_by_hand():
    # P A + A^T P = -I with A = [[0, 1], [-2, -3]]: p2 = 1/4, p3 = 1/4, p1 = 5/4
    np.testing.assert_allclose(lyapunov_p(A_M), [[1.25, 0.25], [0.25, 0.25]], rtol=1e-12)
    np.testing.assert_allclose(lyapunov_p(A_M, 2 * np.eye(2)), [[2.5, 0.5], [0.5, 0.5]], rtol=1e-12)
    np.testing.assert_allclose(AdaptiveConfig(A_M, B_M).p, lyapunov_p(A_M), rtol=1e-15)  # q None: I


@pytest.mark.parametrize(("a", "q", "match"), [
    ([[0.0, 1.0], [0.0, -1.0]], None, r"^A_m must be Hurwitz, eigenvalues "),  # an eigenvalue at 0
    ([[0.0, 1.0], [-1.0, 0.0]], None, r"^A_m must be Hurwitz, eigenvalues "),  # on the imaginary axis
    (A_M, [[1.0, 0.5], [0.0, 1.0]], r"^Q must be symmetric positive definite$"),
    (A_M, [[1.0, 0.0], [0.0, 0.0]], r"^Q must be symmetric positive definite$"),  # semi-definite
])
def test_lyapunov_p_refuses(a, q, match):
    with pytest.raises(ValueError, match=match):
        lyapunov_p(a, q)


def test_matching_gains_by_hand():
    cfg = AdaptiveConfig(A_M, B_M)
    a_plant, b_plant = [[0.0, 1.0], [-5.0, -7.0]], [0.0, 4.0]
    # k_x = (a_m row - plant row) / b = ([-2, -3] - [-5, -7]) / 4; k_r = 2 / 4; k_b = -d
    np.testing.assert_allclose(leader_follower_matching_gains(cfg, a_plant, b_plant, d_n=1.5),
                               [0.75, 1.0, 0.5, -1.5], rtol=1e-12)
    a2, b2 = [[0.0, 1.0], [-1.0, -2.0]], [0.0, 8.0]
    # k_21 = (row1 - row2) / b2, k_m2 = (a_m row - row1) / b2, k_r21 = b1 / b2, k_b = (b1 d1 - b2 d2) / b2
    np.testing.assert_allclose(
        follower_follower_matching_gains(cfg, a_plant, b_plant, a2, b2, d1_n=2.0, d2_n=0.5),
        [-0.5, -0.625, 0.375, 0.5, 0.5, (4.0 * 2.0 - 8.0 * 0.5) / 8.0], rtol=1e-12)


@pytest.mark.parametrize(("a", "b"), [
    ([[1.0, 0.0], [-1.0, -1.0]], [0.0, 1.0]), ([[0.0, 1.0], [-1.0, -1.0]], [1e-9, 1.0]),
    ([[0.0, 1.0], [-1.0, -1.0]], [0.0, 0.0]), ([[0.0, 1.0], [-1.0, -1.0]], [0.0, -1.0]),
    ([[0.0, 1.0], [-1.0, -1.0]], [1e-12, 1.0]),  # the tolerance on B's first element is open
])
def test_plant_must_be_companion_form_with_positive_gain(a, b):
    with pytest.raises(ValueError, match=r"^plant must be in companion form A=\[\[0,1\],\[-a0,-a1\]\], B=\[0,b>0\]$"):
        leader_follower_matching_gains(AdaptiveConfig(A_M, B_M), a, b)


@pytest.mark.parametrize(("kw", "match"), [
    ({"a_m": np.eye(3)}, r"^a_m must be \(2, 2\) and b_m \(2,\)"),
    ({"b_m": [0.0, 1.0, 2.0]}, r"^a_m must be \(2, 2\)"),
    ({"guard": "magic"},
     r"^guard must be one of \('none', 'sigma', 'e_mod', 'projection', 'dead_zone'\), got 'magic'$"),
    ({"gamma": {"k_q": 1.0}}, r"^unknown gamma keys \['k_q'\]; known: "),
    ({"gamma": -1e-9}, r"^gamma must be finite and >= 0"),
    ({"gamma": {"k_r": math.nan}}, r"^gamma must be finite and >= 0"),
    ({"gamma": (1.0, math.inf)}, r"^gamma must be finite"),
    ({"u_min_n": 1.0, "u_max_n": 1.0}, r"^need u_min_n < u_max_n$"),
    ({"sigma": -1e-9}, r"^need sigma, e_mod, dead_zone >= 0 and theta_max > 0$"),
    ({"e_mod": -1e-9}, r"^need sigma"), ({"dead_zone": -1e-9}, r"^need sigma"), ({"theta_max": 0.0}, r"^need sigma"),
])
def test_adaptive_config_refuses(kw, match):
    args = {"a_m": A_M, "b_m": B_M, **kw}
    with pytest.raises(ValueError, match=match):
        AdaptiveConfig(**args)


def test_adaptive_config_accepts_the_ends_and_normalises():
    cfg = AdaptiveConfig(A_M.tolist(), [[0.0], [2.0]], gamma=0.0, sigma=0.0, e_mod=0.0, dead_zone=0.0,
                         theta_max=1e-12)
    assert cfg.a_m.shape == (2, 2) and cfg.b_m.shape == (2,) and cfg.b_m[1] == 2.0
    gamma = {"k_r": 2.0}
    cfg = AdaptiveConfig(A_M, B_M, gamma=gamma)
    gamma["k_r"] = 5.0  # the config keeps its own copy
    assert cfg.gamma == {"k_r": 2.0}
    AdaptiveConfig(A_M, B_M, gamma={})  # empty: every rate defaults to 1
    assert (cfg.bias, cfg.guard, cfg.u_min_n, cfg.u_max_n) == (True, "none", -math.inf, math.inf)


def test_gamma_per_parameter_with_default_and_without_bias():
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma={"default": 0.5, "k_r": 2.0}))
    np.testing.assert_array_equal(law._gamma, [0.5, 0.5, 2.0, 0.5])
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma={"k_r": 2.0}))  # no default: 1
    np.testing.assert_array_equal(law._gamma, [1.0, 1.0, 2.0, 1.0])
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=(1.0, 2.0, 3.0, 4.0), bias=False))
    np.testing.assert_array_equal(law._gamma, [1.0, 2.0, 3.0, 0.0])  # no bias: k_b does not adapt
    law = FollowerFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=0.3))
    np.testing.assert_array_equal(law._gamma, [0.3] * 6)
    with pytest.raises(ValueError, match=r"^gamma needs 1 or 4 elements \(k_x_vz, k_x_az, k_r, k_b\)$"):
        LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=(1.0, 2.0)))


def test_theta0_is_checked_and_copied():
    for bad in ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0, math.nan]):
        with pytest.raises(ValueError, match=r"^theta0 must be 4 finite values \(k_x_vz, k_x_az, k_r, k_b\)$"):
            LeaderFollowerLaw(AdaptiveConfig(A_M, B_M), theta0=bad)
    theta0 = np.array([1.0, 2.0, 3.0, 4.0])
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M), theta0=theta0)
    theta0[0] = 9.0
    law.theta[1] = 7.0
    np.testing.assert_array_equal(law.theta_ref, [1.0, 2.0, 3.0, 4.0])  # its own copies
    assert law.gains == {"k_x_vz": 1.0, "k_x_az": 7.0, "k_r": 3.0, "k_b": 4.0}
    fresh = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M))
    assert (fresh.rejected_count, fresh.saturated, fresh.last_output_n) == (0, False, 0.0)
    np.testing.assert_array_equal(fresh.last_error, [0.0, 0.0])
    np.testing.assert_array_equal(fresh.theta, np.zeros(4))


def test_the_prior_is_checked_copied_and_measured_in_the_projections_metric():
    for bad in ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0, math.inf]):
        with pytest.raises(ValueError, match=r"^prior must be 4 finite values \(k_x_vz, k_x_az, k_r, k_b\)$"):
            LeaderFollowerLaw(AdaptiveConfig(A_M, B_M), prior=bad)
    prior = [1, 2, 3, 4]  # integers: the prior is still float
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=(1.0, 4.0, 0.0, 9.0)), theta0=[0.0, 0.0, 5.0, 0.0],
                            prior=prior)
    prior[0] = 9
    np.testing.assert_array_equal(law.theta_ref, [1.0, 2.0, 3.0, 4.0])
    # (0-1)^2 / 1 + (0-2)^2 / 4, k_r (gamma 0: it never moves) and the bias left out
    assert law.prior_distance() == pytest.approx(math.sqrt(2.0))
    law.reset_bias(-1.25, np.zeros(2), 0.0)
    assert law.theta_ref[-1] == law.theta[-1] == -1.25  # the bias's prior is the hover left


def test_one_adaptive_step_by_hand():
    # P = [[1.25, .25], [.25, .25]], P B_m = [0.5, 0.5]; e = x1 - x_m = [0.2, -0.1] -> s = 0.05
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=(1.0, 2.0, 3.0, 4.0)),
                            theta0=[0.1, 0.2, 0.3, 0.4])
    phi = np.array([0.5, 1.0, 2.0, 1.0])  # [v_z, a_z, r, 1]
    u = law.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)
    assert u == pytest.approx(0.1 * 0.5 + 0.2 * 1.0 + 0.3 * 2.0 + 0.4, rel=1e-12)  # theta before the update
    np.testing.assert_allclose(law.theta, [0.1, 0.2, 0.3, 0.4] - 0.1 * np.array([1.0, 2.0, 3.0, 4.0]) * phi * 0.05,
                               rtol=1e-12)
    np.testing.assert_allclose(law.last_error, [0.2, -0.1], rtol=1e-12)
    assert not law.saturated


@pytest.mark.parametrize(("guard", "extra"), [
    ("sigma", lambda d: -0.5 * d),  # -sigma gamma (theta - theta_ref), sigma 0.5, gamma 1
    ("e_mod", lambda d: -2.0 * 0.05 * d),  # -e_mod |s| gamma (theta - theta_ref), e_mod 2
])
def test_leakage_guards_by_hand(guard, extra):
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=1.0, guard=guard, sigma=0.5, e_mod=2.0))
    law.theta = np.array([1.0, 0.0, 0.0, 0.0])  # 1 away from the prior (zeros) in k_x_vz
    law.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)
    phi = np.array([0.5, 1.0, 2.0, 1.0])
    expected = np.array([1.0, 0.0, 0.0, 0.0]) + 0.1 * (-phi * 0.05 + extra(np.array([1.0, 0.0, 0.0, 0.0])))
    np.testing.assert_allclose(law.theta, expected, rtol=1e-12)


def test_dead_zone_shrinks_the_error_signal_by_its_width():
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=1.0, guard="dead_zone", dead_zone=0.03))
    law.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)  # s = 0.05 -> 0.02
    np.testing.assert_allclose(law.theta, -0.1 * np.array([0.5, 1.0, 2.0, 1.0]) * 0.02, rtol=1e-12)
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=1.0, guard="dead_zone", dead_zone=0.03))
    law.step([0.3, 1.1], [0.5, 1.0], 2.0, 0.1)  # s = -0.05 -> -0.02
    np.testing.assert_allclose(law.theta, 0.1 * np.array([0.3, 1.1, 2.0, 1.0]) * 0.02, rtol=1e-12)
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=1.0, guard="dead_zone", dead_zone=0.06))
    law.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)  # inside the zone: no adaptation
    np.testing.assert_array_equal(law.theta, np.zeros(4))


def test_saturation_freezes_only_the_update_that_deepens_it():
    def law_at(u_unsat_bias, lo=-1.0, hi=1.0):
        return LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=1.0, u_min_n=lo, u_max_n=hi),
                                 theta0=[0.0, 0.0, 0.0, u_unsat_bias])
    # s = 0.05 > 0 lowers u (du = -dt s sum(gamma phi^2)); s < 0 raises it
    up = law_at(1.0)  # exactly at u_max: an update that raises u is frozen
    assert up.step([0.3, 1.1], [0.5, 1.0], 2.0, 0.1) == 1.0
    np.testing.assert_array_equal(up.theta, [0.0, 0.0, 0.0, 1.0])
    up_ok = law_at(1.0)  # at u_max, an update that lowers u goes on
    up_ok.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)
    assert up_ok.theta[-1] < 1.0
    down = law_at(-1.0)
    down.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)
    np.testing.assert_array_equal(down.theta, [0.0, 0.0, 0.0, -1.0])
    down_ok = law_at(-1.0)
    down_ok.step([0.3, 1.1], [0.5, 1.0], 2.0, 0.1)
    assert down_ok.theta[-1] > -1.0
    inside = law_at(0.99)
    inside.step([0.3, 1.1], [0.5, 1.0], 2.0, 0.1)
    assert inside.theta[-1] > 0.99 and not inside.saturated
    beyond = law_at(3.0)
    assert beyond.step([0.5, 1.0], [0.3, 1.1], 0.0, 0.1) == 1.0 and beyond.saturated


def test_reset_bias_by_hand():
    law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, u_min_n=-1.0, u_max_n=1.0), theta0=[0.1, 0.2, 0.3, 0.0])
    law.reset_bias(0.5)  # no step yet: phi = [0, 0, 0, 1] -> k_b = u0
    assert law.theta[-1] == 0.5 and law.theta_ref[-1] == 0.5 and law.last_output_n == 0.5
    law.reset_bias(2.0, x1=[1.0, 2.0], r=3.0)  # k_b = u0 - (0.1 + 0.4 + 0.9); the output is clipped
    assert law.theta[-1] == pytest.approx(2.0 - 1.4, rel=1e-12) and law.theta_ref[-1] == law.theta[-1]
    assert law.last_output_n == 1.0
    for partial in ({"x1": [1.0, 2.0]}, {"r": 3.0}):  # one of the two: refused, nothing changed
        with pytest.raises(ValueError, match=r"^reset_bias needs both x1 and r, or neither$"):
            law.reset_bias(-2.0, **partial)
    assert law.theta[-1] == pytest.approx(2.0 - 1.4, rel=1e-12)
    law.reset_bias(-2.0)  # the last regressor (still the initial one)
    assert law.theta[-1] == -2.0 and law.last_output_n == -1.0
    law.step([1.0, 2.0], [1.0, 2.0], 3.0, 0.1)  # e = 0: no adaptation, phi remembered
    law.reset_bias(0.0)
    assert law.theta[-1] == pytest.approx(-1.4, rel=1e-12)
    np.testing.assert_array_equal(law.theta_ref[:-1], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"^u0_n must be finite, got nan$"):
        law.reset_bias(math.nan)


def test_follower_follower_regressor_and_reset_bias_by_hand():
    law = FollowerFollowerLaw(AdaptiveConfig(A_M, B_M), theta0=[1.0, 2.0, 3.0, 4.0, 5.0, 0.0])
    np.testing.assert_array_equal(law.regressor(np.array([0.5, 1.0]), np.array([0.2, 0.4]), 0.7),
                                  [0.5, 1.0, 0.3, 0.6, 0.7, 1.0])
    law.reset_bias(1.0, x2=[0.5, 1.0], x1=[0.2, 0.4], u1_n=0.7)
    assert law.theta[-1] == pytest.approx(1.0 - (0.5 + 2.0 + 0.9 + 2.4 + 3.5), rel=1e-12)
    for partial in ({"x2": [0.5, 1.0]}, {"x1": [0.2, 0.4]}, {"u1_n": 0.7}, {"x2": [0.5, 1.0], "x1": [0.2, 0.4]},
                    {"x1": [0.2, 0.4], "u1_n": 0.7}, {"x2": [0.5, 1.0], "u1_n": 0.7}):
        with pytest.raises(ValueError, match=r"^reset_bias needs all of x2, x1 and u1_n, or none$"):
            law.reset_bias(9.0, **partial)
    law.reset_bias(1.5)  # none given: the last regressor, still the initial [0, 0, 0, 0, 0, 1]
    assert law.theta[-1] == 1.5


def test_follower_follower_step_rejects_each_bad_input():
    law = FollowerFollowerLaw(AdaptiveConfig(A_M, B_M), theta0=[0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    assert law.step([0.0, 0.0], [0.0, 0.0], 0.0, 0.02) == 0.5
    for args in (([math.nan, 0.0], [0.0, 0.0], 0.0, 0.02), ([0.0, 0.0], [0.0, math.inf], 0.0, 0.02),
                 ([0.0, 0.0], [0.0, 0.0], math.nan, 0.02), ([0.0, 0.0], [0.0, 0.0], 0.0, 0.0),
                 ([0.0, 0.0], [0.0, 0.0], 0.0, -0.02), ([0.0, 0.0], [0.0, 0.0], "x", 0.02)):
        assert law.step(*args) == 0.5, args
    assert law.rejected_count == 6


def test_sigma_and_e_mod_leak_toward_a_nonzero_prior_with_their_own_rate():
    for guard, rate in (("sigma", 0.5), ("e_mod", 2.0 * 0.05)):
        law = LeaderFollowerLaw(AdaptiveConfig(A_M, B_M, gamma=(2.0, 2.0, 2.0, 2.0), guard=guard, sigma=0.5,
                                               e_mod=2.0), theta0=[1.0, 0.0, 0.0, 0.0])
        law.theta = np.array([3.0, 0.0, 0.0, 0.0])  # 2 away from the prior theta0 = [1, 0, 0, 0]
        law.step([0.5, 1.0], [0.3, 1.1], 2.0, 0.1)  # s = 0.05
        phi = np.array([0.5, 1.0, 2.0, 1.0])
        expected = np.array([3.0, 0.0, 0.0, 0.0]) + 0.1 * 2.0 * (-phi * 0.05 - rate * np.array([2.0, 0.0, 0.0, 0.0]))
        np.testing.assert_allclose(law.theta, expected, rtol=1e-12, err_msg=guard)


def test_follower_follower_matching_gains_defaults_have_no_offsets():
    cfg = AdaptiveConfig(A_M, B_M)
    g = follower_follower_matching_gains(cfg, [[0.0, 1.0], [-5.0, -7.0]], [0.0, 4.0], [[0.0, 1.0], [-1.0, -2.0]],
                                         [0.0, 8.0])
    assert g[-1] == 0.0
    # a plant gain below 1 is still a companion-form plant
    np.testing.assert_allclose(leader_follower_matching_gains(cfg, [[0.0, 1.0], [-1.0, -1.0]], [0.0, 0.5]),
                               [-2.0, -4.0, 4.0, 0.0], rtol=1e-12)


# ----------------------------------------------------------------------------- inputs as YAML gives them
def test_models_and_gains_from_integers_are_float64():
    """YAML gives integers: every model matrix and gain vector is stored as float64, so an in-place
    update (the bias at a bumpless transfer) is never truncated to an integer."""
    rm = ReferenceModel([[0, 1], [-4, -4]], [0, 4])
    cfg = AdaptiveConfig([[0, 1], [-4, -4]], [0, 4], q=[[2, 0], [0, 1]], gamma=(1, 1, 1, 1))
    for array in (rm.a_m, rm.b_m, cfg.a_m, cfg.b_m):
        assert array.dtype == np.float64
    np.testing.assert_allclose(cfg.p, lyapunov_p(np.array([[0.0, 1.0], [-4.0, -4.0]]), np.diag([2.0, 1.0])))
    np.testing.assert_array_equal(lyapunov_p([[0, 1], [-4, -4]]), lyapunov_p(np.array([[0.0, 1.0], [-4.0, -4.0]])))
    law = LeaderFollowerLaw(cfg, theta0=[0, 0, 1, 0])
    law.reset_bias(0.25)
    assert law.theta[-1] == 0.25 and law.theta.dtype == np.float64
    np.testing.assert_allclose(rm.step([0, 0], 1, DT), ReferenceModel([[0.0, 1.0], [-4.0, -4.0]],
                                                                      [0.0, 4.0]).step([0.0, 0.0], 1.0, DT))
    with pytest.raises(ValueError):  # a word for a number: refused as a ValueError, like every bad value
        AdaptiveConfig(A_M, B_M, gamma="fast")


def test_second_order_defaults_are_the_documented_ones():
    """wn 10 rad/s, zeta 0.8, q = diag(wn^2, 1), DEFAULT_GAMMA (the docstring)."""
    from swarmctl.control.dmrac import DEFAULT_GAMMA
    cfg = AdaptiveConfig.second_order()
    np.testing.assert_array_equal(cfg.a_m, [[0.0, 1.0], [-100.0, -16.0]])
    np.testing.assert_array_equal(cfg.b_m, [0.0, 100.0])
    np.testing.assert_array_equal(cfg.q, np.diag([100.0, 1.0]))
    assert cfg.gamma == dict(DEFAULT_GAMMA)
    np.testing.assert_array_equal(AdaptiveConfig.second_order(2.0, 0.5).q, np.diag([4.0, 1.0]))


def test_reference_model_discretizes_once_per_sample_time_and_boundedly():
    """The ZOH is computed once per model and sample time (not per step), and the cache stays
    bounded when the sample time changes every step (``tick_on: data``)."""
    from swarmctl.control import dmrac
    dmrac._zoh.cache_clear()
    model = ReferenceModel.second_order(7.0, 0.9)
    x = np.zeros(2)
    for _ in range(500):
        x = model.step(x, 1.0, DT)
    assert dmrac._zoh.cache_info().misses == 1
    a_d, _ = model.discretize(DT)
    assert dmrac._zoh.cache_info().misses == 1
    other = model.discretize(2 * DT)  # another sample time, another ZOH
    assert not np.allclose(other[0], a_d)
    np.testing.assert_allclose(other[0], a_d @ a_d, rtol=1e-12)  # exp(2 A dt) = exp(A dt)^2
    for k in range(2000):  # a measured interval each tick
        x = model.step(x, 1.0, DT * (0.5 + k / 2000))
    assert dmrac._zoh.cache_info().currsize <= 256
    with pytest.raises(ValueError):  # read-only: the cache cannot be corrupted by a caller
        a_d[0, 0] = 1.0


def test_laws_accept_integers_and_numpy_scalars_and_reject_wrong_shapes():
    """A reference or sample time given as an int or a numpy scalar is a valid sample (the same
    output as the float); a state of three elements is rejected, not half-read."""
    cfg = AdaptiveConfig(A_M, B_M)
    for r, dt_s in ((1, DT), (np.float32(1.0), np.float64(DT)), (1.0, np.float32(DT))):
        theta0 = [0.1, 0.0, 1.0, 0.0]
        law, ref = LeaderFollowerLaw(cfg, theta0=theta0), LeaderFollowerLaw(cfg, theta0=theta0)
        assert law.step(np.array([1, 0]), [0.5, 0.0], r, dt_s) == pytest.approx(
            ref.step([1.0, 0.0], [0.5, 0.0], 1.0, float(dt_s)), rel=1e-6)
        assert law.rejected_count == 0
        np.testing.assert_allclose(law.theta, ref.theta, rtol=1e-6)
    law = LeaderFollowerLaw(cfg, theta0=[0.1, 0.0, 1.0, 0.0])
    for bad in (np.zeros(3), np.zeros((1, 2)) + 1e9, np.array([1.0]), np.zeros(3, dtype=np.float32)):
        law.step(bad, [0.0, 0.0], 1.0, DT)
        law.step([0.0, 0.0], bad, 1.0, DT)
    assert law.rejected_count == 6  # (1, 2) is two values: accepted
    ff = FollowerFollowerLaw(cfg)
    assert ff.step(np.zeros(3), np.zeros(2), 0.0, DT) == 0.0 and ff.rejected_count == 1
    ff.step(np.zeros(2), np.zeros(2), 1, np.float32(DT))
    assert ff.rejected_count == 1


@pytest.mark.parametrize("at", ["max", "min"])
def test_saturated_with_zero_error_the_sigma_leak_still_acts(at):
    """Adaptation freezes only when it would push further into the saturation (``s`` of the wrong
    sign); with ``s = 0`` exactly the sigma leak still pulls theta toward its prior."""
    cfg = AdaptiveConfig(A_M, B_M, guard="sigma", sigma=1.0, u_min_n=-1.0, u_max_n=1.0)
    law = LeaderFollowerLaw(cfg, theta0=[0.0, 0.0, 0.0, 0.0])
    law.theta = np.array([0.0, 0.0, 0.0, 5.0 if at == "max" else -5.0])  # far past the limit
    u = law.step([0.2, 0.1], [0.2, 0.1], 0.0, 0.1)  # e = 0: s = 0
    assert u == (1.0 if at == "max" else -1.0) and law.saturated
    assert abs(law.theta[-1]) == pytest.approx(5.0 - 0.1 * 1.0 * 5.0)  # theta += dt (-sigma gamma theta)


def test_an_update_that_overflows_any_gain_is_dropped():
    """theta is replaced only if every new element is finite: one gain overflowing to inf (the
    bias staying finite) leaves all of theta as it was."""
    cfg = AdaptiveConfig(A_M, B_M, gamma=10.0)
    law = LeaderFollowerLaw(cfg, theta0=[0.0, 0.0, 0.0, 0.5])
    u = law.step([1.5e308, 0.0], [1.5e308, 1.0], 0.0, 0.1)  # e = [0, -1]: the v_z gain's update is inf
    assert math.isfinite(u)
    np.testing.assert_array_equal(law.theta, [0.0, 0.0, 0.0, 0.5])


def test_a_gain_with_zero_rate_never_moves_and_the_projection_ignores_it():
    """gamma = 0 on a gain switches its adaptation off; the projection's weight for it is 0 (no
    division by zero), and the other gains are still projected onto the ellipsoid."""
    cfg = AdaptiveConfig(A_M, B_M, guard="projection", theta_max=0.05, gamma={"default": 2.0, "k_x_az": 0.0})
    law = LeaderFollowerLaw(cfg, theta0=[0.0, 0.3, 0.0, 0.0])
    for _ in range(50):
        law.step([0.5, 1.0], [0.0, 0.0], 1.0, 0.05)
    assert law.theta[1] == 0.3
    d = law.theta[[0, 2]]
    assert math.sqrt(float(d @ d) / 2.0) == pytest.approx(0.05, rel=1e-9)  # on the boundary: (d^T Gamma^-1 d)^0.5


@pytest.mark.parametrize("a", [
    [[0.0, 1.0], [-100.0, -16.0]],  # the shipped reference model: a complex pair
    [[0.0, 1.0], [-100.0, -20.0]],  # a double eigenvalue (zeta = 1)
    [[0.0, 1.0], [-100.0, -20.000001]], [[0.0, 1.0], [-100.0, -19.999999]],  # either side of it
    [[0.0, 1.0], [-3.1, -14.03]],  # real and far apart (the paper's nominal plant)
    [[-2.0, 0.5], [0.3, -1.0]], [[-5.0, 0.0], [0.0, -5.0]], [[0.5, 0.0], [0.0, -5.0]],  # not companion form
    [[0.0, 1.0], [-1e4, -1.0]],  # fast and lightly damped
])
def test_the_closed_form_zoh_is_scipys_expm(a):
    """The 2x2 closed form (no SciPy on the tick) against ``expm`` of the augmented matrix, from
    0.1 ms to 1 s (measured worst 1.0e-12 relative, B_d at 0.1 ms: the ``A_d - I`` cancellation)."""
    from swarmctl.control import dmrac
    for b in ([0.0, 100.0], [1.0, 2.0]):
        for dt_s in (1e-4, 0.004, 0.01, 0.02, 0.1, 1.0):
            big = np.zeros((3, 3))
            big[:2, :2], big[:2, 2] = np.array(a) * dt_s, np.array(b) * dt_s
            e = linalg.expm(big)
            a_d, b_d = dmrac._zoh2(a, b, dt_s)
            np.testing.assert_allclose(a_d, e[:2, :2], rtol=0, atol=2e-12 * max(1.0, np.abs(e[:2, :2]).max()))
            np.testing.assert_allclose(b_d, e[:2, 2], rtol=0, atol=2e-12 * np.abs(e[:2, 2]).max())


def test_a_singular_or_larger_model_is_discretized_by_expm():
    """A singular 2x2 ``A`` (an integrator: no ``A^-1``) and a 3x3 model take the ``expm`` path."""
    from swarmctl.control import dmrac
    assert dmrac._zoh2([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], 0.1) is None
    a_d, b_d = ReferenceModel([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0]).discretize(0.1)
    np.testing.assert_allclose(a_d, [[1.0, 0.1], [0.0, 1.0]], rtol=1e-14)
    np.testing.assert_allclose(b_d, [0.005, 0.1], rtol=1e-12)  # a double integrator held 0.1 s
    a3 = np.diag([-1.0, -2.0, -3.0])
    a_d, b_d = ReferenceModel(a3, [1.0, 1.0, 1.0]).discretize(0.5)
    np.testing.assert_allclose(np.diag(a_d), np.exp([-0.5, -1.0, -1.5]), rtol=1e-13)
    np.testing.assert_allclose(b_d, (1.0 - np.exp([-0.5, -1.0, -1.5])) / [1.0, 2.0, 3.0], rtol=1e-12)
