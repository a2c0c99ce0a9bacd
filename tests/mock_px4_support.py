"""Shared helpers for the mock-PX4 integration tests (real MAVSDK over real UDP).

Waits poll the vehicle's own simulated clock or MAVSDK's latest values; a generous
wall-clock *deadline* only turns a hang into a failure and is never what is asserted.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

from free_ports import free_port

DEADLINE_S = 30.0


def free_udp_port() -> int:
    """A UDP port that is free right now (this xdist worker's block: ``free_ports``)."""
    return free_port()


async def wait_until(pred: Callable[[], bool | Awaitable[bool]], what: str,
                     deadline_s: float = DEADLINE_S, poll_s: float = 0.05) -> None:
    """Poll ``pred`` until true; fail (not measure) after ``deadline_s`` of wall time."""
    loop = asyncio.get_running_loop()
    end = loop.time() + deadline_s
    while True:
        value = pred()
        if asyncio.iscoroutine(value) or isinstance(value, Awaitable):
            value = await value
        if value:
            return
        if loop.time() > end:
            raise AssertionError(f"timed out waiting for: {what}")
        await asyncio.sleep(poll_s)


@contextlib.asynccontextmanager
async def mavsdk_client(*ports: int):
    """A ground-station Mavsdk listening on ``udpin://0.0.0.0:PORT`` for every port."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    sdk = Mavsdk(cfg)
    try:
        for port in ports:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        yield sdk
    finally:
        sdk.destroy()


async def system_by_id(sdk: Mavsdk, system_id: int, deadline_s: float = DEADLINE_S):
    """The connected System with ``system_id`` (waits for discovery)."""
    found = {}

    async def look() -> bool:
        for s in await sdk.get_systems():
            if await s.get_system_id() == system_id and await s.is_connected():
                found["s"] = s
                return True
        return False

    await wait_until(look, f"system {system_id} discovered", deadline_s)
    return found["s"]


async def sim_sleep(vehicle, duration_s: float) -> None:
    """Wait until the vehicle's simulated clock advanced by ``duration_s``."""
    t_end = vehicle.sim_time_s + duration_s
    await wait_until(lambda: vehicle.sim_time_s >= t_end, f"sim time {t_end:.1f} s",
                     deadline_s=DEADLINE_S + 3 * duration_s)
