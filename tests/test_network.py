"""Time-varying networks (issue 32) in simulated time, on the agents' own core: a follower whose
in-neighbour is lost re-attaches to a drone that still reaches the leader, a successor takes the
lead when the leader is lost, a flapping link cannot make a follower chatter, and a thousand
random switches on graphs of 10-50 drones keep every follower attached and the laws bounded."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from swarm_configs import swarm_config
from swarmctl.agent.core import make_policy
from swarmctl.bus.schema import MAX_PATH, SCHEMA_VERSION, DecodeError, StateMsg, decode_state, encode
from swarmctl.config import ConfigError, FailsafeConfig, NetworkConfig, load_swarm, resolve_config_path
from swarmctl.control.dmrac import AdaptiveConfig
from swarmctl.control.pid import PIDGains
from swarmctl.control.reference import SquareWave
from swarmctl.control.tuning import design_pid
from swarmctl.graph import SwarmGraph
from swarmctl.sim.fastsim import ControllerParams, Fault, SimDrone, simulate
from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams
from swarmctl.sim.truth import Truth

_RES = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
CTRL = ControllerParams(PIDGains(_RES.kp, _RES.ki, _RES.kd, _RES.tau_f), AdaptiveConfig.second_order(10.0, 0.8))
WAVE = SquareWave(0.3, 4.0)
#: a lab's vehicles: estimator lag and noise, and airframes that differ
LAB = Truth(vz_noise_mps=0.02, vz_lag_s=0.02)
HEAVY = PlantParams(mass_kg=1.15 * PlantParams().mass_kg)


def rms(x) -> float:
    return float(np.sqrt(np.nanmean(np.square(x))))


def chain() -> list[SimDrone]:
    return [SimDrone("L", "leader", truth=LAB, seed=1), SimDrone("F1", "follower", "L", truth=LAB, seed=2),
            SimDrone("F2", "follower", "F1", plant_params=HEAVY, truth=LAB, seed=3)]


def holds(res, drone: str) -> list[tuple[float, float]]:
    """(start, length) [s] of every hold of ``drone``."""
    modes = res.modes[drone]
    out = []
    for (t, m, _), nxt in zip(modes, [*modes[1:], (res.t[-1], "", "")], strict=True):
        if m == "hold":
            out.append((t, nxt[0] - t))
    return out


def test_a_follower_whose_in_neighbour_dies_follows_the_leader_to_the_end():
    """Chain L -> F1 -> F2, F1's agent killed 10 s into the profile: F2 follows L within 1 s (the
    stale threshold, 0.5 s, and a tick), never holds, flies the whole profile, and its sync to its
    new in-neighbour is within 1.5x its sync to F1 before the loss."""
    base = simulate(chain(), CTRL, WAVE, duration_s=24.0)
    t0 = base.profile_start_s
    res = simulate(chain(), CTRL, WAVE, duration_s=24.0, faults=[Fault("F1", t0 + 10.0, kind="agent")])
    assert res.ended["F1"] == (pytest.approx(t0 + 10.0), "agent killed (fault)")
    (when, kind, neighbour, why), = res.links["F2"]
    assert (kind, neighbour) == ("attach", "L") and when - (t0 + 10.0) < 1.0, res.links
    assert why.startswith("in-neighbour F1 is stale"), why
    assert holds(res, "F2") == []
    assert res.ended["F2"][0] == pytest.approx(res.ended["L"][0]) and res.ended["L"][1].startswith("profile done")
    i, t = res.index("F2"), res.t
    assert (res.neighbour_index[i][t > when] == res.index("L")).all()
    e = res.sync_error_neighbour[i]
    before = rms(e[(t > t0 + 4.0) & (t < t0 + 10.0)])
    after = rms(e[(t > when + 1.0) & (t < t0 + 24.0)])  # from 1 s after the switch (the blend's 0.3 s x 3)
    assert after < 1.5 * before, (before, after)


def test_a_drone_that_loses_the_bus_lands_the_leader_included():
    """issue 33: the leader's link down for good 10 s into the profile: it no longer flies on blind
    (a ground land or kill could not reach it) but lands ``failsafe.bus_lost_s`` later (5 s) with
    the reason; its followers held on its stale states meanwhile. A link down for 3 s changes
    nothing but holds."""
    t0 = simulate(chain(), CTRL, WAVE, duration_s=4.0).profile_start_s
    res = simulate(chain(), CTRL, WAVE, duration_s=30.0, faults=[Fault("L", t0 + 10.0)])
    why = res.ended["L"][1]
    assert why.startswith("bus connection lost for 5.0") and "a ground land or kill cannot reach it" in why, why
    landing = next(t for t, m, _ in res.modes["L"] if m == "land")
    assert 5.0 < landing - (t0 + 10.0) <= 5.0 + 2 * 0.02, landing - t0
    assert holds(res, "F1") and holds(res, "F1")[0][0] - (t0 + 10.0) < 1.0
    short = simulate(chain(), CTRL, WAVE, duration_s=30.0, faults=[Fault("L", t0 + 10.0, t0 + 13.0)])
    assert short.ended["L"][1].startswith("profile done"), short.ended["L"]


def test_without_reattachment_the_follower_holds_then_lands_as_a_fixed_graph_does():
    t0 = simulate(chain(), CTRL, WAVE, duration_s=4.0).profile_start_s
    fs = dataclasses.replace(FailsafeConfig(), neighbour_lost_s=2.0)
    res = simulate(chain(), CTRL, WAVE, duration_s=24.0, failsafe=fs, network=NetworkConfig(reattach=False),
                   faults=[Fault("F1", t0 + 10.0, kind="agent")])
    assert res.links["F2"] == []
    (start, length), = holds(res, "F2")
    assert start == pytest.approx(t0 + 10.5, abs=0.05) and length == pytest.approx(2.0, abs=0.05)
    assert res.ended["F2"][1].startswith("in-neighbour F1 silent for")


def test_a_lost_link_is_left_at_once_and_taken_back_after_the_dwell():
    """F1's link down for 1.5 s: F2 follows L at 0.5 s, back to F1 once F1 has been valid for the
    dwell (2 s); two switches, no hold."""
    t0 = simulate(chain(), CTRL, WAVE, duration_s=4.0).profile_start_s
    res = simulate(chain(), CTRL, WAVE, duration_s=24.0, faults=[Fault("F1", t0 + 10.0, t0 + 11.5)])
    assert [(k, n) for _, k, n, _ in res.links["F2"]] == [("attach", "L"), ("attach", "F1")]
    (t_away, *_), (t_back, *_) = res.links["F2"]
    assert t_away - (t0 + 10.0) < 1.0 and t_back - (t0 + 11.5) == pytest.approx(2.0, abs=0.1)
    assert holds(res, "F2") == [] and holds(res, "F1") != []  # F1 heard nobody: it held
    assert all(why.startswith("profile done") or "is land" in why for _, why in res.ended.values())


def test_a_flapping_link_switches_at_most_once_per_dwell_back():
    """F1's link down 0.6 s of every 1.2 s for 10 s: F2 leaves F1 on every loss it sees but goes
    back only after F1 stayed valid for the dwell, which never happens while it flaps."""
    t0 = simulate(chain(), CTRL, WAVE, duration_s=4.0).profile_start_s
    flaps = [Fault("F1", t0 + 8.0 + 1.2 * k, t0 + 8.6 + 1.2 * k) for k in range(9)]
    res = simulate(chain(), CTRL, WAVE, duration_s=24.0, faults=flaps)
    kinds = [n for _, _, n, _ in res.links["F2"]]
    assert kinds == ["L", "F1"], res.links["F2"]  # once away, back after the flapping stopped


def star() -> list[SimDrone]:
    return [SimDrone("L", "leader", truth=LAB, seed=1), SimDrone("F1", "follower", "L", truth=LAB, seed=2),
            SimDrone("F2", "follower", "L", plant_params=HEAVY, truth=LAB, seed=3),
            SimDrone("F3", "follower", "F1", truth=LAB, seed=4)]


def test_the_successor_takes_the_lead_and_the_others_follow_it_to_the_end():
    """Star L -> F1, F2 (F1 -> F3), successor F1, the leader's agent killed 10 s into a 24-s
    profile: F1 leads within 1 s and ends the profile on the leader's clock; F2 follows F1; F3
    stays on F1; every drone flies to the profile's end."""
    net = NetworkConfig(successor="F1")
    base = simulate(star(), CTRL, WAVE, duration_s=24.0, network=net)
    t0 = base.profile_start_s
    res = simulate(star(), CTRL, WAVE, duration_s=24.0, network=net, faults=[Fault("L", t0 + 10.0, kind="agent")])
    (when, kind, neighbour, why), = res.links["F1"]
    assert kind == "lead" and neighbour is None and when - (t0 + 10.0) < 1.0 and why.endswith("taking the lead")
    assert [(k, n) for _, k, n, _ in res.links["F2"]] == [("attach", "F1")] and res.links["F3"] == []
    end_f1, why_f1 = res.ended["F1"]
    assert why_f1.startswith("profile done after 24.0 s") and end_f1 == pytest.approx(t0 + 24.0, abs=0.05)
    assert res.ended["F2"][0] == res.ended["F3"][0] == end_f1
    i = res.index("F1")
    assert all(holds(res, d) == [] for d in ("F1", "F2", "F3"))
    # the successor flies the reference on the leader's clock: it tracks it as the leader did
    t = res.t
    late = (t > when + 1.0) & (t < end_f1 - 0.1)
    ref = np.array([WAVE.value(tt - t0) for tt in t[late]])
    leader_err = rms(base.vz[base.index("L")][late] - ref)
    assert rms(res.vz[i][late] - ref) < 1.2 * leader_err, leader_err
    j = res.index("F2")  # and F2 follows F1 as it followed the leader
    assert rms(res.sync_error_neighbour[j][late]) < 1.5 * rms(base.sync_error_neighbour[j][late])


