"""PeerBus through real brokers (mosquitto subprocess and embedded amqtt).

Assertions are on counts and flags only; timeouts are failure guards, never measurements.
"""

from __future__ import annotations

import asyncio
import functools
import os
import signal
import sys
import textwrap
import time

import aiomqtt
import msgspec
import pytest

from bus_support import publish_each
from mock_px4_support import wait_until
from swarmctl.bus.broker import EmbeddedBroker, MosquittoBroker, free_tcp_port
from swarmctl.bus.peer_bus import PeerBus, parse_broker_url
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    StateMsg,
    encode,
    state_topic,
)

SWARM = "t1"
GUARD_S = 15.0  # failure guard for every wait


#: Wait for a condition; the wall-clock guard only turns a hang into a failure.
until = functools.partial(wait_until, deadline_s=GUARD_S, poll_s=0.01)


def state(sender: str, seq: int, vz: float = 0.5) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, time.time(), (vz, 0.0), -1.0, 0.1, vz, "offboard")


def bus(url: str, drone: str, neighbours=(), **kw) -> PeerBus:
    kw.setdefault("backoff_max_s", 0.3)
    return PeerBus(url, SWARM, drone, neighbours, **kw)


async def connected(*buses: PeerBus) -> None:
    for b in buses:
        await b.start()
    for b in buses:
        assert await b.wait_connected(GUARD_S), f"{b.drone} did not connect"


async def pump(b: PeerBus, n: int, start_seq: int = 0) -> int:
    await publish_each(b, (state(b.drone, start_seq + i) for i in range(n)), GUARD_S)
    return start_seq + n


async def test_neighbour_state_arrives_and_non_neighbour_does_not(any_broker):
    url = any_broker.url
    leader, other = bus(url, "leader", role="leader"), bus(url, "x9")
    f1 = bus(url, "f1", ["leader"])
    await connected(leader, other, f1)
    try:
        await until(lambda: f1.status_of("leader") is not None, "leader retained status")
        assert f1.status_of("leader").online and f1.status_of("leader").role == "leader"
        await pump(leader, 20)
        await pump(other, 20)
        await until(lambda: f1.counters.received == 20, "20 leader states")
        msg, age_s = f1.latest("leader")
        assert msg.seq == 19 and msg.sender == "leader" and age_s >= 0.0
        assert f1.latency_s("leader") is not None
        # counted when its publish returns, in each bus's own send task: waited for, not assumed
        # (asserted at once, x9's 20th was once still on its way on a loaded machine: 19 == 20)
        await until(lambda: leader.counters.sent == 20 and other.counters.sent == 20, "every state sent")
        assert f1.counters.dropped_unexpected == 0  # x9 was never subscribed
        with pytest.raises(KeyError):
            f1.latest("x9")
        c = f1.counters
        assert c.dropped_malformed == c.dropped_forged == c.dropped_old == 0
    finally:
        for b in (leader, other, f1):
            await b.close()


async def test_a_status_only_peer_brings_its_mode_and_none_of_its_states(any_broker):
    """A leader subscribes its followers' status (their mode: ready?), not their states."""
    url = any_broker.url
    f1 = bus(url, "f1", ["leader"])
    leader = bus(url, "leader", status_only=["f1"], role="leader")
    await connected(f1, leader)
    try:
        f1.update_status(mode="ready")
        await until(lambda: (s := leader.status_of("f1")) is not None and s.mode == "ready", "f1's status")
        await pump(f1, 20)
        leader.publish_state(state("leader", 0))  # a round trip after f1's states: they had time to arrive
        await until(lambda: f1.counters.received >= 1, "the leader's state at f1")
        assert leader.latest("f1") is None
        assert leader.counters.received == 0 and leader.counters.dropped_unexpected == 0
        assert leader.status_only == ("f1",) and leader.neighbours == ()
    finally:
        for b in (leader, f1):
            await b.close()


