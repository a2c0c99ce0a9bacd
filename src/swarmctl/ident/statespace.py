"""Discrete-time LTI models in innovation form, and their deterministic simulation.

The identified model (PBSID_opt, N4SID) is the innovation form [vanderVeen2013]_ eq. (I1) of
``docs/identification.md``::

    x_{k+1} = A x_k + B u_k + K e_k
    y_k     = C x_k + D u_k + e_k

with ``u`` the input (``dF_z`` [N] for the vertical axis, NED), ``y`` the output (``v_z`` [m/s],
NED), ``e`` the innovation and ``dt_s`` the sample period.  The *simulation* used for validation
ignores ``K``: it is the model's answer to the measured input alone (what a controller design
relies on), from an initial state fitted by least squares (as MATLAB's ``compare`` does).

References
----------
.. [vanderVeen2013] G. van der Veen, J.-W. van Wingerden, M. Bergamasco, M. Lovera,
   M. Verhaegen, "Closed-loop subspace identification methods: an overview", IET Control
   Theory & Applications 7(10), 2013.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

__all__ = ["DiscreteModel", "as_columns", "dc_gain", "frequency_response", "initial_state", "poles", "predict",
           "simulate"]


def as_columns(x, name: str) -> np.ndarray:
    """Samples as a 2-D float array, time along the first axis.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, c)
        Signal.
    name : str
        Used in the error message.

    Returns
    -------
    ndarray, shape (N, c)

    Raises
    ------
    ValueError
        More than two dimensions or a non-finite sample.
    """
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (N,) or (N, channels), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite samples")
    return arr


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete-time state-space model in innovation form (eq. I1).

    Attributes
    ----------
    a : ndarray, shape (n, n)
        State matrix [-].
    b : ndarray, shape (n, r)
        Input matrix [state units per input unit].
    c : ndarray, shape (l, n)
        Output matrix.
    d : ndarray, shape (l, r)
        Direct feedthrough (zero when identified without feedthrough).
    k : ndarray, shape (n, l)
        Kalman (innovation) gain; ``zeros`` when the method does not estimate it.
    dt_s : float
        Sample period [s].
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    k: np.ndarray
    dt_s: float

    def __post_init__(self) -> None:
        n = self.a.shape[0]
        if self.a.shape != (n, n) or self.b.shape[0] != n or self.c.shape[1] != n:
            raise ValueError(f"inconsistent shapes A {self.a.shape}, B {self.b.shape}, C {self.c.shape}")
        if self.d.shape != (self.c.shape[0], self.b.shape[1]) or self.k.shape != (n, self.c.shape[0]):
            raise ValueError(f"inconsistent shapes D {self.d.shape}, K {self.k.shape}")
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s!r}")

    @property
    def order(self) -> int:
        """Number of states ``n``."""
        return int(self.a.shape[0])


def poles(model: DiscreteModel) -> np.ndarray:
    """Eigenvalues of ``A`` (discrete poles, ``|z| < 1`` stable), shape (n,)."""
    return np.linalg.eigvals(model.a)


def dc_gain(model: DiscreteModel) -> np.ndarray:
    """Steady-state gain ``C (I - A)^{-1} B + D``, shape (l, r) [output unit per input unit]."""
    n = model.order
    return model.c @ np.linalg.solve(np.eye(n) - model.a, model.b) + model.d


def frequency_response(model: DiscreteModel, w_rps, delay_samples: int = 0) -> np.ndarray:
    """SISO response ``z^{-d} (C (zI - A)^{-1} B + D)`` at ``z = e^{j w dt}``, shape like ``w_rps``.

    This is what a non-parametric estimate from sampled data measures (it includes the
    zero-order hold's half-sample lag, which a continuous model from :func:`d2c` does not).
    """
    w = np.asarray(w_rps, dtype=float)
    n = model.order
    out = np.empty(w.shape, dtype=complex)
    for idx, wv in np.ndenumerate(w):
        z = np.exp(1j * wv * model.dt_s)
        g = model.c @ np.linalg.solve(z * np.eye(n) - model.a, model.b) + model.d
        out[idx] = g[0, 0] * z ** (-delay_samples)
    return out


def _forced_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Zero-state response of ``(a, b, c, d)`` to ``u`` (N, r), shape (N, l).

    One IIR filter per input channel (``scipy.signal.lfilter`` on ``ss2tf``), exact for the
    low orders identified here and a hundred times faster than a Python loop over the samples.
    """
    out = np.zeros((u.shape[0], c.shape[0]))
    for j in range(b.shape[1]):
        num, den = signal.ss2tf(a, b, c, d, input=j)
        for i in range(c.shape[0]):
            out[:, i] += signal.lfilter(num[i], den, u[:, j])
    return out


def simulate(model: DiscreteModel, u, x0=None) -> np.ndarray:
    """Deterministic response ``y_k = C x_k + D u_k``, ``x_{k+1} = A x_k + B u_k`` (``K`` unused).

    Parameters
    ----------
    model : DiscreteModel
    u : array_like, shape (N,) or (N, r)
        Input samples.
    x0 : array_like, shape (n,), optional
        Initial state (default zeros).

    Returns
    -------
    ndarray, shape (N, l)
    """
    uu = as_columns(u, "u")
    y = _forced_response(model.a, model.b, model.c, model.d, uu)
    if x0 is not None:
        y += (_free_response_matrix(model, uu.shape[0]) @ np.asarray(x0, dtype=float)).reshape(y.shape)
    return y


def predict(model: DiscreteModel, u, y) -> np.ndarray:
    """One-step-ahead prediction of the innovation form (its Kalman predictor, eq. I2), from ``x = 0``.

    ``ŷ_k = C x_k + D u_k``, ``x_{k+1} = A x_k + B u_k + K (y_k - ŷ_k)``, i.e. the system
    ``(A - K C, [B - K D, K], C, [D, 0])`` driven by ``[u, y]``.

    Parameters
    ----------
    model : DiscreteModel
    u : array_like, shape (N,) or (N, r)
    y : array_like, shape (N,) or (N, l)

    Returns
    -------
    ndarray, shape (N, l)
        ``ŷ_{k|k-1}``; the first samples carry the transient from the zero initial state.
    """
    uu, yy = as_columns(u, "u"), as_columns(y, "y")
    m = model
    a = m.a - m.k @ m.c
    b = np.hstack([m.b - m.k @ m.d, m.k])
    d = np.hstack([m.d, np.zeros((m.c.shape[0], yy.shape[1]))])
    return _forced_response(a, b, m.c, d, np.hstack([uu, yy]))


def _free_response_matrix(model: DiscreteModel, n_samples: int) -> np.ndarray:
    """Rows ``C A^k`` stacked: shape (N * l, n); ``y_free = O x0``.

    Column ``j`` of ``C A^k`` is the impulse response of ``(A, e_j, C, 0)`` at ``k + 1``.
    """
    n, l = model.order, model.c.shape[0]
    impulse = np.zeros((n_samples + 1, 1))
    impulse[0, 0] = 1.0
    cols = [_forced_response(model.a, np.eye(n)[:, [j]], model.c, np.zeros((l, 1)), impulse)[1:] for j in range(n)]
    return np.stack(cols, axis=-1).reshape(n_samples * l, n)  # (N, l, n) -> rows C A^k


def initial_state(model: DiscreteModel, u, y) -> np.ndarray:
    """Least-squares initial state: ``argmin_x0 || y - simulate(model, u, x0) ||``.

    Parameters
    ----------
    model : DiscreteModel
    u : array_like, shape (N,) or (N, r)
    y : array_like, shape (N,) or (N, l)

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ValueError
        The simulation overflows (an unstable model on a long record).
    """
    yy = as_columns(y, "y")
    with np.errstate(over="ignore", invalid="ignore"):
        forced = simulate(model, u)
        obs = _free_response_matrix(model, yy.shape[0])
    if not (np.all(np.isfinite(forced)) and np.all(np.isfinite(obs))):
        raise ValueError(f"the simulation of the model diverges (poles {np.round(poles(model), 4)})")
    x0, *_ = np.linalg.lstsq(obs, (yy - forced).ravel(), rcond=None)
    return x0
