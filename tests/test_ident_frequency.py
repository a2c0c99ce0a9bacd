"""The excitation as instrument: S_ry/S_ru recovers G in closed loop where S_uy/S_uu does not."""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, closed_loop, zoh
from swarmctl.ident.excitation import design_prbs
from swarmctl.ident.frequency import frequency_response_estimate
from swarmctl.ident.statespace import DiscreteModel, frequency_response


@pytest.fixture(scope="module")
def record():
    num, den, delay, gains = PAPER
    return closed_loop(num, den, delay, gains, design_prbs(0.5, 300.0, seed=7), 300.0, 0.025, seed=7)


def true_g(w):
    """The sampled plant the data measure: ZOH sample of G_vz, one sample of delay."""
    num, den, _, _ = PAPER
    a, b, c, _ = zoh(num, den, 0.02)
    model = DiscreteModel(a, b, c, np.zeros((1, 1)), np.zeros((2, 1)), 0.02)
    return frequency_response(model, w, delay_samples=1)


def test_instrumental_estimate_matches_the_plant_in_band(record):
    frf = frequency_response_estimate(record.u_n, record.vz_mps, 0.02, excitation=record.exc_n)
    assert frf.instrument == "excitation"
    band = (frf.w_rps > 0.5) & (frf.w_rps < 10.0)
    assert np.median(frf.coherence[band]) > 0.9
    err = np.abs(frf.g[band] / true_g(frf.w_rps[band]) - 1.0)
    assert np.median(err) < 0.03 and np.max(err) < 0.15


def test_estimate_without_instrument_is_biased_by_the_feedback(record):
    """Above the excitation band u is mostly the controller's answer to the noise: S_uy/S_uu is far
    off the plant yet looks coherent; the instrumented estimate says, by its coherence, it knows nothing."""
    with_r = frequency_response_estimate(record.u_n, record.vz_mps, 0.02, excitation=record.exc_n)
    without = frequency_response_estimate(record.u_n, record.vz_mps, 0.02)
    assert without.instrument == "none"
    above = (without.w_rps > 30.0) & (without.w_rps < 100.0)
    err = np.median(np.abs(without.g[above] / true_g(without.w_rps[above]) - 1.0))
    assert err > 1.0 and np.median(without.coherence[above]) > 0.3
    assert np.median(with_r.coherence[above]) < 0.2


def test_too_short_record_is_refused():
    with pytest.raises(ValueError, match="too few"):
        frequency_response_estimate(np.zeros(20), np.zeros(20), 0.02)
