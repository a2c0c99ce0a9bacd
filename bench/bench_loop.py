"""Control-loop rate, period jitter and leader->follower relay latency of a real flight.

Flies the three-drone chain (mock PX4 fleet in a child process, agents in this process, as
``swarmctl fly`` does) at 50, 100 and 250 Hz and reports, per rate:

* achieved tick rate of every agent during the profile;
* period error |dt - 1/rate| of the ticks, p50 / p99 / max [ms];
* relay latency of the leader's state through the broker (receiver wall clock - sender stamp,
  measured by an observer subscribed like a follower), p50 / p99 / max [ms].

Usage: ``python bench/bench_loop.py [--broker embedded|mosquitto] [--rates 50 100 250] [--duration 12]``
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import tempfile
from pathlib import Path

import numpy as np
import yaml

from swarmctl.bus.broker import EmbeddedBroker, MosquittoBroker
from swarmctl.config import SHIPPED_CONFIGS, load_swarm
from swarmctl.flight_log import read_log
from swarmctl.fly import fly_swarm
from swarmctl.security.join import member_bus, prepare
from swarmctl.security.store import GROUND


def machine() -> str:
    """One line describing this machine."""
    load = os.getloadavg()
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")


def pct(v, q) -> float:
    return float(np.percentile(v, q)) if len(v) else float("nan")


async def one_rate(rate_hz: float, duration_s: float, broker_kind: str, tmp: Path) -> dict:
    data = yaml.safe_load((SHIPPED_CONFIGS / "three_chain.yaml").read_text())
    data["control"]["leader"]["gains"] = str(SHIPPED_CONFIGS / data["control"]["leader"]["gains"])
    data["loop_rate_hz"] = rate_hz
    data["profile"]["duration_s"] = duration_s
    path = tmp / f"chain_{int(rate_hz)}.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = load_swarm(path)
    broker = MosquittoBroker() if broker_kind == "mosquitto" else EmbeddedBroker()
    if broker_kind == "mosquitto":
        await broker.astart()
    else:
        await broker.start()
    latencies: list[float] = []
    prepare(cfg)  # the swarm's keys (fly makes them on first use): states are authenticated by default
    observer = member_bus(cfg, broker.url, "bench-observer", ["leader"], member=GROUND, role="ground",
                          on_state=lambda drone, msg: latencies.append(observer.wall_clock() - msg.t_s)
                          if msg.mode == "profile" else None)
    await observer.start()
    run_dir = tmp / f"run_{int(rate_hz)}"
    run_dir.mkdir()
    try:
        await fly_swarm(cfg, run_dir, broker=broker.url, progress=False)
    finally:
        await observer.close()
        if broker_kind == "mosquitto":
            await broker.astop()
        else:
            await broker.stop()
    out = {"rate_hz": rate_hz, "agents": {}}
    for d in ("leader", "f1", "f2"):
        cols = read_log(run_dir / f"{d}.csv")
        prof = np.asarray(cols["mode"]) == "profile"
        dt = np.asarray(cols["tick_dt_s"])[prof][1:]
        t = np.asarray(cols["t_s"])[prof]
        err_ms = np.abs(dt - 1.0 / rate_hz) * 1e3
        out["agents"][d] = {"achieved_hz": (len(t) - 1) / (t[-1] - t[0]), "p50_ms": pct(err_ms, 50),
                            "p99_ms": pct(err_ms, 99), "max_ms": float(np.max(err_ms))}
    lat = np.asarray(latencies) * 1e3
    out["relay"] = {"n": len(lat), "p50_ms": pct(lat, 50), "p99_ms": pct(lat, 99),
                    "max_ms": float(np.max(lat)) if len(lat) else float("nan")}
    return out


async def main(args) -> None:
    print(f"machine: {machine()}")
    print(f"broker: {args.broker}; three-drone chain, {args.duration:g} s profile per rate\n")
    print(f"{'rate':>6} {'drone':>7} {'achieved Hz':>12} {'|dt err| p50':>13} {'p99':>8} {'max':>8}   "
          f"relay p50 / p99 / max [ms]")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            res = await one_rate(rate, args.duration, args.broker, Path(tmp))
            relay = res["relay"]
            for k, (d, a) in enumerate(res["agents"].items()):
                tail = (f"   {relay['p50_ms']:.2f} / {relay['p99_ms']:.2f} / {relay['max_ms']:.2f} (n={relay['n']})"
                        if k == 0 else "")
                print(f"{rate:>6g} {d:>7} {a['achieved_hz']:>12.2f} {a['p50_ms']:>11.3f} ms {a['p99_ms']:>6.3f} ms "
                      f"{a['max_ms']:>6.2f} ms{tail}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--broker", choices=("embedded", "mosquitto"), default="embedded")
    parser.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 250.0])
    parser.add_argument("--duration", type=float, default=12.0)
    asyncio.run(main(parser.parse_args()))
