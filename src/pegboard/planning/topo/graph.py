"""The global graph of stage T: global ids, implicit chain edges and per-node token Pre/Eff (paper IV-D-1/2).

Pre/Eff come from the one action table (:func:`pegboard.world.actions.ground`), never restated here. Each
pair's nodes are grounded in their local topological order against the state reached by simulating that
pair's own plan from ``S0_init``: roles such as pick's support ``s`` or align's held part ``m`` depend on the
state, and a pair's own earlier steps are the only state it can assume. Effects are *signed literals*
(``(token, True)`` for an add, ``(token, False)`` for a delete), so the effect algebra of Algorithms 4 and 5 can
tell "makes clear(h) true" from "makes clear(h) false".

A node's ``eff`` is its *effective* change in that pair-local state: an add of an atom already true or a delete
of one already false is a no-op there and is left out, as Delta(F_i) leaves out the pair's no-ops (a release of
a held part that was never localized does not "delete" ``localized``). ``deletes`` keeps every atom the action
may make false whatever the state, because another pair may have made it true in the global order; threat
analysis reads ``deletes``, the effect algebra of Algorithms 4 and 5 reads ``eff``.

Adjacency is a :class:`networkx.DiGraph` (plus the internal-edge subgraph, kept in step); reachability and
ancestors are :mod:`pegboard.graphs` queries on it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import networkx as nx

from pegboard import graphs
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
        super().__init__(f"global graph has a cycle: {graphs.cycle_text(self.cycle)}")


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
    deletes: frozenset[Token] = frozenset()
    """Every atom the action may make false (its ground delete list), no-op or not in the pair's own state."""
    runs_alone: bool = False
    """Whether the step's preconditions hold in its pair's own state (the pair's plan simulated from S0_init)."""

    @property
    def rank(self) -> tuple[int, int]:
        """Deterministic order key: input pair order, then local topological order."""
        return (self.pair_index, self.local_index)


