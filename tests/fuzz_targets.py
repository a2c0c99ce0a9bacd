"""Fuzz targets shared by tests/test_fuzz.py (a short run) and bench/bench_fuzz.py (>= 10^5 inputs each).

Each target is a hypothesis strategy plus a function that feeds one input to the real entry
point and returns its *outcome*: a documented result (``"ok"``, ``"ConfigError"``, a bus drop
counter, ...) or ``"UNDOCUMENTED: <what>"`` for anything the docs do not promise — an exception
that escaped, a mock handler that raised, a ConfigError from the loader's safety net. The harness
never stops at the first finding: it counts.

Targets:

* ``config`` — :func:`swarmctl.config.load_swarm` on shipped configs mutated structurally (a
  value anywhere replaced by a hostile one, a key deleted or duplicated) and textually (bytes
  inserted, flipped, truncated); documented: ``ConfigError``.
* ``bus`` — :meth:`PeerBus._on_message` (authentication on) with random bytes, mutated sealed
  messages and *validly sealed* hostile bodies (a key holder's garbage) on every route;
  documented: a counter moves, nothing raises.
* ``natnet`` — :meth:`NatNetClient._on_datagram` with mutated frames, server infos and model
  definitions of every supported version; documented: nothing raises (``ParseError`` is counted
  inside).
* ``mavlink`` — :meth:`MockVehicle._on_datagram` with every message type the mock handles, its
  fields drawn from hostile values and re-packed with a valid CRC, plus mutated frames;
  documented: nothing raises and ``handler_errors`` stays 0.
"""

from __future__ import annotations

import collections
import math
import shutil
import tempfile
import time
import weakref
from pathlib import Path

import msgspec
import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import UnsatisfiedAssumption

__all__ = ["TARGETS", "run_target"]

# the harness's own YAML work in C when PyYAML has libyaml (the loader under test stays pure Python)
_FAST_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_FAST_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

_HOSTILE_SCALARS = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30), st.sampled_from([10**400, -(10**400), 2**63, 2**64, 0, -1]),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.none(),
    st.text(max_size=40), st.sampled_from(["\x00", "a\x00b", "not a url", "udpin://0.0.0.0:99999", "mqtt://:0",
                                           "é", "\n", "leader -> leader", "x" * 500, "{", "*", "&a"]),
)
_HOSTILE = st.recursive(
    _HOSTILE_SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=8)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _set(root, path, value):
    node = root
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


# ------------------------------------------------------------------------------------ config


class _ConfigTarget:
    def __init__(self) -> None:
        from swarmctl.config import SHIPPED_CONFIGS

        self.dir = Path(tempfile.mkdtemp(prefix="fuzz-config-"))
        weakref.finalize(self, shutil.rmtree, self.dir, ignore_errors=True)  # no folder left in /tmp per run
        self.seeds = []
        for name in ("three_chain.yaml", "star.yaml", "leader_follower.yaml", "three_chain_mocap.yaml"):
            text = (SHIPPED_CONFIGS / name).read_text().replace(
                "models/paper_vz_gains.yaml", str(SHIPPED_CONFIGS / "models" / "paper_vz_gains.yaml"))
            self.seeds.append(text)
        self.path = self.dir / "fuzz.yaml"

    def strategy(self):
        return st.data()

    def __call__(self, data) -> str:
        from swarmctl.config import ConfigError, load_swarm

        text = self.seeds[data.draw(st.integers(0, len(self.seeds) - 1))]
        kind = data.draw(st.sampled_from(["value", "value", "delete", "duplicate", "bytes", "truncate"]))
        raw: bytes
        if kind in ("value", "delete"):
            doc = yaml.load(text, Loader=_FAST_LOADER)
            paths = [p for p in _paths(doc) if p]
            for _ in range(data.draw(st.integers(1, 3))):
                path = data.draw(st.sampled_from(paths))
                try:
                    if kind == "value":
                        _set(doc, path, data.draw(_HOSTILE))
                    else:
                        node = doc
                        for k in path[:-1]:
                            node = node[k]
                        del node[path[-1]]
                except (KeyError, IndexError, TypeError):
                    pass
                paths = [p for p in _paths(doc) if p]
                if not paths:
                    break
            raw = yaml.dump(doc, Dumper=_FAST_DUMPER, allow_unicode=True).encode()
        elif kind == "duplicate":
            lines = text.splitlines()
            i = data.draw(st.integers(0, len(lines) - 1))
            raw = "\n".join([*lines[: i + 1], lines[i], *lines[i + 1:]]).encode()
        elif kind == "bytes":
            b = bytearray(text.encode())
            for _ in range(data.draw(st.integers(1, 8))):
                pos = data.draw(st.integers(0, len(b)))
                b[pos:pos + data.draw(st.integers(0, 3))] = data.draw(st.binary(min_size=0, max_size=4))
            raw = bytes(b)
        else:
            raw = text.encode()[: data.draw(st.integers(0, len(text)))]
        self.path.write_bytes(raw)
        try:
            load_swarm(self.path)
        except ConfigError as err:
            return f"UNDOCUMENTED: {str(err)[-150:]}" if "internal error" in str(err) else "ConfigError"
        return "ok"


