"""Identification records: log samples on a uniform time grid, and their split.

Logs are sampled at the control tick (swarmctl CSV, wall-clock ``t_s`` with jitter) or per uORB
topic (PX4 ULog, each topic at its own rate).  Subspace methods need one uniform sample period,
so every record is resampled (eq. I17 of ``docs/identification.md``):

* the **input** and the **excitation** are commands held until the next one, so they are
  resampled as a zero-order hold: the last value stamped at or before each grid time, with a
  tolerance of half a period for time-stamp jitter (a tick stamped 1 ms after its grid time is
  that grid time's command, not the next one's);
* the **output** is a measurement, linearly interpolated.

Gaps longer than ``max_gap_s`` break a record: only the longest gap-free stretch is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["IdentData", "LogSeries", "longest_segment", "resample", "sample_period_s", "split"]


@dataclass(frozen=True)
class LogSeries:
    """Samples read from a log, on their own (possibly irregular) time stamps.

    Attributes
    ----------
    source : str
        File the samples come from.
    t_s : ndarray, shape (N,)
        Time of each input sample [s], increasing.
    u_n : ndarray, shape (N,)
        Commanded ``dF_z`` [N] (NED, deviation from hover; positive = less thrust).
    t_y_s : ndarray, shape (M,)
        Time of each output sample [s] (same as ``t_s`` for a swarmctl log).
    vz_mps : ndarray, shape (M,)
        Measured ``v_z`` [m/s] (NED, positive down).
    exc_n : ndarray, shape (N,) or None
        Injected excitation [N] on the input time stamps, when the log records it.
    notes : tuple of str
        What the reader did (rows selected, fields used, conversions).
    input_late_max_s : float
        How much later than it began to act an input sample may be stamped [s]: 0 for a log
        that stamps each command when it is issued (swarmctl CSV); one logging interval of the
        thrust topic for a PX4 ULog (the logger writes a topic at most once per interval, with
        the stamp of its latest publication).  The delay scan tries input advances up to this.
    """

    source: str
    t_s: np.ndarray
    u_n: np.ndarray
    t_y_s: np.ndarray
    vz_mps: np.ndarray
    exc_n: np.ndarray | None
    notes: tuple[str, ...] = ()
    input_late_max_s: float = 0.0


@dataclass(frozen=True)
class IdentData:
    """A record on a uniform grid, ready for identification.

    Attributes
    ----------
    source : str
        Where it comes from (file, and which part).
    dt_s : float
        Sample period [s].
    t_s : ndarray, shape (N,)
        ``t0 + k dt`` [s] (same clock as the log).
    u_n : ndarray, shape (N,)
        Input ``dF_z`` [N].
    vz_mps : ndarray, shape (N,)
        Output ``v_z`` [m/s].
    exc_n : ndarray, shape (N,) or None
        Excitation [N].
    notes : tuple of str
        Reader and resampling notes.
    input_late_max_s : float
        As :attr:`LogSeries.input_late_max_s` [s].
    """

    source: str
    dt_s: float
    t_s: np.ndarray
    u_n: np.ndarray
    vz_mps: np.ndarray
    exc_n: np.ndarray | None
    notes: tuple[str, ...] = ()
    input_late_max_s: float = 0.0

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        """``N dt`` [s]."""
        return self.n_samples * self.dt_s


def longest_segment(t_s, max_gap_s: float) -> slice:
    """Index range of the longest run of samples with no step longer than ``max_gap_s`` [s]."""
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return slice(0, 0)
    breaks = np.nonzero(np.diff(t) > max_gap_s)[0] + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [t.size]])
    i = int(np.argmax(t[ends - 1] - t[starts]))
    return slice(int(starts[i]), int(ends[i]))


def sample_period_s(t_s) -> float:
    """Nominal period [s] of time stamps with jitter and dropped samples.

    The mean of the intervals within half a median period of the median: a dropped tick (an
    interval of about two periods) is left out instead of lowering the rate as it does the mean
    rate (a 50 Hz loop on a loaded machine logged 48.9 Hz of mean rate, 49.7 Hz by this); consecutive kept
    intervals telescope, so stamp jitter averages out over the span.
    """
    d = np.diff(np.asarray(t_s, dtype=float))
    if d.size == 0:
        return float("nan")
    p0 = float(np.median(d))
    return float(np.mean(d[np.abs(d - p0) < 0.5 * p0]))


def _hold(t_src: np.ndarray, x: np.ndarray, t: np.ndarray, tol_s: float) -> np.ndarray:
    """Zero-order hold: the last sample stamped at or before ``t + tol_s``."""
    idx = np.searchsorted(t_src, t + tol_s, side="right") - 1
    return x[np.clip(idx, 0, t_src.size - 1)]


def resample(series: LogSeries, rate_hz: float | None = None, max_gap_s: float = 0.5) -> IdentData:
    """Resample a log to a uniform grid (eq. I17).

    Parameters
    ----------
    series : LogSeries
        Samples as read.
    rate_hz : float, optional
        Grid rate [Hz]; default the lower of the input and output sample rates
        (:func:`sample_period_s`), rounded to 0.1 Hz (a ULog logs each topic at its own rate).
    max_gap_s : float
        Longest tolerated step between input samples [s]; the longest gap-free stretch is used.

    Returns
    -------
    IdentData

    Raises
    ------
    ValueError
        Fewer than 2 input samples, or time stamps not increasing.
    """
    t_u = np.asarray(series.t_s, dtype=float)
    if t_u.size < 2:
        raise ValueError(f"{series.source}: fewer than 2 input samples")
    if np.any(np.diff(t_u) <= 0) or np.any(np.diff(series.t_y_s) <= 0):
        raise ValueError(f"{series.source}: time stamps must increase strictly")
    notes = list(series.notes)
    seg = longest_segment(t_u, max_gap_s)
    if seg.stop - seg.start < t_u.size:
        notes.append(f"gaps > {max_gap_s:g} s: kept the longest stretch, samples {seg.start}..{seg.stop - 1} "
                     f"of {t_u.size}")
    t_u = t_u[seg]
    u = np.asarray(series.u_n, dtype=float)[seg]
    exc = None if series.exc_n is None else np.asarray(series.exc_n, dtype=float)[seg]
    if rate_hz is None:
        slowest = max(sample_period_s(t_u), sample_period_s(np.asarray(series.t_y_s, dtype=float)))
        rate_hz = round(1.0 / slowest, 1)
    dt = 1.0 / float(rate_hz)
    t0 = max(t_u[0], float(series.t_y_s[0]))
    t1 = min(t_u[-1], float(series.t_y_s[-1]))
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    if n < 2:
        raise ValueError(f"{series.source}: input and output samples do not overlap in time")
    t = t0 + dt * np.arange(n)
    period = float(np.median(np.diff(t_u)))
    tol = 0.5 * min(dt, period)
    jitter = float(np.std(np.diff(t_u)))
    notes.append(f"resampled to {rate_hz:g} Hz (input held, output interpolated); "
                 f"input period jitter {1e3 * jitter:.1f} ms rms")
    return IdentData(source=series.source, dt_s=dt, t_s=t, u_n=_hold(t_u, u, t, tol),
                     vz_mps=np.interp(t, series.t_y_s, series.vz_mps),
                     exc_n=None if exc is None else _hold(t_u, exc, t, tol), notes=tuple(notes),
                     input_late_max_s=series.input_late_max_s)


def split(data: IdentData, validation_fraction: float) -> tuple[IdentData, IdentData]:
    """First part for estimation, last ``validation_fraction`` held out for validation."""
    if not 0.0 < validation_fraction < 1.0:
        raise ValueError(f"validation fraction must be in (0, 1), got {validation_fraction!r}")
    k = round(data.n_samples * (1.0 - validation_fraction))

    def part(sl: slice, what: str) -> IdentData:
        return replace(data, source=f"{data.source} ({what})", t_s=data.t_s[sl], u_n=data.u_n[sl],
                       vz_mps=data.vz_mps[sl], exc_n=None if data.exc_n is None else data.exc_n[sl])

    pct = round(100 * validation_fraction)
    return (part(slice(0, k), f"first {100 - pct} %"), part(slice(k, None), f"last {pct} %, held out"))
