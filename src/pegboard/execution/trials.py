"""A trial suite mirroring the paper's real-robot evaluation (section VI-C) and its report.

30 independent and 30 dependent scenes, each group in three subgroups of 10, generated with the scene
generator from fixed seeds: independent scenes with 1, 2 and 3 pairs; dependent scenes whose interference is
cross-stacking, a gear chain or cross-holding. Each scene is executed from a plan (the oracle's by default) and
the report gives success per group and subgroup, failures attributed to the failing skill and its cause,
simulated and wall time per trial, peak contact forces and per-skill success/duration.
"""

from __future__ import annotations

import logging
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pydantic import Field

from pegboard.execution.executor import ExecuteOptions, execute_plan
from pegboard.io import InputError
from pegboard.model import Dependency, GlobalPlan, Scene, TaskMode, Variant
from pegboard.model.common import StrictModel
from pegboard.model.trace import ExecutionTrace
from pegboard.scenes.generator import GenerationError, SceneSpec, generate_scene
from pegboard.world.oracle import global_plan

logger = logging.getLogger(__name__)

TRIALS_PER_SUBGROUP = 10
TRIAL_SEED_BASE = 40_000
MAX_SEED_TRIES = 200
INDEPENDENT_SUBGROUPS: dict[str, int] = {"1-pair": 1, "2-pair": 2, "3-pair": 3}
DEPENDENT_SUBGROUPS: dict[str, Variant] = {
    "cross-stacking": Variant.CROSS_STACKING,
    "gear-chain": Variant.GEAR_CHAIN,
    "cross-holding": Variant.CROSS_HOLDING,
}


@dataclass(frozen=True)
class Trial:
    """One scene of the suite with its group and subgroup."""

    group: Dependency
    subgroup: str
    scene: Scene


def trial_suite(per_subgroup: int = TRIALS_PER_SUBGROUP) -> list[Trial]:
    """The 2 x 3 x ``per_subgroup`` trial scenes (deterministic)."""
    trials: list[Trial] = []
    seed = TRIAL_SEED_BASE
    for name, n in INDEPENDENT_SUBGROUPS.items():
        for k in range(per_subgroup):
            spec = SceneSpec(scene_id=f"trial_i_{name}_{k:02d}", n_pairs=n, mode=TaskMode.MACRO)
            trials.append(Trial(Dependency.INDEPENDENT, name, generate_scene(spec, seed)))
            seed += 1
    for name, variant in DEPENDENT_SUBGROUPS.items():
        found = 0
        tries = 0
        while found < per_subgroup:
            tries += 1
            if tries > MAX_SEED_TRIES * per_subgroup:
                raise GenerationError(f"could not generate {per_subgroup} dependent scenes with {variant.value}")
            spec = SceneSpec(scene_id=f"trial_d_{name}_{found:02d}", n_pairs=2, dependency=Dependency.DEPENDENT)
            seed += 1
            try:
                scene = generate_scene(spec, seed)
            except GenerationError:
                continue
            if variant in scene.variants:
                trials.append(Trial(Dependency.DEPENDENT, name, scene))
                found += 1
    return trials


class TrialResult(StrictModel):
    """One trial's summary row."""

    scene_id: str
    group: str
    subgroup: str
    success: bool
    failed_skill: str | None = None
    cause: str | None = None
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    peak_force_n: float = 0.0
    recoveries: int = 0


class SkillStats(StrictModel):
    """Success and mean duration of one skill over the suite."""

    runs: int
    successes: int
    mean_duration_s: float


class TrialReport(StrictModel):
    """The suite's results."""

    results: list[TrialResult]
    success_by_group: dict[str, float]
    success_by_subgroup: dict[str, float]
    failures_by_skill_and_cause: dict[str, int] = Field(default_factory=dict)
    skills: dict[str, SkillStats] = Field(default_factory=dict)
    mean_real_time_factor: float = 0.0


def _cause_class(cause: str | None) -> str:
    if not cause:
        return "unknown"
    for key in ("F/T limit", "spiral search", "not seated", "no object detected", "drop guard", "not visible",
                "precondition unmet", "instability", "timed out", "interrupted", "slipped", "no free spot"):
        if key in cause:
            return key
    return cause.split(":")[0]


def run_trials(trials: Iterable[Trial], planner: Callable[[Scene], GlobalPlan] = global_plan,
               options: ExecuteOptions | None = None) -> tuple[TrialReport, list[ExecutionTrace]]:
    """Execute every trial; a trial whose inputs are bad is recorded as a failure, not raised."""
    options = options or ExecuteOptions()
    rows: list[TrialResult] = []
    traces: list[ExecutionTrace] = []
    skill_runs: dict[str, list[tuple[bool, float]]] = defaultdict(list)
    for trial in trials:
        try:
            trace = execute_plan(trial.scene, planner(trial.scene), options)
        except InputError as err:
            rows.append(TrialResult(scene_id=trial.scene.id, group=trial.group.value, subgroup=trial.subgroup,
                                    success=False, failed_skill="input", cause=str(err)))
            continue
        traces.append(trace)
        failed = next((s for s in trace.steps if s.gid == trace.failed_step), None)
        rows.append(TrialResult(
            scene_id=trial.scene.id, group=trial.group.value, subgroup=trial.subgroup, success=trace.success,
            failed_skill=failed.action if failed else (None if trace.success else "verdict"),
            cause=trace.cause, sim_time_s=trace.sim_time_s, wall_time_s=trace.wall_time_s,
            peak_force_n=trace.peak_force_n, recoveries=trace.recoveries,
        ))
        for s in trace.steps:
            if s.status.value != "not_run":
                skill_runs[s.action].append((s.status.value == "success", s.sim_duration_s))
        logger.info("trial %s: %s (%s)", trial.scene.id, "success" if trace.success else "failure", trace.cause)
    return summarize(rows, skill_runs, traces), traces


def summarize(rows: list[TrialResult], skill_runs: dict[str, list[tuple[bool, float]]],
              traces: list[ExecutionTrace]) -> TrialReport:
    """Aggregate trial rows into the report."""

    def rate(sel: list[TrialResult]) -> float:
        return round(sum(r.success for r in sel) / len(sel), 3) if sel else 0.0

    groups = sorted({r.group for r in rows})
    subgroups = sorted({f"{r.group}/{r.subgroup}" for r in rows})
    causes = Counter(f"{r.failed_skill}: {_cause_class(r.cause)}" for r in rows if not r.success)
    skills = {
        name: SkillStats(runs=len(v), successes=sum(ok for ok, _ in v),
                         mean_duration_s=round(sum(d for _, d in v) / len(v), 2))
        for name, v in sorted(skill_runs.items())
    }
    rtf = [t.real_time_factor for t in traces if t.real_time_factor > 0]
    return TrialReport(
        results=rows,
        success_by_group={g: rate([r for r in rows if r.group == g]) for g in groups},
        success_by_subgroup={s: rate([r for r in rows if f"{r.group}/{r.subgroup}" == s]) for s in subgroups},
        failures_by_skill_and_cause=dict(causes.most_common()),
        skills=skills,
        mean_real_time_factor=round(sum(rtf) / len(rtf), 2) if rtf else 0.0,
    )
