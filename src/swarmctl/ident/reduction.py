"""Order reduction of an identified continuous model: balanced residualization.

``balred`` in python-control needs slycot; this is the square-root balanced realization
[Moore1981]_ followed by singular-perturbation residualization [LiuAnderson1989]_, which keeps the
DC gain exactly (eq. I12 of ``docs/identification.md``).  With the controllability and
observability Gramians ``P``, ``Q`` (``A P + P A^T + B B^T = 0``, ``A^T Q + Q A + C^T C = 0``),
Cholesky factors ``P = L_p L_p^T``, ``Q = L_q L_q^T`` and ``L_q^T L_p = U Σ V^T``, the balancing
transformation ``T = L_p V Σ^{-1/2}``, ``T^{-1} = Σ^{-1/2} U^T L_q^T`` makes both Gramians equal to
``Σ`` (the Hankel singular values).  Partitioning the balanced model after ``k`` states::

    A_r = A11 - A12 A22^{-1} A21     B_r = B1 - A12 A22^{-1} B2
    C_r = C1 - C2 A22^{-1} A21       D_r = D - C2 A22^{-1} B2

(the fast, weakly coupled states are set to their steady state).  The result is proper, not
strictly proper, when ``D_r != 0``.  Defined for stable models only.

References
----------
.. [Moore1981] B. Moore, "Principal component analysis in linear systems: controllability,
   observability, and model reduction", IEEE TAC 26(1), 17-32, 1981.
.. [LiuAnderson1989] Y. Liu, B. D. O. Anderson, "Singular perturbation approximation of balanced
   systems", Int. J. Control 50(4), 1379-1405, 1989.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

from swarmctl.ident.conversion import ContinuousModel

__all__ = ["balanced_residualization", "hankel_singular_values"]


def _check_stable(model: ContinuousModel) -> None:
    if np.any(model.poles().real >= 0.0):
        raise ValueError(f"balanced reduction needs a stable model, poles {np.round(model.poles(), 4)}")


def _gramian_factors(model: ContinuousModel) -> tuple[np.ndarray, np.ndarray]:
    _check_stable(model)
    p = linalg.solve_continuous_lyapunov(model.a, -model.b @ model.b.T)
    q = linalg.solve_continuous_lyapunov(model.a.T, -model.c.T @ model.c)

    def factor(m: np.ndarray) -> np.ndarray:
        w, v = np.linalg.eigh((m + m.T) / 2.0)  # robust square root of a PSD matrix
        return v * np.sqrt(np.clip(w, 0.0, None))

    return factor(p), factor(q)


def hankel_singular_values(model: ContinuousModel) -> np.ndarray:
    """Hankel singular values of a stable model, descending, shape (n,)."""
    lp, lq = _gramian_factors(model)
    return np.linalg.svd(lq.T @ lp, compute_uv=False)


def balanced_residualization(model: ContinuousModel, order: int) -> ContinuousModel:
    """Reduce a stable model to ``order`` states, keeping its DC gain (eq. I12).

    Parameters
    ----------
    model : ContinuousModel
        Stable model; its delay is kept.
    order : int
        States to keep, ``1 <= order <= n``.

    Returns
    -------
    ContinuousModel
        ``method`` records the reduction and the largest discarded Hankel singular value.

    Raises
    ------
    ValueError
        Unstable model, order out of range, or a non-minimal part that cannot be balanced.
    """
    n = model.order
    if not 1 <= order <= n:
        raise ValueError(f"reduced order must be in 1..{n}, got {order}")
    _check_stable(model)
    if order == n:
        return model
    lp, lq = _gramian_factors(model)
    u, hsv, vt = np.linalg.svd(lq.T @ lp)
    if hsv[order - 1] <= 1e-12 * hsv[0]:
        raise ValueError(f"only {int(np.count_nonzero(hsv > 1e-12 * hsv[0]))} states are controllable "
                         f"and observable; cannot keep {order}")
    keep = np.count_nonzero(hsv > 1e-12 * hsv[0])  # balance the minimal part only
    s_inv_half = 1.0 / np.sqrt(hsv[:keep])
    t = lp @ vt.T[:, :keep] * s_inv_half
    t_inv = (s_inv_half[:, None] * u[:, :keep].T) @ lq.T
    a, b, c = t_inv @ model.a @ t, t_inv @ model.b, model.c @ t
    k = order
    a11, a12, a21, a22 = a[:k, :k], a[:k, k:], a[k:, :k], a[k:, k:]
    if keep == k:  # the discarded states are exactly uncontrollable or unobservable
        sol_a, sol_b = np.zeros((0, k)), np.zeros((0, b.shape[1]))
    else:
        sol_a = np.linalg.solve(a22, a21)
        sol_b = np.linalg.solve(a22, b[k:])
    reduced = ContinuousModel(
        a=a11 - a12 @ sol_a, b=b[:k] - a12 @ sol_b, c=c[:, :k] - c[:, k:] @ sol_a,
        d=model.d - c[:, k:] @ sol_b, delay_s=model.delay_s,
        method=f"{model.method}; balanced residualization {n} -> {k} states "
               f"(Hankel singular values kept {np.round(hsv[:k], 6).tolist()}, "
               f"discarded {np.round(hsv[k:], 6).tolist()})")
    return reduced