# --------------------------------------------------------------------------------------- bus


class _BusTarget:
    def __init__(self) -> None:
        from swarmctl.bus.auth import MessageAuth, MessageKeys, Sealer
        from swarmctl.bus.peer_bus import PeerBus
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

        self.keys = MessageKeys.generate()
        self.bus = PeerBus("mqtt://127.0.0.1:1", "fz", "f1", ["leader"], auth=MessageAuth(self.keys))
        self.sealer = Sealer(self.keys)
        self.topics = [state_topic("fz", "leader"), status_topic("fz", "leader"), cmd_topic("fz"),
                       state_topic("fz", "other")]
        now = time.time()
        self.bodies = [
            encode(StateMsg(SCHEMA_VERSION, "leader", 1, now, (0.1, 0.0), -1.0, 0.0, 0.0, "profile", 12.0, 0.4)),
            encode(StatusMsg(SCHEMA_VERSION, "leader", True, "leader", "profile", True, "", now, 12.0, 80.0)),
            encode(CommandMsg(SCHEMA_VERSION, "gcs", CommandAction.LAND, now, 5, "f1")),
        ]

    def strategy(self):
        return st.data()

    def __call__(self, data) -> str:
        topic = data.draw(st.sampled_from(self.topics))
        kind = data.draw(st.sampled_from(["random", "mutated-sealed", "sealed-hostile-body", "sealed-mutated-body"]))
        body = data.draw(st.sampled_from(self.bodies))
        if kind == "random":
            payload = data.draw(st.binary(max_size=700))
        elif kind == "mutated-sealed":
            b = bytearray(self.sealer.seal(topic, body, time.time()))  # its length grows with the seq:
            for _ in range(data.draw(st.integers(1, 4))):  # draws must not depend on it (hypothesis replays)
                b[data.draw(st.integers(0, 10**6)) % len(b)] = data.draw(st.integers(0, 255))
            payload = bytes(b)
        else:
            if kind == "sealed-hostile-body":
                obj = data.draw(st.lists(_HOSTILE_SCALARS.filter(lambda v: not isinstance(v, int) or abs(v) < 2**64),
                                         max_size=14))
                try:
                    body = msgspec.msgpack.encode([1, *obj])
                except (OverflowError, TypeError):
                    body = b"\x91\x01"
            else:
                b = bytearray(body)
                b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
                body = bytes(b)
            skew_s = data.draw(st.sampled_from([0.0, 0.0, -10.0, math.nan]))
            payload = self.sealer.seal(topic, body, time.time() + skew_s)
        before = self.bus.counters
        self.bus._on_message(topic, payload)  # an escaping exception is the finding
        after = self.bus.counters
        moved = [f for f in before.__dataclass_fields__ if getattr(after, f) != getattr(before, f)]
        return ",".join(moved) or "ignored (not addressed to f1)"


# ------------------------------------------------------------------------------------ natnet


