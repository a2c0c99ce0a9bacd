"""``swarmctl experiment 1|2|3|4|5|all``: the command (arguments, the run, the report); what is
flown and measured is :mod:`swarmctl.experiments`, the report :mod:`swarmctl.experiment_report`."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from swarmctl.config import load_swarm
from swarmctl.experiment_backends import BACKENDS
from swarmctl.experiment_report import write_report
from swarmctl.experiments import EXPERIMENTS, override, run_experiments
from swarmctl.report import _clean

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl experiment``."""
    parser.add_argument("which", choices=[*map(str, EXPERIMENTS), "all"], help="experiment number, or all")
    parser.add_argument("--backend", choices=sorted(BACKENDS), default="fast",
                        help="fast: the fast simulator (simulated time); mock: agents, bus and MAVSDK against "
                             "the mock PX4 fleet (real time)")
    parser.add_argument("--seeds", type=int, default=1, metavar="N",
                        help="repeat every flight with N seeds (sensor noise, parameter spread); mean and spread")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="report folder (default runs/experiment-<which>-<backend>-<time>/)")
    parser.add_argument("--graph", default="paper_lab.yaml", metavar="FILE",
                        help="swarm config: controller parameters, profile, the leader's airframe and truth "
                             "(sim:) for the drones the experiments add, and Experiment 5's graph "
                             "(default paper_lab.yaml: the chain on the lab truth)")
    parser.add_argument("--truth", default=None, metavar="PRESET",
                        help="fly every drone with this truth preset instead of its sim.truth (nominal | lab)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="profile length [s] (default: the config's; Experiment 4 repeats it)")
    parser.add_argument("--processes", type=int, default=None, metavar="N",
                        help="parallel flights of the fast backend (default: every core)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")


def run(args: argparse.Namespace) -> int:
    """Fly the experiments, write the report, print Table I (or JSON)."""
    cfg = load_swarm(args.graph)
    if args.truth is not None or args.duration is not None:
        cfg = override(cfg, truth=args.truth, duration_s=args.duration)
    numbers = EXPERIMENTS if args.which == "all" else (int(args.which),)
    if args.seeds < 1:
        raise SystemExit("swarmctl experiment: --seeds must be >= 1")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = Path(args.out or f"runs/experiment-{args.which}-{args.backend}-{stamp}")
    out_dir.mkdir(parents=True, exist_ok=True)
    res = run_experiments(numbers, cfg, args.backend, args.seeds, out_dir, args.processes)
    md = write_report(res, cfg, numbers, args.backend, args.seeds, out_dir)
    if args.json:
        print(json.dumps(_clean({str(n): res[n] for n in numbers} | {"report": str(out_dir / "report.md")})))
    else:
        print(md)
        print(f"report: {out_dir / 'report.md'}")
    return 0
