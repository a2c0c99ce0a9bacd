"""NatNet parser tests on packets built byte by byte here, from the NatNet format description
(independent of swarmctl.mocap.emulator's encoder)."""

from __future__ import annotations

import contextlib
import re
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmctl.mocap import natnet
from swarmctl.mocap.natnet import ParseError, UnsupportedVersionError

# ----------------------------------------------------------------------------- byte builders
# Little-endian throughout. A frame (NAT_FRAMEOFDATA = 7):
#   int32 frameNumber
#   int32 nMarkerSets [int32 nBytes if >= 4.1] { char name[]\0; int32 n; n * float32[3] }
#   int32 nUnlabeled  [int32 nBytes if >= 4.1] { n * float32[3] }
#   int32 nRigidBodies[int32 nBytes if >= 4.1] { int32 id; f32 x,y,z; f32 qx,qy,qz,qw;
#                                                f32 meanError; int16 params }
#   int32 nSkeletons  [int32 nBytes if >= 4.1] { int32 id; int32 nRB; nRB * rigid body }
#   (>= 4.1) int32 nAssets int32 nBytes { ... }
#   int32 nLabeled    [int32 nBytes if >= 4.1] { int32 id; f32 x,y,z; f32 size; int16 params;
#                                                f32 residual }
#   int32 nForcePlates[int32 nBytes if >= 4.1] { int32 id; int32 nCh; nCh*{int32 nF; nF*f32} }
#   int32 nDevices    [int32 nBytes if >= 4.1] { same as force plates }
#   uint32 timecode; uint32 timecodeSub; double timestamp;
#   uint64 midExposure; uint64 dataReceived; uint64 transmit;
#   (>= 4.1) uint32 precisionSecs; uint32 precisionFrac
#   int16 params; int32 eod


def i32(v):
    return struct.pack("<i", v)


def f32(*v):
    return struct.pack(f"<{len(v)}f", *v)


def sec(version, count, body):
    """count [+ byte count for 4.1] + body."""
    if version >= (4, 1):
        return i32(count) + i32(len(body)) + body
    return i32(count) + body


def rb_bytes(rb_id, pos, quat, err, valid):
    return i32(rb_id) + f32(*pos) + f32(*quat) + f32(err) + struct.pack("<h", 1 if valid else 0)


def frame_bytes(version, frame_no, bodies, *, with_extras=True, timestamp=12.5):
    out = i32(frame_no)
    if with_extras:
        ms = b"cf1\0" + i32(2) + f32(1, 2, 3) + f32(4, 5, 6)
        ms += b"all\0" + i32(1) + f32(7, 8, 9)
        out += sec(version, 2, ms)
        out += sec(version, 1, f32(0.5, 0.5, 0.5))  # one unlabeled marker
    else:
        out += sec(version, 0, b"") + sec(version, 0, b"")
    out += sec(version, len(bodies), b"".join(rb_bytes(*b) for b in bodies))
    if with_extras:
        skel = i32(77) + i32(2) + rb_bytes(100, (9, 9, 9), (0, 0, 0, 1), 0, True) * 2
        out += sec(version, 1, skel)
    else:
        out += sec(version, 0, b"")
    if version >= (4, 1):
        if with_extras:
            asset = i32(5) + i32(1) + rb_bytes(200, (1, 1, 1), (0, 0, 0, 1), 0, True)
            asset += i32(1) + i32(3) + f32(1, 1, 1) + f32(0.01) + struct.pack("<h", 0) + f32(0)
            out += sec(version, 1, asset)
        else:
            out += sec(version, 0, b"")
    if with_extras:
        lm = b"".join(i32(k) + f32(k, k, k) + f32(0.014) + struct.pack("<h", 4) + f32(0.0002) for k in range(3))
        out += sec(version, 3, lm)
        fp = i32(1) + i32(2) + (i32(3) + f32(1, 2, 3)) + (i32(1) + f32(4))
        out += sec(version, 1, fp)
        dev = i32(9) + i32(1) + i32(2) + f32(0.1, 0.2)
        out += sec(version, 1, dev)
    else:
        out += sec(version, 0, b"") * 3
    out += struct.pack("<II", 0x01020304, 5) + struct.pack("<d", timestamp)
    out += struct.pack("<QQQ", 1000, 2000, 3000)
    if version >= (4, 1):
        out += struct.pack("<II", 12, 0x80000000)
    out += struct.pack("<h", 0) + i32(0)
    return struct.pack("<HH", 7, len(out)) + out


BODIES = [
    (1, (0.1, 1.2, -0.3), (0.0, 0.7071067811865476, 0.0, 0.7071067811865476), 0.0005, True),
    (2, (2.0, 1.0, 0.5), (0.0, 0.0, 0.0, 1.0), 0.0011, True),
    (7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0.0, False),  # untracked
]

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1)]


