"""Spent steps: redundancy pruning on the merged sequence, where the guarded ``clear`` is evaluated exactly.

Why Algorithm 5 cannot see these. Each node's Pre/Eff is grounded in its own pair's state (:mod:`.graph`), and
the guard on ``clear(y)`` (added only when nothing else still covers y) is evaluated there. When two pairs move
parts off the same y, neither pair's own state sees the other's move: pair A picks its male ``a`` off hole y
while blocker d still lies there (no ``clear(y)`` in Delta(A)); pair B removes d, then removes ``a`` (its last
remove adds ``clear(y)``). Merged with A first, B's ``remove(y, blocker=a)`` can no longer run
(``on(a, y)`` is false, ``a`` may even be inserted and no longer ``movable``), and it is also useless: B's
remove of d, run after A's pick, already finds y uncovered and makes it clear. Effect-subset pruning cannot
drop the remove, because the ``clear(y)`` it carries is in no other pair's effects: it is conditional on the
whole set of coverers. The same happens to any supportive step that several pairs share (the same remove in
two pairs' blocker chains, the same release of a held part) whenever the copies are not already comparable
through a cross edge, and to a release of a part another pair has inserted meanwhile.

What is done. After the sort, the merged sequence is simulated from ``S0_init`` with the action table
(:func:`pegboard.world.actions.ground`, so the guard sees the global state). A step is *spent* at its place,
and dropped, when everything it would make true already holds there and either

- it changes nothing at all (an exact no-op: e.g. the second copy of a remove whose blocker is already gone
  and not localized, a localize of a part whose pose is still known), or
- it cannot run (a precondition is false) and the only true tokens it would make false are neither coverers
  (:data:`~pegboard.world.actions.COVERING_KEYS`) nor ``holding``.

Dropping a spent step never makes a later step worse off: the state after it is the state the step would
have produced plus, at most, tokens it would have deleted; those are no coverers and no ``holding``, so
every later step grounds to the same action (support, held part and the guard read only those tokens) and
sees a superset of the state it saw before; preconditions are positive, so none becomes unmet. The first
copy of a shared step is the one kept (the one the order needs), and every later consumer already comes
after it in the sequence.

Only what other pairs did can make a step spent: a step that cannot run or changes nothing already in its
own pair's plan (an align of a hole perception sees aligned, a step that cannot be grounded) is left as the
upstream stage wrote it, for the dry run to report.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from pegboard import graphs
from pegboard.model import PartKind
from pegboard.planning.topo.graph import GlobalGraph
from pegboard.world.actions import COVERING_KEYS, GroundingError, LiveState, ground
from pegboard.world.tokens import State

_KEPT_TRUE_KEYS: frozenset[str] = COVERING_KEYS | {"holding"}
"""Token keys a dropped step must not leave true where it would have made them false: they decide how later
steps ground (the part's support, the held part) and whether the guard lets ``clear`` be added."""


@dataclass
class SpentSteps:
    """What the sequence-level pruning dropped."""

    removed_nodes: list[str] = field(default_factory=list)
    """Spent steps, in sequence order."""
    bypass_edges: list[tuple[str, str]] = field(default_factory=list)
    """Edges added from a dropped node's predecessors to its successors, so the graph keeps its order."""


def drop_spent_steps(
    graph: GlobalGraph, order: Sequence[str], s0: State, kinds: dict[str, PartKind]
) -> tuple[list[str], SpentSteps]:
    """Simulate ``order`` from ``s0`` and drop the spent steps (module docstring); returns the kept order.

    Dropped nodes are removed from ``graph`` with bypass edges from their predecessors to their successors,
    so the kept order is still a linear extension of the graph.
    """
    result = SpentSteps()
    live = LiveState(s0)
    kept: list[str] = []
    for g in order:
        node = graph.nodes[g]
        try:
            action = ground(node.step, live, kinds)
        except GroundingError:
            kept.append(g)
            continue
        if not (node.runs_alone and node.eff):
            # Spent already in its own pair's plan (or ungrounded there): not something another pair did, so
            # not TOPO's to second-guess; the step stays as the upstream stage wrote it.
            live.apply(action)
            kept.append(g)
            continue
        adds_hold = all(t in live for t in action.add)
        destroyed = [t for t in action.delete if t in live and t not in action.add]
        blocked = bool(action.missing(live))
        if adds_hold and (not destroyed or (blocked and not any(t.key in _KEPT_TRUE_KEYS for t in destroyed))):
            result.removed_nodes.append(g)
            continue
        live.apply(action)
        kept.append(g)
    for g in result.removed_nodes:
        preds, succs = list(graph.pred[g]), list(graph.succ[g])
        graph.remove_node(g)
        for p in preds:
            for s in succs:
                if not graphs.has_path(graph.dag, p, s):
                    graph.add_edge(p, s)
                    result.bypass_edges.append((p, s))
    return kept, result

