"""Map the controllers' vertical force deviation ``dF_z`` [N] to PX4 normalized thrust.

NED: ``F_z = -T`` (thrust ``T`` acts upward), and the controllers output the deviation from the
nominal hover force, ``dF_z = F_z + m_nom g``.  Hence the total upward thrust is::

    T = m_nom g - dF_z                                    [N]
    T_max = m_nom g / hover_thrust_norm                   [N]  (PX4 MPC_THR_HOVER)
    thrust_norm = T / T_max * (v_full_v / v_now_v)^2      (optional battery compensation)

clipped to ``[thrust_min, thrust_max]``.  The ``V^2`` compensation exists because propeller
thrust at a given throttle scales with the square of the battery voltage (see the plant model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["GRAVITY_MPS2", "ThrustMap"]

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class ThrustMap:
    """Affine force -> normalized-thrust map with battery compensation and limits.

    Attributes
    ----------
    mass_nominal_kg : float
        Nominal mass ``m_nom`` the controllers' ``dF_z`` is referred to [kg].
    hover_thrust_norm : float
        Normalized thrust that hovers ``m_nom`` at full voltage (PX4 ``MPC_THR_HOVER``), in (0, 1].
    thrust_min, thrust_max : float
        Hard limits on the normalized output.
    v_full_v : float or None
        Battery voltage at which ``hover_thrust_norm`` holds [V]; None disables compensation.
    v_min_v : float
        Lowest voltage used in the compensation [V] (guards against a bogus low reading).
    """

    mass_nominal_kg: float
    hover_thrust_norm: float
    thrust_min: float = 0.05
    thrust_max: float = 0.95
    v_full_v: float | None = None
    v_min_v: float = 1.0
    _hover_force_n: float = field(init=False, repr=False, compare=False)
    _max_thrust_n: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.mass_nominal_kg > 0.0 and math.isfinite(self.mass_nominal_kg)):
            raise ValueError(f"mass_nominal_kg must be > 0, got {self.mass_nominal_kg!r}")
        if not 0.0 < self.hover_thrust_norm <= 1.0:
            raise ValueError(f"hover_thrust_norm must be in (0, 1], got {self.hover_thrust_norm!r}")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError(
                f"need 0 <= thrust_min < thrust_max <= 1, got {self.thrust_min}, {self.thrust_max}"
            )
        # the two forces of every conversion, computed once (the properties' values)
        object.__setattr__(self, "_hover_force_n", self.mass_nominal_kg * GRAVITY_MPS2)
        object.__setattr__(self, "_max_thrust_n", self._hover_force_n / self.hover_thrust_norm)

    @property
    def hover_force_n(self) -> float:
        """Nominal hover thrust ``m_nom g`` [N]."""
        return self._hover_force_n

    @property
    def max_thrust_n(self) -> float:
        """Thrust at ``thrust_norm = 1`` and full voltage [N]."""
        return self._max_thrust_n

    def _compensation(self, v_now_v: float | None) -> float:
        if self.v_full_v is None or v_now_v is None or not math.isfinite(v_now_v):
            return 1.0
        return (self.v_full_v / max(v_now_v, self.v_min_v)) ** 2

    def to_thrust_norm(self, dfz_n: float, v_now_v: float | None = None, tilt_cos: float = 1.0) -> float:
        """Normalized thrust for force deviation ``dfz_n`` [N] (NED; positive = less thrust).

        ``tilt_cos`` is ``cos(roll) cos(pitch)`` of the attitude setpoint: the thrust is divided by
        it so that its vertical component stays the one the vertical laws asked for. Non-finite
        ``dfz_n`` maps to the hover thrust (safe value); ``tilt_cos`` is clipped to [0.5, 1]
        (at most twice the thrust for a tilt) and taken as level when not finite.
        """
        if not math.isfinite(dfz_n):
            dfz_n = 0.0
        tilt_cos = min(max(tilt_cos, 0.5), 1.0) if math.isfinite(tilt_cos) else 1.0
        thrust_n = self._hover_force_n - dfz_n
        norm = thrust_n / self._max_thrust_n * self._compensation(v_now_v) / tilt_cos
        return min(max(norm, self.thrust_min), self.thrust_max)

    def to_dfz(self, thrust_norm: float, v_now_v: float | None = None) -> float:
        """Inverse map (for logging): force deviation [N] produced by ``thrust_norm``."""
        thrust_n = thrust_norm * self.max_thrust_n / self._compensation(v_now_v)
        return self.hover_force_n - thrust_n

    def dfz_limits(self, v_now_v: float | None = None) -> tuple[float, float]:
        """``(dfz_min, dfz_max)`` [N] reachable inside the thrust limits (for controller clamps)."""
        return self.to_dfz(self.thrust_max, v_now_v), self.to_dfz(self.thrust_min, v_now_v)