def parse(packet, version):
    mid, payload = natnet.split_packet(packet)
    assert mid == natnet.NAT_FRAMEOFDATA
    return natnet.parse_frame_of_data(payload, version)


# ----------------------------------------------------------------------------- frames
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("extras", [True, False])
def test_frame_rigid_bodies(version, extras):
    f = parse(frame_bytes(version, 4242, BODIES, with_extras=extras), version)
    assert f.frame_number == 4242
    assert [rb.id for rb in f.rigid_bodies] == [1, 2, 7]
    for rb, (rb_id, pos, quat, err, valid) in zip(f.rigid_bodies, BODIES, strict=True):
        assert rb.id == rb_id
        assert rb.position_m == pytest.approx(pos, abs=1e-6)
        assert rb.quaternion_xyzw == pytest.approx(quat, abs=1e-6)
        assert rb.mean_error_m == pytest.approx(err, abs=1e-9)
        assert rb.tracking_valid is valid
    assert f.timestamp_s == 12.5
    assert f.timecode == 0x01020304 and f.timecode_sub == 5
    assert (f.camera_mid_exposure_ticks, f.data_received_ticks, f.transmit_ticks) == (1000, 2000, 3000)
    if version >= (4, 1):
        assert (f.precision_timestamp_s, f.precision_timestamp_frac) == (12, 0x80000000)
    else:
        assert f.precision_timestamp_s == 0


def test_frame_without_eod_tag_parses():
    pkt = frame_bytes((3, 1), 1, BODIES[:1])
    payload = pkt[4:-4]  # drop the trailing int32 end-of-data tag
    f = natnet.parse_frame_of_data(payload, (3, 1))
    assert f.rigid_bodies[0].id == 1


def test_zero_rigid_bodies():
    f = parse(frame_bytes((4, 1), 3, []), (4, 1))
    assert f.rigid_bodies == ()


def test_wrong_version_is_detected_not_silently_misparsed():
    # A 4.1 packet parsed as 3.1 (or vice versa) must fail loudly.
    with pytest.raises(ParseError):
        parse(frame_bytes((4, 1), 3, BODIES), (3, 1))
    with pytest.raises(ParseError):
        parse(frame_bytes((3, 1), 3, BODIES), (4, 1))


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_raises_parse_error(version):
    pkt = frame_bytes(version, 9, BODIES)
    payload = pkt[4:]
    # Cut inside the mandatory part (everything before the optional eod tag).
    for cut in range(0, len(payload) - 4):
        with pytest.raises(ParseError):
            natnet.parse_frame_of_data(payload[:cut], version)


def test_header_truncation_raises():
    pkt = frame_bytes((4, 1), 9, BODIES)
    with pytest.raises(ParseError):
        natnet.split_packet(pkt[:3])
    with pytest.raises(ParseError, match="header says"):
        natnet.split_packet(pkt[:-10])


def test_garbage_counts_raise_parse_error():
    payload = i32(1) + i32(-5)  # negative marker set count
    with pytest.raises(ParseError):
        natnet.parse_frame_of_data(payload, (3, 1))
    payload = i32(1) + i32(0) + i32(0) + i32(2_000_000_000)  # absurd rigid body count
    with pytest.raises(ParseError):
        natnet.parse_frame_of_data(payload, (3, 1))
    # 4.1: byte count larger than the packet
    payload = i32(1) + i32(0) + i32(10_000)
    with pytest.raises(ParseError):
        natnet.parse_frame_of_data(payload, (4, 1))


def test_4_1_rigid_body_byte_count_mismatch_raises():
    v = (4, 1)
    body = rb_bytes(*BODIES[0])
    out = i32(1) + sec(v, 0, b"") + sec(v, 0, b"")
    out += i32(1) + i32(len(body) - 2) + body  # byte count too small for one body
    with pytest.raises(ParseError):
        natnet.parse_frame_of_data(out + b"\0" * 80, v)


def test_unsupported_version():
    with pytest.raises(UnsupportedVersionError):
        natnet.parse_frame_of_data(frame_bytes((3, 1), 1, [])[4:], (2, 10))


# ----------------------------------------------------------------------------- model defs
def rb_desc_bytes(version, name, rb_id, n_markers=3):
    out = name.encode() + b"\0" + i32(rb_id) + i32(-1) + f32(0, 0, 0)
    if version >= (4, 2):
        out += f32(0, 0, 0, 1)
    out += i32(n_markers)
    out += b"".join(f32(k * 0.01, 0, 0) for k in range(n_markers))
    out += b"".join(i32(0) for _ in range(n_markers))
    if version >= (4, 0):
        out += b"".join(f"Marker{k}\0".encode() for k in range(n_markers))
    return out


