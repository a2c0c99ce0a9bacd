"""swarmctl.agent's tick in simulated time: the real :class:`Agent`, given a fake link and bus.

The link's vehicle is the mock's own plant (:class:`swarmctl.sim.plant.Plant`, ideal supply, no
estimator noise) stepped by the test with the agent's thrust; the bus is a dictionary of the
in-neighbours' latest states. The agent's preflight runs against the fakes (instant), then the
test calls ``Agent._tick(now, dt)`` at the loop rate on a simulated clock, so every failsafe time
is checked to the tick and the whole file runs in about a second.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from types import SimpleNamespace

import pytest

from swarm_configs import swarm_config
from swarmctl.agent import KILL_ATTEMPTS, Agent, EnduranceLimits
from swarmctl.bus.peer_bus import BusCounters
from swarmctl.bus.schema import SCHEMA_VERSION, CommandAction, StateMsg, StatusMsg
from swarmctl.config import load_swarm
from swarmctl.control.followers import make_follower_law
from swarmctl.failsafe import LAND_RETRY_S, RELEASE_CONFIRM_S
from swarmctl.flight_log import read_events
from swarmctl.link.drone_link import LinkError
from swarmctl.modes import AgentMode
from swarmctl.sim.plant import GRAVITY_MPS2, Plant
from swarmctl.sim.sim_cmd import plant_params
from swarmctl.vehicle_state import VehicleState


class Clock:
    """Simulated monotonic time [s]."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


class FakeLink:
    """A vehicle on the mock's plant, as :class:`DroneLink` presents it: ``state`` and coroutines."""

    def __init__(self, plant: Plant, clock: Clock, hover_thrust: float) -> None:
        self.plant, self.clock, self.hover_thrust = plant, clock, hover_thrust
        self.telemetry = True  # False: the telemetry stops (pv_time_s frozen)
        self.flight_mode = "HOLD"
        self.armed = False
        self.commands: list[str] = []
        self.kill_fails = 0  # kill commands not acknowledged (a lost link) before one is
        self.kill_ack_lost = False  # True: a kill that is not acknowledged disarms the vehicle all the same
        self.land_refusals = 0  # land commands PX4 refuses before it accepts one (no local position)
        self.land_hangs = False  # True: a land command is never answered
        self.battery_remaining = 0.9  # the charge the battery status reports
        self.state = VehicleState()
        self.sample()

    def sample(self) -> None:
        """Refresh ``state`` from the plant, as the telemetry streams would."""
        p, v = self.plant.position_ned_m, self.plant.velocity_ned_mps
        now = self.clock()
        pv = now if self.telemetry else self.state.pv_time_s
        z, vz = (float(p[2]), float(v[2])) if self.telemetry else (self.state.z_m, self.state.vz_mps)
        self.state = VehicleState(
            pv_time_s=pv, z_m=z, vz_mps=vz, north_m=float(p[0]), east_m=float(p[1]), vn_mps=float(v[0]),
            ve_mps=float(v[1]), roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0, battery_v=16.0,
            battery_remaining=self.battery_remaining, battery_current_a=10.0, flight_mode=self.flight_mode,
            offboard_seen_s=now if self.flight_mode == "OFFBOARD" else self.state.offboard_seen_s,
            land_seen_s=now if self.flight_mode == "LAND" else self.state.land_seen_s,
            armed=self.armed, landed_state="ON_GROUND" if self.plant.on_ground else "IN_AIR", healthy=True,
            health="")

    async def connect(self, timeout_s: float) -> None:
        return None

    async def wait_healthy(self, timeout_s: float) -> None:
        return None

    async def read_version(self):
        raise LinkError("fake vehicle: no AUTOPILOT_VERSION")

    async def set_rates(self, position_hz: float, battery_hz: float, attitude_hz: float = 10.0) -> None:
        return None

    async def read_param(self, name: str) -> float:
        raise LinkError(f"fake vehicle: no parameter {name}")

    async def read_param_float(self, name: str) -> float:
        assert name == "MPC_THR_HOVER"
        return self.hover_thrust

    async def start_offboard(self, thrust: float, yaw_deg: float = 0.0) -> None:
        self.flight_mode = "OFFBOARD"
        self.sample()

    async def arm(self, timeout_s: float = 0.0) -> None:
        self.armed = True
        self.sample()

    async def land(self) -> None:  # PX4's AUTO.LAND; the test steps (or does not step) the descent
        self.commands.append("land")
        if self.land_hangs:
            await asyncio.Event().wait()
        if self.land_refusals > 0:
            self.land_refusals -= 1
            raise LinkError("fake vehicle: land refused: COMMAND_DENIED")
        self.flight_mode = "LAND"
        self.sample()

    async def kill(self) -> None:
        self.commands.append("kill")
        if self.kill_fails > 0:
            self.kill_fails -= 1
            self.armed = not self.kill_ack_lost
            self.sample()
            raise LinkError("fake vehicle: kill failed: TIMEOUT")
        self.armed = False
        self.sample()

    def release_offboard(self) -> None:
        self.commands.append("release")

    async def close(self) -> None:
        return None


