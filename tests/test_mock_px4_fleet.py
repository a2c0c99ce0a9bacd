"""Several mock vehicles, one MAVSDK client; robustness against bad input and reconnects."""

from __future__ import annotations

import os
import socket

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink

from mock_px4_support import free_udp_port, mavsdk_client, sim_sleep, system_by_id, wait_until
from swarmctl.sim.fleet import Fleet, FleetThread, VehicleOptions, sitl_like_options
from swarmctl.sim.vehicle import MockVehicle

pytestmark = pytest.mark.timeout(120)


async def test_three_vehicles_one_mavsdk_distinct_ports_and_sysids():
    ports = [free_udp_port() for _ in range(3)]
    options = [VehicleOptions(system_id=11 + i, client_port=p, ready_after_s=0.5)
               for i, p in enumerate(ports)]
    async with Fleet(options) as fleet, mavsdk_client(*ports) as sdk:
        lines = fleet.describe()
        assert len(lines) == 3 and all(f"sysid={11 + i}" in lines[i] for i in range(3))
        systems = [await system_by_id(sdk, 11 + i) for i in range(3)]
        offboards = []
        for v, s in zip(fleet, systems, strict=True):
            tel, action = TelemetryAsync(s), ActionAsync(s)
            await wait_until(tel.health_all_ok, f"health {v.system_id}")
            await wait_until(lambda v=v: v.logic.system_status == 3, "ready")
            await action.arm()
            off = OffboardAsync(s)
            # different thrusts: each vehicle must get only its own setpoints
            thrust = float(v.params["MPC_THR_HOVER"]) + 0.04 * (1 + fleet.vehicles.index(v))
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, thrust))
            await off.start()
            offboards.append((off, thrust))
        await wait_until(lambda: all(v.last_estimate.position_ned_m[2] < -1.0 for v in fleet),
                         "all three above 1 m")
        for v, (_, thrust) in zip(fleet, offboards, strict=True):
            assert v.logic.mode.name == "OFFBOARD"
            assert v._offboard_att.thrust_norm == pytest.approx(thrust, abs=1e-6)
            assert v.counters.rx_wrong_target == 0
        # kill cuts the motors: every vehicle falls back to the ground, disarmed
        for s in systems:
            await ActionAsync(s).kill()
        await wait_until(lambda: all(v.plant.on_ground and not v.logic.armed for v in fleet),
                         "all killed and on the ground")
        assert all(v.plant.thrust_n == 0.0 for v in fleet)
        for off, _ in offboards:
            off.destroy()


def _raw_frames(sysid: int) -> list[bytes]:
    """Garbage, truncated, wrong-target, MAVLink-1 and unsupported traffic."""
    gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frames = [os.urandom(n) for n in (1, 7, 64, 280)]
    good = gcs.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   0, 21196, 0, 0, 0, 0, 0).pack(gcs)
    frames.append(good[:-3])  # truncated
    broken = bytearray(good)
    broken[-1] ^= 0xFF  # bad CRC
    frames.append(bytes(broken))
    # addressed to another system: a forced disarm that must NOT be obeyed
    frames.append(gcs.command_long_encode(sysid + 50, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                          0, 0, 21196, 0, 0, 0, 0, 0).pack(gcs))
    frames.append(gcs.set_attitude_target_encode(0, sysid + 50, 1, 7, [1, 0, 0, 0], 0, 0, 0,
                                                 0.0).pack(gcs))
    frames.append(gcs.set_attitude_target_encode(0, sysid, 1, 7, [float("nan")] * 4, 0, 0, 0,
                                                 0.0).pack(gcs))  # NaN quaternion
    frames.append(gcs.command_long_encode(sysid, 1, mavlink.MAV_CMD_DO_SET_SERVO, 0,
                                          1, 1500, 0, 0, 0, 0, 0).pack(gcs))  # unsupported
    frames.append(gcs.debug_encode(0, 1, 2.0).pack(gcs))  # valid but unhandled
    frames.append(b"\xfe\x09\x00\xff\xbe\x00" + bytes(9) + b"\x00\x00")  # MAVLink-1-ish
    return frames


async def test_garbage_and_unsupported_commands_leave_it_flying_and_answering():
    port = free_udp_port()
    v = MockVehicle(VehicleOptions(system_id=21, client_port=port, ready_after_s=0.5))
    async with v, mavsdk_client(port) as sdk:
        s = await system_by_id(sdk, 21)
        tel, action, off = TelemetryAsync(s), ActionAsync(s), OffboardAsync(s)
        await wait_until(tel.health_all_ok, "health")
        await wait_until(lambda: v.logic.system_status == 3, "ready")
        await action.arm()
        hover = float(v.params["MPC_THR_HOVER"])
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, hover + 0.06))
        await off.start()
        await wait_until(lambda: v.last_estimate.position_ned_m[2] < -1.0, "airborne")
        before = v.counters.tx_messages
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for _ in range(5):
                for frame in _raw_frames(21):
                    raw.sendto(frame, v.local_address)
        await sim_sleep(v, 1.0)
        c = v.counters
        assert c.rx_bad > 0 and c.rx_wrong_target >= 10 and c.rx_unknown >= 5
        assert c.rx_invalid >= 5 and c.handler_errors == 0
        assert c.commands[mavlink.MAV_CMD_DO_SET_SERVO] == 5
        assert v.logic.armed and v.logic.mode.name == "OFFBOARD" and not v.plant.on_ground
        assert v.counters.tx_messages > before  # still streaming
        await action.land()  # still answering commands
        await wait_until(lambda: v.logic.mode.name == "AUTO_LAND", "land accepted")
        off.destroy()


