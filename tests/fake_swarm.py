"""Drones on a real broker without vehicles: one real, authenticated PeerBus per drone (the swarm's
own keys, as `fly` makes them) publishing states and retained statuses like an agent does.

For monitor and bus-dump tests that need traffic but not flight dynamics; the flight tests use
real agents on the mock fleet instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from swarmctl.bus.auth import MessageAuth
from swarmctl.bus.peer_bus import PeerBus
from swarmctl.bus.schema import SCHEMA_VERSION, StateMsg
from swarmctl.security import store


class FakeSwarm:
    """Drones of ``swarm`` publishing at ``rate_hz`` while the context is open.

    Attributes
    ----------
    buses : dict of str to PeerBus
        Drone id -> its bus (``bus.commands`` holds what it received).
    skip : dict of str to int
        Drone id -> every n-th state is not published (message loss); 0 = none.
    """

    def __init__(self, url: str, swarm: str, roles: dict[str, str], rate_hz: float = 20.0) -> None:
        self.url, self.swarm, self.roles, self.rate_hz = url, swarm, roles, rate_hz
        self.root = store.default_root(swarm)
        store.ensure(self.root, swarm, list(roles))
        self.buses: dict[str, PeerBus] = {}
        self.skip: dict[str, int] = {}
        self.seq = 0
        self._task: asyncio.Task | None = None

    async def __aenter__(self) -> FakeSwarm:
        for drone, role in self.roles.items():
            auth = MessageAuth(store.load_member(self.root, drone).keys)
            bus = PeerBus(self.url, self.swarm, drone, [], role=role, auth=auth)
            await bus.start()
            assert await bus.wait_connected(10.0), f"{self.swarm}/{drone} could not connect"
            bus.update_status(mode="profile", armed=True, battery_v=12.1, battery_pct=87.0, px4_mode="OFFBOARD",
                              statustext="Armed by external command",
                              reason=f"{drone}: in-neighbour started the profile")
            self.buses[drone] = bus
        self._task = asyncio.create_task(self._publish())
        return self

    async def __aexit__(self, *exc) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        for bus in self.buses.values():
            await bus.close(reason="landed")

    async def _publish(self) -> None:
        while True:
            self.seq += 1
            for drone, bus in self.buses.items():
                n = self.skip.get(drone, 0)
                if n and self.seq % n == 0:
                    continue
                bus.publish_state(StateMsg(SCHEMA_VERSION, drone, self.seq, time.time(), (-0.3, 0.0), -1.5, 0.1, -0.3,
                                           "profile", 12.1, 0.5, 0.002 if self.roles[drone] != "leader" else None,
                                           4.7))
            await asyncio.sleep(1.0 / self.rate_hz)
