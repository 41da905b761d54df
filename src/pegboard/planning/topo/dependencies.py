"""Cross-pair dependency inference (Algorithm 4), the sequential safeguard, and redundancy pruning (Algorithm 5).

Token keys. A literal's key is its atom (``clear(hole_2)``, ``gripper_free``): the state variable whose value
it sets. The projection ``Pi_y(Delta(F_i))`` keeps the literals of ``Delta(F_i)`` about atoms that ``y``
requires, whatever value they set; the edge ``F_i -> y`` is added iff that projection is non-empty and every
literal in it makes true an atom in ``U(y)``. A provider that *falsifies* something ``y`` needs, or that also
sets unrelated values of those atoms, therefore gives no edge.

Mutual providers. When the gripper starts occupied every pair can end with ``gripper_free`` true, so pairs
can project onto each other symmetrically; the paper does not say how such mutual edges are broken. Here
candidate edges are considered in input pair order and one that would close a directed cycle is rejected
(recorded in :attr:`CrossInference.rejected`), i.e. the earlier pair provides. With
``resolve_mutual=False`` every edge is kept and the staged sort then reports the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pegboard.planning.topo.graph import GlobalGraph, Literal, Node, unmet
from pegboard.world.tokens import State, Token


@dataclass
class CrossInference:
    """What Algorithm 4 and the safeguard added."""

    edges: list[tuple[str, str]] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)
    sequential: list[tuple[str, str]] = field(default_factory=list)


def projection(delta: frozenset[Literal], node: Node) -> frozenset[Literal]:
    """Pi_y(Delta): literals of Delta whose atom is among the node's preconditions."""
    return frozenset(lit for lit in delta if lit[0] in node.pre)


def provides(delta: frozenset[Literal], node: Node, s0: State) -> bool:
    """The projection criterion: Pi_y(Delta) is non-empty and covers only unmet preconditions (made true)."""
    proj = projection(delta, node)
    if not proj:
        return False
    missing = unmet(node, s0)
    return all(value and atom in missing for atom, value in proj)


def _ancestors(graph: GlobalGraph, target: str) -> set[str]:
    """Nodes of target's pair that reach target through internal edges (target included)."""
    out = {target}
    stack = [target]
    while stack:
        for u in graph.internal_preds(stack.pop()):
            if u not in out:
                out.add(u)
                stack.append(u)
    return out


