"""Benchmark: how much extra delay between the agents and their vehicles a swarm flies through.

A delay in the loop -- a telemetry radio, a Wi-Fi hop, a starved process -- eats the leader PID's
phase margin. Each row flies the config in the fast simulator (simulated time, the agents' own
controller objects; ``swarmctl experiment --backend fast``) with ``sim.truth.extra_delay_s`` set on
every drone, and prints per drone: v_z RMS error to the reference (leader) or second-half sync RMS
to the in-neighbour (followers), the largest |v_z| against ``failsafe.max_abs_vz_mps`` (past it a
real flight lands), the share of ticks at a thrust limit, and for a follower the peak of the
running RMS that ``failsafe.sync_lost_rms_mps`` judges, with the time into the profile at which
that rule would land it (the fast simulator itself runs no failsafe).

The delay is on the vehicle's input, which is where a round trip lands in this loop (telemetry
late and setpoints late add up). The fast simulator starts every drone hovering at the start
altitude; the climb from the ground is in ``tests/test_agent_tick.py``'s world, not here.

Run: ``python bench/bench_delay_tolerance.py [--config three_chain.yaml] [--delays-ms 0 50 100 ...]``
-- prints its figures, the load average and the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time

import numpy as np

from swarmctl.config import SwarmConfig, load_swarm, resolve_config_path
from swarmctl.experiment_backends import Flight, fly_fast
from swarmctl.failsafe import sync_lost_reason, sync_mean_square


def with_extra_delay(cfg: SwarmConfig, delay_s: float) -> SwarmConfig:
    """``cfg`` with every drone's ``sim.truth.extra_delay_s = delay_s`` [s]."""
    r = dataclasses.replace
    return r(cfg, drones=[r(d, sim=r(d.sim, truth=r(d.sim.truth, extra_delay_s=delay_s))) for d in cfg.drones])


def row(base: SwarmConfig, delay_s: float) -> list[str]:
    """Fly ``base`` with ``delay_s`` of extra delay on every drone; one line per drone."""
    cfg = with_extra_delay(base, delay_s)
    traces = fly_fast(Flight(f"delay-{delay_s:g}", cfg))
    limit, thrust = cfg.failsafe.max_abs_vz_mps, cfg.control.thrust
    lines = []
    for drone_id, tr in traces.items():
        half = tr.t_s >= tr.t_s[-1] / 2
        if tr.law == "pid":
            err, what = tr.vz_mps - tr.r_mps, "to r, 2nd half"
        else:
            err, what = tr.vz_mps - tr.nb_vz_mps, "to nb, 2nd half"
        rms = float(np.sqrt(np.nanmean(err[half] ** 2)))
        peak = float(np.nanmax(np.abs(tr.vz_mps)))
        at_limit = float(np.mean((tr.thrust_norm <= thrust.thrust_min + 1e-9)
                                 | (tr.thrust_norm >= thrust.thrust_max - 1e-9)))
        flag = "  |v_z| failsafe" if peak > limit else ""
        sync = ""
        if tr.law != "pid":
            ms, ms_peak, lost_at = 0.0, 0.0, None
            dt = float(tr.t_s[1] - tr.t_s[0])
            for t_s, e in zip(tr.t_s.tolist(), err.tolist(), strict=True):
                ms = sync_mean_square(ms, e, dt, cfg.failsafe.sync_window_s)
                ms_peak = max(ms_peak, ms)
                if lost_at is None and sync_lost_reason(ms, cfg.failsafe, "nb") is not None:
                    lost_at = t_s
            sync = f"  running RMS peak {np.sqrt(ms_peak):.3f} m/s"
            if lost_at is not None:
                sync += f"  SYNC LOST at {lost_at:.1f} s: lands"
        lines.append(f"{delay_s * 1000:6.0f} ms  {drone_id:8s} {tr.law:5s}  RMS {rms:.3f} m/s ({what:15s})  "
                     f"max |v_z| {peak:.2f} m/s  thrust at a limit {at_limit:5.1%}{sync}{flag}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="three_chain.yaml", help="swarm config (a bare name: a shipped one)")
    ap.add_argument("--delays-ms", type=float, nargs="+",
                    default=[0, 25, 50, 75, 100, 125, 150, 175, 200], help="extra delays to fly [ms]")
    args = ap.parse_args()
    config = resolve_config_path(args.config)
    base = load_swarm(config)
    load = os.getloadavg()
    print(f"machine: {platform.machine()} {os.cpu_count()} cores, {platform.python_implementation()} "
          f"{platform.python_version()}, {platform.platform()}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"config: {config} (fast simulator; each drone's sim.truth.extra_delay_s set)")
    t0 = time.perf_counter()
    for d_ms in args.delays_ms:
        for line in row(base, d_ms / 1000.0):
            print(line, flush=True)
    print(f"{len(args.delays_ms)} flights in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
