"""Leader PID design: model order reduction + loop shaping (paper Sec. "Baseline PID Controller").

Steps (all pure functions):

1. :func:`reduce_model` -- approximate ``G(s) = e^{-tau s} N(s)/D(s)`` by
   ``G_red(s) = mu_red e^{-tau_red s} / s`` matching the magnitude at ``w1`` (eq. 19) and the phase
   at ``w2`` (eq. 20).
2. :func:`loop_shaping_gains` -- ``tau1 = 1/(a w_c)``, ``tau2 = 1/(b w_c)``, ``mu = w_c / tau1``,
   then eq. 28: ``ki = mu/mu_red``, ``kp = (tau1 + tau2) ki - ki tau_f``,
   ``kd = tau1 tau2 ki - kp tau_f``.  These make ``R(s) = kp + ki/s + kd s/(tau_f s + 1)`` equal
   *exactly* ``ki (1 + tau1 s)(1 + tau2 s) / (s (tau_f s + 1))`` (eq. ``eq:PID``b).  With
   ``L_red = R G_red`` one has ``|L_red(j w_c)| ~ ki mu_red tau1 / w_c = mu tau1 / w_c = 1``, so the
   printed recipe is self-consistent for the *reduced* model; the crossover of the *full* model
   differs because the reduction is matched at ``w1 = w2 = 10`` rad/s, not at ``w_c``.
3. :func:`loop_margins` -- gain margin, phase margin and crossovers of ``R(s) G(s)`` with the full
   model, evaluated on a dense logarithmic frequency grid with the **exact** delay
   ``e^{-j w tau}`` (no Pade), crossings refined with Brent's method.
4. :func:`fit_reference_model` -- fit a unit-DC-gain 2nd-order companion-form reference model
   ``(A_m, B_m)`` to the leader's closed-loop step response (delay via Pade, order 3).
5. :func:`check_design` -- refuse a design whose phase margin is below a minimum
   (:data:`DEFAULT_MIN_PHASE_MARGIN_DEG`) or whose closed loop is unstable.

Generalization beyond the paper's model (``docs/control.md``, "Designs from other models"):
the printed recipe assumes a plant that behaves like ``mu e^{-tau s}/s`` at ``w1 = w2 = 10``
rad/s = 2 ``w_c``.  Here ``w1``, ``w2`` default to ``2 w_c`` (the paper's ratio, so its numbers are
unchanged), and ``method='crossover'`` sets ``ki`` so that ``|R G(j w_c)| = 1`` on the *full*
model (same zeros, filter and factorization), which needs no reduction and so also designs for
plants whose phase at ``w2`` is above -90 deg (no integrator-plus-delay equivalent).

Units: frequencies [rad/s], times [s], ``G`` maps ``F_z`` [N] to ``v_z`` [m/s] (NED).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

__all__ = [
    "DEFAULT_MIN_PHASE_MARGIN_DEG",
    "METHODS",
    "LoopMargins",
    "ReferenceModelFit",
    "TuningResult",
    "check_design",
    "closed_loop_poles",
    "companion_reference_model",
    "design_pid",
    "fit_reference_model",
    "freqresp",
    "loop_margins",
    "loop_shaping_gains",
    "pid_freqresp",
    "reduce_model",
]


#: Smallest phase margin a design may have unless the caller lowers it [deg].
DEFAULT_MIN_PHASE_MARGIN_DEG = 45.0
#: Design methods of :func:`design_pid`.
METHODS = ("paper", "crossover")


def freqresp(num, den, delay_s: float, w_rps) -> np.ndarray:
    """Complex response of ``e^{-delay s} N(s)/D(s)`` at ``s = j w``.

    Parameters
    ----------
    num, den : array_like
        Polynomial coefficients, highest power first.
    delay_s : float
        Input/output delay [s].
    w_rps : float or array_like
        Frequencies [rad/s].

    Returns
    -------
    ndarray of complex
        Same shape as ``w_rps``.
    """
    w = np.asarray(w_rps, dtype=float)
    s = 1j * w
    return np.polyval(num, s) / np.polyval(den, s) * np.exp(-s * delay_s)


def _unwrapped_phase(num, den, delay_s: float, w_rps: float) -> float:
    """Phase [rad] at ``w_rps`` continued from 0+ (rational part) plus ``-w delay``."""
    grid = np.geomspace(min(1e-4, w_rps / 10.0), w_rps, 4000)
    phase = np.unwrap(np.angle(freqresp(num, den, 0.0, grid)))
    return float(phase[-1] - w_rps * delay_s)


def reduce_model(num, den, delay_s: float, w1_rps: float = 10.0,
                 w2_rps: float = 10.0) -> tuple[float, float]:
    """Reduce ``G`` to ``mu_red e^{-tau_red s}/s`` (paper eqs. 19-20).

    Parameters
    ----------
    num, den : array_like
        Full model ``N(s)/D(s)`` (highest power first), ``F_z`` [N] -> ``v_z`` [m/s].
    delay_s : float
        Full model delay [s].
    w1_rps : float
        Magnitude-match frequency [rad/s]: ``mu_red / w1 = |G(j w1)|`` (eq. 19).
    w2_rps : float
        Phase-match frequency [rad/s]: ``-pi/2 - w2 tau_red = angle G(j w2)`` (eq. 20), with the
        phase of ``G`` unwrapped continuously from low frequency.

    Returns
    -------
    mu_red : float
        Gain of the reduced integrator model [m/(N s^2)].
    tau_red : float
        Equivalent delay [s].

    Raises
    ------
    ValueError
        If the phase at ``w2`` is above -90 deg (no non-negative equivalent delay exists).
    """
    mu_red = float(w1_rps * abs(freqresp(num, den, delay_s, w1_rps)))
    phase = _unwrapped_phase(num, den, delay_s, w2_rps)
    tau_red = (-math.pi / 2.0 - phase) / w2_rps
    if tau_red < 0.0:
        raise ValueError(
            f"phase of G at w2={w2_rps} rad/s is {math.degrees(phase):.1f} deg > -90 deg: "
            "an integrator-plus-delay model cannot match it"
        )
    return mu_red, float(tau_red)


def loop_shaping_gains(mu_red: float, w_c_rps: float = 5.0, a: float = 0.1, b: float = 4.0,
                       tau_f_s: float = 0.022) -> dict[str, float]:
    """PID gains by loop shaping on the reduced model (paper eq. 28).

    Parameters
    ----------
    mu_red : float
        Reduced model gain [m/(N s^2)].
    w_c_rps : float
        Desired crossover ``w_c^d`` [rad/s].
    a, b : float
        Zero placement hyper-parameters: ``tau1 = 1/(a w_c)`` (low-frequency zero),
        ``tau2 = 1/(b w_c)`` (zero above crossover).
    tau_f_s : float
        Derivative filter time constant [s].

    Returns
    -------
    dict
        ``kp`` [N s/m], ``ki`` [N/m], ``kd`` [N s^2/m], ``tau1_s``, ``tau2_s`` [s] and
        ``mu`` [1/s^2] (``= w_c / tau1``, the gain ``ki mu_red`` of the open loop).
    """
    if not (mu_red > 0.0 and w_c_rps > 0.0 and a > 0.0 and b > 0.0 and tau_f_s >= 0.0):
        raise ValueError("mu_red, w_c, a, b must be > 0 and tau_f >= 0")
    tau1 = 1.0 / (a * w_c_rps)
    tau2 = 1.0 / (b * w_c_rps)
    mu = w_c_rps / tau1
    ki = mu / mu_red
    kp = (tau1 + tau2) * ki - ki * tau_f_s
    kd = tau1 * tau2 * ki - kp * tau_f_s
    return {"kp": kp, "ki": ki, "kd": kd, "tau1_s": tau1, "tau2_s": tau2, "mu": mu}


def pid_freqresp(kp: float, ki: float, kd: float, tau_f_s: float, w_rps) -> np.ndarray:
    """Complex response of ``kp + ki/s + kd s/(tau_f s + 1)`` at ``s = j w``."""
    s = 1j * np.asarray(w_rps, dtype=float)
    return kp + ki / s + kd * s / (tau_f_s * s + 1.0)


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of an open loop ``L(j w)``.

    Attributes
    ----------
    gain_margin : float
        Smallest ``1/|L|`` at a phase crossover (-180 deg mod 360); ``inf`` if none.
    gain_margin_db : float
        ``20 log10(gain_margin)``.
    phase_margin_deg : float
        Smallest ``180 + angle L`` [deg] over gain crossovers (``|L| = 1``); ``inf`` if none.
    w_gain_crossover_rps : float
        Gain crossover frequency of the phase margin [rad/s] (``nan`` if none).
    w_phase_crossover_rps : float
        Phase crossover frequency of the gain margin [rad/s] (``nan`` if none).
    delay_margin_s : float
        Extra delay that would destabilize the loop, ``PM / w_gc`` [s].
    method : str
        How the delay was evaluated.
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    w_gain_crossover_rps: float
    w_phase_crossover_rps: float
    delay_margin_s: float
    method: str = "frequency grid 1e-3..1e3 rad/s, exact delay exp(-j w tau), Brent refinement"


def loop_margins(num, den, delay_s: float, kp: float, ki: float, kd: float,
                 tau_f_s: float, w_min_rps: float = 1e-3, w_max_rps: float = 1e3,
                 n_points: int = 20000) -> LoopMargins:
    """Margins of ``L = R_PID(s) e^{-delay s} N(s)/D(s)`` (exact delay on a frequency grid).

    Parameters
    ----------
    num, den, delay_s
        Plant as in :func:`freqresp`.
    kp, ki, kd, tau_f_s
        PID gains.
    w_min_rps, w_max_rps, n_points
        Logarithmic evaluation grid.

    Returns
    -------
    LoopMargins
    """
    w = np.geomspace(w_min_rps, w_max_rps, n_points)

    def loop(wv):
        return pid_freqresp(kp, ki, kd, tau_f_s, wv) * freqresp(num, den, 0.0, wv)

    rational_phase = np.unwrap(np.angle(loop(w)))

    def phase_at(wv: float) -> float:
        # continuous phase: interpolate the unwrapped rational phase (smooth), exact delay term
        base = np.interp(wv, w, rational_phase)
        raw = float(np.angle(loop(wv)))
        base += (raw - base + math.pi) % (2 * math.pi) - math.pi
        return base - wv * delay_s

    mag = np.abs(loop(w))
    phase = rational_phase - w * delay_s

    def mag_minus_one(wv: float) -> float:
        return math.log(abs(complex(loop(wv))))

    pm, w_gc = math.inf, math.nan
    for i in np.nonzero(np.diff(np.sign(np.log(mag))))[0]:
        wc = optimize.brentq(mag_minus_one, w[i], w[i + 1], xtol=1e-12)
        margin = math.degrees(phase_at(wc)) + 180.0
        margin = (margin + 180.0) % 360.0 - 180.0
        if margin < pm:
            pm, w_gc = margin, wc

    gm, w_pc = math.inf, math.nan
    shifted = (phase + math.pi) / (2 * math.pi)  # integer where phase = -pi mod 2pi
    k = np.floor(shifted)
    for i in np.nonzero(np.diff(k))[0]:
        target = -math.pi + 2 * math.pi * max(k[i], k[i + 1])

        def phase_minus_target(wv: float, target=target) -> float:
            return phase_at(wv) - target

        try:
            wp = optimize.brentq(phase_minus_target, w[i], w[i + 1], xtol=1e-12)
        except ValueError:
            continue
        g = 1.0 / abs(complex(loop(wp)))
        if g < gm:
            gm, w_pc = g, wp
    gm_db = 20.0 * math.log10(gm) if math.isfinite(gm) else math.inf
    delay_margin = math.radians(pm) / w_gc if math.isfinite(pm) and w_gc > 0 else math.inf
    return LoopMargins(gm, gm_db, pm, float(w_gc), float(w_pc), delay_margin)


@dataclass(frozen=True)
class ReferenceModelFit:
    """Unit-DC-gain 2nd-order reference model ``x_m' = A_m x_m + B_m r`` (eq. 2).

    Companion form for the state ``x = [v_z, a_z]``::

        A_m = [[0, 1], [-wn^2, -2 zeta wn]],   B_m = [0, wn^2]

    Attributes
    ----------
    wn_rps : float
        Natural frequency [rad/s].
    zeta : float
        Damping ratio [-].
    a_m : ndarray, shape (2, 2)
    b_m : ndarray, shape (2,)
    rms_fit_error : float
        RMS difference between the leader's closed-loop unit step response and the model's [-].
    """

    wn_rps: float
    zeta: float
    a_m: np.ndarray
    b_m: np.ndarray
    rms_fit_error: float


def companion_reference_model(wn_rps: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_m, B_m)`` of the unit-DC-gain 2nd-order model, shapes (2, 2) and (2,)."""
    a_m = np.array([[0.0, 1.0], [-wn_rps**2, -2.0 * zeta * wn_rps]])
    b_m = np.array([0.0, wn_rps**2])
    return a_m, b_m


