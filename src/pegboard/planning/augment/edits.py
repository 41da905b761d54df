"""Structured graph augmentation (paper Table III), composed so that every added step can run.

Anchors: ``v_hole`` is the pair's insert node (the step that uses the hole); ``v_peg`` is the pick of the
pair's male (the step that first handles the peg), or the insert itself when the plan never picks (the male
starts in the gripper). Edits are applied in the order align, remove, release.

Composition. The paper's edits name one supportive step each; here every added step also brings what its own
preconditions need (read from :data:`pegboard.world.actions.ACTION_TABLE`), so the augmented graph has a linear
extension that runs on the perceived state:

- **align** goes between everything that preceded the insert and the insert (it needs ``holding(m)``).
- **remove** is recursive: ``remove(x, blocker=b)`` needs ``clear(b)``, so every perceived part resting on b
  gets its own remove first, to any depth (several blockers on one part each get one; ``clear`` is guarded, so
  x is clear only once all of them are gone); the male lying on its own female needs none, its pick lifts it
  off. The removes on the pair's own parts precede ``v_peg`` (a remove needs a free gripper, which the pick
  takes), and a remove precedes every localize of the blocker it moves (a remove consumes the blocker's
  ``localized``).
- **release** goes at the root. A remove needs a free gripper, so with a perceived held part the removes get
  its release even when the release flag did not fire. The pair's *own* held male is released only when the
  pair's removes need the gripper, or when the flag fires and the plan picks the male again; otherwise it stays
  in hand (the pair inserts it directly, and align needs it held). A released part's pose is consumed, so its
  re-pick gets a fresh localize, and when the plan never picked the male a localize + pick of it are added
  after the release and the removes, before the align and the insert. A plan that picks a held male while no
  flag fires is left as it is: the stage's report names the pick's missing ``gripper_free``.

After the edits, :func:`prune_redundant` drops stale and duplicate supportive steps: a remove whose
``on(b,x)`` relation is not perceived, a second remove of the same relation, and a release of a part beyond
the times it can be held (held at the start, plus once per pick of it in the plan); a dropped node's
predecessors are linked to its successors so no ordering is lost.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import networkx as nx

from pegboard.model import ActionName, LocalPlan, Observation, PlanStep
from pegboard.model.plan import topological_steps

POSE_PARAMS: tuple[str, ...] = ("x_m", "y_m", "z_m", "yaw_deg")
"""Node params overwritten by parameter binding with the target instance's current pose."""
NODE_PREFIX: dict[ActionName, str] = {
    ActionName.RELEASE: "rel", ActionName.REMOVE: "rem", ActionName.ALIGN: "aln",
    ActionName.LOCALIZE: "loc", ActionName.PICK: "pck",
}
"""Id prefix of the nodes stage S adds (localize and pick only to re-pick a released male)."""

Link = tuple[str, str]
"""(lower part, blocker resting on it): one perceived ``on(blocker, lower)`` relation."""


class AugmentError(ValueError):
    """A plan cannot be augmented (no insert node to anchor on)."""


@dataclass(frozen=True)
class Flags:
    """Binarised supportive-action triggers for one pair."""

    release: bool = False
    remove: bool = False
    align: bool = False


@dataclass(frozen=True)
class EditTargets:
    """Part ids the edits act on, read from the observation."""

    male: str
    female: str
    held: str | None
    resting: tuple[Link, ...] = ()
    """Every perceived (lower, blocker) relation of the observation, not only those on the pair's parts."""

    @property
    def blockers(self) -> tuple[Link, ...]:
        """The blocker forest above the male and the female: every relation whose lower part is the male, the
        female, or (recursively) a blocker of one of them, breadth-first from the male, then the female."""
        return blocker_chain((self.male, self.female), self.resting)


