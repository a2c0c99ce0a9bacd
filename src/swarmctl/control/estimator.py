"""Vertical state estimator: ``x = [v_z, a_z]`` from sampled ``v_z``.

PX4's LOCAL_POSITION_NED carries ``v_z`` but no acceleration, so ``a_z`` is the output of a
filtered derivative ``s / (tau s + 1)`` with ``tau = 1 / (2 pi f_c)``, discretized with backward
Euler.  Units: ``v_z`` [m/s], ``a_z`` [m/s^2], NED (positive down).

The same estimator runs on the leader (which broadcasts the vector) and on the followers (which
compare against it), so the DMRAC error is computed on identically processed signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["VerticalStateEstimator"]


@dataclass
class VerticalStateEstimator:
    """Filtered-derivative estimator of ``[v_z, a_z]``.

    Parameters
    ----------
    cutoff_hz : float
        Derivative filter cutoff ``f_c`` [Hz]; ``tau = 1/(2 pi f_c)``.
    vz_cutoff_hz : float or None
        Optional first-order low-pass cutoff on the reported ``v_z`` [Hz]; None passes ``v_z``
        through unfiltered (default: PX4's estimate is already filtered).

    Attributes
    ----------
    vz_mps, az_mps2 : float
        Current estimates (NED).
    rejected_count : int
        Number of non-finite samples ignored.
    """

    cutoff_hz: float = 5.0
    vz_cutoff_hz: float | None = None
    vz_mps: float = 0.0
    az_mps2: float = 0.0
    rejected_count: int = 0
    _prev_vz: float = math.nan

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz must be finite and > 0, got {self.cutoff_hz!r}")
        if self.vz_cutoff_hz is not None and not self.vz_cutoff_hz > 0.0:
            raise ValueError(f"vz_cutoff_hz must be > 0, got {self.vz_cutoff_hz!r}")

    @property
    def tau_s(self) -> float:
        """Derivative filter time constant [s]."""
        return 1.0 / (2.0 * math.pi * self.cutoff_hz)

    @property
    def state(self) -> np.ndarray:
        """``[v_z, a_z]`` as ``ndarray`` of shape (2,) [m/s, m/s^2]."""
        return np.array([self.vz_mps, self.az_mps2])

    def reset(self, vz_mps: float = 0.0, az_mps2: float = 0.0) -> None:
        """Restart from a known state (e.g. hover: both zero)."""
        self.vz_mps = float(vz_mps)
        self.az_mps2 = float(az_mps2)
        self._prev_vz = float(vz_mps)

    def update(self, vz_mps: float, dt_s: float) -> np.ndarray:
        """Feed one ``v_z`` sample taken ``dt_s`` after the previous one.

        Parameters
        ----------
        vz_mps : float
            Measured vertical velocity [m/s], NED.
        dt_s : float
            Time since the previous sample [s], > 0.

        Returns
        -------
        ndarray, shape (2,)
            ``[v_z, a_z]``.  Non-finite input (or ``dt_s <= 0``) is ignored and counted; the
            previous estimate is returned.
        """
        self.feed(vz_mps, dt_s)
        return self.state

    def feed(self, vz_mps: float, dt_s: float) -> None:
        """:meth:`update` without building the returned array (the agent core reads ``vz_mps`` and
        ``az_mps2``)."""
        if not (math.isfinite(vz_mps) and math.isfinite(dt_s) and dt_s > 0.0):
            self.rejected_count += 1
            return
        if self.vz_cutoff_hz is not None and not math.isnan(self._prev_vz):
            tau_v = 1.0 / (2.0 * math.pi * self.vz_cutoff_hz)
            vz = (tau_v * self.vz_mps + dt_s * vz_mps) / (tau_v + dt_s)
        else:
            vz = float(vz_mps)
        if math.isnan(self._prev_vz):
            self._prev_vz = vz
        tau = self.tau_s
        self.az_mps2 = (tau * self.az_mps2 + (vz - self._prev_vz)) / (tau + dt_s)
        self._prev_vz = vz
        self.vz_mps = vz