class PairOrder:
    """Incremental cycle detection on the pair-level graph (a dynamic topological order, Pearce-Kelly style).

    Pairs keep a position in a topological order of the pair graph; an edge that goes forward in that order
    can never close a cycle and costs O(1). A backward edge ``a -> b`` searches forward from b among pairs
    positioned up to a: reaching a means a cycle; otherwise the affected pairs are re-positioned.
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

    def _link(self, a: int, b: int) -> None:
        self.succ[a].add(b)
        self.pred[b].add(a)

    @staticmethod
    def _search(start: int, adj: list[set[int]], inside: object, stop: int | None) -> list[int] | None:
        """Nodes reachable from start within the bound; None if ``stop`` is among them."""
        seen = {start}
        stack = [start]
        while stack:
            k = stack.pop()
            if stop is not None and stop in adj[k]:
                return None
            for nxt in adj[k]:
                if nxt not in seen and inside(nxt):  # type: ignore[operator]
                    seen.add(nxt)
                    stack.append(nxt)
        return list(seen)


def infer_cross_edges(
    graph: GlobalGraph, deltas: dict[str, frozenset[Literal]], s0: State, *, resolve_mutual: bool = True
) -> CrossInference:
    """Algorithm 4: add every F_i -> y (y in another pair) whose projection criterion holds.

    Only terminal nodes provide, so a new edge ``F_i -> y`` (y in pair j) closes a cycle exactly when y
    reaches F_j inside pair j and pair j already reaches pair i; that is checked on the pair-level graph
    with :class:`PairOrder`, so the inference stays near-linear in the number of edges it adds.
    """
    result = CrossInference()
    pair_index = {p: k for k, p in enumerate(graph.pair_order)}
    order = PairOrder(len(graph.pair_order))
    reaches_terminal: dict[str, set[str]] = {p: _ancestors(graph, graph.terminal[p]) for p in graph.pair_order}
    # Atoms as their string forms: str hashes are cached, which makes the quadratic worst case (every pair
    # projecting gripper_free onto every other) several times faster than hashing Token tuples.
    by_atom: dict[str, list[str]] = {}
    missing: dict[str, frozenset[str]] = {}
    pre: dict[str, tuple[str, ...]] = {}
    for g in graph.ordered(graph.nodes):
        node = graph.nodes[g]
        missing[g] = frozenset(str(t) for t in unmet(node, s0))
        pre[g] = tuple(str(t) for t in node.pre)
        for atom in pre[g]:
            by_atom.setdefault(atom, []).append(g)
    for pair in graph.pair_order:
        provider = graph.terminal[pair]
        i = pair_index[pair]
        delta = {str(a): v for a, v in deltas[pair]}
        candidates: dict[str, None] = {}
        for atom in sorted(delta):
            for g in by_atom.get(atom, ()):
                if graph.nodes[g].pair_id != pair:
                    candidates[g] = None
        for y in graph.ordered(candidates):
            node = graph.nodes[y]
            # The projection criterion (see provides()), inlined over y's few preconditions.
            gap = missing[y]
            if not all(delta[a] and a in gap for a in pre[y] if a in delta):
                continue
            j = pair_index[node.pair_id]
            if y in reaches_terminal[node.pair_id]:
                if not order.add(i, j) and resolve_mutual:
                    result.rejected.append((provider, y))
                    continue
            graph.add_edge(provider, y)
            result.edges.append((provider, y))
    return result


def add_sequential_constraints(graph: GlobalGraph) -> list[tuple[str, str]]:
    """Safeguard (i): F_{i_k} -> every root of pair i_{k+1}, in input order (call when no cross edge exists)."""
    added: list[tuple[str, str]] = []
    for here, nxt in zip(graph.pair_order, graph.pair_order[1:], strict=False):
        for root in graph.pair_nodes[nxt]:
            if not graph.internal_preds(root):
                graph.add_edge(graph.terminal[here], root)
                added.append((graph.terminal[here], root))
    return added


@dataclass
class Pruning:
    """What Algorithm 5 changed."""

    removed_edges: list[tuple[str, str]] = field(default_factory=list)
    bypass_edges: list[tuple[str, str]] = field(default_factory=list)
    removed_nodes: list[str] = field(default_factory=list)


def provider_effects(graph: GlobalGraph, u: str, deltas: dict[str, frozenset[Literal]]) -> frozenset[Literal]:
    """Eff(u) of an external predecessor: a pair's terminal stands for the pair's whole net change
    Delta(F_i) (that is what its successors observe); any other node contributes its own effects."""
    pair = graph.nodes[u].pair_id
    return deltas[pair] if graph.terminal[pair] == u else graph.nodes[u].eff


def _internal_ancestors(graph: GlobalGraph, v: str) -> list[str]:
    """Every node of v's pair that reaches v through internal edges (v excluded), in rank order."""
    return graph.ordered(_ancestors(graph, v) - {v})


