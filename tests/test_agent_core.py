"""swarmctl.agent.core built from a config and read back, without a flight: the reference each
profile kind makes, the policy each role gets, the core ``make_core`` assembles, the state published
while PX4 lands, the tick-log row, the command slot's severity. (The tick's decisions in time are
tests/test_agent_tick.py's and tests/test_fastsim.py's.)"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from swarm_configs import swarm_config
from swarmctl.agent.core import CommandSlot, make_core, make_policy, make_reference
from swarmctl.agent.policies import (
    EnduranceLimits,
    EndurancePolicy,
    ExcitePolicy,
    FollowerPolicy,
    LeaderPolicy,
    PidFollowerPolicy,
    SoloPolicy,
)
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction
from swarmctl.config import load_swarm
from swarmctl.control.reference import PRBS, Repeated, SquareWave
from swarmctl.log_schema import log_columns
from swarmctl.modes import AgentMode, Event, ModeMachine
from swarmctl.vehicle_state import VehicleState


class _NoPeers:
    connected = True

    def latest(self, drone):
        return None

    def status_of(self, drone):
        return None


def chain(tmp_path, edit=None):
    return load_swarm(swarm_config(tmp_path, "three_chain.yaml", edit=edit))


def core_of(cfg, drone_id, hover=0.42, v_ref=12.3, **kw):
    return make_core(cfg, drone_id, make_policy(cfg, drone_id, **kw), hover, v_ref, ModeMachine(lambda: 0.0),
                     _NoPeers(), CommandSlot())


def _armed(core):
    for event in (Event.START, Event.CONNECTED, Event.ARMING, Event.ARMED):
        core.machine.fire(event, "test")
    return core


def _state(now, core, **kw):
    base = dict(pv_time_s=now, z_m=core.z_hold_m, vz_mps=0.0, north_m=0.0, east_m=0.0, vn_mps=0.0, ve_mps=0.0,
                flight_mode="OFFBOARD", offboard_seen_s=now, armed=True, armed_seen_s=now, landed_state="IN_AIR")
    return VehicleState(**{**base, **kw})


# ------------------------------------------------------------------ make_reference


@pytest.mark.parametrize("endless", [False, True])
def test_a_square_wave_profile_starts_climbing_with_its_amplitude_period_and_duration(tmp_path, endless):
    cfg = chain(tmp_path)
    p = replace(cfg.profile, kind="square", amplitude_mps=0.37, period_s=3.0, duration_s=17.0)
    ref = make_reference(replace(cfg, profile=p), endless=endless)
    assert isinstance(ref, SquareWave)
    assert ref.amplitude_mps == -0.37 and ref.period_s == 3.0  # NED: negative v_z is up, first
    assert ref.duration_s == (math.inf if endless else 17.0)
    assert ref.value(0.1) == -0.37 and ref.value(1.6) == 0.37


def test_a_steps_profile_is_one_up_step_then_one_down_step_over_its_duration(tmp_path):
    cfg = chain(tmp_path)
    p = replace(cfg.profile, kind="steps", amplitude_mps=0.25, period_s=3.0, duration_s=20.0)
    ref = make_reference(replace(cfg, profile=p))
    assert isinstance(ref, SquareWave)
    assert (ref.amplitude_mps, ref.period_s, ref.duration_s) == (-0.25, 20.0, 20.0)
    assert ref.value(9.9) == -0.25 and ref.value(10.1) == 0.25


def test_a_prbs_profile_has_its_amplitude_clock_and_duration(tmp_path):
    cfg = chain(tmp_path)
    p = replace(cfg.profile, kind="prbs", amplitude_mps=0.2, period_s=0.5, duration_s=12.0)
    ref = make_reference(replace(cfg, profile=p))
    assert isinstance(ref, PRBS)
    assert (ref.amplitude, ref.clock_period_s, ref.duration_s) == (0.2, 0.5, 12.0)
    assert {abs(ref.value(t)) for t in np.arange(0.0, 11.9, 0.25)} == {0.2}
    assert ref.value(12.0) == 0.0


def test_an_endless_prbs_profile_repeats_its_sequence(tmp_path):
    """Found by this file: `swarmctl endurance` on a PRBS profile crashed every agent (a PRBS must be
    finite), exit 1."""
    cfg = chain(tmp_path)
    p = replace(cfg.profile, kind="prbs", amplitude_mps=0.2, period_s=0.5, duration_s=12.0)
    once, ref = make_reference(replace(cfg, profile=p)), make_reference(replace(cfg, profile=p), endless=True)
    assert isinstance(ref, Repeated) and ref.duration_s == math.inf and ref.period_s == 12.0
    for t in np.arange(0.1, 11.9, 0.5):
        assert ref.value(t) == once.value(t) == ref.value(t + 12.0) == ref.value(t + 1200.0)


# ------------------------------------------------------------------ make_policy


def test_each_role_of_the_chain_gets_its_policy(tmp_path):
    cfg = chain(tmp_path)
    leader = make_policy(cfg, "leader")
    assert type(leader) is LeaderPolicy and leader.neighbour is None
    assert sorted(leader.followers) == ["f1", "f2"]
    f1, f2 = make_policy(cfg, "f1"), make_policy(cfg, "f2")
    assert type(f1) is FollowerPolicy and (f1.law_kind, f1.neighbour) == ("eq6a", "leader")
    assert type(f2) is FollowerPolicy and (f2.law_kind, f2.neighbour) == ("eq10", "f1")


def test_pid_followers_fly_the_pid_behind_their_neighbour(tmp_path):
    cfg = chain(tmp_path)
    cfg = replace(cfg, control=replace(cfg.control, follower_law="pid"))
    f2 = make_policy(cfg, "f2")
    assert type(f2) is PidFollowerPolicy and f2.neighbour == "f1"
    assert type(make_policy(cfg, "leader")) is LeaderPolicy


@pytest.mark.parametrize("solo", ["pid", "mrac"])
def test_a_solo_drone_and_its_endurance_flight(tmp_path, solo):
    cfg = chain(tmp_path)
    plain = make_policy(cfg, "f2", solo=solo)
    assert type(plain) is SoloPolicy and plain.law_kind == solo and plain.neighbour is None
    limits = EnduranceLimits(0.2, 0.5, 3.0, 600.0)
    wrapped = make_policy(cfg, "f2", solo=solo, endurance=limits)
    assert type(wrapped) is EndurancePolicy and wrapped.limits is limits
    assert type(wrapped.inner) is SoloPolicy and wrapped.inner.law_kind == solo


def test_an_excitation_flight_needs_its_excitation_and_only_it(tmp_path):
    cfg = chain(tmp_path)
    exc = object()
    policy = make_policy(cfg, "leader", solo="excite", excitation=exc)
    assert type(policy) is ExcitePolicy and policy.excitation is exc
    with pytest.raises(ValueError, match="solo='excite' needs an excitation"):
        make_policy(cfg, "leader", solo="excite")
    with pytest.raises(ValueError, match="solo='excite' needs an excitation"):
        make_policy(cfg, "leader", solo="pid", excitation=exc)


# ------------------------------------------------------------------ make_core


@pytest.mark.parametrize("drone", ["leader", "f1", "f2"])
def test_make_core_builds_the_drone_from_its_config(tmp_path, drone):
    cfg = chain(tmp_path)
    core = core_of(cfg, drone)
    plan = core.plan
    assert (plan.duration_s, plan.start_altitude_m, plan.loop_rate_hz, plan.tick_on, plan.endless) == (
        cfg.profile.duration_s, cfg.profile.start_altitude_m, cfg.loop_rate_hz, cfg.tick_on, False)
    assert core.dt_s == 1.0 / cfg.loop_rate_hz
    assert core.z_hold_m == -abs(cfg.profile.start_altitude_m)
    assert core.failsafe is cfg.failsafe
    np.testing.assert_array_equal(core.ref_model.a_m, np.asarray(cfg.control.dmrac.a_m, dtype=float))
    np.testing.assert_array_equal(core.ref_model.b_m, np.asarray(cfg.control.dmrac.b_m, dtype=float))
    assert core.thrust_map.hover_thrust_norm == 0.42
    assert (core.law is None) == (drone == "leader")
    assert core.neighbour == {"leader": None, "f1": "leader", "f2": "f1"}[drone]
    assert core.drone_id == drone and core.mode == AgentMode.INIT


def test_make_core_holds_position_only_when_the_config_says_so(tmp_path):
    on = core_of(chain(tmp_path), "f1")
    assert on.position_hold is not None

    def off(data):
        data.setdefault("control", {}).setdefault("position", {})["enabled"] = False

    (tmp_path / "off").mkdir()
    assert core_of(chain(tmp_path / "off", off), "f1").position_hold is None


def test_make_core_endless_repeats_the_profile(tmp_path):
    cfg = chain(tmp_path)
    policy = make_policy(cfg, "f2", solo="mrac")
    core = make_core(cfg, "f2", policy, 0.5, None, ModeMachine(lambda: 0.0), _NoPeers(), CommandSlot(),
                     endless=True)
    assert core.plan.endless and core.plan.reference.duration_s == math.inf


# ------------------------------------------------------------------ what the core publishes and logs


def _vehicle(**kw) -> VehicleState:
    return VehicleState(pv_time_s=1.0, z_m=-1.4, vz_mps=0.21, north_m=0.1, east_m=-0.2, vn_mps=0.0, ve_mps=0.0,
                        battery_v=11.9, battery_remaining=0.8, battery_current_a=7.5, flight_mode="LAND",
                        **kw)


def test_the_state_published_while_px4_lands_is_its_telemetry_without_control(tmp_path):
    core = core_of(chain(tmp_path), "f1")
    core.u_n, core.r_mps, core.sync_err_mps, core.thrust, core.seq = 0.7, 0.3, 0.05, 0.44, 41
    msg = core.descent_state(1234.5, _vehicle())
    assert (msg.v, msg.sender, msg.seq, msg.t_s) == (SCHEMA_VERSION, "f1", 42, 1234.5)
    assert msg.x == (0.21, 0.0) and msg.z_m == -1.4
    assert (msg.u_n, msg.r_mps) == (0.0, 0.0) and msg.mode == core.mode
    assert (msg.battery_v, msg.thrust_norm, msg.gain_norm) == (11.9, 0.44, core.gain_norm)
    assert msg.sync_err is None
    assert (core.u_n, core.r_mps, core.seq) == (0.0, 0.0, 42) and math.isnan(core.sync_err_mps)
    unknown = core.descent_state(1235.0, VehicleState(z_m=math.nan, vz_mps=-0.1))
    assert unknown.z_m == 0.0 and unknown.battery_v is None and unknown.seq == 43


@pytest.mark.parametrize("drone", ["leader", "f1", "f2"])
def test_the_log_row_has_every_column_of_the_drones_header(tmp_path, drone):
    core = core_of(chain(tmp_path), drone)
    core.u_n, core.thrust, core.r_mps, core.vz_ref, core.exc_n = 0.25, 0.47, -0.3, -0.28, 0.0
    row = core.log_row(100.0, _vehicle(armed=True), 0.02, mocap_age_s=0.004)
    cols = log_columns(core.law_kind)
    assert len(row) == len(cols)
    got = dict(zip(cols, row, strict=True))
    assert (got["t_s"], got["mode"], got["z_m"], got["vz_mps"], got["r_mps"], got["vz_ref_mps"]) == (
        100.0, core.mode, -1.4, 0.21, -0.3, -0.28)
    assert (got["u_n"], got["thrust_norm"], got["battery_v"], got["battery_remaining"]) == (0.25, 0.47, 11.9, 0.8)
    assert (got["battery_current_a"], got["px4_mode"], got["armed"], got["tick_dt_s"]) == (7.5, "LAND", 1, 0.02)
    assert (got["mocap_age_s"], got["north_m"], got["east_m"]) == (0.004, 0.1, -0.2)
    assert math.isnan(got["nb_vz_mps"]) and math.isnan(got["nb_age_s"]) and math.isnan(got["xm_vz_mps"])
    if core.law is None:
        assert math.isnan(got["effectiveness"]) and got["gain_norm"] == 0.0
    else:
        assert got["effectiveness"] == core.law.effectiveness_value
        assert [got[c] for c in cols if c.startswith("theta_")] == core.law.theta.tolist()


# ------------------------------------------------------------------ the command slot


def test_a_pending_stop_is_replaced_only_by_one_at_least_as_severe():
    slot = CommandSlot()
    assert slot.take() is None
    slot.stop(CommandAction.LAND, "ground")
    slot.stop(CommandAction.HOLD, "ground again")
    assert slot.take() == (CommandAction.LAND, "ground") and slot.take() is None
    slot.stop(CommandAction.HOLD, "a")
    slot.stop(CommandAction.HOLD, "b")  # as severe: the newer one
    assert slot.take() == (CommandAction.HOLD, "b")
    slot.stop(CommandAction.ABORT, "x")
    slot.stop(CommandAction.LAND, "y")
    slot.stop(CommandAction.KILL, "z")
    assert slot.take() == (CommandAction.KILL, "z")


def test_a_stop_supersedes_a_resume_or_attach_sent_before_it():
    slot = CommandSlot()
    slot.resume, slot.attach = "ground", ("leader", "ground")
    slot.stop(CommandAction.HOLD, "ground")
    assert slot.resume is None and slot.attach is None and slot.action is CommandAction.HOLD


# ------------------------------------------------------------------ the leader's start


class _Statuses:
    connected = True

    def __init__(self, modes):
        self.modes = modes

    def latest(self, drone):
        return None

    def status_of(self, drone):
        mode = self.modes.get(drone)
        return None if mode is None else type("S", (), {"mode": mode, "online": True, "reason": ""})()


def _hover_until_profile(core, limit_s=40.0):
    """Tick ``core`` on a vehicle hovering still at its start altitude until the profile starts; the
    time it started [s] and why."""
    _armed(core)
    for k in range(1, round(limit_s / core.dt_s)):
        now = k * core.dt_s
        core.tick(now, now, _state(now, core), now, core.dt_s)
        if core.mode == AgentMode.PROFILE:
            return now, core.reason
    return None, core.reason


def _leader(tmp_path, modes):
    cfg = chain(tmp_path)
    return make_core(cfg, "leader", make_policy(cfg, "leader"), 0.5, None, ModeMachine(lambda: 0.0),
                     _Statuses(modes), CommandSlot())


def test_the_leader_starts_as_soon_as_every_follower_is_ready(tmp_path):
    t, why = _hover_until_profile(_leader(tmp_path, {"f1": AgentMode.READY, "f2": AgentMode.HOLD}))
    assert why == "all followers ready" and t is not None and t < 3.0  # settled for SETTLE_S, then at once


def test_the_leader_waits_for_followers_then_starts_without_them_and_says_so(tmp_path):
    from swarmctl.agent.policies import LEADER_WAIT_S

    t, why = _hover_until_profile(_leader(tmp_path, {"f1": AgentMode.READY, "f2": AgentMode.CLIMB}))
    assert why.startswith(f"followers not ready after {LEADER_WAIT_S:g} s: ") and "'f2': <AgentMode.CLIMB" in why, why
    assert LEADER_WAIT_S < t < LEADER_WAIT_S + 3.0
    t, why = _hover_until_profile(_leader(tmp_path, {"f1": AgentMode.READY}))  # f2 never heard
    assert "'f2': 'unknown'" in why and LEADER_WAIT_S < t < LEADER_WAIT_S + 3.0


def test_the_identification_flight_adds_its_excitation_to_the_altitude_hold_then_ends(tmp_path):
    cfg = chain(tmp_path)
    prbs = PRBS(amplitude=0.4, clock_period_s=0.2, duration_s=3.0, seed=5)
    core = make_core(cfg, "leader", make_policy(cfg, "leader", solo="excite", excitation=prbs), 0.5, None,
                     ModeMachine(lambda: 0.0), _NoPeers(), CommandSlot())
    _armed(core)
    seen, t0, ended = [], None, None
    for k in range(1, 500):
        now = k * core.dt_s
        st = _state(now, core, z_m=core.z_hold_m + 0.01)
        before = core.mode
        core.tick(now, now, st, now, core.dt_s)
        if core.mode == AgentMode.EXCITE and before != AgentMode.EXCITE:
            t0 = now
            assert core.reason == "injecting the excitation on F_z for 3 s"
        elif core.mode == AgentMode.EXCITE:
            seen.append((core.exc_n, prbs.value(now - t0), core.u_n, core.vz_ref))
        elif t0 is not None:
            ended = (now - t0, core.reason)
            break
    assert seen and all(exc == want for exc, want, _u, _r in seen)
    assert {abs(exc) for exc, *_ in seen} == {0.4}
    # the hold below the excitation: 1 cm low, it asks to climb (NED: u < 0 is more thrust)
    assert all(math.isfinite(r) and r < 0.0 for *_, r in seen)
    assert ended is not None and ended[1].startswith("excitation done after 3.0 s"), ended
    assert ended[0] == pytest.approx(3.0, abs=2 * core.dt_s)


def test_the_excitation_is_added_to_the_force_of_the_hold(tmp_path):
    """Two identification cores on the same telemetry, one with a zero excitation: their forces
    differ by the excitation, sign included."""
    cfg = chain(tmp_path)
    cores = []
    for amplitude in (0.4, 0.0):
        prbs = PRBS(amplitude=amplitude, clock_period_s=0.2, duration_s=3.0, seed=5)
        cores.append(_armed(make_core(cfg, "leader", make_policy(cfg, "leader", solo="excite", excitation=prbs),
                                      0.5, None, ModeMachine(lambda: 0.0), _NoPeers(), CommandSlot())))
    diffs = []
    for k in range(1, 200):
        now = k * cores[0].dt_s
        vz = 0.05 * math.sin(now)
        st = _state(now, cores[0], z_m=cores[0].z_hold_m + 0.01, vz_mps=vz)
        for core in cores:
            core.tick(now, now, st, now, core.dt_s)
        if cores[0].mode == AgentMode.EXCITE:
            diffs.append((cores[0].u_n - cores[1].u_n, cores[0].exc_n))
    diffs = diffs[1:]  # the tick that enters the excitation flies the hold alone
    assert len(diffs) > 50 and {abs(e) for _d, e in diffs} == {0.4}
    for d, e in diffs:
        assert d == pytest.approx(e, abs=1e-12)


# ------------------------------------------------------------------ the tick's setpoint


def test_the_thrust_is_compensated_for_the_battery_sag_measured_against_the_rest_voltage(tmp_path):
    cfg = chain(tmp_path)
    sagging, ideal = _armed(core_of(cfg, "leader", v_ref=12.6)), _armed(core_of(cfg, "leader", v_ref=12.6))
    for k in range(1, 20):
        now = k * sagging.dt_s
        sagging.tick(now, now, _state(now, sagging, battery_v=11.0), now, sagging.dt_s)
        ideal.tick(now, now, _state(now, ideal), now, ideal.dt_s)  # no voltage reported: no compensation
        assert sagging.u_n == ideal.u_n
        assert sagging.thrust == pytest.approx(ideal.thrust * (12.6 / 11.0) ** 2, rel=1e-12)
    assert sagging.ticks == ideal.ticks == 19


def test_a_tilted_setpoint_gets_the_thrust_that_keeps_the_vertical_force(tmp_path):
    """The position hold tilts the drone back to its take-off point; the thrust is divided by
    cos(roll) cos(pitch) so that the vertical laws' force is what reaches the vertical."""
    from swarmctl.control.horizontal import tilt_cosine

    def off(data):
        data.setdefault("control", {}).setdefault("position", {})["enabled"] = False

    (tmp_path / "off").mkdir()
    held, level = _armed(core_of(chain(tmp_path), "leader")), _armed(core_of(chain(tmp_path / "off", off), "leader"))
    held.hold_ne_m = level.hold_ne_m = (0.0, 0.0)
    tilted = 0
    for k in range(1, 40):
        now = k * held.dt_s
        for core in (held, level):
            core.tick(now, now, _state(now, core, north_m=0.4, east_m=-0.3), now, core.dt_s)
        assert level.roll_deg == level.pitch_deg == 0.0 and held.u_n == level.u_n
        cos = tilt_cosine(math.radians(held.roll_deg), math.radians(held.pitch_deg))
        assert held.thrust == pytest.approx(min(level.thrust / cos, 0.95), rel=1e-12)
        tilted += held.roll_deg != 0.0 and held.pitch_deg != 0.0
    assert tilted > 30


def test_a_commanded_hold_of_the_profile_broadcasts_no_reference(tmp_path):
    """A follower's feed-forward must not track a frozen step: in a hold the state says r = 0."""
    core = _armed(_leader(tmp_path, {"f1": AgentMode.READY, "f2": AgentMode.READY}))
    k = 0
    while core.mode != AgentMode.PROFILE:
        k += 1
        now = k * core.dt_s
        core.tick(now, now, _state(now, core), now, core.dt_s)
    for _ in range(30):  # into the profile's first (climbing) step
        k += 1
        now = k * core.dt_s
        msg = core.tick(now, now, _state(now, core), now, core.dt_s)
    assert msg.r_mps != 0.0 and core.vz_ref == msg.r_mps
    core.commands.stop(CommandAction.HOLD, "test")
    k += 1
    now = k * core.dt_s
    msg = core.tick(now, now, _state(now, core), now, core.dt_s)
    assert core.mode == AgentMode.HOLD and msg.r_mps == 0.0 and core.vz_ref == 0.0
