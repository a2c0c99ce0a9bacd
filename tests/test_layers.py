"""The layers of src/swarmctl: lower layers never import upper ones, and no module imports itself
through others (function-level imports included: a cycle hidden in a function is a cycle).

The ranks (docs/architecture.md, "Layers"), lowest first:

0. pure code: the controllers, the identification, the nominal model, the flight log's format;
1. the domain and the config: modes and the lifecycle, the vehicle's state, the graph, the
   failsafe rules, the outcome, the log schema, the model file, the broker URL, the bus's messages;
2. the agent core (its tick, its policies, its controller stack);
3. the adapters (bus, link, mocap, security) and simulated time (the plant, the fast simulator, the
   mock PX4, PX4 SITL);
4. the agent's asyncio shell, the reports and figures;
5. the commands and the orchestration of flights (everything not listed below).
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "swarmctl"

#: Module (or package prefix) -> rank; the longest matching prefix wins; unlisted modules rank 5 (the
#: package root holds only the version).
RANKS = {
    "swarmctl": 0, "swarmctl.control": 0, "swarmctl.ident": 0, "swarmctl.model": 0, "swarmctl.flight_log": 0,
    "swarmctl.config": 1, "swarmctl.modes": 1, "swarmctl.vehicle_state": 1, "swarmctl.log_schema": 1,
    "swarmctl.graph": 1, "swarmctl.failsafe": 1, "swarmctl.outcome": 1, "swarmctl.model_file": 1,
    "swarmctl.broker_url": 1, "swarmctl.dropout_spec": 1, "swarmctl.preflight": 1, "swarmctl.bus.schema": 1,
    "swarmctl.live_graph": 1,
    "swarmctl.agent.core": 2, "swarmctl.agent.policies": 2, "swarmctl.agent.stack": 2,
    "swarmctl.bus": 3, "swarmctl.link": 3, "swarmctl.mocap": 3, "swarmctl.security": 3, "swarmctl.sim": 3,
    "swarmctl.sitl": 3, "swarmctl.heap": 3, "swarmctl.tick_trigger": 3,
    "swarmctl.agent.shell": 4, "swarmctl.agent": 4, "swarmctl.report": 4, "swarmctl.run_plots": 4,
    "swarmctl.run_record": 4, "swarmctl.report_html": 4,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def rank(module: str) -> int:
    best, best_len = 5, -1
    for prefix, r in RANKS.items():
        if (module == prefix or (prefix != "swarmctl" and module.startswith(prefix + "."))) and len(prefix) > best_len:
            best, best_len = r, len(prefix)
    return best


def imports(path: Path, known: set[str]) -> set[str]:
    """The swarmctl modules ``path`` imports, anywhere in it (``from a import b`` counts ``a.b`` when
    that is a module, else ``a``)."""
    tree = ast.parse(path.read_text())
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != me:
                out.add(n)
    return out


def graph() -> dict[str, set[str]]:
    paths = sorted(SRC.rglob("*.py"))
    known = {module_name(p) for p in paths}
    return {module_name(p): imports(p, known) for p in paths}


def test_lower_layers_never_import_upper_ones():
    bad = [f"{m} (rank {rank(m)}) imports {n} (rank {rank(n)})"
           for m, deps in graph().items() for n in sorted(deps)
           if rank(n) > rank(m) and not (m == "swarmctl" or n.startswith(m + "."))]
    assert not bad, "\n".join(bad)


def cycles_of(g: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``g``: its strongly connected components of more than one module (a
    package's ``__init__`` is a module like any: re-exporting ``P.x`` from ``P`` is an edge)."""
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return cycles


def test_no_import_cycles():
    cycles = cycles_of(graph())
    assert not cycles, cycles


def test_a_cycle_is_caught():
    """The rule above can fail: a controller importing a command that flies it is a cycle."""
    g = graph()
    g["swarmctl.control.pid"] = g["swarmctl.control.pid"] | {"swarmctl.fly"}
    assert any("swarmctl.control.pid" in c and "swarmctl.fly" in c for c in cycles_of(g))


def test_an_upward_import_is_caught(tmp_path):
    """The rule above can fail: a controller importing the agent is reported."""
    g = {"swarmctl.control.pid": {"swarmctl.agent.core"}}
    bad = [(m, n) for m, deps in g.items() for n in deps if rank(n) > rank(m)]
    assert bad == [("swarmctl.control.pid", "swarmctl.agent.core")]