def _second_order_step(wn: float, zeta: float, t: np.ndarray) -> np.ndarray:
    import control as ct

    sys = ct.tf([wn**2], [1.0, 2 * zeta * wn, wn**2])
    return ct.step_response(sys, T=t).outputs.ravel()


def closed_loop_step(num, den, delay_s: float, kp: float, ki: float, kd: float, tau_f_s: float,
                     horizon_s: float = 4.0, n_points: int = 801) -> tuple[np.ndarray, np.ndarray]:
    """Unit step response of the leader's v_z loop ``L/(1+L)``, ``L = R_PID G`` (continuous, the
    delay as a 3rd-order Pade approximant).

    Returns
    -------
    t, y : ndarray, shape (n_points,)
        Time [s] and response [-] (a unit step of the v_z reference).
    """
    import control as ct

    s = ct.tf("s")
    pid = kp + ki / s + kd * s / (tau_f_s * s + 1)
    plant = ct.tf(list(num), list(den))
    if delay_s > 0:
        pn, pd = ct.pade(delay_s, 3)
        plant = plant * ct.tf(pn, pd)
    closed = ct.feedback(pid * plant, 1)
    t = np.linspace(0.0, horizon_s, n_points)
    return t, ct.step_response(closed, T=t).outputs.ravel()


