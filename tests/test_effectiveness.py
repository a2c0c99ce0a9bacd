"""The control-effectiveness estimate of the composite law (swarmctl.control.effectiveness), on
plants simulated here: a gain that it must find, a phase lag that must not fool it, a hover that
must teach it nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from swarmctl.control.dmrac import AdaptiveConfig, leader_follower_matching_gains
from swarmctl.control.effectiveness import EffectivenessEstimator
from swarmctl.control.followers import make_follower_law, start_follower_law
from swarmctl.model import PAPER_VZ_DEN, PAPER_VZ_NUM, nominal_companion_model

DT = 0.02


def square_force(n: int, amplitude_n: float = 0.5, period_s: float = 4.0) -> np.ndarray:
    """A square wave of the force about a settled hover (0 for the first second, as at the switch)."""
    t = np.arange(n) * DT
    return np.where(t < 1.0, 0.0, np.where(((t - 1.0) % period_s) < period_s / 2, amplitude_n, -amplitude_n))


def respond(u: np.ndarray, gain: float = 1.0, delay_s: float = 0.0, lag_s: float = 0.0, offset_mps: float = 0.0):
    """v_z of ``gain`` x the paper's G_vz (with ``delay_s`` and a first-order ``lag_s``) to ``u``."""
    num, den = np.array(PAPER_VZ_NUM) * gain, np.array(PAPER_VZ_DEN)
    if lag_s:
        den = np.polymul(den, [lag_s, 1.0])
    k = round(delay_s / DT)
    ud = np.concatenate([np.zeros(k), u[:len(u) - k]])
    a, b, c, d, _ = signal.cont2discrete(signal.tf2ss(num, den), DT, method="zoh")
    _, y, _ = signal.dlsim((a, b, c, d, DT), ud)
    return y.ravel() + offset_mps


def estimate(u, y, delay_s: float = 0.0, **kw) -> list[float]:
    est = EffectivenessEstimator(PAPER_VZ_NUM, PAPER_VZ_DEN, delay_s, DT, **kw)
    est.start(float(u[0]), float(y[0]))
    return [est.update(float(a), float(b)) for a, b in zip(u, y, strict=True)]


@pytest.mark.parametrize("gain", [0.5, 0.8, 1.0, 1.25, 2.0])
def test_it_finds_the_gain_of_a_scaled_plant(gain):
    u = square_force(1500)
    lam = estimate(u, respond(u, gain), delay_s=0.0)
    assert lam[-1] == pytest.approx(gain, rel=0.02)  # measured within 0.1 %
    assert lam[round(8.0 / DT)] == pytest.approx(gain, rel=0.05)  # after two periods


def test_a_hover_teaches_it_nothing_and_an_offset_is_not_a_gain():
    quiet = estimate(np.zeros(500), respond(np.zeros(500)) + 0.3)  # drifting, no force change
    assert quiet[-1] == 1.0
    u = square_force(1500)
    lam = estimate(u, respond(u, 1.0, offset_mps=0.4))  # a constant v_z offset: high-passed away
    assert lam[-1] == pytest.approx(1.0, rel=0.02)


def test_extra_delay_and_lag_do_not_read_as_a_gain_loss():
    """60 ms of extra delay and a 50 ms lag the nominal model does not have: a least-squares fit would
    read them as a gain of ~0.85 (and raise the gains where the loop has lost margin); the
    magnitude ratio stays near the lag's own attenuation."""
    u = square_force(1500)
    lam = estimate(u, respond(u, 1.0, delay_s=0.06, lag_s=0.05))
    assert 0.9 < lam[-1] <= 1.0


def test_it_is_clipped_and_ignores_non_finite_samples():
    u = square_force(1500)
    assert estimate(u, respond(u, 10.0), lambda_max=3.0)[-1] == 3.0
    assert estimate(u, respond(u, 0.05), lambda_min=0.3)[-1] == 0.3
    est = EffectivenessEstimator(PAPER_VZ_NUM, PAPER_VZ_DEN, 0.0, DT)
    est.start(0.0, 0.0)
    y = respond(u, 1.5)
    for a, b in zip(u[:600], y[:600], strict=True):
        est.update(float(a), float(b))
    before = est.value
    assert est.update(math.nan, 0.1) == before and est.update(0.1, math.inf) == before


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="lambda_min <= 1 <= lambda_max"):
        EffectivenessEstimator(PAPER_VZ_NUM, PAPER_VZ_DEN, 0.0, DT, lambda_min=1.5)
    with pytest.raises(ValueError, match="w_lo < w_hi"):
        EffectivenessEstimator(PAPER_VZ_NUM, PAPER_VZ_DEN, 0.0, DT, band_rps=(20.0, 1.0))


def test_the_composite_law_schedules_its_gains_on_the_estimate():
    """theta = prior / lambda + what the gradient learned: with the gradient off (gamma 0) the gains
    are the nominal matching gains divided by the estimate, the bias left as the switch set it."""
    cfg = AdaptiveConfig.second_order(10.0, 0.8, gamma=0.0, adaptation="composite", u_min_n=-4.0, u_max_n=4.0)
    law = make_follower_law("eq6a", cfg, -4.0, 4.0, dt_s=DT)
    prior = leader_follower_matching_gains(cfg, *nominal_companion_model())
    start_follower_law(law, -0.2, np.zeros(2))
    law.effectiveness.value = 0.5  # as if estimated
    law.step(np.array([0.1, 0.0]), np.array([0.1, 0.0]), 0.1, DT)
    np.testing.assert_allclose(law.theta[:-1], prior[:-1] / 0.5)
    np.testing.assert_allclose(law.theta_ref[:-1], prior[:-1] / 0.5)  # the drift guard's prior moves with it
    assert law.theta[-1] == pytest.approx(-0.2)
    gradient = make_follower_law("eq6a", AdaptiveConfig.second_order(10.0, 0.8, gamma=0.0), -4.0, 4.0)
    assert gradient.effectiveness is None and gradient.effectiveness_value == 1.0


@pytest.mark.parametrize(("num", "den"), [(PAPER_VZ_NUM, PAPER_VZ_DEN), ([19.7], [1.0, 20.97, 19.4]),
                                          ([2.0, 3.0], [1.0, 4.0, 5.0]), ([1.0, 2.0, 3.0], [2.0, 4.0, 5.0]),
                                          ([3.0], [1.0, 2.0])])
def test_the_prediction_model_is_scipys_zoh_of_the_transfer_function(num, den):
    from swarmctl.control.effectiveness import _zoh_realization

    want = signal.cont2discrete(signal.tf2ss(num, den), DT, method="zoh")[:4]
    got = _zoh_realization(num, den, DT)
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(np.ravel(g), np.ravel(w), rtol=1e-12, atol=1e-15)


def test_an_improper_or_static_model_is_refused():
    from swarmctl.control.effectiveness import _zoh_realization

    for num, den in (([1.0, 2.0, 3.0], [1.0, 2.0]), ([1.0], [2.0])):
        with pytest.raises(ValueError, match="proper transfer function"):
            _zoh_realization(num, den, DT)
