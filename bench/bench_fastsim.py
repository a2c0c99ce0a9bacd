"""Benchmark: the fast simulator on the three-drone chain, one endurance flight, and the experiment sweep.

* chain: 60 simulated seconds of the three-drone chain at 50 Hz (nominal truth, no battery);
  wall time best and median of ``--repeats`` runs, real-time factor = 60 s / best;
* endurance: Experiment 4's battery flight of one seed (``paper_lab.yaml``, lab truth, battery,
  the PID and the MRAC drone one after the other, each until its critical battery);
* sweep (``--sweep N``): ``swarmctl experiment all --backend fast --seeds N`` without the report:
  the wall time of its flights on ``--processes`` worker processes.

The sweep runs first: its worker processes are forked from this one, and forked from a process
whose OpenBLAS threads had run, the fast simulator before issue 14 (BLAS dot products every tick)
flew 2x to 18x slower (Experiments 1-2, 2 seeds: 3.6 s cold, 7.7 s after one ``expm``; the whole
sweep after the chain and Experiment 4 had run here: 744 s instead of 40 s).

Run: ``python bench/bench_fastsim.py [--repeats 5] [--sweep 5] [--processes 1]`` -- prints its
figures, the load average and the machine. CPU time is printed beside wall time: on a shared
machine it moves less with the other sessions' load.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from swarmctl.control.dmrac import AdaptiveConfig
from swarmctl.control.pid import PIDGains
from swarmctl.control.reference import SquareWave
from swarmctl.control.tuning import design_pid
from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams


def chain_case():
    """Drones, controller and reference of the three-drone chain case."""
    res = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
    ctrl = ControllerParams(PIDGains(res.kp, res.ki, res.kd, res.tau_f),
                            AdaptiveConfig.second_order(10.0, 0.8))
    rng = np.random.default_rng(3)
    drones = [SimDrone("L", "leader"),
              SimDrone("F1", "follower", "L", PlantParams().with_spread(rng, 0.2)),
              SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.06).with_spread(rng, 0.2))]
    return drones, ctrl, SquareWave(0.5, 4.0)


def timed(fn, repeats: int) -> tuple[list[float], list[float], object]:
    """Wall and CPU times [s] of ``repeats`` calls of ``fn``, and its last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu, out


def bench_chain(repeats: int) -> None:
    """Print the chain figures."""
    drones, ctrl, ref = chain_case()
    wall, cpu, out = timed(lambda: simulate(drones, ctrl, ref, loop_rate_hz=50.0, duration_s=60.0), repeats)
    sync = float(np.sqrt(np.mean(out.sync_error_neighbour[out.index("F2"), -500:] ** 2)))
    print(f"fastsim three-drone chain, 60 s simulated at 50 Hz: best {min(wall):.3f} s, "
          f"median {sorted(wall)[len(wall) // 2]:.3f} s over {repeats} runs "
          f"(real-time factor {60.0 / min(wall):.0f}x; CPU best {min(cpu):.3f} s)")
    print(f"F2 sync error rms (last 10 s): {sync:.4f} m/s")


def bench_endurance(repeats: int) -> None:
    """Print the figures of Experiment 4's flight of seed 0."""
    from swarmctl.config import load_swarm
    from swarmctl.experiment_backends import fly_fast
    from swarmctl.experiments import flights

    flight = flights(4, load_swarm("paper_lab.yaml"), 0)[0]
    wall, cpu, traces = timed(lambda: fly_fast(flight), repeats)
    sim_s = sum(float(tr.t_s[-1] - tr.t_s[0]) for tr in traces.values())
    print(f"fastsim Experiment 4 (seed 0: {len(traces)} solo drones, {sim_s:.0f} s of profile in all, battery, "
          f"lab truth): best {min(wall):.3f} s (real-time factor {sim_s / min(wall):.0f}x; CPU best {min(cpu):.3f} s)")


def bench_sweep(seeds: int, processes: int) -> None:
    """Print the wall time of the sweep's flights."""
    from swarmctl.config import load_swarm
    from swarmctl.experiments import EXPERIMENTS, run_experiments

    t0 = time.perf_counter()
    res = run_experiments(EXPERIMENTS, load_swarm("paper_lab.yaml"), "fast", seeds, processes=processes)
    print(f"experiment sweep (all, --seeds {seeds}, {processes} process(es)): {res['_flights']} flights in "
          f"{res['_wall_s']:.1f} s, with the metrics {time.perf_counter() - t0:.1f} s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs of the chain and endurance cases")
    parser.add_argument("--sweep", type=int, default=0, metavar="SEEDS", help="also time the experiment sweep")
    parser.add_argument("--processes", type=int, default=1, help="worker processes of the sweep")
    args = parser.parse_args(argv)
    load = os.getloadavg()
    if args.sweep:  # first: its workers are forked from this process, before BLAS ran here (module docstring)
        bench_sweep(args.sweep, args.processes)
    bench_chain(args.repeats)
    bench_endurance(max(1, args.repeats // 2))
    print(f"load average at start {load[0]:.2f}, at end {os.getloadavg()[0]:.2f}")
    print(f"machine: {platform.platform()}, {platform.machine()}, cpu_count={os.cpu_count()}, "
          f"python {sys.version.split()[0]}, numpy {np.__version__}")


if __name__ == "__main__":
    main()
