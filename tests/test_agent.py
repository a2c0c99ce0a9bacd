"""swarmctl.agent in-process against real mock PX4s (real MAVSDK over UDP) and a real mosquitto.

The failure injected here is the in-neighbour going silent on the bus while it keeps flying:
the follower must hold (its altitude), say so (event log and retained bus status), resume its law when
fresh data returns, and land normally at the end.
"""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from agent_support import start_agents
from swarm_configs import swarm_config
from swarmctl.agent import Agent
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_events, read_log
from swarmctl.security.join import member_bus, prepare
from swarmctl.security.store import GROUND
from swarmctl.sim.sim_cmd import vehicle_options
from swarmctl.sim.vehicle import MockVehicle

pytestmark = pytest.mark.slow


async def wait_for(pred, timeout_s: float, what: str, agents=()) -> None:
    try:
        async with asyncio.timeout(timeout_s):
            while not pred():
                for a in agents:
                    assert a.mode not in ("failed", "landed"), f"waiting for {what}: {a.drone.id} {a.mode}: {a.reason}"
                await asyncio.sleep(0.05)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for: {what}") from None


async def ticks_pass(agent: Agent, n: int, timeout_s: float = 30.0, invariant=None, what: str = "") -> None:
    """Wait for ``n`` more control ticks of ``agent`` (its own count, not the wall clock), checking
    ``invariant()`` at every poll."""
    target = agent.ticks + n
    async with asyncio.timeout(timeout_s):
        while agent.ticks < target:
            assert invariant is None or invariant(), f"{what} (tick {agent.ticks}: {agent.mode}, {agent.reason})"
            await asyncio.sleep(0.02)


async def sim_time_passes(vehicle: MockVehicle, dt_s: float, timeout_s: float = 30.0, invariant=None,
                          what: str = "") -> None:
    """Wait until the mock vehicle's simulated clock advanced by ``dt_s``, checking ``invariant()``."""
    target = vehicle.sim_time_s + dt_s
    async with asyncio.timeout(timeout_s):
        while vehicle.sim_time_s < target:
            assert invariant is None or invariant(), what
            await asyncio.sleep(0.02)


def mode_changes(run_dir, drone_id: str) -> list[tuple[str, str]]:
    """The drone's mode changes from its event log: ``(new mode, reason)`` in order."""
    return [(e["new"], e["reason"]) for e in read_events(run_dir / f"{drone_id}.events.jsonl") if e["event"] == "mode"]


@contextlib.asynccontextmanager
async def leader_and_follower(tmp_path, broker_url: str, edit):
    """leader_follower.yaml on free ports (edited), its mock vehicles started, one agent per drone.

    Yields ``(cfg, vehicles, leader, f1, run_dir)``; the vehicles stop on exit, whatever the test's
    outcome. Start the agents with :func:`agent_support.start_agents` on the same exit stack: they
    are ended (landed, killed, cancelled) before their vehicles stop.
    """
    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    prepare(cfg)  # the swarm's keys, as `fly` makes them
    async with contextlib.AsyncExitStack() as vehicles_up:
        vehicles = [MockVehicle(o) for o in vehicle_options(cfg)]
        for v in vehicles:
            await vehicles_up.enter_async_context(v)
        run_dir = tmp_path / "run"
        yield cfg, vehicles, Agent(cfg, "leader", broker_url, run_dir), Agent(cfg, "f1", broker_url, run_dir), run_dir


