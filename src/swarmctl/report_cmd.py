"""``swarmctl report RUN``: rebuild a run folder's summary and figures from its logs, and write
its self-contained ``report.html``.

Everything comes from the folder: ``config.yaml`` (the resolved config every run folder holds),
the tick and event logs, ``run.json``. How each drone ended is taken from the previous
``summary.json`` when there is one, else from the last mode change in its event log (a flight
that crashed before writing its summary). ``fly``, ``excite`` and ``endurance`` folders are
rebuilt with their own summaries; every folder gets the figures of :mod:`swarmctl.run_plots`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from swarmctl.config import load_swarm


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl report``."""
    parser.add_argument("run", metavar="RUN", help="a run folder (runs/<timestamp>-<swarm>)")


def results_of(run_dir: Path, cfg, previous: dict) -> dict:
    """drone id -> {mode, reason, landed, ...}: the previous summary's entries, else each drone's
    last mode change (``landed`` then means it ended in mode ``landed``)."""
    from swarmctl.flight_log import read_events

    keys = ("mode", "reason", "landed", "ticks", "crashed")
    results = {}
    for d in cfg.drones:
        entry = (previous.get("drones") or {}).get(d.id)
        if entry and "mode" in entry:
            results[d.id] = {k: entry[k] for k in keys if k in entry}
            continue
        path = run_dir / f"{d.id}.events.jsonl"
        modes = [e for e in read_events(path) if e.get("event") == "mode"] if path.exists() else []
        last = modes[-1] if modes else {"new": "unknown", "reason": "no event log"}
        results[d.id] = {"mode": last["new"], "reason": last.get("reason", ""), "landed": last["new"] == "landed"}
    return results


def rebuild(run_dir: Path) -> dict:
    """Recompute the summary (and its figures) of a run folder; returns it (with its exit status)."""
    from swarmctl.flight_log import read_log
    from swarmctl.outcome import summary_exit_code
    from swarmctl.report import flight_summary
    from swarmctl.run_plots import plot_run

    cfg = load_swarm(run_dir / "config.yaml")
    path = run_dir / "summary.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    results = results_of(run_dir, cfg, previous)
    kind = previous.get("experiment", "fly")
    if kind == "endurance":
        from swarmctl.endurance import summarize

        drones = {d: "pid" if e.get("controller") == "PID" else "mrac" for d, e in previous["drones"].items()}
        summary = summarize(run_dir, cfg, drones, results)
    elif kind == "excite":
        from swarmctl.control.reference import PRBS
        from swarmctl.excite import summarize

        x = previous["excitation"]
        prbs = PRBS(amplitude=x["amplitude_n"], clock_period_s=x["clock_period_s"], duration_s=x["duration_s"],
                    seed=x["seed"])
        summary = summarize(run_dir, cfg, previous["drone"], prbs, results)
    else:
        summary = flight_summary(run_dir, cfg, results, dry_run=bool(previous.get("dry_run")))
    if kind != "fly":  # flight_summary draws them already
        logs = {d.id: read_log(run_dir / f"{d.id}.csv") for d in cfg.drones if (run_dir / f"{d.id}.csv").exists()}
        plot_run(run_dir, cfg, logs)
    code = summary_exit_code(summary)
    summary["exit_code"], summary["exit"] = int(code), code.meaning
    path.write_text(json.dumps(summary, indent=2))
    return summary


def run(args: argparse.Namespace) -> int:
    """Rebuild and write the report; 0 on success, 2 when RUN is not a run folder."""
    from swarmctl.report_html import write_report
    from swarmctl.run_plots import FIGURES
    from swarmctl.run_record import read_record

    run_dir = Path(args.run)
    if not (run_dir / "config.yaml").is_file():
        print(f"swarmctl report: {run_dir}: not a run folder (no config.yaml; expected runs/<timestamp>-<swarm>)",
              file=sys.stderr)
        return 2
    summary = rebuild(run_dir)
    figures = [(f"{name}.png", caption) for name, caption in FIGURES.items()]
    if summary.get("experiment") == "endurance":
        figures.insert(0, ("voltage_force.png", "normalized force and battery voltage (Experiment 4)"))
    out = write_report(run_dir, read_record(run_dir), figures)
    print(f"wrote {out} (summary, {len(figures)} figures; exit status of the flight: {summary['exit_code']})")
    return 0
