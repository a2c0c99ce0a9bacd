"""``swarmctl check --graph FILE``: validate a swarm config and print its graph."""

from __future__ import annotations

import argparse
import json

from swarmctl.config import load_swarm
from swarmctl.graph import SwarmGraph


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl check``."""
    parser.add_argument("--graph", required=True, metavar="FILE",
                        help="swarm config YAML (a bare name is looked up among the shipped configs)")
    parser.add_argument("--json", action="store_true", help="print the graph as one JSON object")


def run(args: argparse.Namespace) -> int:
    """Load, validate, print. ConfigError propagates to the CLI (exit 2)."""
    cfg = load_swarm(args.graph)
    graph = SwarmGraph.from_config(cfg)
    if args.json:
        depth = graph.depth()
        print(json.dumps({
            "swarm": cfg.swarm, "path": cfg.path, "order": graph.topological_order(),
            "drones": {n: {"role": graph.roles[n], "depth": depth[n], "hears": graph.in_neighbours(n),
                           "law": graph.law(n)} for n in graph.roles},
        }))
        return 0
    print(f"{cfg.path}: swarm {cfg.swarm!r}, {len(cfg.drones)} drones, {len(cfg.edges)} edges — OK")
    print(graph.describe())
    return 0
