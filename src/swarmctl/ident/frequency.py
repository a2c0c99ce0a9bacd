"""Non-parametric frequency response from closed-loop data, the excitation as instrument.

In closed loop the input ``u`` is correlated with the output noise, so the open-loop estimate
``S_uy / S_uu`` converges to a mix of the plant and the inverse controller.  The injected
excitation ``r`` is uncorrelated with the noise; with ``u = S_i r + (noise terms)`` and
``y = G S_i r + (noise terms)`` the ratio of cross spectra (eq. I13 of
``docs/identification.md``, the indirect / instrumental-variable estimate [Ljung1999]_ Sec. 13.5)::

    G(j w) = S_ry(w) / S_ru(w)

is consistent.  Spectra are Welch averages (Hann window, 50 % overlap, ``scipy.signal.csd``).  The
coherence ``|S_ry|^2 / (S_rr S_yy)`` tells where the estimate can be trusted: where the
excitation has power and the noise is small (near 1).  Without an excitation record the
open-loop ``S_uy / S_uu`` is returned and labelled as such.

References
----------
.. [Ljung1999] L. Ljung, *System Identification: Theory for the User*, 2nd ed., Prentice Hall,
   1999.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

__all__ = ["FrequencyResponseEstimate", "frequency_response_estimate"]


@dataclass(frozen=True)
class FrequencyResponseEstimate:
    """Non-parametric estimate of ``G(j w)``.

    Attributes
    ----------
    w_rps : ndarray, shape (K,)
        Frequencies [rad/s] (0 excluded).
    g : ndarray of complex, shape (K,)
        Estimate [output unit per input unit], delay included.
    coherence : ndarray, shape (K,)
        Squared coherence of the instrument and the output (of ``u`` and ``y`` without one) [-].
    instrument : str
        ``"excitation"`` (``S_ry / S_ru``) or ``"none"`` (``S_uy / S_uu``, biased in closed loop).
    segment_samples : int
        Welch segment length [samples]; resolution ``2 pi / (segment_samples dt)`` rad/s.
    """

    w_rps: np.ndarray
    g: np.ndarray
    coherence: np.ndarray
    instrument: str
    segment_samples: int


def frequency_response_estimate(u, y, dt_s: float, excitation=None,
                                segment_s: float = 20.0) -> FrequencyResponseEstimate:
    """Welch estimate of ``G = S_ry / S_ru`` (eq. I13), or ``S_uy / S_uu`` without ``excitation``.

    Parameters
    ----------
    u : array_like, shape (N,)
        Plant input (``dF_z`` [N]).
    y : array_like, shape (N,)
        Plant output (``v_z`` [m/s]).
    dt_s : float
        Sample period [s].
    excitation : array_like, shape (N,), optional
        Injected excitation ``r`` [N], uncorrelated with the noise.
    segment_s : float
        Welch segment length [s] (shortened to a quarter of the record if longer).

    Returns
    -------
    FrequencyResponseEstimate
    """
    uu = np.asarray(u, dtype=float)
    yy = np.asarray(y, dtype=float)
    n = min(len(uu), len(yy))
    seg = int(min(round(segment_s / dt_s), n // 4))
    if seg < 16:
        raise ValueError(f"{n} samples are too few for a spectral estimate")
    fs = 1.0 / dt_s
    kw = {"fs": fs, "window": "hann", "nperseg": seg, "noverlap": seg // 2, "detrend": "constant"}
    if excitation is not None:
        rr = np.asarray(excitation, dtype=float)[:n]
        f, s_ry = signal.csd(rr, yy[:n], **kw)
        _, s_ru = signal.csd(rr, uu[:n], **kw)
        _, s_rr = signal.welch(rr, **kw)
        _, s_yy = signal.welch(yy[:n], **kw)
        with np.errstate(divide="ignore", invalid="ignore"):  # nulls of a PRBS spectrum
            g = s_ry / s_ru
            coh = np.abs(s_ry) ** 2 / (s_rr * s_yy)
        instrument = "excitation"
    else:
        f, s_uy = signal.csd(uu[:n], yy[:n], **kw)
        _, s_uu = signal.welch(uu[:n], **kw)
        _, s_yy = signal.welch(yy[:n], **kw)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = s_uy / s_uu
            coh = np.abs(s_uy) ** 2 / (s_uu * s_yy)
        instrument = "none"
    keep = (f > 0) & np.isfinite(g) & np.isfinite(coh)
    return FrequencyResponseEstimate(w_rps=2.0 * np.pi * f[keep], g=g[keep],
                                     coherence=np.clip(np.real(coh[keep]), 0.0, 1.0),
                                     instrument=instrument, segment_samples=seg)
