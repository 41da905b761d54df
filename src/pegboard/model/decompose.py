"""Stage D's detailed output: per pair, the selected pair, its world state w_{t,j}, the validated local plan
and what the language model cost. (:class:`~pegboard.model.LocalPlan` alone is what later stages consume.)"""

from __future__ import annotations

from pydantic import Field

from pegboard.model.common import Artifact, StrictModel
from pegboard.model.plan import LocalPlan, WorldState
from pegboard.model.scene import Pair, TaskMode


class LLMCall(StrictModel):
    """Cost of one language-model call in the sanity loop."""

    attempt: int = Field(ge=1)
    backend: str
    model: str
    prompt_tokens: int = Field(ge=0)
    completion_tokens: int = Field(ge=0)
    latency_s: float = Field(ge=0.0, description="Seconds of the original call (also when replayed from cache).")
    cached: bool = False
    error: str | None = Field(default=None, description="Backend error, when the call produced no text.")


class PairDecomposition(StrictModel):
    """Everything stage D produced for one selected pair."""

    pair: Pair
    world_state: WorldState
    plan: LocalPlan
    calls: list[LLMCall] = Field(default_factory=list)
    deferred: list[str] = Field(
        default_factory=list,
        description="Preconditions of the accepted plan left to supportive actions (stage S), e.g. clear(peg_1).",
    )

    @property
    def first_try(self) -> bool:
        """Accepted on the first attempt."""
        return bool(self.plan.attempts) and self.plan.attempts[0].accepted


class DecomposeResult(Artifact):
    """Stage D output for one scene: the selected pairs, in planning order."""

    scene_id: str
    instruction: str
    mode: TaskMode
    llm: str = Field(description="backend/model that planned, e.g. embedded/gemma-3-270m-q4_k_m.")
    pairs: list[PairDecomposition]
    added_pairs: list[str] = Field(
        default_factory=list,
        description="Ids of the pairs among `pairs` that the instruction did not ask for but that a requested pair "
        "needs first (a prerequisite, e.g. mounting the loose hub gear a gear-on-gear pair goes onto).",
    )
    planning_s_excluding_llm: float | None = Field(
        default=None, ge=0.0, description="Wall-clock seconds of stage D minus the time spent in LLM calls."
    )

    @property
    def plans(self) -> list[LocalPlan]:
        """The local plans, in pair order."""
        return [p.plan for p in self.pairs]
