"""A commanded hold mid-profile (issue 33): how far the held drone moves while it holds.

``swarmctl fly --distributed`` on three_chain(.yaml / _sitl.yaml); once f2 has flown ``--after``
seconds of its profile, ``swarmctl command hold --drone f2``, ``--hold`` seconds later ``resume``.
Prints f2's altitude at the hold's start, its largest excursion and its change from start to end of
the hold (its own estimate: the tick log's ``z_m``; on SITL also SIH's ground truth), the resume,
and each drone's tick timing::

    python bench/bench_hold.py                    # mock PX4s, real processes, mosquitto
    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_hold.py --backend sitl
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chain_flight import chain_data, machine, rows


def excursion(t, z, t0: float, t1: float) -> tuple[float, float]:
    """Largest |z - z(t0)| over [t0, t1] and z(t1) - z(t0) [m] (z up)."""
    t, z = np.asarray(t, float), np.asarray(z, float)
    w = (t >= t0) & (t <= t1)
    z0 = z[w][0]
    return float(np.max(np.abs(z[w] - z0))), float(z[w][-1] - z0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", choices=("mock", "sitl"), default="mock")
    ap.add_argument("--after", type=float, default=5.0, help="f2's profile flown before the hold [s]")
    ap.add_argument("--hold", type=float, default=10.0, help="length of the hold [s]")
    ap.add_argument("--duration", type=float, default=30.0, help="profile length [s]")
    args = ap.parse_args()
    print("machine:", machine())
    import yaml

    from swarmctl.bus.broker import MosquittoBroker
    from swarmctl.config import load_swarm
    from swarmctl.flight_log import read_events, read_log
    from swarmctl.report import summarize

    data = chain_data(args.backend, args.duration)
    with tempfile.TemporaryDirectory(prefix="swarmctl-hold-") as tmp, MosquittoBroker() as broker:
        out = Path(tmp)
        cfg_path = out / "config.yaml"
        cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
        url = f"mqtt://127.0.0.1:{broker.port}"
        runs = out / "runs"
        cli = [sys.executable, "-m", "swarmctl.cli"]
        proc = subprocess.Popen([*cli, "fly", "--figures", "none", "--graph", str(cfg_path), "--runs", str(runs),
                                 "--distributed", "--broker", url, "--json", "--quiet"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 600.0
            while time.monotonic() < deadline:
                run_dir = next(runs.iterdir(), None) if runs.exists() else None
                if run_dir and (run_dir / "f2.csv").exists() and \
                        sum(r["mode"] == "profile" for r in rows(run_dir, "f2")) >= 50 * args.after:
                    break
                if proc.poll() is not None:
                    sys.exit(f"the flight ended before the hold: {proc.communicate()[1][-2000:]}")
                time.sleep(0.2)
            for action, pause in (("hold", args.hold), ("resume", 0.0)):
                sent = subprocess.run([*cli, "command", action, "--drone", "f2", "--graph", str(cfg_path),
                                       "--broker", url], capture_output=True, text=True)
                print(f"  command {action}: exit {sent.returncode} {(sent.stdout or sent.stderr).strip()}")
                time.sleep(pause)
            stdout, _ = proc.communicate(timeout=600)
        finally:
            if proc.poll() is None:
                proc.kill()
        cfg = load_swarm(cfg_path)
        summary = summarize(run_dir, cfg, formats=())
        modes = [(e["t_s"], e["new"], e["reason"]) for e in read_events(run_dir / "f2.events.jsonl")
                 if e["event"] == "mode"]
        t_hold = next(t for t, m, _ in modes if m == "hold")
        t_end = next(t for t, m, _ in modes if t > t_hold and m != "hold")
        r2 = rows(run_dir, "f2")
        t = [float(r["t_s"]) for r in r2]
        z = [-float(r["z_m"]) for r in r2]
        worst, change = excursion(t, z, t_hold, t_end)
        print(f"{args.backend}: f2 held {t_end - t_hold:.1f} s from {args.after:g} s into its profile (fly exit "
              f"{proc.returncode}); then {next(m for tt, m, _ in modes if tt == t_end)}")
        print(f"  f2 altitude during the hold (its estimate): largest excursion {worst:.3f} m, start -> end "
              f"{change:+.3f} m")
        truth_path = run_dir / "px4" / "f2.truth.csv"
        if truth_path.exists():  # SITL: SIH's own position (wall clock, NED)
            truth = read_log(truth_path)
            worst, change = excursion(truth["t_s"], [-float(v) for v in truth["down_m"]], t_hold, t_end)
            print(f"  f2 ground truth: largest excursion {worst:.3f} m, start -> end {change:+.3f} m")
        for d in cfg.drones:
            s = summary["drones"][d.id]
            print(f"  {d.id}: tick p99 {s.get('tick_p99_ms', float('nan')):.1f} ms, {s.get('ticks_late', 0)} late")
        print("  summary:", json.dumps({d: v.get("mode") for d, v in json.loads(stdout.strip().splitlines()[-1])
                                        ["drones"].items()}))


if __name__ == "__main__":
    main()
