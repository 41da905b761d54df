"""Plan artifacts shared by stages D, S, T and X, and the dry-run report.

Action *names* live here because every plan carries them; action *semantics* (preconditions and effects)
live once, as data, in :mod:`pegboard.world.actions`.
"""

from __future__ import annotations

from enum import Enum

from pydantic import Field, model_validator

from pegboard import graphs
from pegboard.model.common import Artifact, Pose, StrictModel

ParamValue = str | float | int | bool | list[float]


class ActionName(str, Enum):
    """Basic actions (A_base) and supportive actions (A_supp)."""

    LOCALIZE = "localize"
    PICK = "pick"
    INSERT = "insert"
    RELEASE = "release"
    REMOVE = "remove"
    ALIGN = "align"


BASIC_ACTIONS: tuple[ActionName, ...] = (ActionName.LOCALIZE, ActionName.PICK, ActionName.INSERT)
SUPPORTIVE_ACTIONS: tuple[ActionName, ...] = (ActionName.RELEASE, ActionName.REMOVE, ActionName.ALIGN)


class PlanStep(StrictModel):
    """A node (id, action, target, params). Role arguments beyond the target are params naming part ids
    (see each action's ``roles`` in the action table); other params carry geometry."""

    id: str = Field(min_length=1)
    action: ActionName
    target: str = Field(min_length=1)
    params: dict[str, ParamValue] = Field(default_factory=dict)

    def describe(self) -> str:
        """Compact human-readable form, e.g. ``insert(peg_1, into=hole_1)``."""
        roles = [f"{k}={v}" for k, v in self.params.items() if isinstance(v, str)]
        return f"{self.action.value}({', '.join([self.target, *roles])})"


def _check_dag(node_ids: list[str], edges: list[tuple[str, str]], where: str) -> None:
    """Raise ValueError naming the problem if edges reference unknown nodes or form a cycle (as a node path)."""
    known = set(node_ids)
    if len(known) != len(node_ids):
        raise ValueError(f"{where}: duplicate node ids")
    for src, dst in edges:
        for end in (src, dst):
            if end not in known:
                raise ValueError(f"{where}.edges: unknown node id {end!r}")
    cycle = graphs.find_cycle(graphs.digraph(node_ids, edges))
    if cycle is not None:
        raise ValueError(f"{where}.edges: cycle {graphs.cycle_text(cycle)}")


def topological_steps(steps: list[PlanStep], edges: list[tuple[str, str]]) -> list[PlanStep]:
    """Steps in a topological order of ``edges`` (the given order when there are none); ties keep step order.

    Raises ``ValueError`` when the edges form a cycle (LLM output can; a validated LocalPlan cannot).
    """
    if not edges:
        return list(steps)
    try:
        order = graphs.topological_order(graphs.digraph([s.id for s in steps], edges))
    except graphs.CycleError as err:
        raise ValueError(f"step graph has a cycle: {graphs.cycle_text(err.cycle)}") from err
    by_id = {s.id: s for s in steps}
    return [by_id[n] for n in order]


LLM_FAILED = "the language model failed"
"""Marker in an attempt's FAIL line when the backend gave no answer at all (unreachable, deadline, bad reply)."""


class Attempt(StrictModel):
    """One round of the LLM sanity loop (Algorithm 2)."""

    @property
    def llm_failed(self) -> bool:
        """The backend gave no answer in this round (its FAIL line carries :data:`LLM_FAILED`)."""
        return any(LLM_FAILED in line for line in self.fail)

    index: int = Field(ge=1)
    prompt: str | None = None
    response: str | None = Field(default=None, description="Raw model output.")
    steps: list[PlanStep] = Field(default_factory=list, description="The plan as parsed (empty if unparsable).")
    guide: list[str] = Field(default_factory=list, description="GUIDE: lines from the rule layer.")
    fail: list[str] = Field(default_factory=list, description="FAIL: lines from the dry-run layer.")
    accepted: bool = False
    prompt_tokens: int | None = Field(default=None, ge=0, description="Tokens in the prompt, if the LLM said.")
    completion_tokens: int | None = Field(default=None, ge=0, description="Tokens generated.")
    latency_s: float | None = Field(
        default=None, ge=0, description="Wall time of the LLM call when it was made (kept on a cache replay)."
    )
    cached: bool = Field(default=False, description="The response came from the response cache.")


