"""Vertical state from motion capture: NED z and a v_z estimate from successive positions (pure).

v_z is the finite difference of z over Motive's frame timestamps (exact frame spacing, no
network jitter), smoothed by a first-order low-pass of cut-off ``cutoff_hz``. The filter is
discretized exactly for each step, so an irregular frame spacing (a dropped frame) is
handled. A gap longer than ``max_gap_s`` (a dropout) or a timestamp going backwards (Motive
restarted) restarts the estimate: v_z is nan until the next sample after the gap, then the
raw difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VerticalSample:
    """Latest mocap vertical state of one rigid body (PX4 local NED).

    Attributes
    ----------
    z_m : float
        Down position [m] (negative above the Motive ground plane).
    vz_mps : float
        Down velocity estimate [m/s] (nan until two samples in a row).
    stamp_s : float
        Motive timestamp of the sample [s].
    received_s : float
        Receive time on the client's clock (monotonic) [s].
    samples : int
        Valid samples used since the start.
    """

    z_m: float = math.nan
    vz_mps: float = math.nan
    stamp_s: float = math.nan
    received_s: float = 0.0
    samples: int = 0


class VerticalVelocityEstimator:
    """Filtered finite-difference v_z from mocap z samples.

    Parameters
    ----------
    cutoff_hz : float
        Low-pass cut-off [Hz] (> 0).
    max_gap_s : float
        A gap between samples longer than this restarts the estimate [s].
    """

    def __init__(self, cutoff_hz: float = 10.0, max_gap_s: float = 0.1) -> None:
        if not cutoff_hz > 0:
            raise ValueError(f"cutoff_hz must be > 0, got {cutoff_hz}")
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.max_gap_s = max_gap_s
        self.sample = VerticalSample()
        self.restarts = 0

    def update(self, stamp_s: float, z_m: float, received_s: float) -> VerticalSample:
        """Add one valid sample; returns (and keeps in ``sample``) the new state.

        Parameters
        ----------
        stamp_s : float
            Motive timestamp of the frame [s] (monotonic within one stream).
        z_m : float
            NED down position [m]; a non-finite value is ignored.
        received_s : float
            Receive time [s] (kept, not used for the difference).
        """
        prev = self.sample
        if not (math.isfinite(z_m) and math.isfinite(stamp_s)):
            return prev
        vz = math.nan
        if prev.samples:
            dt = stamp_s - prev.stamp_s
            if dt <= 0.0 and dt > -self.max_gap_s:  # duplicate / reordered stamp: keep the estimate
                return prev
            if 0.0 < dt <= self.max_gap_s:
                raw = (z_m - prev.z_m) / dt
                if math.isfinite(prev.vz_mps):
                    alpha = 1.0 - math.exp(-dt / self.tau_s)
                    vz = prev.vz_mps + alpha * (raw - prev.vz_mps)
                else:
                    vz = raw
            else:
                self.restarts += 1
        self.sample = VerticalSample(float(z_m), vz, float(stamp_s), float(received_s), prev.samples + 1)
        return self.sample