def modeldef_bytes(version, bodies):
    entries = []
    # marker set, then rigid bodies, then a camera (type 5) and a device (type 4)
    entries.append((0, b"cf1\0" + i32(2) + b"Marker1\0Marker2\0"))
    entries += [(1, rb_desc_bytes(version, n, i)) for n, i in bodies]
    entries.append((5, b"Cam 1\0" + f32(1, 2, 3) + f32(0, 0, 0, 1)))
    entries.append((4, i32(3) + b"dev\0" + b"SN1\0" + i32(0) + i32(0) + i32(2) + b"a\0b\0"))
    out = i32(len(entries))
    for kind, body in entries:
        out += i32(kind) + (i32(len(body)) if version >= (4, 1) else b"") + body
    return struct.pack("<HH", 5, len(out)) + out


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)])
def test_model_definitions_name_to_id(version):
    pkt = modeldef_bytes(version, [("cf1", 1), ("cf2", 12), ("leader", 3)])
    mid, payload = natnet.split_packet(pkt)
    assert mid == natnet.NAT_MODELDEF
    defs = natnet.parse_model_definitions(payload, version)
    assert defs.name_to_id == {"cf1": 1, "cf2": 12, "leader": 3}
    assert defs.id_of("cf2") == 12
    assert defs.id_of("nope") is None


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
def test_model_definitions_truncated(version):
    payload = modeldef_bytes(version, [("cf1", 1), ("cf2", 2)])[4:]
    for cut in range(0, len(payload), 3):
        try:
            natnet.parse_model_definitions(payload[:cut], version)
        except ParseError:
            continue
        pytest.fail(f"cut at {cut} parsed")


def test_model_definitions_unknown_type_before_4_1_raises():
    payload = i32(1) + i32(42) + b"\0" * 16
    with pytest.raises(ParseError, match="unknown model definition type"):
        natnet.parse_model_definitions(payload, (3, 1))
    # With byte counts (4.1) an unknown type is skipped.
    payload = i32(2) + i32(42) + i32(4) + b"\0" * 4 + i32(1) + i32(0)
    rb = rb_desc_bytes((4, 1), "cf9", 9)
    payload = payload[:-4] + i32(len(rb)) + rb
    assert natnet.parse_model_definitions(payload, (4, 1)).name_to_id == {"cf9": 9}


# ----------------------------------------------------------------------------- handshake
def server_info_bytes(natnet_version, extra=True):
    out = b"Motive".ljust(256, b"\0") + bytes([3, 1, 0, 0]) + bytes(natnet_version)
    if extra:
        out += struct.pack("<QHB", 10_000_000, 1511, 1) + bytes([239, 255, 42, 99])
    return struct.pack("<HH", 1, len(out)) + out


def test_server_info():
    mid, payload = natnet.split_packet(server_info_bytes([4, 1, 0, 0]))
    assert mid == natnet.NAT_SERVERINFO
    info = natnet.parse_server_info(payload)
    assert info.app_name == "Motive"
    assert info.app_version == (3, 1, 0, 0)
    assert info.natnet_version == (4, 1, 0, 0) and info.version == (4, 1)
    assert info.clock_frequency_hz == 10_000_000
    assert info.data_port == 1511 and info.is_multicast
    assert info.multicast_group == "239.255.42.99"


def test_server_info_short_forms():
    info = natnet.parse_server_info(natnet.split_packet(server_info_bytes([3, 1, 0, 0], False))[1])
    assert info.version == (3, 1) and info.data_port == 0
    with pytest.raises(ParseError):
        natnet.parse_server_info(b"Motive\0")


def test_connect_and_requests():
    pkt = natnet.encode_connect((4, 1, 0, 0))
    mid, payload = natnet.split_packet(pkt)
    assert mid == natnet.NAT_CONNECT
    assert bytes(payload[:4]) == b"Ping"
    assert natnet.parse_connect_version(payload) == (4, 1, 0, 0)
    assert natnet.encode_request(natnet.NAT_REQUEST_MODELDEF) == struct.pack("<HH", 4, 0)
    assert natnet.encode_request(natnet.NAT_KEEPALIVE) == struct.pack("<HH", 10, 0)
    assert natnet.encode_request(natnet.NAT_REQUEST, "Bitstream") == (struct.pack("<HH", 2, 10) + b"Bitstream\0")
    with pytest.raises(ValueError):
        natnet.encode_packet(7, b"\0" * 70_000)


# ----------------------------------------------------------------------------- fuzz

_VALID = {v: frame_bytes(v, 5, BODIES)[4:] for v in VERSIONS}
_VALID_DEFS = {v: modeldef_bytes(v, [("cf1", 1), ("cf2", 2)])[4:] for v in VERSIONS}


def _only_parse_errors(fn, payload, version):
    with contextlib.suppress(ParseError):
        fn(payload, version)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(VERSIONS), st.binary(max_size=600))
def test_random_bytes_never_crash(version, payload):
    _only_parse_errors(natnet.parse_frame_of_data, payload, version)
    _only_parse_errors(natnet.parse_model_definitions, payload, version)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(VERSIONS), st.data())
