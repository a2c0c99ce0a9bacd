"""Real MAVSDK 4 against one mock PX4 over UDP: a whole offboard flight, params, failsafes.

Time-based assertions use the vehicle's simulated clock (``vehicle.sim_time_s`` and the
``logic.events`` log), never wall-clock durations measured by the test.
"""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    AngularVelocityBody,
    Covariance,
    MocapAsync,
    Odometry,
    PositionBody,
    Quaternion,
    SpeedBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync, TelemetryError

from mock_px4_support import free_udp_port, mavsdk_client, sim_sleep, system_by_id, wait_until
from swarmctl.mocap.forward import odometry_message, pose_covariance
from swarmctl.sim.px4_estimator import SENSOR_VISION_POSITION
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions

pytestmark = pytest.mark.timeout(120)


@contextlib.asynccontextmanager
async def flight_setup(system_id: int = 3, **params):
    port = free_udp_port()
    vehicle = MockVehicle(VehicleOptions(system_id=system_id, client_port=port, params=params,
                                         ready_after_s=0.5))
    async with vehicle, mavsdk_client(port) as sdk:
        system = await system_by_id(sdk, system_id)
        yield vehicle, system


async def stream_attitude(offboard: OffboardAsync, thrust_fn, stop: asyncio.Event) -> None:
    """Send attitude+thrust setpoints at ~50 Hz until ``stop`` is set."""
    while not stop.is_set():
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, thrust_fn()))
        await asyncio.sleep(0.02)


@pytest.mark.slow  # a real-time flight: scheduled with the others, first
async def test_offboard_attitude_flight_hold_land_disarm():
    async with flight_setup(system_id=3, COM_OBL_RC_ACT=5, COM_OF_LOSS_T=1.0) as (v, system):
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await wait_until(tel.health_all_ok, "health_all_ok")
        await wait_until(lambda: v.logic.system_status == 3, "STANDBY (ready to arm)")
        assert not await tel.armed()

        await action.arm()
        await wait_until(tel.armed, "armed in telemetry")
        hover = float(v.params["MPC_THR_HOVER"])
        thrust = {"value": hover + 0.08}
        stop = asyncio.Event()
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, thrust["value"]))
        await offboard.start()
        sender = asyncio.create_task(stream_attitude(offboard, lambda: thrust["value"], stop))
        try:
            await wait_until(lambda: v.logic.mode.name == "OFFBOARD", "vehicle in OFFBOARD")
            await wait_until(lambda: _flight_mode_is(tel, FlightMode.OFFBOARD), "MAVSDK OFFBOARD")
            # climb above 1 m (NED: down < -1)
            await wait_until(lambda: v.last_estimate.position_ned_m[2] < -1.2, "climb > 1.2 m")
            pv = await tel.position_velocity_ned()
            assert pv.position.down_m < -1.0
            assert await tel.in_air()
            thrust["value"] = hover  # roughly hold
        finally:
            stop.set()
            await sender
        # MAVSDK keeps re-sending the last setpoint at 20 Hz while the plugin object lives:
        # destroying it is what stops the stream (gotcha 2 in the notes).
        offboard.destroy()
        del offboard
        # setpoints stopped: the vehicle must fail over to Hold within COM_OF_LOSS_T + 0.5 s
        await wait_until(lambda: v.logic.mode.name == "AUTO_LOITER", "failsafe hold")
        last_sp = v.logic.last_setpoint_s  # no setpoint can arrive any more
        t_lost = next(t for t, e in v.logic.events if e.startswith("offboard lost"))
        assert last_sp < t_lost <= last_sp + 1.0 + 0.5
        assert t_lost - last_sp >= 1.0 - 0.01
        await wait_until(lambda: _flight_mode_is(tel, FlightMode.HOLD), "MAVSDK HOLD")
        # hold keeps altitude (well above ground, in the air) for 2 simulated seconds
        z_hold = v.last_estimate.position_ned_m[2]
        await sim_sleep(v, 2.0)
        assert abs(v.last_estimate.position_ned_m[2] - z_hold) < 0.5
        assert v.logic.armed and not v.logic.landed

        await action.land()
        await wait_until(lambda: _flight_mode_is(tel, FlightMode.LAND), "MAVSDK LAND")
        await wait_until(lambda: not v.logic.armed, "auto-disarm after landing", deadline_s=40)
        assert v.plant.on_ground and v.logic.landed
        landed_t = next(t for t, e in v.logic.events if e == "landed")
        disarm_t = next(t for t, e in v.logic.events if e.startswith("auto-disarmed"))
        assert disarm_t - landed_t == pytest.approx(float(v.params["COM_DISARM_LAND"]), abs=0.05)
        await wait_until(lambda: _not(tel.armed()), "MAVSDK sees disarmed")
        # a landed, disarmed vehicle stays on the ground
        await sim_sleep(v, 1.0)
        assert v.plant.position_ned_m[2] == 0.0
        assert v.counters.handler_errors == 0


