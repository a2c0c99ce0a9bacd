"""swarmctl.go: the ground station's decision, on a fake bus (the real flights: test_common_start.py)."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

from swarmctl.bus.schema import CommandAction
from swarmctl.go import go_when_ready


class _Bus:
    """The ground station's view: each drone's retained status, and the commands it sent."""

    drone = "ground"

    def __init__(self, **statuses) -> None:
        self.statuses = statuses
        self.sent: list[CommandAction] = []

    def set(self, drone: str, mode: str, online: bool = True) -> None:
        self.statuses[drone] = SimpleNamespace(t_s=time.time(), mode=mode, online=online)

    def status_of(self, drone):
        return self.statuses.get(drone)

    def publish_command(self, cmd) -> None:
        self.sent.append(cmd.action)
        if cmd.action == CommandAction.GO:  # the agents leave standby
            for d, st in self.statuses.items():
                self.set(d, "arm" if st.mode == "standby" else st.mode)


async def test_an_offline_status_of_a_drone_not_yet_heard_is_an_earlier_flights():
    """Flights back to back: the last flight's agents closed a second ago, their offline statuses are
    fresh. ``fly --distributed`` sent land at once and its new agents waited out their go timeout."""
    bus = _Bus()
    for d in ("leader", "f1"):
        bus.set(d, "landed", online=False)

    async def agents_come_up():
        await asyncio.sleep(0.3)
        bus.set("leader", "standby")
        await asyncio.sleep(0.3)
        bus.set("f1", "standby")

    task = asyncio.create_task(agents_come_up())
    result = await go_when_ready(bus, ["leader", "f1"], 10.0)
    await task
    assert result.sent and bus.sent[0] == CommandAction.GO, (result, bus.sent)


async def test_a_drone_heard_online_that_goes_offline_stops_the_start():
    bus = _Bus()
    bus.set("leader", "standby")
    bus.set("f1", "preflight")

    async def f1_dies():
        await asyncio.sleep(0.3)
        bus.set("f1", "preflight", online=False)  # its last will

    task = asyncio.create_task(f1_dies())
    result = await go_when_ready(bus, ["leader", "f1"], 10.0)
    await task
    assert not result.sent and result.reason == "f1 is offline" and bus.sent == [CommandAction.LAND], result