def test_mutated_packets_never_crash(version, data):
    for source, fn in ((_VALID, natnet.parse_frame_of_data), (_VALID_DEFS, natnet.parse_model_definitions)):
        buf = bytearray(source[version])
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] = data.draw(st.integers(0, 255))
        _only_parse_errors(fn, bytes(buf), version)


# ----------------------------------------------------------------------------- error messages
# A ParseError names the field the parser stopped in and where: what an operator reads when a
# Motive stream does not parse. Numbers are checked against the cut that caused them.

_NEEDS = re.compile(r"truncated packet: (?P<what>.+) needs (?P<n>\d+) bytes at offset (?P<pos>\d+), "
                    r"(?P<left>-?\d+) left")
_NO_NUL = re.compile(r"truncated packet: (?P<what>.+) string has no terminator at (?P<pos>\d+)")
_IMPLAUSIBLE = re.compile(r"implausible (?P<what>.+) (?P<n>-?\d+) at offset (?P<pos>\d+)")
_EXCEEDS = re.compile(r"(?P<what>.+) byte count (?P<size>-?\d+) exceeds the (?P<left>\d+) bytes left")

#: Every way a cut frame (any supported version) is refused, by field.
FRAME_TRUNCATION_MESSAGES = {
    ("needs", w) for w in (
        "frame number", "marker set count", "marker set marker count", "unlabeled markers count",
        "rigid body count", "skeleton count", "asset count", "labeled markers count", "force plate count",
        "force plate channel frame count", "device count", "timecode", "timestamp", "high-resolution stamps",
        "precision timestamp", "frame params")
} | {("needs", f"{w} byte count") for w in (  # 4.1: a section with no items, cut in its byte count
    "marker set", "unlabeled markers", "rigid body", "skeleton", "asset", "labeled markers", "force plate", "device")
} | {("no terminator", "marker set name")} | {
    ("implausible", w) for w in (
        "marker set count", "marker set marker count", "unlabeled markers count", "rigid body count",
        "skeleton count", "skeleton bone count", "asset count", "labeled markers count", "force plate count",
        "force plate channel count", "force plate channel frame count", "device count", "device channel count",
        "device channel frame count")
} | {
    ("exceeds", w) for w in (
        "marker set", "unlabeled markers", "rigid body", "skeleton", "asset", "labeled markers", "force plate",
        "device")
}


def _classify(err: ParseError, cut: int) -> tuple[str, str]:
    """(kind, field) of a ParseError; the numbers in it checked against a packet cut at ``cut``."""
    msg = str(err)
    if m := _NEEDS.fullmatch(msg):
        assert int(m["pos"]) + int(m["left"]) == cut and int(m["n"]) > int(m["left"]), msg
        return "needs", m["what"]
    if m := _NO_NUL.fullmatch(msg):
        assert int(m["pos"]) <= cut, msg
        return "no terminator", m["what"]
    if m := _EXCEEDS.fullmatch(msg):
        assert int(m["size"]) > int(m["left"]), msg
        return "exceeds", m["what"]
    if m := _IMPLAUSIBLE.fullmatch(msg):
        assert int(m["pos"]) + 4 <= cut, msg
        return "implausible", m["what"]
    raise AssertionError(f"unrecognised parse error: {msg!r}")


def test_every_truncation_names_the_field_it_stopped_in():
    seen = set()
    for version in VERSIONS:
        for payload in (frame_bytes(version, 9, BODIES)[4:], frame_bytes(version, 9, [], with_extras=False)[4:]):
            for cut in range(0, len(payload) - 4):
                with pytest.raises(ParseError) as info:
                    natnet.parse_frame_of_data(payload[:cut], version)
                seen.add(_classify(info.value, cut))
    assert seen == FRAME_TRUNCATION_MESSAGES


def test_error_messages_name_field_count_and_offset():
    cases = [
        # (payload, version, message) -- numbers by hand from the layout at the top of this file
        (i32(1) + i32(-5), (3, 1), "implausible marker set count -5 at offset 4"),
        # two rigid bodies need 76 bytes; 60 are left (the count check, not a read past the end)
        (i32(1) + i32(0) + i32(0) + i32(2) + b"\0" * 60, (3, 1), "implausible rigid body count 2 at offset 12"),
        # one rigid body in exactly the 38 bytes left: the count is fine, the next section is missing
        (i32(1) + i32(0) + i32(0) + i32(1) + b"\0" * 38, (3, 1),
         "truncated packet: skeleton count needs 4 bytes at offset 54, 0 left"),
        (i32(1) + i32(0) + i32(1), (4, 1), "marker set byte count 1 exceeds the 0 bytes left"),
        (i32(1) + i32(0) + i32(-1) + b"\0" * 8, (4, 1), "marker set byte count -1 exceeds the 8 bytes left"),
        # a byte count of exactly the bytes left is accepted; the next section is what is missing
        (i32(1) + i32(0) + i32(4) + b"\0" * 4, (4, 1),
         "truncated packet: unlabeled markers count needs 4 bytes at offset 16, 0 left"),
        (b"", (3, 0), "truncated packet: frame number needs 4 bytes at offset 0, 0 left"),
        (i32(1) + i32(1) + b"abcdefg", (3, 1), "truncated packet: marker set name string has no terminator at 8"),
    ]
    for payload, version, message in cases:
        with pytest.raises(ParseError) as info:
            natnet.parse_frame_of_data(payload, version)
        assert str(info.value) == message


