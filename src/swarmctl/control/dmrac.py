"""Distributed model reference adaptive control (DMRAC) of the followers' vertical velocity.

Implements the paper's Sec. "Followers Adaptive Control Design" in its Lyapunov-consistent
form (control law and adaptive law share one regressor ``phi``):

* reference model (eq. 2): ``x_m' = A_m x_m + B_m r``  -- :class:`ReferenceModel`;
* Lyapunov equation (eq. 8): ``P A_m + A_m^T P = -Q``  -- :func:`lyapunov_p`;
* follower hearing the leader (eq. 6a with adaptive laws ``k1s``) -- :class:`LeaderFollowerLaw`::

      u1 = k_x^T x1 + k_r r + k_b,           e = x1 - x_m   (x_m = leader's broadcast state)
      theta' = -Gamma phi (B_m^T P e),       phi = [x1, r, 1],  theta = [k_x, k_r, k_b]

  (the printed eq. 6a has ``k_m x_m``; the adaptive law k1s regresses on ``x1``, and only
  ``u1 = k_x^T x1 + ...`` yields the error dynamics below -- the printed form is a typo);
* follower hearing another follower (eqs. 10, 11) -- :class:`FollowerFollowerLaw`::

      u2 = k_21^T x2 + k_m2^T (x2 - x1) + k_r21 u1 + k_b,     e = x2 - x1
      theta' = -Gamma phi (B_m^T P e),       phi = [x2, x2 - x1, u1, 1]

  (the printed eq. 10 has ``k_21^T x1``; eq. 11a regresses on ``x2``: typo).

Error dynamics.  Plant ``x_i' = A_i x_i + B_i (u_i + d_i)`` with ``B_i = lambda_i B_m``,
``lambda_i > 0`` unknown and ``d_i`` an unknown constant input offset [N]: a payload ``dm`` adds
its weight, ``d_i = +dm g`` (NED: ``dF_z = F_z + m_nom g`` and ``(m_nom + dm) v_z' = dF_z + dm g - c v_z``),
so its ideal bias is ``k_b* = -dm g`` (more thrust).  With the
matching conditions (Assumptions 2-3)::

    leader-follower:    A_1 + B_1 k_x*^T = A_m,   B_1 k_r* = B_m,   k_b* = -d_1
    follower-follower:  B_2 k_21*^T = A_1 - A_2,  A_1 + B_2 k_m2*^T = A_m,
                        B_2 k_r21* = B_1,         B_2 k_b* = B_1 d_1 - B_2 d_2

one gets, with ``theta~ = theta - theta*``::

    e' = A_m e + lambda B_m theta~^T phi

(leader-follower: ``x_m`` obeys eq. 2; follower-follower: ``x1`` obeys its own closed loop, the
term ``A_2 x2 - A_1 x1 = (A_2 - A_1) x2 + A_1 (x2 - x1)`` is what puts ``x2`` in the regressor).
``V = e^T P e + lambda theta~^T Gamma^{-1} theta~`` then gives ``V' = -e^T Q e <= 0`` with the
adaptive law above.

State choice: ``x = [v_z, a_z]`` [m/s, m/s^2], NED (positive down), both measurable (``a_z`` from
:class:`swarmctl.control.estimator.VerticalStateEstimator`).  For the identified G_vz (neglecting
its zero at 94 rad/s and the 20 ms delay) the plant is in controllable canonical form with
``B = [0, b]``, ``b = 29.92 N^-1 m s^-3`` (per unit mass-normalized input), so the matching
conditions hold for any mass, drag or motor lag.  ``u`` is ``dF_z`` [N], the deviation from the
nominal hover force.

Additions that the paper does not print (all optional):

* bias ``k_b`` (constant regressor): learns the hover-force offset of an unknown payload;
  with it disabled ``k_b`` stays at its initial value (a fixed offset, 0 by default);
* drift guard (robust modification of the adaptive law against unmodelled dynamics, delay and
  noise; Ioannou & Sun, *Robust Adaptive Control*, 1996, ch. 8.5; Lavretsky & Wise, *Robust and
  Adaptive Control*, 2013, ch. 11), each about the prior ``theta_ref`` (the nominal model's
  matching gains, whatever the start, and the bias set by the bumpless switch):

  - ``'none'``: the paper's law;
  - ``'sigma'``: sigma-modification, ``theta' += -sigma Gamma (theta - theta_ref)``
    (Ioannou & Kokotovic 1983; Ioannou & Sun eq. 8.5.22 with a prior);
  - ``'e_mod'``: e-modification, ``theta' += -mu |B_m^T P e| Gamma (theta - theta_ref)``
    (Narendra & Annaswamy, IEEE TAC 32(2), 1987): the leakage vanishes with the error;
  - ``'projection'``: after each step the feedback and feed-forward gains (not the bias) are
    projected onto the ellipsoid ``(theta - theta_ref)^T Gamma^-1 (theta - theta_ref) <= theta_max^2``
    -- the projection in the metric of the gradient law, so it never increases the Lyapunov
    function's parameter term when ``theta*`` is inside (Ioannou & Sun ch. 4.4.3, 8.5.5) -- and
    the bias onto the saturation range ``[u_min_n, u_max_n]`` (a payload it must learn is no
    larger than the thrust can carry);
  - ``'dead_zone'``: no adaptation while ``|B_m^T P e| <= dead_zone``, and the width is
    subtracted outside (the continuous dead zone, Ioannou & Sun ch. 8.5.4);
* output saturation ``[u_min_n, u_max_n]``; adaptation is frozen when the update would push the
  output further into saturation;
* forward-Euler integration of the adaptive ODE with the sample time ``dt_s``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

__all__ = [
    "DEFAULT_GAMMA",
    "AdaptiveConfig",
    "FollowerFollowerLaw",
    "LeaderFollowerLaw",
    "ReferenceModel",
    "follower_follower_matching_gains",
    "leader_follower_matching_gains",
    "lyapunov_p",
]

_GUARDS = ("none", "sigma", "e_mod", "projection", "dead_zone")
_LF_NAMES = ("k_x_vz", "k_x_az", "k_r", "k_b")
_FF_NAMES = ("k_21_vz", "k_21_az", "k_m2_vz", "k_m2_az", "k_r21", "k_b")
_PARAM_NAMES = (*_LF_NAMES, *_FF_NAMES[:-1])

#: Default diagonal adaptive gain for ``AdaptiveConfig.second_order`` (tuned in the fast
#: simulator at 50 Hz with the paper's plant): slow adaptation of the gains on ``a_z``, whose
#: drift destabilizes the sampled loop first (``b dt |k_az|`` must stay well below 1).
DEFAULT_GAMMA = {"default": 0.05, "k_x_az": 0.001, "k_21_az": 0.001, "k_m2_az": 0.001}


def lyapunov_p(a_m, q=None) -> np.ndarray:
    """Solve ``P A_m + A_m^T P = -Q`` (eq. 8).

    Parameters
    ----------
    a_m : array_like, shape (n, n)
        Hurwitz reference-model matrix.
    q : array_like, shape (n, n), optional
        Symmetric positive definite weight; identity by default.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric positive definite ``P``.

    Raises
    ------
    ValueError
        If ``A_m`` is not Hurwitz or ``Q`` is not symmetric positive definite.
    """
    a_m = np.atleast_2d(np.asarray(a_m, dtype=float))
    n = a_m.shape[0]
    q = np.eye(n) if q is None else np.atleast_2d(np.asarray(q, dtype=float))
    if np.any(np.linalg.eigvals(a_m).real >= 0.0):
        raise ValueError(f"A_m must be Hurwitz, eigenvalues {np.linalg.eigvals(a_m)}")
    if not np.allclose(q, q.T) or np.any(np.linalg.eigvalsh(q) <= 0.0):
        raise ValueError("Q must be symmetric positive definite")
    # solve_continuous_lyapunov(a, b) solves a X + X a^H = b
    p = linalg.solve_continuous_lyapunov(a_m.T, -q)
    return 0.5 * (p + p.T)


def _zoh2(a: list[list[float]], b: list[float], dt_s: float) -> tuple[list[list[float]], list[float]] | None:
    """Exact ZOH of a 2x2 model in closed form on Python floats, or None if ``A`` is singular.

    ``exp(A t) = exp(s t) (c I + f M)`` with ``s = tr(A) / 2``, ``M = A - s I`` and ``delta =
    -det(M)``: ``c, f = cosh(q t), sinh(q t) / q`` for ``delta = q^2 > 0`` (computed from
    ``exp((s - q) t)`` and ``expm1(2 q t)``), ``cos(q t), sin(q t) / q`` for ``delta = -q^2 < 0``,
    ``1, t`` for ``delta = 0`` (the 2x2 case of Sylvester's formula);
    ``B_d = A^-1 (A_d - I) B``. No SciPy ``expm`` on the tick: with ``tick_on: data`` every tick
    has a new sample time, and an ``expm`` between 2-ms sleeps took 5.9 ms p50 / 18 ms p99 here
    (its matrix products wake OpenBLAS's threads; 0.16 ms with one thread); a miss of
    :func:`_zoh` in this closed form, 0.06 ms p50 (docs/performance.md).
    """
    (a11, a12), (a21, a22) = a
    det = a11 * a22 - a12 * a21
    if not abs(det) > 1e-9 * max(1.0, abs(a11), abs(a12), abs(a21), abs(a22)) ** 2:
        return None
    s = 0.5 * (a11 + a22)
    m11, m22 = a11 - s, a22 - s
    delta = m11 * m11 + a12 * a21
    if delta > 0.0:  # real eigenvalues s +- q: from the smaller exponential, without cancellation
        q = math.sqrt(delta)
        low = math.exp((s - q) * dt_s)
        gf = low * math.expm1(2.0 * q * dt_s) / (2.0 * q)  # exp(s t) sinh(q t) / q
        gc = low + gf * q  # exp(s t) cosh(q t)
    else:  # a complex pair s +- i q, or a double eigenvalue (q = 0)
        g = math.exp(s * dt_s)
        q = math.sqrt(-delta)
        gc, gf = (g * math.cos(q * dt_s), g * math.sin(q * dt_s) / q) if q > 0.0 else (g, g * dt_s)
    e11, e12, e21, e22 = gc + gf * m11, gf * a12, gf * a21, gc + gf * m22
    r1 = (e11 - 1.0) * b[0] + e12 * b[1]
    r2 = e21 * b[0] + (e22 - 1.0) * b[1]
    return [[e11, e12], [e21, e22]], [(a22 * r1 - a12 * r2) / det, (a11 * r2 - a21 * r1) / det]


@functools.lru_cache(maxsize=256)
def _zoh(a_bytes: bytes, b_bytes: bytes, n: int, dt_s: float) -> tuple:
    """ZOH of the model ``(A, B)`` (float64 bytes, shapes (n, n) and (n,)) held for ``dt_s`` [s]:
    ``(A_d, B_d, A_d's rows, B_d)``, the arrays read-only, the last two as Python floats.

    Once per model and sample time, and bounded (with ``tick_on: data`` the sample time changes
    every tick). A 2x2 model in closed form (:func:`_zoh2`); otherwise SciPy's ``expm`` of the
    augmented matrix.
    """
    a_m = np.frombuffer(a_bytes).reshape(n, n)
    b_m = np.frombuffer(b_bytes)
    closed = _zoh2(a_m.tolist(), b_m.tolist(), dt_s) if n == 2 else None
    if closed is not None:
        a_d, b_d = np.array(closed[0]), np.array(closed[1])
    else:
        big = np.zeros((n + 1, n + 1))
        big[:n, :n] = a_m * dt_s
        big[:n, n] = b_m * dt_s
        e = linalg.expm(big)
        a_d, b_d = e[:n, :n].copy(), e[:n, n].copy()
    a_d.flags.writeable = b_d.flags.writeable = False
    return a_d, b_d, a_d.tolist(), b_d.tolist()


@dataclass(frozen=True)
class ReferenceModel:
    """Reference model ``x_m' = A_m x_m + B_m r`` (eq. 2), exact ZOH discretization.

    Attributes
    ----------
    a_m : ndarray, shape (n, n)
    b_m : ndarray, shape (n,)
    """

    a_m: np.ndarray
    b_m: np.ndarray
    _key: tuple = field(default=(), init=False, repr=False, compare=False)
    _last: list = field(default_factory=lambda: [None, None, None], init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a_m = np.atleast_2d(np.asarray(self.a_m, dtype=float))
        b_m = np.asarray(self.b_m, dtype=float).ravel()
        object.__setattr__(self, "a_m", a_m)
        object.__setattr__(self, "b_m", b_m)
        object.__setattr__(self, "_key", (a_m.tobytes(), b_m.tobytes(), a_m.shape[0]))

    @classmethod
    def second_order(cls, wn_rps: float, zeta: float) -> ReferenceModel:
        """Companion form for ``x = [v_z, a_z]`` with unit DC gain ``v_z / r``."""
        return cls(np.array([[0.0, 1.0], [-wn_rps**2, -2.0 * zeta * wn_rps]]),
                   np.array([0.0, wn_rps**2]))

    def discretize(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A_d, B_d)`` with ``x_{k+1} = A_d x_k + B_d r_k`` (zero-order hold on ``r``)."""
        return _zoh(*self._key, float(dt_s))[:2]

    def step(self, x_m, r: float, dt_s: float) -> np.ndarray:
        """Advance the model state ``x_m`` (shape (n,)) by ``dt_s`` [s] under ``r``.

        ``A_d x_m + B_d r`` on Python floats (each row's sum in index order): a 2x2 product in
        numpy costs microseconds of dispatch.
        """
        last = self._last  # the sample time of the last step and its matrices: the usual case
        if last[0] != dt_s:
            last[0] = dt_s
            last[1], last[2] = _zoh(*self._key, float(dt_s))[2:]
        a_rows, b_list = last[1], last[2]
        x = x_m.tolist() if type(x_m) is np.ndarray and x_m.ndim == 1 else np.asarray(x_m, dtype=float).ravel().tolist()
        r = float(r)
        if len(x) == 2 and len(a_rows) == 2:  # the companion form: the loop below, unrolled
            (a00, a01), (a10, a11) = a_rows
            x0, x1 = x
            return np.array((0.0 + a00 * x0 + a01 * x1 + b_list[0] * r, 0.0 + a10 * x0 + a11 * x1 + b_list[1] * r))
        out = []
        for row, b_i in zip(a_rows, b_list, strict=True):
            acc = 0.0
            for a_ij, x_j in zip(row, x, strict=True):
                acc += a_ij * x_j
            out.append(acc + b_i * r)
        return np.array(out)


@dataclass(frozen=True)
class AdaptiveConfig:
    """Design parameters shared by the DMRAC laws.

    Attributes
    ----------
    a_m : ndarray, shape (2, 2)
        Reference-model matrix (Hurwitz) for ``x = [v_z, a_z]``.
    b_m : ndarray, shape (2,)
        Reference-model input vector ``[0, b_m]``.
    q : ndarray, shape (2, 2)
        Lyapunov weight ``Q`` (eq. 8); identity if None.
    gamma : float, sequence of float or mapping of str to float
        Adaptive gain(s) (diagonal ``Gamma``): a scalar; one value per regressor element in the
        order of the law's ``names``; or a mapping ``name -> gamma`` where names missing from the
        mapping get ``mapping['default']`` (1.0 if absent).  A mapping lets one config serve
        both laws (e.g. ``{'default': 0.05, 'k_x_az': 0.001, 'k_21_az': 0.001, 'k_m2_az': 0.001}``).
    bias : bool
        Adapt the constant (bias) term ``k_b``.
    guard : {'none', 'sigma', 'e_mod', 'projection', 'dead_zone'}
        Drift guard (module docstring), always about the prior ``theta_ref``.
    sigma : float
        sigma-modification leakage [1/s] (``guard='sigma'``).
    e_mod : float
        e-modification gain ``mu`` [1] (``guard='e_mod'``).
    theta_max : float
        Radius of the projection ellipsoid ``(theta - theta_ref)^T Gamma^-1 (theta - theta_ref) <=
        theta_max^2`` on the non-bias parameters (``guard='projection'``).
    dead_zone : float
        Width of the dead zone on ``B_m^T P e`` (``guard='dead_zone'``).
    u_min_n, u_max_n : float
        Output saturation [N] of ``dF_z``.
    adaptation : {'gradient', 'composite'}
        'gradient': the adaptive law alone; 'composite': about gains scheduled on an estimated
        control effectiveness (:mod:`swarmctl.control.effectiveness`, built by
        :func:`swarmctl.control.followers.make_follower_law`).
    effectiveness_memory_s : float
        Forgetting time constant of the effectiveness estimate [s].
    effectiveness_delay_s : float
        Delay of the force in the estimate's nominal prediction [s].
    effectiveness_range : (float, float)
        Range of the effectiveness estimate [1].
    """

    a_m: np.ndarray
    b_m: np.ndarray
    q: np.ndarray | None = None
    gamma: float | tuple[float, ...] | Mapping[str, float] = 1.0
    bias: bool = True
    guard: str = "none"
    sigma: float = 0.1
    e_mod: float = 0.1
    theta_max: float = 100.0
    dead_zone: float = 0.0
    u_min_n: float = -math.inf
    u_max_n: float = math.inf
    adaptation: str = "gradient"
    effectiveness_memory_s: float = 10.0
    effectiveness_delay_s: float = 0.04
    effectiveness_range: tuple[float, float] = (0.3, 3.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "a_m", np.atleast_2d(np.asarray(self.a_m, dtype=float)))
        object.__setattr__(self, "b_m", np.asarray(self.b_m, dtype=float).ravel())
        if self.a_m.shape != (2, 2) or self.b_m.shape != (2,):
            raise ValueError("a_m must be (2, 2) and b_m (2,) for x = [v_z, a_z]")
        if self.guard not in _GUARDS:
            raise ValueError(f"guard must be one of {_GUARDS}, got {self.guard!r}")
        if self.adaptation not in ("gradient", "composite"):
            raise ValueError(f"adaptation must be 'gradient' or 'composite', got {self.adaptation!r}")
        if isinstance(self.gamma, Mapping):
            object.__setattr__(self, "gamma", dict(self.gamma))
            unknown = set(self.gamma) - set(_PARAM_NAMES) - {"default"}
            if unknown:
                raise ValueError(f"unknown gamma keys {sorted(unknown)}; known: {_PARAM_NAMES}")
            gam = np.array([float(v) for v in self.gamma.values()])
        else:
            gam = np.atleast_1d(np.asarray(self.gamma, dtype=float))
        if np.any(~np.isfinite(gam)) or np.any(gam < 0.0):
            raise ValueError(f"gamma must be finite and >= 0, got {self.gamma!r}")
        if not self.u_min_n < self.u_max_n:
            raise ValueError("need u_min_n < u_max_n")
        if not (self.sigma >= 0.0 and self.e_mod >= 0.0 and self.dead_zone >= 0.0 and self.theta_max > 0.0):
            raise ValueError("need sigma, e_mod, dead_zone >= 0 and theta_max > 0")

    @classmethod
    def second_order(cls, wn_rps: float = 10.0, zeta: float = 0.8, **kwargs) -> AdaptiveConfig:
        """Config with the companion-form reference model of natural frequency ``wn_rps``.

        Unless given, ``q = diag(wn^2, 1)`` (so ``B_m^T P e`` is essentially the velocity error
        with a small acceleration lead instead of being dominated by the noisy ``a_z`` error)
        and ``gamma = DEFAULT_GAMMA``.
        """
        ref = ReferenceModel.second_order(wn_rps, zeta)
        kwargs.setdefault("q", np.diag([wn_rps**2, 1.0]))
        kwargs.setdefault("gamma", DEFAULT_GAMMA)
        return cls(a_m=ref.a_m, b_m=ref.b_m, **kwargs)

    @property
    def p(self) -> np.ndarray:
        """Lyapunov matrix ``P`` (eq. 8), shape (2, 2)."""
        return lyapunov_p(self.a_m, self.q)

    @property
    def reference_model(self) -> ReferenceModel:
        """The reference model of eq. 2."""
        return ReferenceModel(self.a_m, self.b_m)


def _plant_row(a_plant, b_plant) -> tuple[np.ndarray, float]:
    a = np.atleast_2d(np.asarray(a_plant, dtype=float))
    b = np.asarray(b_plant, dtype=float).ravel()
    if not (np.allclose(a[0], [0.0, 1.0]) and abs(b[0]) < 1e-12 and b[1] > 0.0):
        raise ValueError("plant must be in companion form A=[[0,1],[-a0,-a1]], B=[0,b>0]")
    return a[1], float(b[1])


def leader_follower_matching_gains(config: AdaptiveConfig, a_plant, b_plant,
                                   d_n: float = 0.0) -> np.ndarray:
    """Ideal ``theta* = [k_x*, k_r*, k_b*]`` for a companion-form follower (Assumption 2).

    Parameters
    ----------
    config : AdaptiveConfig
    a_plant : array_like, shape (2, 2)
        ``[[0, 1], [-a0, -a1]]``.
    b_plant : array_like, shape (2,)
        ``[0, b]``, ``b > 0``.
    d_n : float
        Constant input offset [N] of the plant in ``dF_z`` units: ``+payload_kg * g`` for a
        payload (its weight pushes down, NED), so ``k_b* = -payload_kg * g``.

    Returns
    -------
    ndarray, shape (4,)
    """
    row, b = _plant_row(a_plant, b_plant)
    k_x = (config.a_m[1] - row) / b
    k_r = config.b_m[1] / b
    return np.array([k_x[0], k_x[1], k_r, -d_n])


def follower_follower_matching_gains(config: AdaptiveConfig, a_1, b_1, a_2, b_2,
                                     d1_n: float = 0.0, d2_n: float = 0.0) -> np.ndarray:
    """Ideal ``theta* = [k_21*, k_m2*, k_r21*, k_b*]`` (Assumptions 2-3), shape (6,)."""
    row1, b1 = _plant_row(a_1, b_1)
    row2, b2 = _plant_row(a_2, b_2)
    k_21 = (row1 - row2) / b2
    k_m2 = (config.a_m[1] - row1) / b2
    return np.array([k_21[0], k_21[1], k_m2[0], k_m2[1], b1 / b2, (b1 * d1_n - b2 * d2_n) / b2])


class _AdaptiveLaw:
    """Shared core: ``u = sat(theta^T phi)``, ``theta' = -Gamma phi (B_m^T P e)`` + guards."""

    names: tuple[str, ...] = ()

    def __init__(self, config: AdaptiveConfig, theta0=None, prior=None, effectiveness=None) -> None:
        self.config = config
        self.effectiveness = effectiveness
        n = len(self.names)
        self._pb = config.p @ config.b_m  # P B_m, shape (2,)
        if isinstance(config.gamma, Mapping):
            fallback = float(config.gamma.get("default", 1.0))
            gam = np.array([float(config.gamma.get(k, fallback)) for k in self.names])
        else:
            gam = np.atleast_1d(np.asarray(config.gamma, dtype=float))
        if gam.size == 1:
            gam = np.full(n, float(gam[0]))
        if gam.shape != (n,):
            raise ValueError(f"gamma needs 1 or {n} elements ({', '.join(self.names)})")
        gam = gam.copy()
        if not config.bias:
            gam[-1] = 0.0
        self._gamma = gam
        theta = np.zeros(n) if theta0 is None else np.asarray(theta0, dtype=float).copy()
        if theta.shape != (n,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta0 must be {n} finite values ({', '.join(self.names)})")
        self.theta = theta
        ref = theta.copy() if prior is None else np.asarray(prior, dtype=float).copy()
        if ref.shape != (n,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"prior must be {n} finite values ({', '.join(self.names)})")
        self.theta_ref = ref
        # the composite law (effectiveness given): the gains are the prior's scheduled on the estimated
        # effectiveness plus what the gradient learned, theta = prior / lambda + delta
        self._base = ref[:-1].tolist()
        self._delta = (theta[:-1] - ref[:-1]).tolist()
        self.rejected_count = 0
        self.saturated = False
        self.last_output_n = 0.0
        self._last_e = (0.0, 0.0)
        self._last_phi = [0.0] * (n - 1) + [1.0]
        self._norm_of: np.ndarray | None = None  # the theta whose norm _norm is
        self._norm = 0.0
        # the per-sample arithmetic runs on Python floats (a few scalars: numpy's per-call cost
        # dominated the law); elementwise it is numpy's arithmetic, the sums are taken in order
        self._gamma_list = gam.tolist()
        self._neg_gamma = (-gam).tolist()
        self._gamma_inv_list = [1.0 / g if g > 0.0 else 0.0 for g in gam[:-1].tolist()]  # projection's weights
        self._pb0, self._pb1 = (float(v) for v in self._pb)

    @property
    def last_error(self) -> np.ndarray:
        """Tracking error ``e`` of the last accepted sample, shape (2,) [m/s, m/s^2]."""
        return np.array(self._last_e)

    @property
    def gains(self) -> dict[str, float]:
        """Current adaptive parameters by name."""
        return {k: float(v) for k, v in zip(self.names, self.theta, strict=True)}

    @property
    def gain_norm(self) -> float:
        """Euclidean norm of the parameter vector (computed once per new ``theta``)."""
        theta = self.theta
        if self._norm_of is not theta:
            total = 0.0
            for v in theta.tolist():
                total += v * v
            self._norm_of, self._norm = theta, math.sqrt(total)
        return self._norm

    def prior_distance(self) -> float:
        """Distance of the gains (bias excluded) from the prior in the projection's metric:
        ``sqrt((theta - theta_ref)^T Gamma^-1 (theta - theta_ref))`` (parameters with gamma 0 count 0)."""
        total = 0.0
        for t_i, r_i, w_i in zip(self.theta.tolist()[:-1], self.theta_ref.tolist()[:-1], self._gamma_inv_list,
                                 strict=True):
            total += (t_i - r_i) * w_i * (t_i - r_i)
        return math.sqrt(total)

    def _advance(self, phi: list[float], e0: float, e1: float, dt_s: float, vz_mps: float) -> float:
        """Output for regressor ``phi`` and error ``e = [e0, e1]`` and one step of the adaptive law
        (and of the effectiveness estimate, on the output and the own ``vz_mps``).

        Python floats throughout (overflow gives ``inf``/``nan`` silently, caught by the
        finiteness checks); the dot products are summed in index order.
        """
        est = self.effectiveness
        if est is None:
            return self._gradient_step(phi, e0, e1, dt_s)
        self._schedule(est.value)
        u = self._gradient_step(phi, e0, e1, dt_s)
        self._delta = [t_i - b_i for t_i, b_i in zip(self.theta.tolist()[:-1], self._scheduled, strict=False)]
        est.update(u, vz_mps)
        return u

    def _schedule(self, lam: float) -> None:
        """The composite law's gains at the effectiveness ``lam``: prior / lam + delta (the bias as it is)."""
        base = [b_i / lam for b_i in self._base]
        self._scheduled = base
        theta = self.theta.tolist()
        self.theta = np.array([*(b_i + d_i for b_i, d_i in zip(base, self._delta, strict=True)), theta[-1]])
        ref = self.theta_ref.tolist()
        self.theta_ref = np.array([*base, ref[-1]])

    @property
    def effectiveness_value(self) -> float:
        """The estimated control effectiveness (1 without the composite law)."""
        return self.effectiveness.value if self.effectiveness is not None else 1.0

    def _gradient_step(self, phi: list[float], e0: float, e1: float, dt_s: float) -> float:
        cfg = self.config
        theta = self.theta.tolist()
        u_unsat = 0.0
        for t_i, p_i in zip(theta, phi, strict=True):
            u_unsat += t_i * p_i
        if not math.isfinite(u_unsat):
            return self._reject()
        u = min(max(u_unsat, cfg.u_min_n), cfg.u_max_n)
        s = self._pb0 * e0 + self._pb1 * e1  # B_m^T P e
        self.saturated = u != u_unsat
        # du from the update is -dt s sum(gamma phi^2): sign -s
        frozen = (u_unsat >= cfg.u_max_n and s < 0.0) or (u_unsat <= cfg.u_min_n and s > 0.0)
        if not frozen:
            guard = cfg.guard
            if guard == "dead_zone":
                s = math.copysign(max(0.0, abs(s) - cfg.dead_zone), s)
            dtheta = [g_i * p_i * s for g_i, p_i in zip(self._neg_gamma, phi, strict=True)]
            if guard == "sigma" or guard == "e_mod":
                k = cfg.sigma if guard == "sigma" else cfg.e_mod * abs(s)
                dtheta = [d_i - k * g_i * (t_i - r_i) for d_i, g_i, t_i, r_i
                          in zip(dtheta, self._gamma_list, theta, self.theta_ref.tolist(), strict=True)]
            new = [t_i + dt_s * d_i for t_i, d_i in zip(theta, dtheta, strict=True)]
            if guard == "projection":
                new = self._project(new)
            total = 0.0
            for v in new:
                total += v * v
            if math.isfinite(total):  # all finite (conservative on overflow)
                self.theta = np.array(new)
                self._norm_of, self._norm = self.theta, math.sqrt(total)
        self.last_output_n = u
        self._last_e = (e0, e1)
        self._last_phi = phi
        return u

    def _project(self, theta: list[float]) -> list[float]:
        """``theta`` projected onto the guard's set: ellipsoid on the gains, range on the bias.

        Python floats (an overflow gives ``inf``/``nan``, rejected by the caller's check).
        """
        cfg = self.config
        ref = self.theta_ref.tolist()[:-1]
        d = [t_i - r_i for t_i, r_i in zip(theta[:-1], ref, strict=True)]
        radius2 = 0.0
        for d_i, w_i in zip(d, self._gamma_inv_list, strict=True):
            radius2 += d_i * (w_i * d_i)
        radius = math.sqrt(radius2)  # radius2 >= 0 or nan: the weights are >= 0
        if radius > cfg.theta_max:
            k = cfg.theta_max / radius
            theta = [r_i + d_i * k for r_i, d_i in zip(ref, d, strict=True)] + theta[-1:]
        theta[-1] = min(max(theta[-1], cfg.u_min_n), cfg.u_max_n)
        return theta

    def _reject(self) -> float:
        self.rejected_count += 1
        return self.last_output_n

    def reset_bias(self, u0_n: float, phi=None) -> None:
        """Bumpless transfer: set ``k_b`` so that the output at the last regressor equals ``u0``."""
        if not math.isfinite(u0_n):
            raise ValueError(f"u0_n must be finite, got {u0_n!r}")
        phi = np.array(self._last_phi) if phi is None else phi
        self.theta[-1] = u0_n - float(self.theta[:-1] @ phi[:-1])
        self._norm_of = None
        self.theta_ref[-1] = self.theta[-1]  # the guards' prior for the bias: the hover just left
        self.last_output_n = min(max(u0_n, self.config.u_min_n), self.config.u_max_n)


_FLOAT64 = np.dtype(np.float64)


def _finite_pair(x) -> tuple[float, float] | None:
    """``x`` (shape (2,)) as two finite floats, or None."""
    if type(x) is tuple and len(x) == 2 and type(x[0]) is float and type(x[1]) is float:  # the core's, a message's
        a, b = x
    elif type(x) is np.ndarray and x.dtype is _FLOAT64 and x.shape == (2,):  # the estimator's state
        a, b = x.tolist()
    else:
        try:
            v = np.asarray(x, dtype=float).ravel()
        except (TypeError, ValueError):
            return None
        if v.shape != (2,):
            return None
        a, b = v.tolist()
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    return a, b


def _finite_scalar(a, b) -> bool:
    """Both ``a`` and ``b`` convert to finite floats."""
    if isinstance(a, float) and isinstance(b, float):  # the usual case, without conversions
        return math.isfinite(a) and math.isfinite(b)
    values = (a, b)
    try:
        return all(math.isfinite(float(v)) for v in values)
    except (TypeError, ValueError):
        return False


class LeaderFollowerLaw(_AdaptiveLaw):
    """Follower that hears the leader: eq. 6a (Lyapunov-consistent form) + adaptive laws k1s.

    Parameters
    ----------
    config : AdaptiveConfig
        Reference model, gains, guard, saturation.
    theta0 : array_like, shape (4,), optional
        Initial ``[k_x_vz, k_x_az, k_r, k_b]``; zeros by default (see
        :func:`leader_follower_matching_gains` for a nominal-model start).
    prior : array_like, shape (4,), optional
        The drift guards' prior ``theta_ref`` (the nominal model's matching gains); ``theta0`` by default.

    Attributes
    ----------
    theta : ndarray, shape (4,)
        Current parameters.
    theta_ref : ndarray, shape (4,)
        Prior of the drift guards: ``prior``, with the bias replaced at each :meth:`reset_bias`.
    rejected_count : int
        ``step`` calls rejected because of non-finite input.
    saturated : bool
        Whether the last output was clipped.
    """

    names = _LF_NAMES

    def regressor(self, x1, r: float) -> np.ndarray:
        """``phi = [v_z, a_z, r, 1]``."""
        return np.array(self._phi(float(x1[0]), float(x1[1]), float(r)))

    @staticmethod
    def _phi(vz: float, az: float, r: float) -> list[float]:
        return [vz, az, r, 1.0]

    def step(self, x1, x_m, r: float, dt_s: float) -> float:
        """One control sample.

        Parameters
        ----------
        x1 : array_like, shape (2,)
            Own state ``[v_z, a_z]`` [m/s, m/s^2], NED.
        x_m : array_like, shape (2,)
            Leader's broadcast state (same estimator), the reference-model state of eq. 6a.
        r : float
            Reference [m/s].
        dt_s : float
            Sample time [s] (integration step of the adaptive ODE).

        Returns
        -------
        float
            ``dF_z`` [N]; always finite (last good output if input is rejected).
        """
        x1v, xmv = _finite_pair(x1), _finite_pair(x_m)
        if x1v is None or xmv is None or not _finite_scalar(r, dt_s) or dt_s <= 0.0:
            return self._reject()
        vz, az = x1v
        return self._advance(self._phi(vz, az, float(r)), vz - xmv[0], az - xmv[1], float(dt_s), vz)

    def reset_bias(self, u0_n: float, x1=None, r: float | None = None) -> None:
        """Set ``k_b`` so the output at state ``x1`` and reference ``r`` equals ``u0_n`` [N]; with
        neither given, at the last accepted sample's regressor (ValueError with one of them)."""
        if x1 is not None and r is not None:
            super().reset_bias(u0_n, self.regressor(x1, r))
        elif x1 is None and r is None:
            super().reset_bias(u0_n)
        else:
            raise ValueError("reset_bias needs both x1 and r, or neither")


class FollowerFollowerLaw(_AdaptiveLaw):
    """Follower that hears another follower: eq. 10 (Lyapunov-consistent form) + eq. 11.

    Parameters
    ----------
    config : AdaptiveConfig
    theta0 : array_like, shape (6,), optional
        Initial ``[k_21_vz, k_21_az, k_m2_vz, k_m2_az, k_r21, k_b]``; zeros by default.
    prior : array_like, shape (6,), optional
        The drift guards' prior ``theta_ref``; ``theta0`` by default.
    """

    names = _FF_NAMES

    def regressor(self, x2, x1, u1: float) -> np.ndarray:
        """``phi = [x2, x2 - x1, u1, 1]``."""
        return np.array(self._phi(float(x2[0]), float(x2[1]), float(x1[0]), float(x1[1]), float(u1)))

    @staticmethod
    def _phi(vz: float, az: float, vz1: float, az1: float, u1: float) -> list[float]:
        return [vz, az, vz - vz1, az - az1, u1, 1.0]

    def step(self, x2, x1, u1_n: float, dt_s: float) -> float:
        """One control sample.

        Parameters
        ----------
        x2 : array_like, shape (2,)
            Own state ``[v_z, a_z]``, NED.
        x1 : array_like, shape (2,)
            In-neighbour's broadcast state.
        u1_n : float
            In-neighbour's broadcast control ``dF_z`` [N].
        dt_s : float
            Sample time [s].

        Returns
        -------
        float
            ``dF_z`` [N]; always finite.
        """
        x2v, x1v = _finite_pair(x2), _finite_pair(x1)
        if x2v is None or x1v is None or not _finite_scalar(u1_n, dt_s) or dt_s <= 0.0:
            return self._reject()
        phi = self._phi(*x2v, *x1v, float(u1_n))
        return self._advance(phi, phi[2], phi[3], float(dt_s), phi[0])

    def reset_bias(self, u0_n: float, x2=None, x1=None, u1_n: float | None = None) -> None:
        """Set ``k_b`` so the output at ``(x2, x1, u1)`` equals ``u0_n`` [N]; with none of them given,
        at the last accepted sample's regressor (ValueError with some of them)."""
        if x2 is not None and x1 is not None and u1_n is not None:
            super().reset_bias(u0_n, self.regressor(x2, x1, u1_n))
        elif x2 is None and x1 is None and u1_n is None:
            super().reset_bias(u0_n)
        else:
            raise ValueError("reset_bias needs all of x2, x1 and u1_n, or none")
