"""The typed data model every stage imports and none owns.

Re-exports the public models; :data:`ARTIFACTS` maps the names accepted by ``pegboard schema NAME``.
"""

from __future__ import annotations

from pydantic import BaseModel

from pegboard.model.common import SCHEMA_VERSION, Artifact, Pose, StrictModel
from pegboard.model.decompose import DecomposeResult, LLMCall, PairDecomposition
from pegboard.model.observation import (
    SEMANTIC_GROUPS,
    Category,
    Instance,
    Observation,
    SemanticGroup,
    groups_for,
)
from pegboard.model.plan import (
    BASIC_ACTIONS,
    LLM_FAILED,
    SUPPORTIVE_ACTIONS,
    ActionName,
    Attempt,
    CheckReport,
    ComponentState,
    EndEffector,
    GlobalPlan,
    GlobalStep,
    GoalStatus,
    LocalPlan,
    LocalPlanSet,
    PlanSource,
    PlanStep,
    UnmetPrecondition,
    WorldState,
)
from pegboard.model.scene import (
    Dependency,
    Pair,
    PairType,
    Part,
    PartKind,
    RestRelation,
    Scene,
    Shape,
    SizeClass,
    Suite,
    Task,
    TaskMode,
    Variant,
)
from pegboard.model.trace import ExecutionTrace

ARTIFACTS: dict[str, type[BaseModel]] = {
    "scene": Scene,
    "suite": Suite,
    "observation": Observation,
    "world-state": WorldState,
    "local-plan": LocalPlan,
    "local-plan-set": LocalPlanSet,
    "global-plan": GlobalPlan,
    "check-report": CheckReport,
    "execution-trace": ExecutionTrace,
    "decompose-result": DecomposeResult,
}
"""Name -> model for every artifact that can be exported as JSON Schema."""

__all__ = [
    "ARTIFACTS",
    "BASIC_ACTIONS",
    "SCHEMA_VERSION",
    "SEMANTIC_GROUPS",
    "SUPPORTIVE_ACTIONS",
    "ActionName",
    "Artifact",
    "LLM_FAILED",
    "Attempt",
    "Category",
    "CheckReport",
    "ComponentState",
    "Dependency",
    "DecomposeResult",
    "EndEffector",
    "ExecutionTrace",
    "GlobalPlan",
    "GlobalStep",
    "GoalStatus",
    "Instance",
    "LLMCall",
    "LocalPlan",
    "LocalPlanSet",
    "Observation",
    "Pair",
    "PairDecomposition",
    "PairType",
    "Part",
    "PartKind",
    "PlanSource",
    "PlanStep",
    "Pose",
    "RestRelation",
    "Scene",
    "SemanticGroup",
    "Shape",
    "SizeClass",
    "StrictModel",
    "Suite",
    "Task",
    "TaskMode",
    "UnmetPrecondition",
    "Variant",
    "WorldState",
    "groups_for",
]