def _short_section(count, body):
    """A 4.1 section whose byte count is 2 less than its items take."""
    return i32(count) + i32(len(body) - 2) + body


@pytest.mark.parametrize(("index", "count", "body", "name"), [
    (1, 1, f32(1, 2, 3), "unlabeled markers"),
    (2, 1, rb_bytes(*BODIES[0]), "rigid bodies"),
    (3, 1, i32(77) + i32(1) + rb_bytes(*BODIES[1]), "skeletons"),
    (5, 1, i32(1) + f32(1, 2, 3) + f32(0.01) + struct.pack("<h", 0) + f32(0), "labeled markers"),
    (6, 1, i32(1) + i32(1) + i32(2) + f32(1, 2), "force plate"),
    (7, 1, i32(9) + i32(1) + i32(2) + f32(1, 2), "device"),
])
def test_4_1_section_that_overruns_its_byte_count_is_named(index, count, body, name):
    v = (4, 1)
    sections = [sec(v, 0, b"")] * 8  # marker sets, unlabeled, bodies, skeletons, assets, labeled, plates, devices
    sections[index] = _short_section(count, body)
    out = i32(1) + b"".join(sections)
    with pytest.raises(ParseError, match=rf"^{name} overran its byte count by 2 bytes$"):
        natnet.parse_frame_of_data(out + b"\0" * 80, v)


def test_header_and_version_errors_say_what_is_wrong():
    with pytest.raises(ParseError, match=r"^packet of 3 bytes is shorter than the 4-byte header$"):
        natnet.split_packet(b"\x07\0\0")
    with pytest.raises(ParseError, match=r"^truncated packet: header says 10 payload bytes, got 9$"):
        natnet.split_packet(struct.pack("<HH", 7, 10) + b"\0" * 9)  # one byte short
    assert natnet.split_packet(struct.pack("<HH", 10, 0)) == (10, b"")  # a bare header is a packet
    mid, payload = natnet.split_packet(struct.pack("<HH", 7, 2) + b"ab" + b"trailing")
    assert (mid, bytes(payload)) == (7, b"ab")
    with pytest.raises(UnsupportedVersionError, match=r"^NatNet 2\.10 not supported \(need >= 3\.0\)$"):
        natnet.parse_frame_of_data(b"", (2, 10))
    with pytest.raises(UnsupportedVersionError, match=r"^version must be \(major, minor\), got \[3, 1\]$"):
        natnet.parse_frame_of_data(b"", [3, 1])
    with pytest.raises(UnsupportedVersionError, match=r"got \(3, 1, 0\)"):
        natnet.parse_model_definitions(b"", (3, 1, 0))


def test_encode_packet_takes_exactly_the_uint16_maximum():
    assert len(natnet.encode_packet(7, b"\0" * natnet.MAX_PAYLOAD_BYTES)) == 4 + natnet.MAX_PAYLOAD_BYTES
    with pytest.raises(ValueError, match=r"^NatNet payload of 65536 bytes exceeds 65535$"):
        natnet.encode_packet(7, b"\0" * (natnet.MAX_PAYLOAD_BYTES + 1))


# ----------------------------------------------------------------------------- plausibility bounds
# The item-count check refuses a count whose items cannot fit the bytes left; it must never refuse
# a valid packet made of the smallest possible items. Many of them, so that a bound one byte too
# large (or any other looser/tighter rule) tips.

def _frame(version, **sections):
    """A frame with the given section bodies as ``name=(count, body)``; every other section empty."""
    names = ["marker_sets", "unlabeled", "bodies", "skeletons", "assets", "labeled", "plates", "devices"]
    out = i32(1)
    for name in names:
        if name == "assets" and version < (4, 1):
            continue
        count, body = sections.get(name, (0, b""))
        out += sec(version, count, body)
    out += struct.pack("<II", 0, 0) + struct.pack("<d", 0.0) + struct.pack("<QQQ", 0, 0, 0)
    if version >= (4, 1):
        out += struct.pack("<II", 0, 0)
    return out + struct.pack("<h", 0)


