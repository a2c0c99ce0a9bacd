"""``swarmctl check --graph FILE``: validate a swarm config and print its graph."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from swarmctl.config import SHIPPED_CONFIGS, SitlConfig, SwarmConfig, load_swarm
from swarmctl.graph import SwarmGraph
from swarmctl.preflight import FAILSAFE_PARAMS, unlisted_failsafe_params


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl check``."""
    parser.add_argument("--graph", required=True, metavar="FILE",
                        help="swarm config YAML (a bare name is looked up among the shipped configs)")
    parser.add_argument("--json", action="store_true", help="print the graph as one JSON object")


def _model_specs(cfg: SwarmConfig) -> list[tuple[str, object]]:
    """The config's model keys and what each names."""
    return [("control.leader.gains", cfg.control.leader.gains),
            ("control.dmrac.nominal_model", cfg.control.dmrac.nominal_model)]


def model_files(cfg: SwarmConfig) -> dict[str, str]:
    """The file each model key resolved to (``control.leader.gains``, ``control.dmrac.nominal_model``),
    or what it is when it names no file."""
    return {key: str(cfg.find_file(spec, key)) if isinstance(spec, str) and spec else
            "inline" if spec else "the paper's G_vz (built in)" for key, spec in _model_specs(cfg)}


def fallback_warnings(cfg: SwarmConfig) -> list[str]:
    """A relative model or gains file missing next to a config that is not shipped, found among the
    shipped models instead (a copied config whose file was deleted or never copied): it flies the
    shipped airframe's numbers, which may not be the lab's."""
    base = Path(cfg.path).resolve().parent if cfg.path else None
    if base is None or base == SHIPPED_CONFIGS.resolve():
        return []
    out = []
    for key, spec in _model_specs(cfg):
        if not isinstance(spec, str) or not spec or Path(spec).is_absolute():
            continue
        p = cfg.find_file(spec, key)
        if not p.resolve().is_relative_to(base):
            out.append(f"{key}: {spec} is not next to the config ({base / spec}): the shipped copy {p} is used")
    return out


def warnings(cfg: SwarmConfig) -> list[str]:
    """What a valid config leaves to chance: a model or gains file taken from the shipped ones
    (:func:`fallback_warnings`), and on real firmware the failsafe-relevant PX4 parameters it does
    not require (the mock has its own defaults, so only for ``sitl`` and ``hardware``)."""
    fallbacks = fallback_warnings(cfg)
    if cfg.backend != "sitl" and cfg.sitl != SitlConfig():
        fallbacks.append(f"sitl: is set but backend is {cfg.backend}: it is ignored")
    if cfg.backend == "hardware" and not cfg.broker:
        fallbacks.append("backend hardware with the embedded broker (broker: \"\"): only `swarmctl fly` on this "
                         "machine, every vehicle's link reaching it, can use it; agents on companion computers need "
                         "broker: mqtt://<lab host>:1883 (docs/real-drones.md)")
    if cfg.backend == "mock":
        return fallbacks
    return fallbacks + [f"px4_params does not set {name} ({FAILSAFE_PARAMS[name]}): the vehicle keeps whatever it has"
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
            "files": model_files(cfg),
            "warnings": warned,
        }))
        return 0
    print(f"{cfg.path}: swarm {cfg.swarm!r}, backend {cfg.backend}, {len(cfg.drones)} drones, "
          f"{len(cfg.edges)} edges — OK")
    print(graph.describe())
    for key, resolved in model_files(cfg).items():
        print(f"{key}: {resolved}")
    fs = cfg.failsafe
    print(f"envelope: a drone lands past {fs.max_offset_m:g} m horizontally from its hold point, above "
          f"{fs.max_altitude_m:g} m (below {fs.min_altitude_m:g} m in the profile), past |v_z| "
          f"{fs.max_abs_vz_mps:g} m/s, or {fs.bus_lost_s:g} s off the bus")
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