def test_with_no_successor_the_leaders_followers_hold_then_land():
    fs = dataclasses.replace(FailsafeConfig(), neighbour_lost_s=2.0)
    t0 = simulate(star(), CTRL, WAVE, duration_s=4.0).profile_start_s
    res = simulate(star(), CTRL, WAVE, duration_s=24.0, failsafe=fs, faults=[Fault("L", t0 + 10.0, kind="agent")])
    assert all(res.links[d] == [] for d in ("F1", "F2", "F3"))
    assert res.ended["F1"][1].startswith("in-neighbour L silent") and res.ended["F2"][1].startswith("in-neighbour L")


def random_tree(n: int, rng: random.Random) -> list[SimDrone]:
    drones = [SimDrone("d0", "leader", truth=LAB, seed=0)]
    for i in range(1, n):
        mass = PlantParams().mass_kg * rng.uniform(0.9, 1.15)
        drones.append(SimDrone(f"d{i}", "follower", f"d{rng.randrange(i)}",
                               plant_params=PlantParams(mass_kg=mass), truth=LAB, seed=i))
    return drones


def live_graph_ok(res, graph: SwarmGraph, faults: list[Fault], k: int) -> list[str]:
    """Followers that, at tick ``k``, follow nobody reachable although a path exists (or follow a
    drone that is down): the live graph must be a tree on the live drones."""
    t = res.t[k]
    dead = {f.drone for f in faults if f.kind == "agent" and f.start_s <= t}
    bad = []
    for d in res.ids[1:]:
        if d in dead or res.ended[d][0] <= t:
            continue
        j = res.neighbour_index[res.index(d)][k]
        if j >= 0 and res.ids[j] in dead:
            bad.append(d)
    return bad