async def test_malformed_forged_and_old_are_counted_and_dropped(any_broker):
    url = any_broker.url
    addr = parse_broker_url(url)
    f1 = bus(url, "f1", ["leader"])
    await connected(f1)
    topic = state_topic(SWARM, "leader")
    good = encode(state("leader", 100))
    garbage = [b"", b"\xc1\xc1", b"not msgpack at all", good[:-4],
               msgspec.msgpack.encode([2, "leader", 1]),
               encode(state("leader", 5, vz=float("nan"))),
               b"\x00" * 4096]
    try:
        # QoS 1: each publish returns once the broker has it, so none is lost when the attacker disconnects
        async with aiomqtt.Client(addr.host, addr.port, identifier="raw-attacker", timeout=5) as raw:
            for payload in garbage:
                await raw.publish(topic, payload, qos=1)
            await raw.publish(topic, encode(state("intruder", 1)), qos=1)  # forged sender
            await raw.publish(topic, good, qos=1)
            await raw.publish(topic, encode(state("leader", 99)), qos=1)  # seq backwards
            await raw.publish(topic, good, qos=1)  # duplicate
            await raw.publish(topic, encode(state("leader", 101)), qos=1)
        await until(lambda: f1.counters.received == 2, "two good states")
        await until(lambda: f1.counters.dropped_old == 2, "two old states")
        c = f1.counters
        assert c.dropped_malformed == len(garbage)
        assert c.dropped_forged == 1
        assert f1.latest("leader")[0].seq == 101
        assert f1.connected
        # the bus keeps working after the abuse
        leader = bus(url, "leader")
        await connected(leader)
        await pump(leader, 5, start_seq=200)
        await until(lambda: f1.counters.received == 7, "states after abuse")
        await leader.close()
    finally:
        await f1.close()


CHILD = textwrap.dedent(
    """
    import asyncio, sys
    from swarmctl.bus.peer_bus import PeerBus

    async def main():
        bus = PeerBus(sys.argv[1], sys.argv[2], "victim", [], role="follower", keepalive_s=2)
        await bus.start()
        if not await bus.wait_connected(20):
            sys.exit(3)
        print("READY", flush=True)
        await asyncio.sleep(3600)

    asyncio.run(main())
    """
)


async def test_last_will_marks_killed_drone_offline(any_broker):
    url = any_broker.url
    observer = bus(url, "obs", ["victim"])
    await connected(observer)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CHILD, url, SWARM, stdout=asyncio.subprocess.PIPE,
    )
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), GUARD_S)
        assert line.strip() == b"READY"
        await until(lambda: observer.status_of("victim") is not None
                    and observer.status_of("victim").online, "victim online")
        os.kill(proc.pid, signal.SIGKILL)  # no clean disconnect: the broker must send the will
        await proc.wait()
        await until(lambda: not observer.status_of("victim").online, "victim offline (will)")
        assert observer.status_of("victim").reason == "connection lost"
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await observer.close()


async def test_clean_close_publishes_offline_status(any_broker):
    url = any_broker.url
    leader = bus(url, "leader", role="leader")
    f1 = bus(url, "f1", ["leader"])
    await connected(leader, f1)
    try:
        leader.update_status(mode="hold", armed=True, battery_v=15.5, battery_pct=80.0)
        await until(lambda: f1.status_of("leader") is not None
                    and f1.status_of("leader").mode == "hold", "status update")
        assert f1.status_of("leader").armed and f1.status_of("leader").battery_pct == 80.0
        await leader.close(reason="landed")
        await until(lambda: not f1.status_of("leader").online, "offline on close")
        assert f1.status_of("leader").reason == "landed"
        leader.publish_state(state("leader", 1))  # after close: counted, not raised
        assert leader.counters.dropped_outbound == 1
    finally:
        await f1.close()


