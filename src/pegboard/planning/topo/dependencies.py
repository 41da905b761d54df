"""Cross-pair dependency inference (Algorithm 4), the sequential safeguard, and redundancy pruning (Algorithm 5).

Token keys. A literal's key is its atom (``clear(hole_2)``, ``gripper_free``): the state variable whose value
it sets. The projection ``Pi_y(Delta(F_i))`` keeps the literals of ``Delta(F_i)`` about atoms that ``y``
requires, whatever value they set; the edge ``F_i -> y`` is added iff that projection is non-empty and every
literal in it makes true an atom in ``U(y)``. A provider that *falsifies* something ``y`` needs, or that also
sets unrelated values of those atoms, therefore gives no edge.

Mutual providers. When the gripper starts occupied every pair can end with ``gripper_free`` true, so pairs
can project onto each other symmetrically; the paper does not say how such mutual edges are broken. Here they
are resolved by what each side provides: every candidate edge is scored by how many pairs could give its
consumer the scarcest token it carries (the consumer's own pair counts when one of its earlier steps makes the
token true), and edges are added scarcest first, so an edge that carries the only
provider of a token (``fixed(hub)`` for a gear that sits on a hub gear) is always kept, and an edge that only
carries an interchangeable token (``gripper_free``, which every pair provides) is the one rejected when it would
close a cycle (recorded in :attr:`CrossInference.rejected`). Input position breaks ties only between edges that
provide equally scarce tokens, where any acyclic choice gives the same state. With ``resolve_mutual=False``
every edge is kept and the staged sort then reports the cycle.

Own support. A provider's net change can falsify an atom that y's own pair makes true again before y: every
pair releases the part held from the start, and the pair whose male it is localizes and picks it again before
inserting it. ``holding(spur)`` false in the hub pair's Delta says nothing about the spur pair's insert, which
holds the spur through its own pick; counting it would hide the one edge that carries ``fixed(hub)``. Such a
literal is left out of the projection for y (the causal-link protection below keeps the provider from landing
between y's own supporter and y).

Causal-link protection (:func:`protect_causal_links`, an extension beyond the paper, on by default). Every
non-gripper precondition of a surviving step has a supporter: the pair's own latest earlier step that makes it
true, else ``S0_init``, else an external predecessor that provides it. Another step that may falsify that atom
(its ground delete list, which under the action table includes a part's ``localized`` whenever the part moves)
is ordered before the supporter (demotion) or after the consumer (promotion), whichever keeps the graph, with
gripper blocks contracted, acyclic. ``gripper_free`` is left to the gripper blocks and Algorithm 4's edges: the
free gripper is a resource every segment consumes and restores, not a causal link. ``holding(x)`` is a link:
a pair that aligns a hole with the part held from the start must do so before another pair inserts that part.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import networkx as nx

from pegboard import graphs
from pegboard.graphs import IncrementalOrder
from pegboard.planning.topo.graph import GlobalGraph, Literal, Node, gripper_blocks, unmet
from pegboard.world.actions import COVERING_KEYS
from pegboard.world.tokens import State, Token, tok

_GRIPPER_FREE = tok("gripper_free")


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


PairOrder = IncrementalOrder
"""The pair-level online cycle check of Algorithm 4 (kept as a name; the structure lives in :mod:`pegboard.graphs`)."""


def infer_cross_edges(
    graph: GlobalGraph, deltas: dict[str, frozenset[Literal]], s0: State, *, resolve_mutual: bool = True
) -> CrossInference:
    """Algorithm 4: add every F_i -> y (y in another pair) whose projection criterion holds.

    Candidates are added scarcest token first (see the module docstring). Only terminal nodes provide, so a
    new edge ``F_i -> y`` (y in pair j) closes a cycle exactly when y reaches F_j inside pair j and pair j
    already reaches pair i; that is checked on the pair-level graph with :class:`~pegboard.graphs.IncrementalOrder`,
    so the inference stays near-linear in the number of edges it adds.
    """
    result = CrossInference()
    pair_index = {p: k for k, p in enumerate(graph.pair_order)}
    order = IncrementalOrder(len(graph.pair_order))
    reaches_terminal: dict[str, set[str]] = {
        p: graph.internal_ancestors(graph.terminal[p]) | {graph.terminal[p]} for p in graph.pair_order
    }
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
    candidates: list[tuple[str, str, tuple[str, ...]]] = []
    offers: dict[tuple[str, str], int] = {}
    supported: dict[str, frozenset[str]] = {}

    def own_support(y: str) -> frozenset[str]:
        """Atoms (as strings) that an internal ancestor of y makes true."""
        if y not in supported:
            supported[y] = frozenset(
                str(atom) for u in graph.internal_ancestors(y) for atom, value in graph.nodes[u].eff if value
            )
        return supported[y]

    for pair in graph.pair_order:
        provider = graph.terminal[pair]
        delta = {str(a): v for a, v in deltas[pair]}
        targets: dict[str, None] = {}
        for atom in sorted(delta):
            for g in by_atom.get(atom, ()):
                if graph.nodes[g].pair_id != pair:
                    targets[g] = None
        for y in graph.ordered(targets):
            # The projection criterion (see provides()), inlined over y's few preconditions; a falsified atom
            # that an earlier step of y's own pair makes true again is not the provider's business (module
            # docstring, "Own support").
            gap = missing[y]
            mine = own_support(y)
            carried = tuple(a for a in pre[y] if a in delta and (delta[a] or a not in mine))
            if not carried or not all(delta[a] and a in gap for a in carried):
                continue
            candidates.append((provider, y, carried))
            for a in carried:
                offers[(y, a)] = offers.get((y, a), 0) + 1
    # y's own pair counts as a provider of what an earlier step of it makes true (such an edge only serves
    # pruning, e.g. a clear(h) the pair's own remove makes).
    own = {y: own_support(y) for _, y, _ in candidates}
    # Scarcest first: the number of pairs that could give y the scarcest token this edge carries.
    scarcity = [min(offers[(y, a)] + (a in own[y]) for a in carried) for _, y, carried in candidates]
    ranked = sorted(range(len(candidates)), key=lambda k: (scarcity[k], k))
    for k in ranked:
        provider, y, _ = candidates[k]
        node = graph.nodes[y]
        if y in reaches_terminal[node.pair_id]:
            i, j = pair_index[graph.nodes[provider].pair_id], pair_index[node.pair_id]
            if not order.add(i, j) and resolve_mutual:
                result.rejected.append((provider, y))
                continue
        graph.add_edge(provider, y)
        result.edges.append((provider, y))
    result.edges = graph.ordered_edges(result.edges)
    result.rejected = graph.ordered_edges(result.rejected)
    return result


def add_sequential_constraints(graph: GlobalGraph) -> list[tuple[str, str]]:
    """Safeguard (i): F_{i_k} -> every root of pair i_{k+1} (call when no cross edge exists).

    The pairs are chained in input order, unless edges already in the graph (causal-link protection, which
    runs first) order some pairs: then in a topological order of the pair-level graph, ties in input order, so
    the chain never contradicts a protected link. An edge that would still close a cycle (gripper blocks
    contracted) is left out.
    """
    index = {p: k for k, p in enumerate(graph.pair_order)}
    pairs = graphs.quotient(graph.dag, lambda g: graph.nodes[g].pair_id)
    try:
        chain = graphs.topological_order(pairs, key=index.__getitem__)
    except graphs.CycleError:
        chain = list(graph.pair_order)
    order = _Order(graph)
    added: list[tuple[str, str]] = []
    for here, nxt in itertools.pairwise(chain):
        for root in graph.pair_nodes[nxt]:
            if not graph.internal_preds(root) and order.try_add(graph.terminal[here], root):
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
    return graph.ordered(graph.internal_ancestors(v))


def prune_redundancy(graph: GlobalGraph, deltas: dict[str, frozenset[Literal]]) -> Pruning:
    """Algorithm 5: drop internal edges whose state contribution external predecessors already provide.

    For a node v with external predecessors, ``E_ext(v)`` is the union of their effects (a terminal's effect is
    its pair's net change, see :func:`provider_effects`) and ``E_int(v)`` the union over v's internal
    predecessors, read transitively (every internal ancestor: a supportive step's contribution usually
    reaches v through the pair's later steps, e.g. ``remove(hole) -> pick(peg) -> insert(peg, hole)``).
    An internal ancestor u with non-empty (effective) ``Eff(u)`` inside ``I(v) = E_ext(v) & E_int(v)`` loses its
    internal edges toward v; bypass edges from u's internal predecessors keep local reachability.

    A step is never made redundant for v while another step of its pair that v does not precede still
    needs what it makes true and has no external predecessor of its own providing it: u keeps all its edges
    then (v's providers run before v, not before that step).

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
        toward_v = set(ancestors) | {v}
        after_v = graphs.descendants(graph.internal, v) | {v}
        covered = {u for u in ancestors if graph.nodes[u].eff and graph.nodes[u].eff <= e_ext}
        # A covered step stays while a step of its pair that v's providers do not precede (one between u and
        # v, or one v does not reach) needs what u makes true, has no external provider of it and is not
        # itself redundant; dropping one step can make another needed, hence the fixpoint.
        changed = True
        while changed:
            changed = False
            for u in graph.ordered(covered):
                made_true = {atom for atom, value in graph.nodes[u].eff if value}
                if any(
                    graph.nodes[w].pre & made_true and not graph.nodes[u].eff <= ext_effects(w)
                    for w in graphs.descendants(graph.internal, u) - after_v - covered
                ):
                    covered.discard(u)
                    changed = True
        for u in graph.ordered(covered):
            for w in graph.internal_succs(u):
                if w not in toward_v:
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


class _Order:
    """The graph's order as the staged sort will see it: gripper blocks contracted to one node each.

    Ordering questions are answered on the block quotient, so an edge added here can never force another
    pair's step into the middle of a gripper block (that would close a cycle in the quotient).
    """

    def __init__(self, graph: GlobalGraph) -> None:
        self.graph = graph
        self.block = gripper_blocks(graph)
        self.quotient = graphs.quotient(graph.dag, self.block.__getitem__)

    def before(self, a: str, b: str) -> bool:
        """Whether a is (already) ordered before b."""
        ba, bb = self.block[a], self.block[b]
        if ba == bb:
            return graphs.has_path(self.graph.dag, a, b)
        return graphs.has_path(self.quotient, ba, bb)

    def try_add(self, u: str, v: str) -> bool:
        """Add u -> v unless it would close a cycle (in the graph or in the block quotient)."""
        bu, bv = self.block[u], self.block[v]
        if u == v or graphs.has_path(self.graph.dag, v, u):
            return False
        if bu != bv:
            if graphs.would_close_cycle(self.quotient, bu, bv):
                return False
            self.quotient.add_edge(bu, bv)
        self.graph.add_edge(u, v)
        return True


def _supporter(
    graph: GlobalGraph, y: str, atom: Token, s0: State, deltas: dict[str, frozenset[Literal]]
) -> tuple[str | None, bool]:
    """Who makes ``atom`` true for y: (the pair's latest earlier producer | an external provider | None for
    S0_init, whether a supporter was found)."""
    ancestors = _internal_ancestors(graph, y)
    own = [u for u in ancestors if (atom, True) in graph.nodes[u].eff]
    if own:
        return own[-1], True
    if atom in s0 and not any((atom, False) in graph.nodes[u].eff for u in ancestors):
        return None, True
    for u in graph.external_preds(y):
        if (atom, True) in provider_effects(graph, u, deltas):
            return u, True
    return None, False


def does_the_job(x: Node, y: Node) -> bool:
    """Whether x does what y is there for, so that y run after x is spent (:mod:`.spent`).

    x falsifies an atom that y consumes (needs and makes false), so y can no longer run after x, and x gives
    every value y makes true: the same atom made true, or, for a guarded ``clear(t)``, a covering token of t
    that x removes (x takes the part off t, as y would). Another pair's pick of the blocker that y removes,
    or its insert of the held part that y releases, is such a step. The converse is not: a release does not
    insert, so a release still threatens the insert of the part it lets go.
    """
    if not any(atom in x.deletes for atom in y.pre & y.deletes):
        return False
    made_true = {a for a, value in x.eff if value}
    for a, value in y.eff:
        if not value or a in made_true:
            continue
        if a.key == "clear" and any(d.key in COVERING_KEYS and d.args[1] == a.args[0] for d in x.deletes):
            continue
        return False
    return True


def protect_causal_links(
    graph: GlobalGraph, deltas: dict[str, frozenset[Literal]], s0: State, *, spent_dropped: bool = False
) -> CrossInference:
    """Extension beyond the paper: causal-link threat resolution over the pruned graph.

    For every surviving step y and every non-gripper atom in ``Pre(y)``, the supporter is found (see
    :func:`_supporter`). A step x of another pair that may falsify the atom (``x.deletes``) and whose pair does
    not make it true again afterwards is a threat unless it is already ordered before the supporter or after
    y. It is then ordered before a supporting step (demotion: e.g. a blocker is moved before the pair that
    picks it looks at it) or, failing that, after y (promotion: a token y takes from ``S0_init`` can only be
    protected this way); promotion is tried first when Algorithm 4's edges already put y's pair before x's.
    Links from ``S0_init`` are resolved first, since they have one option only. An edge that would close a
    cycle, with gripper blocks contracted, is not added; the threat is recorded as rejected. Runs after
    pruning, so steps that pruning found redundant no longer threaten anything.

    With ``spent_dropped`` (the spent-step pruning of :mod:`.spent` runs on the merged sequence), a threat x
    that does y's job, itself or through an earlier step of its pair (:func:`does_the_job`: the pick of the
    blocker y removes, before the insert that makes it immovable), is left unordered: if x runs first, y is
    spent and dropped,
    which is what lets two pairs share a remove or a release instead of ordering each copy against the
    other (the order that forces can be cyclic when the two pairs also need each other's blockers moved).
    """
    result = CrossInference()
    destroyers: dict[Token, list[str]] = {}
    for g in graph.ordered(graph.nodes):
        node = graph.nodes[g]
        for atom in node.deletes:
            if atom == _GRIPPER_FREE:
                continue
            later = graphs.descendants(graph.internal, g)
            if any((atom, True) in graph.nodes[w].eff for w in later):
                continue  # its own pair restores it: a temporary change, not a threat to others
            destroyers.setdefault(atom, []).append(g)
    if not destroyers:
        return result
    order = _Order(graph)
    # The pair order Algorithm 4's edges already chose: a threat between two pairs is resolved the way that
    # keeps it (an edge against it interleaves the pairs and can leave a later threat with no acyclic choice).
    reach: dict[str, set[str]] = {}
    pairs: list[nx.DiGraph] = []

    def precedes(a: str, b: str) -> bool:
        """Whether pair a already runs before pair b (built on first use, memoised per a: few pairs take part
        in threats)."""
        if not pairs:
            pairs.append(graphs.quotient(graph.dag, lambda g: graph.nodes[g].pair_id))
        if a not in reach:
            reach[a] = graphs.descendants(pairs[0], a)
        return b in reach[a]

    links: list[tuple[int, tuple[int, int], str, Token, str | None]] = []
    for y in graph.ordered(graph.nodes):
        node = graph.nodes[y]
        for atom in sorted(node.pre):
            if atom not in destroyers:
                continue
            producer, found = _supporter(graph, y, atom, s0, deltas)
            if found:
                links.append((0 if producer is None else 1, node.rank, y, atom, producer))
    for _, _, y, atom, producer in sorted(links, key=lambda link: (link[0], link[1], str(link[3]))):
        pair = graph.nodes[y].pair_id
        for x in destroyers[atom]:
            if x == y or x == producer or graph.nodes[x].pair_id == pair:
                continue
            if order.before(y, x) or (producer is not None and order.before(x, producer)):
                continue
            if spent_dropped and any(
                does_the_job(graph.nodes[u], graph.nodes[y]) for u in (x, *graph.internal_ancestors(x))
            ):
                continue
            options = [(x, producer)] if producer is not None else []
            x_pair = graph.nodes[x].pair_id
            if precedes(x_pair, pair) or not precedes(pair, x_pair):
                options.append((y, x))  # demotion first, unless y's pair already runs before x's
            else:
                options.insert(0, (y, x))
            for u, v in options:
                if order.try_add(u, v):
                    result.edges.append((u, v))
                    break
            else:
                result.rejected.append((y, x))
    return result


protect_initial_links = protect_causal_links
"""The earlier name (links from ``S0_init`` only); the causal-link protection covers them first."""