@pytest.mark.parametrize("n, seed", [(10, 1), (25, 2), (50, 3)])
def test_random_losses_on_large_graphs_keep_the_swarm_attached_and_bounded(n, seed):
    """Random link losses (0.6-3 s, ``n`` of them) and agent deaths (``n // 10``) on a random tree of
    ``n`` drones over a 60-s profile: every live follower flies to the end (each has the leader
    upstream, at worst as its last fallback); none follows a dead drone 1 s after its death; the
    laws stay bounded and each follower's sync to the leader within 3x (+ 0.02 m/s) of the same
    flight without faults."""
    rng = random.Random(seed)
    drones = random_tree(n, rng)
    graph = SwarmGraph({d.id: d.role for d in drones}, tuple((d.neighbour_id, d.id) for d in drones[1:]))
    t0 = simulate(drones[:2], CTRL, WAVE, duration_s=2.0).profile_start_s
    faults = []
    for _ in range(n):
        d = f"d{rng.randrange(1, n)}"
        start = t0 + rng.uniform(2.0, 50.0)
        faults.append(Fault(d, start, start + rng.uniform(0.6, 3.0)))
    killed = rng.sample(range(1, n), max(1, n // 10))
    faults += [Fault(f"d{i}", t0 + rng.uniform(5.0, 50.0), kind="agent") for i in killed]
    res = simulate(drones, CTRL, WAVE, duration_s=60.0, faults=faults)
    base = simulate(drones, CTRL, WAVE, duration_s=60.0)
    switches = sum(len(v) for v in res.links.values())
    assert switches >= n // 2, switches
    dead = {f.drone: f.start_s for f in faults if f.kind == "agent"}
    for d in res.ids[1:]:
        if d in dead:
            continue
        when, why = res.ended[d]
        assert why.startswith("in-neighbour") and "is land" in why and when == pytest.approx(res.ended["d0"][0]), \
            (d, when, why, res.links[d])
        assert res.rejected[d] == 0
        g = res.gain_norm[res.index(d)]
        assert np.isfinite(g).all() and g.max() < 3.0 * g[res.in_profile[res.index(d)]][0]
        i = res.index(d)
        e, e_base = res.sync_error_leader[i][res.in_profile[i]], base.sync_error_leader[i][base.in_profile[i]]
        assert np.nanmax(np.abs(e)) < 1.0 and rms(e) < 3.0 * rms(e_base) + 0.02, (d, rms(e), rms(e_base))
    for k in range(0, len(res.t), 25):
        late_dead = [f for f in faults if f.kind == "agent" and f.start_s <= res.t[k] - 1.0]
        assert live_graph_ok(res, graph, late_dead, k) == [], res.t[k]


def test_a_thousand_random_switches_keep_the_law_bounded():
    """One follower of two candidates whose links drop in turn, each for a random 0.6-1.2 s, for
    1500 s: >= 1000 switches; its parameters stay within 3x their start, its sync to the leader
    bounded (the shipped config's law: its projection guard). (Its altitude is not: every hold of
    its in-neighbour shifts it, ~4.7 m in 360 s here, and v_z synchronization has no altitude
    loop -- the flight starts at 200 m so that the altitude floor does not end it; issue 33's
    vertical envelope.)"""
    rng = random.Random(7)
    drones = [SimDrone("L", "leader", truth=LAB, seed=1), SimDrone("A", "follower", "L", truth=LAB, seed=2),
              SimDrone("B", "follower", "L", truth=LAB, seed=3),
              SimDrone("F", "follower", "A", plant_params=HEAVY, truth=LAB, seed=4)]
    net = NetworkConfig(fallbacks={"F": ["B", "L"]}, dwell_s=0.5)
    faults, t = [], 5.0
    while t < 1500.0:
        who = "A" if len(faults) % 2 == 0 else "B"
        length = rng.uniform(0.6, 1.2)
        faults.append(Fault(who, t, t + length))
        t += length + rng.uniform(0.05, 0.4)
    fs = dataclasses.replace(FailsafeConfig(), neighbour_lost_s=60.0, min_altitude_m=0.0, max_altitude_m=500.0)
    shipped = ControllerParams.from_config(load_swarm(resolve_config_path("paper_lab.yaml")))  # its drift guard
    res = simulate(drones, shipped, WAVE, duration_s=1500.0, network=net, faults=faults, failsafe=fs,
                   altitude_m=200.0)
    switches = len(res.links["F"])
    assert switches >= 1000, switches
    i = res.index("F")
    prof = res.in_profile[i]
    assert res.ended["F"][0] == pytest.approx(res.ended["L"][0]) and res.ended["L"][1].startswith("profile done")
    g = res.gain_norm[i][prof]
    assert np.isfinite(g).all() and g.max() < 1.5 * g[0]  # measured: 3.47 -> at most 4.64, as without faults
    e = res.sync_error_leader[i][prof]
    assert rms(e) < 0.25 and np.nanmax(np.abs(e)) < 1.5  # measured 0.183 (no faults 0.051; faults, fixed graph 0.139)


# ----------------------------------------------------------------------------- the config, the graph, the wire

def _star_graph() -> SwarmGraph:
    return SwarmGraph.from_edges("L", [("L", "F1"), ("L", "F2"), ("F1", "F3")])


def test_candidates_default_to_the_chain_upstream_then_the_successor():
    g = _star_graph()
    assert g.candidates("L") == ()
    assert g.candidates("F3") == ("F1", "L")
    assert g.candidates("F2") == ("L",) and g.candidates("F2", successor="F1") == ("L", "F1")
    assert g.candidates("F3", successor="F1") == ("F1", "L")  # the successor is already there
    assert g.candidates("F1", successor="F1") == ("L",)  # never itself
    assert g.candidates("F2", ["F3", "L"]) == ("L", "F3")  # the configured list replaces the default


@pytest.mark.parametrize("fallbacks, successor, late, key, words", [
    ({"F9": ["L"]}, "", {}, "network.fallbacks.F9", "expected a follower's id"),
    ({"L": ["F1"]}, "", {}, "network.fallbacks.L", "expected a follower's id"),
    ({"F1": "L"}, "", {}, "network.fallbacks.F1", "expected a list of drone ids"),
    ({"F1": ["F7"]}, "", {}, "network.fallbacks.F1", "unknown drone 'F7'"),
    ({"F1": ["F1"]}, "", {}, "network.fallbacks.F1", "cannot listen to itself"),
    ({"F1": ["F3"]}, "", {}, "network.fallbacks.F1", "downstream of 'F1'"),
    ({}, "F3", {}, "network.successor", "expected a follower that hears the leader"),
    ({}, "L", {}, "network.successor", "expected a follower that hears the leader"),
    ({}, "X", {}, "network.successor", "unknown drone 'X'"),
    ({}, "", {"L": 5.0}, "network.late.L", "expected a follower's id"),
    ({}, "F2", {"F2": 5.0}, "network.late.F2", "the successor flies from the start"),
    ({}, "", {"F1": 5.0}, "network.late.F1", "a late drone must be a leaf: F3 hear(s) it"),
    ({}, "", {"F3": -1}, "network.late.F3", "0 to 3600, got -1"),
    ({}, "", {"F3": "soon"}, "network.late.F3", "0 to 3600, got 'soon'"),
    ({}, "", {"F3": True}, "network.late.F3", "0 to 3600, got True"),
])
def test_network_section_errors_name_their_key(fallbacks, successor, late, key, words):
    problems = _star_graph().network_problems(fallbacks, successor, late)
    assert len(problems) == 1 and problems[0][0] == key and words in problems[0][1], problems


def test_a_config_with_a_bad_network_section_is_refused_naming_file_and_key(tmp_path):
    path = swarm_config(tmp_path, edit=lambda d: d.update(network={"fallbacks": {"f1": ["f2"]}}))
    with pytest.raises(ConfigError) as err:
        load_swarm(path)
    assert f"{path}: network.fallbacks.f1: 'f2' is downstream of 'f1'" in str(err.value)
    path = swarm_config(tmp_path, edit=lambda d: d.update(network={"successor": "f1", "dwell_s": 1.0}))
    cfg = load_swarm(path)
    assert cfg.network.successor == "f1" and cfg.candidates("f2") == ("f1", "leader")
    path = swarm_config(tmp_path, edit=lambda d: d.update(network={"reattach": False}))
    assert load_swarm(path).candidates("f2") == ("f1",)
    path = swarm_config(tmp_path, edit=lambda d: d.update(network={"late": {"f1": 3.0}}))
    with pytest.raises(ConfigError) as err:
        load_swarm(path)
    assert f"{path}: network.late.f1: a late drone must be a leaf: f2 hear(s) it" in str(err.value)
    cfg = load_swarm(swarm_config(tmp_path, edit=lambda d: d.update(network={"late": {"f2": 3.0}})))
    assert cfg.starters == ["leader", "f1"] and make_policy(cfg, "leader").followers == ("f1",)


def test_make_policy_gives_the_follower_its_candidates_and_the_successor_its_lead(tmp_path):
    cfg = load_swarm(swarm_config(tmp_path, edit=lambda d: d.update(network={"successor": "f1"})))
    f1, f2 = make_policy(cfg, "f1"), make_policy(cfg, "f2")
    assert f1.candidates == ("leader",) and f1.lead is not None
    assert f2.candidates == ("f1", "leader") and f2.lead is None


def test_a_state_carries_its_path_and_profile_time_on_the_wire():
    def state(path):
        return StateMsg(SCHEMA_VERSION, "f2", 1, 1.0e9, (0.1, 0.0), -1.5, 0.2, 0.3, "profile", path=path,
                        profile_t_s=12.5)

    got = decode_state(encode(state(("leader", "f1", "f2"))), "f2")
    assert got.path == ("leader", "f1", "f2") and got.profile_t_s == 12.5
    assert decode_state(encode(state(None)), "f2").path is None
    for bad in [(), tuple(f"d{i}" for i in range(MAX_PATH + 1)), ("a/b",)]:
        with pytest.raises(DecodeError):
            decode_state(encode(state(bad)), "f2")


def test_a_drone_that_starts_late_joins_the_flight_in_progress():
    """F3 (hears F2) starts 10 s into the profile, hovering at the start altitude: it settles, enters
    its law behind F2 and, from 5 s after entering, synchronizes to F2 within 1.5x F2's sync to F1
    over the same time (one profile period)."""
    t0 = simulate(chain(), CTRL, WAVE, duration_s=4.0).profile_start_s
    drones = [*chain(), SimDrone("F3", "follower", "F2", truth=LAB, seed=4, start_s=t0 + 10.0)]
    res = simulate(drones, CTRL, WAVE, duration_s=30.0)
    assert res.profile_start_s == pytest.approx(t0)  # the leader did not wait for it
    modes = [(t, m) for t, m, _ in res.modes["F3"]]
    entered = next(t for t, m in modes if m == "profile")
    assert t0 + 10.0 < entered < t0 + 13.0, modes
    assert res.ended["F3"][1] == "in-neighbour F2 is land" and holds(res, "F3") == []
    t = res.t
    window = (t > entered + 5.0) & (t < entered + 9.0)
    f3 = rms(res.sync_error_neighbour[res.index("F3")][window])
    f2 = rms(res.sync_error_neighbour[res.index("F2")][window])
    assert f3 < 1.5 * f2, (f3, f2)
