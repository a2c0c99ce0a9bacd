"""SIH ground truth from HIL_STATE_QUATERNION: conversion, smoothing, the link on real UDP (no PX4 needed)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarmctl.sitl.truth import (
    EARTH_RADIUS_M,
    GeoOrigin,
    SitlTruthLink,
    TruthPoseSource,
    TruthSmoother,
    geo_origin,
    truth_from_hil_state,
)

LAT0, LON0, ALT0_MM = 473977432, 85455942, 489399  # PX4's default SIH home (1e-7 deg, mm)


def hil(lat=LAT0, lon=LON0, alt=ALT0_MM, vx=0, vy=0, vz=0, q=(1.0, 0.0, 0.0, 0.0)):
    return mavlink.MAVLink_hil_state_quaternion_message(0, list(q), 0, 0, 0, lat, lon, alt, vx, vy, vz, 0, 0, 0, 0, 0)


def test_hil_state_becomes_local_ned_metres():
    origin = geo_origin(hil())
    # 1e-5 deg north = 1.112 m; 1e-5 deg east = 1.112 m * cos(47.4 deg); 1500 mm up
    s = truth_from_hil_state(hil(lat=LAT0 + 100, lon=LON0 + 100, alt=ALT0_MM + 1500, vx=10, vy=-20, vz=-30),
                             origin, 5.0)
    north = math.radians(1e-5) * EARTH_RADIUS_M
    assert s.position_ned_m[0] == pytest.approx(north, rel=1e-9)
    assert s.position_ned_m[1] == pytest.approx(north * math.cos(math.radians(47.3977432)), rel=1e-6)
    assert s.position_ned_m[2] == pytest.approx(-1.5)  # NED: 1.5 m up is down = -1.5
    assert s.velocity_ned_mps == pytest.approx((0.10, -0.20, -0.30))  # cm/s -> m/s, NED
    assert s.received_s == 5.0


def test_quaternion_is_normalized_with_w_positive_and_a_degenerate_one_is_refused():
    s = truth_from_hil_state(hil(q=(-2.0, 0.0, 0.0, 0.0)), GeoOrigin(47.3977432, 8.5455942, 489.399), 0.0)
    assert s.quaternion_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert truth_from_hil_state(hil(q=(0.0, 0.0, 0.0, 0.0)), geo_origin(hil()), 0.0) is None
    assert truth_from_hil_state(hil(q=(math.nan, 0.0, 0.0, 0.0)), geo_origin(hil()), 0.0) is None


def test_smoother_removes_the_altitude_quantization_and_keeps_no_bias():
    """A climb at 0.25 m/s sampled at 100 Hz with altitude in whole millimetres and velocity in whole cm/s:
    the raw finite difference jumps by 0.1 m/s; the smoothed one is within 5 mm/s of the truth."""
    sm = TruthSmoother()
    dt, v_true = 0.01, -0.25
    raw, smooth = [], []
    prev_q = prev_s = None
    for k in range(400):
        z = v_true * k * dt
        zq = round(z * 1000) / 1000  # mm resolution
        vq = round(v_true * 100) / 100  # cm/s resolution
        p = sm.update(k * dt, (0.0, 0.0, zq), (0.0, 0.0, vq))
        if prev_q is not None and k > 100:
            raw.append((zq - prev_q) / dt)
            smooth.append((p[2] - prev_s) / dt)
        prev_q, prev_s = zq, p[2]
    assert max(abs(v - v_true) for v in raw) >= 0.049
    assert max(abs(v - v_true) for v in smooth) < 0.01  # a (dt/tau) x 0.5 mm / dt = 5 mm/s
    assert abs(prev_s - v_true * 399 * dt) < 0.002  # follows the position, no drift


async def test_link_requests_the_stream_parses_it_and_ignores_other_systems():
    """A fake PX4 display link on real UDP: it must see SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION
    (on) and HIL_ACTUATOR_CONTROLS (off), and the link keeps only its own system's truth."""
    link = SitlTruthLink(instance=7, rate_hz=100.0, origin=geo_origin(hil()))
    loop = asyncio.get_running_loop()
    got: list = []

    class FakePx4(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            got.extend(mavlink.MAVLink(None).parse_buffer(data) or [])

    px4_tx, _ = await loop.create_datagram_endpoint(FakePx4, local_addr=("127.0.0.1", link.px4_port))
    mine = mavlink.MAVLink(None, srcSystem=8, srcComponent=1)
    other = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    try:
        await link.start()
        px4_tx.sendto(hil(alt=ALT0_MM + 2000).pack(other), ("127.0.0.1", link.local_port))  # another vehicle
        px4_tx.sendto(hil().pack(mine), ("127.0.0.1", link.local_port))
        px4_tx.sendto(b"\xfd\x09garbage", ("127.0.0.1", link.local_port))
        px4_tx.sendto(hil(alt=ALT0_MM + 1000).pack(mine), ("127.0.0.1", link.local_port))
        await link.wait_first(2.0)
        async with asyncio.timeout(2.0):
            while link.samples < 2 or len(got) < 2:
                await asyncio.sleep(0.01)
    finally:
        await link.close()
        px4_tx.close()
    assert link.samples == 2  # its own two, not the other vehicle's
    assert link.latest.position_ned_m[2] < 0.0  # 1 m up: the smoothed position moves towards it
    intervals = {int(m.param1): m.param2 for m in got if m.get_type() == "COMMAND_LONG"}
    assert intervals[mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION] == pytest.approx(1e4)
    assert intervals[mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS] == -1
    assert all(m.target_system == 8 for m in got if m.get_type() == "COMMAND_LONG")


def test_origin_is_where_the_vehicle_first_rests_and_nothing_is_served_before():
    """SIH may start a vehicle 0.4 m above its ground plane and drop it: the origin must be the ground."""
    now = [0.0]
    link = SitlTruthLink(instance=0, clock=lambda: now[0])
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def feed(alt_mm, vz_cms):
        link._on_datagram(hil(alt=alt_mm, vz=vz_cms).pack(mav), ("127.0.0.1", 19450))
        now[0] += 0.01

    for _ in range(50):  # 0.5 s at rest 0.4 m up: not long enough
        feed(ALT0_MM + 400, 0)
    for k in range(40):  # falls to the ground
        feed(ALT0_MM + 400 - 10 * k, 100)
    for _ in range(99):  # still on the ground for 0.99 s: not yet
        feed(ALT0_MM, 0)
    assert link.latest is None and link.origin is None
    for _ in range(3):
        feed(ALT0_MM, 0)
    assert link.origin.alt_m == pytest.approx(ALT0_MM / 1000)
    assert link.latest.position_ned_m[2] == pytest.approx(0.0)


def test_pose_source_interpolates_at_the_frame_time_minus_the_latency():
    link = SitlTruthLink(instance=0)
    origin = geo_origin(hil())
    for k in range(5):  # 1 m/s down, a sample every 10 ms
        s = truth_from_hil_state(hil(alt=ALT0_MM - 10 * k, vz=100), origin, 1.0 + 0.01 * k)
        link._history.append(s)
    source = TruthPoseSource({"d": link}, clock=lambda: 1.03, latency_s=0.005)
    pos, q = source()["d"]
    assert pos[2] == pytest.approx(0.025, abs=1e-9)  # the truth at 1.025 s
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0])
    ahead = TruthPoseSource({"d": link}, clock=lambda: 1.10)()["d"][0][2]
    assert ahead == pytest.approx(0.04 + 0.05)  # extrapolated from the newest by at most 50 ms
    assert TruthPoseSource({"d": SitlTruthLink(instance=1)})() == {}  # no truth yet: untracked
