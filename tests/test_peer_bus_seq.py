"""swarmctl.bus.peer_bus (and auth.ReplayGuard): which state messages a receiver accepts, by seq and epoch.

Pure: the receive path (``PeerBus._on_message``, what the MQTT loop calls with each payload) is fed
encoded — and, with authentication, sealed — payloads directly, on a fake receiver clock; no broker.
The rules at their edges:

* unauthenticated: a seq not above the last accepted one is dropped, unless the last one is more than
  ``seq_reset_s`` old on the receiver clock (the sender restarted and counts from 1 again) or the
  peer announced itself online since (a reconnect), which lets exactly one message through;
* authenticated: the replay guard orders by (epoch, seq): a restarted peer (new epoch, later stamp)
  is accepted with a lower seq, a replay of either boot is dropped, a stamp exactly at the edge of
  the freshness window is fresh.
"""

from __future__ import annotations

import math

import pytest

from swarmctl.bus.auth import AuthError, MessageAuth, MessageKeys, ReplayGuard, Sealer, open_envelope
from swarmctl.bus.peer_bus import PeerBus
from swarmctl.bus.schema import SCHEMA_VERSION, StateMsg, StatusMsg, cmd_topic, encode, state_topic, status_topic

SWARM = "seq1"
KEYS = MessageKeys.generate()
WALL = 1_700_000_000.0


