"""Agents per process: period error, tick latency, missed ticks, end-to-end latency and memory.

Flies the shipped star with N-1 followers of the leader (N = 1: the leader alone) as
``swarmctl fly`` does — the N agents in this process, one event loop, the mock PX4 fleet in its
child process, real MAVSDK over real UDP — at each rate, through mosquitto (default) or the
embedded broker, and reports per (N, rate), over the ticks of the profile:

* period error |tick interval - 1/rate| p50 / p99 / max over all agents [ms], and the worst
  agent's p99; missed ticks = intervals longer than 1.5 periods (a tick the loop did not run);
* tick latency: from the tick's start to its setpoint having been handed to MAVSDK [ms];
* end-to-end latency leader telemetry -> follower setpoint [ms]: stamped when the leader's
  LOCAL_POSITION_NED sample reaches the agent (MAVSDK's position-velocity callback), and when a
  follower's setpoint computed from the leader state carrying that sample has been handed to
  MAVSDK; the first such setpoint of every follower counts. Split into leader wait (sample in ->
  leader's state published), relay (published -> follower's bus accepted it) and follower wait
  (accepted -> setpoint out);
* memory: peak resident set of this process per run; per agent, the slope between the smallest
  and the largest N (the runs go one after another in this process, so RSS only grows);
* "sustained": every agent's period-error p99 within the target (default 2 ms, the issue's 100 Hz
  target) and no missed tick.

Usage: ``python bench/bench_scale.py [--agents 1 3 10 30] [--rates 50 100 250] [--duration 8]
[--broker mosquitto|embedded] [--target-ms 2] [--tick-on clock data] [--uvloop]``
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import itertools
import os
import platform
import socket
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml

from swarmctl.agent import Agent
from swarmctl.bus.broker import EmbeddedBroker, MosquittoBroker
from swarmctl.config import SHIPPED_CONFIGS, load_swarm
from swarmctl.fly import fly_swarm
from swarmctl.link.drone_link import DroneLink


def machine() -> str:
    """One line describing this machine."""
    load = os.getloadavg()
    cpu = "?"
    if os.path.exists("/proc/cpuinfo"):
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")), "?")
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs ({cpu}), Python "
            f"{platform.python_version()}, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for ln in f:
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024.0
    return float("nan")


def pct(v, q) -> float:
    return float(np.percentile(v, q)) if len(v) else float("nan")


def free_udp_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class Probe:
    """Stamps on the tick path of every agent of this process (monotonic clock)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.tick_start: dict[str, float] = {}
        self.tick_latency: dict[str, list[float]] = defaultdict(list)
        self.pv_in: dict[float, float] = {}  # leader sample's pv_time_s -> itself (the stamp at message in)
        self.published: dict[int, tuple[float, float]] = {}  # leader seq -> (pv_time_s, publish time)
        self.used: dict[str, set[int]] = defaultdict(set)  # follower -> leader seqs already counted
        self.e2e: list[tuple[float, float, float]] = []  # (leader wait, relay, follower wait) [s]
        self.profile_only = True

    def install(self) -> None:
        probe = self
        orig_tick, orig_set = Agent._tick, DroneLink.set_attitude

        def tick(agent, now, tick_dt_s):
            probe.tick_start[agent.drone.id] = now
            agent._probe_nb = None
            if agent.neighbour is not None and agent.mode == "profile":
                nb = agent.bus.latest(agent.neighbour)
                if nb is not None:
                    agent._probe_nb = (nb[0].seq, agent.bus._slots[agent.neighbour].recv_s)
            orig_tick(agent, now, tick_dt_s)  # its state published: core.seq
            if agent.neighbour is None and agent.mode == "profile":
                probe.published[agent.core.seq] = (agent.link.state.pv_time_s, time.monotonic())

        async def set_attitude(link, *a):
            await orig_set(link, *a)
            t = time.monotonic()
            agent = link._probe_agent
            start = probe.tick_start.get(agent.drone.id)
            if start is not None and agent.mode == "profile":
                probe.tick_latency[agent.drone.id].append(t - start)
            nb = getattr(agent, "_probe_nb", None)
            if nb is not None and nb[0] not in probe.used[agent.drone.id] and nb[0] in probe.published:
                probe.used[agent.drone.id].add(nb[0])
                pv_t, pub_t = probe.published[nb[0]]
                probe.e2e.append((pub_t - pv_t, nb[1] - pub_t, t - nb[1]))

        orig_init = Agent.__init__

        def init(agent, *a, **kw):
            orig_init(agent, *a, **kw)
            agent.link._probe_agent = agent

        Agent.__init__, Agent._tick, DroneLink.set_attitude = init, tick, set_attitude


