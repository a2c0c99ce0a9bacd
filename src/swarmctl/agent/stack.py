"""The controller stack of one drone, built once before its first tick: the same for every backend.

``ThrustMap -> dF_z limits -> AltitudeCascade (altitude P -> v_z PID) -> DMRAC law`` from the
swarm's controller settings (:class:`ControllerParams`, :meth:`ControllerParams.from_config`), what
the vehicle reported at connect (``MPC_THR_HOVER``) and the battery voltage measured before
arming. The agent's shell (:mod:`swarmctl.agent.shell`) and the fast simulator
(:mod:`swarmctl.sim.fastsim`) both call :func:`build_controllers`, so that a simulation flies the
stack a drone flies.

Units: SI; ``dF_z`` [N] (NED: positive = less thrust).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from swarmctl.config import SwarmConfig
from swarmctl.control.dmrac import AdaptiveConfig, FollowerFollowerLaw, LeaderFollowerLaw
from swarmctl.control.estimator import VerticalStateEstimator
from swarmctl.control.followers import FOLLOWER_LAWS, adaptive_config, make_follower_law
from swarmctl.control.pid import PID, AltitudeCascade, PIDGains
from swarmctl.control.thrust import ThrustMap
from swarmctl.model import nominal_companion_model

__all__ = ["ControllerParams", "Controllers", "build_controllers"]


@dataclass(frozen=True)
class ControllerParams:
    """Controller settings shared by the swarm (what the agents take from the config).

    Attributes
    ----------
    pid : PIDGains
        v_z PID (from :func:`swarmctl.control.tuning.design_pid`) of the leader and of every
        drone's climb and hold.
    adaptive : AdaptiveConfig
        Followers' DMRAC configuration; its saturation is intersected with the thrust map's.
    estimator_cutoff_hz : float
        Cutoff of the ``a_z`` filtered derivative [Hz].
    theta0 : {'nominal', 'zeros'}
        Followers' initial parameters: matching gains of the nominal model, or zeros.
    nominal : (ndarray, ndarray) or None
        Companion form ``(A, B)`` of the followers' nominal airframe (the config's
        ``control.dmrac.nominal_model``); None: the paper's identified model.
    nominal_tf : (tuple, tuple) or None
        ``(num, den)`` of the same airframe (the composite law's effectiveness estimate); None: the
        paper's identified model.
    thrust_min, thrust_max : float
        Normalized thrust limits; the controllers' ``dF_z`` limits follow from them.
    mass_nominal_kg : float
        Mass the thrust map assumes [kg] (the identified model's).
    voltage_compensation : bool
        Scale the thrust by ``(V_0 / V)^2``, ``V_0`` the voltage measured before arming.
    altitude_kp_1ps : float
        Altitude P gain of the climb and hover [1/s].
    vz_limit_mps : float
        Largest |v_z| the altitude loop asks for [m/s].
    follower_law : {'dmrac', 'frozen', 'pid'}
        What the followers fly (``control.follower_law``): 'frozen' builds their DMRAC law with its
        adaptation off (gamma 0, no effectiveness estimate).
    """

    pid: PIDGains
    adaptive: AdaptiveConfig
    estimator_cutoff_hz: float = 5.0
    theta0: str = "nominal"
    nominal: tuple | None = None
    nominal_tf: tuple | None = None
    thrust_min: float = 0.05
    thrust_max: float = 0.95
    mass_nominal_kg: float = 0.4614
    voltage_compensation: bool = True
    altitude_kp_1ps: float = 1.5
    vz_limit_mps: float = 1.0
    follower_law: str = "dmrac"

    @classmethod
    def from_config(cls, cfg: SwarmConfig) -> ControllerParams:
        """The settings of a swarm config: leader gains, ``control.dmrac``, ``control.thrust``,
        ``control.leader``."""
        g, t, lc = cfg.leader_gains(), cfg.control.thrust, cfg.control.leader
        tf = cfg.nominal_model()
        return cls(pid=PIDGains(g.kp, g.ki, g.kd, g.tau_f_s), adaptive=adaptive_config(cfg, -math.inf, math.inf),
                   nominal=nominal_companion_model(*tf), nominal_tf=tf, theta0=cfg.control.dmrac.theta0,
                   thrust_min=t.thrust_min, thrust_max=t.thrust_max, mass_nominal_kg=t.mass_nominal_kg,
                   voltage_compensation=t.voltage_compensation, altitude_kp_1ps=lc.altitude_kp_1ps,
                   vz_limit_mps=lc.vz_limit_mps, follower_law=cfg.control.follower_law)


@dataclass(frozen=True)
class Controllers:
    """One drone's controller objects (stateful, built by :func:`build_controllers`).

    Attributes
    ----------
    thrust_map : ThrustMap
    cascade : AltitudeCascade
        The climb, ready, hold and leader loop.
    estimator : VerticalStateEstimator
        ``[v_z, a_z]`` from the ``v_z`` samples.
    law : LeaderFollowerLaw or FollowerFollowerLaw or None
        The DMRAC law of a follower or a solo MRAC drone; None for a PID.
    """

    thrust_map: ThrustMap
    cascade: AltitudeCascade
    estimator: VerticalStateEstimator
    law: LeaderFollowerLaw | FollowerFollowerLaw | None


def build_controllers(params: ControllerParams, law_kind: str, hover_thrust: float,
                      v_ref_v: float | None, dt_s: float) -> Controllers:
    """The controller stack of a drone flying ``law_kind``.

    Parameters
    ----------
    params : ControllerParams
    law_kind : str
        ``'pid'`` (leader, solo PID), ``'excite'``, or a DMRAC law of
        :data:`swarmctl.control.followers.FOLLOWER_LAWS` (``'eq6a'``, ``'eq10'``, ``'mrac'``).
    hover_thrust : float
        ``MPC_THR_HOVER`` the vehicle reported (or the config's override) [0..1].
    v_ref_v : float or None
        Battery voltage measured before arming [V] (the compensation's reference when
        ``params.voltage_compensation``); None: unknown.
    dt_s : float
        Loop period [s].
    """
    v_ref = v_ref_v if params.voltage_compensation and v_ref_v is not None and math.isfinite(v_ref_v) \
        and v_ref_v > 0 else None
    thrust_map = ThrustMap(params.mass_nominal_kg, hover_thrust, params.thrust_min, params.thrust_max,
                           v_full_v=v_ref)
    u_lo, u_hi = thrust_map.dfz_limits(v_ref)
    cascade = AltitudeCascade(PID(params.pid, u_min=u_lo, u_max=u_hi), kz_per_s=params.altitude_kp_1ps,
                              vz_limit_mps=params.vz_limit_mps)
    adaptive = params.adaptive
    if params.follower_law == "frozen" and law_kind in FOLLOWER_LAWS:
        adaptive = replace(adaptive, gamma=0.0, adaptation="gradient")
    law = (make_follower_law(law_kind, adaptive, u_lo, u_hi, nominal=params.nominal, theta0=params.theta0,
                             nominal_tf=params.nominal_tf, dt_s=dt_s) if law_kind in FOLLOWER_LAWS else None)
    estimator = VerticalStateEstimator(cutoff_hz=params.estimator_cutoff_hz)
    return Controllers(thrust_map, cascade, estimator, law)
