"""Message authentication: the envelope and replay guard (pure), and PeerBus with auth through real brokers.

The attacks are those of issue 12: a client on the broker without the swarm's keys publishes
forged states and commands, replays recorded traffic (this flight's and an earlier one's) and
forges statuses; a drone (holder of the swarm key, not of the ground key) forges a command.
Assertions are on counts only; timeouts are failure guards.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import hmac
import os
import signal
import sys
import textwrap
import time

import aiomqtt
import pytest

from bus_support import publish_each
from mock_px4_support import wait_until
from swarmctl.bus import auth
from swarmctl.bus.auth import MAC_B, AuthError, MessageAuth, MessageKeys, ReplayGuard, Sealer, open_envelope
from swarmctl.bus.peer_bus import PeerBus, parse_broker_url
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    StateMsg,
    StatusMsg,
    cmd_topic,
    encode,
    state_topic,
    status_topic,
)

SWARM = "auth1"
GUARD_S = 15.0
KEYS = MessageKeys.generate()


#: Wait for a condition; the wall-clock guard only turns a hang into a failure.
until = functools.partial(wait_until, deadline_s=GUARD_S, poll_s=0.01)


def state(sender: str, seq: int, vz: float = 0.5, mode: str = "profile") -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, time.time(), (vz, 0.0), -1.5, 0.1, vz, mode)


def bus(url: str, drone: str, neighbours=(), keys: MessageKeys = KEYS, **kw) -> PeerBus:
    kw.setdefault("backoff_max_s", 0.3)
    return PeerBus(url, SWARM, drone, neighbours, auth=MessageAuth(keys), **kw)


async def connected(*buses: PeerBus) -> None:
    for b in buses:
        await b.start()
    for b in buses:
        assert await b.wait_connected(GUARD_S), f"{b.drone} did not connect"


# ------------------------------------------------------------------------------- pure: envelope


def test_the_tag_is_hmac_sha256_of_the_domain_topic_and_body_truncated():
    """The wire format, pinned against the standard library's HMAC: a change of how the tag is
    computed must not change a single tag (agents of two versions would drop each other's states)."""
    key, topic, signed = bytes(range(32)), state_topic(SWARM, "leader"), b"\x01signed bytes"
    expected = hmac.new(key, b"swarmctl/bus/v1\x00" + topic.encode() + b"\x00" + signed, hashlib.sha256).digest()
    assert auth._mac(key, topic, signed) == expected[:MAC_B] and MAC_B == 16


def test_seal_open_roundtrip_and_every_tamper_is_forged():
    topic = state_topic(SWARM, "leader")
    body = encode(state("leader", 1))
    sealed = Sealer(KEYS).seal(topic, body, 1000.0)
    env = open_envelope(KEYS, topic, sealed)
    assert env.body == body and env.seq == 1 and env.t_s == 1000.0
    bad = [
        b"", body,  # unsealed
        sealed[:-1], sealed + b"\x00",
        bytes([sealed[0] ^ 1]) + sealed[1:],  # tag bit
        sealed[:20] + bytes([sealed[20] ^ 1]) + sealed[21:],  # payload bit
        Sealer(MessageKeys.generate()).seal(topic, body, 1000.0),  # another swarm's key
    ]
    for payload in bad:
        with pytest.raises(AuthError) as err:
            open_envelope(KEYS, topic, payload)
        assert err.value.kind == "forged"
    with pytest.raises(AuthError, match="forged"):  # bound to its topic
        open_envelope(KEYS, state_topic(SWARM, "f1"), sealed)


def test_commands_need_the_ground_private_key():
    topic = cmd_topic(SWARM)
    cmd = encode(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.KILL, 1000.0, 7))
    with pytest.raises(ValueError, match="ground"):
        Sealer(KEYS.drone_keys()).seal(topic, cmd, 1000.0)
    signed = Sealer(KEYS).seal(topic, cmd, 1000.0)
    assert open_envelope(KEYS.drone_keys(), topic, signed).body == cmd
    # a drone holds the swarm key: a state-style MAC on the command topic is still forged
    mac_sealed = Sealer(KEYS).seal(state_topic(SWARM, "x"), cmd, 1000.0)
    with pytest.raises(AuthError, match="forged"):
        open_envelope(KEYS, topic, mac_sealed[:16] + b"\x00" * 48 + mac_sealed[16:])
    assert "key" not in repr(KEYS).lower().replace("keys", "")  # no key material in repr


def _env(sealer: Sealer, topic: str, t_s: float, will: bool = False):
    return open_envelope(KEYS, topic, sealer.seal(topic, b"x", t_s, will=will))


