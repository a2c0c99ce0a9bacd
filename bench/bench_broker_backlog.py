"""How late the followers' in-neighbour states get when ``swarmctl fly``'s process is short of CPU.

Flies a config (default: the shipped mocap chain with a 12-s profile) once per case, each case a
broker and a number of CPU hogs (busy processes, one core each) running beside the flight, and
prints per follower the age of the in-neighbour state it flew on (``nb_delay_s``: its receiver's
wall clock minus its sender's stamp) and its RMS to the leader. Brokers: ``embedded`` (fly's
default, amqtt in a child process), ``inloop`` (amqtt in the agents' own loop, the layout before
2026-12-22) and ``mosquitto``. In the ``inloop`` case the fly process is sampled every 20 ms from
inside: the length of amqtt's broadcast queue (states waiting to be routed) and how late a 20-ms
sleep wakes (the event loop's own lag, what the ticks see).

    python bench/bench_broker_backlog.py                          # embedded 0 and 2 hogs, inloop 2, mosquitto 2
    python bench/bench_broker_backlog.py --cases inloop:3 embedded:3 --duration 24

Each flight is a child process (``python bench/bench_broker_backlog.py --fly ...``), so the
sampler patches only its own copy of swarmctl; mosquitto is started per case on a free port.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from swarmctl.bus.broker import MosquittoBroker


def _hog() -> None:
    while True:
        pass


def _fly_sampled(argv: list[str], samples_path: str) -> int:
    """``swarmctl fly`` in this process, the embedded broker's queue and loop lag sampled."""
    from swarmctl.bus import broker as broker_module
    from swarmctl.cli import main

    start = broker_module.EmbeddedBroker.start

    async def sampled_start(self):
        started = await start(self)
        amqtt = self._broker  # amqtt's Broker: _broadcast_queue is the routing backlog (private)

        async def sample() -> None:
            loop = asyncio.get_running_loop()
            with open(samples_path, "w") as out:
                while True:
                    t0 = loop.time()
                    await asyncio.sleep(0.02)
                    out.write(f"{amqtt._broadcast_queue.qsize()} {1e3 * (loop.time() - t0 - 0.02):.2f}\n")

        self._bench_sampler = asyncio.ensure_future(sample())
        return started

    broker_module.EmbeddedBroker.start = sampled_start
    # the layout before 2026-12-22: amqtt in the agents' process and loop, where it can be sampled
    broker_module.AmqttProcess = lambda **_: broker_module.EmbeddedBroker()
    return main(argv)


def _ms(seconds: float | None) -> str:
    return "     -" if seconds is None else f"{1e3 * seconds:6.0f}"


def _num(value: float | None) -> str:
    return "    -" if value is None else f"{value:.3f}"


def fly_case(cfg: Path, broker: str, hogs: int, workdir: Path) -> dict:
    """One flight with ``hogs`` busy processes beside it; per-follower figures and the samples."""
    name = f"{broker}-{hogs}"
    runs, samples = workdir / f"runs-{name}", workdir / f"samples-{name}.txt"
    argv = ["fly", "--graph", str(cfg), "--figures", "none", "--runs", str(runs), "--json", "--quiet"]
    if broker not in ("embedded", "inloop", "mosquitto"):
        raise SystemExit(f"unknown broker {broker!r}: expected embedded, inloop or mosquitto")
    mosquitto = MosquittoBroker().start() if broker == "mosquitto" else None
    if mosquitto is not None:
        argv += ["--broker", mosquitto.url]
    procs = [multiprocessing.Process(target=_hog, daemon=True) for _ in range(hogs)]
    for p in procs:
        p.start()
    try:
        sampled = ["--fly", str(samples)] if broker == "inloop" else []
        out = subprocess.run([sys.executable, __file__, *sampled, *argv], capture_output=True, text=True, timeout=300)
    finally:
        for p in procs:
            p.terminate()
        if mosquitto is not None:
            mosquitto.terminate()
    lines = out.stdout.strip().splitlines()
    if not lines:
        raise SystemExit(f"{name}: fly exited {out.returncode} without a summary:\n{out.stderr[-2000:]}")
    summary = json.loads(lines[-1])
    result = {"case": name, "exit": out.returncode,
              "ends": {d: f"{v.get('mode')} ({v.get('reason')})" for d, v in summary["drones"].items()},
              "followers": {
        d: {k: v.get(k) for k in ("nb_delay_p50_s", "nb_delay_p99_s", "nb_delay_max_s", "rms_sync_leader_mps")}
        for d, v in summary["drones"].items() if v["role"] == "follower"}}
    if samples.exists():
        rows = [line.split() for line in samples.read_text().splitlines() if line.strip()]
        queue, lag_ms = [int(r[0]) for r in rows], [float(r[1]) for r in rows]
        result["queue_max"] = max(queue)
        result["queue_over_5_pct"] = 100.0 * sum(q > 5 for q in queue) / len(queue)
        result["loop_lag_p50_ms"] = statistics.median(lag_ms)
        result["loop_lag_max_ms"] = max(lag_ms)
    return result


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--fly":
        raise SystemExit(_fly_sampled(sys.argv[3:], sys.argv[2]))
    if len(sys.argv) > 1 and sys.argv[1] == "fly":  # the embedded and mosquitto cases: fly as shipped
        from swarmctl.cli import main as cli_main

        raise SystemExit(cli_main(sys.argv[1:]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=None, help="swarm config (default: the shipped three_chain_mocap.yaml)")
    ap.add_argument("--duration", type=float, default=12.0, help="profile length [s]")
    ap.add_argument("--cases", nargs="+", default=["embedded:0", "embedded:2", "inloop:2", "mosquitto:2"],
                    help="BROKER:HOGS; BROKER embedded (fly's default: amqtt in a child process), inloop "
                         "(amqtt in the agents' loop, as before 2026-12-22, sampled) or mosquitto")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"machine: {platform.platform()}, cpu_count={os.cpu_count()}, Python {platform.python_version()}, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, {time.strftime('%Y-%m-%d %H:%M')}")
    from swarmctl.config import resolve_config_path

    source = Path(args.config) if args.config else resolve_config_path("three_chain_mocap.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        data = yaml.safe_load(source.read_text())
        data["profile"]["duration_s"] = args.duration
        cfg = workdir / source.name  # its model files resolve among the shipped ones (config.py)
        cfg.write_text(yaml.safe_dump(data))
        print("case            follower  delay p50 / p99 / max [ms]  RMS to leader [m/s]  "
              "broadcast queue max (% of samples > 5)  loop lag p50 / max [ms]")
        for case in args.cases:
            broker, hogs = case.split(":")
            r = fly_case(cfg, broker, int(hogs), workdir)
            extra = (f"{r['queue_max']:5d} ({r['queue_over_5_pct']:4.1f} %)  "
                     f"{r['loop_lag_p50_ms']:.1f} / {r['loop_lag_max_ms']:.0f}") if "queue_max" in r else "-"
            if r["exit"] != 0:
                print(f"{r['case']:15s} fly exited {r['exit']}: " + "; ".join(f"{d} {e}" for d, e in r["ends"].items()))
            for d, f in r["followers"].items():
                print(f"{r['case']:15s} {d:8s}  {_ms(f['nb_delay_p50_s'])} / {_ms(f['nb_delay_p99_s'])} / "
                      f"{_ms(f['nb_delay_max_s'])}          {_num(f['rms_sync_leader_mps'])}              {extra}")


if __name__ == "__main__":
    main()
