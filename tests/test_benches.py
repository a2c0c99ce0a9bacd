"""Every benchmark in bench/ runs, with a tiny workload, and prints its figures (none may rot: a
bench nothing ran crashed on main for weeks, issue 31). The figures themselves are not judged here
(timing is measured, never asserted); what is checked is that each one completes and says what it
measured and on which machine.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"


def run_bench(script: str, *args: str, timeout_s: float = 180.0, cwd: Path | None = None) -> str:
    """``python bench/<script> <args>`` in its own process group (ended whole on a timeout); its stdout."""
    with subprocess.Popen([sys.executable, str(BENCH / script), *args], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=cwd or ROOT, start_new_session=True) as proc:
        try:
            out, _ = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            pytest.fail(f"bench/{script} still running after {timeout_s:g} s\n{out[-3000:]}", pytrace=False)
    assert proc.returncode == 0, f"bench/{script} {' '.join(args)} exited {proc.returncode}:\n{out[-4000:]}"
    return out


#: Simulated time, seconds of CPU: (script, arguments, what its output must say).
FAST = [
    ("bench_fastsim.py", ["--repeats", "1"], "real-time factor"),
    ("bench_delay_tolerance.py", ["--delays-ms", "0", "50"], "50"),
    ("bench_flight_log.py", ["--rows", "200"], "row"),
    ("bench_fuzz.py", ["--examples", "200"], "inputs in"),
    ("bench_ident.py", [], "errors [%]"),
    ("bench_hetero.py", ["--duration", "8", "--laws", "dmrac,frozen"], "targets"),
    ("bench_reattach.py", ["--sizes", "5", "--duration", "12"], "F2 follows L"),
    ("bench_join.py", ["--late", "3", "--duration", "12"], "from 5 s after entering: f3 sync RMS to f2"),
]

#: Real-time flights on the mock PX4 and real brokers, a few seconds each.
FLIGHTS = [
    ("bench_loop.py", ["--rates", "50", "--duration", "2"], "50"),
    ("bench_bus_latency.py", ["--duration", "1", "--rates", "50", "--brokers", "mosquitto", "--auth", "on"], "p99"),
    ("bench_scale.py", ["--agents", "1", "--rates", "50", "--duration", "2", "--tick-on", "clock"], "p99"),
    ("bench_mock_fleet.py", ["--sizes", "1", "--duration-s", "1", "--warmup-s", "0.5"], "1"),
    ("bench_broker_backlog.py", ["--duration", "2", "--cases", "embedded:0"], "embedded"),
    ("bench_hetero.py", ["--backend", "mock", "--duration", "4", "--laws", "dmrac"], "RMS v_z error"),
    ("bench_reattach.py", ["--backend", "mock", "--duration", "12"], "f2: attach leader"),
    ("bench_join.py", ["--backend", "mock", "--late", "2", "--duration", "14"], "f3 entered the profile"),
    ("bench_hold.py", ["--after", "2", "--hold", "2", "--duration", "10"], "f2 altitude during the hold"),
    ("bench_envelope.py", ["--breach", "bus", "--after", "2", "--bus-lost", "1", "--duration", "10"],
     "bus connection lost for 1."),
]


@pytest.mark.parametrize(("script", "args", "says"), FAST, ids=[f[0] for f in FAST])
def test_a_simulated_time_bench_runs(script, args, says, tmp_path):
    out = run_bench(script, *args, cwd=tmp_path)
    assert says in out, out[-2000:]


@pytest.mark.alone  # some fly on the shipped configs' fixed ports (14540+i), one mocap flight fills a core
@pytest.mark.xdist_group("bench_flights")
@pytest.mark.parametrize(("script", "args", "says"), FLIGHTS, ids=[f"{f[0]}-{f[1][1]}" for f in FLIGHTS])
def test_a_flight_bench_runs(script, args, says, tmp_path):
    out = run_bench(script, *args, timeout_s=240.0, cwd=tmp_path)
    assert says in out, out[-2000:]


def test_every_bench_is_smoke_tested():
    benches = {p.name for p in BENCH.glob("bench_*.py")}
    covered = {f[0] for f in FAST + FLIGHTS} | {"bench_sitl.py", "bench_fastsim_diff.py"}
    assert benches == covered, f"benches without a smoke test: {sorted(benches - covered)}"


def test_the_fastsim_diff_bench_saves_and_compares(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    run_bench("bench_fastsim_diff.py", "save", str(a), cwd=tmp_path)
    run_bench("bench_fastsim_diff.py", "save", str(b), cwd=tmp_path)
    out = run_bench("bench_fastsim_diff.py", "compare", str(a), str(b), cwd=tmp_path)
    assert "identical" in out, out