def test_replay_guard_orders_sessions_and_freshness():
    topic = status_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    boot1 = Sealer(KEYS)
    will1 = _env(boot1, topic, 100.0, will=True)  # registered at connect
    e1, e2 = _env(boot1, topic, 100.1), _env(boot1, topic, 100.2)
    g.check(topic, e1, 100.15)
    g.check(topic, e2, 100.25)
    for replay in (e1, e2):
        with pytest.raises(AuthError, match="replayed"):
            g.check(topic, replay, 100.3)
    with pytest.raises(AuthError, match="stale"):  # 3 s old
        g.check(topic, _env(boot1, topic, 97.0), 100.3)
    with pytest.raises(AuthError, match="stale"):  # from the future (sender clock ahead)
        g.check(topic, _env(boot1, topic, 103.0), 100.3)
    g.check(topic, will1, 150.0)  # the announced will, however late the broker sends it
    with pytest.raises(AuthError, match="replayed"):
        g.check(topic, will1, 150.1)  # only once
    # the sender restarts: a new epoch with later timestamps takes over ...
    boot2 = Sealer(KEYS)
    g.check(topic, _env(boot2, topic, 151.0), 151.0)
    # ... and a recording of the earlier boot, still inside the window, does not
    late_boot1 = _env(boot1, topic, 150.5)
    with pytest.raises(AuthError, match="replayed"):
        g.check(topic, late_boot1, 151.1)


def test_replay_guard_commands_per_ground_station():
    topic = cmd_topic(SWARM)
    g = ReplayGuard(freshness_s=2.0, multi_session=True)
    a, b = Sealer(KEYS), Sealer(KEYS)
    ea = _env(a, topic, 10.0)
    g.check(topic, ea, 10.0)
    g.check(topic, _env(b, topic, 9.5), 10.0)  # a second ground station, earlier clock: its own session
    with pytest.raises(AuthError, match="replayed"):
        g.check(topic, ea, 10.1)
    with pytest.raises(AuthError, match="stale"):
        g.check(topic, _env(a, topic, 1.0), 10.2)


# ----------------------------------------------------------------------- PeerBus through brokers


async def test_authenticated_states_flow_and_attacks_are_dropped(mosquitto_broker):
    # mosquitto only: amqtt 0.12 once handed f1 the leader's retained *status* under the state
    # topic when the eavesdropper subscribed (dropped as forged: the MAC binds the topic), which
    # makes exact counts broker-dependent.
    url = mosquitto_broker.url
    addr = parse_broker_url(url)
    leader, f1 = bus(url, "leader", role="leader"), bus(url, "f1", ["leader"])
    await connected(leader, f1)
    recorded: list[bytes] = []
    topic = state_topic(SWARM, "leader")
    try:
        async with aiomqtt.Client(addr.host, addr.port, identifier="eavesdropper", timeout=5) as spy:
            await spy.subscribe(topic)
            await publish_each(leader, (state("leader", i) for i in range(10)))
            async with asyncio.timeout(GUARD_S):
                async for m in spy.messages:
                    recorded.append(bytes(m.payload))
                    if len(recorded) == 10:
                        break
        await until(lambda: f1.counters.received == 10, "10 sealed states")
        before = f1.latest("leader")[0]
        async with aiomqtt.Client(addr.host, addr.port, identifier="attacker", timeout=5) as raw:
            # a well-formed but unsealed state inside the schema bounds (issue 12: r = x = -100, seq 1e12)
            evil = StateMsg(SCHEMA_VERSION, "leader", 10**12, time.time(), (-100.0, 0.0), -1.5, 0.0, -100.0, "land")
            await raw.publish(topic, encode(evil), qos=1)
            await raw.publish(topic, Sealer(MessageKeys.generate()).seal(topic, encode(evil), time.time()), qos=1)
            for p in recorded:  # replay of this flight
                await raw.publish(topic, p, qos=1)
        await until(lambda: f1.counters.dropped_forged == 2 and f1.counters.dropped_replayed == 10, "drops")
        assert f1.latest("leader")[0] == before and f1.counters.received == 10
        await publish_each(leader, (state("leader", 10 + i) for i in range(3)))  # the real leader is not locked out
        await until(lambda: f1.counters.received == 13, "leader after the attack")
    finally:
        await leader.close()
        await f1.close()


