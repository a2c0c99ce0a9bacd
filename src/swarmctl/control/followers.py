"""Construction and bumpless start of a follower's DMRAC law, shared by the agent and the fast simulator.

Pure code (numpy only). The agent (:mod:`swarmctl.agent`) and the fast simulator
(:mod:`swarmctl.sim.fastsim`) build the same law from the same inputs and start it the same way,
so a simulation flies exactly what a drone flies:

* :func:`make_follower_law` -- eq. 6a (``'eq6a'``: hears the leader; ``'mrac'``: flies alone against
  an on-board reference model, Experiments 1 and 4) or eq. 10 (``'eq10'``: hears a follower), with
  its output saturated at the intersection of the configured limits and what the thrust map can
  reach, its parameters starting at the nominal model's matching gains (Assumptions 2-3) or at
  zero, and its drift guards' prior at those matching gains either way;
* :func:`start_follower_law` -- the bumpless switch from the local PID's hover to the law: the bias
  is set so the law's output at the hover being left equals the PID's hover control, evaluated at
  reference 0 (eq. 6a) or at zero error with the in-neighbour's control *while it hovered*
  (eq. 10), which keeps the law's feed-forward on ``r`` / ``u_1`` for the first profile samples.

Units: ``dF_z`` [N] (NED: positive = less thrust), ``x = [v_z, a_z]`` [m/s, m/s^2].
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from swarmctl.control.dmrac import (
    AdaptiveConfig,
    FollowerFollowerLaw,
    LeaderFollowerLaw,
    follower_follower_matching_gains,
    leader_follower_matching_gains,
)
from swarmctl.control.effectiveness import EffectivenessEstimator
from swarmctl.model import PAPER_VZ_DEN, PAPER_VZ_NUM, nominal_companion_model

__all__ = ["FOLLOWER_LAWS", "adaptive_config", "make_follower_law", "start_follower_law"]

#: Law kinds a follower (or a solo MRAC drone) can fly.
FOLLOWER_LAWS = ("eq6a", "eq10", "mrac")


def adaptive_config(cfg, u_min_n: float, u_max_n: float) -> AdaptiveConfig:
    """The followers' :class:`AdaptiveConfig` from a swarm config (``cfg.control.dmrac``, a
    :class:`swarmctl.config.DmracConfig`), saturated at ``[u_min_n, u_max_n]`` [N] too."""
    d = cfg.control.dmrac
    gamma = {"default": d.gamma, "k_x_az": d.gamma_az, "k_21_az": d.gamma_az, "k_m2_az": d.gamma_az}
    return AdaptiveConfig(a_m=np.array(d.a_m), b_m=np.array(d.b_m), q=np.array(d.q), gamma=gamma,
                          bias=d.bias, guard=d.drift_guard, sigma=d.sigma, e_mod=d.e_mod, theta_max=d.theta_max,
                          dead_zone=d.dead_zone, u_min_n=max(d.u_min_n, u_min_n), u_max_n=min(d.u_max_n, u_max_n),
                          adaptation=d.adaptation, effectiveness_memory_s=d.effectiveness_memory_s,
                          effectiveness_delay_s=d.effectiveness_delay_s,
                          effectiveness_range=(d.effectiveness_min, d.effectiveness_max))


def make_follower_law(kind: str, config: AdaptiveConfig, u_min_n: float, u_max_n: float,
                      nominal: tuple[np.ndarray, np.ndarray] | None = None,
                      theta0: str = "nominal", nominal_tf: tuple | None = None,
                      dt_s: float = 0.02) -> LeaderFollowerLaw | FollowerFollowerLaw:
    """The DMRAC law of one follower.

    Parameters
    ----------
    kind : {'eq6a', 'eq10', 'mrac'}
        ``'eq6a'``/``'mrac'``: :class:`LeaderFollowerLaw` (eq. 6a); ``'eq10'``:
        :class:`FollowerFollowerLaw` (eq. 10).
    config : AdaptiveConfig
        Reference model, gains, drift guard and the configured saturation.
    u_min_n, u_max_n : float
        ``dF_z`` range [N] the thrust map can reach (:meth:`ThrustMap.dfz_limits`); the law
        saturates at the intersection with ``config``'s limits, so its adaptation freeze acts at
        the real thrust limit.
    nominal : (ndarray, ndarray), optional
        Companion form ``(A, B)`` of the followers' nominal airframe
        (:func:`swarmctl.model.nominal_companion_model`); the paper's identified model by default.
    theta0 : {'nominal', 'zeros'}
        Initial parameters: matching gains of the nominal model, or zeros. The drift guards' prior
        is the matching gains in both cases: what the guards bound or pull towards is the
        distance from the model, not from the start.
    nominal_tf : (sequence, sequence), optional
        ``(num, den)`` of the nominal airframe (``nominal``'s transfer function, its zero included):
        the effectiveness estimate's prediction (``config.adaptation == 'composite'``); the paper's
        identified model by default.
    dt_s : float
        Loop period [s] (the effectiveness estimate's sample time).

    Returns
    -------
    LeaderFollowerLaw or FollowerFollowerLaw

    Raises
    ------
    ValueError
        Unknown ``kind`` or ``theta0``, an empty saturation range, or (guard ``'projection'``) a
        start outside the projection's ellipsoid: zeros lie ``sqrt(theta*^T Gamma^-1 theta*)`` from
        the matching gains, which the projection would cut short at once.
    """
    if kind not in FOLLOWER_LAWS:
        raise ValueError(f"kind must be one of {FOLLOWER_LAWS}, got {kind!r}")
    if theta0 not in ("nominal", "zeros"):
        raise ValueError(f"theta0 must be 'nominal' or 'zeros', got {theta0!r}")
    lo, hi = max(config.u_min_n, u_min_n), min(config.u_max_n, u_max_n)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"need a finite saturation range, got [{lo!r}, {hi!r}] N")
    config = replace(config, u_min_n=lo, u_max_n=hi)
    a_nom, b_nom = nominal if nominal is not None else nominal_companion_model()
    est = None
    if config.adaptation == "composite":
        num, den = nominal_tf if nominal_tf is not None else (PAPER_VZ_NUM, PAPER_VZ_DEN)
        lo_lam, hi_lam = config.effectiveness_range
        est = EffectivenessEstimator(num, den, config.effectiveness_delay_s, dt_s, config.effectiveness_memory_s,
                                     lambda_min=lo_lam, lambda_max=hi_lam)
    law: FollowerFollowerLaw | LeaderFollowerLaw
    if kind == "eq10":
        th = follower_follower_matching_gains(config, a_nom, b_nom, a_nom, b_nom)
        law = FollowerFollowerLaw(config, theta0=th if theta0 == "nominal" else None, prior=th, effectiveness=est)
    else:
        th = leader_follower_matching_gains(config, a_nom, b_nom)
        law = LeaderFollowerLaw(config, theta0=th if theta0 == "nominal" else None, prior=th, effectiveness=est)
    if config.guard == "projection" and (d := law.prior_distance()) > config.theta_max:
        raise ValueError(f"theta0 {theta0!r} lies {d:.4g} from the nominal matching gains in the projection's "
                         f"metric (Gamma^-1), outside its radius theta_max = {config.theta_max:g}: raise "
                         f"theta_max above {d:.4g}, or gamma")
    return law


def start_follower_law(law: LeaderFollowerLaw | FollowerFollowerLaw, u_hover_n: float, x,
                       u1_hover_n: float | None = None) -> None:
    """Bumpless switch from the local PID's hover to ``law``.

    Parameters
    ----------
    law : LeaderFollowerLaw or FollowerFollowerLaw
        A law from :func:`make_follower_law`.
    u_hover_n : float
        The local PID's output while hovering [N].
    x : array_like, shape (2,)
        Own state ``[v_z, a_z]`` at the switch.
    u1_hover_n : float, optional
        eq. 10 only: the in-neighbour's control while *it* hovered [N] (its broadcast ``u`` in
        ``ready``), not its first profile sample, which may already carry its step response.
    """
    x = np.asarray(x, dtype=float)
    if law.effectiveness is not None:
        law.effectiveness.start(u_hover_n, float(x[0]))
    if isinstance(law, FollowerFollowerLaw):
        if u1_hover_n is None:
            raise ValueError("eq. 10 needs the in-neighbour's hover control u1_hover_n")
        law.reset_bias(u_hover_n, x, x, u1_hover_n)
    else:
        law.reset_bias(u_hover_n, x, 0.0)
