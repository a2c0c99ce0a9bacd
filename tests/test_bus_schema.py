"""Wire schema: round trips, property tests, and every malformed kind rejected."""

from __future__ import annotations

import contextlib
import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.bus.schema import (
    MAX_PAYLOAD_B,
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    DecodeError,
    StateMsg,
    StatusMsg,
    cmd_topic,
    decode_command,
    decode_state,
    decode_status,
    encode,
    parse_topic,
    state_topic,
    status_topic,
    validate_id,
)

T0 = 1.8e9  # a wall-clock time [s since epoch]


def state(**kw) -> StateMsg:
    base = dict(
        v=SCHEMA_VERSION, sender="f1", seq=7, t_s=T0, x=(0.5, -1.25), z_m=-2.0, u_n=0.3,
        r_mps=-0.5, mode="offboard", battery_v=15.8, thrust_norm=0.42, sync_err=0.01,
        gain_norm=3.5,
    )
    base.update(kw)
    return StateMsg(**base)


ids = st.from_regex(r"\A[A-Za-z0-9_-]{1,32}\Z")
labels = st.from_regex(r"\A[A-Za-z0-9_.-]{1,24}\Z")


def fl(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def opt(s):
    return st.none() | s


state_msgs = st.builds(
    StateMsg,
    v=st.just(SCHEMA_VERSION), sender=ids, seq=st.integers(0, 2**63 - 1), t_s=fl(0, 1e11),
    x=st.tuples(fl(-100, 100), fl(-1000, 1000)), z_m=fl(-1e5, 1e5), u_n=fl(-1e4, 1e4),
    r_mps=fl(-100, 100), mode=labels, battery_v=opt(fl(0, 100)), thrust_norm=opt(fl(0, 1)),
    sync_err=opt(fl(-1e9, 1e9)), gain_norm=opt(fl(-1e9, 1e9)),
)
status_msgs = st.builds(
    StatusMsg,
    v=st.just(SCHEMA_VERSION), sender=ids, online=st.booleans(), role=labels, mode=labels,
    armed=st.booleans(), reason=st.text(max_size=160), t_s=fl(0, 1e11),
    battery_v=opt(fl(0, 100)), battery_pct=opt(fl(0, 100)),
)
command_msgs = st.builds(
    CommandMsg,
    v=st.just(SCHEMA_VERSION), sender=ids, action=st.sampled_from(list(CommandAction)),
    t_s=fl(0, 1e11), nonce=st.integers(0, 2**63 - 1), target=opt(ids), neighbour=opt(ids),
)


@given(state_msgs)
def test_state_round_trip_property(msg):
    payload = encode(msg)
    assert len(payload) <= MAX_PAYLOAD_B
    assert decode_state(payload, msg.sender) == msg


@given(status_msgs)
def test_status_round_trip_property(msg):
    assert decode_status(encode(msg), msg.sender) == msg


@given(command_msgs)
def test_command_round_trip_property(msg):
    assert decode_command(encode(msg)) == msg


def test_state_round_trip_and_size():
    msg = state()
    payload = encode(msg)
    assert decode_state(payload, "f1") == msg
    assert len(payload) < 128  # compact: array form, no field names
    minimal = state(battery_v=None, thrust_norm=None, sync_err=None, gain_norm=None)
    assert decode_state(encode(minimal)) == minimal


def test_missing_trailing_optionals_decode_as_none():
    raw = msgspec.msgpack.encode([1, "f1", 1, T0, [0.0, 0.0], 0.0, 0.0, 0.0, "hold"])
    msg = decode_state(raw, "f1")
    assert msg.battery_v is None and msg.gain_norm is None


def test_extra_trailing_fields_are_ignored():
    """Appending fields is the backward-compatible change: old decoders skip them."""
    raw = list(msgspec.msgpack.decode(encode(state())))
    raw.append(123.0)
    assert decode_state(msgspec.msgpack.encode(raw), "f1") == state()


def _kind(fn, payload, *args) -> str:
    with pytest.raises(DecodeError) as info:
        fn(payload, *args)
    return info.value.kind


def test_truncated_rejected():
    payload = encode(state())
    for n in range(len(payload)):
        assert _kind(decode_state, payload[:n], "f1") == "malformed"


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"garbage!", b"\x00" * 40, "é".encode()])
def test_garbage_rejected(payload):
    assert _kind(decode_state, payload, "f1") == "malformed"
    assert _kind(decode_status, payload, "f1") == "malformed"
    assert _kind(decode_command, payload) == "malformed"


