"""Excitation design for identification flights: PRBS and multisine with a stated band.

The paper excites "the vertical dynamics in the frequency range 0-10 rad/s, the expected
bandwidth of the vertical velocity control" with a PRBS injected on the vertical axis
(:data:`PAPER_BAND_RPS`).  The signals themselves are :class:`swarmctl.control.reference.PRBS`
and :class:`swarmctl.control.reference.Multisine`; this module chooses their parameters.

* PRBS (random ±A levels held for a clock period ``T_c``): power spectrum
  ``A^2 T_c sinc^2(f T_c)``, flat at low frequency and 3 dB down at ``f T_c = 0.443``, so the
  band ``[0, w_b]`` needs ``T_c = 0.443 * 2 pi / w_b`` (eq. I16 of ``docs/identification.md``;
  10 rad/s -> 0.278 s).  RMS = peak = ``A``.
* Multisine: the harmonics of ``2 pi / period_s`` inside ``[w_lo, w_hi]``, Schroeder phases,
  scaled to peak ``A``; its power sits only at those lines (leakage-free over whole periods).

The amplitude is a force deviation ``dF_z`` [N] added to the controller output; it is a
trade between the signal-to-noise ratio and the velocity excursion the flight tolerates
(the closed loop keeps the excursion small at low frequency).
"""

from __future__ import annotations

import math

import numpy as np

from swarmctl.control.reference import PRBS, Multisine

__all__ = [
    "PAPER_BAND_RPS",
    "PRBS_HALF_POWER_PRODUCT",
    "design_multisine",
    "design_prbs",
    "prbs_band_rps",
    "prbs_clock_period_s",
]

#: The paper's excitation band: 0-10 rad/s.
PAPER_BAND_RPS = 10.0
#: ``f T_c`` at which ``sinc^2(f T_c) = 1/2`` (PRBS half-power point).
PRBS_HALF_POWER_PRODUCT = 0.4429


def prbs_clock_period_s(band_rps: float) -> float:
    """Clock period [s] of a PRBS whose spectrum is within 3 dB of flat up to ``band_rps`` (eq. I16)."""
    if not (band_rps > 0 and math.isfinite(band_rps)):
        raise ValueError(f"band must be finite and > 0 rad/s, got {band_rps!r}")
    return PRBS_HALF_POWER_PRODUCT * 2.0 * math.pi / band_rps


def prbs_band_rps(clock_period_s: float) -> float:
    """Upper edge [rad/s] of the 3 dB band of a PRBS with clock period ``clock_period_s`` [s]."""
    if not clock_period_s > 0:
        raise ValueError(f"clock period must be > 0 s, got {clock_period_s!r}")
    return PRBS_HALF_POWER_PRODUCT * 2.0 * math.pi / clock_period_s


def design_prbs(amplitude_n: float, duration_s: float, band_rps: float = PAPER_BAND_RPS,
                seed: int = 0) -> PRBS:
    """PRBS of amplitude ``amplitude_n`` [N] flat (3 dB) over ``[0, band_rps]`` rad/s.

    Parameters
    ----------
    amplitude_n : float
        Level ``A`` [N] (values ``±A``), > 0.
    duration_s : float
        Length [s].
    band_rps : float
        Upper band edge [rad/s] (paper: 10).
    seed : int
        Sequence seed.

    Returns
    -------
    PRBS
    """
    if not amplitude_n > 0:
        raise ValueError(f"amplitude must be > 0 N, got {amplitude_n!r}")
    return PRBS(amplitude=float(amplitude_n), clock_period_s=prbs_clock_period_s(band_rps),
                duration_s=float(duration_s), seed=int(seed))


def design_multisine(amplitude_n: float, duration_s: float, band_rps: tuple[float, float] = (0.3, PAPER_BAND_RPS),
                     period_s: float = 20.0) -> Multisine:
    """Multisine of peak ``amplitude_n`` [N] on the harmonics of ``2 pi / period_s`` inside the band.

    Parameters
    ----------
    amplitude_n : float
        Peak [N], > 0.
    duration_s : float
        Length [s]; a multiple of ``period_s`` gives leakage-free spectra.
    band_rps : (float, float)
        Lowest and highest frequency [rad/s]; the lowest must be >= ``2 pi / period_s``.
    period_s : float
        Period [s] (frequency resolution ``2 pi / period_s``).

    Returns
    -------
    Multisine
    """
    w_lo, w_hi = (float(v) for v in band_rps)
    w0 = 2.0 * math.pi / period_s
    if not (amplitude_n > 0 and 0 < w_lo <= w_hi):
        raise ValueError(f"need amplitude > 0 and 0 < w_lo <= w_hi, got {amplitude_n!r}, {band_rps!r}")
    harmonics = tuple(int(k) for k in np.arange(max(1, math.ceil(w_lo / w0 - 1e-9)),
                                               math.floor(w_hi / w0 + 1e-9) + 1))
    if not harmonics:
        raise ValueError(f"no harmonic of {w0:.3g} rad/s inside {band_rps} rad/s: lengthen period_s")
    return Multisine(amplitude=float(amplitude_n), period_s=float(period_s), harmonics=harmonics,
                     duration_s=float(duration_s))
