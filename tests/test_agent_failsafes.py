"""swarmctl.agent: the in-neighbour failsafes (stale -> hold v_z = 0, lost -> land) at their limits.

The decision (``Agent._check_neighbour``) is driven here tick by tick on a simulated clock, with the
in-neighbour's latest message and its age given as the tick gives them: no vehicle, no broker, no
wall clock. ``neighbour_stale_s`` and ``neighbour_lost_s`` are set to values exact in binary, so
"at the limit" is exact: a message exactly ``neighbour_stale_s`` old is still fresh (the rule is
``age > stale``), a silence of exactly ``neighbour_lost_s`` does not land yet (``> lost``).
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import pytest

from swarm_configs import swarm_config
from swarmctl.agent import Agent
from swarmctl.bus.schema import SCHEMA_VERSION, StateMsg, StatusMsg
from swarmctl.config import load_swarm
from swarmctl.security.join import prepare

STALE_S, LOST_S = 0.25, 2.0
T0 = 1000.0


@pytest.fixture
def follower(tmp_path):
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = STALE_S
        data["failsafe"]["neighbour_lost_s"] = LOST_S

    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    prepare(cfg)
    agent = Agent(cfg, "f1", "mqtt://127.0.0.1:1", tmp_path / "run")  # never connects
    resets = []
    hover_pid = SimpleNamespace(integral=0.42)  # the v_z PID's integrator at the end of ready [N]
    agent.cascade = SimpleNamespace(inner=SimpleNamespace(state=hover_pid, reset=lambda *a: resets.append(a)))
    agent.law = SimpleNamespace()  # a follower flies a law (the object is not needed here)
    agent._law_started = True  # the law ran before: a resume keeps what it learned (no law object needed)
    agent.resets = resets
    return agent


def nb(mode: str = "profile") -> StateMsg:
    return StateMsg(SCHEMA_VERSION, "leader", 7, time.time(), (0.1, 0.0), -1.5, 0.2, 0.3, mode)


def check(agent: Agent, now: float, msg: StateMsg | None, age_s: float) -> str:
    agent._check_neighbour(now, msg, age_s, agent.cfg.failsafe)
    return agent.mode


def test_the_limits_are_what_the_config_says(follower):
    assert (follower.cfg.failsafe.neighbour_stale_s, follower.cfg.failsafe.neighbour_lost_s) == (STALE_S, LOST_S)


def test_a_message_exactly_stale_s_old_is_fresh_a_hair_older_holds(follower):
    follower.mode = "profile"
    assert check(follower, T0, nb(), STALE_S) == "profile" and follower._stale_since is None
    assert check(follower, T0, nb(), math.nextafter(STALE_S, 1.0)) == "hold"
    assert follower.reason == "in-neighbour leader stale (0.25 s > 0.25 s): holding v_z = 0"
    assert follower.resets == [(0.42,)]  # the v_z PID takes over from its hover integrator (a step to 0)


def test_stale_in_ready_only_starts_the_lost_timer(follower):
    follower.mode = "ready"  # the altitude hold already holds
    assert check(follower, T0, nb("ready"), 1.0) == "ready"
    assert follower._stale_since == T0 and not follower.resets


@pytest.mark.parametrize("mode", ["ready", "profile"])
def test_lost_after_exactly_lost_s_of_silence_not_before(follower, mode):
    follower.mode = mode
    check(follower, T0, None, math.inf)  # never heard: stale from the first check on
    assert follower._stale_since == T0
    assert check(follower, T0 + LOST_S, None, math.inf) in ("ready", "hold")
    assert check(follower, math.nextafter(T0 + LOST_S, math.inf), None, math.inf) == "land"
    assert follower.reason == "in-neighbour leader silent for 2.0 s"


def test_a_fresh_message_restarts_the_lost_timer(follower):
    follower.mode = "profile"
    check(follower, T0, nb(), 1.0)
    assert follower.mode == "hold"
    assert check(follower, T0 + 1.5, nb(), 0.0) == "profile"  # fresh again: the law resumes
    assert "fresh again" in follower.reason and follower._stale_since is None
    check(follower, T0 + 1.75, nb(), 1.0)
    assert follower._stale_since == T0 + 1.75
    assert check(follower, T0 + 1.75 + LOST_S, nb(), 1.0) == "hold"  # T0 + LOST_S is long past: not from T0
    assert check(follower, T0 + 1.75 + LOST_S + 0.02, nb(), 1.0) == "land"


def test_a_fresh_neighbour_that_is_not_in_its_profile_does_not_end_the_hold(follower):
    follower.mode = "profile"
    check(follower, T0, nb(), 1.0)
    assert check(follower, T0 + 0.5, nb("hold"), 0.0) == "hold"
    assert follower._stale_since is None  # fresh all the same: no landing for silence


def test_a_commanded_hold_is_not_ended_by_fresh_data(follower):
    follower.mode, follower.reason, follower._held_from = "hold", "hold command (ground)", ("profile", T0)
    assert check(follower, T0 + 1.0, nb(), 0.0) == "hold"


@pytest.mark.parametrize("mode", ["land", "landed", "failed", "kill", "killed", "released"])
def test_a_neighbour_going_down_lands_the_follower_at_once(follower, mode):
    follower.mode = "profile"
    assert check(follower, T0, nb(mode), 0.0) == "land"
    assert follower.reason == f"in-neighbour leader is {mode}"


def test_a_last_will_counts_as_stale_however_fresh_the_last_message(follower):
    follower.mode = "profile"
    follower.bus._slots["leader"].status = StatusMsg(SCHEMA_VERSION, "leader", False, "leader", "profile", True,
                                                     "connection lost", time.time())
    assert check(follower, T0, nb(), 0.0) == "hold"
    assert follower.reason.startswith("in-neighbour leader offline (connection lost)")
    assert check(follower, T0 + LOST_S + 0.02, nb(), 0.0) == "land"