async def test_unsupported_and_wrong_target_seen_by_a_raw_client():
    """ACK semantics checked with a plain pymavlink socket acting as the ground station."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs_sock:
        gcs_sock.bind(("127.0.0.1", 0))
        gcs_sock.setblocking(False)
        gcs_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        port = gcs_sock.getsockname()[1]
        v = MockVehicle(VehicleOptions(system_id=22, client_port=port))
        gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        async with v:
            acks: list = []

            def drain() -> None:
                while True:
                    try:
                        data = gcs_sock.recv(4096)
                    except BlockingIOError:
                        break
                    acks.extend(m for m in parser.parse_buffer(data) or ()
                                if m.get_type() == "COMMAND_ACK")

            async def send_and_collect(frame: bytes) -> None:
                drain()  # telemetry must not fill the receive buffer and drop the ACK
                gcs_sock.sendto(frame, v.local_address)
                await sim_sleep(v, 0.2)
                drain()

            await send_and_collect(gcs.command_long_encode(
                22, 1, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0).pack(gcs))
            await send_and_collect(gcs.command_long_encode(
                99, 1, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0).pack(gcs))
            await send_and_collect(gcs.command_long_encode(
                22, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 9999, 0, 0, 0, 0, 0, 0).pack(gcs))
            await send_and_collect(gcs.command_long_encode(  # OFFBOARD, no setpoint stream
                22, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0).pack(gcs))
            await send_and_collect(gcs.command_long_encode(
                22, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000, 0, 0, 0, 0, 0).pack(gcs))
            # the interval set above (10 ms) is what the vehicle now sends, on its own clock
            n0, t0 = v.counters.sent_by_type["LOCAL_POSITION_NED"], v.sim_time_s
            await sim_sleep(v, 1.0)
            n, dt = v.counters.sent_by_type["LOCAL_POSITION_NED"] - n0, v.sim_time_s - t0
            assert 0.9 * 100 * dt <= n <= 1.1 * 100 * dt + 1
            await send_and_collect(gcs.command_long_encode(  # -1 disables the stream
                22, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1, 0, 0, 0, 0, 0).pack(gcs))
            n0 = v.counters.sent_by_type["LOCAL_POSITION_NED"]
            await sim_sleep(v, 0.5)
            assert v.counters.sent_by_type["LOCAL_POSITION_NED"] == n0
        results = [(a.command, a.result, a.target_system) for a in acks]
        assert results == [
            (mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_RESULT_UNSUPPORTED, 245),
            (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_UNSUPPORTED, 245),
            (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED, 245),
            (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 245),
            (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 245),
        ]
        assert v.counters.rx_wrong_target == 1


async def test_client_that_disappears_and_comes_back_is_served_again():
    port = free_udp_port()
    v = MockVehicle(VehicleOptions(system_id=31, client_port=port, ready_after_s=0.5))
    async with v:
        async with mavsdk_client(port) as sdk:
            s = await system_by_id(sdk, 31)
            await wait_until(TelemetryAsync(s).health_all_ok, "health (first client)")
        tx_before = v.counters.tx_messages
        await sim_sleep(v, 1.5)  # nobody listening: sends keep going, errors are counted
        assert v.counters.tx_messages > tx_before
        async with mavsdk_client(port) as sdk:
            s = await system_by_id(sdk, 31)
            tel = TelemetryAsync(s)
            await wait_until(tel.health_all_ok, "health (second client)")
            await wait_until(lambda: v.logic.system_status == 3, "ready")
            await ActionAsync(s).arm()
            await wait_until(tel.armed, "armed through the second client")
        assert v.counters.handler_errors == 0


def test_fleet_thread_for_synchronous_callers():
    options = sitl_like_options(2, client_port=free_udp_port(), first_system_id=41, seed=7)
    with FleetThread(options) as fleet:
        lines = fleet.describe()
        assert [ln.split()[3] for ln in lines] == ["sysid=41", "sysid=42"]
        assert fleet.call(lambda f: [v.running for v in f]) == [True, True]
    assert not any(v.running for v in fleet.vehicles)


def test_duplicate_sysid_towards_one_client_is_rejected():
    port = free_udp_port()
    with pytest.raises(ValueError, match="merge"):
        Fleet([VehicleOptions(system_id=1, client_port=port)] * 2)


async def test_two_vehicles_can_share_one_client_port_with_distinct_sysids():
    port = free_udp_port()
    options = [VehicleOptions(system_id=s, client_port=port, ready_after_s=0.3) for s in (61, 62)]
    async with Fleet(options) as fleet, mavsdk_client(port) as sdk:
        a, b = await system_by_id(sdk, 61), await system_by_id(sdk, 62)
        tel_a, tel_b = TelemetryAsync(a), TelemetryAsync(b)
        await wait_until(lambda: all(v.logic.system_status == 3 for v in fleet), "ready")
        await ActionAsync(b).arm()
        await wait_until(tel_b.armed, "b armed in telemetry")
        assert [v.logic.armed for v in fleet] == [False, True]
        assert not await tel_a.armed()