class PlanSource(str, Enum):
    """Where a local plan came from."""

    LLM = "llm"
    ORACLE = "oracle"
    FALLBACK = "fallback"
    BASELINE = "baseline"


class LocalPlan(Artifact):
    """A local task DAG pi_j = (V_j, E_j) for one pair. Empty ``edges`` means the implicit chain order."""

    pair_id: str
    male: str | None = Field(default=None, description="The pair's male part id (planners name pairs freely).")
    female: str | None = Field(default=None, description="The pair's female part id.")
    nodes: list[PlanStep]
    edges: list[tuple[str, str]] = Field(default_factory=list)
    source: PlanSource = PlanSource.ORACLE
    attempts: list[Attempt] = Field(default_factory=list)
    supportive_added: list[str] = Field(default_factory=list, description="Node ids added by stage S.")

    @model_validator(mode="after")
    def _dag(self) -> LocalPlan:
        _check_dag([n.id for n in self.nodes], list(self.edges), f"local plan {self.pair_id}")
        return self

    def chain_edges(self) -> list[tuple[str, str]]:
        """Explicit edges, or the implicit chain in node order when none are given."""
        if self.edges:
            return list(self.edges)
        return [(a.id, b.id) for a, b in zip(self.nodes, self.nodes[1:], strict=False)]

    def topological_order(self) -> list[PlanStep]:
        """Nodes in a topological order of the edges (the chain when none), keeping node order on ties."""
        return topological_steps(self.nodes, self.edges)


class LocalPlanSet(Artifact):
    """All local plans of one scene: the output of stage D, or of stage S after augmentation."""

    scene_id: str
    stage: str = Field(description="Which stage wrote this set (e.g. 'D', 'S').")
    plans: list[LocalPlan]


class GlobalStep(StrictModel):
    """One step of the global sequence sigma_t, with its global id ``pair::node``."""

    gid: str = Field(pattern=r"^[^:]+::[^:]+$")
    pair_id: str
    step: PlanStep


class GlobalPlan(Artifact):
    """Stage T output: one totally ordered, globally executable (we hope) sequence."""

    scene_id: str
    planner: str = Field(description="Which planner produced it (oracle, c0, htn, ...).")
    steps: list[GlobalStep]

    @model_validator(mode="after")
    def _unique_gids(self) -> GlobalPlan:
        gids = [s.gid for s in self.steps]
        dupes = sorted({g for g in gids if gids.count(g) > 1})
        if dupes:
            raise ValueError(f"duplicate global step ids: {', '.join(dupes)}")
        return self


class EndEffector(StrictModel):
    """Gripper state as the planner believes it."""

    pose: Pose = Field(default_factory=Pose)
    holding: str | None = None


class ComponentState(StrictModel):
    """One component in a world state: geometry plus the discrete group states l*_{i,g}."""

    id: str
    category: str
    shape: str
    size_mm: float | None = None
    pose: Pose
    states: dict[str, str] = Field(default_factory=dict, description="Group name -> argmax label.")
    blocked_by: list[str] = Field(default_factory=list)


class WorldState(Artifact):
    """The structured world state w_{t,j} of one pair, as the planner sees it."""

    pair_id: str
    pair_type: str
    male: ComponentState
    female: ComponentState
    end_effector: EndEffector
    others: list[ComponentState] = Field(default_factory=list, description="Blockers and the held part.")
    goal: str


class UnmetPrecondition(StrictModel):
    """A precondition that did not hold when a step was applied in the dry run."""

    step_index: int
    gid: str | None = None
    step: str = Field(description="The step, described, e.g. pick(peg_1).")
    missing: list[str] = Field(description="Tokens required but false, e.g. ['clear(peg_1)'].")


class GoalStatus(StrictModel):
    """Whether one goal pair ended assembled."""

    pair_id: str
    token: str
    met: bool


class CheckReport(Artifact):
    """Dry-run verdict of a step sequence on the true scene state."""

    scene_id: str
    step_count: int
    unmet: list[UnmetPrecondition]
    goals: list[GoalStatus]
    errors: list[str] = Field(default_factory=list, description="Structural errors (unknown parts, roles).")
    executable: bool = Field(description="Zero unmet preconditions, no errors, and every goal met.")
    final_state: list[str] = Field(default_factory=list, description="True tokens after the last step.")

    @property
    def unmet_count(self) -> int:
        """Total number of unmet precondition tokens over all steps."""
        return sum(len(u.missing) for u in self.unmet)
