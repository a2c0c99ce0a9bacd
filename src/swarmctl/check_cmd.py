"""``swarmctl check --graph FILE``: validate a swarm config and print its graph."""

from __future__ import annotations

import argparse
import json

from swarmctl.config import SwarmConfig, load_swarm
from swarmctl.graph import SwarmGraph
from swarmctl.preflight import FAILSAFE_PARAMS, unlisted_failsafe_params


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl check``."""
    parser.add_argument("--graph", required=True, metavar="FILE",
                        help="swarm config YAML (a bare name is looked up among the shipped configs)")
    parser.add_argument("--json", action="store_true", help="print the graph as one JSON object")


def warnings(cfg: SwarmConfig) -> list[str]:
    """What a valid config leaves to chance on real firmware: failsafe-relevant PX4 parameters it
    does not require (the mock has its own defaults, so only for ``sitl`` and ``hardware``)."""
    if cfg.backend == "mock":
        return []
    return [f"px4_params does not set {name} ({FAILSAFE_PARAMS[name]}): the vehicle keeps whatever it has"
            for name in unlisted_failsafe_params(cfg.px4_params)]


def run(args: argparse.Namespace) -> int:
    """Load, validate, print. ConfigError propagates to the CLI (exit 2)."""
    cfg = load_swarm(args.graph)
    graph = SwarmGraph.from_config(cfg)
    warned = warnings(cfg)
    if args.json:
        depth = graph.depth()
        print(json.dumps({
            "swarm": cfg.swarm, "path": cfg.path, "backend": cfg.backend, "order": graph.topological_order(),
            "drones": {n: {"role": graph.roles[n], "depth": depth[n], "hears": graph.in_neighbours(n),
                           "law": graph.law(n), "reattaches_to": list(cfg.candidates(n, graph)[1:])}
                       for n in graph.roles},
            "successor": cfg.network.successor or None,
            "late": dict(cfg.network.late),
            "warnings": warned,
        }))
        return 0
    print(f"{cfg.path}: swarm {cfg.swarm!r}, backend {cfg.backend}, {len(cfg.drones)} drones, "
          f"{len(cfg.edges)} edges — OK")
    print(graph.describe())
    print(_network_lines(cfg, graph))
    for w in warned:
        print(f"warning: {w}")
    return 0


def _network_lines(cfg, graph: SwarmGraph) -> str:
    """What each follower does when its in-neighbour is lost, and who leads when the leader is."""
    net = cfg.network
    lines = []
    for n in graph.topological_order():
        if graph.roles[n] != "follower":
            continue
        rest = cfg.candidates(n, graph)[1:]
        lines.append(f"  {n}: re-attaches to {', '.join(rest)}" if rest else f"  {n}: holds, then lands")
    lead = (f"{net.successor} takes the lead" if net.successor and net.reattach else
            "nobody takes the lead: its followers hold, then land")
    head = "when an in-neighbour is lost" + ("" if net.reattach else " (network.reattach: false)") + ":"
    late = [f"{n} joins late: started {s:g} s after the go, by `swarmctl fly --distributed` (by hand: "
            f"`swarmctl agent --id {n}`, then `swarmctl go --drone {n}`)" for n, s in net.late.items()]
    return "\n".join([head, *lines, f"when the leader is lost: {lead}", *late])
