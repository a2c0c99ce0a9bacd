"""Discrete to continuous time, and the continuous transfer function ``swarmctl tune`` reads.

python-control has no ``d2c``; two inverses are implemented (``docs/identification.md``, eq. I11):

* **zero-order hold** (default, exact for a piecewise-constant input -- what a flight controller
  sends): the discrete model is the ZOH sample of ``(A_c, B_c)`` iff
  ``expm([[A_c, B_c], [0, 0]] dt) = [[A, B], [0, I]]``, so
  ``[[A_c, B_c], [0, 0]] = logm([[A, B], [0, I]]) / dt`` (principal matrix logarithm), with
  ``C_c = C``, ``D_c = D``.  It has a real solution only when no eigenvalue of ``A`` lies on the
  closed negative real axis (such a pole has no ZOH continuous counterpart).
* **Tustin** (bilinear inverse, always defined when ``-1`` is not a pole)::

      A_c = (2/dt) (A + I)^{-1} (A - I)      B_c = (2/dt) (A + I)^{-1} B
      C_c = 2 C (A + I)^{-1}                 D_c = D - C (A + I)^{-1} B

  the inverse of ``s = (2/dt)(z - 1)/(z + 1)``; it warps frequencies (exact at 0 only).

An input delay of ``d`` whole samples, removed before identification, becomes ``delay_s = d dt``:
the ZOH sample of ``e^{-d dt s} G_c(s)`` is ``z^{-d} G(z)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from swarmctl.ident.statespace import DiscreteModel

__all__ = ["ContinuousModel", "d2c", "freqresp", "transfer_function"]


@dataclass(frozen=True)
class ContinuousModel:
    """Continuous-time model ``x' = A x + B u``, ``y = C x + D u`` with an input delay.

    Attributes
    ----------
    a : ndarray, shape (n, n)
        State matrix [1/s].
    b : ndarray, shape (n, r)
    c : ndarray, shape (l, n)
    d : ndarray, shape (l, r)
    delay_s : float
        Input-output delay [s].
    method : str
        How it was obtained (``"zoh"``, ``"tustin"``, or a reduction note).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    delay_s: float = 0.0
    method: str = ""

    @property
    def order(self) -> int:
        """Number of states."""
        return int(self.a.shape[0])

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` [rad/s], shape (n,)."""
        return np.linalg.eigvals(self.a)

    def dc_gain(self) -> np.ndarray:
        """``D - C A^{-1} B``, shape (l, r) (``inf`` entries for an integrating model)."""
        if np.any(np.isclose(self.poles(), 0.0, atol=1e-12)):
            return np.full(self.d.shape, np.inf)
        return self.d - self.c @ np.linalg.solve(self.a, self.b)


def _zoh_inverse(model: DiscreteModel) -> tuple[np.ndarray, np.ndarray]:
    n, r = model.b.shape
    z = np.linalg.eigvals(model.a)
    if np.any((np.abs(z.imag) < 1e-9) & (z.real <= 0.0)):
        raise ValueError(f"discrete pole(s) {z[(np.abs(z.imag) < 1e-9) & (z.real <= 0)]} on the "
                         "non-positive real axis have no zero-order-hold continuous equivalent "
                         "(use method='tustin')")
    block = np.zeros((n + r, n + r))
    block[:n, :n] = model.a
    block[:n, n:] = model.b
    block[n:, n:] = np.eye(r)
    log = linalg.logm(block) / model.dt_s
    if np.max(np.abs(log.imag)) > 1e-8 * max(1.0, np.max(np.abs(log.real))):
        raise ValueError("the matrix logarithm is not real (use method='tustin')")
    return log.real[:n, :n], log.real[:n, n:]


def d2c(model: DiscreteModel, delay_s: float = 0.0, method: str = "zoh") -> ContinuousModel:
    """Continuous equivalent of a discrete model (eq. I11).

    Parameters
    ----------
    model : DiscreteModel
        Discrete model at ``model.dt_s``; ``K`` is dropped.
    delay_s : float
        Input delay to attach [s] (whole samples removed before identification).
    method : {'zoh', 'tustin'}
        Inverse of zero-order-hold sampling, or of the bilinear transform.

    Returns
    -------
    ContinuousModel

    Raises
    ------
    ValueError
        ZOH impossible (pole on the non-positive real axis), Tustin impossible (pole at -1),
        unknown method.
    """
    dt = model.dt_s
    if method == "zoh":
        a, b = _zoh_inverse(model)
        return ContinuousModel(a, b, model.c.copy(), model.d.copy(), float(delay_s), "zoh")
    if method == "tustin":
        n = model.order
        ap = model.a + np.eye(n)
        if abs(np.linalg.det(ap)) < 1e-12:
            raise ValueError("a discrete pole at z = -1 has no bilinear continuous equivalent")
        inv_ap = np.linalg.inv(ap)
        a = 2.0 / dt * inv_ap @ (model.a - np.eye(n))
        b = 2.0 / dt * inv_ap @ model.b
        c = 2.0 * model.c @ inv_ap
        d = model.d - model.c @ inv_ap @ model.b
        return ContinuousModel(a, b, c, d, float(delay_s), "tustin")
    raise ValueError(f"unknown method {method!r} (zoh or tustin)")


def transfer_function(model: ContinuousModel, rel_tol: float = 1e-9) -> tuple[list[float], list[float]]:
    """SISO transfer function ``num(s)/den(s)`` (delay excluded), highest power first.

    ``den`` is monic; leading numerator coefficients smaller than ``rel_tol`` times the largest
    are dropped (``ss2tf`` returns them as round-off of exact zeros).

    Parameters
    ----------
    model : ContinuousModel
        One input, one output.
    rel_tol : float
        Relative size under which a leading numerator coefficient is zero.

    Returns
    -------
    num, den : list of float
        As in a model YAML (``num: [...]``, ``den: [...]``).
    """
    if model.b.shape[1] != 1 or model.c.shape[0] != 1:
        raise ValueError(f"transfer_function needs a SISO model, got {model.c.shape[0]}x{model.b.shape[1]}")
    num, den = signal.ss2tf(model.a, model.b, model.c, model.d)
    num = np.atleast_1d(np.squeeze(num)) / den[0]
    den = den / den[0]
    scale = np.max(np.abs(num)) if num.size else 0.0
    first = 0
    while first < num.size - 1 and abs(num[first]) <= rel_tol * scale:
        first += 1
    return [float(v) for v in num[first:]], [float(v) for v in den]


def freqresp(model: ContinuousModel, w_rps) -> np.ndarray:
    """SISO response ``G(j w) e^{-j w delay}``, shape like ``w_rps`` (complex)."""
    w = np.asarray(w_rps, dtype=float)
    n = model.order
    out = np.empty(w.shape, dtype=complex)
    for idx, wv in np.ndenumerate(w):
        g = model.c @ np.linalg.solve(1j * wv * np.eye(n) - model.a, model.b) + model.d
        out[idx] = g[0, 0] * np.exp(-1j * wv * model.delay_s)
    return out
