"""swarmctl.mocap integration: config section, pure pieces of the bridge, and the bridge over real UDP.

The integration tests use the real pieces: the NatNet emulator and client over UDP, real MAVSDK
forwarding VISION_POSITION_ESTIMATE into a real MockVehicle, whose estimator must switch to mocap
as its position source. Waits poll state; the wall-clock deadline only turns a hang into a failure.
"""

from __future__ import annotations

import asyncio
import math
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from mock_px4_support import free_udp_port, wait_until
from swarm_configs import swarm_config
from swarmctl.agent import Agent
from swarmctl.config import SHIPPED_CONFIGS, ConfigError, MocapConfig, load_swarm
from swarmctl.link.drone_link import DroneLink
from swarmctl.mocap import frames
from swarmctl.mocap.bridge import DroneMocap, MocapBridge, MocapUnavailable
from swarmctl.mocap.client import NatNetClient
from swarmctl.mocap.dropout import DropoutMonitor
from swarmctl.mocap.emulator import Dropout, EmulatedBody, EmulatorConfig, NatNetEmulator
from swarmctl.mocap.forward import COVARIANCE_DIAGONAL, ForwardSchedule, pose_covariance, vision_position_estimate
from swarmctl.mocap.sim_truth import PlantTruth, SimClockOffset, emulator_config
from swarmctl.mocap.vertical import VerticalVelocityEstimator
from swarmctl.security.join import prepare
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions

# --------------------------------------------------------------------------- config section

BASE = yaml.safe_load((SHIPPED_CONFIGS / "three_chain_mocap.yaml").read_text())
BASE["control"]["leader"]["gains"] = {"kp": 1.0, "ki": 2.0, "kd": 0.01, "tau_f_s": 0.022}


def problems_of(tmp_path: Path, edit) -> str:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    edit(data)
    p = tmp_path / "swarm.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_swarm(p)
    text = str(info.value)
    assert all(line.startswith(str(p)) for line in text.splitlines()), text
    return text


def test_shipped_mocap_config_loads():
    cfg = load_swarm("three_chain_mocap.yaml")
    m = cfg.mocap
    assert m.source == "natnet" and m.use_for_control and m.command_port == 1510
    assert m.dropout_warn_s < m.dropout_land_s
    assert [d.rigid_body for d in cfg.drones] == ["leader", "f1", "f2"]
    assert load_swarm("three_chain.yaml").mocap.source == "none"  # off unless asked


def test_mocap_bad_source(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(source="vicon"))
    assert "mocap.source: expected one of 'none', 'natnet', got 'vicon'" in text


def test_mocap_port_out_of_range(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(command_port=70000))
    assert "mocap.command_port: expected a number <= 65535, got 70000" in text


def test_mocap_unknown_key(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(dropout_land=1.0))
    assert "mocap.dropout_land: unknown key (did you mean 'dropout_land_s'?)" in text


def test_mocap_warn_not_below_land(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(dropout_warn_s=1.5, dropout_land_s=1.0))
    assert "mocap.dropout_warn_s: expected less than mocap.dropout_land_s (1 s), got 1.5 s" in text


def test_mocap_bad_multicast_group(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(multicast_group="192.168.1.10"))
    assert "mocap.multicast_group: expected an IPv4 multicast address" in text