N = 200  # items, against ~70 bytes of the rest of a frame: a bound 1 byte too big per item tips
SMALLEST = {
    "marker sets: empty name, no markers (5 bytes)": {"marker_sets": (N, (b"\0" + i32(0)) * N)},
    "one marker set of N markers (12 bytes)": {"marker_sets": (1, b"\0" + i32(N) + f32(*[0.0] * (3 * N)))},
    "skeletons: id, no bones (8 bytes)": {"skeletons": (N, (i32(0) + i32(0)) * N)},
    "one skeleton of N bones (38 bytes)": {"skeletons": (1, i32(0) + i32(N) + rb_bytes(3, (0, 0, 0), (0, 0, 0, 1),
                                                                                      0, True) * N)},
    "assets: id, no bodies, no markers (12 bytes)": {"assets": (N, (i32(0) + i32(0) + i32(0)) * N)},
    "force plates: id, no channels (8 bytes)": {"plates": (N, (i32(0) + i32(0)) * N)},
    "one plate of N empty channels (4 bytes)": {"plates": (1, i32(0) + i32(N) + i32(0) * N)},
    "one plate channel of N frames (4 bytes)": {"plates": (1, i32(0) + i32(1) + i32(N) + f32(*[0.0] * N))},
    "devices: id, no channels (8 bytes)": {"devices": (N, (i32(0) + i32(0)) * N)},
    "one device of N empty channels (4 bytes)": {"devices": (1, i32(0) + i32(N) + i32(0) * N)},
    "one device channel of N frames (4 bytes)": {"devices": (1, i32(0) + i32(1) + i32(N) + f32(*[0.0] * N))},
}


@pytest.mark.parametrize(("version", "case"), [(v, c) for v in ((3, 1), (4, 1)) for c in SMALLEST
                                               if v >= (4, 1) or "assets" not in c])  # assets: NatNet 4.1+
def test_packets_of_smallest_items_pass_the_plausibility_check(version, case):
    assert natnet.parse_frame_of_data(_frame(version, **SMALLEST[case]), version).frame_number == 1


def test_item_count_limit_is_inclusive():
    limit = natnet._MAX_COUNT
    ok = i32(1) + i32(0) + i32(limit) + b"\0" * (12 * limit)  # unlabeled markers, 3.1
    rest = i32(0) * 5 + b"\0" * (8 + 8 + 24 + 2)
    assert natnet.parse_frame_of_data(ok + rest, (3, 1)).frame_number == 1
    over = i32(1) + i32(0) + i32(limit + 1) + b"\0" * (12 * (limit + 1))
    with pytest.raises(ParseError, match=rf"^implausible unlabeled markers count {limit + 1} at offset 8$"):
        natnet.parse_frame_of_data(over + rest, (3, 1))


def test_frame_params_are_the_unsigned_16_bits():
    v = (3, 1)
    payload = frame_bytes(v, 1, [])[4:-6] + struct.pack("<h", -1)  # params 0xFFFF as int16, no eod
    f = natnet.parse_frame_of_data(payload, v)
    assert f.params == 0xFFFF
    assert (f.precision_timestamp_s, f.precision_timestamp_frac) == (0, 0)  # no precision stamp before 4.1


# ----------------------------------------------------------------------------- model defs, every kind
def skeleton_dataset(version, bones):
    return b"skel\0" + i32(40) + i32(len(bones)) + b"".join(rb_desc_bytes(version, n, i, 2) for n, i in bones)


def force_plate_dataset():
    # id, serial, width, length, origin (3), calibration matrix 12x12, corners 4x3, type, channel type
    geometry = f32(0.5, 0.6) + f32(0, 0, 0) + f32(*[0.0] * 144) + f32(*[0.0] * 12) + i32(1) + i32(0)
    return i32(8) + b"FP-1\0" + geometry + i32(2) + b"Fx\0Fy\0"


def every_kind_modeldef(version):
    """Pre-4.1 (no byte counts): a body after each kind of dataset is found only if each is walked right."""
    entries = [
        (1, rb_desc_bytes(version, "a", 1)),
        (0, b"cf1\0" + i32(2) + b"Marker1\0Marker2\0"),
        (2, skeleton_dataset(version, [("bone1", 100), ("bone2", 101)])),
        (1, rb_desc_bytes(version, "b", 2)),
        (3, force_plate_dataset()),
        (1, rb_desc_bytes(version, "c", 3)),
        (4, i32(3) + b"dev\0" + b"SN1\0" + i32(0) + i32(0) + i32(2) + b"a\0b\0"),
        (1, rb_desc_bytes(version, "d", 4)),
        (5, b"Cam 1\0" + f32(1, 2, 3) + f32(0, 0, 0, 1)),
        (1, rb_desc_bytes(version, "e", 5)),
    ]
    return i32(len(entries)) + b"".join(i32(k) + body for k, body in entries)


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0)])
def test_model_definitions_walk_every_dataset_kind_before_4_1(version):
    payload = every_kind_modeldef(version)
    defs = natnet.parse_model_definitions(payload, version)
    assert defs.name_to_id == {"a": 1, "b": 2, "c": 3, "d": 4, "e": 5}  # skeleton bones are not bodies
    seen = set()
    geometry = payload.index(b"FP-1\0") + 5  # inside the 652-byte force plate geometry: one case
    for cut in (c for c in range(0, len(payload)) if not geometry < c < geometry + 652):
        with pytest.raises(ParseError) as info:
            natnet.parse_model_definitions(payload[:cut], version)
        seen.add(_classify(info.value, cut)[1])
    assert seen <= MODELDEF_FIELDS
    assert {"marker set name", "marker set name count", "marker name", "skeleton name", "rigid body name",
            "force plate serial", "device channel name", "camera name"} <= seen