def prune_redundancy(graph: GlobalGraph, deltas: dict[str, frozenset[Literal]]) -> Pruning:
    """Algorithm 5: drop internal edges whose state contribution external predecessors already provide.

    For a node v with external predecessors, ``E_ext(v)`` is the union of their effects (a terminal's effect is
    its pair's net change, see :func:`provider_effects`) and ``E_int(v)`` the union over v's internal
    predecessors, read transitively (every internal ancestor: a supportive step's contribution usually
    reaches v through the pair's later steps, e.g. ``remove(hole) -> pick(peg) -> insert(peg, hole)``).
    An internal ancestor u with non-empty ``Eff(u)`` inside ``I(v) = E_ext(v) & E_int(v)`` loses its
    internal edges toward v, except an edge into an intermediate node that itself consumes u's effects
    without being covered; bypass edges from u's internal predecessors keep local reachability.

    A non-terminal node left with no successor at all contributed nothing but covered effects, so it is
    removed from the plan (this is where TOPO's step reduction comes from).
    """
    result = Pruning()
    had_succ = {g for g in graph.nodes if graph.succ[g]}

    def ext_effects(w: str) -> set[Literal]:
        out: set[Literal] = set()
        for u in graph.external_preds(w):
            out |= provider_effects(graph, u, deltas)
        return out

    for v in graph.ordered(graph.nodes):
        if not graph.external_preds(v):
            continue
        e_ext = ext_effects(v)
        ancestors = _internal_ancestors(graph, v)
        e_int: set[Literal] = set()
        for u in ancestors:
            e_int |= graph.nodes[u].eff
        covered = e_ext & e_int
        toward_v = set(ancestors) | {v}
        for u in ancestors:
            eff = graph.nodes[u].eff
            if not eff or not eff <= covered:
                continue
            made_true = {atom for atom, value in eff if value}
            for w in graph.internal_succs(u):
                if w not in toward_v:
                    continue
                consumes = bool(graph.nodes[w].pre & made_true)
                if w != v and consumes and not eff <= ext_effects(w):
                    continue
                graph.remove_edge(u, w)
                result.removed_edges.append((u, w))
                for p in graph.internal_preds(u):
                    if not graph.reachable(p, w, internal=True):
                        graph.add_edge(p, w)
                        result.bypass_edges.append((p, w))
    terminals = set(graph.terminal.values())
    for g in graph.ordered(graph.nodes):
        if g in had_succ and not graph.succ[g] and g not in terminals:
            graph.remove_node(g)
            result.removed_nodes.append(g)
    return result


def protect_initial_links(graph: GlobalGraph, deltas: dict[str, frozenset[Literal]], s0: State) -> CrossInference:
    """Extension beyond the paper: order a consumer of an initial-state token before another pair's step that
    falsifies that token for good (causal-link threat resolution by promotion).

    Algorithm 4 only adds edges *from* providers; it cannot see that pair i destroys something pair j takes
    from ``S0_init`` (e.g. pair j aligns a hole while still holding the part pair i releases first). For every
    surviving node y and atom a in ``Pre(y) & S0_init`` that no internal ancestor of y falsifies, and every
    node x of another pair that falsifies a while its pair's net change ``Delta(F_i)`` keeps a false, the edge
    ``y -> x`` is added unless it would close a cycle (then it is recorded as rejected). Runs after pruning,
    so steps that pruning found redundant no longer threaten anything.
    """
    result = CrossInference()
    destroyers: dict[Token, list[str]] = {}
    for g in graph.ordered(graph.nodes):
        node = graph.nodes[g]
        permanent = deltas[node.pair_id]
        for atom, value in node.eff:
            if not value and atom in s0 and (atom, False) in permanent:
                destroyers.setdefault(atom, []).append(g)
    if not destroyers:
        return result
    for y in graph.ordered(graph.nodes):
        node = graph.nodes[y]
        relied = [a for a in sorted(node.pre) if a in s0 and a in destroyers]
        if not relied:
            continue
        own_deletes = {atom for u in _internal_ancestors(graph, y) for atom, value in graph.nodes[u].eff if not value}
        for atom in relied:
            if atom in own_deletes:
                continue
            for x in destroyers[atom]:
                if graph.nodes[x].pair_id == node.pair_id or x in graph.succ[y]:
                    continue
                if graph.reachable(x, y):
                    result.rejected.append((y, x))
                    continue
                graph.add_edge(y, x)
                result.edges.append((y, x))
    return result

