"""N4SID: an *open-loop* subspace method, kept to show the bias that feedback gives it.

The unweighted N4SID of [VanOverschee1994]_ (Algorithm 1 of their book, ``W1 = W2 = I``),
equations (I8)-(I10) of ``docs/identification.md``.  With block Hankel matrices of ``i`` block
rows of past (``U_p``, ``Y_p``) and future (``U_f``, ``Y_f``) data, ``W_p = [U_p; Y_p]``:

1. oblique projection of the future outputs along the future inputs onto the past (I8)::

       O_i = Y_f /_{U_f} W_p     (the W_p part of the least-squares fit of Y_f on [W_p; U_f])

2. ``O_i = Γ_i X_f``: its SVD gives the extended observability matrix ``Γ_i = U_n Σ_n^{1/2}``;
   ``C`` is its first block row and ``A`` solves the shift equation ``Γ_i[l:] = Γ_i[:-l] A`` (I9);
3. ``B`` and the initial state from a linear least-squares fit of the simulated output (I10)
   (``D = 0``, as for :func:`swarmctl.ident.pbsid.pbsid_opt`).

Step 1 needs the future inputs to be uncorrelated with the future noise.  That holds in open
loop and fails under feedback (``u_{k+j}`` reacts to the noise in ``y_{k+i}``, ``i <= j``), so on
closed-loop data the estimate is biased however long the record [vanderVeen2013]_ -- the reason
the paper uses PBSID_opt.  Used in the tests and in ``docs/identification.md`` for that contrast
only; ``swarmctl identify`` uses PBSID_opt.

References
----------
.. [VanOverschee1994] P. Van Overschee, B. De Moor, "N4SID: Subspace algorithms for the
   identification of combined deterministic-stochastic systems", Automatica 30(1), 75-93, 1994.
.. [vanderVeen2013] see :mod:`swarmctl.ident.pbsid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmctl.ident.pbsid import select_order
from swarmctl.ident.statespace import DiscreteModel, as_columns, simulate

__all__ = ["N4SIDResult", "n4sid"]


@dataclass(frozen=True)
class N4SIDResult:
    """Outcome of :func:`n4sid`.

    Attributes
    ----------
    model : DiscreteModel
        ``(A, B, C)`` with ``D = 0`` and ``K = 0`` (not estimated).
    singular_values : ndarray, shape (i * l,)
        Singular values of the oblique projection ``O_i`` (eq. I8).
    order : int
        Order of ``model``.
    horizon : int
        Block rows ``i`` of each Hankel matrix [samples].
    x0 : ndarray, shape (n,)
        Initial state fitted with ``B`` (eq. I10).
    """

    model: DiscreteModel
    singular_values: np.ndarray
    order: int
    horizon: int
    x0: np.ndarray


def _hankel(x: np.ndarray, start: int, rows: int, cols: int) -> np.ndarray:
    """Block Hankel matrix: block row ``i`` holds ``x[start + i : start + i + cols].T``."""
    c = x.shape[1]
    out = np.empty((rows * c, cols))
    for i in range(rows):
        out[i * c:(i + 1) * c] = x[start + i:start + i + cols].T
    return out


def n4sid(u, y, dt_s: float, horizon: int = 30, order: int | None = None,
          max_order: int = 8) -> N4SIDResult:
    """Identify ``(A, B, C)`` with unweighted N4SID (eqs. I8-I10) -- correct in open loop only.

    Parameters
    ----------
    u : array_like, shape (N,) or (N, r)
        Input samples (mean removed, shifted by the input delay).
    y : array_like, shape (N,) or (N, l)
        Output samples (mean removed).
    dt_s : float
        Sample period [s].
    horizon : int
        Block rows ``i`` of the past and future Hankel matrices [samples].
    order : int, optional
        Impose the order; default :func:`swarmctl.ident.pbsid.select_order`.
    max_order : int
        Largest automatic order.

    Returns
    -------
    N4SIDResult
    """
    uu, yy = as_columns(u, "u"), as_columns(y, "y")
    if uu.shape[0] != yy.shape[0]:
        raise ValueError(f"u and y must have the same length, got {uu.shape[0]} and {yy.shape[0]}")
    n_samples, r = uu.shape
    l = yy.shape[1]
    cols = n_samples - 2 * horizon + 1
    if cols < 4 * horizon * (2 * r + l):
        raise ValueError(f"{n_samples} samples are too few for horizon {horizon}")
    w_past = np.vstack([_hankel(uu, 0, horizon, cols), _hankel(yy, 0, horizon, cols)])
    u_fut, y_fut = _hankel(uu, horizon, horizon, cols), _hankel(yy, horizon, horizon, cols)
    theta, *_ = np.linalg.lstsq(np.vstack([w_past, u_fut]).T, y_fut.T, rcond=None)
    oblique = theta.T[:, :w_past.shape[0]] @ w_past  # eq. I8
    us, sv, _ = np.linalg.svd(oblique, full_matrices=False)
    n = select_order(sv, max_order) if order is None else int(order)
    gamma = us[:, :n] * np.sqrt(sv[:n])
    c = gamma[:l]
    a, *_ = np.linalg.lstsq(gamma[:-l], gamma[l:], rcond=None)  # eq. I9

    # eq. I10: y = O x0 + sum_j (response to unit B column j) b_j, linear in (x0, B)
    zero_b = DiscreteModel(a, np.zeros((n, r)), c, np.zeros((l, r)), np.zeros((n, l)), dt_s)
    columns = []
    for j in range(n):
        e_j = np.zeros(n)
        e_j[j] = 1.0
        columns.append(simulate(zero_b, uu, x0=e_j).ravel())
    for j in range(n):
        for i in range(r):
            b = np.zeros((n, r))
            b[j, i] = 1.0
            columns.append(simulate(DiscreteModel(a, b, c, zero_b.d, zero_b.k, dt_s), uu).ravel())
    params, *_ = np.linalg.lstsq(np.array(columns).T, yy.ravel(), rcond=None)
    x0, b = params[:n], params[n:].reshape(n, r)
    model = DiscreteModel(a, b, c, np.zeros((l, r)), np.zeros((n, l)), float(dt_s))
    return N4SIDResult(model=model, singular_values=sv, order=n, horizon=int(horizon), x0=x0)
