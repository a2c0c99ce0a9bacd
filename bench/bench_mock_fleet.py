"""How many mock PX4 vehicles one process serves with the telemetry rates still met.

For each fleet size N the fleet runs in a child process (so its CPU is measured alone,
with ``time.process_time`` inside the child); every vehicle hovers under its own AUTO
controller (the expensive path: physics + controller + all default streams). The parent
listens on N UDP ports like N ground stations and counts, per vehicle, how many
ATTITUDE / LOCAL_POSITION_NED / GLOBAL_POSITION_INT / HEARTBEAT… arrive per second.

Usage::

    python bench/bench_mock_fleet.py                 # N = 1 5 10 15 20, 8 s each
    python bench/bench_mock_fleet.py --sizes 10 --duration-s 15

A size "meets rates" when every vehicle delivers >= 95 % of every default stream rate and
the simulated clock kept real time (real-time factor >= 0.98).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import subprocess
import sys
import time
from collections import Counter

from swarmctl.sim.vehicle import DEFAULT_STREAM_RATES_HZ

CHECKED = ("HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
           "GLOBAL_POSITION_INT", "ODOMETRY", "SYS_STATUS", "EXTENDED_SYS_STATE")


def _msg_ids() -> dict[int, str]:
    from pymavlink.dialects.v20 import common as mavlink

    return {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in DEFAULT_STREAM_RATES_HZ}


# ---------------------------------------------------------------- child: the fleet
async def _serve(ports: list[int], duration_s: float) -> dict:
    from swarmctl.sim.fleet import Fleet, VehicleOptions
    from swarmctl.sim.px4_modes import FlightMode

    options = [VehicleOptions(system_id=i + 1, client_port=p, ready_after_s=0.2)
               for i, p in enumerate(ports)]
    async with Fleet(options) as fleet:
        await asyncio.sleep(0.5)
        for v in fleet:
            v.logic.set_mode(v.sim_time_s, FlightMode.AUTO_TAKEOFF)
            v.logic.arm(v.sim_time_s)
        print("READY", flush=True)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        sim0 = [v.sim_time_s for v in fleet]
        await asyncio.sleep(duration_s)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        rtf = min((v.sim_time_s - s0) / wall for v, s0 in zip(fleet, sim0, strict=True))
        return {"cpu_s": cpu, "wall_s": wall, "rtf_min": rtf,
                "slips": sum(v.counters.clock_slips for v in fleet),
                "airborne": sum(not v.plant.on_ground for v in fleet)}


def child_main(ports: list[int], duration_s: float) -> None:
    result = asyncio.run(_serve(ports, duration_s))
    print("RESULT " + json.dumps(result), flush=True)


# ---------------------------------------------------------------- parent: the listeners
def run_size(n: int, duration_s: float, warmup_s: float) -> dict:
    ids = _msg_ids()
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    proc = subprocess.Popen(
        [sys.executable, __file__, "--child", ",".join(map(str, ports)),
         "--duration-s", str(duration_s + warmup_s)],
        stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("READY"):
        raise RuntimeError(f"child failed: {line!r}")
    counts = [Counter() for _ in range(n)]
    t_start = time.perf_counter() + warmup_s
    t_end = t_start + duration_s
    import selectors

    sel = selectors.DefaultSelector()
    for i, s in enumerate(socks):
        sel.register(s, selectors.EVENT_READ, i)
    while True:
        now = time.perf_counter()
        if now >= t_end:
            break
        for key, _ in sel.select(timeout=0.05):
            s, i = key.fileobj, key.data
            while True:
                try:
                    data = s.recv(2048)
                except BlockingIOError:
                    break
                if now >= t_start and len(data) >= 10 and data[0] == 0xFD:
                    msg_id = data[7] | data[8] << 8 | data[9] << 16
                    counts[i][ids.get(msg_id, "other")] += 1
        # count by arrival time window only
    out = proc.communicate(timeout=60)[0]
    result = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT"))[7:])
    for s in socks:
        s.close()
    ratios = {}
    for name in CHECKED:
        want = DEFAULT_STREAM_RATES_HZ[name]
        got = [c[name] / duration_s for c in counts]
        ratios[name] = min(got) / want
    result.update(n=n, ratios=ratios, met=all(r >= 0.95 for r in ratios.values())
                  and result["rtf_min"] >= 0.98)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 5, 10, 15, 20])
    ap.add_argument("--duration-s", type=float, default=8.0)
    ap.add_argument("--warmup-s", type=float, default=2.0)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child_main([int(p) for p in args.child.split(",")], args.duration_s)
        return
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"cpu_count={os.cpu_count()} | python {platform.python_version()}")
    try:
        load = os.getloadavg()
        print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    print(f"default stream rates [Hz]: {dict(DEFAULT_STREAM_RATES_HZ)}")
    print(f"{'N':>3} {'CPU %core':>9} {'ms CPU/s/veh':>12} {'RTF min':>7} {'slips':>5} "
          f"{'air':>4}  worst stream ratio (delivered / configured)   met")
    for n in args.sizes:
        r = run_size(n, args.duration_s, args.warmup_s)
        cpu_frac = r["cpu_s"] / r["wall_s"]
        worst = min(r["ratios"], key=r["ratios"].get)
        print(f"{n:>3} {100 * cpu_frac:>8.1f}% {1000 * cpu_frac / n:>12.1f} "
              f"{r['rtf_min']:>7.3f} {r['slips']:>5} {r['airborne']:>4}  "
              f"{worst}={r['ratios'][worst]:.3f} "
              f"(ATTITUDE={r['ratios']['ATTITUDE']:.3f}, "
              f"LOCAL_POSITION_NED={r['ratios']['LOCAL_POSITION_NED']:.3f})   "
              f"{'yes' if r['met'] else 'NO'}", flush=True)


if __name__ == "__main__":
    main()