async def test_follower_holds_while_neighbour_is_silent_then_resumes(tmp_path, mosquitto_broker):
    def edit(data):
        data["profile"]["duration_s"] = 8.0  # 2 s of law, 0.5 s to go stale, 1 s of hold, resume: ~3.6 s
        data["failsafe"]["neighbour_stale_s"] = 0.5

    stack = contextlib.AsyncExitStack()
    cfg, _vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    ground = member_bus(cfg, mosquitto_broker.url, "ground", ["f1"], member=GROUND, role="ground")
    await ground.start()
    seen_status: list[str] = []

    async def watch():
        while True:
            s = ground.status_of("f1")
            if s is not None and (not seen_status or seen_status[-1] != s.mode):
                seen_status.append(s.mode)
            await asyncio.sleep(0.02)

    watcher = asyncio.create_task(watch())
    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        await ticks_pass(f1, 100, invariant=lambda: f1.mode == "profile", what="f1 flies its law for 2 s")
        publish = leader.bus.publish_state
        leader.bus.publish_state = lambda msg: None  # the leader keeps flying, its messages stop
        await wait_for(lambda: f1.mode == "hold", 10, "f1 holding")
        await ticks_pass(f1, 50, invariant=lambda: f1.mode == "hold", what="f1 keeps holding while silent")
        leader.bus.publish_state = publish
        await wait_for(lambda: f1.mode == "profile", 10, "f1 resumed")
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        watcher.cancel()
        await ground.close()
        await stack.aclose()

    assert all(r.landed and r.mode == "landed" for r in results), results
    modes = mode_changes(run_dir, "f1")
    names = [m for m, _ in modes]
    i_hold = names.index("hold")
    assert "in-neighbour leader stale" in modes[i_hold][1]
    assert names[i_hold + 1] == "profile" and "fresh again" in modes[i_hold + 1][1]
    assert names[-1] == "landed"
    assert "hold" in seen_status and seen_status.index("hold") < len(seen_status) - 1
    cols = read_log(run_dir / "f1.csv")
    hold_rows = [k for k, m in enumerate(cols["mode"]) if m == "hold"]
    assert len(hold_rows) >= 25  # >= 0.5 s at 50 Hz
    # while holding, the v_z reference is the altitude loop's back to where the hold began and the
    # drone stops: 0.5 s after the hold began its |v_z| stays under 0.1 m/s (measured 0.020-0.025,
    # from 0.16-0.18 m/s at the start; the old bumpless start drifted 0.19-0.25 m/s there and failed
    # this by the hold's phase in the wave)
    kz = cfg.control.leader.altitude_kp_1ps
    z0 = cols["z_m"][hold_rows[0]]
    bad = [(k, cols["vz_ref_mps"][k], kz * (z0 - cols["z_m"][k])) for k in hold_rows  # z_m logged to 0.1 mm
           if cols["vz_ref_mps"][k] != pytest.approx(kz * (z0 - cols["z_m"][k]), abs=kz * 1e-4)]
    assert not bad, bad
    t_hold_s = cols["t_s"][hold_rows[0]]
    settled = [abs(cols["vz_mps"][k]) for k in hold_rows if cols["t_s"][k] >= t_hold_s + 0.5]
    assert len(settled) >= 10 and max(settled) < 0.1, settled


async def test_pilot_takeover_releases_the_vehicle_and_is_not_fought(tmp_path, mosquitto_broker):
    """A ground station switches the leader to HOLD mid-profile (real MAVLink from a second client):
    the agent stops commanding, never sends its own land; its follower lands; the pilot lands it."""
    from pymavlink import mavutil

    def edit(data):
        data["profile"]["duration_s"] = 60.0

    stack = contextlib.AsyncExitStack()
    _cfg, vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicles[0].local_address[1]}", source_system=255,
                                     source_component=190)
    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        await ticks_pass(leader, 100, invariant=lambda: leader.mode == "profile", what="2 s of profile")
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)  # AUTO.LOITER
        await wait_for(lambda: leader.mode == "released", 10, "leader released")
        # MAVSDK's own HEARTBEAT (1 Hz), sent after the release, has arrived: so has every setpoint sent before it
        heartbeats = vehicles[0].counters.by_type["HEARTBEAT"]
        await wait_for(lambda: vehicles[0].counters.by_type["HEARTBEAT"] > heartbeats, 10, "a client heartbeat")
        setpoints = vehicles[0].counters.by_type["SET_ATTITUDE_TARGET"]
        # PX4 holds; the agent must not command anything, not even setpoints, for 2 s of the vehicle's time
        await sim_time_passes(vehicles[0], 2.0, invariant=lambda: (
            vehicles[0].logic.mode.name == "AUTO_LOITER"
            and vehicles[0].counters.by_type["SET_ATTITUDE_TARGET"] == setpoints), what="setpoints after release")
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)  # the pilot lands
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        gcs.close()
        await stack.aclose()
    assert all(r.landed for r in results), results
    lead = mode_changes(run_dir, "leader")
    names = [m for m, _ in lead]
    assert "released" in names and "land" not in names, lead  # it never commanded a landing
    assert "PX4 left offboard on its own (now HOLD, no OFFBOARD report for" in lead[names.index("released")][1]
    assert names[-1] == "landed" and "under PX4's control" in lead[-1][1]
    fol = mode_changes(run_dir, "f1")
    assert ("land", "in-neighbour leader is released") in fol