MODELDEF_FIELDS = {
    "dataset count", "dataset type", "marker set name", "marker set name count", "marker name", "rigid body name",
    "rigid body id", "rigid body parent id", "rigid body offset", "rigid body marker count", "rigid body marker name",
    "skeleton name", "skeleton id", "skeleton bone count", "force plate id", "force plate serial",
    "force plate geometry", "force plate channel count", "force plate channel name", "device id", "device name",
    "device serial", "device types", "device channel count", "device channel name", "camera name", "camera pose",
}


def _plate(serial: bytes, channels: bytes, n_channels: int) -> bytes:
    geometry = f32(0.5, 0.6) + f32(0, 0, 0) + f32(*[0.0] * 144) + f32(*[0.0] * 12) + i32(1) + i32(0)
    return i32(8) + serial + b"\0" + geometry + i32(n_channels) + channels


SMALLEST_ENTRIES = {  # pre-4.1 model definitions (no byte counts), one dataset each
    "marker set of N empty names (1 byte each)": (0, b"\0" + i32(N) + b"\0" * N),
    "force plate of N empty channel names": (3, _plate(b"", b"\0" * N, N)),
    "device of N empty channel names": (4, i32(3) + b"\0\0" + i32(0) + i32(0) + i32(N) + b"\0" * N),
    "rigid body of N markers (16 bytes each before 4.0)": (
        1, b"r\0" + i32(7) + i32(-1) + f32(0, 0, 0) + i32(N) + f32(*[0.0] * (3 * N)) + i32(0) * N),
}


@pytest.mark.parametrize("case", list(SMALLEST_ENTRIES))
def test_model_definition_bounds_take_the_smallest_entries(case):
    kind, body = SMALLEST_ENTRIES[case]
    defs = natnet.parse_model_definitions(i32(1) + i32(kind) + body, (3, 1))
    assert defs.name_to_id == ({"r": 7} if kind == 1 else {})


def test_model_definitions_force_plate_with_an_empty_serial_is_walked():
    payload = i32(2) + i32(3) + _plate(b"", b"Fx\0Fy\0", 2) + i32(1) + rb_desc_bytes((3, 1), "cf1", 1)
    assert natnet.parse_model_definitions(payload, (3, 1)).name_to_id == {"cf1": 1}


def test_rigid_body_description_keeps_parent_and_offset():
    body = b"cf1\0" + i32(4) + i32(2) + f32(0.25, -0.5, 1.0) + i32(0)
    (rb,) = natnet.parse_model_definitions(i32(1) + i32(1) + body, (3, 1)).rigid_bodies
    assert (rb.name, rb.id, rb.parent_id) == ("cf1", 4, 2)
    assert rb.offset_m == pytest.approx((0.25, -0.5, 1.0))


def rb_4_2(name, rb_id, n_markers=3):
    """A 4.2 description with a real (non-identity) offset orientation and named markers."""
    return (name.encode() + b"\0" + i32(rb_id) + i32(-1) + f32(0, 0, 0) + f32(0.5, 0.5, 0.5, 0.5)
            + i32(n_markers) + f32(*[0.01] * (3 * n_markers)) + i32(0) * n_markers
            + b"".join(f"M{k}\0".encode() for k in range(n_markers)))


@pytest.mark.parametrize("version", [(4, 2), (4, 3), (5, 0)])
def test_model_definitions_4_2_and_later_skip_the_offset_orientation(version):
    entries = [rb_4_2("cf1", 1), rb_4_2("cf2", 2)]
    payload = i32(2) + b"".join(i32(1) + i32(len(b)) + b for b in entries)
    assert natnet.parse_model_definitions(payload, version).name_to_id == {"cf1": 1, "cf2": 2}


