"""swarmctl.agent: the in-neighbour failsafes (stale -> hold, lost -> land) at their limits.

The decision (:meth:`swarmctl.agent.policies.FollowerPolicy.check`) is driven here tick by tick on
a simulated clock on the agent's own core, with the in-neighbour's latest message and its age
given as the tick gives them: no vehicle, no broker, no wall clock. ``neighbour_stale_s`` and
``neighbour_lost_s`` are set to values exact in binary, so "at the limit" is exact: a message
exactly ``neighbour_stale_s`` old is still fresh (the rule is ``age > stale``), a silence of
exactly ``neighbour_lost_s`` does not land yet (``> lost``).
"""

from __future__ import annotations

import math
import time

import pytest

from swarm_configs import swarm_config
from swarmctl.agent.core import CommandSlot, make_core, make_policy
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, StateMsg, StatusMsg
from swarmctl.config import load_swarm
from swarmctl.modes import Event, ModeMachine

STALE_S, LOST_S = 0.25, 2.0
T0 = 1000.0

#: The events that take a new machine to a mode (a hold: the in-neighbour's).
_PATH = {
    "ready": (Event.START, Event.CONNECTED, Event.ARMING, Event.ARMED, Event.SETTLED),
    "profile": (Event.START, Event.CONNECTED, Event.ARMING, Event.ARMED, Event.SETTLED, Event.START_PROFILE),
}


class Peers:
    """The in-neighbour's retained status (the tick's ``latest`` is given to the check directly)."""

    connected = True  # its own bus connection

    def __init__(self) -> None:
        self.statuses: dict[str, StatusMsg] = {}

    def latest(self, drone: str):
        return None

    def status_of(self, drone: str):
        return self.statuses.get(drone)


@pytest.fixture
def follower(tmp_path):
    """The core of f1 (leader_follower.yaml), its law started (a resume keeps what it learned), its
    v_z PID's reset recorded."""
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = STALE_S
        data["failsafe"]["neighbour_lost_s"] = LOST_S

    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    machine = ModeMachine(lambda: T0)
    core = make_core(cfg, "f1", make_policy(cfg, "f1"), 0.5, None, machine, Peers(), CommandSlot())
    core._law_started = True  # the law ran before: a resume keeps what it learned
    core.cascade.inner.reset(0.42)  # the v_z PID's integrator at the end of ready [N]
    resets = []
    pid_reset = core.cascade.inner.reset
    core.cascade.inner.reset = lambda *a: (resets.append(a), pid_reset(*a))
    core.resets = resets
    return core


def to_mode(core, mode: str) -> None:
    for event in _PATH[mode]:
        core.machine.fire(event, "test")


def nb(mode: str = "profile") -> StateMsg:
    return StateMsg(SCHEMA_VERSION, "leader", 7, time.time(), (0.1, 0.0), -1.5, 0.2, 0.3, mode)


def check(core, now: float, msg: StateMsg | None, age_s: float) -> str:
    core.nb_msg = msg
    core.policy.check(core, now, None, msg, age_s)
    return core.mode


def test_the_limits_are_what_the_config_says(follower):
    assert (follower.failsafe.neighbour_stale_s, follower.failsafe.neighbour_lost_s) == (STALE_S, LOST_S)


def test_a_message_exactly_stale_s_old_is_fresh_a_hair_older_holds(follower):
    to_mode(follower, "profile")
    assert check(follower, T0, nb(), STALE_S) == "profile" and follower.stale_since_s is None
    assert check(follower, T0, nb(), math.nextafter(STALE_S, 1.0)) == "hold"
    assert follower.reason == "in-neighbour leader stale (0.25 s > 0.25 s): holding its altitude"
    assert follower.resets == [(0.42,)]  # the v_z PID takes over from its hover integrator (a step to 0)


def test_stale_in_ready_only_starts_the_lost_timer(follower):
    to_mode(follower, "ready")  # the altitude hold already holds
    assert check(follower, T0, nb("ready"), 1.0) == "ready"
    assert follower.stale_since_s == T0 and not follower.resets


@pytest.mark.parametrize("mode", ["ready", "profile"])
def test_lost_after_exactly_lost_s_of_silence_not_before(follower, mode):
    to_mode(follower, mode)
    check(follower, T0, None, math.inf)  # never heard: stale from the first check on
    assert follower.stale_since_s == T0
    assert check(follower, T0 + LOST_S, None, math.inf) in ("ready", "hold")
    assert check(follower, math.nextafter(T0 + LOST_S, math.inf), None, math.inf) == "land"
    assert follower.reason == "in-neighbour leader silent for 2.0 s"


def test_a_fresh_message_restarts_the_lost_timer(follower):
    to_mode(follower, "profile")
    check(follower, T0, nb(), 1.0)
    assert follower.mode == "hold"
    assert check(follower, T0 + 1.5, nb(), 0.0) == "profile"  # fresh again: the law resumes
    assert "fresh again" in follower.reason and follower.stale_since_s is None
    check(follower, T0 + 1.75, nb(), 1.0)
    assert follower.stale_since_s == T0 + 1.75
    assert check(follower, T0 + 1.75 + LOST_S, nb(), 1.0) == "hold"  # T0 + LOST_S is long past: not from T0
    assert check(follower, T0 + 1.75 + LOST_S + 0.02, nb(), 1.0) == "land"


def test_a_fresh_neighbour_that_is_not_in_its_profile_does_not_end_the_hold(follower):
    to_mode(follower, "profile")
    check(follower, T0, nb(), 1.0)
    assert check(follower, T0 + 0.5, nb("hold"), 0.0) == "hold"
    assert follower.stale_since_s is None  # fresh all the same: no landing for silence


def test_a_commanded_hold_is_not_ended_by_fresh_data(follower):
    to_mode(follower, "profile")
    follower.commands.stop(CommandAction.HOLD, "ground")
    follower._check_failsafes(T0, None, None)
    assert follower.mode == "hold" and follower.reason == "hold command (ground)"
    assert check(follower, T0 + 1.0, nb(), 0.0) == "hold"


@pytest.mark.parametrize("mode", ["land", "landed", "failed", "kill", "killed", "released"])
def test_a_neighbour_going_down_lands_the_follower_at_once(follower, mode):
    to_mode(follower, "profile")
    assert check(follower, T0, nb(mode), 0.0) == "land"
    assert follower.reason == f"in-neighbour leader is {mode}"


def test_a_last_will_counts_as_stale_however_fresh_the_last_message(follower):
    to_mode(follower, "profile")
    follower.peers.statuses["leader"] = StatusMsg(SCHEMA_VERSION, "leader", False, "leader", "profile", True,
                                                     "connection lost", time.time())
    assert check(follower, T0, nb(), 0.0) == "hold"
    assert follower.reason.startswith("in-neighbour leader offline (connection lost)")
    assert check(follower, T0 + LOST_S + 0.02, nb(), 0.0) == "land"