def test_mocap_empty_server(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"].update(server=" "))
    assert "mocap.server: expected the address of the Motive host" in text


def test_mocap_duplicate_rigid_body(tmp_path):
    def edit(d):
        d["drones"][2]["mocap_body"] = "f1"
    text = problems_of(tmp_path, edit)
    assert "drones[2].mocap_body: duplicate rigid body 'f1' (also drones[1])" in text


def test_mocap_malformed_dropout(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"]["emulator"].update(dropouts=["f2:5"]))
    assert "mocap.emulator.dropouts[0]: expected 'BODY:START_S:END_S'" in text


def test_mocap_dropout_of_unknown_body(tmp_path):
    text = problems_of(tmp_path, lambda d: d["mocap"]["emulator"].update(dropouts=["f9:1:2"]))
    assert "mocap.emulator.dropouts[0]: no drone has rigid body 'f9' (rigid bodies: leader, f1, f2)" in text


def test_dropout_text_form():
    assert Dropout.parse("f2:1.5:3") == Dropout(1.5, 3.0, "f2", "untracked")
    assert Dropout.parse("*:0:inf") == Dropout(0.0, math.inf, None, "untracked")
    assert Dropout.parse("f2:1:2:missing").mode == "missing"
    for bad in ("f2", "f2:3:1", ":1:2", "f2:a:2", "f2:1:2:gone", "f2:-1:2", 5):
        with pytest.raises(ValueError):
            Dropout.parse(bad)


def test_emulator_config_from_swarm():
    cfg = load_swarm("three_chain_mocap.yaml")
    ec = emulator_config(cfg, [Dropout(1.0, 2.0, "f1")], noise_std_m=0.001, command_port=0)
    assert ec.command_port == 0 and ec.position_noise_std_m == 0.001 and ec.rate_hz == cfg.mocap.emulator.rate_hz
    assert ec.frame == frames.MocapFrameConfig("y", 0.0) and ec.dropouts == (Dropout(1.0, 2.0, "f1"),)


# --------------------------------------------------------------------------- pure pieces

def test_vz_of_a_constant_climb_is_exact_and_restarts_after_a_gap():
    est = VerticalVelocityEstimator(cutoff_hz=10.0, max_gap_s=0.1)
    assert math.isnan(est.update(0.0, -1.0, 0.0).vz_mps)  # one sample: no velocity yet
    for k in range(1, 60):
        s = est.update(k / 120, -1.0 - 0.3 * k / 120, k / 120)
    assert s.vz_mps == pytest.approx(-0.3, abs=1e-9) and s.samples == 60
    assert est.update(59 / 120, -5.0, 1.0) is s  # a repeated stamp changes nothing
    after_gap = est.update(1.0, -1.3, 1.0)  # 0.5 s later: a dropout
    assert math.isnan(after_gap.vz_mps) and est.restarts == 1
    assert est.update(1.0 + 1 / 120, -1.3 + 0.1 / 120, 1.0).vz_mps == pytest.approx(0.1)  # raw difference


def test_vz_filter_follows_a_step_and_smooths_noise():
    est = VerticalVelocityEstimator(cutoff_hz=10.0, max_gap_s=0.1)
    tau = 1 / (2 * math.pi * 10.0)
    z, dt = 0.0, 1 / 120
    est.update(0.0, z, 0.0)
    est.update(dt, z, dt)
    for k in range(2, 2 + round(tau / dt)):  # velocity steps to 1 m/s: one time constant later ~63 %
        z += dt
        s = est.update(k * dt, z, k * dt)
    assert 0.5 < s.vz_mps < 0.75
    rng = random.Random(3)
    noisy = VerticalVelocityEstimator(cutoff_hz=10.0)
    raw, filt, prev = [], [], None
    for k in range(2000):
        zk = rng.gauss(0.0, 0.0005)
        out = noisy.update(k * dt, zk, k * dt)
        if prev is not None:
            raw.append((zk - prev) / dt)
            filt.append(out.vz_mps)
        prev = zk
    assert np.std(filt) < 0.6 * np.std(raw)


def test_dropout_monitor_warns_once_then_lands_then_recovers():
    m = DropoutMonitor(warn_s=0.2, land_s=1.0)
    assert m.update(0.01) == () and m.state == "ok"
    (w,) = m.update(0.25)
    assert (w.kind, w.dropouts) == ("warning", 1)
    assert m.update(0.5) == () and m.update(0.9) == ()  # no repeated warning
    (lost,) = m.update(1.05)
    assert lost.kind == "lost" and m.state == "lost"
    assert m.update(3.0) == ()
    (rec,) = m.update(0.01)
    assert rec.kind == "recovered" and m.state == "ok"
    assert m.update(0.3)[0].dropouts == 2  # a second dropout is counted again
    m.update(0.0)
    assert [e.kind for e in m.update(math.inf)] == ["warning", "lost"]  # a jump still warns first
    assert m.dropouts == 3
    with pytest.raises(ValueError):
        DropoutMonitor(1.0, 0.5)


def test_forward_schedule_decimates_120_to_50_hz():
    s = ForwardSchedule(50.0)
    sent = [k for k in range(1200) if s.due(k / 120)]  # 10 s of frames
    assert len(sent) == 500
    assert max(np.diff(sent)) == 3 and min(np.diff(sent)) == 2
    assert s.due(100.0) and not s.due(100.0)  # after a gap: restarts at once, never twice
    slow = ForwardSchedule(50.0)
    assert sum(slow.due(k / 30) for k in range(300)) == 300  # a slower stream is forwarded whole


def test_covariance_and_message():
    cov = pose_covariance(0.01, 0.1)
    assert len(cov) == 21
    assert [cov[i] for i in COVARIANCE_DIAGONAL] == pytest.approx([1e-4] * 3 + [1e-2] * 3)
    assert sum(cov) == pytest.approx(3e-4 + 3e-2)
    msg = vision_position_estimate((1.0, 2.0, -3.0), (0.1, 0.2, 0.3), 1_234_567, cov, 257)
    assert (msg.position_body.x_m, msg.position_body.y_m, msg.position_body.z_m) == (1.0, 2.0, -3.0)
    assert msg.angle_body.yaw_rad == 0.3 and msg.time_usec == 1_234_567 and msg.reset_counter == 1
    assert len(msg.pose_covariance.covariance_matrix) == 21


def test_sim_clock_offset_tracks_the_burst_floor_and_a_slip():
    off = SimClockOffset(block_s=0.25)
    est = math.inf
    for k in range(240):  # wall at 120 Hz, sim advanced in 10 ms bursts, 2 s behind
        wall = k / 120
        sim = math.floor(wall / 0.01) * 0.01 - 2.0
        est = off.update(wall, sim)
    assert est == pytest.approx(2.0, abs=0.002)
    for k in range(240, 480):  # the vehicle slipped by 0.3 s
        wall = k / 120
        est = off.update(wall, math.floor(wall / 0.01) * 0.01 - 2.3)
    assert est == pytest.approx(2.3, abs=0.002)


class _Plant:
    def __init__(self) -> None:
        self.time_s = 10.0
        self.position_ned_m = np.array([1.0, 2.0, -1.5])
        self.velocity_ned_mps = np.array([0.0, 0.0, -0.4])
        self.attitude_rad = np.array([0.0, 0.0, math.radians(90)])


def test_plant_truth_extrapolates_to_the_exposure_time():
    plant = _Plant()
    truth = PlantTruth({"cf": plant}, clock=lambda: 0.0)
    truth()  # learns the offset of the plant's clock
    offset = truth._offsets["cf"].update(0.0, 10.0)
    truth.clock = lambda: offset + 10.02  # exposure 20 ms after the plant's last step
    pos, q = truth()["cf"]
    assert pos == pytest.approx((1.0, 2.0, -1.5 - 0.4 * 0.02))
    assert frames.quaternion_to_euler(q)[2] == pytest.approx(math.radians(90))


# --------------------------------------------------------------------------- over real UDP

async def _emulator(source, bodies=("cf1",), **kw) -> NatNetEmulator:
    cfg = EmulatorConfig(command_port=0, rate_hz=kw.pop("rate_hz", 120.0),
                         frame=frames.MocapFrameConfig(kw.pop("up_axis", "y"), math.radians(kw.pop("yaw_deg", 0.0))),
                         **kw)
    emu = NatNetEmulator([EmulatedBody(b, i + 1) for i, b in enumerate(bodies)], source, cfg)
    await emu.start()
    return emu


def mocap_config(port: int, **kw) -> MocapConfig:
    return MocapConfig(source="natnet", server="127.0.0.1", command_port=port, **kw)


async def test_bridge_forwards_into_the_mock_vehicle_which_switches_to_mocap():
    """Real emulator -> real NatNet client -> real MAVSDK -> real MockVehicle; Z-up room, rotated 30 deg."""
    tracked = {"on": True}
    pose_ned = ((1.0, 2.0, -0.5), frames.euler_to_quaternion(0.0, 0.0, math.radians(40)))
    emu = await _emulator(lambda: {"cf1": pose_ned} if tracked["on"] else {}, up_axis="z", yaw_deg=30.0)
    port = free_udp_port()
    vehicle = MockVehicle(VehicleOptions(system_id=7, client_port=port, name="cf1"))
    await vehicle.start()
    link = DroneLink("cf1", f"udpin://0.0.0.0:{port}", 7)
    cfg = mocap_config(emu.command_address[1], up_axis="z", yaw_offset_deg=30.0, dropout_warn_s=0.2,
                       dropout_land_s=0.6)
    mocap = DroneMocap(cfg, "cf1", "cf1")
    try:
        await link.connect(20.0)
        first = await mocap.start(link, 10.0)
        assert first.z_m == pytest.approx(-0.5, abs=1e-5)
        await wait_until(lambda: vehicle.estimator.mocap_samples >= 20, "vision samples reach the vehicle")
        est = vehicle.last_estimate
        assert vehicle.estimator.mocap_active and est.source == "mocap"
        assert est.position_ned_m == pytest.approx((1.0, 2.0, -0.5), abs=1e-4)  # NED through Motive Z-up + yaw
        await wait_until(lambda: abs(link.state.east_m - 2.0) < 1e-3, "LOCAL_POSITION_NED follows mocap")
        assert link.state.north_m == pytest.approx(1.0, abs=1e-3) and link.state.z_m == pytest.approx(-0.5, abs=1e-3)
        stats = mocap.bridge.stats("cf1")
        received = mocap.bridge.client.stats.frames_received
        assert stats.errors == 0 and 0 < stats.forwarded <= received
        # + 1: a send is counted once its await returns, which can be after the vehicle took it
        assert vehicle.estimator.mocap_samples <= stats.forwarded + 1
        assert mocap.check(asyncio.get_running_loop().time()) == ()

        tracked["on"] = False  # the body goes untracked: nothing more is forwarded
        events = []

        async def watchdog_lost() -> bool:
            events.extend(e.kind for e in mocap.check(asyncio.get_running_loop().time()))
            return "lost" in events

        await wait_until(watchdog_lost, "watchdog declares the body lost")
        assert events == ["warning", "lost"]
        await wait_until(lambda: not vehicle.estimator.mocap_active, "the vehicle falls back to its own estimate")
        assert mocap.control_sample(asyncio.get_running_loop().time()) is None  # stale: never used for control

        tracked["on"] = True
        await wait_until(lambda: vehicle.estimator.mocap_active, "fusion restarts with the stream")
        assert mocap.check(asyncio.get_running_loop().time())[0].kind == "recovered"
        assert mocap.bridge.stats("cf1").resets == 1  # the reset counter PX4 sees went up once
    finally:
        await mocap.close()
        await link.close()
        await vehicle.stop()
        await emu.stop()


async def test_bridge_vz_from_a_climbing_body_over_udp():
    t0 = {}

    def climbing():
        t = emu.frame_time_s - t0.setdefault("t", emu.frame_time_s)
        return {"cf1": ((0.0, 0.0, -1.0 - 0.25 * t), (1.0, 0.0, 0.0, 0.0)),
                "cf2": ((0.0, 1.0, -2.0), (1.0, 0.0, 0.0, 0.0))}

    emu = await _emulator(climbing, bodies=("cf1", "cf2"))
    bridge = MocapBridge(mocap_config(emu.command_address[1]), {"a": "cf1", "b": "cf2"})
    try:
        await bridge.start(5.0)
        await bridge.wait_first_pose("a", 5.0)
        n0 = bridge.vertical("a").samples
        await wait_until(lambda: bridge.vertical("a").samples > n0 + 60, "half a second of frames")
        assert bridge.vertical("a").vz_mps == pytest.approx(-0.25, abs=1e-3)
        assert bridge.vertical("b").vz_mps == pytest.approx(0.0, abs=1e-3)
        assert bridge.vertical("b").z_m == pytest.approx(-2.0, abs=1e-5)
        assert bridge.age_s("a") < 1.0
    finally:
        await bridge.close()
        await emu.stop()


async def test_bridge_errors_name_the_rigid_body_and_the_server():
    port = free_udp_port()
    bridge = MocapBridge(mocap_config(port), {"d": "cf1"})
    with pytest.raises(MocapUnavailable, match=rf"rigid body 'cf1': NatNet server 127.0.0.1:{port}: no answer"):
        await bridge.start(0.5)
    emu = await _emulator(lambda: {}, bodies=("cf1", "cf2"))
    try:
        port = emu.command_address[1]
        wrong = MocapBridge(mocap_config(port), {"d": "cf9"})
        with pytest.raises(MocapUnavailable, match=r"'cf9' not streamed by NatNet server .*there: cf1, cf2"):
            await wrong.start(2.0)
        untracked = MocapBridge(mocap_config(port), {"d": "cf1"})
        await untracked.start(2.0)
        try:
            with pytest.raises(MocapUnavailable, match=r"no valid pose of rigid body 'cf1' .*never tracked"):
                await untracked.wait_first_pose("d", 0.5)
        finally:
            await untracked.close()
    finally:
        await emu.stop()


async def test_agent_preflight_fails_clearly_without_a_mocap_server(tmp_path, amqtt_broker):
    nat_port = free_udp_port()

    def edit(data):
        data["mocap"]["command_port"] = nat_port
        data["failsafe"]["connect_timeout_s"] = 2.0

    cfg = load_swarm(swarm_config(tmp_path, "three_chain_mocap.yaml", edit=edit))
    prepare(cfg)  # the swarm's keys, as `fly` makes them
    d = cfg.drone("f2")
    vehicle = MockVehicle(VehicleOptions(system_id=d.system_id, client_port=d.udp_port, name="f2"))
    await vehicle.start()
    try:
        result = await asyncio.wait_for(Agent(cfg, "f2", amqtt_broker.url, tmp_path / "run").run(), 60)
    finally:
        await vehicle.stop()
    assert result.mode == "failed" and not vehicle.logic.armed
    assert f"rigid body 'f2': NatNet server 127.0.0.1:{nat_port}: no answer" in result.reason


def test_mocap_emulate_static_over_a_graph(tmp_path):
    """``swarmctl mocap-emulate --graph FILE --static``: the config's rigid bodies hover at fixed points."""
    port = free_udp_port()
    cfg = swarm_config(tmp_path, "three_chain_mocap.yaml", edit=lambda d: d["mocap"].update(command_port=port))
    proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "mocap-emulate", "--graph", str(cfg), "--static",
                             "--altitude-m", "2", "--noise-position-m", "0", "--dropout", "f1:0:1000"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert f"127.0.0.1:{port}" in proc.stdout.readline()

        async def look():
            async with NatNetClient("127.0.0.1", command_port=port) as client:
                await client.connect(5.0)
                defs = await client.request_model_definitions(5.0)
                await client.wait_frames(3)
                return defs.name_to_id, client.latest_valid("leader"), client.latest("f1")

        names, leader, f1 = asyncio.run(look())
        assert names == {"leader": 1, "f1": 2, "f2": 3}
        ned = frames.position_motive_to_ned(np.array(leader.pose.position_m), frames.MocapFrameConfig())
        assert ned == pytest.approx([0.0, 0.0, -2.0], abs=1e-6)
        assert not f1.pose.tracking_valid  # the --dropout
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(10)


async def test_bridge_over_multicast_on_loopback():
    data_port = free_udp_port()
    emu = await _emulator(lambda: {"cf1": ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))}, unicast=False, multicast=True,
                          data_port=data_port)
    cfg = mocap_config(emu.command_address[1], multicast=True, data_port=data_port, local_address="127.0.0.1")
    bridge = MocapBridge(cfg, {"d": "cf1"})
    try:
        try:
            await bridge.start(2.0)
        except MocapUnavailable as exc:
            pytest.skip(f"multicast unavailable here: {exc}")
        try:
            first = await bridge.wait_first_pose("d", 2.0)
        except MocapUnavailable:
            pytest.skip("no multicast route on loopback here")
        assert first.z_m == pytest.approx(-1.0, abs=1e-6)
        assert bridge.client.multicast and bridge.client.server_info.is_multicast
    finally:
        await bridge.close()
        await emu.stop()
