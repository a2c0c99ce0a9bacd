"""NatNet emulator ↔ client over real UDP on free ports (unicast).

No wall-clock assertions: everything is asserted on counts, frame numbers and flags; timeouts
only guard against hangs. Dropout windows are on the emulator's stream clock (frame / rate).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import math

import numpy as np
import pytest

from swarmctl.mocap import emulate_cmd, frames, natnet
from swarmctl.mocap.client import NatNetClient
from swarmctl.mocap.emulator import (
    Dropout,
    EmulatedBody,
    EmulatorConfig,
    NatNetEmulator,
    encode_frame,
)

RATE_HZ = 200.0
BODIES = [EmulatedBody("leader", 3), EmulatedBody("cf1", 11), EmulatedBody("cf2", 12)]
TRUTH = {
    "leader": ((0.5, -0.25, -1.0), frames.euler_to_quaternion(0.0, 0.0, math.radians(30))),
    "cf1": ((1.0, 0.0, -1.2), frames.euler_to_quaternion(0.05, -0.1, 0.0)),
    "cf2": ((-2.0, 1.5, -0.8), (1.0, 0.0, 0.0, 0.0)),
}


def truth():
    return TRUTH


def cfg(**kw):
    kw.setdefault("rate_hz", RATE_HZ)
    kw.setdefault("command_port", 0)  # free port
    return EmulatorConfig(**kw)


async def connected(emu, **kw):
    host, port = emu.command_address
    client = NatNetClient(host, command_port=port, keepalive_interval_s=0.2, **kw)
    await client.start()
    await client.connect(timeout_s=5)
    return client


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
async def test_frames_and_names_over_udp(version):
    frame_cfg = frames.MocapFrameConfig("y")
    async with NatNetEmulator(BODIES, truth, cfg(natnet_version=version, frame=frame_cfg)) as emu:
        client = await connected(emu)
        try:
            assert client.server_info.app_name == "Motive"
            assert client.version == version
            defs = await client.request_model_definitions(timeout_s=5)
            assert defs.name_to_id == {"leader": 3, "cf1": 11, "cf2": 12}
            first = await client.wait_frames(1, timeout_s=5)
            last = await client.wait_frames(20, timeout_s=10)
            assert last.frame_number >= first.frame_number + 20
            for name, (p_ned, q_ned) in TRUTH.items():
                s = client.latest_valid(name)
                assert s is not None and s.pose.tracking_valid
                pose = frames.pose_motive_to_ned(s.pose.position_m, s.pose.quaternion_xyzw, frame_cfg)
                np.testing.assert_allclose(pose.position_ned_m, p_ned, atol=1e-6)
                q = frames.normalize_quaternion(q_ned)
                assert min(np.abs(pose.quaternion_wxyz - q).max(), np.abs(pose.quaternion_wxyz + q).max()) < 1e-6
            st = client.stats
            assert st.parse_errors == 0
            assert st.frames_received >= 21
        finally:
            await client.close()
    assert emu.frames_sent >= 21


async def test_z_up_and_yaw_offset_round_trip():
    frame_cfg = frames.MocapFrameConfig("z", math.radians(-40))
    async with NatNetEmulator(BODIES, truth, cfg(frame=frame_cfg)) as emu:
        client = await connected(emu)
        try:
            await client.request_model_definitions(timeout_s=5)
            await client.wait_frames(2, timeout_s=5)
            s = client.latest_valid("leader")
            pose = frames.pose_motive_to_ned(s.pose.position_m, s.pose.quaternion_xyzw, frame_cfg)
            np.testing.assert_allclose(pose.position_ned_m, TRUTH["leader"][0], atol=1e-6)
            assert frames.quaternion_to_euler(pose.quaternion_wxyz)[2] == pytest.approx(math.radians(30), abs=1e-5)
        finally:
            await client.close()


def test_noise_is_seeded_and_has_the_requested_spread():
    def frames_for(seed):
        emu = NatNetEmulator(BODIES, truth, cfg(position_noise_std_m=0.01, angle_noise_std_rad=0.01, seed=seed))
        out = []
        for k in range(400):
            _, payload = natnet.split_packet(emu.build_frame(k))
            out.append(natnet.parse_frame_of_data(payload, (4, 1)))
        return out

    a, b, c = frames_for(7), frames_for(7), frames_for(8)
    assert [f.rigid_bodies for f in a] == [f.rigid_bodies for f in b]
    assert [f.rigid_bodies for f in a] != [f.rigid_bodies for f in c]
    north = np.array([f.rigid_bodies[1].position_m[0] for f in a])  # cf1, Motive X = North
    assert north.mean() == pytest.approx(1.0, abs=0.003)
    assert north.std() == pytest.approx(0.01, rel=0.2)


async def test_noise_reaches_the_client_seeded():
    async with NatNetEmulator(BODIES, truth, cfg(position_noise_std_m=0.005, seed=3)) as emu:
        client = await connected(emu)
        try:
            await client.wait_frames(5, timeout_s=5)
            s = client.latest(11)
            k = s.frame_number
        finally:
            await client.close()
    # Re-building that frame from a fresh emulator with the same seed gives the same bytes,
    # as long as it's built in the same order (frames 0..k).
    replay = NatNetEmulator(BODIES, truth, cfg(position_noise_std_m=0.005, seed=3))
    for i in range(k):
        replay.build_frame(i)
    f = natnet.parse_frame_of_data(natnet.split_packet(replay.build_frame(k))[1], (4, 1))
    assert f.rigid_bodies[1].position_m == s.pose.position_m


class Recorder:
    """on_frame hook: snapshot, for every applied frame, what a tick would read."""

    def __init__(self, body):
        self.name = body
        self.client = None
        self.rows = []  # (frame_number, ids in frame, latest, latest_valid, age_s)

    def __call__(self, frame, received_s):
        c = self.client
        self.rows.append(
            (
                frame.frame_number,
                {rb.id for rb in frame.rigid_bodies},
                c.latest(self.name),
                c.latest_valid(self.name),
                c.age_s(self.name, now_s=received_s),
            )
        )


async def record_until(emu, body_id, last_frame):
    """Record every frame (by body id: frames can arrive before the model definitions)."""
    rec = Recorder(body_id)
    host, port = emu.command_address
    # A counting clock: receive stamps strictly increase per frame, independent of wall time.
    client = NatNetClient(host, command_port=port, on_frame=rec, clock=itertools.count().__next__)
    rec.client = client
    await client.start()
    try:
        await client.connect(timeout_s=5)
        await client.request_model_definitions(timeout_s=5)
        async with asyncio.timeout(20):
            while client.last_frame is None or client.last_frame.frame_number < last_frame:
                await client.wait_frames(1)
        return rec.rows, client.stats
    finally:
        await client.close()


async def test_body_dropout_untracked_then_recovers():
    drop = Dropout(start_s=0.2, end_s=0.5, body="cf1", mode="untracked")  # frames 40..99
    async with NatNetEmulator(BODIES, truth, cfg(dropouts=(drop,))) as emu:
        rows, stats = await record_until(emu, 11, 130)  # cf1
    inside = [r for r in rows if 40 <= r[0] < 100]
    after = [r for r in rows if r[0] >= 100]
    before = [r for r in rows if r[0] < 40]
    assert inside and after
    for n, _ids, cur, valid, _ in before:
        assert cur.pose.tracking_valid and valid.frame_number == n
    for n, ids, cur, valid, _age in inside:
        assert 11 in ids  # still streamed, flag clear
        assert cur.frame_number == n and not cur.pose.tracking_valid
        if valid is not None:  # frozen before the window
            assert valid.frame_number < 40
    ages = [age for *_, age in inside]
    if before:  # age of the last valid fix grows through the window
        assert all(b > a for a, b in itertools.pairwise(ages))
    for n, _ids, cur, valid, age in after:
        assert cur.pose.tracking_valid and valid.frame_number == n and age == 0.0
    assert stats.parse_errors == 0


async def test_body_missing_and_stream_stop_make_age_grow():
    drops = (
        Dropout(0.1, 0.3, body="cf2", mode="missing"),  # frames 20..59
        Dropout(0.4, 0.6, body=None),  # frames 80..119 not sent at all
    )
    async with NatNetEmulator(BODIES, truth, cfg(dropouts=drops)) as emu:
        rows, stats = await record_until(emu, 12, 140)  # cf2
    numbers = [r[0] for r in rows]
    assert not any(80 <= n < 120 for n in numbers)  # the stream stopped
    assert stats.frames_missed >= 40  # the stop shows up as a frame-number gap
    for n, ids, cur, valid, _ in rows:
        if 20 <= n < 60:
            assert 12 not in ids
            assert cur is None or cur.frame_number < 20  # nothing new for cf2
        elif n >= 60:
            assert 12 in ids and valid.frame_number == n
    inside = [age for n, *_, age in rows if 20 <= n < 60]
    assert all(b > a for a, b in itertools.pairwise(inside))


async def test_untracked_before_first_fix_age_is_infinite():
    drop = Dropout(0.0, 1e9, body="cf1")
    async with NatNetEmulator(BODIES, truth, cfg(dropouts=(drop,))) as emu:
        client = await connected(emu)
        try:
            await client.request_model_definitions(timeout_s=5)
            await client.wait_frames(3, timeout_s=5)
            assert client.latest("cf1") is not None
            assert client.latest_valid("cf1") is None
            assert client.age_s("cf1") == math.inf
            assert client.age_s("leader") < math.inf
        finally:
            await client.close()


async def test_malformed_packets_are_counted_not_fatal():
    async with NatNetEmulator(BODIES, truth, cfg()) as emu:
        client = await connected(emu)
        try:
            good = encode_frame(10**6, [], (4, 1))
            client._on_datagram(good[:-12])  # truncated frame
            client._on_datagram(b"\x07\x00")  # shorter than a header
            client._on_datagram(b"\x07\x00\x10\x00" + b"\xff" * 16)  # garbage counts
            assert client.stats.parse_errors == 3
            await client.wait_frames(3, timeout_s=5)  # still receiving
            # Malformed requests do not kill the emulator either.
            client._send(b"\x01")
            client._send(b"\x63\x00\x00\x00")
            await client.wait_frames(3, timeout_s=5)
            assert emu.bad_requests >= 1
        finally:
            await client.close()


async def test_stale_frames_dropped():
    client = NatNetClient(natnet_version=(4, 1))
    client._on_datagram(encode_frame(100, [natnet.RigidBodyPose(1, (1, 0, 0), (0, 0, 0, 1))]))
    client._on_datagram(encode_frame(99, [natnet.RigidBodyPose(1, (2, 0, 0), (0, 0, 0, 1))]))
    client._on_datagram(encode_frame(100, [natnet.RigidBodyPose(1, (3, 0, 0), (0, 0, 0, 1))]))
    client._on_datagram(encode_frame(103, [natnet.RigidBodyPose(1, (4, 0, 0), (0, 0, 0, 1))]))
    st = client.stats
    assert st.frames_received == 2 and st.stale_frames == 2 and st.frames_missed == 2
    assert client.latest(1).pose.position_m == (4.0, 0.0, 0.0)
    # A big backwards jump is a restart, not a stale frame.
    client._on_datagram(encode_frame(5, [natnet.RigidBodyPose(1, (5, 0, 0), (0, 0, 0, 1))]))
    assert client.stats.stream_restarts == 1
    assert client.latest(1).frame_number == 5


async def test_frames_before_handshake_are_dropped():
    client = NatNetClient()
    client._on_datagram(encode_frame(1, []))
    assert client.stats.frames_before_handshake == 1
    assert client.stats.frames_received == 0


async def test_connect_timeout_without_server():
    # A free port with nothing listening.
    emu = NatNetEmulator(BODIES, truth, cfg())
    await emu.start()
    host, port = emu.command_address
    await emu.stop()
    client = NatNetClient(host, command_port=port)
    await client.start()
    try:
        with pytest.raises(TimeoutError):
            await client.connect(timeout_s=0.3, retry_s=0.1)
    finally:
        await client.close()


async def test_emulate_cmd_runs_static_demo():
    parser = argparse.ArgumentParser()
    emulate_cmd.add_arguments(parser)
    args = parser.parse_args(
        ["a", "b", "--command-port", "0", "--natnet-version", "3.1", "--rate-hz", "100", "--duration-s", "0.3"]
    )
    source = emulate_cmd.static_pose_source(args.bodies, args.altitude_m, args.spacing_m)
    assert source()["b"][0] == (0.0, 1.0, -1.0)
    cfg_ = emulate_cmd.config_from_args(args)
    assert cfg_.natnet_version == (3, 1) and cfg_.rate_hz == 100
    bodies = [EmulatedBody(n, i + 1) for i, n in enumerate(args.bodies)]
    assert await emulate_cmd.serve(bodies, source, cfg_, duration_s=0.2) == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["--natnet-version", "2.9"])


def _free_udp_port():
    from free_ports import free_port

    return free_port()


async def test_multicast_on_loopback():
    data_port = _free_udp_port()
    config = cfg(unicast=False, multicast=True, data_port=data_port, natnet_version=(3, 1))
    async with NatNetEmulator(BODIES, truth, config) as emu:
        host, port = emu.command_address
        client = NatNetClient(host, command_port=port, multicast=True, data_port=data_port, local_address="127.0.0.1")
        try:
            await client.start()
        except OSError as exc:
            pytest.skip(f"multicast unavailable here: {exc}")
        try:
            info = await client.connect(timeout_s=5)
            assert info.is_multicast and info.data_port == data_port
            assert emu.clients == ((host, client._cmd.get_extra_info("sockname")[1]),)
            try:
                await client.wait_frames(5, timeout_s=5)
            except TimeoutError:
                pytest.skip("no multicast route on loopback here")
            assert client.latest(11).pose.tracking_valid
            assert client.stats.parse_errors == 0
        finally:
            await client.close()


async def test_broken_pose_source_does_not_kill_the_stream():
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] <= 5:
            raise RuntimeError("plant not ready")
        return TRUTH

    async with NatNetEmulator(BODIES, flaky, cfg()) as emu:
        client = await connected(emu)
        try:
            f = await client.wait_frames(3, timeout_s=5)
            assert f.frame_number >= 5
            assert emu.source_errors == 5
        finally:
            await client.close()


async def test_raw_requests_frame_of_data_and_bitstream():
    import socket

    loop = asyncio.get_running_loop()
    async with NatNetEmulator(BODIES, truth, cfg(natnet_version=(3, 1))) as emu:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.bind(("127.0.0.1", 0))
        try:

            async def ask(packet):
                sock.sendto(packet, emu.command_address)
                async with asyncio.timeout(5):
                    data, _ = await loop.sock_recvfrom(sock, 65535)
                return natnet.split_packet(data)

            # Not connected: no stream, so the only datagrams are the answers.
            mid, payload = await ask(natnet.encode_request(natnet.NAT_REQUEST, "Bitstream"))
            assert mid == natnet.NAT_RESPONSE and bytes(payload) == b"Bitstream,3.1\0"
            mid, _ = await ask(natnet.encode_request(natnet.NAT_REQUEST, "StartRecording"))
            assert mid == natnet.NAT_UNRECOGNIZED_REQUEST
            async with asyncio.timeout(5):
                while emu.frames_sent == 0:
                    await asyncio.sleep(0.01)
            mid, payload = await ask(natnet.encode_request(natnet.NAT_REQUEST_FRAMEOFDATA))
            assert mid == natnet.NAT_FRAMEOFDATA
            frame = natnet.parse_frame_of_data(payload, (3, 1))
            assert [rb.id for rb in frame.rigid_bodies] == [3, 11, 12]
            mid, payload = await ask(natnet.encode_request(natnet.NAT_REQUEST_MODELDEF))
            assert natnet.parse_model_definitions(payload, (3, 1)).id_of("cf2") == 12
            assert emu.clients == ()
        finally:
            sock.close()


def test_zero_quaternion_marked_tracking_valid_is_kept_as_untracked():
    """issue 12: a tracking-valid body with quaternion (0, 0, 0, 0) raised ValueError in
    MocapBridge._forward and ended vision forwarding for the rest of the flight."""
    from swarmctl.mocap.emulator import encode_frame
    from swarmctl.mocap.natnet import RigidBodyPose

    client = NatNetClient("127.0.0.1", natnet_version=(4, 1))
    client._on_datagram(encode_frame(1, [RigidBodyPose(5, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))]))
    for n, q in enumerate([(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 7.0)], start=2):
        client._on_datagram(encode_frame(n, [RigidBodyPose(5, (0.0, 1.0, 0.0), q)]))
    assert client.stats.invalid_poses == 3 and client.stats.frames_received == 4
    assert client.latest_valid(5).frame_number == 1  # the last usable pose; the watchdog sees it age
    assert client.latest(5).frame_number == 4


async def test_forged_server_info_from_a_foreign_source_is_ignored():
    """issue 12: a NAT_SERVERINFO from any UDP source switched the stream version and every later
    frame was dropped. Now only the server's address and command port may answer."""
    import socket

    from swarmctl.mocap.emulator import encode_server_info

    async with NatNetEmulator(BODIES, truth, cfg(natnet_version=(4, 1))) as emu:
        client = await connected(emu)
        try:
            await client.wait_frames(5, timeout_s=10)
            target = client._cmd.get_extra_info("sockname")
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:  # same host, another port
                rogue.sendto(encode_server_info(natnet_version=(2, 9, 0, 0)), ("127.0.0.1", target[1]))
            await client.wait_frames(30, timeout_s=10)
            assert client.stats.foreign_packets >= 1 and client.version == (4, 1)
            assert client.stats.parse_errors == 0
        finally:
            await client.close()


