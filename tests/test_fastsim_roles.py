"""The roles the fast simulator flies besides the chain, each in simulated time on the agents' own
core: a solo drone on the PID or on eq. 6a against its reference model (the paper's Experiment 1),
the endurance flight that repeats the profile until its battery, its tracking or its cap ends it
(Experiment 4), and the PID follower (the non-adaptive baseline of issue 30)."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.agent.policies import EnduranceLimits
from swarmctl.control.dmrac import AdaptiveConfig
from swarmctl.control.pid import PIDGains
from swarmctl.control.reference import SquareWave
from swarmctl.control.tuning import design_pid
from swarmctl.sim.battery import BatteryParams
from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams

_RES = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
CTRL = ControllerParams(PIDGains(_RES.kp, _RES.ki, _RES.kd, _RES.tau_f), AdaptiveConfig.second_order(10.0, 0.8))
WAVE = SquareWave(0.3, 4.0)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.parametrize("law", ["pid", "mrac"])
def test_a_solo_drone_flies_its_profile_to_the_end(law):
    res = simulate([SimDrone("S", "leader", solo_law=law)], CTRL, WAVE, duration_s=12.0)
    when, why = res.ended["S"]
    assert why.startswith("profile done after 12.0 s"), why
    assert res.profile_start_s < 3.0 and when == pytest.approx(res.profile_start_s + 12.0, abs=0.05)
    prof = res.in_profile[0]
    assert prof.sum() == pytest.approx(12.0 * 50, abs=2)
    # it tracks its own reference: within one square-wave step of it, and its model's v_z is logged
    err = res.vz[0][prof] - res.r[prof]
    assert rms(err[100:]) < 0.15
    assert np.isfinite(res.xm_vz[0][prof]).all() and rms(res.xm_vz[0][prof] - res.vz[0][prof]) < 0.1
    assert (law == "mrac") == ("S" in res.gains)


def test_the_mrac_drone_tracks_its_reference_model_closer_than_the_pid_its_reference():
    pid = simulate([SimDrone("S", "leader", solo_law="pid")], CTRL, WAVE, duration_s=16.0)
    mrac = simulate([SimDrone("S", "leader", solo_law="mrac")], CTRL, WAVE, duration_s=16.0)
    mp, pp = mrac.in_profile[0], pid.in_profile[0]
    assert rms(mrac.vz[0][mp] - mrac.xm_vz[0][mp]) < rms(pid.vz[0][pp] - pid.r[pp])


def test_an_endurance_flight_ends_at_critical_battery():
    small = BatteryParams(capacity_ah=0.05)
    res = simulate([SimDrone("S", "leader", solo_law="mrac")], CTRL, WAVE, duration_s=600.0, battery=small,
                   endurance=EnduranceLimits(critical_remaining=0.5, max_duration_s=600.0))
    when, why = res.ended["S"]
    assert why.startswith("critical battery:") and "<= 50%" in why, why
    assert res.battery_remaining[0][-1] <= 0.5 < res.battery_remaining[0][res.in_profile[0]][0]
    assert when - res.profile_start_s > 8.0  # the profile repeats past its one period of 4 s


@pytest.mark.parametrize("law", ["pid", "mrac"])
def test_an_endurance_flight_that_tracks_ends_at_its_cap(law):
    """Half periods of 5 s, longer than the tracking rule's 3 s: a drone that tracks its reference
    model within 0.3 m/s flies to the cap (an error measured on the wrong terms would end it)."""
    res = simulate([SimDrone("S", "leader", solo_law=law)], CTRL, SquareWave(0.3, 10.0), duration_s=21.0,
                   battery=BatteryParams(), endurance=EnduranceLimits(max_duration_s=21.0))
    when, why = res.ended["S"]
    assert why == "endurance cap of 21 s reached", why
    assert when == pytest.approx(res.profile_start_s + 21.0, abs=0.05)


def test_an_endurance_flight_ends_when_it_stops_tracking_its_reference_model():
    """A PID drone with a payload lags the reference model at every step; with a tight tracking
    rule (0.05 m/s for 0.5 s) that ends the flight, long before its battery would."""
    res = simulate([SimDrone("S", "leader", plant_params=PlantParams(payload_kg=0.15), solo_law="pid")], CTRL, WAVE,
                   duration_s=300.0, battery=BatteryParams(),
                   endurance=EnduranceLimits(tracking_error_mps=0.05, tracking_time_s=0.5, max_duration_s=300.0))
    when, why = res.ended["S"]
    assert why.startswith("tracking failed: |v_z error| > 0.05 m/s for 0.5 s"), why
    assert when - res.profile_start_s < 60.0 and res.battery_remaining[0][-1] > 0.5


def test_pid_followers_fly_the_leaders_pid_behind_their_neighbour():
    drones = [SimDrone("L", "leader"), SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.05)),
              SimDrone("F2", "follower", "F1")]
    pid = simulate(drones, ControllerParams(CTRL.pid, CTRL.adaptive, follower_law="pid"), WAVE, duration_s=16.0)
    assert pid.gains == {}  # no adaptive law anywhere
    for i, d in enumerate(("F1", "F2"), start=1):
        assert pid.ended[d][1].startswith("in-neighbour"), pid.ended[d]
        prof = pid.in_profile[i]
        assert prof.sum() > 14.0 * 50
        assert rms(pid.sync_error_neighbour[i][prof]) < 0.2
    dmrac = simulate(drones, CTRL, WAVE, duration_s=16.0)
    assert rms(dmrac.sync_error_neighbour[2][dmrac.in_profile[2]]) < rms(pid.sync_error_neighbour[2][pid.in_profile[2]])