async def test_staleness_follows_the_neighbour(any_broker):
    url = any_broker.url
    leader, f1 = bus(url, "leader"), bus(url, "f1", ["leader"])
    await connected(leader, f1)
    try:
        assert f1.is_stale("leader", 0.2)  # never heard
        seq = await pump(leader, 5)
        await until(lambda: f1.counters.received >= 1, "first state")
        assert not f1.is_stale("leader", 60.0)
        await until(lambda: f1.is_stale("leader", 0.2), "stale after silence")
        before = f1.counters.received
        await pump(leader, 3, start_seq=seq)
        await until(lambda: f1.counters.received > before, "state resumes")
        assert not f1.is_stale("leader", 60.0)
        now = f1.clock()
        assert f1.is_stale("leader", 0.5, now=now + 1.0)  # explicit 'now' on the bus clock
    finally:
        await leader.close()
        await f1.close()


async def test_commands_delivered_filtered_and_deduplicated(any_broker):
    url = any_broker.url
    got: list[CommandMsg] = []

    async def on_cmd(cmd: CommandMsg) -> None:
        got.append(cmd)

    gs = bus(url, "gs", role="ground")
    f1 = bus(url, "f1", ["leader"], on_command=on_cmd)
    await connected(gs, f1)
    try:
        t = time.time()
        land_all = CommandMsg(SCHEMA_VERSION, "gs", CommandAction.LAND, t, 1)
        gs.publish_command(land_all)
        gs.publish_command(land_all)  # duplicate nonce
        gs.publish_command(CommandMsg(SCHEMA_VERSION, "gs", CommandAction.KILL, t, 2, "f2"))
        gs.publish_command(CommandMsg(SCHEMA_VERSION, "gs", CommandAction.HOLD, t, 3, "f1"))
        await until(lambda: len(got) == 2, "two commands")
        assert [c.action for c in got] == [CommandAction.LAND, CommandAction.HOLD]
        assert f1.commands.qsize() == 2 and (await f1.commands.get()) == land_all
        await until(lambda: gs.counters.sent_commands == 4, "all sent")
        await until(lambda: f1.counters.dropped_old == 1, "duplicate dropped")
        assert f1.counters.received_commands == 2
    finally:
        await gs.close()
        await f1.close()


@pytest.mark.parametrize("delay_s", [0.0, 0.05])
async def test_a_close_right_after_commands_loses_none_of_them(delay_s, monkeypatch):
    """The embedded amqtt broker drops what a client published but it had not yet routed when the
    client's DISCONNECT arrived (docs/bus.md; ``scripts/broker_disconnect_loss.py``); its routing
    delayed 50 ms is its busy shared loop. A ground station that queues three commands and closes
    at once: all three arrive, then its retained offline status, and its counters say so."""
    from amqtt.broker import Broker

    route = Broker._handle_message_delivery

    async def slow(self, *args, **kwargs):
        await asyncio.sleep(delay_s)
        return await route(self, *args, **kwargs)

    monkeypatch.setattr(Broker, "_handle_message_delivery", slow)
    got: list[CommandMsg] = []

    async def on_cmd(cmd: CommandMsg) -> None:
        got.append(cmd)

    async with EmbeddedBroker() as broker:
        gs = bus(broker.url, "gs", role="ground")
        f1 = bus(broker.url, "f1", ["gs"], on_command=on_cmd)
        await connected(gs, f1)
        try:
            t = time.time()
            actions = (CommandAction.HOLD, CommandAction.RESUME, CommandAction.LAND)
            for nonce, action in enumerate(actions):
                gs.publish_command(CommandMsg(SCHEMA_VERSION, "gs", action, t, nonce, "f1"))
            await gs.close()
            assert gs.counters.sent_commands == 3
            await until(lambda: len(got) == 3, "the three commands")
            assert [c.action for c in got] == list(actions)
            await until(lambda: f1.status_of("gs") is not None and not f1.status_of("gs").online,
                        "the ground station's offline status")
        finally:
            await gs.close()
            await f1.close()


