"""PBSID_opt: predictor-based subspace identification, consistent on closed-loop data.

Implemented from the published description [Chiuso2007]_, [vanWingerden2009]_, [vanderVeen2013]_
(equation numbers refer to ``docs/identification.md``, Sec. "PBSID_opt").  The system is written in
its *predictor* form, obtained from the innovation form (I1) by substituting
``e_k = y_k - C x_k - D u_k``::

    x_{k+1} = Ã x_k + B̃ u_k + K y_k,     Ã = A - K C,  B̃ = B - K D            (I2)

so that, with ``z_k = [u_k; y_k]`` and the stacked past ``Z_p(k) = [z_{k-p}; ...; z_{k-1}]``,

    x_k = Ã^p x_{k-p} + 𝒦_p Z_p(k),   𝒦_p = [Ã^{p-1} B̄, ..., Ã B̄, B̄],  B̄ = [B̃, K]   (I3)

Because ``Ã`` is stable (it is the Kalman predictor), ``Ã^p ≈ 0`` for a large enough past window
``p`` and the state is a linear function of past *measured* data, whatever feedback generated
them.  The steps:

1. **VARX** (I4): ``y_k = C 𝒦_p Z_p(k) + D u_k + e_k`` is a linear regression; its least-squares
   solution gives the predictor Markov parameters ``Ξ_j = C Ã^{p-1-j} B̄``.  The regressors are
   strictly in the past of ``e_k``, so feedback does not bias them (only ``D`` needs the
   input at time ``k``: with a controller that reacts to ``y_k`` in the same sample, ``D`` must be
   fixed to 0, the default here).
2. **Optimized regression** (I5): the ``f`` block rows ``C Ã^i 𝒦_p`` (``i = 0..f-1``) of the
   product ``Γ_f 𝒦_p`` of the predictor's extended observability and controllability matrices
   are built from the *same* VARX coefficients (block ``j`` of row ``i`` is ``Ξ_{j-i}``, zero for
   ``j < i`` where ``Ã^{≥p} ≈ 0``).  This is what makes the method "opt": one regression, no
   separate (and feedback-biased) projection per future row [Chiuso2007]_.
3. **SVD** (I6): ``Γ_f 𝒦_p Z_p = U Σ V^T``; the number of dominant singular values is the order
   ``n`` (:func:`select_order`), and ``X̂ = Σ_n^{1/2} V_n^T`` is the state sequence in some basis.
4. **Model** (I7): ``C, D`` from ``y_k = C x̂_k + D u_k + e_k`` (least squares), the residual is the
   innovation estimate ``ê_k``, then ``A, B, K`` from ``x̂_{k+1} = A x̂_k + B u_k + K ê_k``.

References
----------
.. [Chiuso2007] A. Chiuso, "The role of vector autoregressive modeling in predictor-based subspace
   identification", Automatica 43(6), 1034-1048, 2007.
.. [vanWingerden2009] J.-W. van Wingerden, M. Verhaegen, "Subspace identification of bilinear
   and LPV systems for open- and closed-loop data", Automatica 45(2), 372-381, 2009 (the LTI
   special case, and the PBSID toolbox of I. Houtzager built on it).
.. [vanderVeen2013] G. van der Veen, J.-W. van Wingerden, M. Bergamasco, M. Lovera, M. Verhaegen,
   "Closed-loop subspace identification methods: an overview", IET Control Theory & Applications
   7(10), 1339-1358, 2013.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from swarmctl.ident.statespace import DiscreteModel, as_columns

__all__ = ["PBSIDResult", "pbsid_opt", "select_order"]


@dataclass(frozen=True)
class PBSIDResult:
    """Outcome of :func:`pbsid_opt`.

    Attributes
    ----------
    model : DiscreteModel
        Identified ``(A, B, C, D, K)`` at the data's sample period.
    singular_values : ndarray, shape (f * l,)
        Singular values of ``Γ_f 𝒦_p Z_p`` (eq. I6), descending; the order is read from them.
    order : int
        Order ``n`` of ``model``.
    suggested_order : int
        What :func:`select_order` proposes (equal to ``order`` unless an order was imposed).
    past, future : int
        Windows ``p`` and ``f`` [samples].
    varx : ndarray, shape (l, p * (r + l))
        VARX coefficients ``[Ξ_0, ..., Ξ_{p-1}]`` (eq. I4), block ``j`` multiplying ``z_{k-p+j}``.
    n_samples : int
        Samples used (``N``); the regression has ``N - p`` equations.
    """

    model: DiscreteModel
    singular_values: np.ndarray
    order: int
    suggested_order: int
    past: int
    future: int
    varx: np.ndarray
    n_samples: int


def select_order(singular_values, max_order: int = 8, gap: float = 3.0) -> int:
    """Model order from the singular values of eq. (I6): the last significant gap.

    Beyond the true order the singular values of ``Γ_f 𝒦_p Z_p`` form a slowly decaying noise
    floor (consecutive ratios close to 1); each state of the system ends with a drop.  The order
    is the largest ``n <= max_order`` with ``σ_n / σ_{n+1} >= gap``; if no ratio reaches ``gap``,
    the position of the largest ratio.  Singular values below ``1e-9 σ_1`` are zero (noise-free
    data): their count bounds the order.

    Parameters
    ----------
    singular_values : array_like, shape (q,)
        Descending singular values, ``q >= 2``.
    max_order : int
        Largest order considered.
    gap : float
        Smallest ratio that counts as a drop [-] (3 = 9.5 dB).

    Returns
    -------
    int
    """
    s = np.asarray(singular_values, dtype=float)
    if s.size < 2 or not s[0] > 0:
        raise ValueError("need at least two singular values, the first positive")
    rank = int(np.count_nonzero(s > 1e-9 * s[0]))
    if rank <= max_order:
        return rank
    max_order = max(1, min(int(max_order), s.size - 1))
    with np.errstate(divide="ignore"):
        ratios = s[:max_order] / s[1:max_order + 1]
    drops = np.nonzero(ratios >= gap)[0]
    return int(drops[-1] + 1) if drops.size else int(np.argmax(ratios) + 1)


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares ``argmin ||a x - b||`` by pivoted QR (LAPACK gelsy: faster than SVD-based)."""
    return linalg.lstsq(a, b, lapack_driver="gelsy", check_finite=False)[0]


