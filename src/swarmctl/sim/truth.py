"""The simulated *truth*: how a vehicle differs from the nominal model its controllers were designed on.

The controllers are designed on the paper's identified ``G_vz(s)`` (:mod:`swarmctl.model`) and a
thrust map built from the nominal mass and PX4's ``MPC_THR_HOVER``. A simulation whose plant is
exactly that model can never disagree with the design, so every simulated vehicle (the fast
simulator and the mock PX4) flies a :class:`Truth` on top of its airframe
(:class:`swarmctl.sim.plant.PlantParams`: mass, payload, parameter spread):

* an input delay beyond the identified 20 ms and an extra first-order motor lag (ESC + rotor
  speed: PX4 SIH's ``SIH_T_TAU`` is 50 ms, ``notes/px4-sih.md``);
* a thrust gain and a residual thrust-curve nonlinearity (what PX4's ``THR_MDL_FAC`` leaves);
* a true dependence of thrust on battery voltage, ``(V / V_full)^n``, that the agents' ``V^2``
  compensation does not cancel exactly unless ``n = 2``;
* ground effect near the floor (Cheeseman & Bennett, *The effect of the ground on a helicopter
  rotor in forward flight*, ARC R&M 3021, 1955: ``T_IGE / T_OGE = 1 / (1 - (R / 4 h)^2)``);
* the ``v_z`` the vehicle reports: its estimator's first-order lag and white noise;
* the ``MPC_THR_HOVER`` the vehicle reports: a nominal value that never includes a payload, the
  thrust nonlinearity or the spread (PX4 SIH reads 0.5 while it truly hovers at 0.4904), so the
  agents have to discover the real hover thrust in flight, as on a real vehicle.

:data:`TRUTH_PRESETS` names sets of these: ``nominal`` (the plant is the design model; only the
hover thrust is still unknown) and ``lab`` (the paper's lab; see the preset's comment for where
each figure comes from). Units: SI, NED (``z`` positive down, ground at ``z = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from swarmctl.sim.plant import PlantParams

__all__ = ["TRUTH_PRESETS", "Truth", "VzSensor", "truth_preset"]


@dataclass(frozen=True)
class Truth:
    """Deviations of one simulated vehicle from the nominal design model.

    Attributes
    ----------
    extra_delay_s : float
        Input delay added to the identified model's 0.02 s [s] (computation, radio, middleware).
    motor_lag_s : float
        Time constant of an extra first-order lag on the thrust [s]; 0 = none.
    thrust_gain : float
        True maximum thrust over the airframe's nominal maximum thrust [1].
    thrust_curve : float
        ``k`` of the true thrust curve ``T / T_max = (1 - k) u + k u^2`` in the normalized
        command ``u`` [1]; 0 = linear (what the thrust map assumes).
    voltage_exponent : float
        ``n`` of the available thrust ``T_max (V / V_full)^n`` [1]; the agents compensate ``n = 2``.
    ground_effect_radius_m : float
        Rotor radius ``R`` of the ground-effect law [m]; 0 = no ground effect.
    vz_noise_mps : float
        Standard deviation of white noise on the reported ``v_z`` [m/s].
    vz_lag_s : float
        Time constant of the first-order lag of the reported ``v_z`` behind the true one [s].
    mpc_thr_hover : float
        ``MPC_THR_HOVER`` the vehicle reports [0..1]: the nominal airframe's hover thrust (PX4's
        default 0.5, what the identified model implies); never the true one.
    """

    extra_delay_s: float = 0.0
    motor_lag_s: float = 0.0
    thrust_gain: float = 1.0
    thrust_curve: float = 0.0
    voltage_exponent: float = 2.0
    ground_effect_radius_m: float = 0.0
    vz_noise_mps: float = 0.0
    vz_lag_s: float = 0.0
    mpc_thr_hover: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"Truth.{f.name} must be a finite number >= 0, got {v!r}")
        if not self.thrust_gain > 0.0:
            raise ValueError(f"Truth.thrust_gain must be > 0, got {self.thrust_gain!r}")
        if not self.thrust_curve < 1.0:
            raise ValueError(f"Truth.thrust_curve must be < 1, got {self.thrust_curve!r}")
        if not 0.05 <= self.mpc_thr_hover <= 0.95:
            raise ValueError(f"Truth.mpc_thr_hover must be in [0.05, 0.95], got {self.mpc_thr_hover!r}")

    def apply(self, airframe: PlantParams) -> PlantParams:
        """The true physics of ``airframe`` (mass, payload, spread already in it) under this truth."""
        return replace(airframe, delay_s=airframe.delay_s + self.extra_delay_s,
                       motor_lag_s=self.motor_lag_s, max_thrust_n=airframe.max_thrust_n * self.thrust_gain,
                       thrust_curve=self.thrust_curve, voltage_exponent=self.voltage_exponent,
                       ground_effect_radius_m=self.ground_effect_radius_m)


#: Named truths. ``lab`` stands for the paper's lab (ANT-X quadrotors running PX4, their
#: controllers on the flight controller through SLXtoPX4, OptiTrack, ROS over WiFi between the
#: drones). The paper gives only its identified model (20 ms delay included); the other figures are
#: PX4 SITL's measured ones (``notes/px4-sih.md``: SIH_T_TAU 50 ms motor lag, ~20 ms delay -- the
#: identified model's own --, MPC_THR_HOVER 0.5 reported for a 0.4904 true hover) and ordinary
#: values for a small quadrotor flown from motion capture (v_z estimate lag 20 ms, noise 0.01 m/s;
#: 5-inch rotors; a mildly convex thrust curve; thrust falling with V^1.6 rather than V^2).
#: Nothing here is fitted to the paper's results; docs/results.md shows what they give.
TRUTH_PRESETS: dict[str, Truth] = {
    "nominal": Truth(),
    "lab": Truth(extra_delay_s=0.0, motor_lag_s=0.05, thrust_gain=1.0, thrust_curve=0.1,
                 voltage_exponent=1.6, ground_effect_radius_m=0.064, vz_noise_mps=0.01, vz_lag_s=0.02,
                 mpc_thr_hover=0.5),
}


def truth_preset(name: str, **overrides) -> Truth:
    """The preset ``name`` with some fields replaced (``None`` values are ignored)."""
    if name not in TRUTH_PRESETS:
        raise ValueError(f"unknown truth preset {name!r}; known: {', '.join(TRUTH_PRESETS)}")
    return replace(TRUTH_PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})


class VzSensor:
    """The ``v_z`` a vehicle's estimator reports: the true one through a first-order lag, plus noise.

    Parameters
    ----------
    lag_s : float
        Time constant of the lag [s]; 0 = none.
    noise_mps : float
        Standard deviation of the white noise added to each sample [m/s].
    seed : int or None
        Seed of the noise (None: nondeterministic).
    """

    def __init__(self, lag_s: float = 0.0, noise_mps: float = 0.0, seed: int | None = None) -> None:
        self.lag_s = float(lag_s)
        self.noise_mps = float(noise_mps)
        self._rng = np.random.default_rng(seed)
        self._vz = math.nan
        self._normal: list[float] = []  # standard normals drawn ahead, last first (the same stream)
        self._decay = (math.nan, math.nan, 1.0)  # (dt_s, lag_s, exp(-dt_s / lag_s)) of the last sample

    #: Samples of noise drawn at once (a draw costs ~1 us however many it returns).
    NOISE_BLOCK = 256

    def measure(self, vz_true_mps: float, dt_s: float) -> float:
        """The reported ``v_z`` [m/s] after ``dt_s`` [s] more of the true ``vz_true_mps`` (NED)."""
        if math.isnan(self._vz) or self.lag_s <= 0.0:
            self._vz = vz_true_mps
        else:
            if self._decay[0] != dt_s or self._decay[1] != self.lag_s:
                self._decay = (dt_s, self.lag_s, math.exp(-max(dt_s, 0.0) / self.lag_s))
            self._vz = vz_true_mps + (self._vz - vz_true_mps) * self._decay[2]
        if self.noise_mps > 0.0:
            if not self._normal:
                self._normal = self._rng.standard_normal(self.NOISE_BLOCK)[::-1].tolist()
            # Generator.normal(0, s) is 0 + s * standard_normal(), draw by draw
            return self._vz + (0.0 + self.noise_mps * self._normal.pop())
        return self._vz
