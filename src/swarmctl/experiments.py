"""``swarmctl experiments``: the paper's experiments 2, 3 and 5 on the fast simulator.

No network, no MAVLink: the same controller objects as the agents, stepped in simulated time
with the shared plant model (:mod:`swarmctl.sim.fastsim`), the controller parameters of a
swarm config and its square-wave profile. It prints a table in the shape of the paper's
Table 1 (overshoot and settling time, PID against DMRAC) plus synchronization errors:

* Experiment 2 — a leader (PID) and a follower (DMRAC eq. 6a);
* Experiment 3 — added mass 20, 60, 80, 100, 120 g: on a PID-flown drone (the leader alone)
  against on a DMRAC follower of a nominal leader; both start from a bumpless hover;
* Experiment 5 — the config's whole graph (the three-drone chain by default: eq. 10 for f2),
  each drone with its ``sim:`` mass, payload and parameter spread.

Messages between drones arrive one control tick late, as through the bus.

Flights on the mock PX4 (``swarmctl fly``) and the battery experiment (``swarmctl endurance``)
cover the rest; docs/results.md compares all of them with the paper.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from swarmctl.config import SwarmConfig, load_swarm
from swarmctl.report import _clean, step_metrics

#: Experiment 3's added masses [kg].
PAYLOADS_KG = (0.02, 0.06, 0.08, 0.10, 0.12)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl experiments``."""
    parser.add_argument("--graph", default="three_chain.yaml", metavar="FILE",
                        help="swarm config: its drones (with their sim: mass, payload, spread), graph, controller "
                             "parameters and profile (default three_chain.yaml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="profile length [s] (default: the config's)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")


def _controller(cfg: SwarmConfig):
    from swarmctl.agent import adaptive_config
    from swarmctl.control.pid import PIDGains
    from swarmctl.sim.fastsim import ControllerParams

    g = cfg.leader_gains()
    t = cfg.control.thrust
    return ControllerParams(pid=PIDGains(g.kp, g.ki, g.kd, g.tau_f_s),
                            adaptive=adaptive_config(cfg, -math.inf, math.inf),
                            bumpless=True, thrust_min=t.thrust_min, thrust_max=t.thrust_max)


def _metrics(res, drone: str) -> dict:
    k = res.index(drone)
    t, vz, r = res.t, res.vz[k], res.r
    over, settle, steps = step_metrics(t, vz, r)
    half = t >= t[0] + (t[-1] - t[0]) / 2
    out = {"overshoot_pct": over, "settling_time_s": settle, "steps": steps,
           "rms_tracking_mps": float(np.sqrt(np.mean((vz - r) ** 2))),
           "thrust_variance": float(np.var(res.thrust_norm[k]))}
    if drone != res.ids[0]:
        e = res.sync_error_neighbour[k]
        out["rms_sync_neighbour_mps"] = float(np.sqrt(np.mean(e ** 2)))
        out["rms_sync_neighbour_second_half_mps"] = float(np.sqrt(np.mean(e[half] ** 2)))
        out["rms_sync_leader_mps"] = float(np.sqrt(np.mean(res.sync_error_leader[k] ** 2)))
    return out


def run_experiments(cfg: SwarmConfig, duration_s: float | None = None) -> dict:
    """Experiments 2, 3 and 5 on the fast simulator; plain-data results."""
    from swarmctl.agent import make_reference
    from swarmctl.graph import SwarmGraph
    from swarmctl.sim.fastsim import SimDrone, simulate
    from swarmctl.sim.plant import PlantParams
    from swarmctl.sim.sim_cmd import plant_params

    ctrl = _controller(cfg)
    ref = make_reference(cfg)
    duration = duration_s or cfg.profile.duration_s
    sim = dict(loop_rate_hz=cfg.loop_rate_hz, duration_s=duration, altitude_m=cfg.profile.start_altitude_m,
               delay_ticks=1)
    nominal = PlantParams.from_model()

    def with_payload(kg: float) -> PlantParams:
        return PlantParams.from_model(payload_kg=kg)

    graph = SwarmGraph.from_config(cfg)
    swarm = [SimDrone(d.id, d.role, (graph.in_neighbours(d.id) or [None])[0], plant_params(d)) for d in cfg.drones]
    exp2 = simulate([SimDrone("leader", "leader", None, nominal), SimDrone("f1", "follower", "leader", nominal)],
                    ctrl, ref, **sim)
    exp5 = simulate(swarm, ctrl, ref, **sim)
    exp3 = []
    for kg in PAYLOADS_KG:
        pid = simulate([SimDrone("leader", "leader", None, with_payload(kg))], ctrl, ref, **sim)
        mrac = simulate([SimDrone("leader", "leader", None, nominal),
                         SimDrone("f1", "follower", "leader", with_payload(kg))], ctrl, ref, **sim)
        exp3.append({"payload_kg": kg, "pid": _metrics(pid, "leader"), "dmrac": _metrics(mrac, "f1")})
    mean = (lambda rows, law, key: float(np.nanmean([r[law][key] for r in rows])))  # noqa: E731
    return _clean({
        "config": cfg.path, "loop_rate_hz": cfg.loop_rate_hz, "duration_s": duration,
        "profile": {"amplitude_mps": cfg.profile.amplitude_mps, "period_s": cfg.profile.period_s},
        "experiment_2": {"leader": _metrics(exp2, "leader"), "f1": _metrics(exp2, "f1")},
        "experiment_3": {"runs": exp3, "mean": {law: {k: mean(exp3, law, k) for k in
                                                      ("overshoot_pct", "settling_time_s", "rms_tracking_mps")}
                                                for law in ("pid", "dmrac")}},
        "experiment_5": {d.id: _metrics(exp5, d.id) for d in cfg.drones},
    })


def table(res: dict) -> str:
    """The results as the paper's Table 1 plus the detail rows."""
    def f(v, fmt=".2f"):
        return "-" if v is None else format(v, fmt)

    e2, e3m, e5 = res["experiment_2"], res["experiment_3"]["mean"], res["experiment_5"]
    lines = [f"Fast simulator, {res['config']}: ±{res['profile']['amplitude_mps']:g} m/s square wave, period "
             f"{res['profile']['period_s']:g} s, {res['duration_s']:g} s at {res['loop_rate_hz']:g} Hz", "",
             "| # | PID overshoot % | DMRAC overshoot % | PID Ts s | DMRAC Ts s |", "|---|---|---|---|---|",
             f"| 2 | {f(e2['leader']['overshoot_pct'])} | {f(e2['f1']['overshoot_pct'])} | "
             f"{f(e2['leader']['settling_time_s'])} | {f(e2['f1']['settling_time_s'])} |",
             f"| 3 | {f(e3m['pid']['overshoot_pct'])} | {f(e3m['dmrac']['overshoot_pct'])} | "
             f"{f(e3m['pid']['settling_time_s'])} | {f(e3m['dmrac']['settling_time_s'])} |", "",
             "Experiment 3, per added mass (PID: the drone flies the PID itself; DMRAC: follower of a nominal leader):",
             "| payload g | PID overshoot % | DMRAC overshoot % | PID Ts s | DMRAC Ts s | PID RMS err m/s | "
             "DMRAC RMS err m/s |", "|---|---|---|---|---|---|---|"]
    for row in res["experiment_3"]["runs"]:
        p, m = row["pid"], row["dmrac"]
        lines.append(f"| {row['payload_kg'] * 1000:.0f} | {f(p['overshoot_pct'])} | {f(m['overshoot_pct'])} | "
                     f"{f(p['settling_time_s'])} | {f(m['settling_time_s'])} | {f(p['rms_tracking_mps'], '.3f')} | "
                     f"{f(m['rms_tracking_mps'], '.3f')} |")
    lines += ["", "Experiment 5, the config's graph:", "| drone | overshoot % | Ts s | RMS sync to in-neighbour m/s |",
              "|---|---|---|---|"]
    for d, m in e5.items():
        lines.append(f"| {d} | {f(m['overshoot_pct'])} | {f(m['settling_time_s'])} | "
                     f"{f(m.get('rms_sync_neighbour_mps'), '.4f')} |")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run and print."""
    res = run_experiments(load_swarm(args.graph), args.duration)
    print(json.dumps(res) if args.json else table(res))
    return 0