def step_prediction(t: np.ndarray, y: np.ndarray, band: float = 0.1) -> tuple[float, float]:
    """Overshoot [%] and settling time [s] (last exit from ``1 +- band``) of a unit step response,
    the definitions the flight summaries use (:func:`swarmctl.report.step_metrics`)."""
    overshoot = max(0.0, float(np.max(y)) - 1.0) * 100.0
    outside = np.flatnonzero(np.abs(y - 1.0) > band)
    settling = 0.0 if len(outside) == 0 else float(t[min(outside[-1] + 1, len(t) - 1)])
    return overshoot, settling


def fit_reference_model(num, den, delay_s: float, kp: float, ki: float, kd: float,
                        tau_f_s: float, horizon_s: float = 4.0) -> ReferenceModelFit:
    """Fit ``(wn, zeta)`` to the step response of the leader's closed loop ``L/(1+L)``
    (:func:`closed_loop_step`); a least-squares fit of the unit step response over ``[0, horizon_s]``.
    """
    t, y = closed_loop_step(num, den, delay_s, kp, ki, kd, tau_f_s, horizon_s)

    def resid(p):
        return _second_order_step(p[0], p[1], t) - y

    sol = optimize.least_squares(resid, x0=[5.0, 0.7], bounds=([0.1, 0.05], [200.0, 3.0]))
    wn, zeta = (float(v) for v in sol.x)
    a_m, b_m = companion_reference_model(wn, zeta)
    rms = float(np.sqrt(np.mean(resid(sol.x) ** 2)))
    return ReferenceModelFit(wn, zeta, a_m, b_m, rms)


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`design_pid`.

    Attributes
    ----------
    mu_red : float
        Reduced model gain [m/(N s^2)] (eq. 19); ``nan`` when no reduction exists
        (method ``crossover`` on a plant whose phase at ``w2`` is above -90 deg).
    tau_red : float
        Reduced model delay [s] (eq. 20); ``nan`` likewise.
    kp, ki, kd : float
        PID gains (eq. 28) [N s/m, N/m, N s^2/m].
    tau_f : float
        Derivative filter time constant [s].
    tau1_s, tau2_s : float
        Controller zeros' time constants [s].
    mu : float
        Open-loop gain ``ki mu_red`` [1/s^2] (``w_c / tau1`` with method ``paper``; ``nan`` without
        a reduction).
    margins : LoopMargins
        Achieved margins of PID x full model (with delay).
    margins_reduced : LoopMargins or None
        Margins of PID x reduced model (what the paper's recipe designs for); None without a
        reduction.
    design : dict
        Hyper-parameters used (``w1``, ``w2``, ``w_c``, ``a``, ``b``, ``tau_f``, ``method``).
    """

    mu_red: float
    tau_red: float
    kp: float
    ki: float
    kd: float
    tau_f: float
    tau1_s: float
    tau2_s: float
    mu: float
    margins: LoopMargins
    margins_reduced: LoopMargins | None
    design: dict


def design_pid(num, den, delay_s: float, w1: float | None = None, w2: float | None = None,
               w_c: float = 5.0, a: float = 0.1, b: float = 4.0, tau_f: float = 0.022,
               method: str = "paper") -> TuningResult:
    """Full recipe: reduction (eqs. 19-20), loop shaping (eq. 28), achieved margins.

    Parameters
    ----------
    num, den : array_like
        Full model ``F_z`` [N] -> ``v_z`` [m/s] (highest power first), any order.
    delay_s : float
        Model delay [s].
    w1, w2 : float, optional
        Magnitude- and phase-match frequencies of the reduction [rad/s]; default ``2 w_c``
        (the paper: 10 rad/s for ``w_c = 5``).
    w_c : float
        Desired crossover frequency [rad/s].
    a, b : float
        Zero placement hyper-parameters [-].
    tau_f : float
        Derivative filter time constant [s].
    method : {'paper', 'crossover'}
        ``paper``: ``ki = mu / mu_red`` with ``mu = w_c / tau1`` (eq. 28, the crossover is exact only
        for the reduced model).  ``crossover``: ``ki`` such that ``|R(j w_c) G(j w_c)| = 1`` on the
        full model with its delay; ``kp``, ``kd`` from eq. 28 with that ``ki``.

    Returns
    -------
    TuningResult

    Raises
    ------
    ValueError
        Unknown method, or method ``paper`` on a plant without an integrator-plus-delay
        reduction at ``w2``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    w1 = 2.0 * w_c if w1 is None else w1
    w2 = 2.0 * w_c if w2 is None else w2
    try:
        mu_red, tau_red = reduce_model(num, den, delay_s, w1, w2)
    except ValueError as err:
        if method == "paper":
            raise ValueError(f"{err} (design.method: crossover designs without the reduction)") from None
        mu_red, tau_red = math.nan, math.nan
    if method == "paper":
        g = loop_shaping_gains(mu_red, w_c, a, b, tau_f)
    else:
        unit = loop_shaping_gains(1.0, w_c, a, b, tau_f)  # ki = mu = w_c / tau1 for mu_red = 1
        zeros = pid_freqresp(unit["kp"], unit["ki"], unit["kd"], tau_f, w_c) / unit["ki"]
        ki = 1.0 / abs(complex(zeros * freqresp(num, den, delay_s, w_c)))
        g = {k: v * ki / unit["ki"] for k, v in unit.items() if k in ("kp", "ki", "kd")}
        g.update(tau1_s=unit["tau1_s"], tau2_s=unit["tau2_s"], mu=g["ki"] * mu_red)
    full = loop_margins(num, den, delay_s, g["kp"], g["ki"], g["kd"], tau_f)
    red = None if math.isnan(mu_red) else loop_margins([mu_red], [1.0, 0.0], tau_red, g["kp"], g["ki"],
                                                       g["kd"], tau_f)
    return TuningResult(
        mu_red=mu_red, tau_red=tau_red, kp=g["kp"], ki=g["ki"], kd=g["kd"], tau_f=tau_f,
        tau1_s=g["tau1_s"], tau2_s=g["tau2_s"], mu=g["mu"], margins=full, margins_reduced=red,
        design={"w1": w1, "w2": w2, "w_c": w_c, "a": a, "b": b, "tau_f": tau_f, "method": method},
    )


def closed_loop_poles(num, den, delay_s: float, kp: float, ki: float, kd: float, tau_f_s: float,
                      pade_order: int = 6) -> np.ndarray:
    """Poles [rad/s] of ``R G / (1 + R G)``, the delay as a Pade approximant of ``pade_order``."""
    import control as ct

    s = ct.tf("s")
    pid = kp + ki / s + kd * s / (tau_f_s * s + 1)
    plant = ct.tf(list(num), list(den))
    if delay_s > 0:
        pn, pd = ct.pade(delay_s, pade_order)
        plant = plant * ct.tf(pn, pd)
    return np.asarray(ct.feedback(pid * plant, 1).poles())


def check_design(num, den, delay_s: float, res: TuningResult,
                 min_phase_margin_deg: float = DEFAULT_MIN_PHASE_MARGIN_DEG) -> list[str]:
    """Why a design must be refused (empty when it may fly).

    Parameters
    ----------
    num, den, delay_s
        The full model the design is for.
    res : TuningResult
    min_phase_margin_deg : float
        Smallest acceptable phase margin [deg].

    Returns
    -------
    list of str
        One sentence per problem, naming the margin: no gain crossover, a phase margin below
        the minimum, or an unstable closed loop (Pade-6 delay; catches open-loop-unstable
        models whose Bode margins mislead).
    """
    problems = []
    pm = res.margins.phase_margin_deg
    if not math.isfinite(pm):
        problems.append("no gain crossover: |R G| never crosses 1, the phase margin is undefined")
    elif pm < min_phase_margin_deg:
        problems.append(f"phase margin {pm:.1f} deg is below the minimum {min_phase_margin_deg:g} deg "
                        f"(crossover {res.margins.w_gain_crossover_rps:.3g} rad/s)")
    poles = closed_loop_poles(num, den, delay_s, res.kp, res.ki, res.kd, res.tau_f)
    if np.any(poles.real >= 0):
        worst = poles[np.argmax(poles.real)]
        problems.append(f"closed loop unstable: pole {worst:.3g} rad/s (delay as Pade-6)")
    return problems
