"""Discrete PID against the continuous closed loop (python-control) and its safety features."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from scipy import linalg

from swarmctl.control.pid import PID, AltitudeCascade, PIDGains

NUM, DEN, DELAY = [0.319, 29.92], [1.0, 14.03, 3.099], 0.02
GAINS = PIDGains(kp=2.873, ki=1.4167, kd=0.07846, tau_f_s=0.022)


def zoh_plant(dt_s: float):
    ss = ct.tf2ss(NUM, DEN)
    n = ss.A.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = ss.A * dt_s
    big[:n, n:] = ss.B * dt_s
    e = linalg.expm(big)
    return e[:n, :n], e[:n, n], np.asarray(ss.C).ravel()


def discrete_step(pid: PID, dt_s: float, t_end_s: float, delay_s: float = DELAY) -> np.ndarray:
    ad, bd, c = zoh_plant(dt_s)
    x = np.zeros(ad.shape[0])
    lag = round(delay_s / dt_s)
    queue = [0.0] * lag
    n = round(t_end_s / dt_s)
    y = np.zeros(n)
    pid.step(0.0, 0.0, dt_s)  # at rest before the step (t < 0): the derivative sees the jump
    for k in range(n):
        y[k] = c @ x
        u = pid.step(1.0, y[k], dt_s)
        queue.append(u)
        x = ad @ x + bd * queue.pop(0)
    return y


@pytest.mark.parametrize("on_measurement", [False, True])
def test_step_response_matches_continuous_closed_loop(on_measurement):
    dt = 0.0005
    t_end = 3.0
    pid = PID(GAINS, derivative_on_measurement=on_measurement)
    y_d = discrete_step(pid, dt, t_end)
    s = ct.tf("s")
    g = GAINS
    r_pi = g.kp + g.ki / s
    r_d = g.kd * s / (g.tau_f_s * s + 1)
    pn, pd = ct.pade(DELAY, 6)
    plant = ct.tf(NUM, DEN) * ct.tf(pn, pd)
    closed = ct.feedback(plant, r_pi + r_d) * r_pi if on_measurement else ct.feedback((r_pi + r_d) * plant, 1)
    t = np.arange(len(y_d)) * dt
    y_c = ct.step_response(closed, T=t).outputs.ravel()
    # stated tolerance: 0.5 % of the unit step (ZOH + sampling of a 2 kHz loop, order-6 Pade
    # of the 20 ms delay); measured 0.11 % (error derivative) and 0.08 % (on measurement)
    assert np.max(np.abs(y_d - y_c)) < 0.005
    assert y_d[-1] == pytest.approx(1.0, abs=0.02)


def test_output_limits_and_clamping_anti_windup():
    lim = 0.5
    pid_c = PID(GAINS, u_min=-lim, u_max=lim, anti_windup="clamp")
    pid_n = PID(GAINS, u_min=-lim, u_max=lim, anti_windup="none")
    pid_b = PID(GAINS, u_min=-lim, u_max=lim, anti_windup="back_calculation")
    for _ in range(500):  # 10 s of large error: output saturated
        for p in (pid_c, pid_n, pid_b):
            u = p.step(1.0, 0.0, 0.02)
            assert -lim <= u <= lim
    assert pid_n.state.integral > 10.0  # wound up
    assert pid_c.state.integral <= lim + 1e-9
    assert pid_b.state.integral < 2.0
    # error reverses: anti-windup versions leave saturation at once, the naive one much later
    assert pid_c.step(0.0, 1.0, 0.02) < lim
    assert pid_b.step(0.0, 1.0, 0.02) < lim
    assert pid_n.step(0.0, 1.0, 0.02) == lim


def test_reset_is_bumpless():
    pid = PID(GAINS)
    pid.reset(u0=-1.3, reference=0.2, measurement=0.05)
    u = pid.step(0.2, 0.05, 0.02)
    assert u == pytest.approx(-1.3 + GAINS.ki * 0.02 * 0.15)
    pid.reset(u0=0.4)
    assert pid.step(0.0, 0.0, 0.02) == pytest.approx(0.4)


def test_non_finite_input_rejected():
    pid = PID(GAINS)
    u = pid.step(0.5, 0.0, 0.02)
    for args in ((math.nan, 0.0, 0.02), (0.5, math.inf, 0.02), (0.5, 0.0, 0.0), (0.5, 0.0, math.nan)):
        assert pid.step(*args) == u
    assert pid.rejected_count == 4


def test_derivative_on_measurement_has_no_kick():
    a = PID(GAINS)
    b = PID(GAINS, derivative_on_measurement=True)
    a.step(0.0, 0.0, 0.02)
    b.step(0.0, 0.0, 0.02)
    ua, ub = a.step(1.0, 0.0, 0.02), b.step(1.0, 0.0, 0.02)
    assert ub == pytest.approx(GAINS.kp + GAINS.ki * 0.02)
    assert ua > ub + 1.0


def test_invalid_configuration():
    with pytest.raises(ValueError):
        PIDGains(1.0, 1.0, 1.0, -0.1)
    with pytest.raises(ValueError):
        PID(GAINS, u_min=1.0, u_max=0.0)
    with pytest.raises(ValueError):
        PID(GAINS, anti_windup="magic")


def test_altitude_cascade_ned_signs_and_clip():
    casc = AltitudeCascade(PID(PIDGains(2.0, 0.0, 0.0)), kz_per_s=1.5, vz_limit_mps=0.8)
    # target 3 m below (NED +z): descend -> positive vz_ref, clipped, positive dF_z (less thrust)
    u = casc.step_altitude(z_ref_m=-2.0, z_m=-5.0, vz_mps=0.0, dt_s=0.02)
    assert casc.last_vz_ref_mps == pytest.approx(0.8)
    assert u == pytest.approx(1.6)
    u = casc.step_altitude(z_ref_m=-5.0, z_m=-4.9, vz_mps=0.0, dt_s=0.02)
    assert casc.last_vz_ref_mps == pytest.approx(-0.15)
    assert u < 0.0
    assert casc.step_velocity(0.3, 0.1, 0.02) == pytest.approx(0.4)


# ----------------------------------------------------------------------------- by hand
def test_three_steps_by_hand_backward_euler():
    g = PIDGains(kp=2.0, ki=3.0, kd=0.5, tau_f_s=0.1)
    pid = PID(g)
    h = 0.05
    # k = 1: e = 1, no previous signal -> no derivative kick; I = 3 * 0.05 * 1
    assert pid.step(1.0, 0.0, h) == pytest.approx(2.0 + 0.15, rel=1e-12)
    # k = 2: e = 0.6; D = (0.1 * 0 + 0.5 * (0.6 - 1)) / (0.1 + 0.05); I = 0.15 + 3 * 0.05 * 0.6
    d2 = 0.5 * -0.4 / 0.15
    i2 = 0.15 + 0.09
    assert pid.step(1.0, 0.4, h) == pytest.approx(2.0 * 0.6 + i2 + d2, rel=1e-12)
    # k = 3: e = 0.6 again: the filtered derivative decays, D = 0.1 * D_2 / 0.15
    d3 = 0.1 * d2 / 0.15
    assert pid.step(1.2, 0.6, h) == pytest.approx(1.2 + i2 + 0.09 + d3, rel=1e-12)
    assert (pid.state.integral, pid.state.derivative, pid.state.prev_signal) == pytest.approx((i2 + 0.09, d3, 0.6))


def test_unfiltered_derivative_and_derivative_on_measurement_by_hand():
    pid = PID(PIDGains(kp=0.0, ki=0.0, kd=0.2), derivative_on_measurement=True)
    pid.step(0.0, 0.1, 0.02)
    # derivative on -measurement: (-(0.3) - -(0.1)) * 0.2 / 0.02 = -2; the reference step is ignored
    assert pid.step(5.0, 0.3, 0.02) == pytest.approx(-2.0, rel=1e-12)
    assert pid.state.prev_signal == -0.3


def test_clamp_freezes_only_the_integration_that_deepens_saturation():
    g = PIDGains(kp=1.0, ki=10.0, kd=0.0)
    up = PID(g, u_min=-1.0, u_max=1.0)
    up.step(2.0, 0.0, 0.01)  # kp e = 2 > u_max: frozen, integral stays 0
    assert up.state.integral == 0.0 and up.state.last_output == 1.0
    down = PID(g, u_min=-1.0, u_max=1.0)
    down.step(-2.0, 0.0, 0.01)
    assert down.state.integral == 0.0 and down.state.last_output == -1.0
    # saturated high by a large integral, error now negative: integrating unwinds, so it goes on
    unwind = PID(g, u_min=-1.0, u_max=1.0)
    unwind.state.integral = 5.0
    u = unwind.step(0.0, 0.5, 0.01)  # unsat = -0.5 + 5 - 0.05 = 4.45
    assert unwind.state.integral == pytest.approx(5.0 - 0.05, rel=1e-12) and u == 1.0
    unwind_low = PID(g, u_min=-1.0, u_max=1.0)
    unwind_low.state.integral = -5.0
    unwind_low.step(0.5, 0.0, 0.01)
    assert unwind_low.state.integral == pytest.approx(-5.0 + 0.05, rel=1e-12)
    # exactly at the limit is not beyond it: integration continues
    below = PID(PIDGains(kp=1.0, ki=10.0, kd=0.0), u_min=-1.0, u_max=1.0)
    assert below.step(0.5, 0.0, 0.1) == 1.0  # 0.5 + 0.5 = 1.0 == u_max: not beyond, integrated
    assert below.state.integral == pytest.approx(0.5)
    neg = PID(PIDGains(kp=1.0, ki=10.0, kd=0.0), u_min=-1.0, u_max=1.0)
    assert neg.step(-0.5, 0.0, 0.1) == -1.0
    assert neg.state.integral == pytest.approx(-0.5)
    # a negative ki: "deeper" is the other sign of the error
    inv = PID(PIDGains(kp=-1.0, ki=-10.0, kd=0.0), u_min=-1.0, u_max=1.0)
    inv.step(-2.0, 0.0, 0.01)  # kp e = 2 > u_max, e ki = 20 > 0: frozen
    assert inv.state.integral == 0.0


def test_back_calculation_by_hand_and_its_default_gain():
    g = PIDGains(kp=2.0, ki=1.0, kd=0.0)
    pid = PID(g, u_min=-1.0, u_max=1.0, anti_windup="back_calculation", k_aw_per_s=4.0)
    u = pid.step(1.0, 0.0, 0.1)  # unsat = 2 + 0.1 = 2.1, u = 1; I = 0.1 + 4 * 0.1 * (1 - 2.1)
    assert u == 1.0 and pid.state.integral == pytest.approx(0.1 - 0.44, rel=1e-12)
    assert PID(g, anti_windup="back_calculation").k_aw_per_s == 0.5  # ki / kp
    assert PID(PIDGains(0.0, 1.0, 0.0)).k_aw_per_s == 1.0  # no kp: 1 / s
    assert PID(PIDGains(-1.0, 1.0, 0.0)).k_aw_per_s == 1.0
    free = PID(g, anti_windup="none", u_min=-1.0, u_max=1.0)
    free.step(1.0, 0.0, 0.1)
    assert free.state.integral == pytest.approx(0.1, rel=1e-12)  # no anti-windup at all


def test_defaults_are_unlimited_clamped_error_derivative():
    pid = PID(PIDGains(kp=1.0, ki=0.0, kd=0.0))
    assert (pid.u_min, pid.u_max, pid.derivative_on_measurement, pid.anti_windup) == (
        -math.inf, math.inf, False, "clamp")
    assert pid.step(1e9, 0.0, 0.01) == 1e9
    assert PIDGains(1.0, 2.0, 3.0).tau_f_s == 0.0


def test_rejected_steps_keep_every_state():
    pid = PID(PIDGains(1.0, 1.0, 1.0, 0.1))
    pid.step(0.5, 0.0, 0.02)
    before = (pid.state.integral, pid.state.derivative, pid.state.prev_signal, pid.state.last_output)
    for args in ((0.5, 0.0, -0.02), (-math.inf, 0.0, 0.02), (0.5, math.nan, 0.02), (0.5, 0.0, math.inf)):
        pid.step(*args)
    assert (pid.state.integral, pid.state.derivative, pid.state.prev_signal, pid.state.last_output) == before
    assert pid.rejected_count == 4


def test_reset_variants():
    pid = PID(PIDGains(kp=2.0, ki=0.0, kd=1.0, tau_f_s=0.0), u_min=-1.0, u_max=1.0, derivative_on_measurement=True)
    pid.step(0.0, 0.3, 0.02)
    pid.reset(u0=3.0)  # output limits apply to the reported output, the integrator holds u0
    assert pid.state.last_output == 1.0 and pid.state.integral == 3.0
    assert pid.state.derivative == 0.0 and math.isnan(pid.state.prev_signal)
    pid.reset(u0=-3.0, reference=0.2)  # only one of the two: a plain reset
    assert pid.state.integral == -3.0 and pid.state.last_output == -1.0 and math.isnan(pid.state.prev_signal)
    pid.reset(u0=0.5, measurement=0.1)
    assert pid.state.integral == 0.5 and math.isnan(pid.state.prev_signal)
    pid.reset(u0=0.5, reference=0.2, measurement=0.1)
    assert pid.state.integral == pytest.approx(0.5 - 2.0 * 0.1, rel=1e-12)
    assert pid.state.prev_signal == -0.1  # primed with the signal the derivative acts on
    assert pid.step(0.2, 0.1, 0.02) == pytest.approx(0.5, rel=1e-12)  # bumpless, no derivative kick
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^u0 must be finite, got"):
            pid.reset(u0=bad)
    PID(PIDGains(1.0, 1.0, 1.0)).reset()  # u0 defaults to 0


@pytest.mark.parametrize("name", ["kp", "ki", "kd", "tau_f_s"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_every_gain_must_be_finite(name, bad):
    kw = {"kp": 1.0, "ki": 1.0, "kd": 1.0, "tau_f_s": 0.0, name: bad}
    with pytest.raises(ValueError, match=rf"^PIDGains\.{name} must be finite, got"):
        PIDGains(**kw)


def test_configuration_messages():
    with pytest.raises(ValueError, match=r"^PIDGains\.tau_f_s must be >= 0, got -1e-09$"):
        PIDGains(1.0, 1.0, 1.0, -1e-9)
    with pytest.raises(ValueError, match=r"^need u_min < u_max, got 1\.0 >= 1\.0$"):
        PID(GAINS, u_min=1.0, u_max=1.0)
    with pytest.raises(ValueError,
                       match=r"^anti_windup must be one of \('none', 'clamp', 'back_calculation'\), got 'magic'$"):
        PID(GAINS, anti_windup="magic")
    PID(GAINS, anti_windup="none")


def test_altitude_cascade_holds_the_last_reference_on_bad_input_and_clips_both_ways():
    casc = AltitudeCascade(PID(PIDGains(1.0, 0.0, 0.0)), kz_per_s=2.0, vz_limit_mps=0.5)
    assert casc.step_altitude(-5.0, -2.0, 0.0, 0.02) == pytest.approx(-0.5)  # climb, clipped at -0.5
    assert casc.step_altitude(-2.1, -2.0, 0.0, 0.02) == pytest.approx(-0.2)  # inside the clip: kz e
    assert casc.step_altitude(math.nan, -2.0, 0.1, 0.02) == pytest.approx(-0.3)  # holds -0.2
    assert casc.step_altitude(-2.0, math.inf, 0.1, 0.02) == pytest.approx(-0.3)
    assert casc.last_vz_ref_mps == pytest.approx(-0.2)
    assert casc.step_velocity(0.3, 0.0, 0.02) == pytest.approx(0.3) and casc.last_vz_ref_mps == 0.3
    out = casc.step_velocity(math.nan, 0.0, 0.02)  # rejected by the PID: its last output
    assert out == pytest.approx(0.3) and casc.last_vz_ref_mps == 0.3
    default = AltitudeCascade(PID(PIDGains(1.0, 0.0, 0.0)))
    assert (default.kz_per_s, default.vz_limit_mps, default.last_vz_ref_mps) == (1.0, 1.0, 0.0)
    assert default.step_altitude(0.0, -3.0, 0.0, 0.02) == pytest.approx(1.0)  # clipped at +1


def test_clamp_details_by_hand():
    # saturated by the new integral increment only: frozen, and the output is recomputed from the
    # old integral, which is inside the limits again: 0.5 + 0.45 = 0.95
    pid = PID(PIDGains(kp=1.0, ki=10.0, kd=0.0), u_min=-1.0, u_max=1.0)
    pid.state.integral = 0.45
    assert pid.step(0.5, 0.0, 0.1) == pytest.approx(0.95, rel=1e-12)  # unsat 0.5 + 0.45 + 0.5 = 1.45
    assert pid.state.integral == 0.45
    # a small e * ki (0.5) deepening saturation is frozen too; the same pushing out of it is not
    small = PID(PIDGains(kp=1.0, ki=1.0, kd=0.0), u_min=-0.2, u_max=0.2)
    small.step(0.5, 0.0, 0.1)
    assert small.state.integral == 0.0
    unwind = PID(PIDGains(kp=1.0, ki=1.0, kd=0.0), u_min=-0.2, u_max=0.2)
    unwind.state.integral = -5.0
    unwind.step(0.5, 0.0, 0.1)  # unsat -4.45 < u_min, e ki = 0.5 > 0: unwinds
    assert unwind.state.integral == pytest.approx(-5.0 + 0.05, rel=1e-12)
    # no integral gain: saturation is harmless (nothing to freeze, no division by ki)
    p_only = PID(PIDGains(kp=1.0, ki=0.0, kd=0.0), u_min=-0.2, u_max=0.2)
    assert p_only.step(0.5, 0.0, 0.1) == 0.2 and p_only.step(-0.5, 0.0, 0.1) == -0.2


def test_back_calculation_gain_for_a_small_kp_and_reset_default():
    assert PID(PIDGains(0.5, 1.0, 0.0)).k_aw_per_s == 2.0  # ki / kp for any kp > 0
    pid = PID(PIDGains(1.0, 1.0, 0.0))
    pid.step(1.0, 0.0, 0.1)
    pid.reset()
    assert pid.state.integral == 0.0 and pid.state.last_output == 0.0