def star_config(n: int, rate_hz: float, duration_s: float, tmp: Path, tick_on: str = "clock") -> Path:
    data = yaml.safe_load((SHIPPED_CONFIGS / "star.yaml").read_text())
    data["control"]["leader"]["gains"] = str(SHIPPED_CONFIGS / data["control"]["leader"]["gains"])
    proto = copy.deepcopy(data["drones"][1])
    drones = [data["drones"][0]]
    for i in range(1, n):
        d = copy.deepcopy(proto)
        d["id"], d["system_id"], d["mocap_body"] = f"f{i}", i + 1, f"f{i}"
        d["sim"]["seed"] = i + 1
        drones.append(d)
    for d, port in zip(drones, free_udp_ports(n), strict=True):
        d["url"] = f"udpin://0.0.0.0:{port}"
    data["drones"] = drones
    data["edges"] = [f"leader -> f{i}" for i in range(1, n)]
    data["swarm"] = f"bench{n}"
    data["loop_rate_hz"] = rate_hz
    data["tick_on"] = tick_on
    data["profile"]["duration_s"] = duration_s
    path = tmp / f"star_{n}_{int(rate_hz)}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


async def one(n: int, rate_hz: float, duration_s: float, broker_kind: str, tmp: Path, probe: Probe,
              tick_on: str = "clock") -> dict:
    from swarmctl.flight_log import read_log

    cfg = load_swarm(star_config(n, rate_hz, duration_s, tmp, tick_on))
    broker = MosquittoBroker() if broker_kind == "mosquitto" else EmbeddedBroker()
    await (broker.astart() if broker_kind == "mosquitto" else broker.start())
    probe.reset()
    rss0 = rss_mb()
    peak = [rss0]

    async def sample_rss():
        while True:
            peak[0] = max(peak[0], rss_mb())
            await asyncio.sleep(0.5)

    sampler = asyncio.create_task(sample_rss())
    run_dir = tmp / f"run_{n}_{int(rate_hz)}_{tick_on}"
    run_dir.mkdir()
    try:
        summary = await fly_swarm(cfg, run_dir, broker=broker.url, progress=False)
    finally:
        sampler.cancel()
        await (broker.astop() if broker_kind == "mosquitto" else broker.stop())
    errs, worst_p99, missed, achieved = [], 0.0, 0, []
    for d in cfg.drones:
        cols = read_log(run_dir / f"{d.id}.csv")
        prof = np.asarray(cols["mode"]) == "profile"
        dt = np.asarray(cols["tick_dt_s"])[prof][1:]
        t = np.asarray(cols["t_s"])[prof]
        if len(dt) < 2:
            worst_p99 = float("inf")
            continue
        e = np.abs(dt - 1.0 / rate_hz) * 1e3
        errs.append(e)
        worst_p99 = max(worst_p99, pct(e, 99))
        missed += int(np.sum(dt > 1.5 / rate_hz))
        achieved.append((len(t) - 1) / (t[-1] - t[0]))
    err = np.concatenate(errs) if errs else np.array([])
    lat = np.concatenate([np.asarray(v) for v in probe.tick_latency.values()]) * 1e3 if probe.tick_latency \
        else np.array([])
    e2e = np.asarray(probe.e2e) * 1e3 if probe.e2e else np.zeros((0, 3))
    tot = e2e.sum(axis=1) if len(e2e) else np.array([])
    holds = sum(1 for d in cfg.drones if "hold" in read_log(run_dir / f"{d.id}.csv")["mode"])
    sync = [v.get("rms_sync_leader_mps") for v in summary["drones"].values() if v.get("role") == "follower"]
    sync = [s for s in sync if s is not None]
    return {
        "n": n, "rate": rate_hz, "achieved_min": min(achieved) if achieved else float("nan"),
        "err_p50": pct(err, 50), "err_p99": pct(err, 99), "err_max": float(err.max()) if len(err) else float("nan"),
        "worst_p99": worst_p99, "missed": missed,
        "lat_p50": pct(lat, 50), "lat_p99": pct(lat, 99), "lat_max": float(lat.max()) if len(lat) else float("nan"),
        "e2e_n": len(tot), "e2e_p50": pct(tot, 50), "e2e_p99": pct(tot, 99),
        "e2e_max": float(tot.max()) if len(tot) else float("nan"),
        "e2e_parts_p50": [pct(e2e[:, k], 50) for k in range(3)] if len(e2e) else [],
        "e2e_parts_p99": [pct(e2e[:, k], 99) for k in range(3)] if len(e2e) else [],
        "rss_mb": peak[0],
        "landed": summary.get("all_landed"), "holds": holds,
        "sync_med": float(np.median(sync)) if sync else float("nan"),
    }


