"""``pegboard bench``: one configuration (C0, a baseline or an ablation) over a suite, scored like C0.

Each configuration gets the same stage-P Observation as C0: stage P runs through the shared stage cache, so a
baseline or ablation reuses C0's cached Observations (and, for pipeline ablations, every upstream stage its
configuration shares with C0), the paper's zero-contamination protocol. Pipeline configurations run
P -> D -> S -> T; baselines replace D, S and T by one planner that maps the Observation and the instruction to a
global plan. Every plan is translated to scene part ids by the evaluation's association and dry-run on the true
scene; Table II comes from :func:`pegboard.evaluation.metrics.table2`, and Table III (pipeline configurations
only: it is measured on stage D's local plans) from :func:`~pegboard.evaluation.metrics.table3`.

Runs are resumable: each finished scene is written to ``work_dir/<config>/<suite>/<scene>.json`` and skipped
on the next run. The results go to ``out_dir/<config>/<suite>.json`` and a markdown table beside the paper's row.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.choices import DEFAULT_PERCEPTION, PERCEPTION_CHOICES
from pegboard.evaluation.executors import LocalExecutor, SceneExecutor, SceneJob
from pegboard.evaluation.metrics import SceneMetrics, as_rows, pair_metrics, scene_metrics, table2, table3
from pegboard.evaluation.pipeline import Pipeline, PipelineConfig, PipelineError, StageChoice
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.io import atomic_write_text
from pegboard.model import CheckReport, GlobalPlan, Observation, Scene
from pegboard.world import check_global_plan

PAPER_TABLE2: dict[str, tuple[float, float, float, float, float]] = {
    # success (global), avg unmet, avg out steps, success (independent), success (dependent)
    "C0": (97.00, 0.03, 20.59, 97.40, 95.65),
    "C1": (73.00, 1.33, 21.12, 74.03, 69.57),
    "C2": (65.00, 0.99, 20.89, 84.42, 0.00),
    "C3": (54.00, 1.69, 24.95, 68.83, 4.35),
    "C4": (65.00, 2.13, 20.89, 84.42, 0.00),
}
"""The paper's Table II rows."""
PAPER_TABLE3: dict[str, dict[str, float]] = {
    # The paper's A2 table (A0 beside A2): first-try %, recovery %, extra attempts; its other rows (under-prune
    # rate, prune gap, redundant rate) are defined differently from our pruning metrics and are not compared.
    "C0": {"first_try_success_rate": 91.18, "recovery_rate": 100.00, "avg_extra_attempts": 0.18},
    "A2": {"first_try_success_rate": 37.26, "recovery_rate": 99.37, "avg_extra_attempts": 1.16},
}
"""The paper's Table III-style numbers for the configurations that have them."""
TABLE3_KEYS = ("pairs_succeeded", "pairs_executable_after_s", "first_try_success_rate", "recovery_rate",
               "avg_extra_attempts", "optimal_prune_rate", "avg_over_pruned_steps", "avg_under_pruned_steps")
TABLE2_KEYS = ("success_rate_global", "avg_unmet", "avg_out_steps", "success_rate_independent",
               "success_rate_dependent")


class BenchError(ValueError):
    """A configuration that does not exist or cannot run here, or a missing cache in replay mode."""


@dataclass(frozen=True)
class BenchConfig:
    """One row of the evaluation: a pipeline configuration or a baseline planner."""

    name: str
    description: str
    pipeline: Callable[[], PipelineConfig] | None = None
    baseline: Callable[[Observation, str], tuple[GlobalPlan | None, dict[str, Any]]] | None = None
    """Observation, instruction -> (plan or None, what the planner reports about its run)."""
    pending: str | None = None
    """Why the configuration cannot run yet (it is listed, and refuses to run)."""
    paper: str | None = None
    """The paper's Table II row this configuration corresponds to."""
    perception: str | None = None
    """The stage-P choice the configuration is defined by (A1: the pretrained CLIP stage; A3.1: learned
    perception, the only one with image embeddings); None: the run's ``--perception``."""


def _topo_ablation(**options: bool) -> Callable[[], PipelineConfig]:
    def config() -> PipelineConfig:
        c0 = c0_config()
        return PipelineConfig(perception=c0.perception, decompose=c0.decompose, augment=c0.augment,
                              topo=StageChoice("topo", dict(options)))
    return config


