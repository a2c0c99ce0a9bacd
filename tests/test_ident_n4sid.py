"""N4SID is a correct open-loop method: consistent without feedback (its closed-loop bias is in test_ident_pbsid)."""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import PAPER, zoh
from swarmctl.ident.conversion import d2c
from swarmctl.ident.n4sid import n4sid


def test_open_loop_noisy_data_give_the_plant():
    num, den, _, _ = PAPER
    a, b, c, _ = zoh(num, den, 0.02)
    rng = np.random.default_rng(1)
    u = np.repeat(rng.choice([-1.0, 1.0], size=1500), 4)  # PRBS-like, 0.08 s clock
    x, y = np.zeros(2), np.empty(u.size)
    for k in range(u.size):
        y[k] = c[0] @ x
        x = a @ x + b[:, 0] * u[k]
    y += 0.01 * rng.standard_normal(u.size)
    fit = n4sid(u - u.mean(), y - y.mean(), 0.02, horizon=20)
    assert fit.order == 2
    cont = d2c(fit.model)
    assert np.sort(cont.poles().real) == pytest.approx(np.sort(np.roots(den)), rel=0.03)
    assert cont.dc_gain()[0, 0] == pytest.approx(num[-1] / den[-1], rel=0.03)


def test_too_short_record_is_refused():
    with pytest.raises(ValueError, match="too few"):
        n4sid(np.zeros(100), np.zeros(100), 0.02, horizon=30)
