"""Directed-graph routines shared by the data model and the planning stages, on :mod:`networkx`.

One place for the DAG questions the code base asks: is this edge set acyclic (and if not, which cycle),
a deterministic topological order, weakly connected components, ancestors and reachability. Everything is a
thin, deterministic wrapper over networkx: nodes are inserted in the order given, so networkx's own traversal
order (insertion-ordered dicts) is reproducible across processes whatever the string hash seed.

:class:`IncrementalOrder` is the one hand-kept structure: an online cycle check (a dynamic topological order,
Pearce-Kelly style) for the hot loop of TOPO's cross-pair inference, where tens of thousands of candidate
edges are each asked "would this close a cycle?". Its answers are checked against :func:`would_close_cycle`
(networkx) by a property test.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Sequence
from typing import Any, TypeVar

import networkx as nx

N = TypeVar("N", bound=Hashable)


def digraph(nodes: Iterable[N], edges: Iterable[tuple[N, N]]) -> nx.DiGraph:
    """A networkx DiGraph with the nodes in the given order, then the edges (unknown ends are added last)."""
    graph = nx.DiGraph()
    graph.add_nodes_from(nodes)
    graph.add_edges_from(edges)
    return graph


def find_cycle(graph: nx.DiGraph) -> list[Any] | None:
    """One directed cycle as a node path with the first node repeated last, or None for a DAG.

    The search starts from the graph's nodes in insertion order, so the cycle reported is deterministic.
    """
    # networkx's find_cycle walks edges, which is slow on dense DAGs; a DAG test is one Kahn pass, and the
    # cycle path is only searched for when there is one to report.
    if nx.is_directed_acyclic_graph(graph):
        return None
    try:
        edges = nx.find_cycle(graph, orientation="original")
    except nx.NetworkXNoCycle:
        return None
    path = [u for u, *_ in edges]
    return [*path, path[0]]


def cycle_text(cycle: Sequence[Any]) -> str:
    """A cycle path as ``a -> b -> a`` (the form error messages and tests rely on)."""
    return " -> ".join(str(n) for n in cycle)


def topological_order(graph: nx.DiGraph, key: Callable[[Any], Any] | None = None) -> list[Any]:
    """Kahn's order where, among ready nodes, the smallest ``key`` goes first (insertion order by default).

    Raises :class:`CycleError` naming a cycle when the graph is not a DAG.
    """
    if key is None:
        position = {n: i for i, n in enumerate(graph)}
        key = position.__getitem__
    try:
        return list(nx.lexicographical_topological_sort(graph, key=key))
    except nx.NetworkXUnfeasible as err:
        cycle = find_cycle(graph) or []
        raise CycleError(cycle) from err


class CycleError(ValueError):
    """The graph is not a DAG; :attr:`cycle` is one cycle, first node repeated last."""

    def __init__(self, cycle: Sequence[Any]) -> None:
        self.cycle = list(cycle)
        super().__init__(f"cycle {cycle_text(self.cycle)}")


def is_linear_extension(order: Sequence[Any], graph: nx.DiGraph) -> bool:
    """Whether ``order`` lists every node of ``graph`` exactly once with every edge pointing forward."""
    position = {n: i for i, n in enumerate(order)}
    if len(position) != len(order) or set(position) != set(graph.nodes):
        return False
    return all(position[u] < position[v] for u, v in graph.edges)


def weak_components(graph: nx.DiGraph, key: Callable[[Any], Any] | None = None) -> list[list[Any]]:
    """Weakly connected components, each sorted by ``key`` (insertion order by default), ordered by their
    first member."""
    if key is None:
        position = {n: i for i, n in enumerate(graph)}
        key = position.__getitem__
    comps = [sorted(c, key=key) for c in nx.weakly_connected_components(graph)]
    return sorted(comps, key=lambda c: key(c[0]))


def ancestors(graph: nx.DiGraph, node: Any) -> set[Any]:
    """Every node with a path to ``node`` (``node`` excluded)."""
    return set(nx.ancestors(graph, node))


def descendants(graph: nx.DiGraph, node: Any) -> set[Any]:
    """Every node reachable from ``node`` (``node`` excluded)."""
    return set(nx.descendants(graph, node))


def has_path(graph: nx.DiGraph, src: Any, dst: Any) -> bool:
    """Whether ``dst`` is reachable from ``src`` (a node reaches itself)."""
    return bool(nx.has_path(graph, src, dst))


def would_close_cycle(graph: nx.DiGraph, u: Any, v: Any) -> bool:
    """Whether adding ``u -> v`` would close a directed cycle (``v`` already reaches ``u``, or a self-loop)."""
    return u == v or (v in graph and u in graph and has_path(graph, v, u))


def quotient(graph: nx.DiGraph, block_of: Callable[[Any], Hashable]) -> nx.DiGraph:
    """The graph with each node replaced by its block (self-loops dropped); blocks in first-member order."""
    out = nx.DiGraph()
    out.add_nodes_from(block_of(n) for n in graph)
    out.add_edges_from((a, b) for u, v in graph.edges if (a := block_of(u)) != (b := block_of(v)))
    return out


class IncrementalOrder:
    """Online cycle detection over nodes ``0..n-1``: a dynamic topological order (Pearce-Kelly style).

    Nodes keep a position in a topological order of the edges added so far; an edge that goes forward in
    that order can never close a cycle and costs O(1). A backward edge ``a -> b`` searches forward from b
    among nodes positioned up to a: reaching a means a cycle (the edge is refused); otherwise the affected
    nodes are re-positioned. Equivalent to asking :func:`would_close_cycle` before each add, at a fraction of
    the cost when most edges go forward.
    """

    def __init__(self, n: int) -> None:
        self.pos = list(range(n))
        self.succ: list[set[int]] = [set() for _ in range(n)]
        self.pred: list[set[int]] = [set() for _ in range(n)]

    def add(self, a: int, b: int) -> bool:
        """Add a -> b unless it closes a cycle; returns whether it was added (or already present)."""
        if a == b:
            return False
        if b in self.succ[a]:
            return True
        lower, upper = self.pos[b], self.pos[a]
        if lower > upper:
            self._link(a, b)
            return True
        forward = self._search(b, self.succ, lambda k: self.pos[k] <= upper, stop=a)
        if forward is None:
            return False
        backward = self._search(a, self.pred, lambda k: self.pos[k] >= lower, stop=None) or []
        # Re-position: the backward set goes before the forward set, in the positions they occupied.
        slots = sorted(self.pos[k] for k in (*backward, *forward))
        ordered = sorted(backward, key=self.pos.__getitem__) + sorted(forward, key=self.pos.__getitem__)
        for k, slot in zip(ordered, slots, strict=True):
            self.pos[k] = slot
        self._link(a, b)
        return True

    def reaches(self, a: int, b: int) -> bool:
        """Whether b is reachable from a over the edges added so far."""
        if a == b:
            return True
        if self.pos[a] > self.pos[b]:
            return False  # a topological order never puts a node after one it reaches
        bound = self.pos[b]
        return self._search(a, self.succ, lambda k: self.pos[k] <= bound, stop=b) is None

    def _link(self, a: int, b: int) -> None:
        self.succ[a].add(b)
        self.pred[b].add(a)

    @staticmethod
    def _search(start: int, adj: list[set[int]], inside: Callable[[int], bool], stop: int | None) -> list[int] | None:
        """Nodes reachable from start within the bound; None if ``stop`` is among them."""
        seen = {start}
        stack = [start]
        while stack:
            k = stack.pop()
            if stop is not None and stop in adj[k]:
                return None
            for nxt in adj[k]:
                if nxt not in seen and inside(nxt):
                    seen.add(nxt)
                    stack.append(nxt)
        return list(seen)