def _with_perception(name: str) -> Callable[[], PipelineConfig]:
    def config() -> PipelineConfig:
        return c0_config(perception=name)
    return config


def _with_decompose(choice: StageChoice) -> Callable[[], PipelineConfig]:
    def config() -> PipelineConfig:
        c0 = c0_config()
        return PipelineConfig(perception=c0.perception, decompose=choice, augment=c0.augment, topo=c0.topo)
    return config


def _with_augment(choice: StageChoice) -> Callable[[], PipelineConfig]:
    def config() -> PipelineConfig:
        c0 = c0_config()
        return PipelineConfig(perception=c0.perception, decompose=c0.decompose, augment=choice, topo=c0.topo)
    return config


def _all_actions() -> PipelineConfig:
    """A2: stage D's model writes whole local plans with all six actions; stage S (JS-Trans) is bypassed.

    No wall-clock budget per pair: its long degenerate answers made recording rounds on a loaded machine run
    into the budget, and a replay (instant) then asked for rounds the recording never made."""
    c0 = c0_config()
    options = {**c0.decompose.options, "actions": "all", "pair_deadline_s": None}
    return PipelineConfig(perception=c0.perception, decompose=StageChoice(c0.decompose.backend, options),
                          augment=StageChoice("identity"), topo=c0.topo)


def _learned_embedding() -> PipelineConfig:
    c0 = c0_config(perception="learned")
    return PipelineConfig(perception=c0.perception, decompose=c0.decompose,
                          augment=StageChoice("jstrans", {"checkpoint": "embedding"}), topo=c0.topo)


def _htn(observation: Observation, instruction: str) -> tuple[GlobalPlan | None, dict[str, Any]]:
    from pegboard.baselines.htn import plan_htn

    result = plan_htn(observation, instruction)
    return result.plan, {"planner_s": round(result.seconds, 4), "nodes": result.nodes, "failure": result.failure}


def _llm_bt(observation: Observation, instruction: str) -> tuple[GlobalPlan | None, dict[str, Any]]:
    from pegboard.baselines.llm_bt import plan_llm_bt

    return plan_llm_bt(observation, instruction)


def _grhp(mask: str) -> Callable[[Observation, str], tuple[GlobalPlan | None, dict[str, Any]]]:
    def plan(observation: Observation, instruction: str) -> tuple[GlobalPlan | None, dict[str, Any]]:
        from pegboard.baselines.grhp import Mask, grhp_planner

        return grhp_planner(Mask(mask))(observation, instruction)
    return plan


def _pddl(engine: str, variant: str) -> Callable[[Observation, str], tuple[GlobalPlan | None, dict[str, Any]]]:
    def plan(observation: Observation, instruction: str) -> tuple[GlobalPlan | None, dict[str, Any]]:
        from pegboard.baselines.pddl import plan_pddl

        result = plan_pddl(observation, instruction, engine=engine, variant=variant)
        # Every plan is validated by unified-planning's validator; the dry run on the truth scores it.
        return result.plan, {"planner_s": round(result.total_s, 4), "search_s": result.search_s,
                             "status": result.status, "up_valid": result.valid}
    return plan