def _row_svd(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and right singular vectors ``V^T`` of a wide matrix (q, N), q << N.

    Through the economy QR ``m^T = Q R``: ``m = R^T Q^T`` and the SVD of the small ``R^T``
    (``U Σ W^T``) gives ``V^T = (Q W)^T``; as accurate as a direct SVD, much cheaper.
    """
    q, r = np.linalg.qr(m.T)
    _, sv, wt = np.linalg.svd(r.T)
    return sv, wt @ q.T


def _stack_past(z: np.ndarray, past: int) -> np.ndarray:
    """``Z_p``: column ``k - p`` holds ``[z_{k-p}; ...; z_{k-1}]``, shape (p * m, N - p)."""
    n_samples, m = z.shape
    cols = n_samples - past
    out = np.empty((past * m, cols))
    for i in range(past):
        out[i * m:(i + 1) * m] = z[i:i + cols].T
    return out


def pbsid_opt(u, y, dt_s: float, past: int = 30, future: int | None = None,
              order: int | None = None, max_order: int = 8,
              feedthrough: bool = False) -> PBSIDResult:
    """Identify ``(A, B, C, D, K)`` from (closed-loop) data with PBSID_opt (eqs. I2-I7).

    Parameters
    ----------
    u : array_like, shape (N,) or (N, r)
        Input samples (for the vertical axis ``dF_z`` [N], mean removed, already shifted by the
        input delay).
    y : array_like, shape (N,) or (N, l)
        Output samples (``v_z`` [m/s], mean removed).
    dt_s : float
        Sample period [s].
    past : int
        Past window ``p`` [samples]: ``Ã^p`` must be negligible (paper: 30 at 50 Hz).
    future : int, optional
        Future window ``f <= p`` [samples] (default ``p``); bounds the order (``n <= f l``).
    order : int, optional
        Impose the order ``n``; default :func:`select_order` on the singular values.
    max_order : int
        Largest order :func:`select_order` may return.
    feedthrough : bool
        Estimate ``D``.  Leave False for closed-loop data whose controller sees ``y_k`` before it
        computes ``u_k`` (``D`` would then absorb the controller's reaction).

    Returns
    -------
    PBSIDResult

    Raises
    ------
    ValueError
        Mismatched lengths, ``f > p``, an order above ``f l``, or too few samples for the VARX
        regression (fewer than 4 equations per unknown).
    """
    uu, yy = as_columns(u, "u"), as_columns(y, "y")
    if uu.shape[0] != yy.shape[0]:
        raise ValueError(f"u and y must have the same length, got {uu.shape[0]} and {yy.shape[0]}")
    future = past if future is None else int(future)
    if not (1 <= future <= past):
        raise ValueError(f"windows must satisfy 1 <= f <= p, got p={past}, f={future}")
    n_samples, r = uu.shape
    l = yy.shape[1]
    m = r + l
    unknowns = past * m + (r if feedthrough else 0)
    if n_samples - past < 4 * unknowns:
        raise ValueError(f"{n_samples} samples are too few for p={past}: the VARX regression has "
                         f"{unknowns} unknowns and needs >= {4 * unknowns + past} samples")
    z_past = _stack_past(np.hstack([uu, yy]), past)
    y_now, u_now = yy[past:].T, uu[past:].T
    regressor = np.vstack([z_past, u_now]) if feedthrough else z_past
    coef = _lstsq(regressor.T, y_now.T).T  # eq. I4
    varx = coef[:, :past * m]

    gamma_k = np.zeros((future * l, past * m))  # eq. I5
    for i in range(future):
        gamma_k[i * l:(i + 1) * l, i * m:] = varx[:, :(past - i) * m]
    sv, vt = _row_svd(gamma_k @ z_past)  # eq. I6
    suggested = select_order(sv, max_order)
    n = suggested if order is None else int(order)
    if not (1 <= n <= future * l):
        raise ValueError(f"order must be in 1..f*l = {future * l}, got {n}")
    x = np.sqrt(sv[:n])[:, None] * vt[:n]

    if feedthrough:  # eq. I7
        cd = _lstsq(np.vstack([x, u_now]).T, y_now.T).T
        c, d = cd[:, :n], cd[:, n:]
    else:
        c, d = _lstsq(x.T, y_now.T).T, np.zeros((l, r))
    innov = y_now - c @ x - d @ u_now
    reg = np.vstack([x[:, :-1], u_now[:, :-1], innov[:, :-1]])
    abk = _lstsq(reg.T, x[:, 1:].T).T
    model = DiscreteModel(a=abk[:, :n], b=abk[:, n:n + r], c=c, d=d, k=abk[:, n + r:], dt_s=float(dt_s))
    return PBSIDResult(model=model, singular_values=sv, order=n, suggested_order=suggested,
                       past=int(past), future=future, varx=varx, n_samples=n_samples)
