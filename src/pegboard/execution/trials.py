"""The execution trial suite mirroring the paper's real-robot evaluation (section VI-C) and its report.

The scenes are the committed ``trials60`` suite (:mod:`pegboard.scenes.suites`): 30 independent and 30
dependent scenes, each group in the paper's three subgroups of 10 (``llm``: LLM-pruning dominant, ``supp``:
supportive-action dominant, ``mixed``: mixed edge cases). Each scene is executed from a plan (the oracle's by
default) and the report gives success per group and subgroup, failures attributed to the failing skill and
its cause, simulated and wall time per trial, peak contact forces and per-skill success/duration.

Every trial runs under the sensing boundary: the executor gets an Observation (by default the oracle
perception backend's, :func:`pegboard.perception.oracle_observation`) and the plan, never the scene. With
oracle perception and oracle plans the suite measures the *execution upper bound*
(:data:`UPPER_BOUND_LABEL`), not the system.

A run can write one file per finished trial into a run directory; rerunning with the same directory skips
the trials already there, so an interrupted suite resumes without losing finished trials, and several
processes can share the suite by shards (``shard=(i, n)`` runs every n-th trial starting at i).
"""

from __future__ import annotations

import logging
import re
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from pydantic import Field, ValidationError

from pegboard.execution.executor import ExecuteOptions, execute_plan
from pegboard.io import InputError, atomic_write_text
from pegboard.model import Dependency, GlobalPlan, Observation, Scene
from pegboard.model.common import StrictModel
from pegboard.model.trace import ExecutionTrace
from pegboard.perception import oracle_observation
from pegboard.scenes import load_suite
from pegboard.world.oracle import global_plan

logger = logging.getLogger(__name__)

TRIAL_SUITE = "trials60"
UPPER_BOUND_LABEL = "execution upper bound (oracle perception + oracle plans)"
"""Label of the row the default trial run produces."""
Perceive = Callable[[Scene], Observation]
"""Scene -> the Observation the robot is given (and the plan is made from)."""
Planner = Callable[[Scene, Observation], GlobalPlan]
"""(scene, observation) -> the plan; plans name Observation instance ids."""


def oracle_planner(scene: Scene, observation: Observation) -> GlobalPlan:
    """The oracle minimal plan of the scene (valid as an Observation plan only when ids equal scene ids,
    as with the oracle perception backend)."""
    if any(i.id not in {p.id for p in scene.parts} for i in observation.instances):
        raise InputError(f"the oracle planner plans on scene ids; the observation of {scene.id} "
                         f"({observation.backend}) uses other instance ids")
    return global_plan(scene)
TRIAL_ID = re.compile(r"^(trial|hold)_[id]_(?P<subgroup>[a-z]+)\d+$")
"""Scene ids of the execution suites: ``trial_<i|d>_<subgroup><nn>`` (trials60) and ``hold_...`` (holdout30)."""


@dataclass(frozen=True)
class Trial:
    """One scene of the suite with its group and subgroup."""

    group: Dependency
    subgroup: str
    scene: Scene


def trial_suite(per_subgroup: int | None = None, suite: str = TRIAL_SUITE) -> list[Trial]:
    """The trial scenes of ``suite`` in suite order, keeping the first ``per_subgroup`` of each subgroup."""
    trials: list[Trial] = []
    taken: Counter[tuple[Dependency, str]] = Counter()
    for scene in load_suite(suite).scenes:
        match = TRIAL_ID.match(scene.id)
        if match is None:
            raise ValueError(f"suite {suite}: scene id {scene.id!r} is not of the form trial|hold_<i|d>_<subgroup><nn>")
        key = (scene.dependency, match["subgroup"])
        if per_subgroup is not None and taken[key] >= per_subgroup:
            continue
        taken[key] += 1
        trials.append(Trial(scene.dependency, match["subgroup"], scene))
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
    repairs: int = 0
    cause_code: str | None = None
    """The failing skill's failure-cause enum value (or the tree's, e.g. precondition_unmet)."""
    first_cause: str | None = None
    """The failing step's first failed attempt ("code: message"): what went wrong before re-entries."""


class SkillStats(StrictModel):
    """Success and mean duration of one skill over the suite."""

    runs: int
    successes: int
    mean_duration_s: float


class TrialReport(StrictModel):
    """The suite's results."""

    label: str = UPPER_BOUND_LABEL
    perception: str = "oracle"
    planner: str = "oracle"
    repair: bool = False
    successes: int = 0
    trials: int = 0
    failures_by_cause_code: dict[str, int] = Field(default_factory=dict)
    failures_by_first_cause: dict[str, int] = Field(default_factory=dict)
    """Failing skill and the cause code of its first failed attempt (before re-entries)."""
    repairs: int = 0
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


class SkillRun(StrictModel):
    """One executed plan step: its action, whether it succeeded, its simulated duration."""

    action: str
    success: bool
    duration_s: float


class TrialRecord(StrictModel):
    """What a run directory keeps of one finished trial (enough to rebuild the report)."""

    result: TrialResult
    skill_runs: list[SkillRun] = Field(default_factory=list)
    real_time_factor: float = 0.0


