"""swarmctl.link.drone_link against a real mock PX4 over UDP (real MAVSDK)."""

from __future__ import annotations

import asyncio
import contextlib
import math

import pytest

from mock_px4_support import wait_until
from swarm_configs import free_udp_ports
from swarmctl.link.drone_link import DroneLink, LinkError
from swarmctl.sim.plant import PlantParams
from swarmctl.sim.px4_modes import FlightMode
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions


async def test_connect_timeout_names_url_and_system_id():
    (port,) = free_udp_ports(1)
    link = DroneLink("f9", f"udpin://0.0.0.0:{port}", 9)
    with pytest.raises(LinkError) as info:
        await link.connect(timeout_s=1.0)
    msg = str(info.value)
    assert "f9" in msg and "system id 9" in msg and f"udpin://0.0.0.0:{port}" in msg and "nothing answered" in msg


async def test_rejected_url_is_a_clear_error():
    link = DroneLink("f1", "udpin://:14540", 2)
    with pytest.raises(LinkError, match="MAVSDK rejected the connection"):
        await link.connect(timeout_s=1.0)


async def test_wrong_system_id_is_reported():
    (port,) = free_udp_ports(1)
    async with MockVehicle(VehicleOptions(system_id=7, client_port=port, ready_after_s=0.0)):
        link = DroneLink("f1", f"udpin://0.0.0.0:{port}", 2)
        with pytest.raises(LinkError, match=r"saw system ids \[7\]"):
            await link.connect(timeout_s=3.0)


async def test_latest_value_telemetry_and_param():
    (port,) = free_udp_ports(1)
    params = PlantParams.from_model(payload_kg=0.05)
    async with MockVehicle(VehicleOptions(system_id=3, client_port=port, plant=params, ready_after_s=0.0)):
        link = DroneLink("f2", f"udpin://0.0.0.0:{port}", 3)
        await link.connect(timeout_s=10.0)
        try:
            await link.wait_healthy(10.0)
            hover = await link.read_param_float("MPC_THR_HOVER")
            assert 0.4 < hover < 0.7
            first = link.state.pv_time_s
            async with asyncio.timeout(10.0):  # the slot keeps being refreshed by the drain task
                while link.state.pv_time_s <= first:
                    await asyncio.sleep(0.01)
            st = link.state
            assert st.landed_state == "ON_GROUND" and not st.armed
            assert math.isfinite(st.battery_v) and st.battery_v > 10
            with pytest.raises(LinkError, match="cannot read NO_SUCH_PARAM"):
                await link.read_param_float("NO_SUCH_PARAM")
        finally:
            await link.close()


# ---------------------------------------------------------------- commands against the mock vehicle
# Each command is driven through DroneLink only; what is asserted is the vehicle's own state (its
# flight logic, the setpoint it stored) and what MAVSDK reports back into ``link.state``.

@contextlib.asynccontextmanager
async def _linked(system_id: int, **options):
    """A mock vehicle on a free port and a DroneLink connected to it, healthy."""
    (port,) = free_udp_ports(1)
    opts = {"ready_after_s": 0.0, **options}
    async with MockVehicle(VehicleOptions(system_id=system_id, client_port=port, **opts)) as v:
        link = DroneLink(f"d{system_id}", f"udpin://0.0.0.0:{port}", system_id)
        await link.connect(timeout_s=10.0)
        try:
            await link.wait_healthy(10.0)
            yield v, link
        finally:
            await link.close()


async def _armed_in_offboard(v: MockVehicle, link: DroneLink, thrust: float, yaw_deg: float = 0.0) -> None:
    await wait_until(lambda: v.logic.system_status == 3, "STANDBY (ready to arm)")
    await link.arm(timeout_s=5.0)
    await link.start_offboard(thrust, yaw_deg)
    await wait_until(lambda: v.logic.mode is FlightMode.OFFBOARD, "vehicle in OFFBOARD")


async def test_drone_link_arm_and_disarm_reach_the_vehicle():
    async with _linked(21) as (v, link):
        await wait_until(lambda: v.logic.system_status == 3, "STANDBY (ready to arm)")
        assert not v.logic.armed and not link.state.armed
        await link.arm()
        assert v.logic.armed  # the command was acknowledged, so the vehicle's logic has armed
        await wait_until(lambda: link.state.armed, "armed reported back by telemetry")
        assert link.state.armed_seen_s > 0
        await link.disarm()
        assert not v.logic.armed
        await wait_until(lambda: not link.state.armed, "disarmed reported back by telemetry")