async def test_a_pilot_who_takes_over_during_the_landing_gets_the_vehicle(tmp_path, mosquitto_broker):
    """The operator lands the leader (Ctrl-C); while PX4 brings it down from 3 m a ground station
    switches it to HOLD (real MAVLink from a second client). The agent lets go (``released``, no
    second land command), the vehicle hovers where the pilot stopped it, and the pilot lands it.
    Before, the agent waited 60 s for a touchdown that did not come, then ended ``failed``."""
    from pymavlink import mavutil

    def edit(data):
        data["profile"]["duration_s"] = 60.0
        data["profile"]["start_altitude_m"] = 3.0  # a ~4-s descent at MPC_LAND_SPEED

    stack = contextlib.AsyncExitStack()
    _cfg, vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicles[0].local_address[1]}", source_system=255,
                                     source_component=190)
    land = mavutil.mavlink.MAV_CMD_NAV_LAND
    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        leader.request_stop()  # Ctrl-C: PX4 lands it
        await wait_for(lambda: leader.mode == "land" and leader.link.state.flight_mode == "LAND", 10,
                       "the leader's landing reported by PX4")
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)  # AUTO.LOITER
        await wait_for(lambda: leader.mode == "released", 10, "leader released")
        assert vehicles[0].counters.commands[land] == 1  # the agent's own
        stopped_at_m = -vehicles[0].last_estimate.position_ned_m[2]
        assert stopped_at_m > 0.5, stopped_at_m  # caught on the way down
        await sim_time_passes(vehicles[0], 2.0, invariant=lambda: (
            vehicles[0].logic.mode.name == "AUTO_LOITER" and vehicles[0].counters.commands[land] == 1),
            what="the agent leaves the vehicle to the pilot")
        assert abs(-vehicles[0].last_estimate.position_ned_m[2] - stopped_at_m) < 0.5  # PX4 holds it there
        gcs.mav.command_long_send(1, 1, land, 0, 0, 0, 0, 0, 0, 0, 0)  # the pilot lands
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        gcs.close()
        await stack.aclose()
    assert all(r.landed for r in results), results
    lead = mode_changes(run_dir, "leader")
    names = [m for m, _ in lead]
    assert names[-3:] == ["land", "released", "landed"], lead
    assert lead[-2][1].startswith("PX4 left its landing (now HOLD, no LAND report for "), lead
    assert "under PX4's control" in lead[-1][1]


async def test_a_refused_land_stops_the_setpoints_and_px4s_failsafe_then_the_retry_lands_it(
        tmp_path, mosquitto_broker):
    """PX4 refuses AUTO.LAND without a valid local position (its mode requirements: indoors after a
    mocap loss). Before, the agent logged the error and went on as if landing, while MAVSDK re-sent
    the last setpoint at 20 Hz: PX4 stayed in OFFBOARD, flying it, for as long as the agent ran.
    Now the setpoints stop at the refusal, PX4's offboard-loss failsafe takes the vehicle (HOLD, no
    RC), and the agent asks again every LAND_RETRY_S until PX4 accepts and lands it."""
    from pymavlink import mavutil

    from swarmctl.sim.px4_modes import FlightMode, Outcome

    def edit(data):
        data["profile"]["duration_s"] = 60.0
        data["drones"][0].setdefault("sim", {})["offboard_loss_action"] = "hold"  # PX4 without RC

    stack = contextlib.AsyncExitStack()
    _cfg, vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    logic = vehicles[0].logic
    accept_mode = logic.set_mode
    refused = []

    def refuse_land_until_held_once(t_s, mode):  # refuses in OFFBOARD, and once more in HOLD
        if mode is FlightMode.AUTO_LAND and (
                logic.mode is FlightMode.OFFBOARD or FlightMode.AUTO_LOITER not in refused):
            refused.append(logic.mode)
            return Outcome(mavutil.mavlink.MAV_RESULT_DENIED)
        return accept_mode(t_s, mode)

    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        logic.set_mode = refuse_land_until_held_once
        leader.request_stop()  # Ctrl-C: the agent asks PX4 to land
        await wait_for(lambda: leader.mode == "released", 10, "leader released at the refusal")
        setpoints = vehicles[0].counters.by_type["SET_ATTITUDE_TARGET"]
        await wait_for(lambda: logic.mode is FlightMode.AUTO_LOITER, 10, "PX4's offboard-loss failsafe")
        assert vehicles[0].counters.by_type["SET_ATTITUDE_TARGET"] <= setpoints + 2  # the stream stopped
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        await stack.aclose()
    assert all(r.landed for r in results), results
    assert refused[0] is FlightMode.OFFBOARD and refused[-1] is FlightMode.AUTO_LOITER, refused
    assert vehicles[0].counters.commands[mavutil.mavlink.MAV_CMD_NAV_LAND] == len(refused) + 1
    lead = mode_changes(run_dir, "leader")
    assert [m for m, _ in lead][-3:] == ["land", "released", "landed"], lead
    assert lead[-2][1].startswith("PX4 refused to land ("), lead
    notes = [e.get("note", "") for e in read_events(run_dir / "leader.events.jsonl") if e["event"] == "command"]
    assert f"accepted after {len(refused)} refusal(s)" in notes, notes


