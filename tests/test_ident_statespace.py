"""Simulation, prediction, initial state, gains of the innovation-form model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from swarmctl.ident.statespace import (
    DiscreteModel,
    dc_gain,
    frequency_response,
    initial_state,
    poles,
    predict,
    simulate,
)

A = np.array([[0.9, 0.1], [0.0, 0.6]])
B, C = np.array([[0.0], [1.0]]), np.array([[1.0, 0.5]])
K = np.array([[0.3], [0.1]])
MODEL = DiscreteModel(A, B, C, np.zeros((1, 1)), K, 0.02)


def test_simulate_matches_scipy():
    u = np.random.default_rng(0).standard_normal(200)
    _, ref, _ = signal.dlsim((A, B, C, np.zeros((1, 1)), 0.02), u, x0=[1.0, -1.0])
    assert simulate(MODEL, u, x0=[1.0, -1.0]) == pytest.approx(ref)


def test_predict_recovers_the_innovations():
    rng = np.random.default_rng(1)
    u, e = rng.standard_normal(300), rng.standard_normal(300)
    x, y = np.zeros(2), np.empty(300)
    for k in range(300):  # innovation form, eq. I1
        y[k] = C[0] @ x + e[k]
        x = A @ x + B[:, 0] * u[k] + K[:, 0] * e[k]
    assert (y - predict(MODEL, u, y)[:, 0]) == pytest.approx(e)


def test_initial_state_and_gains():
    u = np.random.default_rng(3).standard_normal(100)
    y = simulate(MODEL, u, x0=[2.0, -3.0])
    assert initial_state(MODEL, u, y) == pytest.approx([2.0, -3.0])
    assert dc_gain(MODEL)[0, 0] == pytest.approx((C @ np.linalg.solve(np.eye(2) - A, B))[0, 0])
    assert sorted(poles(MODEL).real) == pytest.approx([0.6, 0.9])
    assert frequency_response(MODEL, [0.0])[0] == pytest.approx(dc_gain(MODEL)[0, 0])


def test_inconsistent_shapes_are_refused():
    with pytest.raises(ValueError, match="shapes"):
        DiscreteModel(A, B, np.ones((1, 3)), np.zeros((1, 1)), K, 0.02)