def test_model_definitions_4_1_byte_counts_bound_each_entry():
    v = (4, 1)
    rb = rb_desc_bytes(v, "cf1", 1)
    # trailing bytes inside an entry (a newer field) are skipped by the byte count
    padded = rb + b"\xff" * 8
    payload = i32(2) + i32(1) + i32(len(padded)) + padded + i32(1) + i32(len(rb)) + rb
    assert [b.id for b in natnet.parse_model_definitions(payload, v).rigid_bodies] == [1, 1]
    # an entry may be empty (an unknown kind of zero bytes)
    payload = i32(2) + i32(9) + i32(0) + i32(1) + i32(len(rb)) + rb
    assert natnet.parse_model_definitions(payload, v).name_to_id == {"cf1": 1}
    # a byte count that ends inside the name: the entry is refused, not read past its end
    payload = i32(1) + i32(1) + i32(2) + rb
    with pytest.raises(ParseError, match=r"^truncated packet: rigid body name string has no terminator at 12$"):
        natnet.parse_model_definitions(payload, v)
    # a byte count that ends inside the id
    payload = i32(1) + i32(1) + i32(6) + rb
    with pytest.raises(ParseError, match=r"^truncated packet: rigid body id needs 4 bytes at offset 16, 2 left$"):
        natnet.parse_model_definitions(payload, v)
    for size, left in ((-1, len(rb)), (len(rb) + 1, len(rb))):
        payload = i32(1) + i32(1) + i32(size) + rb
        with pytest.raises(ParseError, match=rf"^dataset byte count {size} exceeds {left} bytes left$"):
            natnet.parse_model_definitions(payload, v)


# ----------------------------------------------------------------------------- handshake details
def test_server_info_exact_sizes_and_defaults():
    name = b"Mot\xffve".ljust(256, b"\0")
    base = name + bytes([3, 1, 0, 0]) + bytes([4, 1, 0, 0])
    info = natnet.parse_server_info(base)  # the 264 mandatory bytes only
    assert info.app_name == "Mot\ufffdve"  # undecodable bytes replaced, not an error
    assert (info.clock_frequency_hz, info.data_port, info.is_multicast, info.multicast_group) == (0, 0, False, "")
    extra = struct.pack("<QHB", 7, 1511, 0) + bytes([10, 0, 0, 1])
    assert natnet.parse_server_info(base + extra[:-1]).data_port == 0  # one byte short: no extras
    info = natnet.parse_server_info(base + extra)  # exactly the 15 extra bytes
    assert (info.clock_frequency_hz, info.data_port, info.is_multicast, info.multicast_group) == (
        7, 1511, False, "10.0.0.1")
    with pytest.raises(ParseError, match=r"^truncated packet: server info needs 264 bytes at offset 0, 263 left$"):
        natnet.parse_server_info(base[:-1])


def test_connect_request_layout_and_version():
    pkt = natnet.encode_connect((3, 2, 1, 0))
    assert pkt[:4] == struct.pack("<HH", natnet.NAT_CONNECT, 271) and len(pkt) == 4 + 271
    payload = pkt[4:]
    assert payload[:4] == b"Ping" and payload[4:265] == b"\0" * 261
    assert payload[265:269] == bytes([3, 2, 1, 0]) and payload[269:] == b"\0\0"
    assert natnet.parse_connect_version(payload[:269]) == (3, 2, 1, 0)  # exactly long enough
    assert natnet.parse_connect_version(payload[:268]) is None
    assert natnet.parse_connect_version(bytes(271)) is None  # a plain connect asks for no version


def test_model_definition_cuts_in_4_1_and_4_2_fields():
    with pytest.raises(ParseError, match=r"^truncated packet: dataset byte count needs 4 bytes at offset 8, 2 left$"):
        natnet.parse_model_definitions(i32(1) + i32(1) + b"\0\0", (4, 1))
    body = rb_4_2("cf1", 1)
    cut = len("cf1") + 1 + 4 + 4 + 12 + 8  # halfway through the offset orientation
    with pytest.raises(ParseError, match=r"^truncated packet: rigid body offset orientation needs 16 bytes"):
        natnet.parse_model_definitions(i32(1) + i32(1) + i32(cut) + body[:cut], (4, 2))


def test_encode_defaults_are_empty_payloads():
    assert natnet.encode_packet(natnet.NAT_KEEPALIVE) == struct.pack("<HH", natnet.NAT_KEEPALIVE, 0)
    assert natnet.encode_request(natnet.NAT_REQUEST) == struct.pack("<HH", natnet.NAT_REQUEST, 1) + b"\0"
    assert natnet.encode_request(natnet.NAT_REQUEST, "Ünï") == struct.pack("<HH", 2, 6) + "Ünï".encode() + b"\0"


def test_names_that_are_not_utf8_are_replaced_not_fatal():
    v = (3, 1)
    frame = _frame(v, marker_sets=(1, b"c\xfff\0" + i32(0)))
    assert natnet.parse_frame_of_data(frame, v).frame_number == 1
    body = b"cf\xff1\0" + i32(4) + i32(-1) + f32(0, 0, 0) + i32(0)
    (rb,) = natnet.parse_model_definitions(i32(1) + i32(1) + body, v).rigid_bodies
    assert rb.name == "cf\ufffd1"