async def test_recording_of_an_earlier_flight_and_skewed_clocks(mosquitto_broker):
    url = mosquitto_broker.url
    addr = parse_broker_url(url)
    topic = state_topic(SWARM, "leader")
    # an earlier flight (same persistent keys), recorded 60 s ago: higher seq, mode land
    old_flight = Sealer(KEYS)
    old = [old_flight.seal(topic, encode(state("leader", 10**6 + i, mode="land")), time.time() - 60.0)
           for i in range(5)]
    f1 = bus(url, "f1", ["leader"])
    ahead = bus(url, "leader", role="leader", wall_clock=lambda: time.time() + 10.0)  # clock 10 s ahead
    await connected(f1, ahead)
    try:
        async with aiomqtt.Client(addr.host, addr.port, identifier="attacker", timeout=5) as raw:
            for p in old:
                await raw.publish(topic, p, qos=1)
        await publish_each(ahead, (state("leader", i) for i in range(5)))
        await until(lambda: f1.counters.dropped_stale >= 10, "old flight and skewed leader stale")
        assert f1.latest("leader") is None
        await ahead.close()
        slightly = bus(url, "leader", role="leader", wall_clock=lambda: time.time() + 1.0)  # inside ±3 s
        await connected(slightly)
        await publish_each(slightly, (state("leader", i) for i in range(5)))
        await until(lambda: f1.counters.received == 5, "leader 1 s ahead accepted")
        await slightly.close()
    finally:
        await f1.close()


async def test_forged_and_drone_signed_commands_are_never_delivered(any_broker):
    url = any_broker.url
    addr = parse_broker_url(url)
    got: list[CommandMsg] = []
    f1 = bus(url, "f1", ["leader"], on_command=got.append)
    ground = bus(url, "gcs", role="ground")
    rogue_drone = bus(url, "f2", keys=KEYS.drone_keys())  # holds the swarm key, not the ground key
    await connected(f1, ground, rogue_drone)
    topic = cmd_topic(SWARM)
    kill = encode(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.KILL, time.time(), 1))
    try:
        with pytest.raises(ValueError, match="ground-station key"):
            rogue_drone.publish_command(CommandMsg(SCHEMA_VERSION, "f2", CommandAction.KILL, time.time(), 2))
        async with aiomqtt.Client(addr.host, addr.port, identifier="attacker", timeout=5) as raw:
            await raw.publish(topic, kill, qos=1)  # unsigned
            await raw.publish(topic, Sealer(KEYS).seal(state_topic(SWARM, "f2"), kill, time.time()), qos=1)
            await raw.publish(topic, b"\x00" * 64 + b"\x01" * 40, qos=1)
        await until(lambda: f1.counters.dropped_forged == 3, "three forged commands")
        ground.publish_command(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.HOLD, time.time(), 3))
        await until(lambda: len(got) == 1, "the ground station's command")
        assert got[0].action == CommandAction.HOLD and f1.counters.received_commands == 1
    finally:
        for b in (f1, ground, rogue_drone):
            await b.close()


CHILD = textwrap.dedent(
    """
    import asyncio, sys
    from swarmctl.bus.auth import MessageAuth
    from swarmctl.bus.peer_bus import PeerBus
    from swarmctl.security.store import load_keys_file

    async def main():
        keys = load_keys_file(sys.argv[3])
        bus = PeerBus(sys.argv[1], sys.argv[2], "victim", [], keepalive_s=2, auth=MessageAuth(keys))
        await bus.start()
        if not await bus.wait_connected(20):
            sys.exit(3)
        bus.update_status(mode="profile")
        print("READY", flush=True)
        await asyncio.sleep(3600)

    asyncio.run(main())
    """
)


async def test_sealed_last_will_is_accepted_once_and_its_replay_dropped(mosquitto_broker, tmp_path):
    from swarmctl.security.store import save_keys_file

    url = mosquitto_broker.url
    addr = parse_broker_url(url)
    key_file = tmp_path / "keys"
    save_keys_file(KEYS, key_file)
    observer = bus(url, "obs", ["victim"])
    await connected(observer)
    wills: list[bytes] = []
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CHILD, url, SWARM, str(key_file), stdout=asyncio.subprocess.PIPE)
    try:
        assert (await asyncio.wait_for(proc.stdout.readline(), GUARD_S)).strip() == b"READY"
        await until(lambda: (s := observer.status_of("victim")) is not None and s.mode == "profile", "victim up")
        os.kill(proc.pid, signal.SIGKILL)
        await proc.wait()
        await until(lambda: not observer.status_of("victim").online, "victim offline by its sealed will")
        assert observer.status_of("victim").reason == "connection lost"
        async with aiomqtt.Client(addr.host, addr.port, identifier="attacker", timeout=5) as raw:
            await raw.subscribe(status_topic(SWARM, "victim"))
            async with asyncio.timeout(GUARD_S):
                async for m in raw.messages:  # the retained will
                    wills.append(bytes(m.payload))
                    break
            forged_online = StatusMsg(SCHEMA_VERSION, "victim", True, "follower", "profile", True, "", time.time())
            await raw.publish(status_topic(SWARM, "victim"), encode(forged_online), qos=1, retain=True)
            await raw.publish(status_topic(SWARM, "victim"), wills[0], qos=1)
        await until(lambda: observer.counters.dropped_forged == 1 and observer.counters.dropped_replayed == 1,
                    "forged online status and replayed will dropped")
        assert not observer.status_of("victim").online
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await observer.close()
