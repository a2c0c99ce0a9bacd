"""Communication graph of the swarm and the checks of the paper's Assumption 1.

An edge ``j -> i`` means drone j is an in-neighbour of drone i: i subscribes to j's state.
Assumption 1 asks for an unweighted, directed, acyclic graph containing a directed spanning
tree rooted at the leader. The follower laws (eqs. 6a and 10) each take exactly one
in-neighbour, so every follower must have in-degree 1 and the leader in-degree 0; the
graph is then a tree rooted at the leader.

A flight's graph may change (issue 32, the paper's future work): a follower whose in-neighbour is
lost re-attaches to the first valid drone of its ranked :meth:`SwarmGraph.candidates` (the
configured fallbacks, else the drones upstream of its in-neighbour, then the leader's successor);
each drone's state names the chain it follows (``path``), so the new edge is checked against
Assumption 1 where it is made: the new in-neighbour must reach the leader without passing through
the follower itself (no cycle), its chain fresh.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

#: In-degree each follower law supports (eq. 6a: the leader; eq. 10: one follower).
FOLLOWER_IN_DEGREE = 1

#: Deepest graph a state's ``path`` carries (hops from the leader, the leader included).
MAX_DEPTH = 16


@dataclass(frozen=True)
class SwarmGraph:
    """A directed communication graph.

    Attributes
    ----------
    roles : dict of str to str
        Drone id -> 'leader' | 'follower', in config order.
    edges : tuple of (str, str)
        (from, to) pairs: ``from`` is an in-neighbour of ``to``.
    """

    roles: dict
    edges: tuple

    @classmethod
    def from_config(cls, cfg) -> SwarmGraph:
        """The graph of a :class:`swarmctl.config.SwarmConfig`."""
        return cls({d.id: d.role for d in cfg.drones}, tuple(cfg.edge_pairs))

    @classmethod
    def from_edges(cls, leader: str, edges: Iterable[tuple[str, str]]) -> SwarmGraph:
        """A graph from a leader id and edges; every other node is a follower."""
        edges = tuple(edges)
        nodes = [leader] + [n for e in edges for n in e if n != leader]
        return cls({n: ("leader" if n == leader else "follower") for n in dict.fromkeys(nodes)}, edges)

    @property
    def leaders(self) -> list[str]:
        """Ids of the drones with role leader."""
        return [n for n, r in self.roles.items() if r == "leader"]

    def in_neighbours(self, node: str) -> list[str]:
        """Drones ``node`` listens to."""
        return [a for a, b in self.edges if b == node]

    def out_neighbours(self, node: str) -> list[str]:
        """Drones that listen to ``node``."""
        return [b for a, b in self.edges if a == node]

    def find_cycle(self) -> list[str] | None:
        """One directed cycle as a node list whose last element equals the first, or None."""
        colour = dict.fromkeys(self.roles, 0)  # 0 new, 1 on stack, 2 done
        stack: list[str] = []

        def visit(n: str) -> list[str] | None:
            colour[n] = 1
            stack.append(n)
            for m in self.out_neighbours(n):
                if m not in colour:
                    continue
                if colour[m] == 1:
                    return [*stack[stack.index(m):], m]
                if colour[m] == 0 and (cycle := visit(m)):
                    return cycle
            stack.pop()
            colour[n] = 2
            return None

        for n in self.roles:
            if colour[n] == 0 and (cycle := visit(n)):
                return cycle
        return None

    def reachable_from(self, root: str) -> set[str]:
        """Nodes with a directed path from ``root`` (root included)."""
        seen, todo = {root}, [root]
        while todo:
            for m in self.out_neighbours(todo.pop()):
                if m not in seen:
                    seen.add(m)
                    todo.append(m)
        return seen

    def problems(self) -> list[tuple[str, str]]:
        """Every violation of Assumption 1 and of the laws' in-degree, as (key, reason) pairs."""
        out: list[tuple[str, str]] = []
        leaders = self.leaders
        if len(leaders) != 1:
            out.append(("drones", f"expected exactly one drone with role leader, found {len(leaders)}"
                        + (f" ({', '.join(leaders)})" if leaders else "")))
        seen_edges: set[tuple[str, str]] = set()
        for i, (a, b) in enumerate(self.edges):
            for end in (a, b):
                if end not in self.roles:
                    out.append((f"edges[{i}]", f"'{a} -> {b}': unknown drone {end!r}; known: "
                                f"{', '.join(self.roles)}"))
            if a == b:
                out.append((f"edges[{i}]", f"'{a} -> {b}': a drone cannot listen to itself"))
            if (a, b) in seen_edges:
                out.append((f"edges[{i}]", f"'{a} -> {b}': duplicate edge"))
            seen_edges.add((a, b))
        if out:
            return out
        cycle = self.find_cycle()
        if cycle:
            out.append(("edges", f"the graph must be acyclic (Assumption 1); cycle: {' -> '.join(cycle)}"))
        for n, role in self.roles.items():
            deg = len(self.in_neighbours(n))
            if role == "leader" and deg:
                out.append(("edges", f"the leader {n!r} must have no in-neighbour, has "
                            f"{', '.join(self.in_neighbours(n))}"))
            if role == "follower" and deg > FOLLOWER_IN_DEGREE:
                out.append(("edges", f"follower {n!r} has {deg} in-neighbours "
                            f"({', '.join(self.in_neighbours(n))}); the follower laws (eqs. 6a, 10) take "
                            f"exactly {FOLLOWER_IN_DEGREE}"))
        if len(leaders) == 1 and not cycle:
            unreachable = [n for n in self.roles if n not in self.reachable_from(leaders[0])]
            if unreachable:
                out.append(("edges", "every follower must be reachable from the leader (spanning tree, "
                            f"Assumption 1); unreachable: {', '.join(unreachable)}"))
        return out

    def topological_order(self) -> list[str]:
        """Nodes, each after all its in-neighbours (the graph must be acyclic)."""
        indeg = {n: len(self.in_neighbours(n)) for n in self.roles}
        ready = [n for n in self.roles if indeg[n] == 0]
        order: list[str] = []
        while ready:
            n = ready.pop(0)
            order.append(n)
            for m in self.out_neighbours(n):
                indeg[m] -= 1
                if indeg[m] == 0:
                    ready.append(m)
        if len(order) != len(self.roles):
            raise ValueError(f"graph has a cycle: {' -> '.join(self.find_cycle() or [])}")
        return order

    def depth(self) -> dict[str, int]:
        """Hops from the leader for every node (leader 0)."""
        d: dict[str, int] = {}
        for n in self.topological_order():
            ins = self.in_neighbours(n)
            d[n] = 0 if not ins else 1 + max(d[m] for m in ins)
        return d

    def law(self, node: str) -> str:
        """Which control law a drone flies: 'pid' (leader), 'eq6a' (hears the leader), 'eq10'."""
        if self.roles[node] == "leader":
            return "pid"
        (src,) = self.in_neighbours(node)
        return "eq6a" if self.roles[src] == "leader" else "eq10"

    def ancestors(self, node: str) -> list[str]:
        """The drones upstream of ``node``, nearest first (its in-neighbour, that one's, ... the
        leader); empty for the leader."""
        out: list[str] = []
        while (ins := self.in_neighbours(node)) and ins[0] not in out:
            node = ins[0]
            out.append(node)
        return out

    def descendants(self, node: str) -> set[str]:
        """Drones with a directed path from ``node`` (``node`` excluded)."""
        return self.reachable_from(node) - {node}

    def candidates(self, node: str, fallbacks: Iterable[str] | None = None, successor: str = "") -> tuple[str, ...]:
        """The in-neighbours ``node`` may follow, best first: its configured in-neighbour, then
        ``fallbacks`` when given, else the drones upstream of its in-neighbour (nearest first) and
        the leader's ``successor`` (unless it is ``node`` or downstream of it); empty for the leader."""
        ins = self.in_neighbours(node)
        if not ins:
            return ()
        if fallbacks is not None:
            rest = list(fallbacks)
        else:
            rest = self.ancestors(ins[0])
            if successor and successor != node and successor not in self.descendants(node):
                rest.append(successor)
        return tuple(dict.fromkeys([ins[0], *rest]))

    def network_problems(self, fallbacks: dict, successor: str, late: dict | None = None) -> list[tuple[str, str]]:
        """What is wrong with a ``network`` section (fallbacks per follower, the leader's
        successor, the late drones with their start [s after the go]) for this graph, as (key,
        reason) pairs."""
        out: list[tuple[str, str]] = []
        followers = ", ".join(n for n, r in self.roles.items() if r == "follower")
        for node, after_s in (late or {}).items():
            key = f"network.late.{node}"
            if self.roles.get(node) != "follower":
                out.append((key, f"expected a follower's id, got {node!r}; followers: {followers}"))
            elif node == successor:
                out.append((key, "the successor flies from the start: it cannot join late"))
            elif hearers := [n for n in self.roles if node in self.in_neighbours(n)]:
                out.append((key, f"a late drone must be a leaf: {', '.join(hearers)} hear(s) it"))
            elif isinstance(after_s, bool) or not isinstance(after_s, (int, float)) or not 0.0 <= after_s <= 3600.0:
                out.append((key, f"expected its start in seconds after the go, 0 to 3600, got {after_s!r}"))
        leaders = self.leaders
        for node, ranked in fallbacks.items():
            key = f"network.fallbacks.{node}"
            if self.roles.get(node) != "follower":
                out.append((key, f"expected a follower's id, got {node!r}; followers: {followers}"))
                continue
            if not isinstance(ranked, list) or not all(isinstance(n, str) for n in ranked):
                out.append((key, f"expected a list of drone ids, got {ranked!r}"))
                continue
            below = self.descendants(node)
            for n in ranked:
                if n not in self.roles:
                    out.append((key, f"unknown drone {n!r}; known: {', '.join(self.roles)}"))
                elif n == node:
                    out.append((key, "a drone cannot listen to itself"))
                elif n in below:
                    out.append((key, f"{n!r} is downstream of {node!r}: following it would close a cycle"))
        if successor:
            key = "network.successor"
            if successor not in self.roles:
                out.append((key, f"unknown drone {successor!r}; known: {', '.join(self.roles)}"))
            elif self.roles[successor] != "follower" or self.in_neighbours(successor) != leaders[:1]:
                out.append((key, f"expected a follower that hears the leader ({', '.join(leaders)}): it continues "
                            f"the profile from the leader's states; got {successor!r}"))
        if self.roles and leaders and max(self.depth().values()) >= MAX_DEPTH:
            out.append(("edges", f"the graph is {max(self.depth().values())} hops deep; a state's path carries at "
                        f"most {MAX_DEPTH - 1}"))
        return out

    def describe(self) -> str:
        """Human-readable listing: topological order, depth, in-neighbour and law of every drone."""
        depth = self.depth()
        lines = [f"{'drone':<12} {'role':<9} {'depth':>5}  {'hears':<12} law"]
        for n in self.topological_order():
            ins = ", ".join(self.in_neighbours(n)) or "-"
            law = {"pid": "PID (loop-shaped)", "eq6a": "DMRAC eq. 6a (hears leader)",
                   "eq10": "DMRAC eq. 10 (hears follower)"}[self.law(n)]
            lines.append(f"{n:<12} {self.roles[n]:<9} {depth[n]:>5}  {ins:<12} {law}")
        return "\n".join(lines)
