"""``swarmctl bus dump`` and the BusReader behind it: every verdict on hand-made payloads (pure), and
the CLI's usage errors and stop conditions against a real mosquitto. Real flight traffic is dumped
in ``test_monitor_flight.py``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

import msgspec

from fake_swarm import FakeSwarm
from swarm_configs import swarmctl
from swarmctl.bus.auth import MessageKeys, Sealer
from swarmctl.bus.broker import free_tcp_port
from swarmctl.bus.readable import BusReader
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg, StateMsg, encode
from swarmctl.bus.tap import TapMessage

T0 = 1.8e9


def tap(topic: str, payload: bytes, retained: bool = False) -> TapMessage:
    return TapMessage(topic, payload, retained, 0, T0, 0.0)


def state(seq: int = 1, sender: str = "f1") -> bytes:
    return encode(StateMsg(SCHEMA_VERSION, sender, seq, T0, (-0.3, 0.1), -1.5, 0.2, -0.3, "profile", 12.1))


def test_reader_verdicts():
    keys = MessageKeys.generate()
    sealer = Sealer(keys)
    reader = BusReader({"lab": keys.drone_keys()}.get, freshness_s=3.0, clock=lambda: T0)
    topic = "swarm/lab/f1/state"
    sealed = sealer.seal(topic, state(), T0)
    r = reader.read(tap(topic, sealed))
    assert (r.swarm, r.drone, r.kind, r.auth, r.guard, r.error) == ("lab", "f1", "state", "ok", "ok", "")
    assert r.msg["x"] == (-0.3, 0.1) and r.msg["mode"] == "profile" and r.envelope["seq"] == 1
    assert json.loads(json.dumps(r.to_json()))["msg"]["x"] == [-0.3, 0.1]
    assert reader.read(tap(topic, sealed)).guard == "replayed"  # the same envelope again
    old = sealer.seal(topic, state(2), T0 - 60.0)
    assert reader.read(tap(topic, old, retained=True)).guard == "stale"
    moved = reader.read(tap("swarm/lab/f2/state", sealer.seal("swarm/lab/f2/state", state(), T0)))
    assert moved.auth == "ok" and moved.msg is None and moved.error.startswith("forged: sender")  # sender != topic
    other_key = reader.read(tap(topic, Sealer(MessageKeys.generate()).seal(topic, state(3), T0)))
    assert other_key.auth == "forged" and other_key.msg["seq"] == 3 and "bad MAC" in other_key.error
    unsealed = reader.read(tap(topic, state(4)))
    assert unsealed.auth == "forged" and unsealed.msg["seq"] == 4  # with keys, unsealed is forged
    cmd_topic = "swarm/lab/cmd"
    cmd = encode(CommandMsg(SCHEMA_VERSION, "gs", CommandAction.RESUME, T0, 7, "f1"))
    signed = reader.read(tap(cmd_topic, sealer.seal(cmd_topic, cmd, T0)))
    assert (signed.kind, signed.auth, signed.msg["action"], signed.msg["target"]) == ("cmd", "ok", "resume", "f1")
    by_a_drone = Sealer(MessageKeys(keys.swarm_key, keys.ground_public, MessageKeys.generate().ground_private))
    assert reader.read(tap(cmd_topic, by_a_drone.seal(cmd_topic, cmd, T0))).auth == "forged"

    blind = BusReader(lambda swarm: None, clock=lambda: T0)
    r = blind.read(tap(topic, sealed))
    assert (r.auth, r.guard, r.msg["seq"]) == ("unverified", None, 1)
    plain = blind.read(tap(topic, state(5)))
    assert plain.auth == "plain" and plain.envelope is None and plain.msg["seq"] == 5
    junk = blind.read(tap(topic, b"\xc1 not msgpack"))
    assert junk.auth == "unverified" and junk.msg is None and junk.error and junk.payload is not None
    elsewhere = blind.read(tap("zigbee/lamp", b"on"))
    assert (elsewhere.kind, elsewhere.auth, elsewhere.payload) == ("other", None, "on")
    assert blind.read(tap("zigbee/raw", b"\x00\xff")).payload == "00ff"


def test_dump_usage_errors_exit_2_and_an_unreachable_broker_exits_1():
    for args, message in ((["--broker", "http://x"], "--broker: expected mqtt://"),
                          (["--broker", "mqtt://127.0.0.1:1", "--secrets", "/x"], "pass --swarm ID with it"),
                          (["--broker", "mqtts://127.0.0.1:1"], "needs a member's TLS credentials"),
                          (["--broker", "mqtt://127.0.0.1:1", "--swarm", "a/b"], "--swarm: invalid swarm id"),
                          (["--broker", "mqtt://127.0.0.1:1", "--count", "0"], "--count must be >= 1")):
        proc = swarmctl("bus", "dump", *args, timeout=60)
        assert proc.returncode == 2 and message in proc.stderr, (args, proc.stderr)
    url = f"mqtt://127.0.0.1:{free_tcp_port()}"
    proc = swarmctl("bus", "dump", "--broker", url, "--timeout", "1", timeout=60)
    assert proc.returncode == 1 and f"could not connect to the broker {url} within 1 s" in proc.stderr


async def test_dump_stops_after_count_and_after_duration(mosquitto_broker):
    url = mosquitto_broker.url

    async def dump(*args):
        proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "swarmctl.cli", "bus", "dump", "--broker",
                                                    url, *args, stdout=asyncio.subprocess.PIPE,
                                                    stderr=asyncio.subprocess.PIPE)
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        return proc.returncode, [json.loads(line) for line in out.decode().splitlines()], err.decode()

    async with FakeSwarm(url, "dumped", {"leader": "leader", "f1": "follower"}):
        code, lines, err = await dump("--swarm", "dumped", "--count", "25")
        assert code == 0 and len(lines) == 25, err
        assert {r["swarm"] for r in lines} == {"dumped"} and all(r["auth"] == "ok" for r in lines)
        assert {r["kind"] for r in lines} >= {"state"}
        code, lines, _ = await dump("--topic", "swarm/dumped/f1/state", "--count", "5")
        assert code == 0 and len(lines) == 5 and {r["topic"] for r in lines} == {"swarm/dumped/f1/state"}
        code, lines, _ = await dump("--topic", "swarm/dumped/+/state", "--duration", "0.3")  # ends by itself
        assert code == 0 and {r["kind"] for r in lines} <= {"state"}
    code, lines, _ = await dump("--swarm", "dumped", "--count", "2")  # the swarm closed: its retained statuses
    assert code == 0 and {(r["drone"], r["msg"]["online"], r["retained"]) for r in lines} == {
        ("leader", False, True), ("f1", False, True)}


def test_dump_line_is_plain_json_with_field_names():
    keys = MessageKeys.generate()
    topic = "swarm/lab/f1/state"
    r = BusReader({"lab": keys}.get, clock=time.time).read(tap(topic, Sealer(keys).seal(topic, state(), time.time())))
    line = json.dumps(r.to_json())
    assert msgspec.json.decode(line)["msg"]["battery_v"] == 12.1 and "NaN" not in line
