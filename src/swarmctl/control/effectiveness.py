"""A follower's control effectiveness, estimated in flight from how its v_z answers its force.

Pure code (floats; SciPy once, at construction). An airframe heavier than the nominal one, or with
slower motors, answers the same force ``dF_z`` with less vertical velocity at the frequencies the
loop works at: its *control effectiveness* ``lambda`` is below 1 (the paper's ``B_i = lambda_i B_m``,
Assumptions 2-3). :class:`EffectivenessEstimator` measures it as the ratio of the band-passed
magnitudes, with exponential forgetting, in the model

    v_z(t) - v_z(t_0) = lambda * G_nom(s) [dF_z(t) - dF_z(t_0)]

where ``G_nom`` is the followers' nominal model with its delay (``control.dmrac.nominal_model``)
driven open loop by the force the law applied since it started (``t_0``: the bumpless switch).
Both sides go through the same band-pass, ``s / (s + w_lo)`` then ``w_hi / (s + w_hi)`` (1 and 20
rad/s by default): the high-pass removes what ``G_nom`` cannot predict at low frequency (the hover
offset, the drag, a slow drift of the open-loop prediction), the low-pass the sensor noise; what is
left is the loop's band, where the square wave's edges excite it. The estimate

    lambda = sqrt(sum f^(k-j) y_j^2 / sum f^(k-j) p_j^2)       (f = exp(-dt / memory_s))

(``y`` the band-passed measured deviation, ``p`` the band-passed prediction) is the gain ratio over
the last ``memory_s`` seconds, clipped to ``[lambda_min, lambda_max]``, and held at 1 until the
band-passed prediction carries ``min_energy`` of signal (no excitation, no estimate: a hover
teaches nothing about the gain). The magnitude ratio, not the least-squares fit ``sum y p / sum
p^2``: a plant with more phase lag than the nominal (delay, slower motors) lowers the fit by the
cosine of the phase difference, and gains scheduled on it rise exactly where the loop has lost
margin (measured: 60 ms of extra delay and 50 ms of extra lag, 0.163 m/s after 10 minutes with
the fit, 0.130 with the ratio, 0.133 with frozen gains); sensor noise only raises the ratio
(smaller gains: the safe side). An indirect-adaptive estimate of the input gain (Ioannou & Sun,
*Robust Adaptive Control*, 1996, ch. 6.4, indirect MRAC; Astrom & Wittenmark, *Adaptive Control*,
2nd ed., 1995, ch. 2.2, forgetting), used by :mod:`swarmctl.control.dmrac` to schedule the direct
law's gains on it (the composite law, docs/control.md).

Units: ``dF_z`` [N] (NED), ``v_z`` [m/s] (NED), time [s].
"""

from __future__ import annotations

import math

import numpy as np
from scipy import linalg

__all__ = ["EffectivenessEstimator"]


