"""Pure tests of the mock's flight logic, parameters, controller and estimator (no network).

Vehicles here are stepped by hand (``MockVehicle.step``), so everything runs in simulated
time as fast as the CPU allows.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from swarmctl.sim.battery import BatteryParams
from swarmctl.sim.plant import PlantParams
from swarmctl.sim.px4_control import ControllerLimits, PositionController, TrajectorySetpoint
from swarmctl.sim.px4_estimator import Estimator, EstimatorOptions
from swarmctl.sim.px4_modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_STATE_BOOT,
    MAV_STATE_STANDBY,
    BatteryWarning,
    FlightLogic,
    FlightMode,
    LandedState,
)
from swarmctl.sim.px4_params import (
    PARAM_TYPE_INT32,
    PARAM_TYPE_REAL32,
    ParamStore,
    decode_param_value,
    encode_param_value,
)
from swarmctl.sim.truth import Truth
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions, true_hover_thrust

DT = 0.004


def run(v: MockVehicle, seconds: float, until=None) -> float:
    """Step ``v`` for ``seconds`` of simulated time (or until ``until()``); returns sim time."""
    for _ in range(round(seconds / DT)):
        v.step(DT)
        if until is not None and until():
            break
    return v.sim_time_s


# ---------------------------------------------------------------- parameters
def _is_signaling_nan_pattern(value: int) -> bool:
    bits = value & 0xFFFFFFFF
    return (bits & 0x7F800000) == 0x7F800000 and (bits & 0x007FFFFF) and not bits & 0x00400000


@settings(deadline=None, max_examples=60)
@given(st.integers(min_value=-(2**31), max_value=2**31 - 1).filter(
    lambda v: not _is_signaling_nan_pattern(v)))
def test_int32_bytewise_roundtrip(value):
    # Ints whose bytes form a float32 signalling NaN cannot cross a Python float (the CPU
    # quiets the NaN); no PX4 parameter has such a value (see px4_params docstring).
    raw = encode_param_value(value, PARAM_TYPE_INT32)
    assert decode_param_value(raw, PARAM_TYPE_INT32) == value


def test_int_encoding_is_bytewise_not_cast():
    assert encode_param_value(1, PARAM_TYPE_INT32) != 1.0
    assert encode_param_value(0.25, PARAM_TYPE_REAL32) == 0.25


def test_param_store_defaults_overrides_and_unknown():
    ps = ParamStore({"COM_OF_LOSS_T": 0.5})
    assert ps["COM_OF_LOSS_T"] == 0.5 and ps["COM_OBL_RC_ACT"] == 0
    assert ps["BAT_LOW_THR"] == 0.15 and ps["BAT_CRIT_THR"] == 0.07
    assert ps["BAT_EMERGEN_THR"] == 0.05 and ps["COM_LOW_BAT_ACT"] == 0
    with pytest.raises(KeyError):
        ParamStore({"COM_OF_LOS_T": 1.0})
    assert ps.set_from_mavlink("NOPE", 1.0, PARAM_TYPE_REAL32) is None
    assert ps.set_from_mavlink("COM_OF_LOSS_T", math.nan, PARAM_TYPE_REAL32) is None
    raw = encode_param_value(4, PARAM_TYPE_INT32)
    assert ps.set_from_mavlink("COM_OBL_RC_ACT", raw, PARAM_TYPE_INT32) == 4
    assert ps.set_from_mavlink("COM_OBL_RC_ACT", 0.7, PARAM_TYPE_REAL32) is None  # wrong type
    assert ps["COM_OBL_RC_ACT"] == 4
    assert ps.name_at(ps.index("COM_OBL_RC_ACT")) == "COM_OBL_RC_ACT"


def test_reported_hover_thrust_is_nominal_not_the_true_one():
    """Like a real PX4's parameter (SIH: 0.5 reported, 0.4904 true): MPC_THR_HOVER is the truth's
    nominal value; a payload or a weaker motor set changes the true hover, not the report."""
    heavy = VehicleOptions(plant=PlantParams(payload_kg=0.12), truth=Truth(thrust_gain=0.9, mpc_thr_hover=0.5))
    assert MockVehicle(heavy).params["MPC_THR_HOVER"] == 0.5
    true_heavy = true_hover_thrust(heavy.plant, heavy.battery, heavy.truth)
    assert true_heavy > 0.5 * (0.4614 + 0.12) / 0.4614 / 0.9  # 0.700 without sag; 0.743 with it
    v = MockVehicle(VehicleOptions())
    hover = v.params["MPC_THR_HOVER"]
    assert hover == 0.5
    hover = true_hover_thrust(PlantParams(), BatteryParams())
    assert hover == pytest.approx(0.5219, abs=1e-3)  # the sag at hover
    # open-loop: the true hover thrust at full battery holds altitude (|vz| small after settling)
    v.logic.ready_after_s = 0.0
    assert v.logic.arm(0.0).accepted
    v.logic.mode = FlightMode.OFFBOARD
    v._offboard_kind = "attitude"
    from swarmctl.sim.px4_control import AttitudeThrust

    v._offboard_att = AttitudeThrust(hover + 0.05)
    v.logic.note_setpoint(0.0)
    for _ in range(400):  # climb a bit, keep setpoints fresh
        v.logic.note_setpoint(v.sim_time_s)
        v.step(DT)
    v._offboard_att = AttitudeThrust(hover)
    for _ in range(1000):
        v.logic.note_setpoint(v.sim_time_s)
        v.step(DT)
    assert not v.plant.on_ground
    assert abs(v.plant.velocity_ned_mps[2]) < 0.6  # drag-damped, small sag residual


# ---------------------------------------------------------------- flight logic
def make_logic(**params) -> FlightLogic:
    return FlightLogic(ParamStore(params), ready_after_s=1.0)


def test_arming_rules():
    lg = make_logic()
    lg.update(0.5, on_ground=True, battery_remaining=1.0)
    assert lg.system_status == MAV_STATE_BOOT
    out = lg.arm(0.5)
    assert out.result == MAV_RESULT_DENIED and "not ready" in out.text.text
    lg.update(1.5, on_ground=True, battery_remaining=1.0)
    assert lg.system_status == MAV_STATE_STANDBY
    assert lg.arm(1.5).result == MAV_RESULT_ACCEPTED and lg.armed
    assert lg.arm(1.6).accepted  # idempotent
    lg.update(2.0, on_ground=False, battery_remaining=1.0)
    out = lg.disarm(2.0)
    assert out.result == MAV_RESULT_DENIED and lg.armed  # not landed
    assert lg.disarm(2.0, force=True).accepted and not lg.armed  # kill
    out = lg.arm(2.1)
    assert not out.accepted and "not landed" in out.text.text


def test_arming_refused_from_critical_battery():
    lg = make_logic()
    lg.update(1.5, on_ground=True, battery_remaining=0.10)
    assert lg.battery_warning is BatteryWarning.LOW and lg.arm(1.5).accepted  # LOW only warns
    lg.disarm(1.6)
    lg.update(1.7, on_ground=True, battery_remaining=0.06)
    out = lg.arm(1.7)
    assert not out.accepted and "low battery" in out.text.text


def test_offboard_requires_fresh_setpoints_and_loss_actions():
    for action, expected in ((0, FlightMode.AUTO_LOITER), (3, FlightMode.AUTO_RTL),
                             (4, FlightMode.AUTO_LAND), (5, FlightMode.AUTO_LOITER)):
        lg = make_logic(COM_OBL_RC_ACT=action, COM_OF_LOSS_T=1.0)
        lg.update(1.5, True, 1.0)
        assert not lg.set_mode(1.5, FlightMode.OFFBOARD).accepted
        lg.note_setpoint(1.5)
        assert lg.set_mode(1.6, FlightMode.OFFBOARD).accepted
        assert lg.arm(1.6).accepted
        t = 1.6
        while t < 2.5:
            t += 0.01
            lg.note_setpoint(t)
            lg.update(t, False, 1.0)
        last = t
        while lg.mode is FlightMode.OFFBOARD:
            t += 0.004
            lg.update(t, False, 1.0)
        assert lg.mode is expected
        assert 1.0 < t - last <= 1.0 + 0.005
        assert any("offboard lost" in s.text for s in lg.pop_status_texts())


def test_offboard_loss_terminate_and_disarm_actions():
    for action in (6, 7):
        lg = make_logic(COM_OBL_RC_ACT=action)
        lg.update(1.5, True, 1.0)
        lg.note_setpoint(1.5)
        lg.set_mode(1.5, FlightMode.OFFBOARD)
        lg.arm(1.5)
        lg.update(3.0, False, 1.0)
        assert not lg.armed
        assert lg.terminated == (action == 6)


def test_manual_modes_need_rc():
    lg = make_logic()
    for mode in (FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL):
        assert lg.set_mode(0.0, mode).result == MAV_RESULT_DENIED


def test_battery_failsafe_levels_by_com_low_bat_act():
    cases = {0: (FlightMode.OFFBOARD, FlightMode.OFFBOARD),
             2: (FlightMode.AUTO_LAND, FlightMode.AUTO_LAND),
             3: (FlightMode.AUTO_RTL, FlightMode.AUTO_LAND)}
    for action, (at_critical, at_emergency) in cases.items():
        lg = make_logic(COM_LOW_BAT_ACT=action)
        lg.update(1.5, True, 1.0)
        lg.note_setpoint(1.5)
        lg.set_mode(1.5, FlightMode.OFFBOARD)
        lg.arm(1.5)
        t = 1.5
        for remaining, mode in ((0.12, FlightMode.OFFBOARD), (0.06, at_critical),
                                (0.04, at_emergency)):
            t += 0.01
            lg.note_setpoint(t)
            lg.update(t, False, remaining)
            assert lg.mode is mode, (action, remaining)
        assert lg.battery_warning is BatteryWarning.EMERGENCY
        lg.update(t + 0.01, False, 0.5)  # latched: does not recover
        assert lg.battery_warning is BatteryWarning.EMERGENCY


def test_auto_disarm_after_landing_and_preflight():
    lg = make_logic(COM_DISARM_LAND=2.0, COM_DISARM_PRFLT=10.0)
    lg.update(1.5, True)
    lg.arm(1.5)
    lg.update(11.0, True)
    assert lg.armed
    lg.update(11.6, True)
    assert not lg.armed  # never took off: COM_DISARM_PRFLT
    lg.arm(12.0)
    lg.update(12.1, False)
    assert lg.landed_state is LandedState.IN_AIR
    lg.set_mode(13.0, FlightMode.AUTO_LAND)
    assert lg.landed_state is LandedState.LANDING
    lg.update(14.0, True)
    assert not lg.landed  # land detector needs LAND_DETECT_S
    lg.update(14.6, True)
    assert lg.landed and lg.armed
    lg.update(16.5, True)
    assert lg.armed
    lg.update(16.7, True)
    assert not lg.armed


# ---------------------------------------------------------------- physics + controller
def test_takeoff_hold_and_land_in_simulated_time():
    v = MockVehicle(VehicleOptions(ready_after_s=0.0))
    run(v, 0.1)
    assert v.logic.set_mode(v.sim_time_s, FlightMode.AUTO_TAKEOFF).accepted
    assert v.logic.arm(v.sim_time_s).accepted
    run(v, 15.0, until=lambda: v.logic.mode is FlightMode.AUTO_LOITER)
    assert v.logic.mode is FlightMode.AUTO_LOITER
    z0 = v.plant.position_ned_m[2]
    assert z0 == pytest.approx(-2.5, abs=0.2)
    run(v, 3.0)
    assert v.plant.position_ned_m[2] == pytest.approx(-2.5, abs=0.15)
    assert abs(v.plant.position_ned_m[0]) < 0.1 and abs(v.plant.position_ned_m[1]) < 0.1
    t_land = v.sim_time_s
    v.logic.set_mode(t_land, FlightMode.AUTO_LAND)
    run(v, 20.0, until=lambda: not v.logic.armed)
    assert not v.logic.armed and v.plant.on_ground
    assert 2.5 / 0.7 < v.sim_time_s - t_land < 2.5 / 0.7 + 4.0  # descent + detect + disarm


def test_position_setpoint_tracking_with_internal_controller():
    v = MockVehicle(VehicleOptions(ready_after_s=0.0))
    run(v, 0.05)
    v.logic.note_setpoint(v.sim_time_s)
    v.logic.set_mode(v.sim_time_s, FlightMode.OFFBOARD)
    v.logic.arm(v.sim_time_s)
    v._offboard_kind = "trajectory"
    v._offboard_traj = TrajectorySetpoint(x_m=2.0, y_m=-1.0, z_m=-3.0, yaw_rad=0.5)
    for _ in range(int(10.0 / DT)):
        v.logic.note_setpoint(v.sim_time_s)
        v.step(DT)
    x, y, z = v.plant.position_ned_m
    assert (x, y, z) == pytest.approx((2.0, -1.0, -3.0), abs=0.15)
    assert v.plant.attitude_rad[2] == pytest.approx(0.5, abs=0.05)


def test_controller_tilt_limit():
    c = PositionController()
    limits = ControllerLimits(max_tilt_rad=math.radians(20))
    out = c.update(0.004, TrajectorySetpoint(vx_mps=50.0, vy_mps=0.0, vz_mps=0.0),
                   (0, 0, -5), (0, 0, 0), 0.0, limits)
    assert abs(out.pitch_rad) <= math.radians(20) + 1e-9
    assert out.pitch_rad < 0  # nose down to accelerate north (FRD pitch positive = nose up)


def test_estimator_noise_is_seeded_and_mocap_frame_is_used():
    a = Estimator(EstimatorOptions(position_noise_m=0.1, seed=3))
    b = Estimator(EstimatorOptions(position_noise_m=0.1, seed=3))
    ea = a.estimate(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0))
    eb = b.estimate(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0))
    assert ea == eb and ea.position_ned_m != (0.0, 0.0, 0.0)
    e = Estimator(EstimatorOptions(mocap_timeout_s=0.5))
    assert e.note_mocap(1.0, (5.0, 0.0, -1.0), (0.0, 0.0, -1.0))
    est = e.estimate(1.2, (0.3, 0.0, -1.0), (1.0, 0, 0), (0, 0, 0))
    assert est.source == "mocap" and est.position_ned_m[0] == pytest.approx(5.3)
    assert not e.check_timeout(1.4)
    assert e.check_timeout(1.6) and not e.mocap_active
    assert e.estimate(1.6, (0.3, 0, -1), (0, 0, 0), (0, 0, 0)).source == "internal"


# ---------------------------------------------------------------- fuzzing the protocol layer
_GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                    st.sampled_from([0.0, 1.0, 21196.0, 6.0, 4.0, 3.0, -1.0, 1e9]))
_COMMANDS = (400, 176, 21, 22, 20, 185, 510, 511, 512, 520, 183, 0, 65535)


@settings(deadline=None, max_examples=60)
@given(st.binary(max_size=300))
def test_random_datagrams_never_raise(data):
    v = MockVehicle(VehicleOptions())
    v._on_datagram(data, ("127.0.0.1", 1))
    assert v.counters.handler_errors == 0 and v.counters.rx_datagrams == 1


@settings(deadline=None, max_examples=60)
@given(st.sampled_from(_COMMANDS), st.lists(_FLOATS, min_size=7, max_size=7),
       st.sampled_from([0, 1, 2]))
@example(176, [math.inf, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1)   # found by hypothesis: int(inf) OverflowError
@example(176, [math.nan, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1)
@example(176, [129.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0], 1)
@example(176, [129.0, 1e9, -1.0, 0.0, 0.0, 0.0, 0.0], 1)
def test_commands_with_any_params_never_break_the_handler(command, params, target):
    v = MockVehicle(VehicleOptions(system_id=1, ready_after_s=0.0))
    frame = _GCS.command_long_encode(target, 1, command, 0, *params).pack(_GCS)
    v._on_datagram(frame, ("127.0.0.1", 1))
    run(v, 0.02)
    assert v.counters.handler_errors == 0


@settings(deadline=None, max_examples=60)
@given(st.lists(_FLOATS, min_size=4, max_size=4), _FLOATS, st.integers(0, 255))
def test_attitude_setpoints_with_any_content_are_safe(q, thrust, mask):
    v = MockVehicle(VehicleOptions(system_id=1))
    frame = _GCS.set_attitude_target_encode(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust).pack(_GCS)
    v._on_datagram(frame, ("127.0.0.1", 1))
    att = v._offboard_att
    assert 0.0 <= att.thrust_norm <= 1.0
    assert all(math.isfinite(a) for a in (att.roll_rad, att.pitch_rad, att.yaw_rad))
    assert v.counters.handler_errors == 0


def test_rtl_climbs_returns_and_lands():
    v = MockVehicle(VehicleOptions(ready_after_s=0.0, position_ned_m=(0.0, 0.0, 0.0),
                                   params={"RTL_RETURN_ALT": 4.0}))
    run(v, 0.05)
    v.logic.note_setpoint(v.sim_time_s)
    v.logic.set_mode(v.sim_time_s, FlightMode.OFFBOARD)
    v.logic.arm(v.sim_time_s)
    v._offboard_kind = "trajectory"
    v._offboard_traj = TrajectorySetpoint(x_m=3.0, y_m=2.0, z_m=-2.0)
    for _ in range(int(6.0 / DT)):
        v.logic.note_setpoint(v.sim_time_s)
        v.step(DT)
    assert v.logic.set_mode(v.sim_time_s, FlightMode.AUTO_RTL).accepted
    max_alt = 0.0
    for _ in range(int(40.0 / DT)):
        v.step(DT)
        max_alt = max(max_alt, -v.plant.position_ned_m[2])
        if not v.logic.armed:
            break
    assert not v.logic.armed and v.plant.on_ground
    assert max_alt == pytest.approx(4.0, abs=0.4)
    assert math.hypot(*v.plant.position_ned_m[:2]) < 0.6
    phases = [e for _, e in v.logic.events if e.startswith("rtl")]
    assert phases == ["rtl return", "rtl land"]


def test_depleted_battery_cuts_the_motors():
    v = MockVehicle(VehicleOptions(ready_after_s=0.0, battery=BatteryParams(capacity_ah=0.002),
                                   battery_soc=0.2, params={"COM_LOW_BAT_ACT": 0}))
    run(v, 0.05)
    v.logic.set_mode(v.sim_time_s, FlightMode.AUTO_TAKEOFF)
    assert v.logic.arm(v.sim_time_s).accepted
    run(v, 30.0, until=lambda: not v.logic.armed)
    assert v.plant.battery.depleted and not v.logic.armed
    assert any(e == "killed" for _, e in v.logic.events)
    run(v, 5.0)
    assert v.plant.on_ground
