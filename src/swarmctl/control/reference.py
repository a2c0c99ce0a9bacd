"""Reference signals ``r(t)`` for vertical-velocity experiments.

Each signal is a small frozen object with ``value(t_s) -> float``; the value is 0 before
``t = 0`` and from ``duration_s`` on (so a finished profile commands hover).  Units of the value
are those of the reference, normally ``v_z`` [m/s] NED (positive down); the identification
excitations (:class:`PRBS`, :class:`Multisine`, designed by :mod:`swarmctl.ident.excitation`)
are forces ``dF_z`` [N].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PRBS", "Constant", "Multisine", "Repeated", "SquareWave", "Steps"]


def _inside(t_s: float, duration_s: float) -> bool:
    return math.isfinite(t_s) and 0.0 <= t_s < duration_s


@dataclass(frozen=True)
class Constant:
    """Constant reference.

    Attributes
    ----------
    level : float
        Value while active.
    duration_s : float
        Active time [s].
    """

    level: float = 0.0
    duration_s: float = math.inf

    def value(self, t_s: float) -> float:
        """Reference at time ``t_s`` [s]."""
        return float(self.level) if _inside(t_s, self.duration_s) else 0.0


@dataclass(frozen=True)
class SquareWave:
    """Square wave ``offset + amplitude * sign`` starting high at ``t = 0``.

    Attributes
    ----------
    amplitude_mps : float
        Half peak-to-peak amplitude [m/s].
    period_s : float
        Period [s], > 0.
    duration_s : float
        Active time [s]; the value is 0 afterwards.
    offset : float
        Constant added while active [m/s].
    """

    amplitude_mps: float
    period_s: float
    duration_s: float = math.inf
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (self.period_s > 0.0 and math.isfinite(self.period_s)):
            raise ValueError(f"SquareWave.period_s must be finite and > 0, got {self.period_s!r}")

    def value(self, t_s: float) -> float:
        """Reference at time ``t_s`` [s]."""
        if not _inside(t_s, self.duration_s):
            return 0.0
        phase = (t_s % self.period_s) / self.period_s
        sign = 1.0 if phase < 0.5 else -1.0
        return self.offset + self.amplitude_mps * sign


@dataclass(frozen=True)
class Steps:
    """Piecewise-constant reference from ``(t_s, value)`` breakpoints.

    Attributes
    ----------
    points : tuple of (float, float)
        Breakpoints sorted by time; the value is that of the last breakpoint with
        ``t_i <= t`` (0 before the first).
    duration_s : float
        Active time [s].
    """

    points: tuple[tuple[float, float], ...]
    duration_s: float = math.inf

    def __post_init__(self) -> None:
        pts = tuple((float(t), float(v)) for t, v in self.points)
        times = [t for t, _ in pts]
        if times != sorted(times):
            raise ValueError("Steps.points must be sorted by time")
        object.__setattr__(self, "points", pts)

    def value(self, t_s: float) -> float:
        """Reference at time ``t_s`` [s]."""
        if not _inside(t_s, self.duration_s):
            return 0.0
        out = 0.0
        for t_i, v_i in self.points:
            if t_i <= t_s:
                out = v_i
            else:
                break
        return out


@dataclass(frozen=True)
class PRBS:
    """Seeded pseudo-random binary sequence for identification.

    The level switches (or not, with probability 1/2) only at multiples of ``clock_period_s``,
    so the spectrum is essentially flat up to about ``1/(2 clock_period_s)`` Hz (band limit).

    Attributes
    ----------
    amplitude : float
        Level magnitude (value is ``offset +- amplitude``).
    clock_period_s : float
        Minimum time between switches [s].
    duration_s : float
        Active time [s] (finite; determines the sequence length).
    seed : int
        Seed of ``numpy.random.default_rng``: same seed, same sequence.
    offset : float
        Constant added while active.
    """

    amplitude: float
    clock_period_s: float
    duration_s: float
    seed: int = 0
    offset: float = 0.0
    _levels: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.clock_period_s > 0.0 and math.isfinite(self.clock_period_s)):
            raise ValueError(f"PRBS.clock_period_s must be > 0, got {self.clock_period_s!r}")
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"PRBS.duration_s must be finite and > 0, got {self.duration_s!r}")
        n = math.ceil(self.duration_s / self.clock_period_s) + 1
        bits = np.random.default_rng(self.seed).integers(0, 2, size=n)
        levels = np.where(bits > 0, 1.0, -1.0)
        levels.setflags(write=False)
        object.__setattr__(self, "_levels", levels)

    def value(self, t_s: float) -> float:
        """Reference at time ``t_s`` [s]."""
        if not _inside(t_s, self.duration_s):
            return 0.0
        # small epsilon: t = n * clock computed in floating point must land in slot n
        k = min(math.floor(t_s / self.clock_period_s + 1e-9), len(self._levels) - 1)
        return self.offset + self.amplitude * float(self._levels[k])


@dataclass(frozen=True)
class Multisine:
    """Periodic sum of harmonics with Schroeder phases, scaled to a given peak.

    ``value(t) = offset + amplitude * sum_k cos(k w0 t + phi_k) / peak`` with ``w0 = 2 pi / period_s``,
    ``phi_k = -pi k_i (k_i - 1) / K`` (Schroeder's low-crest-factor phases, ``k_i`` the index of
    the ``i``-th harmonic among the ``K``), and ``peak`` the largest ``|sum|`` over a period, so
    ``|value - offset| <= amplitude``.  A whole number of periods gives leakage-free spectra.

    Attributes
    ----------
    amplitude : float
        Peak deviation from ``offset``.
    period_s : float
        Period [s]; the frequency grid is ``k 2 pi / period_s`` rad/s.
    harmonics : tuple of int
        Harmonic numbers ``k`` (>= 1) present.
    duration_s : float
        Active time [s].
    offset : float
        Constant added while active.
    """

    amplitude: float
    period_s: float
    harmonics: tuple[int, ...]
    duration_s: float
    offset: float = 0.0
    _phases: np.ndarray = field(init=False, repr=False, compare=False)
    _peak: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.period_s > 0.0 and math.isfinite(self.period_s)):
            raise ValueError(f"Multisine.period_s must be finite and > 0, got {self.period_s!r}")
        harmonics = tuple(int(k) for k in self.harmonics)
        if not harmonics or min(harmonics) < 1 or len(set(harmonics)) != len(harmonics):
            raise ValueError(f"Multisine.harmonics must be distinct integers >= 1, got {self.harmonics!r}")
        object.__setattr__(self, "harmonics", harmonics)
        count = len(harmonics)
        phases = np.array([-math.pi * i * (i - 1) / count for i in range(1, count + 1)])
        phases.setflags(write=False)
        object.__setattr__(self, "_phases", phases)
        grid = np.linspace(0.0, self.period_s, 40 * max(harmonics) + 1)
        object.__setattr__(self, "_peak", float(np.max(np.abs(self._sum(grid)))))

    def _sum(self, t_s: np.ndarray) -> np.ndarray:
        w0 = 2.0 * math.pi / self.period_s
        k = np.asarray(self.harmonics, dtype=float)
        return np.cos(np.multiply.outer(np.asarray(t_s, dtype=float), k * w0) + self._phases).sum(axis=-1)

    @property
    def frequencies_rps(self) -> np.ndarray:
        """Frequencies present [rad/s], shape (K,)."""
        return 2.0 * math.pi / self.period_s * np.asarray(self.harmonics, dtype=float)

    def value(self, t_s: float) -> float:
        """Excitation at time ``t_s`` [s]."""
        if not _inside(t_s, self.duration_s):
            return 0.0
        return self.offset + self.amplitude * float(self._sum(np.array([t_s]))[0]) / self._peak


@dataclass(frozen=True)
class Repeated:
    """A finite reference repeated every ``period_s`` [s] for ``duration_s`` [s] (an endless flight of
    a PRBS: the endurance experiment repeats the profile until the battery ends it).

    Attributes
    ----------
    inner : object with ``value(t_s) -> float``
        The reference of one repetition, ``t_s`` from its start.
    period_s : float
        Length of one repetition [s].
    duration_s : float
        Active time [s] (``inf``: for ever).
    """

    inner: object
    period_s: float
    duration_s: float = math.inf

    def __post_init__(self) -> None:
        if not (self.period_s > 0.0 and math.isfinite(self.period_s)):
            raise ValueError(f"Repeated.period_s must be finite and > 0, got {self.period_s!r}")

    def value(self, t_s: float) -> float:
        """Reference at time ``t_s`` [s]."""
        if not _inside(t_s, self.duration_s):
            return 0.0
        return self.inner.value(math.fmod(t_s, self.period_s))  # type: ignore[attr-defined]
