"""Fast simulator: the agents' own core on the lead's plant, whole graphs, delays, from the takeoff."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from swarm_configs import shipped_fast_controller
from swarmctl.config import FailsafeConfig
from swarmctl.control.dmrac import AdaptiveConfig
from swarmctl.control.pid import PIDGains
from swarmctl.control.reference import Constant, SquareWave
from swarmctl.control.tuning import design_pid
from swarmctl.report import step_metrics
from swarmctl.sim.battery import BatteryParams
from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams
from swarmctl.sim.truth import Truth

_RES = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
PID_GAINS = PIDGains(_RES.kp, _RES.ki, _RES.kd, _RES.tau_f)
#: The failsafes of a flight 100 m up (away from the floor, for long runs): the ceiling raised.
HIGH = FailsafeConfig(max_altitude_m=200.0)


def ctrl(**kw) -> ControllerParams:
    bias = kw.pop("bias", True)
    return ControllerParams(PID_GAINS, AdaptiveConfig.second_order(10.0, 0.8, bias=bias), **kw)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def chain(spread: float = 0.2, seed: int = 3) -> list[SimDrone]:
    rng = np.random.default_rng(seed)
    return [
        SimDrone("L", "leader"),
        SimDrone("F1", "follower", "L", PlantParams().with_spread(rng, spread)),
        SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.06).with_spread(rng, spread)),
    ]


def test_hover_start_holds_without_takeoff():
    """Nominal truth: the reported MPC_THR_HOVER (0.5) is the true hover thrust up to 4e-5."""
    res = simulate([SimDrone("L", "leader")], ctrl(), Constant(0.0), duration_s=5.0,
                   altitude_m=3.0)
    assert np.max(np.abs(res.vz)) < 1e-4  # measured 6.7e-5 m/s
    assert res.z[0, -1] == pytest.approx(-3.0, abs=1e-3)
    assert res.thrust_norm[0, 0] == pytest.approx(0.5, abs=1e-3)


def test_three_drone_chain_synchronizes_on_heterogeneous_plants():
    res = simulate(chain(), ctrl(), SquareWave(0.5, 4.0), loop_rate_hz=50.0, duration_s=60.0)
    lead = res.index("L")
    assert res.vz.shape == (3, len(res.t)) and int(res.in_profile[lead].sum()) == 3000
    assert [e[1] for e in res.ended.values()] == ["profile done after 60.0 s", "in-neighbour L is land",
                                                 "in-neighbour F1 is land"]
    n10 = 500
    # leader tracks the square wave (lag of a 6 rad/s loop only)
    assert rms(res.vz[lead, -n10:] - res.r[-n10:]) < 0.3  # transitions dominate
    for d in ("F1", "F2"):
        i = res.index(d)
        e = res.sync_error_neighbour[i]
        assert rms(e[-n10:]) < 0.03  # m/s against 1 m/s steps
        assert rms(e[-n10:]) <= rms(e[:n10])
        assert rms(res.sync_error_leader[i, -n10:]) < 0.05
        assert np.all(np.isfinite(res.gains[d]))
    assert np.all((res.thrust_norm >= 0.05 - 1e-12) & (res.thrust_norm <= 0.95 + 1e-12))
    assert res.rejected == {"L": 0, "F1": 0, "F2": 0}
    assert res.gain_norm[lead].max() == 0.0


@pytest.mark.parametrize("bias", [True, False])
def test_payload_steady_error_needs_bias(bias):
    """100 g unknown payload; square wave then hover. Only the bias term removes the error."""
    drones = [SimDrone("L", "leader"), SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.1))]
    res = simulate(drones, ctrl(bias=bias), SquareWave(0.5, 4.0, duration_s=40.0),
                   duration_s=60.0, altitude_m=100.0, failsafe=HIGH)
    i = res.index("F1")
    steady = abs(float(np.mean(res.sync_error_leader[i, -250:])))
    assert res.z[i, -1] < 0.0  # still airborne (NED)
    if bias:
        assert steady < 2e-3
        assert res.gains["F1"][-1, -1] == pytest.approx(-0.1 * 9.80665, rel=0.05)
    else:
        assert steady > 0.02


def test_communication_delay_degrades_but_stays_bounded():
    errs = []
    for delay_s in (0.0, 0.1):
        res = simulate(chain(), ctrl(), SquareWave(0.5, 4.0), duration_s=30.0, delay_s=delay_s)
        i = res.index("F2")
        e = res.sync_error_neighbour[i][res.in_profile[i]]
        errs.append(rms(e[np.isfinite(e)][-500:]))
        assert np.all(np.isfinite(res.u[res.in_profile]))
    assert errs[1] > errs[0]
    assert errs[1] < 0.3


def test_the_climb_finds_the_payload_and_the_switch_is_bumpless():
    """The thrust map knows neither payload: the PID's integrator finds each hover force in the
    climb and the ready hover; the profile (hover at r = 0) then starts without a bump, eq. 10
    included, once every drone is ready."""
    drones = [SimDrone("L", "leader", plant_params=PlantParams(payload_kg=0.05)),
              SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.1)),
              SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.02))]
    res = simulate(drones, ctrl(), Constant(0.0), duration_s=5.0, delay_ticks=1, altitude_m=3.0, takeoff=True)
    ready = {d: next(t for t, m, _ in res.modes[d] if m == "ready") for d in ("L", "F1", "F2")}
    assert res.profile_start_s == pytest.approx(max(ready.values()), abs=0.021)  # the last one ready
    assert res.z[res.index("F1"), 0] == 0.0  # on the ground
    for d, kg in (("L", 0.05), ("F1", 0.1), ("F2", 0.02)):
        i = res.index(d)
        start = int(np.argmax(res.in_profile[i]))
        assert res.u[i, start - 1] == pytest.approx(-kg * 9.80665, rel=0.03)  # measured <= 2.0 %: still converging
        assert abs(res.u[i, start] - res.u[i, start - 1]) < 1e-3  # bumpless
        vz = np.abs(res.vz[i, start:][res.in_profile[i, start:]])
        assert np.max(vz) < 0.15 and vz[-1] < 5e-3  # the rest of the climb's settling, then still


def test_eq10_start_uses_the_neighbours_hover_control():
    """F2's bias is set with F1's control *while it hovered* (as the agent does)."""
    drones = [SimDrone("L", "leader"), SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.1)),
              SimDrone("F2", "follower", "F1")]
    res = simulate(drones, ctrl(), SquareWave(0.5, 4.0), duration_s=1.0, delay_ticks=1, altitude_m=3.0,
                   takeoff=True)
    i1, i2 = res.index("F1"), res.index("F2")
    s2 = int(np.argmax(res.in_profile[i2]))
    u1_hover = res.u[i1, int(np.argmax(res.in_profile[i1])) - 1]
    k_b = res.gains["F2"][s2 - 1, -1]  # before F2's first step: zero until its start
    assert k_b == 0.0
    theta = res.gains["F2"][s2]
    # the bias solved at zero error, F2's hover control and F1's hover control (before adaptation moved it)
    assert theta[4] * u1_hover + theta[-1] == pytest.approx(res.u[i2, s2 - 1], abs=0.02)


def test_truth_reaches_plant_and_sensor_but_not_the_controllers():
    """thrust gain -20 %: the thrust map still assumes the nominal one (the PID finds the hover);
    the controllers see the lagged, noisy v_z."""
    truth = Truth(thrust_gain=0.8, vz_noise_mps=0.02, vz_lag_s=0.02)
    res = simulate([SimDrone("L", "leader", truth=truth, seed=4)], ctrl(), Constant(0.0), duration_s=20.0)
    assert res.thrust_norm[0, 0] == pytest.approx(0.5, abs=0.02)  # nominal hover (+ noise) at the start ...
    assert np.mean(res.thrust_norm[0, -50:]) == pytest.approx(0.5 / 0.8, rel=0.01)  # ... the true one found
    noise = res.vz_measured[0, -50:] - res.vz[0, -50:]
    assert 0.01 < float(np.std(noise)) < 0.03


def test_battery_sag_is_compensated():
    res = simulate(chain(spread=0.0), ctrl(), SquareWave(0.5, 4.0), duration_s=20.0, altitude_m=3.0, takeoff=True,
                   battery=BatteryParams())
    assert np.all(np.isfinite(res.vz))
    assert np.nanmax(res.battery_v[:, 10:]) < BatteryParams().full_voltage_v  # it sags under load
    assert rms(res.sync_error_neighbour[res.index("F2"), -250:]) < 0.05


def test_invalid_graphs_rejected():
    with pytest.raises(ValueError, match="leader"):
        simulate([SimDrone("A", "follower", "B"), SimDrone("B", "follower", "A")], ctrl(),
                 Constant(0.0), duration_s=1.0)
    with pytest.raises(ValueError, match=r"unknown drone .X."):
        simulate([SimDrone("L", "leader"), SimDrone("F", "follower", "X")], ctrl(),
                 Constant(0.0), duration_s=1.0)
    with pytest.raises(ValueError, match="cycle"):
        simulate([SimDrone("L", "leader"), SimDrone("A", "follower", "B"),
                  SimDrone("B", "follower", "A")], ctrl(), Constant(0.0), duration_s=1.0)


# ------------------------------------------------------------------ thresholds tied to what is achieved
#
# The shipped controllers (three_chain.yaml: the leader's gains file, the DMRAC section) on the fast
# simulator, flight-like: the agents' takeoff and climb to 3 m in which the PID finds the hover force,
# then the +-0.3 m/s square wave of period 4 s, one tick of bus delay. Deterministic (simulated time,
# seeded noise), so the figures measured here are reproducible to the last digit on one platform; each
# limit is written beside the figure it is a margin over (docs/testing.md).

shipped_controller = shipped_fast_controller


def heavy_follower_flight(ctrl: ControllerParams, duration_s: float = 120.0):
    """Leader on the identified model, follower 30 % heavier (0.6 kg) than the model its law assumes."""
    heavy = dataclasses.replace(PlantParams.from_model(), mass_kg=0.6)
    drones = [SimDrone("L", "leader", seed=1), SimDrone("F1", "follower", "L", heavy, seed=2)]
    res = simulate(drones, ctrl, SquareWave(-0.3, 4.0), duration_s=duration_s, delay_ticks=1, altitude_m=3.0,
                   takeoff=True)
    i = res.index("F1")
    e = res.sync_error_neighbour[i][res.in_profile[i]]
    windows = [rms(e[k:k + 1000]) for k in range(0, len(e) - 999, 1000)]  # 20 s = 5 periods each
    lead = res.index("L")
    p = res.in_profile[lead]
    return windows, step_metrics(res.t[p], res.vz[lead][p], res.r[p])


def test_adaptation_beats_the_frozen_law_on_a_heavier_follower():
    """Measured (20 s windows, m/s): the shipped composite law 0.0254 0.0253 0.0250 0.0248 0.0246 0.0244
    (its effectiveness estimate settles within the first period); the gradient law alone (the
    paper's adaptive law with the drift guard) 0.0414 0.0380 0.0346 0.0323 0.0308 0.0299; the same
    law frozen (gamma 1e-12, gamma_az 0: theta never moves from its nominal start) 0.0487 then 0.0491
    throughout. Fails if the update is switched off (adaptive == frozen), has the wrong sign, the
    schedule is off (composite == gradient) or the gradient stops learning."""
    composite, _ = heavy_follower_flight(shipped_controller())
    gradient, _ = heavy_follower_flight(shipped_controller(adaptation="gradient"))
    frozen, _ = heavy_follower_flight(shipped_controller(gamma=1e-12, gamma_az=0.0, adaptation="gradient"))
    assert frozen[-1] > 0.045  # measured 0.0491: the mismatch is real
    assert composite[0] < 0.6 * frozen[0]  # measured 0.52: within the first 20 s
    assert composite[0] < 0.7 * gradient[0]  # measured 0.61
    assert composite[-1] < 0.028  # measured 0.0244
    assert gradient[-1] < 0.036  # measured 0.0299 (x 1.2)
    assert gradient[-1] < 0.85 * gradient[0]  # measured 0.72: it keeps learning
    for adaptive in (composite, gradient):
        assert all(b <= a + 1e-4 for a, b in itertools.pairwise(adaptive))  # monotone, measured


def zero_start_halves(gamma: float, **dmrac) -> tuple[float, float]:
    """RMS sync error [m/s] of a follower whose law starts from zero parameters, over the halves of a
    24 s profile (test_fly_e2e's learning flight, in simulated time)."""
    ctrl = dataclasses.replace(shipped_controller(gamma=gamma, gamma_az=0.001, **dmrac), theta0="zeros")
    drones = [SimDrone("L", "leader", seed=1), SimDrone("F1", "follower", "L", seed=2)]
    res = simulate(drones, ctrl, SquareWave(-0.3, 4.0), duration_s=24.0, delay_ticks=1, altitude_m=3.0,
                   takeoff=True)
    i = res.index("F1")
    e = res.sync_error_neighbour[i][res.in_profile[i]]
    return rms(e[:len(e) // 2]), rms(e[len(e) // 2:])


def test_a_follower_from_zero_gains_learns_within_the_profile():
    """Measured: adaptive (gamma 0.5) 0.1235 then 0.0389 m/s; frozen (gamma 1e-12) 0.2942 / 0.3101 --
    a follower with nothing to follow with but its law. Fails with the update off or sign-flipped."""
    first, second = zero_start_halves(0.5)
    frozen = zero_start_halves(1e-12, drift_guard="none")  # zero lies outside any projection at gamma 1e-12
    assert frozen[1] > 0.25  # measured 0.3101: zero gains do not follow
    assert second < 0.05  # measured 0.0389
    assert second < 0.5 * first  # measured 0.31


def test_leader_step_response_is_the_shipped_tuning():
    """The leader's v_z loop (the shipped gains on the identified model) over 30 steps of 0.6 m/s:
    overshoot 3.49 %, settling 0.28 s (14 ticks) measured. A 20 % error in kp moves the settling time to
    0.36 s (x 0.8) or 0.24 s (x 1.2); in ki the overshoot to 2.39 % or 4.72 %; in all three gains
    to 3.25 % / 0.36 s or 4.64 % / 0.24 s."""
    _, (overshoot, settling, steps) = heavy_follower_flight(shipped_controller(), duration_s=60.0)
    assert steps == 30
    assert overshoot == pytest.approx(3.49, abs=0.5)
    assert settling == pytest.approx(0.28, abs=0.01)


def test_the_plants_vertical_fast_path_changes_no_simulated_quantity(monkeypatch):
    """A short lab-truth chain with batteries and noise, its plants once through the vertical fast
    path and once through the general substep only: every series the same to the last bit."""
    from swarmctl.sim.plant import Plant
    from swarmctl.sim.truth import truth_preset

    lab = truth_preset("lab")
    drones = [dataclasses.replace(d, truth=lab, seed=i) for i, d in enumerate(chain())]

    def run():
        return simulate(drones, ctrl(), SquareWave(0.5, 2.0), duration_s=6.0, delay_ticks=1, altitude_m=3.0,
                        takeoff=True, battery=BatteryParams())

    fast = run()
    monkeypatch.setattr(Plant, "_substeps_vertical", lambda self, constants, thrust_norm: constants[4])
    general = run()
    for name in ("z", "vz", "az", "vz_measured", "u", "thrust_norm", "battery_v", "battery_remaining", "gain_norm"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(general, name), err_msg=name)
    for d in ("F1", "F2"):
        np.testing.assert_array_equal(fast.gains[d], general.gains[d])
    assert np.all(np.isfinite(fast.vz[fast.in_profile])) and fast.in_profile.any(axis=1).all()