class FakeBus:
    """The in-neighbours' latest states and statuses; what the agent publishes is kept."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.states: dict[str, tuple[StateMsg, float]] = {}  # neighbour -> (message, received at)
        self.statuses: dict[str, StatusMsg] = {}
        self.published: list[StateMsg] = []
        self.status: dict = {}
        self.address = "fake"
        self.connected = True  # its own bus connection (a test may drop it)

    async def start(self) -> None:
        return None

    async def wait_connected(self, timeout_s: float | None = None) -> bool:
        return True

    def latest(self, neighbour: str):
        got = self.states.get(neighbour)
        return None if got is None else (got[0], self.clock() - got[1])

    def status_of(self, neighbour: str):
        return self.statuses.get(neighbour)

    def publish_state(self, msg: StateMsg) -> None:
        self.published.append(msg)

    def update_status(self, **changes) -> None:
        self.status.update(changes)

    async def close(self, reason: str = "") -> None:
        return None

    @property
    def counters(self) -> BusCounters:
        return BusCounters(sent=len(self.published))

    def receive(self, sender: str, mode: str, vz_mps: float = 0.0, r_mps: float = 0.0, u_n: float = 0.0,
                sent_ago_s: float = 0.0, **fields) -> None:
        """A state arrives now; its sender stamped it ``sent_ago_s`` earlier (a relay that lags);
        ``fields``: the state's optional fields (``path``, ``profile_t_s``, ...)."""
        msg = StateMsg(SCHEMA_VERSION, sender, len(self.published) + 1, self.clock() - sent_ago_s, (vz_mps, 0.0),
                       -1.5, u_n, r_mps, mode, **fields)
        self.states[sender] = (msg, self.clock())


def make_agent(tmp_path, drone_id: str, edit=None, lift_to_weight: float | None = None, endurance=None,
               preflight: bool = True):
    """The real agent of ``drone_id`` (leader_follower.yaml), its fake link on the drone's mock plant
    (its maximum thrust ``lift_to_weight`` x its weight when given), its fake bus and the clock;
    preflight already run (mode ``climb``) unless ``preflight`` is False. ``endurance``: the agent's
    :class:`EnduranceLimits`."""
    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    params = plant_params(cfg.drone(drone_id))
    if lift_to_weight is not None:
        params = replace(params, max_thrust_n=lift_to_weight * params.total_mass_kg * GRAVITY_MPS2)
    clock = Clock()
    link = FakeLink(Plant(params), clock, hover_thrust=cfg.drone(drone_id).sim.truth.mpc_thr_hover or 0.5)
    bus = FakeBus(clock)
    agent = Agent(cfg, drone_id, "mqtt://fake", tmp_path / "run", endurance=endurance, link=link, bus=bus,
                  clock=clock, wall_clock=clock)
    if preflight:
        asyncio.run(agent._preflight())
        assert agent.mode == AgentMode.CLIMB, (agent.mode, agent.reason)
    return agent, link, bus, clock


def fly(agent: Agent, link: FakeLink, clock: Clock, seconds: float, each_tick=None) -> list[tuple[float, str]]:
    """Tick the agent for ``seconds`` of simulated time (or until it leaves the flying modes),
    stepping the plant with its thrust; the mode changes as (time since start [s], mode)."""
    dt = agent.dt_s
    t0 = clock.t_s
    changes = []
    for _ in range(round(seconds / dt)):
        before = agent.mode
        if each_tick is not None:
            each_tick(clock.t_s - t0)
        agent._tick(clock.t_s, dt)
        if agent.mode != before:
            changes.append((round(clock.t_s - t0, 6), str(agent.mode)))
        if agent.mode not in (AgentMode.CLIMB, AgentMode.READY, AgentMode.PROFILE, AgentMode.HOLD):
            break
        link.plant.step(dt, agent.thrust, math.radians(agent.roll_deg), math.radians(agent.pitch_deg))
        clock.t_s += dt
        link.sample()
    return changes