@dataclass
class GlobalGraph:
    """G = (V, E) over global ids. Internal edges join nodes of one pair; cross edges join different pairs.

    The edges live in a networkx DiGraph whose nodes are inserted in rank order and whose adjacency dicts
    keep insertion order, so every run is deterministic regardless of string hash randomisation. The
    internal edges are mirrored in a second DiGraph so per-pair ancestor queries never walk cross edges.
    """

    nodes: dict[str, Node]
    pair_order: list[str]
    pair_nodes: dict[str, list[str]]
    terminal: dict[str, str]
    ungrounded: list[str] = field(default_factory=list)
    dag: nx.DiGraph = field(default_factory=nx.DiGraph)
    internal: nx.DiGraph = field(default_factory=nx.DiGraph)

    def __post_init__(self) -> None:
        self._rank: dict[str, tuple[int, int]] = {g: n.rank for g, n in self.nodes.items()}
        ordered = self.ordered(self.nodes)
        self.dag.add_nodes_from(ordered)
        self.internal.add_nodes_from(ordered)

    @property
    def succ(self) -> nx.classes.coreviews.AdjacencyView:
        """Successor view: ``succ[u]`` iterates u's successors in insertion order."""
        return self.dag.succ

    @property
    def pred(self) -> nx.classes.coreviews.AdjacencyView:
        """Predecessor view: ``pred[v]`` iterates v's predecessors in insertion order."""
        return self.dag.pred

    def add_edge(self, u: str, v: str) -> None:
        """Add u -> v (idempotent)."""
        self.dag.add_edge(u, v)
        if not self.is_cross(u, v):
            self.internal.add_edge(u, v)

    def remove_edge(self, u: str, v: str) -> None:
        """Remove u -> v if present."""
        if self.dag.has_edge(u, v):
            self.dag.remove_edge(u, v)
        if self.internal.has_edge(u, v):
            self.internal.remove_edge(u, v)

    def remove_node(self, g: str) -> None:
        """Remove a node and its incident edges."""
        self.dag.remove_node(g)
        self.internal.remove_node(g)
        del self.nodes[g]
        pair = g.split(GID_SEPARATOR, 1)[0]
        self.pair_nodes[pair] = [x for x in self.pair_nodes[pair] if x != g]

    def is_cross(self, u: str, v: str) -> bool:
        """True when u and v belong to different pairs."""
        return self.nodes[u].pair_id != self.nodes[v].pair_id

    def edges(self) -> list[tuple[str, str]]:
        """All edges, ordered by the rank of their source then target."""
        return [(u, v) for u in self.ordered(self.nodes) for v in self.ordered(self.dag.succ[u])]

    def cross_edges(self) -> list[tuple[str, str]]:
        """Edges between different pairs."""
        return [(u, v) for u, v in self.edges() if self.is_cross(u, v)]

    def internal_preds(self, v: str) -> list[str]:
        """Predecessors of v in the same pair, in rank order."""
        return self.ordered(self.internal.pred[v])

    def external_preds(self, v: str) -> list[str]:
        """Predecessors of v in other pairs, in rank order."""
        return [u for u in self.ordered(self.dag.pred[v]) if self.is_cross(u, v)]

    def internal_succs(self, u: str) -> list[str]:
        """Successors of u in the same pair, in rank order."""
        return self.ordered(self.internal.succ[u])

    def internal_ancestors(self, v: str) -> set[str]:
        """Nodes of v's pair that reach v through internal edges (v excluded)."""
        return graphs.ancestors(self.internal, v)

    def ordered_edges(self, edges: Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
        """Sort edges by the rank of their source, then their target."""
        rank = self._rank
        return sorted(edges, key=lambda e: (rank[e[0]], rank[e[1]]))

    def ordered(self, gids: Iterable[str]) -> list[str]:
        """Sort global ids by node rank."""
        rank = self._rank
        return sorted(gids, key=rank.__getitem__)

    def reachable(self, src: str, dst: str, *, internal: bool = False) -> bool:
        """Whether dst is reachable from src; ``internal`` keeps to edges inside src's pair."""
        return graphs.has_path(self.internal if internal else self.dag, src, dst)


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
                eff=signed_effects(action.add - state, action.delete & state),
                deletes=action.delete,
                runs_alone=action.pre <= state,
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
    return graphs.find_cycle(graph.dag)


def is_gripper_atom(atom: Token) -> bool:
    """``gripper_free`` and ``holding(x)``: the gripper's state, a single resource that every pick, insert,
    release, remove and align uses."""
    return atom.key in ("gripper_free", "holding")


def uses_gripper(node: Node) -> bool:
    """Whether the step needs or changes the gripper (needs gripper_free / holding, or sets either)."""
    return any(is_gripper_atom(a) for a in node.pre) or any(is_gripper_atom(a) for a, _ in node.eff)


def gripper_blocks(graph: GlobalGraph) -> dict[str, tuple[str, ...]]:
    """Each pair's gripper-holding segments, as atomic blocks: gid -> the block's members in rank order.

    A segment opens at a step that makes ``holding(x)`` true (a pick), or, when the pair starts with the
    gripper held, at its first step that needs ``holding``; it closes at the first later step that frees the
    gripper (an insert or release). Between the two the pair holds the gripper, so no other pair's gripper
    step may run there: the block is every node of the pair on an internal path from the opening to the
    closing step, and the staged sort never splits it. A segment whose freeing step was pruned (another pair
    frees the gripper) ends at its last step that needs or changes the gripper. Nodes outside every block map
    to a singleton.
    """
    blocks: dict[str, tuple[str, ...]] = {g: (g,) for g in graph.nodes}
    for pair in graph.pair_order:
        opening: str | None = None
        last_use: str | None = None
        for g in graph.ordered(graph.pair_nodes[pair]):
            node = graph.nodes[g]
            frees = any(value and atom.key == "gripper_free" for atom, value in node.eff)
            grabs = any(value and atom.key == "holding" for atom, value in node.eff)
            if opening is not None and grabs and last_use is not None:
                # A grab while a segment is open: the step that freed the gripper was pruned (another pair's
                # step frees it, e.g. releases or inserts the part held from the start), so the open segment
                # ends at its last gripper step; the steps after it (a localize) need no gripper and may
                # wait for the other pair's step that frees it.
                _close(graph, blocks, opening, last_use)
                opening = None
            if opening is None and (grabs or (not frees and any(a.key == "holding" for a in node.pre))):
                opening = g
                last_use = g
            if opening is not None and uses_gripper(node):
                last_use = g
            if opening is not None and frees:
                _close(graph, blocks, opening, g)
                opening = None
        if opening is not None and last_use is not None:
            _close(graph, blocks, opening, last_use)
    return blocks


def _close(graph: GlobalGraph, blocks: dict[str, tuple[str, ...]], opening: str, closing: str | None) -> None:
    """Record the block from ``opening`` to ``closing`` (to the pair's end when None)."""
    after = graph_descendants = graphs.descendants(graph.internal, opening)
    if closing is not None:
        after = (graph_descendants & graphs.ancestors(graph.internal, closing)) | {closing}
    members = tuple(graph.ordered({opening} | after))
    if len(members) < 2:
        return
    # Overlapping segments (an odd local plan that picks twice before freeing) fuse into one block.
    fused = set(members)
    for g in members:
        fused |= set(blocks[g])
    block = tuple(graph.ordered(fused))
    for g in block:
        blocks[g] = block
