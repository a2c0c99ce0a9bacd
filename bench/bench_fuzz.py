"""Fuzz the four input surfaces with hypothesis: config loader, bus receive path, NatNet parser, mock MAVLink input.

Each target (tests/fuzz_targets.py) gets ``--examples`` inputs (default 10^5) and prints how
they ended: documented outcomes (ConfigError, a bus drop counter, a counted parse error, ...)
and ``UNDOCUMENTED`` ones (an exception that escaped, a mock handler that raised, the config
loader's safety net). The exit status is 1 if any input was undocumented. The suite runs the
same targets with a few hundred inputs (tests/test_fuzz.py).

Usage::

    nice -n 15 python bench/bench_fuzz.py                      # 10^5 inputs per target
    python bench/bench_fuzz.py --examples 2000 --targets bus natnet
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import hypothesis

from fuzz_targets import TARGETS, run_target


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=100_000, help="inputs per target (default 10^5)")
    parser.add_argument("--targets", nargs="+", default=list(TARGETS), choices=list(TARGETS))
    args = parser.parse_args()
    logging.disable(logging.CRITICAL)  # the mock logs handler errors; they are counted instead
    print(f"machine: {platform.platform()}  cpus={os.cpu_count()}  python {sys.version.split()[0]}  "
          f"hypothesis {hypothesis.__version__}  loadavg={os.getloadavg()}")
    undocumented = 0
    for name in args.targets:
        t0 = time.perf_counter()
        counts = run_target(name, args.examples)
        elapsed_s = time.perf_counter() - t0
        total = sum(counts.values())
        bad = sum(n for k, n in counts.items() if k.startswith("UNDOCUMENTED"))
        undocumented += bad
        print(f"{name}: {total} inputs in {elapsed_s:.0f} s ({elapsed_s / max(total, 1) * 1e3:.2f} ms each), "
              f"undocumented {bad}")
        for outcome, n in counts.most_common():
            print(f"    {n:8d}  {outcome}")
    return 1 if undocumented else 0


if __name__ == "__main__":
    sys.exit(main())