def test_the_leader_climbs_flies_the_profile_and_lands(tmp_path):
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    bus.statuses["f1"] = StatusMsg(SCHEMA_VERSION, "f1", True, "follower", "ready", True, "", clock())
    changes = fly(agent, link, clock, 60.0)
    modes = [m for _, m in changes]
    assert modes == ["ready", "profile", "land"], changes
    t_profile = dict((m, t) for t, m in changes)["profile"]
    assert t_profile < 10.0, changes  # the climb to 1.5 m settles and holds 1 s
    t_land = dict((m, t) for t, m in changes)["land"]
    assert t_land - t_profile == pytest.approx(agent.cfg.profile.duration_s, abs=1.5 * agent.dt_s)
    assert "profile done" in agent.reason
    # it flew the reference: the broadcast r took both signs, the vehicle followed it
    rs = {m.r_mps for m in bus.published if m.mode == "profile"}
    assert min(rs) < 0 < max(rs)
    assert abs(link.plant.position_ned_m[2] + agent.cfg.profile.start_altitude_m) < 0.6


def test_a_climb_that_does_not_settle_lands_at_the_timeout(tmp_path):
    """A vehicle that can barely lift itself (max thrust 1.03 x its weight) climbs too slowly to
    settle: the climb timeout lands it, at the tick the timeout passes."""
    def edit(data):
        data["failsafe"]["climb_timeout_s"] = 5.0

    agent, link, _bus, clock = make_agent(tmp_path, "leader", edit, lift_to_weight=1.03)
    changes = fly(agent, link, clock, 10.0)
    assert [m for _, m in changes] == ["land"], changes
    assert changes[0][0] == pytest.approx(5.0, abs=1.5 * agent.dt_s)
    assert "failsafe.climb_timeout_s = 5 s" in agent.reason


def test_lost_telemetry_lands_after_the_timeout(tmp_path):
    agent, link, _bus, clock = make_agent(tmp_path, "leader")
    fs = agent.cfg.failsafe

    def stop_at_3s(t_s):
        link.telemetry = t_s < 3.0

    changes = fly(agent, link, clock, 10.0, stop_at_3s)
    assert changes[-1][1] == "land", changes
    assert changes[-1][0] == pytest.approx(3.0 + fs.telemetry_timeout_s, abs=2.5 * agent.dt_s)
    assert "telemetry" in agent.reason


def test_a_follower_holds_on_a_stale_neighbour_resumes_and_lands_when_it_stays_silent(tmp_path):
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = 0.5
        data["failsafe"]["neighbour_lost_s"] = 2.0

    agent, link, bus, clock = make_agent(tmp_path, "f1", edit)
    timeline = {"silent": [(12.0, 13.0), (16.0, 100.0)]}  # the leader is silent in these windows

    def leader(t_s):
        if any(a <= t_s < b for a, b in timeline["silent"]):
            return
        mode = "ready" if t_s < 8.0 else "profile"
        r = 0.0 if t_s < 8.0 else (-0.3 if (t_s - 8.0) % 4.0 < 2.0 else 0.3)
        bus.receive("leader", mode, vz_mps=r, r_mps=r, u_n=0.0)

    changes = fly(agent, link, clock, 40.0, leader)
    modes = [m for _, m in changes]
    assert modes == ["ready", "profile", "hold", "profile", "hold", "land"], changes
    at = [t for t, _ in changes]
    assert at[1] == pytest.approx(8.0, abs=1.5 * agent.dt_s)  # the leader's first profile message
    assert at[2] == pytest.approx(12.0 + 0.5, abs=2.5 * agent.dt_s)  # stale after neighbour_stale_s
    assert at[3] == pytest.approx(13.0, abs=1.5 * agent.dt_s)  # fresh again: the law resumes
    assert at[5] == pytest.approx(16.0 + 0.5 + 2.0, abs=2.5 * agent.dt_s)  # stale, then lost
    assert "silent for" in agent.reason


@pytest.mark.parametrize("neighbour_age", ["sent", "received"])
def test_states_that_arrive_on_time_but_were_sent_long_ago_hold_the_follower(tmp_path, neighbour_age):
    """A broker short of CPU relays every state, each fresh on receipt but 0.8 s after its sender
    stamped it (10-12 s of the profile): judged by the stamp (``failsafe.neighbour_age: sent``, the
    default) the follower holds and resumes once the delay is gone; judged by receipt it flies on."""
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = 0.5
        data["failsafe"]["neighbour_age"] = neighbour_age

    agent, link, bus, clock = make_agent(tmp_path, "f1", edit)

    def leader(t_s):
        mode = "ready" if t_s < 8.0 else "profile"
        r = 0.0 if t_s < 8.0 else (-0.3 if (t_s - 8.0) % 4.0 < 2.0 else 0.3)
        bus.receive("leader", mode, vz_mps=r, r_mps=r, sent_ago_s=0.8 if 10.0 <= t_s < 12.0 else 0.02)

    changes = fly(agent, link, clock, 16.0, leader)
    modes = [m for _, m in changes]
    if neighbour_age == "received":
        assert modes == ["ready", "profile"], changes
        return
    assert modes == ["ready", "profile", "hold", "profile"], changes
    at = [t for t, _ in changes]
    assert at[2] == pytest.approx(10.0, abs=1.5 * agent.dt_s)  # the first late state holds at once
    assert at[3] == pytest.approx(12.0, abs=1.5 * agent.dt_s)  # the first timely one resumes


