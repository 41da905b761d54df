"""Staged topological sorting (Algorithm 6) and safeguard (ii): per-component sorting joined by gripper cost.

Gripper blocks. A pair's pick -> ... -> insert (or -> release) segment holds the gripper, so no other pair's
gripper step may run inside it; each such segment (:func:`~pegboard.planning.topo.graph.gripper_blocks`) is
one unit that the decomposition never splits, even when a cross-pair edge points into its middle (the edge
then orders its source before the whole block).

Chain decomposition. Within each pair, units touching a cross-pair edge are cut out on their own ("external
contacts": a singleton, or a whole gripper block); the rest of the pair's internal subgraph is split into
maximal chains ``u1 -> ... -> uk`` where each link ``u -> v`` is u's only internal successor unit and v's only
internal predecessor unit. Contracting such a chain can never create a cycle, and every chain is expanded
back in its internal order.

Coarse order. ``TopoSort(G_coarse)`` is a depth-first post-order grown from each pair's last super-node in
input order, visiting a super-node's predecessors from *other* pairs before its own pair's: a pair's chain is
emitted only once the pairs it waits for have finished, right before the node that needs them. That keeps
local chains contiguous and places them as late as their successors allow (e.g. a gear's localize runs after
the hub gear it sits on was picked and mounted, not before). Any DFS post-order over predecessors is a valid
topological order, so every edge of G is respected.

``w.o. stage`` replaces all of this with a conventional single-stage sort: Kahn's algorithm with a FIFO
ready queue over the fine graph (the textbook order, which interleaves pairs breadth-first, generation by
generation); it keeps no gripper block, which is part of what the ablation measures.

Components, the cycle check, the post-order and the Kahn generations are :mod:`pegboard.graphs` /
networkx queries.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx

from pegboard import graphs
from pegboard.planning.topo.graph import GlobalGraph, TopoCycleError, find_cycle, gripper_blocks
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
    """Cut external contacts and split each pair's remaining internal subgraph into atomic chains of units
    (gripper blocks stay whole)."""
    contacts = {g for u, v in graph.cross_edges() for g in (u, v)}
    block = gripper_blocks(graph)
    units = graphs.quotient(graph.internal, block.__getitem__)
    contact_units = {block[g] for g in contacts}
    chains: list[Chain] = []
    assigned: set[tuple[str, ...]] = set()

    def link(u: tuple[str, ...]) -> tuple[str, ...] | None:
        """u's chain successor, if u -> v is an unbranched internal link between non-contact units."""
        if u in contact_units:
            return None
        nxt = list(units.succ[u])
        if len(nxt) != 1:
            return None
        v = nxt[0]
        if v in contact_units or len(units.pred[v]) != 1:
            return None
        return v

    for pair in graph.pair_order:
        members = list(dict.fromkeys(block[g] for g in graph.ordered(graph.pair_nodes[pair])))
        linked_from = {v: u for u in members if (v := link(u)) is not None}
        for unit in members:
            if unit in assigned or unit in linked_from:
                continue
            chain = [unit]
            while (v := link(chain[-1])) is not None:
                chain.append(v)
            assigned.update(chain)
            gids = tuple(g for u in chain for g in u)
            chains.append(Chain(len(chains), graph.nodes[gids[0]].pair_index, gids))
    return chains


def _coarse(graph: GlobalGraph, chains: list[Chain]) -> nx.DiGraph:
    """The chain graph: one node per chain (by index), an edge wherever a fine edge crosses chains."""
    owner = {g: c.index for c in chains for g in c.members}
    return graphs.quotient(graph.dag, owner.__getitem__)


def _dfs_order(component: list[int], chains: list[Chain], coarse: nx.DiGraph) -> list[int]:
    """Post-order DFS over predecessors from each pair's last super-node, other pairs' predecessors first.

    The search graph points from each chain to its predecessors, listed in the preferred visiting order
    (other pairs first, then by pair and index), and its roots are inserted in seed order, so networkx's
    depth-first post-order visits exactly in that order.
    """
    pair_of = {c.index: c.pair_index for c in chains}
    # One seed per pair (its last chain) first, then every chain, so nothing is missed.
    last_per_pair: dict[int, int] = {}
    for c in sorted(component, key=lambda c: (pair_of[c], -c)):
        last_per_pair.setdefault(pair_of[c], c)
    seeds = list(dict.fromkeys([*last_per_pair.values(), *sorted(component)]))
    search = nx.DiGraph()
    search.add_nodes_from(seeds)
    in_comp = set(component)
    for c in seeds:
        preds = [p for p in coarse.pred[c] if p in in_comp]
        search.add_edges_from((c, p) for p in sorted(preds, key=lambda p: (pair_of[p] == pair_of[c], pair_of[p], p)))
    return list(nx.dfs_postorder_nodes(search))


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


def _check_acyclic(graph: GlobalGraph, coarse: nx.DiGraph | None = None, chains: list[Chain] | None = None) -> None:
    """Raise :class:`TopoCycleError` naming a cycle of the fine graph, or of the chain graph (as the chains'
    first members) when only contracting the gripper blocks closes one."""
    cycle = find_cycle(graph)
    if cycle is not None:
        raise TopoCycleError(cycle)
    if coarse is not None and chains is not None:
        coarse_cycle = graphs.find_cycle(coarse)
        if coarse_cycle is not None:
            raise TopoCycleError([chains[c].members[0] for c in coarse_cycle])


def staged_sort(graph: GlobalGraph, s0: State) -> list[str]:
    """Algorithm 6 with safeguard (ii). Raises :class:`TopoCycleError` naming a cycle."""
    _check_acyclic(graph)
    chains = decompose_chains(graph)
    coarse = _coarse(graph, chains)
    _check_acyclic(graph, coarse, chains)
    parts: list[list[str]] = []
    for comp in graphs.weak_components(coarse, key=int):
        order = _dfs_order(comp, chains, coarse)
        parts.append([g for c in order for g in chains[c].members])
    return concatenate_by_gripper_cost(graph, parts, s0)


def plain_sort(graph: GlobalGraph, s0: State) -> list[str]:
    """``w.o. stage``: single-stage Kahn sort with a FIFO ready queue per component, same concatenation."""
    _check_acyclic(graph)
    rank = {g: k for k, g in enumerate(graph.ordered(graph.nodes))}
    parts: list[list[str]] = []
    for comp in graphs.weak_components(graph.dag, key=rank.__getitem__):
        sub = graph.dag.subgraph(comp)
        parts.append([g for layer in nx.topological_generations(sub) for g in sorted(layer, key=rank.__getitem__)])
    return concatenate_by_gripper_cost(graph, parts, s0)