async def test_offboard_refused_without_setpoints_then_velocity_and_land_failsafe():
    async with flight_setup(system_id=4, COM_OBL_RC_ACT=4, COM_OF_LOSS_T=0.5) as (v, system):
        tel, action = TelemetryAsync(system), ActionAsync(system)
        await wait_until(tel.health_all_ok, "health_all_ok")
        await wait_until(lambda: v.logic.system_status == 3, "ready")
        # Starting offboard with no setpoint: MAVSDK refuses locally (NO_SETPOINT_SET); the
        # vehicle's own DENIED for a bare DO_SET_MODE is checked in test_mock_px4_fleet.
        offboard = OffboardAsync(system)
        with pytest.raises(OffboardError):
            await offboard.start()
        assert v.counters.commands[176] == 0 and v.logic.mode.name != "OFFBOARD"
        await action.arm()
        await action.disarm()  # MAVSDK sends param2 = NaN for a normal disarm
        assert not v.logic.armed
        await action.arm()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
        await offboard.start()
        await wait_until(lambda: v.last_estimate.position_ned_m[2] < -1.5, "velocity climb")
        vz = v.last_estimate.velocity_ned_mps[2]
        assert -1.3 < vz < -0.7  # tracks the commanded 1 m/s up
        offboard.destroy()  # the stream stops (like dropping the plugin object)
        del offboard
        await wait_until(lambda: v.logic.mode.name == "AUTO_LAND", "land failsafe")
        last_sp = v.logic.last_setpoint_s
        t_lost = next(t for t, e in v.logic.events if e.startswith("offboard lost"))
        assert t_lost - last_sp <= 0.5 + 0.5
        await wait_until(lambda: _flight_mode_is(tel, FlightMode.LAND), "MAVSDK LAND")


async def test_params_via_mavsdk_param_plugin_and_message_rates():
    async with flight_setup(system_id=5) as (v, system):
        param, tel = ParamAsync(system), TelemetryAsync(system)
        # set_rate_* → MAV_CMD_SET_MESSAGE_INTERVAL; the rate is then what the vehicle sends
        await tel.set_rate_position_velocity_ned(100.0)
        n0, t0 = v.counters.sent_by_type["LOCAL_POSITION_NED"], v.sim_time_s
        await sim_sleep(v, 1.0)
        rate = (v.counters.sent_by_type["LOCAL_POSITION_NED"] - n0) / (v.sim_time_s - t0)
        assert 90.0 < rate < 110.0
        await tel.set_rate_battery(5.0)
        with pytest.raises(TelemetryError):  # no RC_CHANNELS stream: DENIED like PX4 would
            await tel.set_rate_rc_status(5.0)
        assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 0
        assert await param.get_param_int("COM_LOW_BAT_ACT") == 0
        for name, value in (("BAT_LOW_THR", 0.15), ("BAT_CRIT_THR", 0.07),
                            ("BAT_EMERGEN_THR", 0.05)):
            assert await param.get_param_float(name) == pytest.approx(value)
        hover = await param.get_param_float("MPC_THR_HOVER")
        assert hover == pytest.approx(v.params["MPC_THR_HOVER"], abs=1e-6)
        assert 0.3 < hover < 0.8
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        await param.set_param_float("COM_OF_LOSS_T", 0.7)
        assert v.params["COM_OBL_RC_ACT"] == 4
        assert v.params["COM_OF_LOSS_T"] == pytest.approx(0.7)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
        with pytest.raises(ParamError):  # float setter on an INT32 parameter
            await param.set_param_float("COM_OBL_RC_ACT", 0.7)
        assert v.params["COM_OBL_RC_ACT"] == 4
        all_params = await param.get_all_params()
        names = {p.name for p in all_params.int_params} | {p.name for p in all_params.float_params}
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER"} <= names


