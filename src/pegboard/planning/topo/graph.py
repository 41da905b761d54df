"""The global graph of stage T: global ids, implicit chain edges and per-node token Pre/Eff (paper IV-D-1/2).

Pre/Eff come from the one action table (:func:`pegboard.world.actions.ground`), never restated here. Each
pair's nodes are grounded in their local topological order against the state reached by simulating that
pair's own plan from ``S0_init``: roles such as pick's support ``s`` or align's held part ``m`` depend on the
state, and a pair's own earlier steps are the only state it can assume. Effects are *signed literals*
(``(token, True)`` for an add, ``(token, False)`` for a delete), so the effect algebra of Algorithms 4 and 5 can
tell "makes clear(h) true" from "makes clear(h) false".
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from pegboard.model import ActionName, LocalPlan, PartKind, PlanStep
from pegboard.world.actions import GroundingError, ground
from pegboard.world.tokens import State, Token

GID_SEPARATOR = "::"
"""Global id = ``pair_id + GID_SEPARATOR + node_id`` (the paper's ``j::v``)."""

LOG = logging.getLogger(__name__)

Literal = tuple[Token, bool]
"""A signed token: (atom, value). ``value`` False means the action makes the atom false."""


class TopoError(RuntimeError):
    """Stage T could not produce a global sequence; the message says which input and why."""


class TopoInputError(TopoError):
    """A local plan is unusable (duplicate pair, a step that cannot be grounded, a bad id)."""


class TopoCycleError(TopoError):
    """The global graph has a directed cycle; :attr:`cycle` lists its global ids, first node repeated last."""

    def __init__(self, cycle: Sequence[str]) -> None:
        self.cycle = list(cycle)
        super().__init__(f"global graph has a cycle: {' -> '.join(self.cycle)}")


def gid(pair_id: str, node_id: str) -> str:
    """The global id ``j::v`` of node ``v`` of pair ``j``."""
    return f"{pair_id}{GID_SEPARATOR}{node_id}"


@dataclass(frozen=True)
class Node:
    """One global node with its grounded token semantics."""

    gid: str
    pair_id: str
    pair_index: int
    local_index: int
    step: PlanStep
    pre: frozenset[Token]
    eff: frozenset[Literal]

    @property
    def rank(self) -> tuple[int, int]:
        """Deterministic order key: input pair order, then local topological order."""
        return (self.pair_index, self.local_index)


@dataclass
class GlobalGraph:
    """G = (V, E) over global ids. Internal edges join nodes of one pair; cross edges join different pairs.

    Adjacency is kept in insertion-ordered dicts (used as ordered sets) so every run is deterministic
    regardless of string hash randomisation.
    """

    nodes: dict[str, Node]
    pair_order: list[str]
    pair_nodes: dict[str, list[str]]
    terminal: dict[str, str]
    ungrounded: list[str] = field(default_factory=list)
    succ: dict[str, dict[str, None]] = field(default_factory=dict)
    pred: dict[str, dict[str, None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._rank: dict[str, tuple[int, int]] = {g: n.rank for g, n in self.nodes.items()}
        for g in self.nodes:
            self.succ.setdefault(g, {})
            self.pred.setdefault(g, {})

    def add_edge(self, u: str, v: str) -> None:
        """Add u -> v (idempotent)."""
        self.succ[u][v] = None
        self.pred[v][u] = None

    def remove_edge(self, u: str, v: str) -> None:
        """Remove u -> v if present."""
        self.succ[u].pop(v, None)
        self.pred[v].pop(u, None)

    def remove_node(self, g: str) -> None:
        """Remove a node and its incident edges."""
        for v in list(self.succ[g]):
            self.remove_edge(g, v)
        for u in list(self.pred[g]):
            self.remove_edge(u, g)
        del self.succ[g], self.pred[g], self.nodes[g]
        pair = g.split(GID_SEPARATOR, 1)[0]
        self.pair_nodes[pair] = [x for x in self.pair_nodes[pair] if x != g]

    def is_cross(self, u: str, v: str) -> bool:
        """True when u and v belong to different pairs."""
        return self.nodes[u].pair_id != self.nodes[v].pair_id

    def edges(self) -> list[tuple[str, str]]:
        """All edges, ordered by the rank of their source then target."""
        out = [(u, v) for u in self.ordered(self.nodes) for v in self.ordered(self.succ[u])]
        return out

    def cross_edges(self) -> list[tuple[str, str]]:
        """Edges between different pairs."""
        return [(u, v) for u, v in self.edges() if self.is_cross(u, v)]

    def internal_preds(self, v: str) -> list[str]:
        """Predecessors of v in the same pair, in rank order."""
        return [u for u in self.ordered(self.pred[v]) if not self.is_cross(u, v)]

    def external_preds(self, v: str) -> list[str]:
        """Predecessors of v in other pairs, in rank order."""
        return [u for u in self.ordered(self.pred[v]) if self.is_cross(u, v)]

    def internal_succs(self, u: str) -> list[str]:
        """Successors of u in the same pair, in rank order."""
        return [v for v in self.ordered(self.succ[u]) if not self.is_cross(u, v)]

    def ordered(self, gids: Iterable[str]) -> list[str]:
        """Sort global ids by node rank."""
        rank = self._rank
        return sorted(gids, key=rank.__getitem__)

    def reachable(self, src: str, dst: str, *, internal: bool = False) -> bool:
        """Whether dst is reachable from src (iterative DFS); ``internal`` keeps to edges inside src's pair."""
        if src == dst:
            return True
        pair = self.nodes[src].pair_id
        stack, seen = [src], {src}
        while stack:
            for nxt in self.succ[stack.pop()]:
                if internal and self.nodes[nxt].pair_id != pair:
                    continue
                if nxt == dst:
                    return True
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        return False


def terminal_node(steps: Sequence[PlanStep], male: str | None = None) -> PlanStep:
    """F_i: the last insert (of the pair's declared male, when known) in local topological order, else the
    last node."""
    inserts = [s for s in steps if s.action is ActionName.INSERT]
    own = [s for s in inserts if s.target == male]
    if own:
        return own[-1]
    return inserts[-1] if inserts else steps[-1]


def signed_effects(add: Iterable[Token], delete: Iterable[Token]) -> frozenset[Literal]:
    """Add and delete lists as signed literals."""
    return frozenset([(t, True) for t in add] + [(t, False) for t in delete])


def net_change(before: State, after: State) -> frozenset[Literal]:
    """Signed literals that differ between two states; atoms unchanged (no-ops) are filtered out."""
    return signed_effects(after - before, before - after)


def _projection(
    steps: Sequence[PlanStep], held: set[str], by_arg: dict[str, list[Token]], nullary: list[Token]
) -> State:
    """The part of ``s0`` a pair's steps can observe: tokens about the parts they name, the parts those rest
    on, the held part, and the nullary tokens. Grounding and applying actions on this projection gives the
    same Pre/Eff and net change as on the whole state (actions read and write only their role parts, whose
    state-bound roles are the target's support and the held part), at a cost independent of scene size."""
    refs = {s.target for s in steps} | {v for s in steps for v in s.params.values() if isinstance(v, str)}
    supports = {t.args[1] for r in refs for t in by_arg.get(r, ()) if t.key == "on" and t.args[0] == r}
    out: set[Token] = set(nullary)
    for r in refs | held | supports:
        out.update(by_arg.get(r, ()))
    return frozenset(out)


def build_global_graph(
    local_plans: Sequence[LocalPlan], s0: State, kinds: dict[str, PartKind], *, strict: bool = False
) -> tuple[GlobalGraph, dict[str, frozenset[Literal]]]:
    """Build G = (union V'_j, union E'_j) with implicit chains, grounded Pre/Eff, and each pair's Delta(F_i).

    Returns the graph and ``Delta(F_i)`` per pair: the net change of the pair's plan through F_i relative to
    ``s0`` (its deterministic global effect; atoms it leaves as they were in ``s0`` are the no-ops filtered).
    A step that cannot be grounded raises :class:`TopoInputError` when ``strict``; otherwise it is kept with
    empty Pre/Eff (listed in ``graph.ungrounded``) so a perception error becomes a dry-run failure downstream.
    """
    if not local_plans:
        raise TopoInputError("no local plans to merge")
    seen_pairs: set[str] = set()
    nodes: dict[str, Node] = {}
    pair_nodes: dict[str, list[str]] = {}
    terminal: dict[str, str] = {}
    deltas: dict[str, frozenset[Literal]] = {}
    internal_edges: list[tuple[str, str]] = []
    ungrounded: list[str] = []
    by_arg: dict[str, list[Token]] = {}
    nullary: list[Token] = []
    held = {t.args[0] for t in s0 if t.key == "holding"}
    for t in s0:
        if not t.args:
            nullary.append(t)
        for a in set(t.args):
            by_arg.setdefault(a, []).append(t)
    for p_index, plan in enumerate(local_plans):
        pair = plan.pair_id
        if pair in seen_pairs:
            raise TopoInputError(f"pair {pair!r} has two local plans")
        if GID_SEPARATOR in pair or ":" in pair:
            raise TopoInputError(f"pair id {pair!r} may not contain ':'")
        seen_pairs.add(pair)
        if not plan.nodes:
            raise TopoInputError(f"local plan of pair {pair!r} has no nodes")
        ordered = plan.topological_order()
        final = terminal_node(ordered, plan.male)
        start = _projection(ordered, held, by_arg, nullary)
        state = start
        ids: list[str] = []
        delta: frozenset[Literal] | None = None
        for l_index, step in enumerate(ordered):
            if ":" in step.id:
                raise TopoInputError(f"pair {pair!r}: node id {step.id!r} may not contain ':'")
            g = gid(pair, step.id)
            try:
                action = ground(step, state, kinds)
            except GroundingError as err:
                if strict:
                    raise TopoInputError(f"pair {pair!r}, node {step.id!r}: {err}") from err
                # Perception can make a step ungroundable (a peg seen as a shaft). Keep the step with no
                # known semantics so the sequence is still produced and the dry run reports the failure.
                LOG.warning("pair %s, node %s: %s; kept without token semantics", pair, step.id, err)
                ungrounded.append(g)
                nodes[g] = Node(g, pair, p_index, l_index, step, frozenset(), frozenset())
                ids.append(g)
                if step.id == final.id:
                    delta = net_change(start, state)
                continue
            nodes[g] = Node(
                gid=g,
                pair_id=pair,
                pair_index=p_index,
                local_index=l_index,
                step=step,
                pre=action.pre,
                eff=signed_effects(action.add, action.delete),
            )
            ids.append(g)
            state = action.apply(state)
            if step.id == final.id:
                delta = net_change(start, state)
        pair_nodes[pair] = ids
        terminal[pair] = gid(pair, final.id)
        deltas[pair] = delta if delta is not None else frozenset()
        internal_edges += [(gid(pair, u), gid(pair, v)) for u, v in plan.chain_edges()]
    graph = GlobalGraph(nodes=nodes, pair_order=[p.pair_id for p in local_plans], pair_nodes=pair_nodes,
                        terminal=terminal, ungrounded=ungrounded)
    for u, v in internal_edges:
        graph.add_edge(u, v)
    return graph, deltas


def unmet(node: Node, s0: State) -> frozenset[Token]:
    """U(y): preconditions of the node that the initial state does not satisfy."""
    return frozenset(node.pre - s0)


def find_cycle(graph: GlobalGraph) -> list[str] | None:
    """A directed cycle as a gid path (first node repeated last), or None for a DAG."""
    colour = dict.fromkeys(graph.nodes, 0)
    for root in graph.ordered(graph.nodes):
        if colour[root]:
            continue
        stack: list[tuple[str, list[str]]] = [(root, graph.ordered(graph.succ[root]))]
        path = [root]
        colour[root] = 1
        while stack:
            node, rest = stack[-1]
            if rest:
                nxt = rest.pop(0)
                if colour[nxt] == 1:
                    return path[path.index(nxt):] + [nxt]
                if colour[nxt] == 0:
                    colour[nxt] = 1
                    path.append(nxt)
                    stack.append((nxt, graph.ordered(graph.succ[nxt])))
            else:
                colour[node] = 2
                path.pop()
                stack.pop()
    return None