async def test_a_state_with_a_newer_one_queued_behind_it_is_superseded_not_sent(mosquitto_broker):
    """States published faster than the transmit task sends them: only the newest goes out. From a
    queue sent one by one (each publish waits ~3 loop turns), 10 agents in one process at 100 Hz
    kept every queue full, and each state reached its follower 15 states (150 ms) late
    (docs/performance.md)."""
    url = mosquitto_broker.url
    leader, f1 = bus(url, "leader"), bus(url, "f1", ["leader"])
    await connected(leader, f1)
    try:
        await pump(leader, 1)
        await until(lambda: f1.counters.received == 1, "the first state")
        for i in range(1, 6):  # one loop turn: the transmit task finds all five queued
            leader.publish_state(state("leader", i))
        await until(lambda: f1.latest("leader")[0].seq == 5, "the newest state")
        await pump(leader, 1, start_seq=6)
        await until(lambda: f1.latest("leader")[0].seq == 6, "the state after it")
        c = leader.counters
        assert (c.sent, c.superseded, c.dropped_outbound) == (3, 4, 0)
        assert f1.counters.received == 3 and f1.counters.dropped_old == 0
    finally:
        await leader.close()
        await f1.close()


async def test_a_disconnected_bus_holds_only_the_newest_state():
    dead = f"mqtt://127.0.0.1:{free_tcp_port()}"  # nothing listens here
    b = bus(dead, "f1")
    await b.start()
    try:
        for i in range(20):
            b.publish_state(state("f1", i))  # never blocks, never raises
        c = b.counters
        assert b.outbound_pending == 1 and (c.superseded, c.dropped_outbound, c.sent) == (19, 0, 0)
        await until(lambda: b.counters.connect_failures >= 2, "retries with backoff")
        assert not b.connected
        with pytest.raises(ValueError):
            b.publish_state(state("someone-else", 1))
    finally:
        await b.close()


async def _reconnect_scenario(url: str, restart) -> None:
    leader, f1 = bus(url, "leader"), bus(url, "f1", ["leader"])
    await connected(leader, f1)
    try:
        seq = await pump(leader, 5)
        await until(lambda: f1.counters.received == 5, "states before restart")
        await restart()
        await until(lambda: leader.counters.reconnects >= 1 and f1.counters.reconnects >= 1
                    and leader.connected and f1.connected, "both reconnected")
        await until(lambda: f1.status_of("leader") is not None
                    and f1.status_of("leader").online, "online re-announced")
        before = f1.counters.received
        while f1.counters.received < before + 5:  # QoS 0: resend until delivered
            seq = await pump(leader, 5, start_seq=seq)
            await until(lambda: leader.outbound_pending == 0, "drained")
            if seq > 10_000:
                pytest.fail("no state after reconnect")
    finally:
        await leader.close()
        await f1.close()


async def test_reconnect_after_mosquitto_restart(mosquitto_broker: MosquittoBroker):
    async def restart():
        await asyncio.to_thread(mosquitto_broker.restart)

    await _reconnect_scenario(mosquitto_broker.url, restart)


async def test_reconnect_after_mosquitto_crash():
    async with MosquittoBroker() as broker:
        async def crash_then_start():
            broker.kill()
            await asyncio.sleep(0.3)
            await broker.astart()

        await _reconnect_scenario(broker.url, crash_then_start)


async def test_reconnect_after_amqtt_restart():
    broker = EmbeddedBroker()
    await broker.start()
    holder = {"broker": broker}

    async def restart():
        await holder["broker"].stop()
        await asyncio.sleep(0.3)
        holder["broker"] = await EmbeddedBroker(port=broker.port).start()

    try:
        await _reconnect_scenario(broker.url, restart)
    finally:
        await holder["broker"].stop()


