"""The secure bus: a real mosquitto with the swarm's TLS files, password file and ACL (swarmctl secure).

Rogue clients: no credentials at all, the swarm CA but no client certificate, another drone's
certificate without its password, and another drone's full credentials (with the swarm key,
i.e. a compromised drone). None of them gets a message to a drone; the legitimate members do.
"""

from __future__ import annotations

import base64
import functools
import ssl
import time
from pathlib import Path

import aiomqtt
import pytest

from mock_px4_support import wait_until
from swarmctl.bus.auth import MessageAuth, Sealer
from swarmctl.bus.broker import MosquittoBroker
from swarmctl.bus.peer_bus import PeerBus, parse_broker_url
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg, StateMsg, cmd_topic, encode, state_topic
from swarmctl.security import store
from swarmctl.security.mosquitto_auth import password_line

SWARM = "sec1"
GUARD_S = 15.0


#: Wait for a condition; the wall-clock guard only turns a hang into a failure.
until = functools.partial(wait_until, deadline_s=GUARD_S, poll_s=0.01)


@pytest.fixture
def secure(tmp_path: Path):
    root = tmp_path / "secrets"
    store.ensure(root, SWARM, ["leader", "f1", "f2"], tls=True)
    broker = MosquittoBroker(secure=store.broker_files(root))
    broker.start()
    try:
        yield root, broker
    finally:
        broker.stop()


def member_bus(root: Path, url: str, member: str, bus_id: str, neighbours=(), **kw) -> PeerBus:
    m = store.load_member(root, member, tls=True)
    return PeerBus(url, SWARM, bus_id, neighbours, auth=MessageAuth(m.keys), username=m.username,
                   password=m.password, tls_context=m.tls.context(), backoff_max_s=0.3, **kw)


def state(sender: str, seq: int, vz: float = 0.2) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, time.time(), (vz, 0.0), -1.5, 0.0, vz, "profile")


def test_password_hash_matches_mosquitto_passwd_format():
    salt = base64.b64decode("LSGsdP8/gAKe5+RG")
    assert password_line("u", "p", salt) == (
        "u:$7$101$LSGsdP8/gAKe5+RG$Ed9ibl3NgAadL5/nYGpdZJGyK0rqCHtJGfo0VROgxf2PR5ysRUIQJUk+dcy3Axquwg3y793QVI+"
        "nMClH9En+tQ==")  # what `mosquitto_passwd -b` wrote for this salt


def test_secrets_layout_and_permissions(secure):
    root, _ = secure
    for f in root.rglob("*"):
        assert (f.stat().st_mode & 0o077) == 0, f"{f} is readable by others"
    drone = store.load_member(root, "f1", tls=True)
    assert drone.keys.ground_private is None and drone.username == "drone-f1"
    assert store.load_member(root, store.GROUND).keys.ground_private is not None
    assert "password" not in repr(drone).replace("password=", "")  # value not in repr
    acl = (root / "broker" / "acl").read_text()
    assert "user drone-f1\ntopic write swarm/sec1/f1/state" in acl and "user ground" in acl


async def _refused(url: str, **kw) -> bool:
    addr = parse_broker_url(url)
    try:
        async with aiomqtt.Client(addr.host, addr.port, identifier=f"rogue-{time.monotonic_ns()}", timeout=3, **kw):
            return False
    except (aiomqtt.MqttError, ssl.SSLError, OSError):
        return True


async def test_clients_without_full_credentials_are_refused(secure):
    root, broker = secure
    f2 = root / "drones" / "f2"
    no_cert = ssl.create_default_context(cafile=str(root / "ca.crt"))
    with_cert = ssl.create_default_context(cafile=str(root / "ca.crt"))
    with_cert.load_cert_chain(str(f2 / "client.crt"), str(f2 / "client.key"))
    assert await _refused(broker.url)  # plaintext to the TLS port
    assert await _refused(broker.url, tls_context=no_cert, username="drone-f2",
                          password=(f2 / "password").read_text().strip())  # no client certificate
    assert await _refused(broker.url, tls_context=with_cert, username="drone-f2")  # no password
    assert await _refused(broker.url, tls_context=with_cert, username="drone-f2", password="guess")


async def test_another_drones_credentials_cannot_reach_a_drone(secure):
    root, broker = secure
    url = broker.url
    got: list[CommandMsg] = []
    leader = member_bus(root, url, "leader", "leader", role="leader")
    f1 = member_bus(root, url, "f1", "f1", ["leader"], on_command=got.append)
    ground = member_bus(root, url, store.GROUND, "gcs", role="ground")
    for b in (leader, f1, ground):
        await b.start()
    for b in (leader, f1, ground):
        assert await b.wait_connected(GUARD_S)
    try:
        leader.publish_state(state("leader", 1))
        await until(lambda: f1.counters.received == 1, "the real leader")
        # f2 compromised: its certificate, its password and the swarm key
        f2 = store.load_member(root, "f2", tls=True)
        addr = parse_broker_url(url)
        sealer = Sealer(f2.keys)
        topic = state_topic(SWARM, "leader")
        async with aiomqtt.Client(addr.host, addr.port, identifier="swarmctl-sec1-f2", username=f2.username,
                                  password=f2.password, tls_context=f2.tls.context(), timeout=5) as rogue:
            for i in range(5):  # validly sealed leader states (f2 has the swarm key): the ACL stops them
                await rogue.publish(topic, sealer.seal(topic, encode(state("leader", 10 + i, vz=-100.0)), time.time()),
                                    qos=1)
            kill = encode(CommandMsg(SCHEMA_VERSION, "f2", CommandAction.KILL, time.time(), 5))
            await rogue.publish(cmd_topic(SWARM), sealer.seal(topic, kill, time.time()), qos=1)
        ground.publish_command(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.HOLD, time.time(), 6))
        await until(lambda: len(got) == 1, "the ground station's command")  # ordered after the rogue's
        leader.publish_state(state("leader", 2))
        await until(lambda: f1.counters.received == 2, "the real leader again")
        c = f1.counters
        assert got[0].action == CommandAction.HOLD
        assert f1.latest("leader")[0].x[0] == 0.2  # never the rogue's -100
        assert c.dropped_forged == c.dropped_replayed == c.dropped_stale == 0  # never even delivered
    finally:
        for b in (leader, f1, ground):
            await b.close()
