"""Per-drone ground commands on real agents (in-process, real MAVSDK <-> mock PX4, real mosquitto,
signed commands from a ground-station bus): a hold of the leader pauses its profile (its followers
keep flying their law against r = 0), a resume continues it where it paused, and a resume without a
commanded hold is refused. The statuses carry the PX4 mode and STATUSTEXT the monitor shows.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import time

import pytest

from agent_support import start_agents
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg
from swarmctl.flight_log import read_events, read_log
from swarmctl.security.join import member_bus
from swarmctl.security.store import GROUND
from test_agent import leader_and_follower, wait_for

pytestmark = pytest.mark.slow


async def test_leader_hold_then_resume_continues_its_profile(tmp_path, mosquitto_broker):
    def edit(data):
        data["profile"]["duration_s"] = 8.0  # held for >= 2 s: without the paused clock 6 s would be flown

    stack = contextlib.AsyncExitStack()
    cfg, _vehicles, leader, f1, run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    ground = member_bus(cfg, mosquitto_broker.url, "gs", ["leader", "f1"], member=GROUND, role="ground")
    await ground.start()

    def send(action: CommandAction, target: str) -> None:
        ground.publish_command(CommandMsg(SCHEMA_VERSION, "gs", action, time.time(), random.getrandbits(63), target))

    try:
        assert await ground.wait_connected(10)
        tasks = start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 90, "f1 in profile", (leader, f1))
        status = ground.status_of("leader")
        assert status.px4_mode == "OFFBOARD" and status.statustext == "Armed by external command", status
        send(CommandAction.RESUME, "f1")  # nothing to resume: refused, f1 flies on
        send(CommandAction.HOLD, "leader")
        await wait_for(lambda: leader.mode == "hold", 10, "the leader holding")
        held_at = leader.ticks
        await wait_for(lambda: leader.ticks >= held_at + 2 * cfg.loop_rate_hz, 20, "two seconds of hold ticks")
        assert f1.mode == "profile" and leader.core.r_mps == 0.0
        await wait_for(lambda: ground.latest("leader") is not None and ground.latest("leader")[0].mode == "hold", 5,
                       "the leader's hold on the bus")
        assert ground.latest("leader")[0].r_mps == 0.0  # the broadcast reference while holding
        send(CommandAction.RESUME, "leader")
        await wait_for(lambda: leader.mode == "profile", 10, "the leader resumed")
        results = await asyncio.wait_for(asyncio.gather(*tasks), 120)
    finally:
        await ground.close()
        await stack.aclose()
    assert all(r.landed and r.mode == "landed" for r in results), results
    lead = [(e["new"], e["reason"]) for e in read_events(run_dir / "leader.events.jsonl") if e["event"] == "mode"]
    names = [m for m, _ in lead]
    i = names.index("hold")
    assert names[i - 1: i + 3] == ["profile", "hold", "profile", "land"], lead
    assert lead[i][1] == "hold command (from gs)" and lead[i + 1][1] == "resume command (from gs)"
    assert lead[i + 2][1].startswith("profile done after"), lead
    cols = read_log(run_dir / "leader.csv")
    t, modes = cols["t_s"], cols["mode"]
    in_profile = sum(t[k + 1] - t[k] for k in range(len(t) - 1) if modes[k] == "profile")
    in_hold = sum(t[k + 1] - t[k] for k in range(len(t) - 1) if modes[k] == "hold")
    # the whole profile besides the hold: its clock paused (without the shift it would be 8 s - the hold)
    assert in_hold >= 1.5 and in_profile >= cfg.profile.duration_s - 1.0, (in_profile, in_hold)
    follower = read_events(run_dir / "f1.events.jsonl")
    refused = [(e["action"], e["reason"]) for e in follower if e["event"] == "refused"]
    assert refused == [("resume", "no commanded hold (mode profile)")]
    assert "hold" not in [e["new"] for e in follower if e["event"] == "mode"]  # it kept flying its law
