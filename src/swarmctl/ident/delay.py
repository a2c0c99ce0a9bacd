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

A log may also stamp its input *after* the input began to act: PX4's logger writes a topic at
most once per logging interval, with the stamp of its latest publication, so a thrust value that
took effect during an interval is stamped at its end (``docs/identification.md``, Sec. "Two
real SITL excitation flights").  A causal model cannot represent that; given it, PBSID_opt trades
the misalignment for a lower gain and a faster pole.  The scan therefore also tries *advances*
``d = -1..-a_max`` (``u_k -> u_{k+|d|}``) when the caller says the input may be stamped late
(``max_advance_s > 0``); the model of an advanced input has no delay of its own, and the advance
is reported as an offset of the log's time stamps, not as a property of the plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmctl.ident.pbsid import pbsid_opt
from swarmctl.ident.statespace import as_columns, predict

__all__ = ["DelayEstimate", "estimate_delay", "scan_candidates", "shift"]


@dataclass(frozen=True)
class DelayEstimate:
    """Result of :func:`estimate_delay`.

    Attributes
    ----------
    delay_samples : int
        Chosen shift ``d`` [samples]; negative: the input advanced by ``-d`` samples.
    delay_s : float
        ``d dt`` [s] (negative for an advance).
    candidates : ndarray of int, shape (K,)
        Shifts tried [samples], increasing (advances first).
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

    A negative ``d`` advances the input (``u_{k+|d|}`` with ``y_k``): the first ``|d|`` inputs
    and the last ``|d|`` outputs are dropped.

    Parameters
    ----------
    u : array_like, shape (N,) or (N, r)
        Input.
    y : array_like, shape (N,) or (N, l)
        Output.
    delay_samples : int
        Shift ``d`` [samples], ``-N < d < N``.

    Returns
    -------
    u_shifted : ndarray, shape (N - |d|, r)
    y_shifted : ndarray, shape (N - |d|, l)

    Raises
    ------
    ValueError
        ``|d|`` not smaller than the record.
    """
    uu, yy = as_columns(u, "u"), as_columns(y, "y")
    d = int(delay_samples)
    if abs(d) >= uu.shape[0]:
        raise ValueError(f"shift must be in {1 - uu.shape[0]}..{uu.shape[0] - 1} samples, got {d}")
    if d >= 0:
        return uu[:uu.shape[0] - d], yy[d:]
    return uu[-d:], yy[:yy.shape[0] + d]


def scan_candidates(dt_s: float, max_delay_s: float, max_advance_s: float = 0.0) -> np.ndarray:
    """Whole-sample shifts a scan tries: ``-a_max..d_max`` [samples], increasing.

    Parameters
    ----------
    dt_s : float
        Sample period [s].
    max_delay_s : float
        Largest delay [s] (rounded down to whole samples).
    max_advance_s : float
        Largest advance [s], for a log that may stamp its input up to this late (rounded *up*:
        an input stamped up to 0.02 s late at 50 Hz needs one sample of advance).

    Returns
    -------
    ndarray of int
    """
    d_max = max(0, int(np.floor(max_delay_s / dt_s + 1e-9)))
    a_max = max(0, int(np.ceil(max_advance_s / dt_s - 1e-9)))
    return np.arange(-a_max, d_max + 1)


def estimate_delay(u, y, dt_s: float, max_delay_s: float = 0.2, order: int = 2,
                   past: int = 30, future: int | None = None, max_advance_s: float = 0.0) -> DelayEstimate:
    """Scan whole-sample input delays (and advances) with PBSID_opt models of fixed order (eq. I15).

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
    max_advance_s : float
        Largest input advance tried [s] (:func:`scan_candidates`); 0 (default): delays only,
        for a log that stamps each input when it was issued.

    Returns
    -------
    DelayEstimate
    """
    candidates = scan_candidates(dt_s, max_delay_s, max_advance_s)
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
               f"{int(candidates[0])}..{int(candidates[-1])} samples"
               + (" (negative: input advanced)" if candidates[0] < 0 else ""))