def blocker_chain(roots: Sequence[str], resting: Sequence[Link]) -> tuple[Link, ...]:
    """Relations reachable from ``roots`` in the lower -> blocker graph, breadth-first from each root in turn
    (neighbours sorted), each once.

    A root may itself sit in another root's chain (the male resting on a blocker of the female): that link is
    kept, since the male must come off before the blocker under it can. A perceived cycle is not followed
    round (no order of removes could clear it; the stage's dry-run report names the precondition that stays
    false)."""
    graph = nx.DiGraph()
    graph.add_nodes_from(roots)
    graph.add_edges_from(resting)
    out: dict[Link, None] = {}
    for root in roots:
        out.update(dict.fromkeys(nx.bfs_edges(graph, root, sort_neighbors=sorted)))
    return tuple(out)


@dataclass
class _Graph:
    """A plan's nodes and explicit edges while edits are applied, with fresh-id bookkeeping."""

    nodes: list[PlanStep]
    edges: list[tuple[str, str]]
    added: list[str] = field(default_factory=list)

    def add(self, action: ActionName, target: str, **params: str) -> str:
        taken = {n.id for n in self.nodes}
        k = 1
        while f"{NODE_PREFIX[action]}{k}" in taken:
            k += 1
        node_id = f"{NODE_PREFIX[action]}{k}"
        self.nodes.append(PlanStep(id=node_id, action=action, target=target, params=dict(params)))
        self.added.append(node_id)
        return node_id

    def roots(self) -> list[str]:
        has_pred = {v for _, v in self.edges}
        return [n.id for n in self.nodes if n.id not in has_pred]

    def ids(self, action: ActionName, target: str) -> list[str]:
        return [n.id for n in self.nodes if n.action is action and n.target == target]

    def reaches(self, src: str, dst: str) -> bool:
        graph = nx.DiGraph(self.edges)
        return src == dst or (src in graph and dst in graph and nx.has_path(graph, src, dst))

    def link(self, u: str, v: str) -> None:
        """Add ``u -> v`` unless it would close a cycle (possible only against steps the input plan already
        had, e.g. a remove placed after the localize of its blocker; the dry-run report then names the
        precondition left false)."""
        if not self.reaches(v, u):
            self.edges.append((u, v))


def apply_edits(
    plan: LocalPlan, flags: Flags, targets: EditTargets
) -> tuple[list[PlanStep], list[tuple[str, str]], list[str]]:
    """Table III on the plan's explicit edge set, composed (see the module docstring).

    Returns (nodes, edges, added node ids); edges unsanitised, stale and duplicate steps not yet pruned."""
    g = _Graph(list(plan.nodes), list(plan.chain_edges()))
    male = targets.male
    insert = next((n for n in reversed(g.nodes) if n.action is ActionName.INSERT and n.target == male), None)
    if insert is None:
        raise AugmentError(f"local plan {plan.pair_id}: no insert of {male} to anchor the edits on")
    v_hole = insert.id
    pick = next((n.id for n in g.nodes if n.action is ActionName.PICK and n.target == male), None)

    # An align the plan already has counts as the align (a re-picked male must still precede it).
    align = next(iter(g.ids(ActionName.ALIGN, targets.female)), None)
    if flags.align and align is None:
        align = g.add(ActionName.ALIGN, targets.female)
        g.edges = [(u, align) if v == v_hole else (u, v) for u, v in g.edges] + [(align, v_hole)]

    # Removes, recursively: the one clearing `lower` waits for the ones clearing its blocker.
    remove_of: dict[Link, str] = {}
    if flags.remove:
        for link in targets.blockers:
            lower, blocker = link
            if link == (targets.female, male):
                continue  # the male lying on its own female: its pick lifts it off (and clears the female)
            existing = next((n.id for n in g.nodes if n.action is ActionName.REMOVE and n.target == lower
                             and n.params.get("blocker") == blocker), None)
            remove_of[link] = existing or g.add(ActionName.REMOVE, lower, blocker=blocker)
        for (_, blocker), r in remove_of.items():
            for up in remove_of:
                if up[0] == blocker:
                    g.link(remove_of[up], r)
            # The remove moves the blocker: any pose the plan takes of it must be taken afterwards.
            for loc in g.ids(ActionName.LOCALIZE, blocker):
                g.link(r, loc)
    pair_removes = [r for (lower, _), r in remove_of.items() if lower in (male, targets.female)]
    needs_gripper = any(n.action is ActionName.REMOVE for n in g.nodes)

    held = targets.held
    release = held is not None and not g.ids(ActionName.RELEASE, held)
    if held == male:
        # The pair's own male: keep it in hand unless something needs the gripper before the insert.
        release = release and (needs_gripper or (flags.release and pick is not None))
    else:
        release = release and (flags.release or needs_gripper)
    if release and held == male:
        if pick is None:
            pick = g.add(ActionName.PICK, male)
            if align is not None:
                g.link(pick, align)
            g.link(pick, v_hole)
        # Released, the male's pose is unknown again: its pick needs a localize after the release.
        if not any(g.reaches(loc, pick) for loc in g.ids(ActionName.LOCALIZE, male)):
            g.link(g.add(ActionName.LOCALIZE, male), pick)
    v_peg = pick if pick is not None else v_hole
    for r in pair_removes:
        g.link(r, v_peg)
    if release and held is not None:
        roots = g.roots()
        rel = g.add(ActionName.RELEASE, held)
        g.edges += [(rel, r) for r in roots]
    elif held is not None and needs_gripper:
        # The plan already releases the held part: the removes still wait for that release.
        for rel in g.ids(ActionName.RELEASE, held):
            for r in remove_of.values():
                g.link(rel, r)
    return g.nodes, g.edges, g.added