async def test_mocap_becomes_position_source_and_its_loss_is_reported():
    async with flight_setup(system_id=6) as (v, system):
        tel, mocap = TelemetryAsync(system), MocapAsync(system)
        await wait_until(tel.health_all_ok, "health_all_ok")
        texts: list[str] = []

        async def collect() -> None:
            async for st in tel.subscribe_status_text():
                texts.append(st.text)

        collector = asyncio.create_task(collect())
        try:
            for _ in range(20):  # mocap frame offset by 1 m north from the truth
                await mocap.set_vision_position_estimate(VisionPositionEstimate(
                    0, PositionBody(1.0, 0.0, 0.0), AngleBody(0.0, 0.0, 0.0),
                    Covariance([float("nan")])))
                await asyncio.sleep(0.02)
            await wait_until(lambda: v.last_estimate.source == "mocap", "mocap fused")
            assert v.last_estimate.position_ned_m[0] == pytest.approx(1.0, abs=1e-6)
            await wait_until(lambda: _position_north_close(tel, 1.0), "LOCAL_POSITION_NED from mocap")
            assert v._sensor_bits()[2] & SENSOR_VISION_POSITION
            # stop mocap: fall back to the internal source and tell the client
            await wait_until(lambda: v.last_estimate.source == "internal", "mocap timeout")
            assert not v._sensor_bits()[2] & SENSOR_VISION_POSITION
            await wait_until(lambda: any("Vision position fusion stopped" in t for t in texts),
                             "STATUSTEXT about vision loss")
            # ODOMETRY from MAVSDK's set_odometry carries estimator_type MOCAP, which PX4 v1.16's
            # EKF2 ignores (measured on SITL): the mock ignores it too, and counts it
            samples = v.estimator.mocap_samples
            for _ in range(10):
                await mocap.set_odometry(Odometry(
                    0, Odometry.MavFrame.MOCAP_NED, PositionBody(0.0, -2.0, 0.0),
                    Quaternion(1.0, 0.0, 0.0, 0.0), SpeedBody(0.0, 0.0, 0.0),
                    AngularVelocityBody(0.0, 0.0, 0.0), Covariance([float("nan")]),
                    Covariance([float("nan")])))
                await asyncio.sleep(0.02)
            await wait_until(lambda: v.counters.rx_odometry_unfused >= 10, "MOCAP odometry counted")
            assert v.estimator.mocap_samples == samples and v.counters.rx_invalid == 0
            # ODOMETRY with estimator_type VISION, as swarmctl forwards it (MavlinkDirect), is fused
            direct = MavlinkDirectAsync(system)
            for _ in range(10):
                await direct.send_message(odometry_message(
                    (0.0, -2.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, pose_covariance(0.01, 0.01), 0.1, 0))
                await asyncio.sleep(0.02)
            await wait_until(lambda: v.estimator.mocap_samples >= samples + 10, "VISION odometry in")
            await wait_until(lambda: abs(v.last_estimate.position_ned_m[1] + 2.0) < 1e-6
                             or v.last_estimate.source == "internal", "odometry fused")
        finally:
            collector.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await collector


async def _flight_mode_is(tel: TelemetryAsync, mode: FlightMode) -> bool:
    return await tel.flight_mode() == mode


async def _position_north_close(tel: TelemetryAsync, north_m: float) -> bool:
    pv = await tel.position_velocity_ned()
    return abs(pv.position.north_m - north_m) < 0.05


async def _not(aw) -> bool:
    return not await aw
