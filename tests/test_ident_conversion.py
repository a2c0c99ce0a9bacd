"""Discrete -> continuous (ZOH and Tustin inverses), transfer functions, frequency responses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from swarmctl.ident.conversion import d2c, freqresp, transfer_function
from swarmctl.ident.statespace import DiscreteModel

NUM, DEN = [0.319, 29.92], [1.0, 14.03, 3.099]


def sampled(method: str, dt: float = 0.02) -> DiscreteModel:
    a, b, c, d, _ = signal.cont2discrete(signal.tf2ss(NUM, DEN), dt, method="zoh" if method == "zoh" else "bilinear")
    return DiscreteModel(a, b, c, d, np.zeros((2, 1)), dt)


@pytest.mark.parametrize("method", ["zoh", "tustin"])
def test_inverse_of_sampling_gives_the_continuous_transfer_function(method):
    cont = d2c(sampled(method), delay_s=0.02, method=method)
    num, den = transfer_function(cont)
    assert den == pytest.approx(DEN, rel=1e-9)
    assert num == pytest.approx(NUM, rel=1e-8)
    assert cont.delay_s == 0.02 and cont.method == method
    assert cont.dc_gain()[0, 0] == pytest.approx(29.92 / 3.099, rel=1e-9)


def test_zoh_refuses_a_pole_on_the_negative_real_axis_tustin_does_not():
    model = DiscreteModel(np.array([[-0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1)),
                          np.zeros((1, 1)), 0.02)
    with pytest.raises(ValueError, match="zero-order-hold"):
        d2c(model, method="zoh")
    cont = d2c(model, method="tustin")
    assert cont.poles()[0].real == pytest.approx(2 / 0.02 * (-1.5) / 0.5)  # (2/T)(z-1)/(z+1)


def test_freqresp_includes_the_delay():
    cont = d2c(sampled("zoh"), delay_s=0.05)
    w = np.array([0.5, 5.0, 50.0])
    expected = np.polyval(NUM, 1j * w) / np.polyval(DEN, 1j * w) * np.exp(-0.05j * w)
    assert freqresp(cont, w) == pytest.approx(expected, rel=1e-8)


def test_transfer_function_drops_round_off_leading_zeros():
    cont = d2c(sampled("zoh"))
    num, _ = transfer_function(cont)
    assert len(num) == 2  # ss2tf gives [~1e-16, b1, b0]
