"""Validation of an identified model: variance accounted for (VAF) of its simulated output.

``VAF = 100 (1 - var(y - ŷ) / var(y))`` % (eq. I14 of ``docs/identification.md``), clipped at 0,
with ``ŷ`` the model's *simulated* response to the measured input (no output feedback: ``K``
unused) from the least-squares initial state.  The paper reports 96 % on a separate flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmctl.ident.statespace import DiscreteModel, as_columns, initial_state, simulate

__all__ = ["Validation", "vaf", "validate"]


def vaf(y, y_hat) -> float:
    """Variance accounted for [%] of ``y_hat`` on ``y`` (eq. I14), single output.

    Parameters
    ----------
    y, y_hat : array_like, shape (N,) or (N, 1)
        Measured and modelled output.

    Returns
    -------
    float
        In [0, 100]; 0 also when ``y`` has no variance.
    """
    yy, yh = np.ravel(np.asarray(y, dtype=float)), np.ravel(np.asarray(y_hat, dtype=float))
    if yy.shape != yh.shape:
        raise ValueError(f"y and y_hat differ in shape: {yy.shape} vs {yh.shape}")
    var_y = float(np.var(yy))
    if var_y <= 0.0:
        return 0.0
    return float(max(0.0, 100.0 * (1.0 - np.var(yy - yh) / var_y)))


@dataclass(frozen=True)
class Validation:
    """Simulation of a model against a record.

    Attributes
    ----------
    vaf_pct : float
        VAF [%] (eq. I14).
    y_sim : ndarray, shape (N,)
        Simulated output (same units as ``y``).
    x0 : ndarray, shape (n,)
        Least-squares initial state.
    """

    vaf_pct: float
    y_sim: np.ndarray
    x0: np.ndarray


def validate(model: DiscreteModel, u, y) -> Validation:
    """Simulate ``model`` on ``u`` from the best initial state and score it on ``y``.

    Parameters
    ----------
    model : DiscreteModel
        Single-output model.
    u : array_like, shape (N,) or (N, r)
        Input, already shifted by the model's input delay.
    y : array_like, shape (N,)
        Measured output.

    Returns
    -------
    Validation
        A model whose simulation diverges (unstable) scores 0, with ``y_sim`` all NaN.
    """
    yy = as_columns(y, "y")
    diverged = Validation(vaf_pct=0.0, y_sim=np.full(yy.shape[0], np.nan), x0=np.zeros(model.order))
    try:
        x0 = initial_state(model, u, yy)
    except ValueError:
        return diverged
    with np.errstate(over="ignore", invalid="ignore"):
        y_sim = simulate(model, u, x0)[:, 0]
        score = vaf(yy[:, 0], y_sim) if np.all(np.isfinite(y_sim)) else math.nan
    if not math.isfinite(score):
        return diverged
    return Validation(vaf_pct=score, y_sim=y_sim, x0=x0)