class _NatNetTarget:
    def __init__(self) -> None:
        from swarmctl.mocap.emulator import encode_frame, encode_model_definitions, encode_server_info
        from swarmctl.mocap.natnet import RigidBodyDescription, RigidBodyPose

        self.versions = [(3, 0), (3, 1), (4, 0), (4, 1)]
        self.seeds = {}
        for v in self.versions:
            bodies = [RigidBodyPose(i, (0.1 * i, 1.0, 0.2), (0.0, 0.0, 0.0, 1.0)) for i in range(1, 4)]
            self.seeds[v] = [
                encode_frame(7, bodies, v, timestamp_s=1.5, marker_sets=[("cf1", [(0.0, 0.0, 0.0)])],
                             labeled_markers=[(1, (0.0, 0.1, 0.2))]),
                encode_server_info(natnet_version=(*v, 0, 0)),
                encode_model_definitions([RigidBodyDescription(f"b{i}", i) for i in range(1, 3)], v),
            ]

    def strategy(self):
        return st.data()

    def __call__(self, data) -> str:
        from swarmctl.mocap.client import NatNetClient

        v = data.draw(st.sampled_from(self.versions))
        client = NatNetClient("127.0.0.1", natnet_version=v)
        seed = bytearray(data.draw(st.sampled_from(self.seeds[v])))
        kind = data.draw(st.sampled_from(["flip", "insert", "truncate", "random"]))
        if kind == "flip":
            for _ in range(data.draw(st.integers(1, 6))):
                seed[data.draw(st.integers(0, len(seed) - 1))] = data.draw(st.integers(0, 255))
        elif kind == "insert":
            pos = data.draw(st.integers(0, len(seed)))
            seed[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
        elif kind == "truncate":
            del seed[data.draw(st.integers(0, len(seed))):]
        else:
            seed = bytearray(data.draw(st.binary(max_size=600)))
        client._on_datagram(bytes(seed))
        s = client.stats
        return "parse_error" if s.parse_errors else ("applied" if s.frames_received or client.server_info
                                                     or client.model_definitions else "ignored")


# ----------------------------------------------------------------------------------- mavlink


class _MavlinkTarget:
    def __init__(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        from swarmctl.sim.vehicle import MockVehicle, VehicleOptions

        self.mavlink = mavlink
        self.vehicle = MockVehicle(VehicleOptions(system_id=1, ready_after_s=0.0))
        self.gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.types = sorted(self.vehicle._handlers)

    def strategy(self):
        return st.data()

    def _field(self, data, ftype: str, length: int):
        if ftype == "char":
            return data.draw(st.binary(max_size=max(length, 1)))
        if ftype in ("float", "double"):
            v = data.draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                    st.sampled_from([0.0, 1.0, -1.0, 6.0, 4.0, 21196.0, 1e9])))
            return [v] * length if length else v
        bits = int("".join(c for c in ftype if c.isdigit()) or 8)
        lo, hi = (0, 2**bits - 1) if ftype.startswith("uint") else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
        special = [x for x in (lo, hi, 0, 1, 176, 400, 511, 512) if lo <= x <= hi]
        v = data.draw(st.one_of(st.integers(lo, hi), st.sampled_from(special)))
        return [v] * length if length else v

    def __call__(self, data) -> str:
        v = self.vehicle
        before = v.counters.handler_errors
        if data.draw(st.integers(0, 9)) == 0:  # raw mutation of a valid frame
            frame = bytearray(self.gcs.heartbeat_encode(6, 12, 0, 0, 0).pack(self.gcs))
            frame[data.draw(st.integers(0, len(frame) - 1))] = data.draw(st.integers(0, 255))
        else:
            name = data.draw(st.sampled_from(self.types))
            cls = self.mavlink.mavlink_map[self.mavlink.__dict__[f"MAVLINK_MSG_ID_{name}"]]
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
            args = [self._field(data, t, lengths[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
            try:
                frame = bytearray(cls(*args).pack(self.gcs))
            except Exception:  # a value struct cannot pack: not an input the wire can carry
                return "unpackable"
        v._on_datagram(bytes(frame), ("127.0.0.1", 1))
        return "handler error" if v.counters.handler_errors != before else "handled"


TARGETS = {"config": _ConfigTarget, "bus": _BusTarget, "natnet": _NatNetTarget, "mavlink": _MavlinkTarget}


def run_target(name: str, examples: int, derandomize: bool = False) -> collections.Counter:
    """Feed ``examples`` hypothesis inputs to target ``name``; return the outcome counts.

    An exception escaping the entry point is counted as ``UNDOCUMENTED: <type>: <message>``.
    """
    target = TARGETS[name]()
    counts: collections.Counter = collections.Counter()

    @settings(max_examples=examples, deadline=None, database=None, derandomize=derandomize,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(target.strategy())
    def feed(x) -> None:
        try:
            outcome = target(x)
        except UnsatisfiedAssumption:  # hypothesis's own control flow (a filtered draw)
            raise
        except Exception as exc:  # the finding
            outcome = f"UNDOCUMENTED: {type(exc).__name__}: {str(exc)[:120]}"
        if name == "mavlink" and outcome == "handler error":
            outcome = "UNDOCUMENTED: mock handler raised"
        counts[outcome] += 1

    feed()
    return counts