async def test_drone_link_arm_before_ready_is_a_link_error_then_retries_until_ready():
    # Not ready for 1.5 simulated seconds: an arm without a retry window is refused at once, with
    # the command named; with a window it keeps retrying the denial until the vehicle arms.
    async with _linked(22, ready_after_s=1.5) as (v, link):
        assert v.sim_time_s < 1.5
        with pytest.raises(LinkError, match=r"d22 \(system id 22 on .*\): arm failed"):
            await link.arm(timeout_s=0.0)
        assert not v.logic.armed
        await link.arm(timeout_s=20.0)
        assert v.logic.armed and v.sim_time_s >= 1.5
        assert v.counters.commands[400] >= 2  # MAV_CMD_COMPONENT_ARM_DISARM: denied, then accepted


async def test_drone_link_start_offboard_sends_the_level_setpoint_then_enters_offboard():
    async with _linked(23) as (v, link):
        await _armed_in_offboard(v, link, thrust=0.3, yaw_deg=30.0)
        att = v._offboard_att
        assert att.thrust_norm == pytest.approx(0.3, abs=1e-6)
        assert att.yaw_rad == pytest.approx(math.radians(30.0), abs=1e-5)
        assert att.roll_rad == pytest.approx(0.0, abs=1e-6) and att.pitch_rad == pytest.approx(0.0, abs=1e-6)
        assert link.setpoints_sent == 1
        await wait_until(lambda: link.state.flight_mode == "OFFBOARD", "OFFBOARD reported back")
        assert link.state.offboard_seen_s > 0


async def test_drone_link_set_attitude_reaches_the_vehicle_in_degrees_and_thrust():
    async with _linked(24) as (v, link):
        await _armed_in_offboard(v, link, thrust=0.2)
        await link.set_attitude(5.0, -3.0, 10.0, 0.35)
        assert link.setpoints_sent == 2

        def received() -> bool:
            att = v._offboard_att
            return math.isclose(att.thrust_norm, 0.35, abs_tol=1e-6)

        await wait_until(received, "the new setpoint stored by the vehicle")
        att = v._offboard_att
        assert att.roll_rad == pytest.approx(math.radians(5.0), abs=1e-5)
        assert att.pitch_rad == pytest.approx(math.radians(-3.0), abs=1e-5)
        assert att.yaw_rad == pytest.approx(math.radians(10.0), abs=1e-5)


async def test_drone_link_land_brings_the_vehicle_down_and_disarms_it():
    async with _linked(25) as (v, link):
        hover = float(v.params["MPC_THR_HOVER"])
        await _armed_in_offboard(v, link, thrust=hover + 0.1)
        await wait_until(lambda: v.last_estimate.position_ned_m[2] < -1.0, "climbed above 1 m")
        await link.set_attitude(0.0, 0.0, 0.0, hover)
        await link.land()
        assert v.logic.mode is FlightMode.AUTO_LAND
        await wait_until(lambda: link.state.flight_mode == "LAND", "LAND reported back")
        await wait_until(lambda: v.logic.landed and not v.logic.armed, "touched down and disarmed",
                         deadline_s=60.0)
        assert v.plant.on_ground
        await wait_until(lambda: link.state.landed_state == "ON_GROUND" and not link.state.armed,
                         "on the ground, disarmed, reported back")


async def test_drone_link_commands_without_a_vehicle_answer_are_link_errors():
    # The vehicle stops answering: a command's failure names the drone and the command.
    async with _linked(26) as (v, link):
        await v.stop()
        with pytest.raises(LinkError, match=r"d26 \(system id 26 .*\): land failed"):
            await link.land()


async def test_close_waits_for_a_command_its_caller_gave_up_on():
    """A land command the vehicle never acknowledges, whose caller is cancelled (the agent's land
    retry when the vehicle touches down meanwhile): MAVSDK's call still runs in an executor thread
    until its own timeout. Before, ``close`` destroyed MAVSDK under it, the thread never returned
    and ``asyncio.run`` waited for it at exit: ``swarmctl fly`` of 50 drones hung after its summary."""
    from pymavlink import mavutil

    land = mavutil.mavlink.MAV_CMD_NAV_LAND
    async with _linked(27) as (v, link):
        answer = v._command_received
        unanswered = []

        def drop_land(msg, command, p):  # the vehicle hears nothing of a land command
            if command == land:
                unanswered.append(command)
                return None
            return answer(msg, command, p)

        v._command_received = drop_land
        attempt = asyncio.create_task(link.land())
        await wait_until(lambda: unanswered, "the land command at the vehicle")
        attempt.cancel()
        with pytest.raises(asyncio.CancelledError):
            await attempt
        assert link._in_flight  # MAVSDK's call goes on without its caller
        await link.close()
        assert not link._in_flight  # answered (MAVSDK's timeout) before MAVSDK was destroyed
        loop = asyncio.get_running_loop()
        await asyncio.wait_for(loop.shutdown_default_executor(), 30.0)  # no thread left blocked
