"""VAF of simulated outputs."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.ident.statespace import DiscreteModel, simulate
from swarmctl.ident.validation import vaf, validate


def first_order(pole: float) -> DiscreteModel:
    return DiscreteModel(np.array([[pole]]), np.array([[1.0]]), np.array([[0.5]]), np.zeros((1, 1)),
                         np.zeros((1, 1)), 0.02)


def test_vaf_values():
    y = np.sin(np.linspace(0, 20, 500))
    assert vaf(y, y) == pytest.approx(100.0)
    assert vaf(y, y + 3.0) == pytest.approx(100.0)  # an offset is not variance
    assert vaf(y, 0.5 * y) == pytest.approx(75.0)
    assert vaf(y, -y) == 0.0  # clipped
    assert vaf(np.ones(10), np.zeros(10)) == 0.0
    with pytest.raises(ValueError):
        vaf(y, y[:10])


def test_validate_fits_the_initial_state():
    rng = np.random.default_rng(2)
    model = first_order(0.95)
    u = rng.standard_normal(400)
    y = simulate(model, u, x0=[4.0])[:, 0]
    v = validate(model, u, y)
    assert v.vaf_pct == pytest.approx(100.0) and v.x0 == pytest.approx([4.0])


def test_a_diverging_model_scores_zero():
    u = np.ones(20000)
    v = validate(first_order(1.2), u, np.zeros(20000) + np.sin(np.arange(20000.0)))
    assert v.vaf_pct == 0.0 and np.all(np.isnan(v.y_sim))
