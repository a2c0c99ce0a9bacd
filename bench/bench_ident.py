"""Benchmark: PBSID_opt against open-loop N4SID over 20 seeds of closed-loop data, and the pipeline's time.

Run: ``python bench/bench_ident.py`` -- prints, for the paper's plant (PID loop, 0.025 m/s noise,
0.5 N PRBS over 0-10 rad/s, 300 s) and the SIH-like plant (0.01 m/s, 1 N over 0-30 rad/s, 120 s),
the mean, standard deviation and largest magnitude of the errors of the fast pole, the slow pole
and the DC gain [%] for PBSID_opt (p = 30 and 50) and N4SID (horizon 30), at the true delay; then
the wall time of ``swarmctl.ident.pipeline.identify`` on 120 s at 50 Hz, and the machine.  The
closed-loop generator is the tests' (``tests/ident_support.py``).
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ident_support import PAPER, SIH, closed_loop
from swarmctl.ident.conversion import d2c
from swarmctl.ident.delay import shift
from swarmctl.ident.excitation import design_prbs
from swarmctl.ident.n4sid import n4sid
from swarmctl.ident.pbsid import pbsid_opt
from swarmctl.ident.pipeline import identify

CASES = {"paper": (PAPER, 10.0, 0.5, 0.025, 300.0), "sih-like": (SIH, 30.0, 1.0, 0.01, 120.0)}


def errors(model, num, den) -> list[float]:
    cont = d2c(model)
    poles = (np.sort(cont.poles().real) / np.sort(np.roots(den).real) - 1.0) * 100.0
    return [*poles, (cont.dc_gain()[0, 0] / (num[-1] / den[-1]) - 1.0) * 100.0]


def main(seeds: int = 20) -> None:
    print("errors [%] over", seeds, "seeds: mean / std / max|.| of (fast pole, slow pole, DC gain)")
    for name, ((num, den, delay, gains), band, amp, noise, duration) in CASES.items():
        rows: dict[str, list] = {"PBSID_opt p=30": [], "PBSID_opt p=50": [], "N4SID i=30": []}
        for seed in range(seeds):
            rec = closed_loop(num, den, delay, gains, design_prbs(amp, duration, band_rps=band, seed=seed),
                              duration, noise, seed)
            u, y = shift(rec.u_n - rec.u_n.mean(), rec.vz_mps - rec.vz_mps.mean(), round(delay / 0.02))
            rows["PBSID_opt p=30"].append(errors(pbsid_opt(u, y, 0.02, past=30, order=2).model, num, den))
            rows["PBSID_opt p=50"].append(errors(pbsid_opt(u, y, 0.02, past=50, order=2).model, num, den))
            rows["N4SID i=30"].append(errors(n4sid(u, y, 0.02, horizon=30, order=2).model, num, den))
        for method, values in rows.items():
            v = np.array(values)
            print(f"  {name:9s} {duration:4.0f} s  {method:15s} mean {np.round(v.mean(0), 1)}  std "
                  f"{np.round(v.std(0), 1)}  max {np.round(np.abs(v).max(0), 1)}")
    num, den, delay, gains = PAPER
    est = closed_loop(num, den, delay, gains, design_prbs(0.5, 120.0, seed=1), 120.0, 0.02, 1).data()
    val = closed_loop(num, den, delay, gains, design_prbs(0.5, 60.0, seed=2), 60.0, 0.02, 2).data()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        identify(est, val)
        times.append(time.perf_counter() - t0)
    print(f"identify(): 120 s + 60 s at 50 Hz, delay scan 0..0.2 s: best {min(times):.2f} s, "
          f"median {np.median(times):.2f} s over 3 runs")
    print(f"machine: {platform.platform()}, {platform.machine()}, cpu_count={os.cpu_count()}, "
          f"python {platform.python_version()}, numpy {np.__version__}, load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