async def test_a_forged_heartbeat_does_not_release_the_vehicle_and_a_released_one_still_lands(
        tmp_path, mosquitto_broker):
    """Issue 12: one spoofed HEARTBEAT (POSCTL, the leader's system id) put its agent in `released` for
    good. Now a flood of them does not release it while the vehicle itself still reports OFFBOARD; and
    once PX4 really took over, the operator's land (Ctrl-C) still lands the vehicle."""
    from pymavlink import mavutil

    def edit(data):
        data["profile"]["duration_s"] = 60.0

    stack = contextlib.AsyncExitStack()
    _cfg, vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    port = leader.drone.udp_port
    spoof = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicles[0].local_address[1]}", source_system=255,
                                     source_component=190)
    posctl = (mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        # a flood: 20 forged heartbeats a second for 4 s (the vehicle's own come at 1 Hz)
        seen = set()
        for _ in range(80):
            spoof.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4,
                                     posctl, 3 << 16, mavutil.mavlink.MAV_STATE_ACTIVE)  # main mode 3: POSCTL
            await asyncio.sleep(0.05)  # the attack's rate (not a synchronization)
            seen.add(leader.link.state.flight_mode)
        assert "POSCTL" in seen, seen  # the forgeries reached the agent's telemetry
        assert leader.mode == "profile" and f1.mode == "profile"  # and changed nothing
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)  # real HOLD
        await wait_for(lambda: leader.mode == "released", 10, "leader released")
        leader.request_stop()  # Ctrl-C
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        spoof.close()
        gcs.close()
        await stack.aclose()
    assert all(r.landed for r in results), results
    assert vehicles[0].counters.commands[mavutil.mavlink.MAV_CMD_NAV_LAND] >= 1  # the agent landed it
    lead = mode_changes(run_dir, "leader")
    assert [m for m, _ in lead].count("released") == 1, lead
    assert lead[-1][0] == "landed", lead


async def test_follower_waiting_in_ready_lands_when_its_neighbour_never_comes(tmp_path, mosquitto_broker):
    """Issue 14: with 20 drones the followers kept hovering in `ready` for 200 s after their leader
    was gone. A follower whose in-neighbour is silent lands in every phase, `ready` included."""
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = 0.5
        data["failsafe"]["neighbour_lost_s"] = 1.5

    stack = contextlib.AsyncExitStack()
    _cfg, _vehicles, _leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    try:
        (run,) = start_agents(stack, f1)  # the leader's agent never runs
        result = await asyncio.wait_for(run, 90)
    finally:
        await stack.aclose()
    assert result.landed, result
    modes = mode_changes(run_dir, "f1")
    names = [m for m, _ in modes]
    assert "ready" in names and "profile" not in names, modes
    assert names.index("ready") < names.index("land")
    assert "in-neighbour leader silent for" in modes[names.index("land")][1]


async def test_follower_lands_when_neighbour_stays_silent(tmp_path, mosquitto_broker):
    def edit(data):
        data["profile"]["duration_s"] = 60.0
        data["failsafe"]["neighbour_stale_s"] = 0.5
        data["failsafe"]["neighbour_lost_s"] = 1.5

    stack = contextlib.AsyncExitStack()
    _cfg, _vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    try:
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        leader.bus.publish_state = lambda msg: None  # silent for good, still flying
        await wait_for(lambda: f1.mode in ("land", "landed"), 20, "f1 landing")
        leader.request_stop()
        results = await asyncio.wait_for(asyncio.gather(*tasks), 90)
    finally:
        await stack.aclose()
    assert all(r.landed for r in results), results
    modes = mode_changes(run_dir, "f1")
    names = [m for m, _ in modes]
    assert names.index("hold") < names.index("land")  # first hold, then land
    assert "in-neighbour leader silent for" in modes[names.index("land")][1]


async def test_a_climb_that_does_not_settle_lands(tmp_path, mosquitto_broker):
    """On SITL, a height estimate without a reference kept the leader 'climbing' for 100 s at
    1.2 m (v_z estimate -0.4 m/s, thrust creeping to its limit). A climb that has not settled at the
    start altitude within failsafe.climb_timeout_s lands, and says why."""
    def edit(data):
        data["failsafe"]["climb_timeout_s"] = 1.0  # the mock's climb to 1.5 m and 1 s settle take ~4 s

    stack = contextlib.AsyncExitStack()
    _cfg, _vehicles, leader, _f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    try:
        (run,) = start_agents(stack, leader)
        result = await asyncio.wait_for(run, 60)
    finally:
        await stack.aclose()
    assert result.landed, result
    modes = mode_changes(run_dir, "leader")
    names = [m for m, _ in modes]
    assert "ready" not in names, modes
    assert names[names.index("climb") + 1] == "land", modes
    assert "failsafe.climb_timeout_s = 1 s" in modes[names.index("land")][1], modes
