"""Structured graph augmentation (paper Table III), edge sanitisation and parameter binding.

Anchors: ``v_hole`` is the pair's insert node (the step that uses the hole); ``v_peg`` is the pick of the
pair's male (the step that first handles the peg), or the insert itself when the plan never picks (the male
starts in the gripper). Edits are applied in the order align, remove, release, so the release node lands at
the root of the graph that already holds the remove nodes (release must precede them: remove needs a free
gripper). An edit whose node the plan already has (same action and target) is skipped rather than doubled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pegboard.model import ActionName, LocalPlan, Observation, PlanStep

POSE_PARAMS: tuple[str, ...] = ("x_m", "y_m", "z_m", "yaw_deg")
"""Node params overwritten by parameter binding with the target instance's current pose."""
NODE_PREFIX: dict[ActionName, str] = {ActionName.RELEASE: "rel", ActionName.REMOVE: "rem", ActionName.ALIGN: "aln"}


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
    blockers: tuple[tuple[str, str], ...]
    """(lower part, blocker resting on it) for every blocker on the male or the female."""


def _new_id(prefix: str, taken: set[str]) -> str:
    k = 1
    while f"{prefix}{k}" in taken:
        k += 1
    taken.add(f"{prefix}{k}")
    return f"{prefix}{k}"


def _roots(node_ids: Sequence[str], edges: Sequence[tuple[str, str]]) -> list[str]:
    has_pred = {v for _, v in edges}
    return [n for n in node_ids if n not in has_pred]


def _has(nodes: Sequence[PlanStep], action: ActionName, target: str, **params: str) -> bool:
    return any(
        n.action is action and n.target == target and all(n.params.get(k) == v for k, v in params.items())
        for n in nodes
    )


def apply_edits(
    plan: LocalPlan, flags: Flags, targets: EditTargets
) -> tuple[list[PlanStep], list[tuple[str, str]], list[str]]:
    """Table III on the plan's explicit edge set. Returns (nodes, edges, added node ids); edges unsanitised."""
    nodes = list(plan.nodes)
    edges = list(plan.chain_edges())
    taken = {n.id for n in nodes}
    added: list[str] = []
    insert = next(
        (n for n in reversed(nodes) if n.action is ActionName.INSERT and n.target == targets.male), None
    )
    if insert is None:
        raise AugmentError(f"local plan {plan.pair_id}: no insert of {targets.male} to anchor the edits on")
    v_hole = insert.id
    pick = next((n for n in nodes if n.action is ActionName.PICK and n.target == targets.male), None)
    v_peg = pick.id if pick is not None else v_hole

    if flags.align and not _has(nodes, ActionName.ALIGN, targets.female):
        a = _new_id(NODE_PREFIX[ActionName.ALIGN], taken)
        nodes.append(PlanStep(id=a, action=ActionName.ALIGN, target=targets.female))
        edges = [(u, a) if v == v_hole else (u, v) for u, v in edges] + [(a, v_hole)]
        added.append(a)
    if flags.remove:
        for lower, blocker in targets.blockers:
            if _has(nodes, ActionName.REMOVE, lower, blocker=blocker):
                continue
            r = _new_id(NODE_PREFIX[ActionName.REMOVE], taken)
            nodes.append(PlanStep(id=r, action=ActionName.REMOVE, target=lower, params={"blocker": blocker}))
            edges.append((r, v_peg))
            added.append(r)
    if flags.release and targets.held is not None and not _has(nodes, ActionName.RELEASE, targets.held):
        rel = _new_id(NODE_PREFIX[ActionName.RELEASE], taken)
        roots = _roots([n.id for n in nodes], edges)
        nodes.append(PlanStep(id=rel, action=ActionName.RELEASE, target=targets.held))
        edges += [(rel, r) for r in roots]
        added.append(rel)
    return nodes, edges, added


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