def test_a_fast_descent_is_a_tracking_failure(tmp_path):
    """|v_z| rule in both directions; the dangerous one is a fast *descent* (+v_z in NED)."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    bus.statuses["f1"] = StatusMsg(SCHEMA_VERSION, "f1", True, "follower", "ready", True, "", clock())
    changes = fly(agent, link, clock, 20.0)
    assert changes[-1][1] == "profile", changes
    limit = agent.cfg.failsafe.max_abs_vz_mps
    link.plant.velocity_ned_mps[2] = limit + 0.5  # falling
    link.sample()
    agent._tick(clock.t_s, agent.dt_s)
    assert agent.mode in (AgentMode.HOLD, AgentMode.LAND), agent.mode
    assert "v_z" in agent.reason or "vz" in agent.reason, agent.reason


@pytest.mark.parametrize("theta0", ["nominal", "zeros"])
def test_a_follower_starts_its_law_from_the_configured_parameters(tmp_path, theta0):
    """``control.dmrac.theta0``: the nominal model's matching gains (eq. 2), or zeros (with the gamma
    that puts zero inside the projection's ellipsoid); the drift guards' prior is the matching gains
    either way."""
    def edit(data):
        data["control"]["dmrac"].update(theta0=theta0, gamma=0.5)

    agent, _link, _bus, _clock = make_agent(tmp_path, "f1", edit)
    theta = agent.law.theta.tolist()
    nominal = make_follower_law("eq6a", agent.law.config, agent.law.config.u_min_n, agent.law.config.u_max_n).theta
    if theta0 == "zeros":
        assert theta == [0.0] * len(theta)
    else:
        assert theta == nominal.tolist() and any(v != 0.0 for v in theta)
    assert agent.law.theta_ref.tolist() == nominal.tolist()


KILL_LOST = "(fake vehicle: kill failed: TIMEOUT)"


@pytest.mark.parametrize("kill_fails, ack_lost, kills, then, armed, why", [
    (0, False, 1, [], False, "motors cut by kill command"),
    (1, False, 2, [], False, "motors cut by kill command (attempt 2)"),  # one kill lost on the link
    (1, True, 1, [], False, f"motors off: PX4 reports disarmed, the kill's acknowledgement was lost {KILL_LOST}"),
    (KILL_ATTEMPTS, False, KILL_ATTEMPTS, ["release", "land"], True,
     f"kill command not confirmed by PX4 after {KILL_ATTEMPTS} attempts, the motors may still run {KILL_LOST}; "
     "setpoints stopped, land accepted"),
], ids=["acknowledged", "sent-again", "ack-lost", "never-confirmed"])
def test_a_kill_while_px4_lands_cuts_the_motors(tmp_path, kill_fails, ack_lost, kills, then, armed, why):
    """The operator's kill works while PX4 lands the vehicle, too: here a vehicle that does not come
    down (the test does not step its descent) is killed by the ground's kill during the landing,
    which the agent otherwise follows until touchdown (before: the kill was ignored until then).
    A kill PX4 does not acknowledge is sent again, up to KILL_ATTEMPTS, unless the telemetry says the
    vehicle is disarmed; one never confirmed is logged as such, not as motors cut (before: one try),
    and then stops the setpoints and asks PX4 to land (before: the vehicle flew the last setpoint
    MAVSDK re-sent until the agent closed its link)."""
    agent, link, _bus, clock = make_agent(tmp_path, "leader")
    link.kill_fails, link.kill_ack_lost = kill_fails, ack_lost
    fly(agent, link, clock, 3.0)  # climbing
    agent.request_stop(CommandAction.LAND, "from gcs")
    fly(agent, link, clock, 1.0)
    assert agent.mode == AgentMode.LAND, agent.mode

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: "land" in link.commands, "PX4 told to land")
        agent.request_stop(CommandAction.KILL, "from gcs")
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    assert link.commands == ["land"] + ["kill"] * kills + then and link.armed == armed, link.commands
    assert agent.mode == AgentMode.KILLED, (agent.mode, agent.reason)
    assert agent.reason == why
    events = read_events(tmp_path / "run" / "leader.events.jsonl")
    assert any(e.get("reason") == "kill command (from gcs) while landing" for e in events), events
    lost = [e["message"] for e in events if e["event"] == "error" and e["message"].startswith("kill attempt")]
    assert len(lost) == min(kill_fails, kills), lost


def test_a_follower_that_cannot_follow_its_neighbour_lands_on_sync_lost(tmp_path):
    """The in-neighbour's v_z swings +-1.2 m/s at 2 Hz from 16 s of the profile on (as a neighbour
    oscillating with delay in its loop does): the follower's running RMS error passes
    ``sync_lost_rms_mps`` and it lands, saying why. Until then, on the normal +-0.3 m/s square
    wave, it flies on (running RMS peak 0.16). Before this rule nothing landed it."""
    agent, link, bus, clock = make_agent(tmp_path, "f1")
    fs = agent.cfg.failsafe
    worst = {"rms": 0.0}

    def leader(t_s):
        mode = "ready" if t_s < 8.0 else "profile"
        if t_s < 16.0:
            r = 0.0 if t_s < 8.0 else (-0.3 if (t_s - 8.0) % 4.0 < 2.0 else 0.3)
        else:
            r = -1.2 if (t_s - 16.0) % 0.5 < 0.25 else 1.2
        bus.receive("leader", mode, vz_mps=r, r_mps=r)
        if 8.0 < t_s < 16.0:
            worst["rms"] = max(worst["rms"], math.sqrt(agent.core.sync_ms))

    changes = fly(agent, link, clock, 30.0, leader)
    assert [m for _, m in changes] == ["ready", "profile", "land"], changes
    assert worst["rms"] < 0.4 * fs.sync_lost_rms_mps, worst  # an ideal +-0.3 m/s square wave: 0.16
    t_land = changes[-1][0]
    assert 16.0 < t_land < 20.0, changes
    assert agent.reason.startswith("sync lost: v_z error to in-neighbour leader ") and \
        f"above failsafe.sync_lost_rms_mps ({fs.sync_lost_rms_mps:g} m/s)" in agent.reason, agent.reason


@pytest.mark.parametrize("cause", ["stale neighbour", "hold command"])
def test_a_hold_stops_the_follower_and_holds_its_altitude(tmp_path, cause):
    """A hold that interrupts the law while the follower descends at 0.3 m/s stops it as the v_z PID
    answers a step, then the altitude loop brings it back to where the hold began (issue 33: a hold
    of v_z = 0 alone let the altitude wander): under 0.1 m/s 0.5 s later (measured 0.085: the
    return from the stop's ~6 cm overshoot), within 2 cm of the hold's start altitude 3 s later
    (measured 1.2 cm), never faster than when it began. The bumpless start of before issue 20 left the "hold"
    drifting: 0.25 m/s after 0.5 s, 0.19 after 1 s, 0.07 after 3 s."""
    def edit(data):
        data["failsafe"]["neighbour_stale_s"] = 0.5

    agent, link, bus, clock = make_agent(tmp_path, "f1", edit)
    vz_in_hold: list[tuple[float, float]] = []
    sent = []

    def leader(t_s):
        if agent.mode == AgentMode.HOLD:
            vz_in_hold.append((t_s, link.state.vz_mps, link.state.z_m))
        if cause == "hold command" and t_s >= 11.98 and not sent:  # the hold at ~12 s, as a stale one
            sent.append(agent.request_stop(CommandAction.HOLD, "test"))
        if cause == "stale neighbour" and t_s >= 11.5:
            return
        mode = "ready" if t_s < 8.0 else "profile"
        r = 0.0 if t_s < 8.0 else (-0.3 if (t_s - 8.0) % 4.0 < 2.0 else 0.3)
        bus.receive("leader", mode, vz_mps=r, r_mps=r)

    changes = fly(agent, link, clock, 15.0, leader)
    assert [m for _, m in changes] == ["ready", "profile", "hold"], changes
    t0, vz0, z0 = vz_in_hold[0]
    assert t0 == pytest.approx(12.0, abs=2.5 * agent.dt_s) and vz0 > 0.25, vz_in_hold[:3]  # descending (NED)
    after = [abs(v) for t, v, _ in vz_in_hold if t >= t0 + 0.5]
    assert len(after) > 100 and max(after) < 0.1, max(after)
    assert vz_in_hold[-1][0] > t0 + 2.9 and abs(vz_in_hold[-1][2] - z0) < 0.02, (vz_in_hold[-1], z0)
    assert max(abs(v) for _, v, _ in vz_in_hold) <= abs(vz0) + 1e-3  # and it never sped up on the way


def _told_to_land(agent: Agent, link: FakeLink, clock: Clock) -> None:
    """The leader climbing, then told to land by the ground (mode ``land``, nothing sent yet)."""
    fly(agent, link, clock, 3.0)
    agent.request_stop(CommandAction.LAND, "from gcs")
    fly(agent, link, clock, 0.1)
    assert agent.mode == AgentMode.LAND, agent.mode


async def _until(pred, what: str, timeout_s: float = 5.0) -> None:
    try:
        async with asyncio.timeout(timeout_s):
            while not pred():
                await asyncio.sleep(0.01)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for: {what}") from None


async def _watch_passes(bus: FakeBus, n: int = 3) -> None:
    """Until the agent's landing or released watch has looked at the vehicle ``n`` more times (it
    publishes the vehicle's state at each look), so that what it did not do, it decided not to do."""
    target = len(bus.published) + n
    await _until(lambda: len(bus.published) >= target, f"{n} more looks of the watch")


def test_a_pilot_who_takes_over_during_the_landing_gets_the_vehicle(tmp_path):
    """PX4 lands the leader (a land command); on the way a pilot switches it to POSCTL. A forged
    POSCTL HEARTBEAT (the vehicle reports LAND again within ``RELEASE_CONFIRM_S``) changes nothing;
    the pilot's mode, confirmed, puts the agent in ``released``: it watches, sends nothing, and
    the operator's kill still cuts the motors. Before, the agent waited for a touchdown that the
    pilot did not make (60 s), then ended ``failed``."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    fly(agent, link, clock, 3.0)  # climbing
    agent.request_stop(CommandAction.LAND, "from gcs")
    fly(agent, link, clock, 0.1)
    assert agent.mode == AgentMode.LAND, agent.mode

    async def px4_reports(mode: str, after_s: float) -> None:
        clock.t_s += after_s
        link.flight_mode = mode
        link.sample()
        await _watch_passes(bus)  # the landing loop looks at every report

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: "land" in link.commands, "PX4 told to land")
        await px4_reports("LAND", 0.5)
        await px4_reports("POSCTL", 0.5)  # forged: the vehicle's next heartbeat says LAND
        await px4_reports("POSCTL", RELEASE_CONFIRM_S - 0.6)
        assert agent.mode == AgentMode.LAND, (agent.mode, agent.reason)
        await px4_reports("LAND", 0.1)
        await px4_reports("POSCTL", 1.0)  # the pilot
        assert agent.mode == AgentMode.LAND, (agent.mode, agent.reason)
        await px4_reports("POSCTL", RELEASE_CONFIRM_S - 1.0)
        await _until(lambda: agent.mode == AgentMode.RELEASED, "released")
        agent.request_stop(CommandAction.KILL, "from gcs")
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    assert link.commands == ["land", "release", "kill"], link.commands
    assert agent.mode == AgentMode.KILLED, (agent.mode, agent.reason)
    modes = [(e["new"], e["reason"]) for e in read_events(tmp_path / "run" / "leader.events.jsonl")
             if e["event"] == "mode"]
    assert [m for m, _ in modes][-4:] == ["land", "released", "kill", "killed"], modes
    assert modes[-3][1] == ("PX4 left its landing (now POSCTL, no LAND report for 1.5 s): control left to "
                            "the pilot"), modes


def test_a_refused_land_stops_the_setpoints_and_is_asked_again_until_px4_lands(tmp_path):
    """PX4 refuses AUTO.LAND twice (as it does without a local position). The agent stops MAVSDK's
    re-send of its last setpoint at once (before, the vehicle flew that setpoint on, in OFFBOARD,
    while the agent waited 60 s for a touchdown), PX4's offboard-loss failsafe holds the vehicle,
    and the land command goes again every ``LAND_RETRY_S`` of the agent's clock until accepted."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    _told_to_land(agent, link, clock)
    link.land_refusals = 2

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: agent.mode == AgentMode.RELEASED, "released")
        assert link.commands == ["land", "release"], link.commands  # the setpoints stop with the refusal
        link.flight_mode = "HOLD"  # PX4's offboard-loss failsafe (no RC)
        link.sample()
        await _watch_passes(bus)
        assert link.commands == ["land", "release"], link.commands  # not before LAND_RETRY_S
        for n_land in (2, 3):
            clock.t_s += LAND_RETRY_S
            await _until(lambda n=n_land: link.commands.count("land") == n, f"land command {n_land}")
        await _until(lambda: link.flight_mode == "LAND", "PX4 lands")
        clock.t_s += 3 * LAND_RETRY_S
        await _watch_passes(bus)
        assert link.commands.count("land") == 3, link.commands  # accepted: asked no more
        link.plant.position_ned_m[2] = 0.0  # touchdown, auto-disarm
        link.plant.on_ground, link.armed = True, False
        link.sample()
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    assert agent.mode == AgentMode.LANDED, (agent.mode, agent.reason)
    events = read_events(tmp_path / "run" / "leader.events.jsonl")
    modes = [(e["new"], e["reason"]) for e in events if e["event"] == "mode"]
    assert [m for m, _ in modes][-3:] == ["land", "released", "landed"], modes
    assert modes[-2][1] == ("PX4 refused to land (fake vehicle: land refused: COMMAND_DENIED): setpoints "
                            "stopped, PX4's offboard-loss failsafe has the vehicle; land asked again every 1 s")
    notes = [e.get("note") or e.get("message") for e in events if e["event"] in ("command", "error")]
    assert "land refused (2 times): fake vehicle: land refused: COMMAND_DENIED" in notes, notes
    assert "accepted after 2 refusal(s)" in notes, notes