CONFIGS: dict[str, BenchConfig] = {c.name: c for c in (
    BenchConfig("C0", "the paper's configuration: P -> LLM local graphs -> JS-Trans -> TOPO", pipeline=c0_config,
                paper="C0"),
    BenchConfig("C1", "HTN (GTPyhop, SHOP-style, expert methods, DFS with backtracking)", baseline=_htn,
                paper="C1"),
    BenchConfig("C2", "PDDL from the action table, Fast Downward astar(lmcut()) via unified-planning",
                baseline=_pddl("astar-lmcut", "complete"), paper="C2"),
    BenchConfig("C2-lama", "the same PDDL model, Fast Downward lama-first", baseline=_pddl("lama-first", "complete")),
    BenchConfig("C2-paper", "paper-style PDDL without the fluents of cross-pair stacking, astar(lmcut())",
                baseline=_pddl("astar-lmcut", "paper"), paper="C2"),
    BenchConfig("C3", "LLM-as-BT (kios-style: the LLM writes the whole plan, dry-run FAIL feedback, 5 rounds)",
                baseline=_llm_bt, paper="C3"),
    BenchConfig("C4", "GRHP-style GNN over the fused scene and task graph, greedy decoding masked by the action "
                "table's preconditions", baseline=_grhp("preconditions"), paper="C4"),
    BenchConfig("C4-unmasked", "the same GNN decoding without the precondition mask", baseline=_grhp("none")),
    BenchConfig("D-fallback", "C0 with stage D's language model replaced by the fallback template",
                pipeline=_with_decompose(StageChoice("fallback-only", {"fallback": "canonical"}))),
    BenchConfig("D-oracle", "C0 with the oracle's basic local plans as stage D (upper bound, reads the truth)",
                pipeline=_with_decompose(StageChoice("oracle"))),
    BenchConfig("A1", "C0 with the generic (pretrained) CLIP stage in learned perception",
                pipeline=_with_perception("learned-pretrained"), perception="learned-pretrained"),
    BenchConfig("A2", "the LLM writes whole local plans with all six actions; JS-Trans bypassed",
                pipeline=_all_actions),
    BenchConfig("A3.1", "C0 on learned perception with JS-Trans on image-embedding differences (its checkpoint "
                "is trained on learned perception)", pipeline=_learned_embedding, perception="learned"),
    BenchConfig("A3.2", "JS-Trans on raw logit differences (its own checkpoint, same training recipe)",
                pipeline=_with_augment(StageChoice("jstrans", {"checkpoint": "logits"}))),
    BenchConfig("A4-cross", "TOPO without cross-pair edges", pipeline=_topo_ablation(cross=False)),
    BenchConfig("A4-prune", "TOPO without pruning", pipeline=_topo_ablation(prune=False)),
    BenchConfig("A4-stage", "TOPO without staged sorting", pipeline=_topo_ablation(staged=False)),
    BenchConfig("A4-poor", "T0 on poor inputs: C0 with stage S bypassed (the paper's S3 pass-through plans)",
                pipeline=_with_augment(StageChoice("identity"))),
)}


@dataclass
class SceneOutcome:
    """What one scene gave one configuration (the per-scene file of a run)."""

    scene_id: str
    metrics: dict[str, Any]
    pairs: list[dict[str, Any]] = field(default_factory=list)
    failure: str | None = None
    seconds: float = 0.0
    skipped: str | None = None
    planner: dict[str, Any] = field(default_factory=dict)
    """What a baseline planner reported (its own time, status, validator verdict)."""


def _failure_text(report: CheckReport, metrics: SceneMetrics) -> str | None:
    if metrics.success:
        return None
    first = report.unmet[0] if report.unmet else None
    if first is not None:
        return f"{first.step} missing {', '.join(first.missing)}"
    if report.errors:
        return report.errors[0]
    return f"{metrics.over_selected} pair(s) over-selected" if metrics.over_selected else "goals not met"


def _failed(scene: Scene, reason: str) -> SceneOutcome:
    m = SceneMetrics(scene_id=scene.id, dependency=scene.dependency.value, success=False, unmet=0, out_steps=0,
                     executable=False, over_selected=0, prerequisites_added=0)
    return SceneOutcome(scene.id, as_rows([m])[0], failure=reason)


def pipeline_config(config: BenchConfig, perception: str = DEFAULT_PERCEPTION) -> PipelineConfig:
    """The pipeline a configuration runs with a run's stage-P choice (a baseline: C0's, for its Observation)."""
    if config.perception is not None and perception not in (DEFAULT_PERCEPTION, config.perception):
        raise BenchError(f"configuration {config.name} is defined with perception {config.perception}, "
                         f"not {perception}")
    if config.pipeline is None:
        return c0_config(perception=perception)
    pipeline = config.pipeline()
    if config.perception is None and perception != DEFAULT_PERCEPTION:
        pipeline = PipelineConfig(perception=c0_config(perception=perception).perception,
                                  decompose=pipeline.decompose, augment=pipeline.augment, topo=pipeline.topo)
    return pipeline


def run_scene(config: BenchConfig, scene: Scene, cache: StageCache,
              perception: str = DEFAULT_PERCEPTION) -> SceneOutcome:
    """Run and score one scene (see the module docstring) with the run's stage-P choice."""
    from pegboard.llm import CacheMissError

    started = time.perf_counter()
    try:
        if config.pending is not None:
            raise BenchError(f"configuration {config.name} is pending: {config.pending}")
        pipeline = Pipeline(pipeline_config(config, perception), default_registry(), cache)
        if config.pipeline is not None:
            outcome = _pipeline_scene(pipeline, scene)
        elif config.baseline is not None:
            outcome = _baseline_scene(config.baseline, pipeline, scene)
        else:
            raise BenchError(f"configuration {config.name} is pending: {config.pending}")
    except CacheMissError as err:
        return SceneOutcome(scene.id, {}, skipped=f"LLM cache miss: {err}")
    outcome.seconds = round(time.perf_counter() - started, 3)
    return outcome