def prune_redundant(
    nodes: Sequence[PlanStep], edges: Sequence[tuple[str, str]], targets: EditTargets
) -> tuple[list[PlanStep], list[tuple[str, str]], list[str]]:
    """Drop stale and duplicate supportive steps (see the module docstring); returns (nodes, edges, dropped
    node ids). Which of two duplicates is kept follows a topological order of ``edges`` (node order on ties)."""
    perceived = set(targets.resting)
    picks: dict[str, int] = {}
    for n in nodes:
        if n.action is ActionName.PICK:
            picks[n.target] = picks.get(n.target, 0) + 1
    seen_removes: set[Link] = set()
    releases: dict[str, int] = {}
    dropped: list[str] = []
    for n in topological_steps(list(nodes), list(edges)):
        if n.action is ActionName.REMOVE:
            link = (n.target, str(n.params.get("blocker")))
            if link not in perceived or link in seen_removes:
                dropped.append(n.id)
            seen_removes.add(link)
        elif n.action is ActionName.RELEASE:
            releases[n.target] = releases.get(n.target, 0) + 1
            if releases[n.target] > picks.get(n.target, 0) + (n.target == targets.held):
                dropped.append(n.id)
    out_edges = list(edges)
    for d in dropped:
        preds = [u for u, v in out_edges if v == d]
        succs = [v for u, v in out_edges if u == d]
        out_edges = [(u, v) for u, v in out_edges if d not in (u, v)] + [(u, v) for u in preds for v in succs]
    gone = set(dropped)
    return [n for n in nodes if n.id not in gone], out_edges, dropped


def sanitise_edges(node_ids: Sequence[str], edges: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    """Drop self-loops, duplicate edges and edges whose terminals are not nodes; keep first-seen order."""
    known = set(node_ids)
    seen: set[tuple[str, str]] = set()
    out: list[tuple[str, str]] = []
    for u, v in edges:
        if u == v or u not in known or v not in known or (u, v) in seen:
            continue
        seen.add((u, v))
        out.append((u, v))
    return out


def bind_parameters(nodes: Sequence[PlanStep], observation: Observation) -> list[PlanStep]:
    """Overwrite each node's pose params with its target instance's current pose, where the target is known."""
    known = {i.id: i for i in observation.instances}
    out: list[PlanStep] = []
    for n in nodes:
        inst = known.get(n.target)
        if inst is None:
            out.append(n)
            continue
        pose = inst.pose
        params = dict(n.params)
        params.update({"x_m": pose.x_m, "y_m": pose.y_m, "z_m": pose.z_m, "yaw_deg": pose.yaw_deg})
        out.append(n.model_copy(update={"params": params}))
    return out