def test_parse_broker_url():
    a = parse_broker_url("mqtt://127.0.0.1:1884")
    assert (a.host, a.port, a.tls, a.username) == ("127.0.0.1", 1884, False, None)
    b = parse_broker_url("mqtts://drone%201:p%40ss@broker.lab")
    assert (b.port, b.tls, b.username, b.password) == (8883, True, "drone 1", "p@ss")
    for bad in ["http://x", "mqtt://", "mqtt://h:99999", "mqtt://h/path", "h:1883"]:
        with pytest.raises(ValueError):
            parse_broker_url(bad)


def test_invalid_ids_rejected():
    with pytest.raises(ValueError):
        PeerBus("mqtt://127.0.0.1", SWARM, "bad/id")
    with pytest.raises(ValueError):
        PeerBus("mqtt://127.0.0.1", SWARM, "f1", ["f1"])
    with pytest.raises(ValueError):
        PeerBus("mqtt://127.0.0.1", "sw#", "f1")


async def test_frozen_broker_never_blocks_the_tick_and_keepalive_recovers(mosquitto_broker):
    """SIGSTOP the broker: publish_state stays non-blocking and bounded, keep-alive notices the
    dead link, and the bus reconnects once the broker runs again."""
    url = mosquitto_broker.url
    leader = bus(url, "leader", keepalive_s=1, timeout_s=1.0)
    f1 = bus(url, "f1", ["leader"], keepalive_s=1, timeout_s=1.0)
    await connected(leader, f1)
    os.kill(mosquitto_broker.pid, signal.SIGSTOP)
    try:
        for i in range(200):
            leader.publish_state(state("leader", i))
            assert leader.outbound_pending <= 1
            await asyncio.sleep(0.002)
        await until(lambda: not leader.connected and not f1.connected, "keep-alive timeout")
    finally:
        os.kill(mosquitto_broker.pid, signal.SIGCONT)
    try:
        await until(lambda: leader.connected and f1.connected
                    and f1.counters.reconnects >= 1, "reconnected after SIGCONT")
        seq = 1000
        while f1.counters.received == 0 or f1.latest("leader")[0].seq < 1000:
            seq = await pump(leader, 3, start_seq=seq)
            if seq > 20_000:
                pytest.fail("no state after recovery")
    finally:
        await leader.close()
        await f1.close()


async def test_callback_errors_do_not_break_the_bus(any_broker):
    url = any_broker.url

    def bad_state(_n, _m):
        raise RuntimeError("boom")

    def bad_cmd(_c):
        raise RuntimeError("boom")

    leader, gs = bus(url, "leader"), bus(url, "gs", role="ground")
    f1 = bus(url, "f1", ["leader"], on_state=bad_state, on_command=bad_cmd)
    await connected(leader, gs, f1)
    try:
        gs.publish_command(CommandMsg(SCHEMA_VERSION, "gs", CommandAction.HOLD, time.time(), 7))
        await pump(leader, 5)
        await until(lambda: f1.counters.received == 5 and f1.counters.received_commands == 1,
                    "delivery despite failing callbacks")
        assert f1.connected and f1.commands.qsize() == 1
    finally:
        for b in (leader, gs, f1):
            await b.close()


def test_invalid_outgoing_status_and_command_raise_at_the_sender():
    b = PeerBus("mqtt://127.0.0.1", SWARM, "f1")
    b.update_status(battery_v=float("nan"), battery_pct=150.0, reason="x" * 500)  # sanitized
    assert b.status.battery_v is None and b.status.battery_pct is None
    assert len(b.status.reason) == 160
    with pytest.raises(ValueError):
        b.update_status(mode="not a label")
    with pytest.raises(ValueError):
        b.update_status(online=False)  # managed by the bus
    with pytest.raises(ValueError):
        b.publish_command(CommandMsg(SCHEMA_VERSION, "gs", CommandAction.LAND, -1.0, 1))
    with pytest.raises(ValueError):
        PeerBus("mqtt://127.0.0.1", SWARM, "f2", role="no such role!")
    b.update_status(mode="land", battery_pct=50.0)
    assert b.status.mode == "land" and b.status.online