def test_wrong_version_rejected():
    for v in (0, 2, 99):
        assert _kind(decode_state, encode(state(v=v)), "f1") == "version"
        # a future layout that does not even fit the v1 fields is still reported as version
        assert _kind(decode_state, msgspec.msgpack.encode([v, "f1"]), "f1") == "version"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e12, -1e12])
@pytest.mark.parametrize(
    "field", ["t_s", "vz", "az", "z_m", "u_n", "r_mps", "battery_v", "thrust_norm", "sync_err"]
)
def test_non_finite_and_out_of_range_rejected(field, bad):
    if field == "vz":
        msg = state(x=(bad, 0.0))
    elif field == "az":
        msg = state(x=(0.0, bad))
    else:
        msg = state(**{field: bad})
    assert _kind(decode_state, encode(msg), "f1") == "malformed"


@pytest.mark.parametrize(
    "kw",
    [
        {"seq": -1},
        {"sender": "a/b"},
        {"sender": "+"},
        {"sender": ""},
        {"sender": "x" * 33},
        {"mode": "bad mode"},
        {"x": (1.0,)},
        {"x": (1.0, 2.0, 3.0)},
        {"seq": 1.5},
        {"mode": 3},
    ],
)
def test_wrong_types_and_values_rejected(kw):
    assert _kind(decode_state, encode(state(**kw)), "f1") in ("malformed", "forged")


def test_bool_is_not_int_and_int_is_not_bool():
    raw = list(msgspec.msgpack.decode(encode(StatusMsg(1, "f1", True, "leader", "hold", False,
                                                       "", T0))))
    raw[2] = 1  # online must be a bool
    assert _kind(decode_status, msgspec.msgpack.encode(raw), "f1") == "malformed"


def test_forged_sender_rejected():
    assert _kind(decode_state, encode(state(sender="f2")), "f1") == "forged"
    status = StatusMsg(1, "leader", True, "leader", "hold", False, "", T0)
    assert _kind(decode_status, encode(status), "f1") == "forged"


def test_oversize_rejected():
    big = encode(StatusMsg(1, "f1", True, "leader", "hold", False, "r" * 160, T0))
    assert len(big) < MAX_PAYLOAD_B
    assert _kind(decode_state, b"\x00" * (MAX_PAYLOAD_B + 1), "f1") == "oversize"
    assert _kind(decode_status, big + b"\x00" * MAX_PAYLOAD_B, "f1") == "oversize"
    too_long_reason = StatusMsg(1, "f1", True, "leader", "hold", False, "r" * 161, T0)
    assert _kind(decode_status, encode(too_long_reason), "f1") == "malformed"


def test_command_validation():
    cmd = CommandMsg(1, "gs", CommandAction.KILL, T0, 42, "f1")
    assert decode_command(encode(cmd)).action is CommandAction.KILL
    raw = list(msgspec.msgpack.decode(encode(cmd)))
    raw[2] = "selfdestruct"
    assert _kind(decode_command, msgspec.msgpack.encode(raw)) == "malformed"
    raw[2] = "land"
    raw[5] = "no/slash"
    assert _kind(decode_command, msgspec.msgpack.encode(raw)) == "malformed"
    attach = CommandMsg(1, "gs", CommandAction.ATTACH, T0, 43, "f2", "leader")
    assert decode_command(encode(attach)) == attach
    raw = list(msgspec.msgpack.decode(encode(attach)))
    raw[6] = "no/slash"  # the new in-neighbour is an id too
    assert _kind(decode_command, msgspec.msgpack.encode(raw)) == "malformed"


def test_topics():
    assert state_topic("lab", "f1") == "swarm/lab/f1/state"
    assert status_topic("lab", "f-1_2") == "swarm/lab/f-1_2/status"
    assert cmd_topic("lab") == "swarm/lab/cmd"
    assert parse_topic("swarm/lab/f1/state") == ("lab", "f1", "state")
    assert parse_topic("swarm/lab/f1/status") == ("lab", "f1", "status")
    assert parse_topic("swarm/lab/cmd") == ("lab", None, "cmd")
    for bad in ["swarm/lab/f1/other", "x/lab/f1/state", "swarm/l b/f1/state", "swarm/lab"]:
        with pytest.raises(ValueError):
            parse_topic(bad)


