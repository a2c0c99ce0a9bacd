"""swarmctl.link.drone_link against a real mock PX4 over UDP (real MAVSDK)."""

from __future__ import annotations

import asyncio
import math

import pytest

from swarm_configs import free_udp_ports
from swarmctl.link.drone_link import DroneLink, LinkError
from swarmctl.sim.plant import PlantParams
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
