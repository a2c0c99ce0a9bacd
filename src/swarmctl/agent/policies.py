"""What a drone's role changes in the agent core: small policy objects, one per variant.

The core (:class:`swarmctl.agent.core.AgentCore`) runs the lifecycle every drone shares (climb,
ready, hold, the vehicle's failsafes, the commands); a policy decides the three things a role
changes:

* ``start`` -- in ``ready``: when the role's flight begins (the leader: once every follower is
  ready; a follower: once its in-neighbour flies the profile; alone: at once);
* ``fly`` -- in ``profile`` / ``excite``: the control of the tick (the leader's v_z PID on the
  reference; a follower's DMRAC law on its in-neighbour's state; a solo drone's PID or eq. 6a
  against an on-board reference model; the excitation on the altitude hold) and the end of it;
* ``check`` -- the role's own failsafes while flying (a follower's in-neighbour; an endurance
  flight's battery).

Policies are built once with the agent, before its first tick (:func:`make_policy`); they hold no
I/O. Units: SI, NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmctl.control.followers import start_follower_law
from swarmctl.failsafe import sync_lost_reason
from swarmctl.modes import AgentMode, Event

__all__ = [
    "NEIGHBOUR_DOWN_MODES",
    "EnduranceLimits",
    "EndurancePolicy",
    "ExcitePolicy",
    "FollowerPolicy",
    "LeaderPolicy",
    "PidFollowerPolicy",
    "SoloPolicy",
]

#: In-neighbour modes that end a follower's flight: it lands.
NEIGHBOUR_DOWN_MODES = frozenset({AgentMode.LAND, AgentMode.LANDED, AgentMode.FAILED, AgentMode.KILL,
                                  AgentMode.KILLED, AgentMode.RELEASED})

#: Modes in which a follower counts as ready for the leader's start.
_FOLLOWER_READY = (AgentMode.READY, AgentMode.PROFILE, AgentMode.HOLD)

#: The leader starts without its followers after this long in ``ready`` [s] (logged).
LEADER_WAIT_S = 30.0


@dataclass(frozen=True)
class EnduranceLimits:
    """When an endurance flight (paper Experiment 4) ends.

    Attributes
    ----------
    critical_remaining : float
        Land when the remaining charge is at or below this fraction (PX4's BAT_CRIT_THR).
    tracking_error_mps : float
        Tracking fails when |v_z - v_z of the reference model| stays above this [m/s] ...
    tracking_time_s : float
        ... for this long [s].
    max_duration_s : float
        Safety cap on the profile time [s].
    """

    critical_remaining: float = 0.07
    tracking_error_mps: float = 0.3
    tracking_time_s: float = 3.0
    max_duration_s: float = 3600.0


class LeaderPolicy:
    """The swarm's leader: the v_z PID on the reference profile, once every follower is ready.

    Parameters
    ----------
    followers : sequence of str
        The drones it waits for (their retained status, ``peers.status_of``).
    """

    law_kind = "pid"
    neighbour: str | None = None
    solo = False

    def __init__(self, followers) -> None:
        self.followers = tuple(followers)

    def start(self, core, now_s: float) -> None:
        peers = core.peers
        modes = {f: (s.mode if (s := peers.status_of(f)) else "unknown") for f in self.followers}
        waited = now_s - core.ready_since_s
        if all(m in _FOLLOWER_READY for m in modes.values()) or waited > LEADER_WAIT_S:
            why = "all followers ready" if waited <= LEADER_WAIT_S else \
                f"followers not ready after {LEADER_WAIT_S:g} s: {modes}"
            core.start_profile(now_s, why)

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        r = core.profile_reference(now_s, dt_s)
        return core.cascade.step_velocity(r, x[0], dt_s)

    def check(self, core, now_s: float, st, nb_msg, nb_age_s: float) -> None:
        return None


class SoloPolicy:
    """A drone flying alone (paper Experiments 1 and 4): the PID, or eq. 6a against an on-board
    reference model (``'mrac'``), started as soon as it is ready.

    Parameters
    ----------
    law_kind : {'pid', 'mrac'}
    """

    neighbour: str | None = None
    solo = True

    def __init__(self, law_kind: str) -> None:
        if law_kind not in ("pid", "mrac"):
            raise ValueError(f"a solo drone flies 'pid' or 'mrac', got {law_kind!r}")
        self.law_kind = law_kind

    def start(self, core, now_s: float) -> None:
        core.x_m = core.estimator.state.copy()
        if core.law is not None:  # bumpless: the law starts from the hover force of the PID
            start_follower_law(core.law, core.u_n, core.estimator.state)
        core.start_profile(now_s, f"flying alone ({self.law_kind})")

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        r = core.profile_reference(now_s, dt_s)
        if core.law is not None:
            return core.law.step(x, core.x_m, r, dt_s)
        return core.cascade.step_velocity(r, x[0], dt_s)

    def check(self, core, now_s: float, st, nb_msg, nb_age_s: float) -> None:
        return None


class EndurancePolicy:
    """An endurance flight (``swarmctl endurance``, the paper's Experiment 4): the leader's or a solo
    drone's flight, the profile repeated until critical battery, lost tracking (against the on-board
    reference model) or the cap.

    Parameters
    ----------
    inner : LeaderPolicy or SoloPolicy
        The flight it repeats.
    limits : EnduranceLimits
    """

    neighbour: str | None = None

    def __init__(self, inner, limits: EnduranceLimits) -> None:
        if inner.neighbour is not None:
            raise ValueError("an endurance flight is the leader's or a solo drone's")
        self.inner = inner
        self.limits = limits
        self.law_kind = inner.law_kind
        self.solo = inner.solo
        self._track_bad_since: float | None = None

    def critical_battery(self, st) -> str | None:
        """Why an endurance flight lands on its battery (its own limit, in every flying mode), or None."""
        lim = self.limits
        if math.isfinite(st.battery_remaining) and st.battery_remaining <= lim.critical_remaining:
            return (f"critical battery: {st.battery_remaining:.1%} <= {lim.critical_remaining:.0%} "
                    f"at {st.battery_v:.2f} V")
        return None

    def start(self, core, now_s: float) -> None:
        self.inner.start(core, now_s)

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        u = self.inner.fly(core, now_s, x, nb_msg, dt_s)
        lim, t = self.limits, now_s - core.profile_t0
        if why := self.critical_battery(core.vehicle):
            core.machine.fire(Event.DONE, f"{why} after {t:.1f} s")
        elif t > lim.max_duration_s:
            core.machine.fire(Event.DONE, f"endurance cap of {lim.max_duration_s:g} s reached")
        elif abs(x[0] - core.x_m[0]) > lim.tracking_error_mps:
            self._track_bad_since = self._track_bad_since or now_s
            if now_s - self._track_bad_since > lim.tracking_time_s:
                core.machine.fire(Event.DONE, f"tracking failed: |v_z error| > {lim.tracking_error_mps:g} m/s "
                                              f"for {lim.tracking_time_s:g} s after {t:.1f} s")
        else:
            self._track_bad_since = None
        return u

    def check(self, core, now_s: float, st, nb_msg, nb_age_s: float) -> None:
        if core.machine.mode != AgentMode.PROFILE and (why := self.critical_battery(st)):
            core.machine.fire(Event.FAILSAFE, why)  # a hold or the climb of an endurance flight


class ExcitePolicy:
    """The identification flight: the altitude hold plus an excitation on the vertical force.

    Parameters
    ----------
    excitation : object with ``value(t_s) -> float`` [N] and ``duration_s`` [s]
    """

    law_kind = "excite"
    neighbour: str | None = None
    solo = True

    def __init__(self, excitation) -> None:
        self.excitation = excitation

    def start(self, core, now_s: float) -> None:
        core.profile_t0 = now_s
        core.machine.fire(Event.START_EXCITATION,
                          f"injecting the excitation on F_z for {self.excitation.duration_s:g} s")

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        t = now_s - core.profile_t0
        if t >= self.excitation.duration_s:
            core.machine.fire(Event.DONE, f"excitation done after {t:.1f} s")
        core.exc_n = self.excitation.value(t)
        u = core.cascade.step_altitude(core.z_hold_m, core.vehicle.z_m, x[0], dt_s) + core.exc_n
        core.vz_ref = core.cascade.last_vz_ref_mps
        return u

    def check(self, core, now_s: float, st, nb_msg, nb_age_s: float) -> None:
        return None


def _profile_over(msg, core) -> bool:
    """Whether ``msg`` (an in-neighbour's last state) says the profile has ended: its flight ends
    with the swarm's, it is not lost."""
    t = msg.profile_t_s
    return t is not None and t >= core.plan.duration_s - 2.0 * core.dt_s


class FollowerPolicy:
    """A follower: its DMRAC law on its in-neighbour's broadcast state.

    Eq. 6a (``'eq6a'``) when it hears the leader, eq. 10 (``'eq10'``) when it hears a follower.
    It starts when its in-neighbour flies the profile (bumpless: docs/control.md). A lost
    in-neighbour (stale, offline, landed or failed before the profile's end, or following a chain
    through this drone) is replaced at once by the first valid drone of ``candidates``
    (:meth:`swarmctl.agent.core.AgentCore.attach`); a successor takes the lead when the leader
    is lost (:meth:`~swarmctl.agent.core.AgentCore.take_lead`). With none valid: a stale or
    offline in-neighbour holds it (at its altitude), fresh states resume the law with what it learned, a
    silence of ``failsafe.neighbour_lost_s`` lands it, as does an in-neighbour that lands. Its own
    lost synchronization (``failsafe.sync_lost_rms_mps``) lands it too.

    Parameters
    ----------
    law_kind : {'eq6a', 'eq10'}
    neighbour : str
        The in-neighbour it hears first.
    candidates : sequence of str, optional
        Every in-neighbour it may follow, best first, ``neighbour`` first
        (:meth:`swarmctl.config.SwarmConfig.candidates`); ``(neighbour,)`` by default.
    successor : bool
        It takes the lead when the leader (its first in-neighbour) is lost.
    dwell_s : float
        A better-ranked candidate is taken back once valid this long, at most once per dwell [s].
    """

    solo = False

    def __init__(self, law_kind: str, neighbour: str, candidates=(), successor: bool = False,
                 dwell_s: float = 2.0) -> None:
        if law_kind not in ("eq6a", "eq10"):
            raise ValueError(f"a follower flies 'eq6a' or 'eq10', got {law_kind!r}")
        self.law_kind = law_kind
        self._init_links(neighbour, candidates, successor, dwell_s)

    def _init_links(self, neighbour: str, candidates, successor: bool, dwell_s: float) -> None:
        self.neighbour = neighbour
        self.candidates = tuple(dict.fromkeys((neighbour, *candidates)))
        self.lead = LeaderPolicy(()) if successor else None  # the policy it switches to at a succession
        self.dwell_s = dwell_s
        self._valid_since: dict[str, float] = {}  # better-ranked candidates valid since [s]

    def start(self, core, now_s: float) -> None:
        nb = core.nb_msg
        if nb is not None and nb.mode == AgentMode.PROFILE and core.nb_age_s < core.failsafe.neighbour_stale_s:
            core.enter_law(nb, "in-neighbour started the profile")

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        core.r_mps = nb_msg.r_mps
        if self.law_kind == "eq6a":
            return core.law.step(x, nb_msg.x, nb_msg.r_mps, dt_s)
        return core.law.step(x, nb_msg.x, nb_msg.u_n, dt_s)

    def check(self, core, now_s: float, st, nb_msg, nb_age_s: float) -> None:
        """The in-neighbour's failures in every phase that waits on it (ready, profile, hold):
        lost -> the next valid candidate (or the lead); none: landing or gone -> land; stale or
        offline (its last will counts at once) -> hold its altitude (in ``ready`` the altitude hold
        already holds), land after ``neighbour_lost_s``; fresh again after a stale hold -> the
        law. A neighbour never heard is stale from the first check on. Then the follower's own
        synchronization (``sync_lost_rms_mps``)."""
        mode = core.machine.mode
        if mode not in _FOLLOWER_READY:
            return
        fs = core.failsafe
        nb = core.neighbour
        status = core.peers.status_of(nb)
        offline = status is not None and not status.online
        down = nb_msg is not None and nb_msg.mode in NEIGHBOUR_DOWN_MODES
        looped = nb_msg is not None and nb_msg.path is not None and core.drone_id in nb_msg.path
        lost = down or looped or offline or nb_age_s > fs.neighbour_stale_s
        if lost and not (down and _profile_over(nb_msg, core)):
            why = (f"is {nb_msg.mode}" if down else "follows a chain through this drone" if looped else
                   "is offline" if offline else f"is stale ({nb_age_s:.2f} s)")
            if self._replace(core, now_s, f"in-neighbour {nb} {why}"):
                return
        elif len(self.candidates) > 1 and mode == AgentMode.PROFILE:
            self._prefer(core, now_s)
        if core.neighbour != nb:
            return
        if down:
            core.machine.fire(Event.FAILSAFE, f"in-neighbour {nb} is {nb_msg.mode}")
        elif looped or offline or nb_age_s > fs.neighbour_stale_s:
            core.stale_since_s = core.stale_since_s or now_s
            if now_s - core.stale_since_s > fs.neighbour_lost_s:
                core.machine.fire(Event.FAILSAFE, f"in-neighbour {nb} silent for {now_s - core.stale_since_s:.1f} s")
            elif mode == AgentMode.PROFILE:
                core.velocity_pid_takes_over()
                why = (f"offline ({status.reason})" if offline else "in a loop" if looped else
                       f"stale ({nb_age_s:.2f} s > {fs.neighbour_stale_s:g} s)")
                core.hold_cause = "neighbour"
                core.machine.fire(Event.NEIGHBOUR_STALE, f"in-neighbour {nb} {why}: holding its altitude")
        else:
            core.stale_since_s = None
            if mode == AgentMode.HOLD and core.hold_cause == "neighbour" and nb_msg.mode == AgentMode.PROFILE:
                core.enter_law(nb_msg, f"in-neighbour {nb} fresh again")
        if core.machine.mode == AgentMode.PROFILE and (lost := sync_lost_reason(core.sync_ms, fs, core.neighbour)):
            core.machine.fire(Event.FAILSAFE, lost)

    def _replace(self, core, now_s: float, why: str) -> bool:
        """The in-neighbour is lost: take the lead (a successor that lost the leader), or attach to
        the best valid candidate. Whether either happened."""
        mode = core.machine.mode
        if self.lead is not None and core.neighbour == self.neighbour and mode != AgentMode.READY:
            last = core.nb_msg
            if last is not None and last.profile_t_s is not None:
                core.take_lead(self.lead, now_s, last.profile_t_s + core.nb_age_s, f"{why}: taking the lead")
                return True
        for c in self.candidates:
            if c != core.neighbour and (got := core.candidate(c)) is not None:
                core.attach(c, *got, now_s, f"{why}: following {c}")
                return True
        return False

    def prefer(self, drone: str) -> None:
        """``drone`` (one of the candidates) ranks first from now on: a ground ``attach``."""
        self.candidates = (drone, *(c for c in self.candidates if c != drone))
        self._valid_since.clear()

    def _prefer(self, core, now_s: float) -> None:
        """Back to a better-ranked candidate valid for ``dwell_s``, at most once per ``dwell_s``."""
        since = self._valid_since
        for c in self.candidates:
            if c == core.neighbour:
                return
            got = core.candidate(c)
            if got is None:
                since.pop(c, None)
                continue
            t0 = since.setdefault(c, now_s)
            if now_s - t0 >= self.dwell_s and now_s - core.attached_s >= self.dwell_s:
                since.clear()
                core.attach(c, *got, now_s, f"{c} valid for {now_s - t0:.1f} s: following it again")
                return


class PidFollowerPolicy(FollowerPolicy):
    """The non-adaptive baseline follower (``control.follower_law: pid``): the leader's v_z PID
    tracking the in-neighbour's broadcast v_z, with every failsafe of a follower. It starts like a
    DMRAC follower (the PID that held its hover goes on: bumpless by construction).

    Parameters
    ----------
    neighbour, candidates, successor, dwell_s
        As :class:`FollowerPolicy`'s.
    """

    law_kind = "pid"

    def __init__(self, neighbour: str, candidates=(), successor: bool = False, dwell_s: float = 2.0) -> None:
        self._init_links(neighbour, candidates, successor, dwell_s)

    def fly(self, core, now_s: float, x, nb_msg, dt_s: float) -> float:
        core.r_mps = nb_msg.r_mps
        core.vz_ref = nb_msg.x[0]
        return core.cascade.step_velocity(nb_msg.x[0], x[0], dt_s)