def _pipeline_scene(pipeline: Pipeline, scene: Scene) -> SceneOutcome:
    try:
        result = pipeline.run(scene)
    except PipelineError as err:
        return _failed(scene, str(err))
    plan = result.global_plan or GlobalPlan(scene_id=scene.id, planner="failed", steps=[])
    report = result.report or CheckReport(scene_id=scene.id, step_count=0, unmet=[], goals=[],
                                          errors=[result.error or "no plan"], executable=False)
    ids = associate(result.observation, scene)
    metrics = scene_metrics(scene, plan, report, ids, selected=result.local_plans.plans)
    finals = {p.pair_id: p for p in result.augmented.plans}
    pairs = []
    for lp in result.local_plans.plans:
        try:
            pairs.append(pair_metrics(scene, lp, ids, final=finals.get(lp.pair_id)))
        except KeyError:
            pass  # a spuriously selected pair: counted by the selection metrics
    return SceneOutcome(scene.id, as_rows([metrics])[0], as_rows(pairs), _failure_text(report, metrics))


def _baseline_scene(planner: Callable[[Observation, str], tuple[GlobalPlan | None, dict[str, Any]]],
                    pipeline: Pipeline, scene: Scene) -> SceneOutcome:
    from pegboard.llm import CacheMissError

    observation = pipeline.perceive(scene)
    try:
        plan, info = planner(observation, scene.task.instruction)
    except CacheMissError:
        raise  # a language-model baseline replaying an unrecorded prompt: the scene is skipped, not failed
    except (ValueError, RuntimeError) as err:  # an instruction the baseline cannot plan, a solver failure
        return _failed(scene, f"{type(err).__name__}: {err}")
    if plan is None:
        failed = _failed(scene, f"no plan ({info.get('failure') or info.get('status') or 'planner gave none'})")
        failed.planner = info
        return failed
    ids = associate(observation, scene)
    report = check_global_plan(scene, translate_global_plan(plan, ids))
    metrics = scene_metrics(scene, plan, report, ids)
    return SceneOutcome(scene.id, as_rows([metrics])[0], failure=_failure_text(report, metrics), planner=info)


def _row(outcome: SceneOutcome) -> SceneMetrics:
    return SceneMetrics(**outcome.metrics)


def _finite(value: Any) -> Any:
    """NaN (an empty subgroup's rate) as None, so the results are strict JSON."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return None if isinstance(value, float) and value != value else value


def summarise(config: BenchConfig, suite: str, outcomes: Sequence[SceneOutcome]) -> dict[str, Any]:
    """Table II (and Table III for pipeline configurations) over the scored scenes, beside the paper's row."""
    scored = [o for o in outcomes if o.skipped is None]
    rows = [_row(o) for o in scored]
    summary: dict[str, Any] = {"config": config.name, "description": config.description, "suite": suite,
                               "scenes": len(scored), "skipped": {o.scene_id: o.skipped for o in outcomes
                                                                   if o.skipped is not None},
                               "table2": table2(rows) if rows else None,
                               "failures": {o.scene_id: o.failure for o in scored if o.failure},
                               "seconds_per_scene_mean": round(sum(o.seconds for o in scored)
                                                               / max(1, len(scored)), 3)}
    verdicts = [o.planner["up_valid"] for o in scored if o.planner.get("up_valid") is not None]
    if verdicts:
        # unified-planning's validator (on the planner's own model) beside our dry run (on the truth).
        summary["up_validated"] = f"{sum(verdicts)}/{len(verdicts)}"
    if config.pipeline is not None:
        from pegboard.evaluation.metrics import PairMetrics

        pairs = [PairMetrics(**p) for o in scored for p in o.pairs]
        summary["table3"] = table3(pairs) if pairs else None
    if config.paper is not None:
        summary["paper_table2"] = dict(zip(TABLE2_KEYS, PAPER_TABLE2[config.paper], strict=True))
    if config.name in PAPER_TABLE3:
        summary["paper_table3"] = PAPER_TABLE3[config.name]
    return {k: _finite(v) for k, v in summary.items()}


