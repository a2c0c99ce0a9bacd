"""swarmctl.graph: Assumption 1 and the laws' in-degree, each violation with its exact key and reason."""

from __future__ import annotations

import pytest

from swarmctl.graph import FOLLOWER_IN_DEGREE, SwarmGraph


def graph(roles: str, *edges: str) -> SwarmGraph:
    """``graph("L:leader f1 f2", "L->f1")``: roles in order (follower unless ``:leader``), edges."""
    nodes = {}
    for tok in roles.split():
        name, _, role = tok.partition(":")
        nodes[name] = role or "follower"
    return SwarmGraph(nodes, tuple(tuple(e.split("->")) for e in edges))


def test_a_chain_has_no_problems_and_its_order_depth_and_laws():
    g = graph("f2 L:leader f1", "f1->f2", "L->f1")
    assert g.problems() == []
    assert g.topological_order() == ["L", "f1", "f2"]
    assert g.depth() == {"L": 0, "f1": 1, "f2": 2}
    assert [g.law(n) for n in ("L", "f1", "f2")] == ["pid", "eq6a", "eq10"]
    assert g.leaders == ["L"] and g.in_neighbours("f2") == ["f1"] and g.out_neighbours("L") == ["f1"]


def test_from_edges_makes_every_other_node_a_follower():
    g = SwarmGraph.from_edges("L", [("L", "a"), ("a", "b")])
    assert g.roles == {"L": "leader", "a": "follower", "b": "follower"}
    assert g.problems() == []


@pytest.mark.parametrize(("g", "expected"), [
    (graph("a b"), [("drones", "expected exactly one drone with role leader, found 0")]),
    (graph("a:leader b:leader", "a->b"),  # reported alone: the other rules need the one leader
     [("drones", "expected exactly one drone with role leader, found 2 (a, b)")]),
    (graph("L:leader f1", "L->x"), [("edges[0]", "'L -> x': unknown drone 'x'; known: L, f1")]),
    (graph("L:leader f1", "L->f1", "f1->f1"), [("edges[1]", "'f1 -> f1': a drone cannot listen to itself")]),
    (graph("L:leader f1", "L->f1", "L->f1"), [("edges[1]", "'L -> f1': duplicate edge")]),
    (graph("L:leader a b", "L->a", "a->b", "b->a"),
     [("edges", "the graph must be acyclic (Assumption 1); cycle: a -> b -> a"),
      ("edges", f"follower 'a' has 2 in-neighbours (L, b); the follower laws (eqs. 6a, 10) take exactly "
                f"{FOLLOWER_IN_DEGREE}")]),
    (graph("L:leader a b c", "L->a", "b->c"),
     [("edges", "every follower must be reachable from the leader (spanning tree, Assumption 1); "
                "unreachable: b, c")]),
    (graph("L:leader a b", "a->L", "b->L"),  # no cycle: the leader hears a and b, both unreachable from it
     [("edges", "the leader 'L' must have no in-neighbour, has a, b"),
      ("edges", "every follower must be reachable from the leader (spanning tree, Assumption 1); "
                "unreachable: a, b")]),
    (graph("L:leader a", "a->L"),
     [("edges", "the leader 'L' must have no in-neighbour, has a"),
      ("edges", "every follower must be reachable from the leader (spanning tree, Assumption 1); "
                "unreachable: a")]),
])
def test_each_violation_has_its_key_and_reason(g, expected):
    assert g.problems() == expected


def test_edge_problems_are_reported_alone_and_all_of_them():
    """Unknown ends, self-loops and duplicates make the rest meaningless: they are all listed, alone."""
    g = graph("L:leader f1", "L->f1", "L->f1", "q->q")
    assert g.problems() == [
        ("edges[1]", "'L -> f1': duplicate edge"),
        ("edges[2]", "'q -> q': unknown drone 'q'; known: L, f1"),
        ("edges[2]", "'q -> q': unknown drone 'q'; known: L, f1"),
        ("edges[2]", "'q -> q': a drone cannot listen to itself"),
    ]


def test_a_leader_count_problem_is_reported_alone():
    assert graph("a:leader b:leader c").problems() == [
        ("drones", "expected exactly one drone with role leader, found 2 (a, b)")]


def test_a_cycle_with_one_leader_skips_the_reachability_check():
    # L -> a; b <-> c is a cycle unreachable from L: only the cycle (and the in-degree) is reported
    problems = graph("L:leader a b c", "L->a", "b->c", "c->b").problems()
    assert problems == [("edges", "the graph must be acyclic (Assumption 1); cycle: b -> c -> b")]


def test_find_cycle_finds_one_past_a_finished_branch():
    # a's branch (a -> b) is finished before c -> d -> c is entered
    g = graph("L:leader a b c d", "L->a", "a->b", "L->c", "c->d", "d->c")
    assert g.find_cycle() == ["c", "d", "c"]
    assert graph("L:leader a b", "L->a", "L->b", "a->b").find_cycle() is None  # a diamond is no cycle
    # a node reached twice (done the first time) is not a cycle
    assert graph("L:leader a b c", "L->a", "a->c", "L->b", "b->c").find_cycle() is None


def test_topological_order_of_a_cyclic_graph_names_the_cycle():
    with pytest.raises(ValueError, match=r"^graph has a cycle: a -> b -> a$"):
        graph("L:leader a b", "L->a", "a->b", "b->a").topological_order()


def test_describe_lists_every_drone_in_order():
    text = graph("f2 L:leader f1", "f1->f2", "L->f1").describe()
    lines = text.splitlines()
    assert lines[0].split() == ["drone", "role", "depth", "hears", "law"]
    assert [ln.split()[0] for ln in lines[1:]] == ["L", "f1", "f2"]
    assert lines[1:] == ["L            leader        0  -            PID (loop-shaped)",
                         "f1           follower      1  L            DMRAC eq. 6a (hears leader)",
                         "f2           follower      2  f1           DMRAC eq. 10 (hears follower)"]
