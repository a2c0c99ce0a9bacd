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