def test_a_refused_land_is_not_asked_again_once_a_pilot_flies_and_a_kill_is_not_held_up(tmp_path):
    """PX4 refuses every land command. Once the vehicle reports a mode a pilot chose (POSCTL) the
    agent stops asking (it would fight the pilot); the operator's kill still cuts the motors while
    a land command hangs unanswered (a lossy link)."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    _told_to_land(agent, link, clock)
    link.land_refusals = 10**6

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: agent.mode == AgentMode.RELEASED, "released")
        link.flight_mode = "POSCTL"
        link.sample()
        clock.t_s += 5 * LAND_RETRY_S
        await _watch_passes(bus)
        assert link.commands == ["land", "release"], link.commands  # no retry in the pilot's mode
        link.flight_mode, link.land_hangs = "HOLD", True  # the pilot hands over; the link degrades
        link.sample()
        await _watch_passes(bus)
        assert link.commands == ["land", "release"], link.commands  # the retries ended for good
        agent.request_stop(CommandAction.LAND, "from gcs")  # the operator's land: one more, it hangs
        await _until(lambda: link.commands.count("land") == 2, "the operator's land")
        agent.request_stop(CommandAction.KILL, "from gcs")
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    assert agent.mode == AgentMode.KILLED, (agent.mode, agent.reason)
    assert link.commands == ["land", "release", "land", "kill"], link.commands


def _modes(tmp_path, drone_id: str = "leader") -> list[tuple[str, str]]:
    return [(e["new"], e["reason"]) for e in read_events(tmp_path / "run" / f"{drone_id}.events.jsonl")
            if e["event"] == "mode"]


def test_a_kill_does_not_wait_for_px4s_answer_to_the_land_command(tmp_path):
    """PX4 does not answer the land command (a lossy link: MAVSDK waits and retries for seconds),
    and the vehicle flies the last setpoint meanwhile; the operator's kill goes out at once, and
    the vehicle's state is still published while the agent waits. Before, the kill waited for the
    land command's answer."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    _told_to_land(agent, link, clock)
    link.land_hangs = True

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: "land" in link.commands, "PX4 told to land")
        await _watch_passes(bus)  # the state goes on while PX4 does not answer
        agent.request_stop(CommandAction.KILL, "from gcs")
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    assert link.commands == ["land", "kill"], link.commands
    assert agent.mode == AgentMode.KILLED and not link.armed, (agent.mode, agent.reason)
    assert _modes(tmp_path)[-2:] == [("kill", "kill command (from gcs) while landing"),
                                     ("killed", "motors cut by kill command")]


