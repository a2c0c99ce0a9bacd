"""Benchmark: 60 simulated seconds of the three-drone chain at 50 Hz in the fast simulator.

Run: ``python bench/bench_fastsim.py`` -- prints wall time (best of N) and the machine.
"""

from __future__ import annotations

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


def main(repeats: int = 5) -> None:
    res = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
    ctrl = ControllerParams(PIDGains(res.kp, res.ki, res.kd, res.tau_f),
                            AdaptiveConfig.second_order(10.0, 0.8))
    rng = np.random.default_rng(3)
    drones = [SimDrone("L", "leader"),
              SimDrone("F1", "follower", "L", PlantParams().with_spread(rng, 0.2)),
              SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.06).with_spread(rng, 0.2))]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = simulate(drones, ctrl, SquareWave(0.5, 4.0), loop_rate_hz=50.0, duration_s=60.0)
        times.append(time.perf_counter() - t0)
    sync = float(np.sqrt(np.mean(out.sync_error_neighbour[out.index("F2"), -500:] ** 2)))
    print(f"fastsim three-drone chain, 60 s simulated at 50 Hz: best {min(times):.3f} s, "
          f"median {sorted(times)[len(times) // 2]:.3f} s over {repeats} runs "
          f"(real-time factor {60.0 / min(times):.0f}x)")
    print(f"F2 sync error rms (last 10 s): {sync:.4f} m/s")
    print(f"machine: {platform.platform()}, {platform.machine()}, cpu_count={os.cpu_count()}, "
          f"python {sys.version.split()[0]}, numpy {np.__version__}")


if __name__ == "__main__":
    main()
