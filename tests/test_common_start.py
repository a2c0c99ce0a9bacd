"""The common start: agents wait healthy and disarmed in ``standby`` for the ground station's signed
``go`` (in-process agents, real mock PX4s over MAVSDK, a real mosquitto)."""

from __future__ import annotations

import asyncio
import contextlib
import time

import aiomqtt
import pytest

from agent_support import start_agents
from swarm_configs import swarm_config, swarmctl
from swarmctl.agent import Agent
from swarmctl.bus.peer_bus import parse_broker_url
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, CommandMsg, cmd_topic, encode
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_events
from swarmctl.go import go_when_ready
from swarmctl.security.join import member_bus, prepare
from swarmctl.security.store import GROUND
from swarmctl.sim.sim_cmd import vehicle_options
from swarmctl.sim.vehicle import MockVehicle

pytestmark = pytest.mark.slow


async def until(pred, timeout_s: float, what: str) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.05)
    assert pred(), what


@contextlib.asynccontextmanager
async def swarm(tmp_path, broker_url: str, edit, vehicles_for=("leader", "f1"), go_timeout_s=None):
    """leader_follower.yaml on free ports, mock vehicles for ``vehicles_for``, agents waiting for a go,
    and a ground-station bus; yields ``(cfg, agents, ground, tasks)``."""
    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    prepare(cfg)
    async with contextlib.AsyncExitStack() as stack:  # unwound whatever the test's outcome: agents, ground, vehicles
        for o, d in zip(vehicle_options(cfg), cfg.drones, strict=True):
            if d.id in vehicles_for:
                await stack.enter_async_context(MockVehicle(o))
        agents = [Agent(cfg, d.id, broker_url, tmp_path / "run", wait_for_go=True, go_timeout_s=go_timeout_s)
                  for d in cfg.drones]
        ground = member_bus(cfg, broker_url, "ground", [d.id for d in cfg.drones], member=GROUND, role="ground")
        await ground.start()
        stack.push_async_callback(ground.close)
        tasks = start_agents(stack, *agents)
        yield cfg, agents, ground, tasks


def modes(run_dir, drone):
    return [e["new"] for e in read_events(run_dir / f"{drone}.events.jsonl") if e["event"] == "mode"]


async def test_nothing_arms_before_the_signed_go_then_all_fly(tmp_path, mosquitto_broker, monkeypatch):
    def edit(data):
        data["profile"]["duration_s"] = 4.0

    frozen_while = []  # each agent freezes the heap (swarmctl.heap) after the go, before arming
    monkeypatch.setattr("swarmctl.agent.shell.freeze_before_flight",
                        lambda: frozen_while.append([(a.mode, a.link.state.armed) for a in agents]) or 0)
    async with swarm(tmp_path, mosquitto_broker.url, edit) as (cfg, agents, ground, tasks):
        await until(lambda: all(a.mode == "standby" for a in agents), 60, "every agent in standby")
        # a go without the ground station's signature (anyone on the broker can publish this)
        address = parse_broker_url(mosquitto_broker.url)
        forged = encode(CommandMsg(SCHEMA_VERSION, "ground", CommandAction.GO, time.time(), 12345))
        async with aiomqtt.Client(address.host, address.port, identifier="intruder") as intruder:
            await intruder.publish(cmd_topic(cfg.swarm), forged, qos=1)
        await until(lambda: all(a.bus.counters.dropped_forged + a.bus.counters.dropped_malformed for a in agents),
                    10, "the forged go dropped")
        assert all(a.mode == "standby" and not a.link.state.armed for a in agents)
        result = await go_when_ready(ground, [d.id for d in cfg.drones], 30.0)
        assert result.sent and set(result.modes.values()) <= {"arm", "climb", "standby"}, result
        outcomes = await asyncio.wait_for(asyncio.gather(*tasks), 120)
    assert [r.mode for r in outcomes] == ["landed", "landed"]
    assert len(frozen_while) == 2 and not any(armed for seen in frozen_while for _, armed in seen), frozen_while
    for d in ("leader", "f1"):
        m = modes(tmp_path / "run", d)
        assert m[m.index("standby") + 1] == "arm" and "profile" in m, m


async def test_a_drone_that_cannot_start_stops_the_others_before_they_arm(tmp_path, mosquitto_broker):
    """f1's vehicle never answers: the ground station sends land, the leader ends in standby unarmed."""

    def edit(data):
        data["failsafe"]["connect_timeout_s"] = 3.0

    async with swarm(tmp_path, mosquitto_broker.url, edit, vehicles_for=("leader",)) as (cfg, _agents, ground, tasks):
        result = await go_when_ready(ground, [d.id for d in cfg.drones], 60.0)
        outcomes = await asyncio.wait_for(asyncio.gather(*tasks), 60)
    assert not result.sent and "f1 is failed" in result.reason, result
    leader = outcomes[0]
    assert leader.mode == "failed" and "stop requested before takeoff" in leader.reason, leader
    assert "arm" not in modes(tmp_path / "run", "leader")


async def test_no_go_within_the_timeout_fails_without_arming(tmp_path, mosquitto_broker):
    async with swarm(tmp_path, mosquitto_broker.url, None, go_timeout_s=1.0) as (_cfg, agents, _ground, tasks):
        outcomes = await asyncio.wait_for(asyncio.gather(*tasks), 60)
    assert all(r.mode == "failed" and "no go within 1 s" in r.reason for r in outcomes), outcomes
    assert all("arm" not in modes(tmp_path / "run", a.drone.id) for a in agents)


def test_go_command_without_agents_gives_up_and_exits_2(tmp_path, mosquitto_broker):
    cfg = swarm_config(tmp_path, "leader_follower.yaml")
    prepare(load_swarm(cfg))  # the ground station's key
    p = swarmctl("go", "--graph", str(cfg), "--broker", mosquitto_broker.url, "--timeout", "1", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert "no go: not every drone in standby after 1 s; land sent, nothing armed" in p.stderr
