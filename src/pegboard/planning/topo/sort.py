"""Staged topological sorting (Algorithm 6) and safeguard (ii): per-component sorting joined by gripper cost.

Chain decomposition. Within each pair, nodes touching a cross-pair edge are cut out as singletons ("external
contacts"); the rest of the pair's internal subgraph is split into maximal chains ``u1 -> ... -> uk`` where
each link ``u -> v`` is u's only internal successor and v's only internal predecessor. Contracting such a
chain can never create a cycle, and every chain is expanded back in its internal order.

Coarse order. ``TopoSort(G_coarse)`` is a depth-first post-order grown from each pair's last super-node in
input order, visiting a super-node's predecessors from *other* pairs before its own pair's: a pair's chain is
emitted only once the pairs it waits for have finished, right before the node that needs them. That keeps
local chains contiguous and places them as late as their successors allow (e.g. a gear's localize runs after
the hub gear it sits on was picked and mounted, not before). Any DFS post-order over predecessors is a valid
topological order, so every edge of G is respected.

``w.o. stage`` replaces all of this with a conventional single-stage sort: Kahn's algorithm with a FIFO
ready queue over the fine graph (the textbook order, which interleaves pairs breadth-first).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from pegboard.planning.topo.graph import GlobalGraph, TopoCycleError, find_cycle
from pegboard.world.tokens import State, Token, tok

GRIPPER_SWITCH_COST = 1
"""Cost of joining two components where the next one needs a gripper state the previous did not leave."""
_GRIPPER_FREE = tok("gripper_free")


@dataclass(frozen=True)
class Chain:
    """One super-node: an internal atomic chain (or a cut-out singleton) of one pair."""

    index: int
    pair_index: int
    members: tuple[str, ...]


def decompose_chains(graph: GlobalGraph) -> list[Chain]:
    """Cut external contacts and split each pair's remaining internal subgraph into atomic chains."""
    contacts = {g for u, v in graph.cross_edges() for g in (u, v)}
    chains: list[Chain] = []
    assigned: set[str] = set()

    def link(u: str) -> str | None:
        """u's chain successor, if u -> v is an unbranched internal link between non-contact nodes."""
        if u in contacts:
            return None
        nxt = graph.internal_succs(u)
        if len(nxt) != 1:
            return None
        v = nxt[0]
        if v in contacts or len(graph.internal_preds(v)) != 1:
            return None
        return v

    for pair in graph.pair_order:
        members = graph.pair_nodes[pair]
        linked_from = {v: u for u in members if (v := link(u)) is not None}
        for g in members:
            if g in assigned or g in linked_from:
                continue
            chain = [g]
            while (v := link(chain[-1])) is not None:
                chain.append(v)
            assigned.update(chain)
            chains.append(Chain(len(chains), graph.nodes[g].pair_index, tuple(chain)))
    return chains


def _components(nodes: list[int], edges: dict[int, set[int]]) -> list[list[int]]:
    """Weakly connected components (union-find), each in node order, ordered by their first node."""
    parent = {n: n for n in nodes}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for u, vs in edges.items():
        for v in vs:
            ru, rv = find(u), find(v)
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
    groups: dict[int, list[int]] = {}
    for n in nodes:
        groups.setdefault(find(n), []).append(n)
    return sorted(groups.values(), key=lambda c: c[0])


def _coarse(graph: GlobalGraph, chains: list[Chain]) -> tuple[dict[int, set[int]], dict[int, set[int]]]:
    owner = {g: c.index for c in chains for g in c.members}
    succ: dict[int, set[int]] = {c.index: set() for c in chains}
    pred: dict[int, set[int]] = {c.index: set() for c in chains}
    for u, v in graph.edges():
        a, b = owner[u], owner[v]
        if a != b:
            succ[a].add(b)
            pred[b].add(a)
    return succ, pred