class Clock:
    def __init__(self, t: float = 50.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def state(seq: int, vz: float = 0.1, sender: str = "leader") -> StateMsg:
    return StateMsg(SCHEMA_VERSION, sender, seq, WALL, (vz, 0.0), -1.5, 0.2, vz, "profile")


def status(online: bool) -> StatusMsg:
    return StatusMsg(SCHEMA_VERSION, "leader", online, "leader", "profile", True, "", WALL)


def receiver(clock: Clock, **kw) -> PeerBus:
    return PeerBus("mqtt://127.0.0.1:1", SWARM, "f1", ["leader"], clock=clock, wall_clock=lambda: WALL, **kw)


def feed(b: PeerBus, seq: int, vz: float = 0.1) -> None:
    b._on_message(state_topic(SWARM, "leader"), encode(state(seq, vz)))


def latest_seq(b: PeerBus) -> int:
    return b.latest("leader")[0].seq


# ------------------------------------------------------------------ unauthenticated


def test_increasing_seq_is_accepted_equal_or_lower_dropped():
    clock = Clock()
    b = receiver(clock)
    for seq in (1, 2, 5):
        feed(b, seq)
        clock.t += 0.02
    assert latest_seq(b) == 5 and b.counters.received == 3
    feed(b, 5, vz=9.0)  # duplicate (QoS 1 redelivery)
    feed(b, 4, vz=9.0)  # reordered
    assert b.counters.dropped_old == 2
    assert latest_seq(b) == 5 and b.latest("leader")[0].x[0] == 0.1
    feed(b, 6)
    assert latest_seq(b) == 6 and b.counters.received == 4


def test_a_restarted_peer_is_accepted_once_its_last_message_is_older_than_seq_reset_s():
    clock = Clock()
    b = receiver(clock, seq_reset_s=0.5)
    feed(b, 900)
    clock.t += 0.5  # exactly seq_reset_s: still the same session
    feed(b, 1)
    assert latest_seq(b) == 900 and b.counters.dropped_old == 1
    clock.t = math.nextafter(clock.t, math.inf)  # a hair past it: the peer restarted
    feed(b, 1)
    assert latest_seq(b) == 1
    clock.t += 0.02
    feed(b, 2)
    feed(b, 1)  # and the new session is ordered again
    assert latest_seq(b) == 2 and b.counters.dropped_old == 2


def test_the_reset_window_is_measured_from_the_last_accepted_message_not_the_last_dropped():
    clock = Clock()
    b = receiver(clock, seq_reset_s=0.5)
    feed(b, 10)
    for _ in range(3):  # drops every 0.2 s do not extend the session
        clock.t += 0.2
        feed(b, 3)
    assert latest_seq(b) == 3  # the 3rd arrived 0.6 s after seq 10: accepted as a restart
    assert b.counters.dropped_old == 2


def test_an_online_status_lets_exactly_one_lower_seq_through():
    """A peer that reconnects (its retained status turns online) may have restarted its count:
    its next state is accepted whatever the seq, then ordering resumes from that one."""
    clock = Clock()
    b = receiver(clock, seq_reset_s=60.0)
    feed(b, 500)
    b._on_message(status_topic(SWARM, "leader"), encode(status(online=True)))
    feed(b, 3)
    assert latest_seq(b) == 3
    feed(b, 2)  # the pass was used up
    assert latest_seq(b) == 3 and b.counters.dropped_old == 1
    feed(b, 4)
    assert latest_seq(b) == 4


def test_an_offline_status_is_no_pass():
    clock = Clock()
    b = receiver(clock, seq_reset_s=60.0)
    feed(b, 500)
    b._on_message(status_topic(SWARM, "leader"), encode(status(online=False)))
    feed(b, 3)
    assert latest_seq(b) == 500 and b.counters.dropped_old == 1
    assert b.status_of("leader").online is False


def test_age_and_latency_come_from_the_accepted_message():
    clock, wall = Clock(), [WALL + 0.05]
    b = PeerBus("mqtt://127.0.0.1:1", SWARM, "f1", ["leader"], clock=clock, wall_clock=lambda: wall[0])
    feed(b, 1)
    clock.t += 0.25
    wall[0] += 1.0
    feed(b, 1)  # dropped: must refresh neither the age nor the latency
    assert b.latest("leader")[1] == 0.25
    assert b.latency_s("leader") == pytest.approx(0.05)


# ------------------------------------------------------------------ authenticated (the replay guard orders)


def sealed(sealer: Sealer, seq_body: int, t_s: float, vz: float = 0.1) -> bytes:
    topic = state_topic(SWARM, "leader")
    return sealer.seal(topic, encode(state(seq_body, vz)), t_s)


def auth_receiver(clock: Clock, now: list[float]) -> PeerBus:
    return PeerBus("mqtt://127.0.0.1:1", SWARM, "f1", ["leader"], auth=MessageAuth(KEYS, freshness_s=2.0),
                   clock=clock, wall_clock=lambda: now[0])


def test_authenticated_restart_with_a_lower_seq_is_accepted_and_replays_of_either_boot_dropped():
    clock, now = Clock(), [WALL]
    b = auth_receiver(clock, now)
    topic = state_topic(SWARM, "leader")
    boot1 = Sealer(KEYS)
    recorded = [sealed(boot1, k, WALL + 0.02 * k) for k in range(1, 6)]
    for k, payload in enumerate(recorded, 1):
        now[0] = WALL + 0.02 * k
        b._on_message(topic, payload)
    assert latest_seq(b) == 5 and b.counters.received == 5
    b._on_message(topic, recorded[2])  # replay within the boot
    assert b.drops_of("leader")["replayed"] == 1
    # the leader restarts: new epoch, envelope seq 1 again, body seq 1 again, later stamps
    boot2 = Sealer(KEYS)
    now[0] = WALL + 0.5
    b._on_message(topic, sealed(boot2, 1, WALL + 0.5))
    assert latest_seq(b) == 1 and b.counters.received == 6
    b._on_message(topic, recorded[4])  # a recording of the earlier boot, still inside the window
    assert b.drops_of("leader")["replayed"] == 2 and latest_seq(b) == 1
    b._on_message(topic, sealed(boot2, 2, WALL + 0.52))
    assert latest_seq(b) == 2


def _env(sealer: Sealer, t_s: float):
    topic = state_topic(SWARM, "leader")
    return open_envelope(KEYS, topic, sealer.seal(topic, b"x", t_s))


def test_replay_guard_freshness_window_edges():
    topic = state_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    s = Sealer(KEYS)
    g.check(topic, _env(s, 100.0), 102.0)  # exactly 2 s old: fresh
    g.check(topic, _env(s, 104.0), 102.0)  # exactly 2 s ahead: fresh
    with pytest.raises(AuthError, match="stale"):
        g.check(topic, _env(s, 99.75), 101.75 + 0.25)  # 2.25 s old
    with pytest.raises(AuthError, match="stale"):
        g.check(topic, _env(s, math.nan), 102.0)


def test_replay_guard_new_epoch_needs_a_strictly_later_stamp():
    topic = state_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    g.check(topic, _env(Sealer(KEYS), 100.0), 100.0)
    with pytest.raises(AuthError, match="replayed"):  # same stamp, other epoch: a recording, not a boot
        g.check(topic, _env(Sealer(KEYS), 100.0), 100.0)
    g.check(topic, _env(Sealer(KEYS), math.nextafter(100.0, 200.0)), 100.0)  # a hair later: the new boot


def test_replay_guard_same_epoch_seq_must_increase_even_with_a_later_stamp():
    topic = state_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    s = Sealer(KEYS)
    first, second = _env(s, 100.0), _env(s, 100.1)
    g.check(topic, second, 100.1)
    with pytest.raises(AuthError, match="replayed"):  # seq 1 after seq 2, same boot
        g.check(topic, first, 100.1)
    other_topic = state_topic(SWARM, "f2")
    g.check(other_topic, open_envelope(KEYS, other_topic, s.seal(other_topic, b"x", 100.0)), 100.1)  # per topic


def test_on_state_sees_every_accepted_message_and_only_those():
    seen = []
    clock = Clock()
    b = receiver(clock, on_state=lambda drone, msg: seen.append((drone, msg.seq)))
    for seq in (1, 2, 2, 1, 3):
        feed(b, seq)
    assert seen == [("leader", 1), ("leader", 2), ("leader", 3)]


def test_a_failing_on_state_callback_is_logged_and_the_message_kept(caplog):
    def boom(drone, msg):
        raise RuntimeError("callback bug")

    b = receiver(Clock(), on_state=boom)
    with caplog.at_level("ERROR", logger="swarmctl.bus.peer_bus"):
        feed(b, 1)
        feed(b, 2)
    assert latest_seq(b) == 2 and b.counters.received == 2
    failures = [r for r in caplog.records if r.getMessage() == "f1: on_state callback failed"]
    assert len(failures) == 2 and failures[0].exc_info[0] is RuntimeError


def test_statuses_are_counted():
    b = receiver(Clock())
    for online in (True, False, True):
        b._on_message(status_topic(SWARM, "leader"), encode(status(online)))
    assert b.counters.received_status == 3 and b.counters.received == 0


def _status_env(sealer: Sealer, t_s: float, will: bool = False):
    topic = status_topic(SWARM, "leader")
    return open_envelope(KEYS, topic, sealer.seal(topic, b"s", t_s, will=will))


def test_replay_guard_last_will_of_an_unknown_session_is_stale():
    topic = status_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    old_boot = Sealer(KEYS)
    old_will = _status_env(old_boot, 100.0, will=True)
    with pytest.raises(AuthError) as never_seen:
        g.check(topic, old_will, 100.0)
    assert str(never_seen.value) == "stale: last will of a session never seen"
    g.check(topic, _status_env(Sealer(KEYS), 101.0), 101.0)  # another boot is the session now
    with pytest.raises(AuthError) as other_epoch:
        g.check(topic, old_will, 101.0)
    assert other_epoch.value.kind == "stale"  # not "replayed": its epoch is not the current one


def test_replay_guard_accepts_the_will_the_first_status_announced():
    topic = status_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    boot = Sealer(KEYS)
    will = _status_env(boot, 100.0, will=True)
    g.check(topic, _status_env(boot, 100.1), 100.1)  # the session starts with this status
    g.check(topic, will, 140.0)  # the broker fires the will long after


def test_replay_guard_a_re_registered_will_replaces_the_first():
    """A reconnect in the same boot registers a new will; the statuses after it announce the new
    one, and only that one is accepted, once."""
    topic = status_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    boot = Sealer(KEYS)
    will1 = _status_env(boot, 100.0, will=True)
    g.check(topic, _status_env(boot, 100.1), 100.1)  # announces will1
    will2 = _status_env(boot, 100.2, will=True)  # reconnected: a new will
    g.check(topic, _status_env(boot, 100.3), 100.3)  # announces will2
    with pytest.raises(AuthError) as first:
        g.check(topic, will1, 150.0)
    assert first.value.kind == "replayed" and f"is not the announced one ({will2.seq})" in str(first.value)
    g.check(topic, will2, 150.0)
    with pytest.raises(AuthError, match="replayed"):
        g.check(topic, will2, 150.1)


def test_replay_guard_errors_say_what_and_why():
    topic = state_topic(SWARM, "leader")
    g = ReplayGuard(freshness_s=2.0)
    s = Sealer(KEYS)
    e1 = _env(s, 100.0)
    g.check(topic, e1, 100.0)
    with pytest.raises(AuthError) as replay:
        g.check(topic, e1, 100.0)
    assert replay.value.kind == "replayed" and f"seq 1 <= 1 in epoch {e1.epoch}" in str(replay.value)
    with pytest.raises(AuthError) as stale:
        g.check(topic, _env(s, 90.0), 100.0)
    assert stale.value.kind == "stale" and "sent +10.000 s ago, window ±2 s" in str(stale.value)
    older = _env(Sealer(KEYS), 99.5)
    with pytest.raises(AuthError) as old_epoch:
        g.check(topic, older, 100.0)
    assert old_epoch.value.kind == "replayed"
    assert f"epoch {older.epoch} older than the current one" in str(old_epoch.value)


def test_replay_guard_keeps_the_max_sessions_most_recent_ground_stations():
    topic = cmd_topic(SWARM)
    g = ReplayGuard(freshness_s=2.0, multi_session=True, max_sessions=2)
    a, b, c = Sealer(KEYS), Sealer(KEYS), Sealer(KEYS)
    ea = _cmd_env(a, 10.0)
    g.check(topic, ea, 10.0)
    g.check(topic, _cmd_env(b, 10.1), 10.1)
    with pytest.raises(AuthError, match="replayed"):  # two sessions kept: a's is still known
        g.check(topic, ea, 10.2)
    g.check(topic, _cmd_env(c, 10.3), 10.3)  # a third: the oldest (a) is forgotten
    g.check(topic, ea, 10.4)  # within the window, a's replay is then a new session (the bound's price)
    assert len(g._sessions) == 2


def _cmd_env(sealer: Sealer, t_s: float):
    topic = cmd_topic(SWARM)
    return open_envelope(KEYS, topic, sealer.seal(topic, b"c", t_s))