def test_a_land_during_px4s_landing_is_not_replayed_over_a_pilot_who_takes_over(tmp_path):
    """A second Ctrl-C (a land command) while PX4 lands changes nothing; a pilot who then takes the
    vehicle over (POSCTL) keeps it: no land command goes out over the pilot. Before, the pending
    land was found by the released watch, which sent AUTO.LAND at once."""
    agent, link, bus, clock = make_agent(tmp_path, "leader")
    _told_to_land(agent, link, clock)
    agent.request_stop(CommandAction.LAND, "Ctrl-C again")

    async def px4_reports(mode: str, after_s: float) -> None:
        clock.t_s += after_s
        link.flight_mode = mode
        link.sample()
        await _watch_passes(bus)

    async def scenario() -> None:
        landing = asyncio.create_task(agent._finish())
        await _until(lambda: "land" in link.commands, "PX4 told to land")
        await px4_reports("LAND", 0.5)
        await px4_reports("POSCTL", 0.5)
        await px4_reports("POSCTL", RELEASE_CONFIRM_S)
        await _until(lambda: agent.mode == AgentMode.RELEASED, "released")
        await _watch_passes(bus)
        assert link.commands == ["land", "release"], link.commands
        agent.request_stop(CommandAction.KILL, "from gcs")
        await asyncio.wait_for(landing, 5.0)

    asyncio.run(scenario())
    notes = [e.get("note") for e in read_events(tmp_path / "run" / "leader.events.jsonl") if e["event"] == "command"]
    assert "(Ctrl-C again) while PX4 lands: nothing to do" in notes, notes


