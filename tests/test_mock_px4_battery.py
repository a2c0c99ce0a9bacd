"""Battery through real MAVSDK: sag under load, failsafe by COM_LOW_BAT_ACT, arming refused."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from mock_px4_support import free_udp_port, mavsdk_client, system_by_id, wait_until
from swarmctl.sim.battery import BatteryParams
from swarmctl.sim.px4_modes import BatteryWarning
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions

pytestmark = pytest.mark.timeout(120)


@contextlib.asynccontextmanager
async def status_texts(tel: TelemetryAsync):
    texts: list[str] = []

    async def collect() -> None:
        async for st in tel.subscribe_status_text():
            texts.append(st.text)

    task = asyncio.create_task(collect())
    try:
        yield texts
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@pytest.mark.slow  # a real-time flight: scheduled with the others, first
async def test_voltage_sags_in_flight_then_critical_battery_lands_and_blocks_arming():
    port = free_udp_port()
    v = MockVehicle(VehicleOptions(
        system_id=51, client_port=port, ready_after_s=0.5,
        # 0.11 A h at ~4.6 A hover: LOW after ~1 s, CRITICAL after ~8 s, and still ~6 s of
        # charge left at CRITICAL, enough to land from 1.5 m before the pack is empty.
        battery=BatteryParams(capacity_ah=0.11), battery_soc=0.16,
        params={"COM_LOW_BAT_ACT": 2}))
    async with v, mavsdk_client(port) as sdk:
        s = await system_by_id(sdk, 51)
        tel, action, off = TelemetryAsync(s), ActionAsync(s), OffboardAsync(s)
        await tel.set_rate_battery(10.0)
        await wait_until(tel.health_all_ok, "health")
        await wait_until(lambda: v.logic.system_status == 3, "ready")
        idle_v = (await tel.battery()).voltage_v
        assert idle_v == pytest.approx(v.plant.battery.voltage_v, abs=0.05)
        async with status_texts(tel) as texts:
            await action.arm()
            await off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.5, 0.0))
            await off.start()
            await wait_until(lambda: v.last_estimate.position_ned_m[2] < -1.0, "airborne")
            await wait_until(lambda: _battery_below(tel, idle_v - 0.2), "voltage sag in flight")
            await wait_until(lambda: v.logic.battery_warning >= BatteryWarning.LOW, "low")
            # critical → COM_LOW_BAT_ACT = 2 → Land
            await wait_until(lambda: v.logic.mode.name == "AUTO_LAND", "battery failsafe land")
            t_fs = next(t for t, e in v.logic.events if e == "mode AUTO_LAND (battery CRITICAL)")
            t_low = next(t for t, e in v.logic.events if e == "battery LOW")
            t_crit = next(t for t, e in v.logic.events if e == "battery CRITICAL")
            assert t_low < t_crit == t_fs
            await wait_until(lambda: _mode_is(tel, FlightMode.LAND), "MAVSDK LAND")
            # offboard cannot take back control while the battery failsafe lands it
            assert not v.logic.set_mode(v.sim_time_s, v.logic.mode.OFFBOARD).accepted
            off.destroy()
            await wait_until(lambda: not v.logic.armed, "landed and disarmed", deadline_s=40)
            assert v.plant.on_ground
            assert not v.plant.battery.depleted  # landed by the failsafe, not by a power cut
            assert not any(e == "killed" for _, e in v.logic.events)
            with pytest.raises(ActionError) as err:
                await action.arm()
            assert "DENIED" in str(err.value)
            await wait_until(lambda: any("low battery" in t for t in texts), "denial reason")
            assert any("Low battery level" in t for t in texts)
            assert any("critical battery" in t for t in texts)


async def test_arming_refused_below_critical_threshold():
    port = free_udp_port()
    v = MockVehicle(VehicleOptions(system_id=52, client_port=port, ready_after_s=0.5,
                                   battery_soc=0.06))
    async with v, mavsdk_client(port) as sdk:
        s = await system_by_id(sdk, 52)
        tel, action = TelemetryAsync(s), ActionAsync(s)
        await wait_until(tel.health_all_ok, "health")
        await wait_until(lambda: v.sim_time_s > 0.6, "past boot")
        assert not (await tel.health()).is_armable
        async with status_texts(tel) as texts:
            with pytest.raises(ActionError):
                await action.arm()
            await wait_until(lambda: any("Arming denied: low battery" in t for t in texts),
                             "STATUSTEXT reason")
        assert not v.logic.armed
        assert v.logic.system_status == 5  # MAV_STATE_CRITICAL


async def _battery_below(tel: TelemetryAsync, volts: float) -> bool:
    return (await tel.battery()).voltage_v < volts


async def _mode_is(tel: TelemetryAsync, mode: FlightMode) -> bool:
    return await tel.flight_mode() == mode
