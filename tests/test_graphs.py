"""pegboard.graphs: the networkx-backed DAG routines, and the incremental order checked against networkx."""

from __future__ import annotations

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pegboard import graphs
from pegboard.model import LocalPlan, PlanStep
from pegboard.model.plan import topological_steps


def test_find_cycle_is_a_node_path_with_the_first_node_repeated() -> None:
    g = graphs.digraph("abcd", [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")])
    cycle = graphs.find_cycle(g)
    assert cycle is not None and cycle[0] == cycle[-1] and set(cycle) == {"a", "b", "c"}
    assert all(g.has_edge(u, v) for u, v in zip(cycle, cycle[1:], strict=False))
    assert graphs.find_cycle(graphs.digraph("ab", [("a", "b")])) is None


def test_topological_order_breaks_ties_by_insertion_order_or_key() -> None:
    g = graphs.digraph(["c", "a", "b"], [("b", "a")])
    assert graphs.topological_order(g) == ["c", "b", "a"]
    assert graphs.topological_order(g, key=str) == ["b", "a", "c"]
    with pytest.raises(graphs.CycleError, match="cycle a -> b -> a"):
        graphs.topological_order(graphs.digraph("ab", [("a", "b"), ("b", "a")]))


def test_weak_components_and_linear_extension() -> None:
    g = graphs.digraph("abcde", [("b", "a"), ("d", "c")])
    assert graphs.weak_components(g) == [["a", "b"], ["c", "d"], ["e"]]
    assert graphs.is_linear_extension(["b", "a", "d", "c", "e"], g)
    assert not graphs.is_linear_extension(["a", "b", "d", "c", "e"], g)
    assert not graphs.is_linear_extension(["b", "a", "d", "c"], g)


def test_local_plan_cycle_message_names_the_path() -> None:
    steps = [PlanStep(id=f"v{i}", action="localize", target="peg_1") for i in range(3)]
    with pytest.raises(ValueError, match=r"cycle v\d -> v\d -> v\d -> v\d"):
        LocalPlan(pair_id="p1", nodes=steps, edges=[("v0", "v1"), ("v1", "v2"), ("v2", "v0")])
    # Kahn order, ties by step order.
    assert [s.id for s in topological_steps(steps, [("v2", "v0")])] == ["v1", "v2", "v0"]


edge_lists = st.integers(min_value=2, max_value=9).flatmap(
    lambda n: st.tuples(
        st.just(n),
        st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=40),
    )
)


@settings(max_examples=200, deadline=None)
@given(edge_lists)
def test_incremental_order_agrees_with_networkx(case: tuple[int, list[tuple[int, int]]]) -> None:
    n, edges = case
    order = graphs.IncrementalOrder(n)
    reference = nx.DiGraph()
    reference.add_nodes_from(range(n))
    for a, b in edges:
        closes = graphs.would_close_cycle(reference, a, b)
        assert order.add(a, b) == (not closes)
        if not closes:
            reference.add_edge(a, b)
        assert nx.is_directed_acyclic_graph(reference)
        # The kept positions are a topological order of what was added, and reachability agrees.
        assert all(order.pos[u] < order.pos[v] for u, v in reference.edges)
    for a in range(n):
        for b in range(n):
            assert order.reaches(a, b) == graphs.has_path(reference, a, b)