def markdown(summary: dict[str, Any]) -> str:
    """The Table II row of a run beside the paper's."""
    head = "| row | success % (global) | avg unmet | avg out steps | success % (indep.) | success % (dep.) |"
    lines = [f"# {summary['config']} on {summary['suite']} ({summary['scenes']} scenes)", "",
             summary["description"], "", head, "|---|---|---|---|---|---|"]
    if summary["table2"] is not None:
        t = summary["table2"]
        lines.append(f"| measured | {' | '.join(str(t[k]) for k in TABLE2_KEYS)} |")
    if "paper_table2" in summary:
        p = summary["paper_table2"]
        lines.append(f"| paper {summary['config'].split('-')[0]} | {' | '.join(str(p[k]) for k in TABLE2_KEYS)} |")
    if summary.get("table3"):
        t3 = summary["table3"]
        lines += ["", "| Table III | " + " | ".join(k.replace("_", " ") for k in TABLE3_KEYS) + " |",
                  "|---" * (len(TABLE3_KEYS) + 1) + "|",
                  "| measured | " + " | ".join(str(t3.get(k)) for k in TABLE3_KEYS) + " |"]
        if "paper_table3" in summary:
            p3 = summary["paper_table3"]
            lines.append(f"| paper {summary['config']} | " + " | ".join(str(p3.get(k, "-")) for k in TABLE3_KEYS)
                         + " |")
    if summary.get("skipped"):
        lines += ["", f"{len(summary['skipped'])} scene(s) skipped (not in the LLM response cache)."]
    return "\n".join(lines) + "\n"


def results_name(suite: str, perception: str = DEFAULT_PERCEPTION) -> str:
    """``bench100``, or ``bench100@learned`` for a run with another stage-P choice than the default."""
    return suite if perception == DEFAULT_PERCEPTION else f"{suite}@{perception}"


def run_bench(config_name: str, scenes: Sequence[Scene], suite: str, *, cache: StageCache, work_dir: Path,
              out_dir: Path, progress: bool = True, perception: str = DEFAULT_PERCEPTION,
              executor: SceneExecutor | None = None) -> dict[str, Any]:
    """Run one configuration over ``scenes`` (resumable; see the module docstring) with the stage-P choice
    ``perception`` and write its results (``out_dir/<config>/<suite>[@<perception>].json``).

    ``executor`` runs the scenes that have no per-scene file yet (default: this process; see
    :mod:`pegboard.evaluation.executors`); each finished scene is written as soon as it comes back."""
    from rich.progress import Progress

    if config_name not in CONFIGS:
        raise BenchError(f"unknown configuration {config_name!r}; known: {', '.join(CONFIGS)}")
    config = CONFIGS[config_name]
    if config.pending is not None:
        raise BenchError(f"configuration {config_name} cannot run yet: {config.pending}")
    if perception not in PERCEPTION_CHOICES:
        raise BenchError(f"unknown perception {perception!r}; known: {', '.join(PERCEPTION_CHOICES)}")
    pipeline_config(config, perception)  # refuses a perception the configuration is not defined with
    name = results_name(suite, perception)
    scene_dir = work_dir / config_name / name
    done: dict[str, SceneOutcome] = {}
    for scene in scenes:
        path = scene_dir / f"{scene.id}.json"
        if path.exists():
            done[scene.id] = SceneOutcome(**json.loads(path.read_text(encoding="utf-8")))
    todo = [s for s in scenes if s.id not in done]
    job = SceneJob(config_name, cache.root, perception)
    with Progress(disable=not progress) as bar:
        task = bar.add_task(f"{config_name} on {suite}", total=len(scenes), completed=len(done))
        for scene, result in (executor or LocalExecutor()).map(job, todo):
            outcome = SceneOutcome(**result)
            if outcome.skipped is None:
                atomic_write_text(scene_dir / f"{scene.id}.json", json.dumps(outcome.__dict__, indent=1) + "\n")
            done[scene.id] = outcome
            bar.advance(task)
    outcomes = [done[s.id] for s in scenes]
    summary = summarise(config, suite, outcomes)
    summary["perception"] = config.perception or perception
    from pegboard.provenance import manifest

    summary["manifest"] = manifest({"config": config_name, "suite": suite, "perception": perception,
                                    "scenes": [s.id for s in scenes]}, {})
    atomic_write_text(out_dir / config_name / f"{name}.json", json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out_dir / config_name / f"{name}.md", markdown(summary))
    return summary
