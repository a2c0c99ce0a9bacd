"""NatNet parser tests on packets built byte by byte here, from the NatNet format description
(independent of swarmctl.mocap.emulator's encoder)."""

from __future__ import annotations

import contextlib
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
