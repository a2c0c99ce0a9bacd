"""swarmctl.go: the ground station's decision, on a fake bus (the real flights: test_common_start.py)."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

from swarmctl import go
from swarmctl.bus.schema import CommandAction
from swarmctl.go import FRESH_S, go_when_ready, modes_of


class _Bus:
    """The ground station's view: each drone's retained status, and the commands it sent. The first
    ``lose_gos`` gos are lost (the agents stay in standby); after the others they arm."""

    drone = "ground"

    def __init__(self, lose_gos: int = 0) -> None:
        self.statuses: dict = {}
        self.sent: list[CommandAction] = []
        self.lose_gos = lose_gos

    def set(self, drone: str, mode: str, online: bool = True, age_s: float = 0.0) -> None:
        self.statuses[drone] = SimpleNamespace(t_s=time.time() - age_s, mode=mode, online=online)

    def status_of(self, drone):
        return self.statuses.get(drone)

    def publish_command(self, cmd) -> None:
        assert cmd.sender == "ground"
        self.sent.append(cmd.action)
        if cmd.action == CommandAction.GO:
            if self.lose_gos:
                self.lose_gos -= 1
                return
            for d, st in self.statuses.items():
                self.set(d, "arm" if st.mode == "standby" else st.mode)


async def later(delay_s: float, fn, *args) -> None:
    await asyncio.sleep(delay_s)
    fn(*args)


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


async def test_an_offline_status_that_arrives_after_the_wait_began_is_an_earlier_flights_too():
    """The retained statuses come in after the ground station subscribed: a drone first unheard, then
    offline (the last flight's will), then in standby, is not a drone that went offline."""
    bus = _Bus()
    bus.set("leader", "standby")
    tasks = [asyncio.create_task(later(0.3, bus.set, "f1", "landed", False)),
             asyncio.create_task(later(0.6, bus.set, "f1", "standby"))]
    result = await go_when_ready(bus, ["leader", "f1"], 10.0)
    await asyncio.gather(*tasks)
    assert result.sent and bus.sent == [CommandAction.GO], (result, bus.sent)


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


async def test_a_status_older_than_fresh_s_is_an_earlier_flights_whatever_it_says():
    bus = _Bus()
    bus.set("leader", "standby", age_s=FRESH_S + 1.0)  # an earlier flight's standby: no go on it
    bus.set("f1", "failed", age_s=FRESH_S + 1.0)  # an earlier flight's failure: no land on it
    assert modes_of(bus, ["leader", "f1", "f2"], time.time() - FRESH_S) == {"leader": "-", "f1": "-", "f2": "-"}
    assert modes_of(bus, ["leader", "f1"]) == {"leader": "standby", "f1": "failed"}  # no bound by default
    bus.set("f2", "preflight", online=False, age_s=1.0)
    assert modes_of(bus, ["f2"], time.time() - FRESH_S) == {"f2": "offline"}
    task = asyncio.create_task(later(0.3, lambda: [bus.set(d, "standby") for d in ("leader", "f1")]))
    result = await go_when_ready(bus, ["leader", "f1"], 10.0)
    await task
    assert result.sent is True and result.reason == "every drone in standby" and bus.sent == [CommandAction.GO]
    assert result.modes == {"leader": "arm", "f1": "arm"}  # as they were when it stopped repeating the go


async def test_every_drone_that_ended_is_named_and_land_is_sent():
    bus = _Bus()
    bus.set("leader", "standby")
    bus.set("f1", "failed")
    bus.set("f2", "landed")
    result = await go_when_ready(bus, ["leader", "f1", "f2"], 10.0)
    assert result.sent is False and result.reason == "f1 is failed; f2 is landed", result
    assert bus.sent == [CommandAction.LAND] and result.modes["leader"] == "standby"


async def test_a_drone_whose_process_is_gone_stops_the_start():
    bus = _Bus()
    bus.set("leader", "standby")
    result = await go_when_ready(bus, ["leader", "f1"], 10.0, gone=lambda: "f1: agent process exited 2")
    assert result.sent is False and result.reason == "f1: agent process exited 2" and bus.sent == [CommandAction.LAND]


async def test_not_every_drone_in_standby_within_the_timeout_sends_land(monkeypatch):
    bus = _Bus()
    bus.set("leader", "standby")
    seen = []
    t0 = time.monotonic()
    result = await go_when_ready(bus, ["leader", "f1"], 0.3, progress=seen.append)
    assert time.monotonic() - t0 >= 0.3
    assert result.sent is False and result.reason == "not every drone in standby after 0.3 s"
    assert bus.sent == [CommandAction.LAND]
    assert seen and all(m == {"leader": "standby", "f1": "-"} for m in seen)


async def test_the_operator_is_asked_once_every_drone_is_in_standby():
    for answer, sent in ((False, [CommandAction.LAND]), (True, [CommandAction.GO])):
        bus = _Bus()
        bus.set("leader", "standby")
        asked = []

        async def confirm(answer=answer, bus=bus, asked=asked):
            asked.append(dict(bus.statuses))
            return answer

        result = await go_when_ready(bus, ["leader"], 10.0, confirm=confirm)
        assert len(asked) == 1 and bus.sent == sent and result.sent is answer
        assert result.reason == ("every drone in standby" if answer else "not confirmed")
        assert result.modes == {"leader": "arm" if answer else "standby"}


async def test_the_go_is_repeated_until_no_drone_is_in_standby(monkeypatch):
    monkeypatch.setattr(go, "REPEAT_S", 0.2)
    bus = _Bus(lose_gos=2)  # a go is not retained: the first two never reached the agents
    bus.set("leader", "standby")
    bus.set("f1", "standby")
    result = await go_when_ready(bus, ["leader", "f1"], 10.0)
    assert result.sent and bus.sent == [CommandAction.GO] * 3, bus.sent
    assert result.modes == {"leader": "arm", "f1": "arm"}
    await asyncio.sleep(0.5)
    assert bus.sent == [CommandAction.GO] * 3  # none after they left standby


class _TargetBus(_Bus):
    """Records each command's target too."""

    def __init__(self) -> None:
        super().__init__()
        self.targets: list = []

    def publish_command(self, cmd) -> None:
        self.targets.append(cmd.target)
        super().publish_command(cmd)


async def test_a_late_drones_go_and_land_are_for_it_alone():
    """issue 32: the go of a drone joining a flight in progress names it, and so does the land that
    follows its failing to start: the drones already flying never receive either."""
    bus = _TargetBus()
    bus.set("leader", "profile")
    bus.set("f3", "standby")
    result = await go_when_ready(bus, ["f3"], 5.0, target="f3")
    assert result.sent and bus.sent == [CommandAction.GO] and bus.targets == ["f3"]
    assert bus.statuses["leader"].mode == "profile"
    bus = _TargetBus()
    bus.set("f3", "failed")
    result = await go_when_ready(bus, ["f3"], 5.0, target="f3")
    assert not result.sent and "f3 is failed" in result.reason
    assert bus.sent == [CommandAction.LAND] and bus.targets == ["f3"]
