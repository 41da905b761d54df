"""Data association for evaluation: which scene part each perceived instance is (reads the truth).

Perception owns identity: instances carry perception's own ids (``hole00``, ``peg01`` ...), never the scene's part ids.
Everything that scores a plan against the true scene (the dry run in the pipeline, the metrics, oracle-side
comparisons) first maps instance ids to scene part ids with :func:`associate`, then translates the plan with
:func:`translate_global_plan` / :func:`translate_local_plan` / :func:`translate_local_plan_set`.

Only evaluation, metrics and oracle-side code may import this module: it reads the true scene. Planners and
the robot side never see the truth, so they never associate.

The association is an optimal assignment (``scipy.optimize.linear_sum_assignment``) on a cost that is the 3-D
distance between the instance's perceived pose and the part's true pose (XY plus height, so that two parts
stacked on one spot are told apart by height; XY only for the part in the gripper) plus a size-mismatch term, over
category-compatible pairs only.
Assignments farther than :data:`ASSOCIATION_GATE_MM` are dropped, so an instance with no true part near it
(a hallucination) maps to nothing.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from pegboard.model import GlobalPlan, LocalPlan, LocalPlanSet, Observation, Part, PartKind, PlanStep, Scene
from pegboard.perception.standin import category_of
from pegboard.world.tokens import State, Token

ASSOCIATION_GATE_MM = 30.0
"""Largest association cost (mm) accepted; perceived poses are within a few mm of the truth."""
SIZE_WEIGHT_PER_MM = 1.0
"""Cost in mm of distance per mm of width mismatch between the instance's size estimate and the part."""
_INFEASIBLE = 1e9


def _cost(inst_pose_mm: tuple[float, float, float], inst_size: float | None, part: Part) -> float:
    px, py, pz = part.pose.x_m * 1000.0, part.pose.y_m * 1000.0, part.pose.z_m * 1000.0
    if part.in_gripper:
        # A scene places a held part at a nominal height under the gripper; the cell holds it by its grasp
        # geometry (a gear tens of millimetres higher than a peg), so only its XY is comparable.
        pz = inst_pose_mm[2]
    dist = math.dist(inst_pose_mm, (px, py, pz))
    size_term = 0.0
    if inst_size is not None and part.kind is not PartKind.GRIPPER:
        size_term = SIZE_WEIGHT_PER_MM * abs(inst_size - part.nominal_mm)
    return dist + size_term


def associate(observation: Observation, scene: Scene, *, gate_mm: float = ASSOCIATION_GATE_MM) -> dict[str, str]:
    """Instance id -> scene part id, one-to-one; instances with no compatible part within the gate are absent."""
    instances = observation.instances
    parts = scene.parts
    if not instances or not parts:
        return {}
    cost = np.full((len(instances), len(parts)), _INFEASIBLE)
    for i, inst in enumerate(instances):
        pose = (inst.pose.x_m * 1000.0, inst.pose.y_m * 1000.0, inst.pose.z_m * 1000.0)
        for j, part in enumerate(parts):
            if category_of(part) is inst.category:
                cost[i, j] = _cost(pose, inst.size_mm, part)
    rows, cols = linear_sum_assignment(cost)
    return {
        instances[i].id: parts[j].id
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True)
        if cost[i, j] <= gate_mm
    }


def instances_of(observation: Observation, scene: Scene, *, gate_mm: float = ASSOCIATION_GATE_MM) -> dict[str, str]:
    """Scene part id -> the instance perception reported for it (the inverse of :func:`associate`; parts it
    missed are absent)."""
    return {part: inst for inst, part in associate(observation, scene, gate_mm=gate_mm).items()}


def translate_state(state: State, mapping: dict[str, str]) -> State:
    """A symbolic state with every token argument renamed (unknown ids stay as they are)."""
    return frozenset(Token(t.key, tuple(mapping.get(a, a) for a in t.args)) for t in state)


def _rename(value: str, mapping: dict[str, str]) -> str:
    return mapping.get(value, value)


def translate_step(step: PlanStep, mapping: dict[str, str]) -> PlanStep:
    """A plan step with its target and string parameters renamed (unknown ids stay as they are)."""
    params = {k: (_rename(v, mapping) if isinstance(v, str) else v) for k, v in step.params.items()}
    return step.model_copy(update={"target": _rename(step.target, mapping), "params": params})


def translate_local_plan(plan: LocalPlan, mapping: dict[str, str]) -> LocalPlan:
    """A local plan in scene ids: nodes, male and female renamed (pair id, node ids and attempts kept)."""
    return plan.model_copy(
        update={
            "male": _rename(plan.male, mapping) if plan.male is not None else None,
            "female": _rename(plan.female, mapping) if plan.female is not None else None,
            "nodes": [translate_step(s, mapping) for s in plan.nodes],
        }
    )


def translate_local_plan_set(plans: LocalPlanSet, mapping: dict[str, str]) -> LocalPlanSet:
    """Every local plan of a set in scene ids."""
    return plans.model_copy(update={"plans": [translate_local_plan(p, mapping) for p in plans.plans]})


def translate_global_plan(plan: GlobalPlan, mapping: dict[str, str]) -> GlobalPlan:
    """A global plan in scene ids (gids and pair ids are labels and are kept); unknown ids stay, so the
    checker reports them as unknown parts."""
    steps = [s.model_copy(update={"step": translate_step(s.step, mapping)}) for s in plan.steps]
    return plan.model_copy(update={"steps": steps})