def test_a_hold_sent_after_a_resume_holds(tmp_path):
    """Resume, then hold, both between two ticks: the later command wins (the vehicle holds).
    Before, the hold was applied first and the resume, still pending, ended it at the next tick."""
    agent, link, _bus, clock = make_agent(tmp_path, "leader")
    fly(agent, link, clock, 3.0)
    agent.request_stop(CommandAction.HOLD, "from gcs")
    fly(agent, link, clock, 0.1)
    assert agent.mode == AgentMode.HOLD, agent.mode
    agent._on_command(SimpleNamespace(action=CommandAction.RESUME, sender="gcs", target=None))
    agent._on_command(SimpleNamespace(action=CommandAction.HOLD, sender="gcs2", target=None))
    changes = fly(agent, link, clock, 1.0)
    assert changes == [] and agent.mode == AgentMode.HOLD, (changes, agent.reason)


def test_an_endurance_flight_in_a_hold_lands_at_its_critical_battery(tmp_path):
    """An endurance flight replaces the battery failsafe by its own critical limit, which its
    profile checks. A hold (the operator's) must check it too: before, the vehicle held at 1 %
    until PX4's own failsafe, if any."""
    limits = EnduranceLimits()
    agent, link, _bus, clock = make_agent(tmp_path, "leader", endurance=limits)
    fly(agent, link, clock, 3.0)
    agent.request_stop(CommandAction.HOLD, "from gcs")
    fly(agent, link, clock, 0.5)
    assert agent.mode == AgentMode.HOLD, agent.mode
    link.battery_remaining = limits.critical_remaining + 0.01
    link.sample()
    assert fly(agent, link, clock, 1.0) == []  # above its limit: it holds
    link.battery_remaining = limits.critical_remaining
    link.sample()
    changes = fly(agent, link, clock, 1.0)
    assert changes == [(0.0, "land")], changes
    assert agent.reason == "critical battery: 7.0% <= 7% at 16.00 V", agent.reason