async def main(args) -> None:
    print(f"machine: {machine()}")
    print(f"setpoints: {'thread pool (OffboardAsync)' if args.executor_setpoint else 'direct on the loop'}")
    print(f"ticks on: {' and '.join(args.tick_on)} (tick_on); event loop: "
          f"{type(asyncio.get_running_loop()).__module__}")
    print(f"broker: {args.broker}; star (leader + N-1 followers), {args.duration:g} s profile; target: every "
          f"agent's period-error p99 < {args.target_ms:g} ms and no missed tick\n")
    hdr = (f"{'tick':>5} {'N':>3} {'rate':>5} {'min Hz':>7} {'err p50':>8} {'p99':>6} {'max':>7} {'worst p99':>9} "
           f"{'missed':>6} "
           f"{'tick lat p50/p99/max':>21} {'e2e p50/p99/max (n)':>26} {'wait/relay/wait p50, p99':>28} "
           f"{'RSS MB':>7} {'sync':>6} {'holds':>5} {'ok':>3}")
    print(hdr)
    probe = Probe()
    probe.install()
    peak: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n, rate, tick_on in itertools.product(args.agents, args.rates, args.tick_on):
            r = await one(n, rate, args.duration, args.broker, Path(tmp), probe, tick_on)
            peak[n] = max(peak.get(n, 0.0), r["rss_mb"])
            ok = r["worst_p99"] < args.target_ms and r["missed"] == 0 and r["landed"]
            parts = ("/".join(f"{p:.1f}" for p in r["e2e_parts_p50"]) + " p99 "
                     + "/".join(f"{p:.1f}" for p in r["e2e_parts_p99"])) if r["e2e_parts_p50"] else "-"
            e2e = (f"{r['e2e_p50']:.2f}/{r['e2e_p99']:.2f}/{r['e2e_max']:.1f} ({r['e2e_n']})"
                   if r["e2e_n"] else "-")
            print(f"{tick_on:>5} {n:>3} {rate:>5g} {r['achieved_min']:>7.2f} {r['err_p50']:>8.3f} "
                  f"{r['err_p99']:>6.2f} {r['err_max']:>7.2f} {r['worst_p99']:>9.2f} {r['missed']:>6} "
                  f"{r['lat_p50']:>6.3f}/{r['lat_p99']:.2f}/{r['lat_max']:.1f} {e2e:>26} {parts:>28} "
                  f"{r['rss_mb']:>7.1f} {r['sync_med']:>6.3f} {r['holds']:>5} {'yes' if ok else 'no':>3}",
                  flush=True)
    lo, hi = min(peak), max(peak)
    if hi > lo:
        print(f"\nmemory per agent: {(peak[hi] - peak[lo]) / (hi - lo):.2f} MB "
              f"(peak RSS {peak[lo]:.0f} MB at N={lo}, {peak[hi]:.0f} MB at N={hi})")
    print(f"\nmachine at the end: {machine()}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[1, 3, 10, 30])
    parser.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 250.0])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--broker", choices=("embedded", "mosquitto"), default="mosquitto")
    parser.add_argument("--target-ms", type=float, default=2.0)
    parser.add_argument("--tick-on", nargs="+", choices=("clock", "data"), default=["clock", "data"],
                        help="what starts a tick (the config's tick_on); each is run")
    parser.add_argument("--executor-setpoint", action="store_true",
                        help="send setpoints through MAVSDK's asyncio wrapper (thread pool), as before issue 14")
    parser.add_argument("--uvloop", action="store_true", help="run the agents on uvloop (pip install uvloop)")
    args = parser.parse_args()
    if args.executor_setpoint:
        orig_connect = DroneLink.connect

        async def connect(link, *a, **kw):
            await orig_connect(link, *a, **kw)
            link._offboard_sync = None

        DroneLink.connect = connect
    if args.uvloop:
        import uvloop

        uvloop.run(main(args))
    else:
        asyncio.run(main(args))
