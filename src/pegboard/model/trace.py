"""Stage X output: what happened when a global plan was executed in the simulated cell."""

from __future__ import annotations

from enum import Enum

from pydantic import Field

from pegboard.model.common import Artifact, StrictModel


class StepStatus(str, Enum):
    """Outcome of one plan step."""

    SUCCESS = "success"
    FAILURE = "failure"
    NOT_RUN = "not_run"
    """The trial ended before the step was reached."""


class StepOutcome(StrictModel):
    """One plan step as executed: its skill's result, timing and local self-check numbers."""

    gid: str
    action: str
    description: str
    status: StepStatus
    cause: str | None = Field(default=None, description="Why the step's last attempt failed.")
    cause_code: str | None = Field(default=None, description="The failing skill's failure-cause enum value.")
    attempt_causes: list[str] = Field(default_factory=list, description="Cause of every failed attempt, in order "
                                      "(the first is what went wrong; later ones are what re-entry met).")
    attempts: int = Field(default=0, ge=0, description="Attempts including re-entries after recovery.")
    sim_start_s: float | None = None
    sim_duration_s: float = 0.0
    detail: dict[str, float] = Field(default_factory=dict)


class PairVerdict(StrictModel):
    """Whether a goal pair ended assembled in the simulator's true state."""

    pair_id: str
    male: str
    female: str
    assembled: bool
    seated_fraction: float = Field(ge=0.0, le=1.0)
    seated_in: str | None = Field(default=None, description="The female that meets the goal: the goal female or "
                                  "an identical one (same catalogue id).")
    met_by_male: str | None = Field(default=None, description="The male that meets the goal: the goal male or an "
                                    "identical one.")


class TickRecord(StrictModel):
    """One behaviour-tree tick: simulated time, the root's status and the running leaves."""

    t_s: float
    status: str
    running: list[str] = Field(default_factory=list)


class FTRecord(StrictModel):
    """One 100 Hz F/T sample: force (N) and torque (N m) on the tool, table frame, tared."""

    t_s: float
    force: tuple[float, float, float]
    torque: tuple[float, float, float]


class ExecutionTrace(Artifact):
    """A trial: the verdict, per-step outcomes and, when recorded, the tick-by-tick trace and F/T stream."""

    scene_id: str
    planner: str
    success: bool = Field(description="The tree succeeded and every goal pair is assembled (true state).")
    cause: str | None = Field(default=None, description="The failure cause, attributed to a step where possible.")
    failed_step: str | None = None
    steps: list[StepOutcome]
    pairs: list[PairVerdict]
    recoveries: int = 0
    repairs: int = Field(default=0, ge=0, description="Steps the explicit repair node inserted (0 unless enabled).")
    observation_backend: str = Field(default="", description="Perception backend of the Observation executed on.")
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    peak_force_n: float
    final_state: list[str] = Field(default_factory=list, description="Believed symbolic state at the end.")
    tree: str = Field(default="", description="The compiled tree, as text.")
    ticks: list[TickRecord] = Field(default_factory=list)
    ft: list[FTRecord] = Field(default_factory=list)