@pytest.mark.parametrize(("next_index", "elapsed_s", "expected"), [
    (5, 5 / 120 + 0.025, 5),       # exactly max_late_s late: still the frame in order
    (5, 5 / 120 + 0.0251, 8),      # later: frames 5..7 dropped, 8 is the latest due (8/120 <= t < 9/120)
    (5, 0.0, 5),                   # early (the loop woke before its time): never backwards
    (0, 10.0, 1200),               # a 10-s suspension: on at the frame of now
])
def test_frame_to_send_drops_the_frames_the_stream_is_too_late_for(next_index, elapsed_s, expected):
    from swarmctl.mocap.emulator import frame_to_send

    assert frame_to_send(next_index, elapsed_s, 1 / 120, 0.025) == expected


async def test_a_stalled_pose_source_drops_frames_and_keeps_every_stamp_on_its_number():
    """A pose source that blocks the loop for 0.15 s once (an overloaded machine): the frames the
    stream is then more than ``max_late_s`` late for are dropped, not built late with a pose taken
    long after their timestamps (a finite-difference v_z would see the lag as motion: before the
    drop, three mocap flights at once on 2 cores climbed at 3-5 m/s into the |v_z| failsafe)."""
    import time

    stall = {"armed": False}

    def stalling_truth():
        if stall.pop("armed", False):  # once, when the test arms it
            time.sleep(0.15)
        return TRUTH

    seen = []
    async with NatNetEmulator(BODIES, stalling_truth, cfg()) as emu:
        host, port = emu.command_address
        client = NatNetClient(host, command_port=port, keepalive_interval_s=0.2,
                              on_frame=lambda frame, _: seen.append((frame.frame_number, frame.timestamp_s)))
        await client.start()
        try:
            await client.connect(timeout_s=5)
            await client.wait_frames(5, timeout_s=10)
            stall["armed"] = True
            await client.wait_frames(40, timeout_s=10)
        finally:
            await client.close()
    assert emu.frames_dropped >= 0.15 * RATE_HZ - 0.025 * RATE_HZ - 2  # ~25 frames due in the stall
    numbers = [n for n, _ in seen]
    assert max(b - a for a, b in itertools.pairwise(numbers)) >= 2  # the gap reaches the client
    assert all(t == pytest.approx(n / RATE_HZ, abs=1e-9) for n, t in seen)
