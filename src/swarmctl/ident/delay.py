"""Input-output delay: the whole-sample shift under which a low-order model predicts the data best.

The paper estimated its 0.02 s "by visual inspection of the data" and shifted the output back by
it.  Here the shift is scanned (eq. I15 of ``docs/identification.md``): for every candidate
``d = 0..d_max`` samples the input is delayed by ``d`` (``u_k -> u_{k-d}``), a PBSID_opt model of
the chosen order is identified, and the variance of its one-step-ahead prediction error (the
innovation of its Kalman predictor, :func:`swarmctl.ident.statespace.predict`) is computed on the
same record; the smallest wins.  A model of fixed order cannot represent a delay it was not
given, nor anticipate one it was given too much of.  The one-step criterion weighs all
frequencies as the noise does; the simulation VAF, dominated by the low frequencies, barely
moves with a one-sample change (a non-minimum-phase zero imitates it) and is not used.  The
one sample that every sampled loop has (``u_k`` acts from ``t_k`` on, ``y_k`` was measured
before it) is part of the model itself (``D = 0``), not of ``d``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmctl.ident.pbsid import pbsid_opt
from swarmctl.ident.statespace import as_columns, predict

__all__ = ["DelayEstimate", "estimate_delay", "shift"]


@dataclass(frozen=True)
class DelayEstimate:
    """Result of :func:`estimate_delay`.

    Attributes
    ----------
    delay_samples : int
        Chosen shift ``d`` [samples].
    delay_s : float
        ``d dt`` [s].
    candidates : ndarray of int, shape (K,)
        Shifts tried [samples].
    prediction_error : ndarray, shape (K,)
        One-step prediction error variance of each candidate's model [output unit^2].
    method : str
        One-line description (for reports).
    """

    delay_samples: int
    delay_s: float
    candidates: np.ndarray
    prediction_error: np.ndarray
    method: str


def shift(u, y, delay_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Align ``u_{k-d}`` with ``y_k``: drop the last ``d`` inputs and the first ``d`` outputs.

    Returns
    -------
    u_shifted : ndarray, shape (N - d, r)
    y_shifted : ndarray, shape (N - d, l)
    """
    uu, yy = as_columns(u, "u"), as_columns(y, "y")
    d = int(delay_samples)
    if d < 0 or d >= uu.shape[0]:
        raise ValueError(f"delay must be in 0..{uu.shape[0] - 1} samples, got {d}")
    return uu[:uu.shape[0] - d], yy[d:]


def estimate_delay(u, y, dt_s: float, max_delay_s: float = 0.2, order: int = 2,
                   past: int = 30, future: int | None = None) -> DelayEstimate:
    """Scan whole-sample input delays with PBSID_opt models of fixed order (eq. I15).

    Parameters
    ----------
    u : array_like, shape (N,)
        Input (mean removed) [N].
    y : array_like, shape (N,)
        Output (mean removed) [m/s].
    dt_s : float
        Sample period [s].
    max_delay_s : float
        Largest delay tried [s].
    order : int
        Model order used for every candidate.
    past, future : int
        PBSID_opt windows [samples]; the first ``past`` predictions (initial transient) are
        not scored.

    Returns
    -------
    DelayEstimate
    """
    d_max = max(0, int(np.floor(max_delay_s / dt_s + 1e-9)))
    candidates = np.arange(d_max + 1)
    errors = np.empty(candidates.size)
    for i, d in enumerate(candidates):
        us, ys = shift(u, y, int(d))
        fit = pbsid_opt(us, ys, dt_s, past=past, future=future, order=order)
        with np.errstate(over="ignore", invalid="ignore"):
            resid = ys[past:] - predict(fit.model, us, ys)[past:]
            errors[i] = float(np.var(resid))
        if not np.isfinite(errors[i]):
            errors[i] = np.inf
    best = int(candidates[int(np.argmin(errors))])
    return DelayEstimate(
        delay_samples=best, delay_s=best * dt_s, candidates=candidates, prediction_error=errors,
        method=f"smallest one-step prediction error of order-{order} PBSID_opt models, "
                               f"0..{d_max} samples")
