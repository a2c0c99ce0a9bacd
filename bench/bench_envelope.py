"""The safety envelope on a real flight (issue 33): the broker lost, or a drone past its geofence.

``swarmctl fly --distributed`` on three_chain(.yaml / _sitl.yaml) with a mosquitto of its own:

* ``--breach bus``: the broker stopped once the leader has flown ``--after`` seconds of its
  profile; every drone must land ``failsafe.bus_lost_s`` (``--bus-lost``) after losing it, the
  leader included;
* ``--breach geofence``: ``failsafe.max_offset_m`` set to ``--offset`` (small: the drones' own
  drift breaches it); the drone that drifts past it lands, saying how far it was.

Prints each drone's landing reason and when it landed after the breach, its horizontal offset from
where it took off when it decided (its own estimate; on SITL also SIH's ground truth), and the
tick timing::

    python bench/bench_envelope.py --breach bus
    SWARMCTL_PX4_DIR=~/PX4-Autopilot python bench/bench_envelope.py --backend sitl --breach geofence
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from chain_flight import chain_data, machine, rows


def offset_at(t, north, east, t_s: float) -> float:
    """Horizontal distance at ``t_s`` from the first sample [m]."""
    k = max(i for i, ti in enumerate(t) if float(ti) <= t_s)
    return math.hypot(float(north[k]) - float(north[0]), float(east[k]) - float(east[0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", choices=("mock", "sitl"), default="mock")
    ap.add_argument("--breach", choices=("bus", "geofence"), default="bus")
    ap.add_argument("--after", type=float, default=4.0, help="bus: the leader's profile flown before the stop [s]")
    ap.add_argument("--bus-lost", type=float, default=3.0, help="bus: failsafe.bus_lost_s [s]")
    ap.add_argument("--offset", type=float, default=0.05, help="geofence: failsafe.max_offset_m [m]")
    ap.add_argument("--duration", type=float, default=30.0, help="profile length [s]")
    args = ap.parse_args()
    print("machine:", machine())
    import yaml

    from swarmctl.bus.broker import MosquittoBroker
    from swarmctl.config import load_swarm
    from swarmctl.flight_log import read_events, read_log
    from swarmctl.report import summarize

    data = chain_data(args.backend, args.duration)
    data.setdefault("failsafe", {})
    if args.breach == "bus":
        data["failsafe"]["bus_lost_s"] = args.bus_lost
    else:
        data["failsafe"]["max_offset_m"] = args.offset
    with tempfile.TemporaryDirectory(prefix="swarmctl-envelope-") as tmp, MosquittoBroker() as broker:
        out = Path(tmp)
        cfg_path = out / "config.yaml"
        cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
        runs = out / "runs"
        proc = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "fly", "--figures", "none", "--graph",
                                 str(cfg_path), "--runs", str(runs), "--distributed", "--broker",
                                 f"mqtt://127.0.0.1:{broker.port}", "--json", "--quiet"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        breach_wall = None
        try:
            if args.breach == "bus":
                deadline = time.monotonic() + 600.0
                while time.monotonic() < deadline:
                    run_dir = next(runs.iterdir(), None) if runs.exists() else None
                    if run_dir and (run_dir / "leader.csv").exists() and \
                            sum(r["mode"] == "profile" for r in rows(run_dir, "leader")) >= 50 * args.after:
                        break
                    if proc.poll() is not None:
                        sys.exit(f"the flight ended before the breach: {proc.communicate()[1][-2000:]}")
                    time.sleep(0.2)
                breach_wall = time.time()
                broker.stop()
            stdout, stderr = proc.communicate(timeout=600)
        finally:
            if proc.poll() is None:
                proc.kill()
        run_dir = next(runs.iterdir())
        cfg = load_swarm(cfg_path)
        summary = summarize(run_dir, cfg, formats=())
        what = (f"broker stopped {args.after:g} s into the leader's profile, bus_lost_s {args.bus_lost:g} s"
                if args.breach == "bus" else f"max_offset_m {args.offset:g} m")
        print(f"{args.backend}: {what} (fly exit {proc.returncode})")
        if proc.returncode == 2:
            print("  nothing took off:", stderr.strip().splitlines()[-3:])
        for d in cfg.drones:
            modes = [(e["t_s"], e["new"], e["reason"]) for e in read_events(run_dir / f"{d.id}.events.jsonl")
                     if e["event"] == "mode"]
            land = next(((t, why) for t, m, why in modes if m == "land"), None)
            before = next((a[1] for a, b in itertools.pairwise(modes) if b[1] == "land"), "-")
            s = summary["drones"][d.id]
            p99 = s.get("tick_p99_ms")
            timing = f"tick p99 {p99 if p99 is not None else float('nan'):.1f} ms, {s.get('ticks_late', 0)} late"
            if land is None:
                print(f"  {d.id}: never landed?! ({timing})")
                continue
            t_land, why = land
            r = rows(run_dir, d.id)
            own = offset_at([x["t_s"] for x in r], [x["north_m"] for x in r], [x["east_m"] for x in r], t_land)
            when = f" {t_land - breach_wall:.2f} s after the stop" if breach_wall is not None else ""
            line = f"  {d.id}: land{when} (from {before}): {why}; offset from take-off then {own:.3f} m"
            truth_path = run_dir / "px4" / f"{d.id}.truth.csv"
            if truth_path.exists():
                tr = read_log(truth_path)
                line += f" (ground truth {offset_at(tr['t_s'], tr['north_m'], tr['east_m'], t_land):.3f} m)"
            print(line + f"; {timing}")
        print("  summary:", json.dumps({d: v.get("mode") for d, v in json.loads(stdout.strip().splitlines()[-1])
                                        ["drones"].items()}) if stdout.strip() else stderr[-1000:])


if __name__ == "__main__":
    main()
