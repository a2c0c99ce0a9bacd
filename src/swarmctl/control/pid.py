"""Discrete PID controller and the leader's altitude / vertical-velocity cascade.

The continuous controller is the paper's inner-loop law (eq. ``eq:PID``, eq. 27)::

    R_i(s) = kp + ki / s + kd s / (tau_f s + 1)

discretized with backward Euler on the integral and on the filtered derivative (both are
unconditionally stable for any ``dt_s``, which matters at 50 Hz where ``dt_s ~ tau_f``).

Frames and units: NED, so ``v_z`` is positive DOWN and the controller output is the vertical
force deviation ``dF_z`` [N] from nominal hover (``F_z = -thrust``; a positive ``dF_z`` pushes
the drone down).  The identified plant ``G_vz`` has a positive gain from ``F_z`` to ``v_z``, so
the PID acts on the error ``vz_ref - vz`` with positive gains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["PID", "AltitudeCascade", "PIDGains", "PIDState"]

_ANTI_WINDUP = ("none", "clamp", "back_calculation")


@dataclass(frozen=True)
class PIDGains:
    """Gains of ``R(s) = kp + ki/s + kd s/(tau_f s + 1)``.

    Attributes
    ----------
    kp : float
        Proportional gain [N/(m/s)].
    ki : float
        Integral gain [N/m] (i.e. [N/(m/s)] per second).
    kd : float
        Derivative gain [N s^2/m] = [N/(m/s^2)].
    tau_f_s : float
        Time constant of the first-order derivative filter [s]; 0 means unfiltered.
    """

    kp: float
    ki: float
    kd: float
    tau_f_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_f_s"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"PIDGains.{name} must be finite, got {value!r}")
        if self.tau_f_s < 0.0:
            raise ValueError(f"PIDGains.tau_f_s must be >= 0, got {self.tau_f_s!r}")


@dataclass
class PIDState:
    """Mutable state of a :class:`PID` (plain data, inspectable and copyable).

    Attributes
    ----------
    integral : float
        Integral term value ``ki * int(e) dt`` [N] (already multiplied by ``ki``).
    derivative : float
        Filtered derivative term value [N] (already multiplied by ``kd``).
    prev_signal : float
        Last signal fed to the derivative (error, or ``-measurement`` with derivative on
        measurement); ``nan`` means "no previous sample" (no derivative kick on the next step).
    last_output : float
        Last (saturated) output [N].
    rejected_count : int
        Number of :meth:`PID.step` calls rejected because of non-finite input.
    """

    integral: float = 0.0
    derivative: float = 0.0
    prev_signal: float = math.nan
    last_output: float = 0.0
    rejected_count: int = 0


@dataclass
class PID:
    """Discrete PID with filtered derivative, anti-windup and output limits.

    Parameters
    ----------
    gains : PIDGains
        Controller gains.
    u_min, u_max : float
        Output limits [N]; ``-inf``/``inf`` for none.
    derivative_on_measurement : bool
        If True the derivative acts on ``-measurement`` instead of the error (no derivative kick
        on reference steps; same loop transfer function).
    anti_windup : {'clamp', 'back_calculation', 'none'}
        ``'clamp'`` (conditional integration): the integrator is frozen when the output is
        saturated and the error would push it further into saturation.  ``'back_calculation'``:
        the integrator is driven by ``k_aw (u_sat - u_unsat)`` in addition to ``ki e``.
    k_aw_per_s : float or None
        Back-calculation gain [1/s]; default ``ki / kp`` (tracking time = integral time).

    Attributes
    ----------
    state : PIDState
        Integrator, filtered derivative, previous signal and output (plain data; ``reset`` sets it).

    Notes
    -----
    One step with error ``e_k`` and sample time ``h`` (backward Euler)::

        I_k = I_{k-1} + ki h e_k
        D_k = (tau_f D_{k-1} + kd (s_k - s_{k-1})) / (tau_f + h)
        u_k = sat(kp e_k + I_k + D_k)
    """

    gains: PIDGains
    u_min: float = -math.inf
    u_max: float = math.inf
    derivative_on_measurement: bool = False
    anti_windup: str = "clamp"
    k_aw_per_s: float | None = None
    state: PIDState = field(default_factory=PIDState)

    def __post_init__(self) -> None:
        if self.anti_windup not in _ANTI_WINDUP:
            raise ValueError(f"anti_windup must be one of {_ANTI_WINDUP}, got {self.anti_windup!r}")
        if not self.u_min < self.u_max:
            raise ValueError(f"need u_min < u_max, got {self.u_min!r} >= {self.u_max!r}")
        if self.k_aw_per_s is None:
            g = self.gains
            self.k_aw_per_s = g.ki / g.kp if g.kp > 0.0 else 1.0

    @property
    def rejected_count(self) -> int:
        """Number of steps rejected for non-finite input."""
        return self.state.rejected_count

    def _signal(self, error: float, measurement: float) -> float:
        return -measurement if self.derivative_on_measurement else error

    def step(self, reference: float, measurement: float, dt_s: float) -> float:
        """Advance one sample and return the saturated output.

        Parameters
        ----------
        reference : float
            Reference, e.g. ``vz_ref`` [m/s] (NED, positive down).
        measurement : float
            Measured value, e.g. ``v_z`` [m/s].
        dt_s : float
            Sample time [s], > 0.

        Returns
        -------
        float
            Controller output [N].  Non-finite input (or ``dt_s <= 0``) is rejected: the last
            output is returned unchanged and :attr:`rejected_count` is incremented.
        """
        st = self.state
        if not (math.isfinite(reference) and math.isfinite(measurement)
                and math.isfinite(dt_s) and dt_s > 0.0):
            st.rejected_count += 1
            return st.last_output
        g = self.gains
        e = reference - measurement
        sig = self._signal(e, measurement)
        if math.isnan(st.prev_signal):
            st.prev_signal = sig
        derivative = (g.tau_f_s * st.derivative + g.kd * (sig - st.prev_signal)) / (g.tau_f_s + dt_s)
        proportional = g.kp * e
        integral = st.integral + g.ki * dt_s * e
        u_unsat = proportional + integral + derivative
        u = min(max(u_unsat, self.u_min), self.u_max)
        if self.anti_windup == "clamp":
            pushing_up = u_unsat > self.u_max and e * g.ki > 0.0
            pushing_down = u_unsat < self.u_min and e * g.ki < 0.0
            if pushing_up or pushing_down:
                integral = st.integral
                u = min(max(proportional + integral + derivative, self.u_min), self.u_max)
        elif self.anti_windup == "back_calculation":
            assert self.k_aw_per_s is not None  # set by __post_init__
            integral += self.k_aw_per_s * dt_s * (u - u_unsat)
        st.integral = integral
        st.derivative = derivative
        st.prev_signal = sig
        st.last_output = u
        return u

    def reset(self, u0: float = 0.0, reference: float | None = None,
              measurement: float | None = None) -> None:
        """Bumpless reset: set the integrator so that the next output equals ``u0``.

        Parameters
        ----------
        u0 : float
            Output [N] the controller should produce at the current operating point.
        reference, measurement : float, optional
            Current reference and measurement; if both are given, the proportional term of the
            current error is subtracted from the integrator so ``step(reference, measurement, dt)``
            returns ``u0`` (up to one sample of integral action).  The derivative state is zeroed
            and primed so the next step has no derivative kick.
        """
        if not math.isfinite(u0):
            raise ValueError(f"u0 must be finite, got {u0!r}")
        st = self.state
        st.derivative = 0.0
        st.prev_signal = math.nan
        st.integral = u0
        if reference is not None and measurement is not None:
            e = reference - measurement
            st.integral = u0 - self.gains.kp * e
            st.prev_signal = self._signal(e, measurement)
        st.last_output = min(max(u0, self.u_min), self.u_max)


@dataclass
class AltitudeCascade:
    """Leader cascade: outer P on altitude -> ``vz_ref`` -> inner v_z PID -> ``dF_z``.

    Parameters
    ----------
    inner : PID
        Vertical-velocity PID (output ``dF_z`` [N], NED).
    kz_per_s : float
        Outer proportional gain [1/s]: ``vz_ref = kz (z_ref - z)``.
    vz_limit_mps : float
        Symmetric clip on ``vz_ref`` [m/s].

    Attributes
    ----------
    last_vz_ref_mps : float
        The velocity reference of the latest altitude step [m/s] (logged as ``vz_ref_mps``).

    Notes
    -----
    NED: ``z`` is positive down, so ``z_ref - z > 0`` (target below) gives a positive (downward)
    velocity reference, as in the paper's block diagram ``e_z = z_d - z``.
    """

    inner: PID
    kz_per_s: float = 1.0
    vz_limit_mps: float = 1.0
    last_vz_ref_mps: float = 0.0

    def step_altitude(self, z_ref_m: float, z_m: float, vz_mps: float, dt_s: float) -> float:
        """Altitude hold/tracking: return ``dF_z`` [N] for altitude reference ``z_ref_m`` (NED)."""
        if math.isfinite(z_ref_m) and math.isfinite(z_m):
            vz_ref = self.kz_per_s * (z_ref_m - z_m)
            self.last_vz_ref_mps = min(max(vz_ref, -self.vz_limit_mps), self.vz_limit_mps)
        return self.inner.step(self.last_vz_ref_mps, vz_mps, dt_s)

    def step_velocity(self, vz_ref_mps: float, vz_mps: float, dt_s: float) -> float:
        """Velocity tracking (outer loop bypassed): return ``dF_z`` [N] for ``vz_ref_mps``."""
        if math.isfinite(vz_ref_mps):
            self.last_vz_ref_mps = vz_ref_mps
        return self.inner.step(vz_ref_mps, vz_mps, dt_s)