def run_trial(trial: Trial, planner: Planner = oracle_planner, options: ExecuteOptions | None = None,
              perceive: Perceive = oracle_observation) -> tuple[TrialRecord, ExecutionTrace | None]:
    """Execute one trial; bad inputs are recorded as a failure of the ``input`` step, not raised."""
    try:
        observation = perceive(trial.scene)
        trace = execute_plan(trial.scene, observation, planner(trial.scene, observation),
                             options or ExecuteOptions())
    except InputError as err:
        row = TrialResult(scene_id=trial.scene.id, group=trial.group.value, subgroup=trial.subgroup,
                          success=False, failed_skill="input", cause=str(err))
        return TrialRecord(result=row), None
    failed = next((s for s in trace.steps if s.gid == trace.failed_step), None)
    row = TrialResult(
        scene_id=trial.scene.id, group=trial.group.value, subgroup=trial.subgroup, success=trace.success,
        failed_skill=failed.action if failed else (None if trace.success else "verdict"),
        cause=trace.cause, sim_time_s=trace.sim_time_s, wall_time_s=trace.wall_time_s,
        peak_force_n=trace.peak_force_n, recoveries=trace.recoveries, repairs=trace.repairs,
        cause_code=failed.cause_code if failed else None,
        first_cause=failed.attempt_causes[0] if failed and failed.attempt_causes else None,
    )
    runs = [SkillRun(action=s.action, success=s.status.value == "success", duration_s=s.sim_duration_s)
            for s in trace.steps if s.status.value != "not_run"]
    return TrialRecord(result=row, skill_runs=runs, real_time_factor=trace.real_time_factor), trace


def _read_record(run_dir: Path | None, trial: Trial) -> TrialRecord | None:
    """The finished record of ``trial`` in ``run_dir``, or None (no run dir, not run yet, or unreadable)."""
    if run_dir is None:
        return None
    path = run_dir / f"{trial.scene.id}.json"
    if not path.exists():
        return None
    try:
        return TrialRecord.model_validate_json(path.read_text(encoding="utf-8"))
    except (OSError, ValidationError):
        logger.warning("ignoring unreadable trial record %s; the trial will be rerun", path)
        return None


def run_trials(trials: Iterable[Trial], planner: Planner = oracle_planner,
               options: ExecuteOptions | None = None, *, run_dir: Path | None = None,
               shard: tuple[int, int] = (0, 1), perceive: Perceive = oracle_observation,
               on_trial: Callable[[TrialRecord], None] | None = None) -> tuple[TrialReport, list[ExecutionTrace]]:
    """Execute every trial (of this shard) and report on them; with ``run_dir``, resume and keep each record.

    The report covers every trial of ``trials`` that has a record: those run now and, with ``run_dir``,
    those another shard or an earlier run left there. Traces are returned only for trials run now.
    """
    index, count = shard
    if not 0 <= index < count:
        raise ValueError(f"shard {index}/{count}: the index must be in [0, {count})")
    trials = list(trials)
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
    ran: dict[str, TrialRecord] = {}
    traces: list[ExecutionTrace] = []
    for k, trial in enumerate(trials):
        if k % count != index or _read_record(run_dir, trial) is not None:
            continue
        record, trace = run_trial(trial, planner, options, perceive)
        if trace is not None:
            traces.append(trace)
        if run_dir is not None:
            atomic_write_text(run_dir / f"{trial.scene.id}.json", record.model_dump_json(indent=1) + "\n")
        ran[trial.scene.id] = record
        if on_trial is not None:
            on_trial(record)
        logger.info("trial %s: %s (%s)", trial.scene.id, "success" if record.result.success else "failure",
                    record.result.cause)
    # Records are read at the end, so the report includes what other shards finished meanwhile.
    found = [ran.get(t.scene.id) or _read_record(run_dir, t) for t in trials]
    return report_from_records(r for r in found if r is not None), traces


def report_from_records(records: Iterable[TrialRecord]) -> TrialReport:
    """The report over finished trial records."""
    records = list(records)
    skill_runs: dict[str, list[tuple[bool, float]]] = defaultdict(list)
    for rec in records:
        for run in rec.skill_runs:
            skill_runs[run.action].append((run.success, run.duration_s))
    rtf = [r.real_time_factor for r in records if r.real_time_factor > 0]
    return summarize([r.result for r in records], skill_runs, rtf)


def summarize(rows: list[TrialResult], skill_runs: dict[str, list[tuple[bool, float]]],
              real_time_factors: list[float]) -> TrialReport:
    """Aggregate trial rows into the report."""

    def rate(sel: list[TrialResult]) -> float:
        return round(sum(r.success for r in sel) / len(sel), 3) if sel else 0.0

    groups = sorted({r.group for r in rows})
    subgroups = sorted({f"{r.group}/{r.subgroup}" for r in rows})
    causes = Counter(f"{r.failed_skill}: {_cause_class(r.cause)}" for r in rows if not r.success)
    codes = Counter(f"{r.failed_skill}: {r.cause_code or _cause_class(r.cause)}" for r in rows if not r.success)
    first = Counter(f"{r.failed_skill}: {(r.first_cause or r.cause_code or _cause_class(r.cause)).split(':')[0]}"
                    for r in rows if not r.success)
    skills = {
        name: SkillStats(runs=len(v), successes=sum(ok for ok, _ in v),
                         mean_duration_s=round(sum(d for _, d in v) / len(v), 2))
        for name, v in sorted(skill_runs.items())
    }
    rtf = real_time_factors
    return TrialReport(
        successes=sum(r.success for r in rows),
        trials=len(rows),
        failures_by_cause_code=dict(codes.most_common()),
        failures_by_first_cause=dict(first.most_common()),
        repairs=sum(r.repairs for r in rows),
        results=rows,
        success_by_group={g: rate([r for r in rows if r.group == g]) for g in groups},
        success_by_subgroup={s: rate([r for r in rows if f"{r.group}/{r.subgroup}" == s]) for s in subgroups},
        failures_by_skill_and_cause=dict(causes.most_common()),
        skills=skills,
        mean_real_time_factor=round(sum(rtf) / len(rtf), 2) if rtf else 0.0,
    )