def test_a_timed_out_released_watch_does_not_land_the_pilots_vehicle(tmp_path):
    """The agent handed the vehicle to a pilot (POSCTL) and its watch gave up (``failed``): it must
    not land the vehicle on its way out. Before, ``_finish`` saw an armed vehicle and sent AUTO.LAND
    over the pilot."""
    agent, link, _bus, clock = make_agent(tmp_path, "leader")
    fly(agent, link, clock, 3.0)
    link.flight_mode = "POSCTL"
    clock.t_s += 2.0
    link.sample()
    fly(agent, link, clock, 0.1)
    assert agent.mode == AgentMode.RELEASED, agent.mode

    async def scenario() -> None:
        await agent._watch_released(timeout_s=0.2)
        assert agent.mode == AgentMode.FAILED, agent.mode
        await asyncio.wait_for(agent._finish(), 5.0)

    asyncio.run(scenario())
    assert link.commands == ["release"], link.commands
    assert link.armed and agent.mode == AgentMode.FAILED


def test_an_error_in_the_agents_code_is_logged_then_the_vehicle_lands(tmp_path):
    """A bug in the tick (here a ZeroDivisionError) ends the flight in ``failed`` with the error as
    its reason, then PX4 lands the vehicle, then the error propagates. Before, the log said
    "climb -> land" with the climb's reason and never named the error."""
    agent, link, _bus, _clock = make_agent(tmp_path, "leader", preflight=False)

    def bug(now: float, dt: float) -> None:
        raise ZeroDivisionError("bug in the tick")

    agent._tick = bug

    async def scenario() -> None:
        run = asyncio.create_task(agent.run())
        await _until(lambda: "land" in link.commands, "PX4 told to land")
        link.plant.on_ground, link.armed = True, False
        link.sample()
        with pytest.raises(ZeroDivisionError):
            await asyncio.wait_for(run, 5.0)

    asyncio.run(scenario())
    modes = _modes(tmp_path)
    assert ("failed", "agent error: ZeroDivisionError('bug in the tick')") in modes, modes
    assert [m for m, _ in modes][-2:] == ["land", "landed"], modes


def test_a_successor_that_takes_the_lead_says_so_in_its_status(tmp_path):
    """issue 32: f1 (``network.successor``) loses the leader mid-profile and takes the lead: its
    retained status's role becomes ``leader``, so the monitor shows who leads now."""
    def edit(data):
        data["network"] = {"successor": "f1"}

    agent, link, bus, clock = make_agent(tmp_path, "f1", edit)

    def leader(t_s):
        if t_s >= 12.0:
            return  # the leader falls silent mid-profile
        mode = "ready" if t_s < 8.0 else "profile"
        r = 0.0 if t_s < 8.0 else (-0.3 if (t_s - 8.0) % 4.0 < 2.0 else 0.3)
        bus.receive("leader", mode, vz_mps=r, r_mps=r, path=("leader",), profile_t_s=None if t_s < 8.0 else t_s - 8.0)

    fly(agent, link, clock, 14.0, leader)
    assert bus.status.get("role") == "leader", bus.status
    assert agent.mode == AgentMode.PROFILE