def _dfs_order(component: list[int], chains: list[Chain], pred: dict[int, set[int]]) -> list[int]:
    """Post-order DFS over predecessors from each pair's last super-node, other pairs' predecessors first."""
    in_comp = set(component)
    pair_of = {c.index: c.pair_index for c in chains}
    seeds = sorted(component, key=lambda c: (pair_of[c], -c))
    # One seed per pair (its last chain) first, then every chain, so nothing is missed.
    last_per_pair: dict[int, int] = {}
    for c in seeds:
        last_per_pair.setdefault(pair_of[c], c)
    order_seeds = list(last_per_pair.values()) + sorted(component)
    emitted: set[int] = set()
    out: list[int] = []
    for seed in order_seeds:
        if seed in emitted:
            continue
        stack: list[tuple[int, list[int]]] = []
        visiting = {seed}

        def children(c: int) -> list[int]:
            preds = [p for p in pred[c] if p in in_comp and p not in emitted]
            return sorted(preds, key=lambda p: (pair_of[p] == pair_of[c], pair_of[p], p))

        stack.append((seed, children(seed)))
        while stack:
            c, rest = stack[-1]
            while rest and (rest[0] in emitted or rest[0] in visiting):
                rest.pop(0)
            if rest:
                nxt = rest.pop(0)
                visiting.add(nxt)
                stack.append((nxt, children(nxt)))
            else:
                stack.pop()
                emitted.add(c)
                out.append(c)
    return out


def _gripper_need(graph: GlobalGraph, seq: list[str]) -> Token | None:
    """The first gripper token the sequence requires (gripper_free or holding(x)), if any."""
    for g in seq:
        for t in sorted(graph.nodes[g].pre):
            if t == _GRIPPER_FREE or t.key == "holding":
                return t
    return None


def _gripper_after(graph: GlobalGraph, seq: list[str], start: Token | None) -> Token | None:
    """The gripper token left true after the sequence (tracking adds of gripper_free / holding)."""
    state = start
    for g in seq:
        for t, value in sorted(graph.nodes[g].eff):
            if value and (t == _GRIPPER_FREE or t.key == "holding"):
                state = t
    return state


def concatenate_by_gripper_cost(graph: GlobalGraph, parts: list[list[str]], s0: State) -> list[str]:
    """Safeguard (ii): join per-component sequences greedily by gripper state-switch cost, ties by input order."""
    current = _GRIPPER_FREE if _GRIPPER_FREE in s0 else next((t for t in s0 if t.key == "holding"), None)
    remaining = list(parts)
    out: list[str] = []
    while remaining:
        costs = [
            0 if need is None or need == current else GRIPPER_SWITCH_COST
            for need in (_gripper_need(graph, seq) for seq in remaining)
        ]
        best = min(range(len(remaining)), key=lambda k: (costs[k], k))
        seq = remaining.pop(best)
        out += seq
        current = _gripper_after(graph, seq, current)
    return out


def staged_sort(graph: GlobalGraph, s0: State) -> list[str]:
    """Algorithm 6 with safeguard (ii). Raises :class:`TopoCycleError` naming a cycle."""
    cycle = find_cycle(graph)
    if cycle is not None:
        raise TopoCycleError(cycle)
    chains = decompose_chains(graph)
    succ, pred = _coarse(graph, chains)
    comps = _components([c.index for c in chains], succ)
    parts: list[list[str]] = []
    for comp in comps:
        order = _dfs_order(comp, chains, pred)
        parts.append([g for c in order for g in chains[c].members])
    return concatenate_by_gripper_cost(graph, parts, s0)


def plain_sort(graph: GlobalGraph, s0: State) -> list[str]:
    """``w.o. stage``: single-stage Kahn sort with a FIFO ready queue per component, same concatenation."""
    cycle = find_cycle(graph)
    if cycle is not None:
        raise TopoCycleError(cycle)
    index = {g: k for k, g in enumerate(graph.ordered(graph.nodes))}
    succ = {index[u]: {index[v] for v in graph.succ[u]} for u in graph.nodes}
    comps = _components(sorted(index.values()), succ)
    rev = {k: g for g, k in index.items()}
    parts: list[list[str]] = []
    for comp in comps:
        members = set(comp)
        indeg = {k: sum(1 for u in graph.pred[rev[k]] if index[u] in members) for k in comp}
        ready = deque(k for k in comp if indeg[k] == 0)
        seq: list[str] = []
        while ready:
            k = ready.popleft()
            seq.append(rev[k])
            for v in sorted(succ[k]):
                indeg[v] -= 1
                if indeg[v] == 0:
                    ready.append(v)
        parts.append(seq)
    return concatenate_by_gripper_cost(graph, parts, s0)
