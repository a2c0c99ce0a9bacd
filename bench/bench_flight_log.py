"""What the flight log costs the control loop: one tick's row, the periodic flush, an event.

The agent writes its tick log on the event loop (:class:`swarmctl.flight_log.FlightLog`): each tick
formats one row into a 64 KiB buffer, and every ``flush_s`` (1 s) the buffer goes to the OS in one
``write`` (no fsync until ``close``); events are line-buffered (one ``write`` each). Issue 14 asks
for no blocking I/O on the tick; this measures what there is, on a real file in ``--dir``:

* ``row``: one tick's row of a follower flying eq. 10 (the widest header), flush excluded;
* ``flush``: the buffered rows of one second at 50, 100 and 250 Hz going to the OS;
* ``event``: one event line (formatting and its ``write``).

Run: ``python bench/bench_flight_log.py [--rows 20000] [--dir /tmp]`` -- prints p50 / p99 / max in
microseconds, the load average and the machine.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import time
from pathlib import Path

from swarmctl.flight_log import FlightLog
from swarmctl.log_schema import log_columns


def machine() -> str:
    """One line describing this machine and its load."""
    load = os.getloadavg()
    return (f"{platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def tick_row(columns: list[str], k: int) -> list:
    """A plausible row of a flying follower for ``columns``: floats, the mode strings, a bool."""
    text = {"mode": "profile", "px4_mode": "OFFBOARD", "armed": True}
    return [text[c] if c in text else math.sin(0.01 * k + i) * 1.2345678 for i, c in enumerate(columns)]


def spread_us(samples_ns: list[int]) -> str:
    """p50 / p99 / max of ``samples_ns`` in microseconds."""
    s = sorted(samples_ns)
    def at(q: float) -> float:
        return s[min(len(s) - 1, int(q * len(s)))] / 1e3
    return f"p50 {at(0.5):.1f} / p99 {at(0.99):.1f} / max {s[-1] / 1e3:.1f} us"


def bench(folder: Path, n_rows: int) -> None:
    """Print the three figures, measured on logs in ``folder``."""
    columns = log_columns("eq10")
    rows = [tick_row(columns, k) for k in range(250)]
    log = FlightLog(folder / "bench_rows.csv", columns, flush_s=math.inf)
    row_ns = []
    for k in range(n_rows):
        values = rows[k % 250]
        t0 = time.perf_counter_ns()
        log.row(values)
        row_ns.append(time.perf_counter_ns() - t0)
    log.close()
    row_bytes = (folder / "bench_rows.csv").stat().st_size / (n_rows + 1)
    print(f"row ({len(columns)} columns, {row_bytes:.0f} bytes): {spread_us(row_ns)} over {n_rows} rows")

    for rate_hz in (50, 100, 250):
        log = FlightLog(folder / f"bench_flush_{rate_hz}.csv", columns, flush_s=math.inf)
        flush_ns = []
        for _ in range(200):
            for values in rows[:rate_hz]:
                log.row(values)
            t0 = time.perf_counter_ns()
            log._f.flush()  # what row() does once flush_s has passed
            flush_ns.append(time.perf_counter_ns() - t0)
        log.close()
        print(f"flush of 1 s of rows at {rate_hz} Hz ({rate_hz * row_bytes / 1024:.0f} KiB): "
              f"{spread_us(flush_ns)} over 200 flushes")

    log = FlightLog(folder / "bench_events.csv", columns)
    event_ns = []
    for k in range(2000):
        t0 = time.perf_counter_ns()
        log.event("hold", reason="in-neighbour leader's state is 0.21 s old", k=k)
        event_ns.append(time.perf_counter_ns() - t0)
    log.close()
    print(f"event (line-buffered): {spread_us(event_ns)} over 2000 events")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=20000, help="rows timed one by one")
    ap.add_argument("--dir", type=Path, default=None, help="folder for the logs (default: a new temporary one)")
    args = ap.parse_args()
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        bench(args.dir, args.rows)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            bench(Path(tmp), args.rows)
    print(f"machine: {machine()}")


if __name__ == "__main__":
    main()