class EffectivenessEstimator:
    """Band-passed estimate of the control effectiveness ``lambda`` (module docstring).

    Parameters
    ----------
    num, den : sequence of float
        Nominal ``G_nom(s)``, ``dF_z`` [N] -> ``v_z`` [m/s], highest power first.
    delay_s : float
        Delay of the force [s] (the nominal model's, plus what the loop adds).
    dt_s : float
        Sample time [s] (the loop period).
    memory_s : float
        Time constant of the forgetting [s].
    band_rps : (float, float)
        Band-pass corners ``(w_lo, w_hi)`` [rad/s].
    lambda_min, lambda_max : float
        Range of the estimate [1].
    min_energy : float
        Forgotten sum of the squared band-passed prediction [(m/s)^2] below which the estimate
        stays at 1.

    Attributes
    ----------
    value : float
        The estimate (1 until excited).
    energy : float
        The forgotten sum of the squared band-passed prediction [(m/s)^2].
    """

    def __init__(self, num, den, delay_s: float, dt_s: float, memory_s: float = 10.0,
                 band_rps: tuple[float, float] = (1.0, 20.0), lambda_min: float = 0.3, lambda_max: float = 3.0,
                 min_energy: float = 0.05) -> None:
        if not (dt_s > 0 and memory_s > 0 and delay_s >= 0 and 0 < band_rps[0] < band_rps[1]):
            raise ValueError("need dt_s, memory_s > 0, delay_s >= 0 and 0 < w_lo < w_hi")
        if not 0 < lambda_min <= 1.0 <= lambda_max:
            raise ValueError(f"need 0 < lambda_min <= 1 <= lambda_max, got {lambda_min}, {lambda_max}")
        a, b, c, d = _zoh_realization(num, den, dt_s)
        self._a = a.tolist()
        self._b = b.tolist()
        self._c = c.tolist()
        self._d = d
        self._n = len(self._b)
        self._x = [0.0] * self._n
        self._delay = [0.0] * round(delay_s / dt_s)
        self._forget = math.exp(-dt_s / memory_s)
        w_lo, w_hi = band_rps
        self._hp = 1.0 / (1.0 + w_lo * dt_s)  # backward Euler of s / (s + w_lo)
        self._lp = w_hi * dt_s / (1.0 + w_hi * dt_s)  # and of w_hi / (s + w_hi)
        self._filters = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]  # (last input, high-pass, low-pass) of y and p
        self.lambda_min, self.lambda_max, self.min_energy = lambda_min, lambda_max, min_energy
        self._num = 0.0
        self.energy = 0.0
        self.value = 1.0
        self._u0 = self._y0 = 0.0

    def start(self, u0_n: float, vz0_mps: float) -> None:
        """The law starts (the bumpless switch): deviations are measured from this force and v_z."""
        self._u0, self._y0 = float(u0_n), float(vz0_mps)
        self._x = [0.0] * self._n
        self._delay = [0.0] * len(self._delay)
        self._filters = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]

    def _band(self, k: int, x: float) -> float:
        f = self._filters[k]
        hp = self._hp * (f[1] + x - f[0])
        lp = f[2] + self._lp * (hp - f[2])
        f[0], f[1], f[2] = x, hp, lp
        return lp

    def update(self, u_n: float, vz_mps: float) -> float:
        """One sample: the force applied now [N] and the v_z measured now [m/s]; the estimate.

        Non-finite input changes nothing.
        """
        if not (math.isfinite(u_n) and math.isfinite(vz_mps)):
            return self.value
        buf = self._delay
        if buf:
            buf.append(u_n - self._u0)
            u = buf.pop(0)
        else:
            u = u_n - self._u0
        x = self._x
        y_hat = self._d * u
        for c_i, x_i in zip(self._c, x, strict=True):
            y_hat += c_i * x_i
        self._x = [sum(a_ij * x_j for a_ij, x_j in zip(row, x, strict=True)) + b_i * u
                   for row, b_i in zip(self._a, self._b, strict=True)]
        p = self._band(1, y_hat)
        y = self._band(0, vz_mps - self._y0)
        f = self._forget
        self._num = f * self._num + y * y
        self.energy = f * self.energy + p * p
        if self.energy >= self.min_energy:
            self.value = min(max(math.sqrt(self._num / self.energy), self.lambda_min), self.lambda_max)
        return self.value


def _zoh_realization(num, den, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(A, B, C, D)`` of the ZOH sample (period ``dt_s`` [s]) of the proper ``num / den``
    (highest power first) in controllable canonical form: ``A`` shape (n, n), ``B`` and ``C`` (n,).

    SciPy's ``tf2ss`` then ``cont2discrete(method='zoh')``, written out: ``scipy.signal`` costs an
    agent ~1.3 s of import and ~47 MB for this one call at construction.
    """
    den_a = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    num_a = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
    n = den_a.size - 1
    if n < 1 or num_a.size > den_a.size:
        raise ValueError(f"need a proper transfer function of order >= 1, got num {num!r}, den {den!r}")
    num_a, den_a = num_a / den_a[0], den_a / den_a[0]
    num_a = np.concatenate([np.zeros(den_a.size - num_a.size), num_a])
    d = float(num_a[0])
    a_c = np.zeros((n, n))
    a_c[0] = -den_a[1:]
    a_c[1:, :-1] = np.eye(n - 1)
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = a_c * dt_s
    big[0, n] = dt_s  # B_c = e_1
    e = linalg.expm(big)
    return e[:n, :n].copy(), e[:n, n].copy(), num_a[1:] - d * den_a[1:], d