@pytest.mark.parametrize("bad", ["", "a/b", "a+", "#", "a b", "é", "x" * 33, None, 3])
def test_invalid_ids(bad):
    with pytest.raises(ValueError):
        validate_id(bad)
    if isinstance(bad, str):
        with pytest.raises(ValueError):
            state_topic("lab", bad)
        with pytest.raises(ValueError):
            cmd_topic(bad)


@given(st.binary(max_size=600))
def test_random_bytes_only_ever_raise_decode_error(payload):
    for fn in (decode_state, decode_status):
        with contextlib.suppress(DecodeError):
            fn(payload, "f1")
    with contextlib.suppress(DecodeError):
        decode_command(payload)


@given(state_msgs, st.integers(0, 200), st.integers(0, 255))
def test_bit_flips_are_rejected_or_still_valid(msg, pos, value):
    payload = bytearray(encode(msg))
    payload[pos % len(payload)] = value
    try:
        out = decode_state(bytes(payload))
    except DecodeError:
        return
    assert out.v == SCHEMA_VERSION and all(math.isfinite(f) for f in (out.t_s, *out.x, out.z_m))


# ----------------------------------------------------------------------------- what a drop says
# The message of a DecodeError / ValueError is what a node logs when it drops a payload or refuses
# a topic: it names the kind, the field and the value.

def _message(fn, *args) -> str:
    with pytest.raises(ValueError) as info:
        fn(*args)
    return str(info.value)


def test_decode_errors_say_why():
    assert _message(decode_state, b"\xc1", "f1").startswith("malformed: ")
    assert _message(decode_state, b"\xc1", "f1") != "malformed: None"
    wrong_type = msgspec.msgpack.encode([SCHEMA_VERSION, "f1", "seven"])
    detail = _message(decode_state, wrong_type, "f1")
    assert detail.startswith("malformed: Expected") and "None" not in detail  # msgspec's reason, kept
    other = list(msgspec.msgpack.decode(encode(state())))
    other[0] = SCHEMA_VERSION + 1
    assert _message(decode_state, msgspec.msgpack.encode(other), "f1") == (
        f"version: schema version {SCHEMA_VERSION + 1}, expected {SCHEMA_VERSION}")
    assert _message(decode_state, encode(state()), "f2") == "forged: sender 'f1' on topic of 'f2'"
    status = encode(StatusMsg(SCHEMA_VERSION, "f1", True, "follower", "hold", False, "", T0))
    assert _message(decode_status, status, "f3") == "forged: sender 'f1' on topic of 'f3'"
    big = b"\x00" * (MAX_PAYLOAD_B + 1)
    assert _message(decode_state, big, "f1") == f"oversize: {MAX_PAYLOAD_B + 1} bytes > {MAX_PAYLOAD_B}"


def test_a_payload_of_exactly_the_limit_is_not_oversize():
    payload = b"\x00" * MAX_PAYLOAD_B
    assert _kind(decode_state, payload, "f1") == "malformed"


def test_topic_errors_name_the_part_and_value():
    assert _message(validate_id, "a b").startswith("invalid id 'a b': must match ")
    assert _message(validate_id, "a/b", "pilot").startswith("invalid pilot 'a/b': must match ")
    for fn, args, part in ((state_topic, ("bad id", "f1"), "swarm id 'bad id'"),
                           (state_topic, ("s", "bad id"), "drone id 'bad id'"),
                           (status_topic, ("bad id", "f1"), "swarm id 'bad id'"),
                           (status_topic, ("s", "bad id"), "drone id 'bad id'"),
                           (cmd_topic, ("bad id",), "swarm id 'bad id'"),
                           (parse_topic, ("swarm/bad id/cmd",), "swarm id 'bad id'"),
                           (parse_topic, ("swarm/bad id/f1/state",), "swarm id 'bad id'"),
                           (parse_topic, ("swarm/s/bad id/state",), "drone id 'bad id'")):
        assert _message(fn, *args).startswith(f"invalid {part}: must match "), (fn, args)
    assert _message(parse_topic, "swarm/s") == "not a swarm bus topic: 'swarm/s'"


def test_a_malformed_payload_of_another_version_says_version():
    # wrong shape for this schema, but its first element is another version: the version is the news
    payload = msgspec.msgpack.encode([SCHEMA_VERSION + 1, "f1"])
    assert _message(decode_state, payload, "f1") == (
        f"version: schema version {SCHEMA_VERSION + 1}, expected {SCHEMA_VERSION}")
