"""The paper's identified vertical-velocity model of its airframe (ANT-X), and its nominal form.

    G_vz(s) = e^{-0.02 s} (0.319 s + 29.92) / (s^2 + 14.03 s + 3.099),   F_z [N] -> v_z [m/s], NED

It is the leader's design model (``configs/models/paper_vz.yaml`` for ``swarmctl tune``), the
followers' nominal model (their adaptive parameters start at its matching gains) and the
simulated plant (``swarmctl.sim.plant``). The paper's printed discrete state-space matrices do
not reproduce this transfer function; everything here is built from G_vz(s).
"""

from __future__ import annotations

import numpy as np

#: Numerator (b1, b0) of G_vz(s), F_z [N] -> v_z [m/s].
PAPER_VZ_NUM = (0.319, 29.92)
#: Denominator (1, a1, a0) of G_vz(s).
PAPER_VZ_DEN = (1.0, 14.03, 3.099)
#: Delay of G_vz(s) [s].
PAPER_VZ_DELAY_S = 0.02


def nominal_companion_model(num=PAPER_VZ_NUM, den=PAPER_VZ_DEN) -> tuple[np.ndarray, np.ndarray]:
    """Companion form ``(A, B)`` of ``b0 / (s^2 + a1 s + a0)`` for ``x = [v_z, a_z]`` (zero and delay neglected).

    Returns
    -------
    a : ndarray, shape (2, 2)
        ``[[0, 1], [-a0, -a1]]``.
    b : ndarray, shape (2,)
        ``[0, b0]``.
    """
    _, a1, a0 = (float(v) / float(den[0]) for v in den)
    b0 = float(num[-1]) / float(den[0])
    return np.array([[0.0, 1.0], [-a0, -a1]]), np.array([0.0, b0])
