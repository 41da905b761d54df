"""Planning time per scene of C0 (LLM excluded and included), C1, C2-optimal and C2-lama, measured in one run and
reported as ratios against C0 with the language model excluded.

    .venv/bin/python benchmarks/bench_performance.py                          # bench100 + 5,10,20,50,100 pairs
    .venv/bin/python benchmarks/bench_performance.py --limit 10 --sizes 5,10 --repeats 3
    .venv/bin/python benchmarks/bench_performance.py --limit 0 --sizes 5,10,20    # the generated scenes only

What is timed. *Planning time* is the planner's own wall time from the Observation to a global plan: stage P is
run once per scene outside the timing (the default perception, the ``noisy-truth`` stand-in of
:func:`pegboard.evaluation.stages.c0_config`), and every planner gets that same Observation and the scene's
instruction. Scoring (association and the dry run on the truth) is outside the timing, and so is C2's plan
validation (unified-planning's validator is a check of the plan, not planning; on 50 pairs it takes minutes).

- ``C0-excl``, C0 with the LLM excluded. On bench100: stage D exactly as C0 runs it (``decompose_llm``, the
  sanity loop of Algorithm 2 with prompt building, parsing, rule pruning and dry-run checks) with the language
  model in *replay* mode: every call is answered from the committed response cache
  (``src/pegboard/data/llm_cache``), a miss is an error and the model is never loaded, so the time includes a
  cache-file read per call (milliseconds) and no inference; then stage S (JS-Trans) and stage T (TOPO).
  On the generated scenes the cache has no entries, so ``C0-excl`` is C0 with no language model at all
  (``D-fallback`` of :mod:`pegboard.evaluation.bench`: stage D's ``fallback-only`` choice, every selected pair
  gets the canonical FallbackPlan, same pair selection and bookkeeping), then S and T.
- ``C0-nollm`` (bench100 only): that no-LLM C0, also on bench100, to show how close it is to the replay.
- ``C0-incl``, C0 with the LLM included. On bench100: ``C0-excl``'s measured time plus the sum of the recorded
  ``latency_s`` of the calls the scene made (the wall-clock time of each original call of the embedded model,
  stored in the cache entry when it was recorded on this machine). On the generated scenes it is *estimated*:
  the measured ``C0-excl`` time plus (pairs C0 selected x LLM calls per pair on bench100) x the mean recorded
  latency per call on bench100; the embedded model is not run there (by that estimate a 100-pair scene is half
  an hour of inference on two cores, and the cache could not be replayed by anyone else).
- ``C1``: :func:`pegboard.baselines.htn.plan_htn` (configuration C1 of ``pegboard bench``), search budget
  ``--timeout`` seconds.
- ``C2-optimal`` and ``C2-lama``: the complete PDDL model (:func:`pegboard.baselines.pddl.model_for`), solved
  by Fast Downward through unified-planning with ``astar(lmcut())`` and ``lama-first`` (configurations C2 and
  C2-lama), Fast Downward's timeout ``--timeout`` seconds; the same steps as ``plan_pddl`` up to its
  ``total_s``: model, compilation, Fast Downward (process, translator, search), plan parsing.

Timeouts. A call that hits ``--timeout`` (Fast Downward's ``TIMEOUT`` status, the HTN's time budget, or any call
whose wall time passed the timeout) is recorded as ``TIMEOUT`` and never as a time: it is left out of every
time statistic and counted instead. On the generated scenes a planner that timed out at one size is not run at
the larger ones (``NOT_RUN``). Other outcomes: ``PLANNED``, ``NO_PLAN`` (the planner answered that it found
none, e.g. ``UNSOLVABLE_PROVEN`` or an HTN failure code; its time counts, it is the time to answer), ``ERROR``
(the planner refused the input), ``CACHE_MISS`` (a replayed call had no entry; no time).

Repeats. Each call runs ``--repeats`` times (a call that timed out, or took over :data:`REPEAT_BELOW_S`, is not
repeated) and the scene's time is the best of them; the planners are interleaved per scene, so every ratio
compares times taken under the same load of this shared machine. Before timing, each planner makes one untimed
call on the first scene (imports, model weights, Fast Downward's first start).

Ratios, per planner, against ``C0-excl`` on the scenes where both answered: ``ratio_of_medians``,
``ratio_of_means`` and ``median_per_scene_ratio``; on the generated scenes the ratio at each size.

Generated scenes: :func:`bench_pddl.tiled_scene` (tiles of at most 10 generated pairs with prefixed ids, the
generator's stacking and misaligned variants, every pair a goal, instruction "assemble everything"), each
observed twice (``--observations``): ``noisy``, the default perception as on bench100 (the results' ``scaling``),
and ``exact``, the truth as an Observation (``scaling_exact``). With noisy-truth a large scene is likely to hold
one misperceived part (seen covered with nothing seen on it), which makes it unsolvable: C1 and C2 then answer
``NO_PLAN`` fast, a time to refuse and not a time to plan; the exact Observation keeps every size solvable, so its
times show how planning grows. Exact plans speak the scene's ids and are dry-run on the truth (``executable``).

Writes ``--json`` (default ``benchmarks/results/performance.json``) with a provenance manifest, and a markdown
table beside it (same name, ``.md``).
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import logging
import os
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pegboard.baselines.htn import DEFAULT_MAX_NODES, FAIL_BUDGET, plan_htn
from pegboard.baselines.pddl import global_plan_of, model_for, solve_model, steps_from_up_plan
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.evaluation.bench import CONFIGS, pipeline_config
from pegboard.evaluation.pipeline import PipelineError, StageChoice
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.io import atomic_write_text
from pegboard.llm import CacheMissError
from pegboard.llm.cache import CacheMode
from pegboard.model import GlobalPlan, Observation, Scene
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan

LOG = logging.getLogger("bench_performance")

RESULTS_DIR = Path(__file__).parent / "results"
SUITE = "bench100"
DEFAULT_SIZES = (5, 10, 20, 50, 100)
DEFAULT_TIMEOUT_S = 60.0
"""Per-call timeout, seconds (every planner, bench100 and the generated scenes)."""
DEFAULT_REPEATS = 1
REPEAT_BELOW_S = 10.0
"""A call that took longer than this is not repeated: the load's noise is a small part of it, and repeating a
near-timeout search three times would spend most of the run's budget."""
OBSERVATIONS = ("noisy", "exact")
"""Observations of the generated scenes: ``noisy`` is the default perception (as on bench100), ``exact`` the
true scene as an Observation (``oracle_observation``), so that every size is solvable and a time is a time to
plan, not a time to refuse a misperceived scene."""
BASELINE = "C0-excl"
INCLUDED = "C0-incl"
SUITE_PLANNERS = ("C0-excl", "C0-nollm", "C1", "C2-optimal", "C2-lama")
"""Planners timed on bench100 (``C0-incl`` is derived from ``C0-excl`` and the recorded latencies)."""
SCALING_PLANNERS = ("C0-excl", "C1", "C2-optimal", "C2-lama")
"""Planners timed on the generated scenes (``C0-excl`` is the no-LLM C0 there)."""
C2_ENGINES = {"C2-optimal": "astar-lmcut", "C2-lama": "lama-first"}
C2_VARIANT = "complete"
SOLVED_STATUSES = frozenset({"SOLVED_SATISFICING", "SOLVED_OPTIMALLY"})
"""unified-planning statuses that come with a plan."""

PLANNED, NO_PLAN, ERROR, TIMEOUT, CACHE_MISS, NOT_RUN = "PLANNED", "NO_PLAN", "ERROR", "TIMEOUT", "CACHE_MISS", \
    "NOT_RUN"
ANSWERED = frozenset({PLANNED, NO_PLAN, ERROR})
"""Outcomes whose time is a planning time (the planner answered within the timeout)."""

DESCRIPTIONS = {
    "C0-excl": "C0 with the LLM excluded (bench100: stage D's LLM replayed from the committed response cache; "
               "generated scenes: no LLM, D fallback-only), then S and T",
    "C0-nollm": "C0 without a language model (D fallback-only, configuration D-fallback), then S and T",
    "C0-incl": "C0 with the LLM included: C0-excl + the recorded latency_s of the scene's LLM calls "
               "(generated scenes: estimated from bench100's calls per pair and latency per call)",
    "C1": "HTN on GTPyhop (plan_htn), time budget = timeout",
    "C2-optimal": "complete PDDL model, Fast Downward astar(lmcut()) via unified-planning",
    "C2-lama": "complete PDDL model, Fast Downward lama-first via unified-planning",
}


def _sibling(name: str) -> ModuleType:
    """A benchmark script of this directory as a module (the benchmarks are scripts, not a package)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).parent / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses resolve their module while the file executes
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------------------------------------ planners


@dataclass
class Call:
    """One timed planner call."""

    status: str
    seconds: float
    plan: GlobalPlan | None = None
    detail: str | None = None
    pairs: int | None = None
    """Pairs the planner planned for (C0: stage D's local plans)."""
    llm_calls: int = 0
    """LLM calls stage D made (C0 with replay only)."""
    llm_latency_s: float = 0.0
    """Sum of the recorded latency_s of those calls."""
    extra: dict[str, Any] = field(default_factory=dict)

    def row(self) -> dict[str, Any]:
        """The call as JSON (time only when it is a planning time)."""
        out: dict[str, Any] = {"status": self.status,
                               "seconds": round(self.seconds, 6) if self.status in ANSWERED else None,
                               "length": len(self.plan.steps) if self.plan is not None else None}
        if self.status == TIMEOUT:
            out["wall_s_at_timeout"] = round(self.seconds, 3)
        if self.detail:
            out["detail"] = self.detail[:200]
        if self.pairs is not None:
            out["pairs"] = self.pairs
        if self.llm_calls:
            out["llm_calls"] = self.llm_calls
            out["llm_latency_s"] = round(self.llm_latency_s, 4)
        return out | self.extra


Planner = Callable[[Observation, str, float], Call]
"""Observation, instruction, timeout in seconds -> the timed call."""


def c0_planner(decompose: StageChoice, *, replay: bool) -> Planner:
    """C0's stages D -> S -> T (D as ``decompose`` gives it, S and T as :func:`c0_config`), resolved once from
    the default registry; ``replay`` puts stage D's language model in replay-only mode."""
    c0 = c0_config()
    registry = default_registry()
    run_d = registry.resolve("D", decompose.backend)
    run_s = registry.resolve("S", c0.augment.backend)
    run_t = registry.resolve("T", c0.topo.backend)
    d_options = dict(decompose.options) | ({"cache_mode": CacheMode.REPLAY.value} if replay else {})
    s_options, t_options = dict(c0.augment.options), dict(c0.topo.options)

    def plan(observation: Observation, instruction: str, timeout_s: float) -> Call:
        start = time.perf_counter()
        try:
            local = run_d(observation, instruction, **d_options)
        except CacheMissError as err:
            return Call(CACHE_MISS, time.perf_counter() - start, detail=str(err))
        except PipelineError as err:
            return Call(ERROR, time.perf_counter() - start, detail=str(err))
        calls = [a for p in local.plans for a in p.attempts if a.latency_s is not None]
        info: dict[str, Any] = {"pairs": len(local.plans), "llm_calls": len(calls),
                                "llm_latency_s": sum(a.latency_s or 0.0 for a in calls)}
        try:
            augmented = run_s(local, observation, **s_options)
            merged = run_t(augmented, observation, **t_options)
        except PipelineError as err:  # a TOPO cycle: C0 answered without a plan
            return _timed(Call(NO_PLAN, time.perf_counter() - start, detail=str(err), **info), timeout_s)
        return _timed(Call(PLANNED, time.perf_counter() - start, plan=merged, **info), timeout_s)
    return plan


def c1_plan(observation: Observation, instruction: str, timeout_s: float) -> Call:
    """C1: the HTN with a time budget of ``timeout_s`` (and its default node budget)."""
    start = time.perf_counter()
    try:
        result = plan_htn(observation, instruction, max_seconds=timeout_s)
    except ValueError as err:  # the instruction selects no pair of the observation
        return Call(ERROR, time.perf_counter() - start, detail=str(err))
    seconds = time.perf_counter() - start
    extra = {"nodes": result.nodes}
    if result.success:
        return _timed(Call(PLANNED, seconds, plan=result.plan, pairs=len(result.pairs), extra=extra), timeout_s)
    if result.failure == FAIL_BUDGET and result.nodes <= DEFAULT_MAX_NODES:
        return Call(TIMEOUT, seconds, detail=result.reason, pairs=len(result.pairs), extra=extra)
    return _timed(Call(NO_PLAN, seconds, detail=f"{result.failure}: {result.reason}", pairs=len(result.pairs),
                       extra=extra), timeout_s)


def c2_planner(engine: str) -> Planner:
    """C2 with ``engine`` on the complete model: :func:`~pegboard.baselines.pddl.plan_pddl` up to its ``total_s``
    (model, Fast Downward, plan parsing), without the validator run that follows it there."""

    def plan(observation: Observation, instruction: str, timeout_s: float) -> Call:
        start = time.perf_counter()
        try:
            model = model_for(observation, instruction=instruction, variant=C2_VARIANT)
            up_plan, status, search_s = solve_model(model, engine=engine, timeout_s=timeout_s)
        except ValueError as err:  # PddlInputError: the instruction selects no pair
            return Call(ERROR, time.perf_counter() - start, detail=str(err))
        result: GlobalPlan | None = None
        if up_plan is not None and status in SOLVED_STATUSES:
            steps = steps_from_up_plan(up_plan, model)
            result = global_plan_of(steps, model.goals, scene_id=observation.scene_id, planner=f"c2-{engine}")
        seconds = time.perf_counter() - start
        extra = {"up_status": status, "search_s": search_s}
        if status == TIMEOUT:
            return Call(TIMEOUT, seconds, pairs=len(model.goals), extra=extra)
        outcome = PLANNED if result is not None else NO_PLAN
        return _timed(Call(outcome, seconds, plan=result, pairs=len(model.goals), detail=None if result else status,
                           extra=extra), timeout_s)
    return plan


def _timed(call: Call, timeout_s: float) -> Call:
    """A call that ran past the timeout is a timeout (C0 has no budget of its own; the others overrun by the
    work outside their solver's clock, e.g. C2's STRIPS compilation)."""
    if call.seconds > timeout_s:
        call.status, call.detail = TIMEOUT, f"ran {call.seconds:.1f} s > timeout {timeout_s:g} s ({call.status})"
    return call


def suite_planners() -> dict[str, Planner]:
    """The bench100 planners (see the module docstring)."""
    c0 = c0_config()
    fallback = pipeline_config(CONFIGS["D-fallback"]).decompose
    return {"C0-excl": c0_planner(c0.decompose, replay=True), "C0-nollm": c0_planner(fallback, replay=False),
            "C1": c1_plan, **{name: c2_planner(engine) for name, engine in C2_ENGINES.items()}}


def scaling_planners() -> dict[str, Planner]:
    """The generated-scene planners: C0 without a language model (no cache entries exist there)."""
    fallback = pipeline_config(CONFIGS["D-fallback"]).decompose
    return {"C0-excl": c0_planner(fallback, replay=False), "C1": c1_plan,
            **{name: c2_planner(engine) for name, engine in C2_ENGINES.items()}}


def observe(scene: Scene, kind: str = "noisy") -> Observation:
    """Stage P of C0 (the default perception; ``exact``: the oracle backend, the truth), outside every timing."""
    choice = c0_config().perception if kind == "noisy" else StageChoice("oracle")
    perceived: Observation = default_registry().resolve("P", choice.backend)(scene, **choice.options)
    return perceived


def best_of(planner: Planner, observation: Observation, instruction: str, timeout_s: float, repeats: int,
            advance: Callable[[], None]) -> Call:
    """The fastest of ``repeats`` calls; a call that did not answer (a timeout, a cache miss) or took longer than
    :data:`REPEAT_BELOW_S` is not repeated."""
    best = planner(observation, instruction, timeout_s)
    advance()
    for _ in range(repeats - 1):
        if best.status not in ANSWERED or best.seconds > REPEAT_BELOW_S:
            advance()  # the repeat is not made; the progress bar still counts it
            continue
        call = planner(observation, instruction, timeout_s)
        advance()
        if call.status in ANSWERED and call.seconds < best.seconds:
            best = call
    return best


def _executable(scene: Scene, observation: Observation, plan: GlobalPlan | None) -> bool | None:
    """The plan's dry run on the true scene after association (scoring, outside the timing)."""
    if plan is None:
        return None
    return check_global_plan(scene, translate_global_plan(plan, associate(observation, scene))).executable


# --------------------------------------------------------------------------------------------------- runs


def run_suite(scenes: Sequence[Scene], planners: Mapping[str, Planner], timeout_s: float, repeats: int,
              advance: Callable[[str], None]) -> list[dict[str, Any]]:
    """Every planner on every scene (interleaved per scene), best of ``repeats``; one row per scene."""
    rows: list[dict[str, Any]] = []
    for scene in scenes:
        observation = observe(scene)
        row: dict[str, Any] = {"scene": scene.id, "dependency": scene.dependency.value, "planners": {}}
        for name, planner in planners.items():
            call = best_of(planner, observation, scene.task.instruction, timeout_s, repeats,
                           functools.partial(advance, f"{SUITE} {scene.id} {name}"))
            cell = call.row()
            cell["executable"] = _executable(scene, observation, call.plan)
            row["planners"][name] = cell
        row["planners"][INCLUDED] = included(row["planners"][BASELINE])
        rows.append(row)
    return rows


def included(excl: Mapping[str, Any]) -> dict[str, Any]:
    """C0 with the LLM included on a bench100 scene: the measured C0-excl time + the recorded LLM latency."""
    if excl["seconds"] is None:
        return {"status": excl["status"], "seconds": None}
    latency = float(excl.get("llm_latency_s", 0.0))
    return {"status": excl["status"], "seconds": round(excl["seconds"] + latency, 4),
            "llm_calls": excl.get("llm_calls", 0), "llm_latency_s": round(latency, 4)}


def llm_stats(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The recorded LLM cost of C0 on bench100: calls, latency per call, calls per pair."""
    cells = [r["planners"][BASELINE] for r in rows if r["planners"][BASELINE]["status"] in ANSWERED]
    calls = sum(int(c.get("llm_calls", 0)) for c in cells)
    latency = sum(float(c.get("llm_latency_s", 0.0)) for c in cells)
    pairs = sum(int(c.get("pairs", 0)) for c in cells)
    return {
        "source": "latency_s recorded in the committed response cache (src/pegboard/data/llm_cache): the wall-clock "
                  "seconds of each original call of the embedded model, measured on this machine when recorded",
        "scenes": len(cells), "pairs": pairs, "calls": calls, "total_latency_s": round(latency, 3),
        "mean_latency_per_call_s": round(latency / calls, 4) if calls else None,
        "calls_per_pair": round(calls / pairs, 4) if pairs else None,
    }


def run_scaling(sizes: Sequence[int], planners: Mapping[str, Planner], timeout_s: float, repeats: int,
                llm: Mapping[str, Any], advance: Callable[[str], None], kind: str = "noisy") -> list[dict[str, Any]]:
    """Every planner on the tiled scene of each size, observed as ``kind`` says (see :data:`OBSERVATIONS`); a
    planner that timed out is not run at larger sizes. On the exact observation the plans speak the scene's ids
    and are dry-run on the truth (``executable``; tiles overlap in space, so the noisy observation's instances
    cannot be associated to parts by pose and its plans are not scored)."""
    tiled_scene = _sibling("bench_pddl").tiled_scene
    rows: list[dict[str, Any]] = []
    timed_out: dict[str, int] = {}
    for n in sizes:
        scene = tiled_scene(n)
        observation = observe(scene, kind)
        row: dict[str, Any] = {"observation": kind, "pairs": n, "parts": len(scene.parts),
                               "instances": len(observation.instances),
                               "on_facts": sum(1 for i in observation.instances if i.rests_on), "planners": {}}
        for name, planner in planners.items():
            if name in timed_out:
                row["planners"][name] = {"status": NOT_RUN, "seconds": None,
                                         "detail": f"timed out at {timed_out[name]} pairs"}
                for _ in range(repeats):
                    advance(f"{kind} {n} pairs {name} (not run)")
                continue
            call = best_of(planner, observation, scene.task.instruction, timeout_s, repeats,
                           functools.partial(advance, f"{kind} {n} pairs {name}"))
            if call.status == TIMEOUT:
                timed_out[name] = n
            row["planners"][name] = call.row()
            if kind == "exact" and call.plan is not None:
                row["planners"][name]["executable"] = check_global_plan(scene, call.plan).executable
        row["planners"][INCLUDED] = estimated_included(row["planners"][BASELINE], llm)
        rows.append(row)
    for name in [*planners, INCLUDED]:
        base = rows[0]["planners"][name]["seconds"] if rows else None
        for row in rows:
            cell, c0 = row["planners"][name], row["planners"][BASELINE]
            cell["ratio_vs_c0_excl"] = _ratio(cell["seconds"], c0["seconds"])
            cell["growth_vs_smallest"] = _ratio(cell["seconds"], base)
    return rows


def estimated_included(excl: Mapping[str, Any], llm: Mapping[str, Any]) -> dict[str, Any]:
    """C0 with the LLM included on a generated scene, *estimated* (no recorded calls exist for it)."""
    per_call, per_pair = llm.get("mean_latency_per_call_s"), llm.get("calls_per_pair")
    if excl["seconds"] is None or per_call is None or per_pair is None or excl.get("pairs") is None:
        return {"status": excl["status"], "seconds": None, "estimated": True}
    calls = float(excl["pairs"]) * float(per_pair)
    return {"status": excl["status"], "estimated": True,
            "seconds": round(excl["seconds"] + calls * float(per_call), 3),
            "llm_calls_estimated": round(calls, 1), "llm_calls_lower_bound": excl["pairs"]}


# ---------------------------------------------------------------------------------------------- summaries


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 3) if a is not None and b else None


def summarise(rows: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """Per planner: outcomes, time statistics over answered calls, and ratios against C0-excl on the scenes
    where both answered."""
    out: dict[str, Any] = {}
    for name in names:
        cells = [(r["planners"][name], r["planners"][BASELINE]) for r in rows]
        times = [c["seconds"] for c, _ in cells if c["seconds"] is not None]
        matched = [(c["seconds"], b["seconds"]) for c, b in cells if c["seconds"] is not None and b["seconds"]]
        statuses = sorted({c["status"] for c, _ in cells})
        summary: dict[str, Any] = {
            "description": DESCRIPTIONS[name], "scenes": len(cells),
            "statuses": {s: sum(1 for c, _ in cells if c["status"] == s) for s in statuses},
            "timeouts": sum(1 for c, _ in cells if c["status"] == TIMEOUT),
            "answered": len(times),
            "median_s": round(statistics.median(times), 6) if times else None,
            "mean_s": round(statistics.fmean(times), 6) if times else None,
            "max_s": round(max(times), 6) if times else None,
            "total_s": round(sum(times), 4),
            "matched_scenes": len(matched),
            "ratio_of_medians": _ratio(statistics.median([a for a, _ in matched]),
                                       statistics.median([b for _, b in matched])) if matched else None,
            "ratio_of_means": _ratio(statistics.fmean([a for a, _ in matched]),
                                     statistics.fmean([b for _, b in matched])) if matched else None,
            "median_per_scene_ratio": round(statistics.median([a / b for a, b in matched]), 3) if matched else None,
        }
        executable = [c.get("executable") for c, _ in cells if c.get("executable") is not None]
        if executable or name != INCLUDED:
            summary["executable"] = sum(1 for e in executable if e)
        out[name] = summary
    return out


def _secs(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.4f}" if value < 10 else f"{value:.1f}"


def _cell(cell: Mapping[str, Any], timeout_s: float) -> str:
    status = cell["status"]
    if status == TIMEOUT:
        return f"TIMEOUT (> {timeout_s:g} s)"
    if status == NOT_RUN:
        return "not run (timed out smaller)"
    if cell["seconds"] is None:
        return status
    text = _secs(cell["seconds"]) + (" (est.)" if cell.get("estimated") else "")
    return text if status == PLANNED else f"{text} {status}"


def markdown(report: Mapping[str, Any]) -> str:
    """The report as markdown tables."""
    cfg = report["manifest"]["config"]
    timeout_s = float(cfg["timeout_s"])
    lines = ["# Planning time per scene: C0, C1, C2-optimal, C2-lama", "",
             "Produced by `benchmarks/bench_performance.py` in one run "
             f"(timeout {timeout_s:g} s per call, best of {cfg['repeats']} per call, planners interleaved per "
             f"scene; a call over {REPEAT_BELOW_S:g} s is not repeated). Planning time = the planner's own wall "
             "time from the Observation (default perception, `noisy-truth`, the same for every planner, made "
             "outside the timing; the generated scenes also with the exact Observation) to a global plan; the dry run "
             "that scores it and C2's plan validation are not timed. Ratios are against C0 (LLM excluded) "
             "measured in the same run. Timeouts are counted, never averaged as times.", "",
             "Definitions:", ""]
    lines += [f"- `{k}`: {v}" for k, v in report["definitions"].items()]
    suite = report.get("bench100")
    if suite and suite["rows"]:
        llm = suite["llm"]
        lines += ["", f"## {SUITE} ({len(suite['rows'])} scenes)", "",
                  "| planner | median s | mean s | max s | ratio of medians | ratio of means | median per-scene "
                  "ratio | timeouts | outcomes | executable |", "|---|---|---|---|---|---|---|---|---|---|"]
        for name, s in suite["summary"].items():
            outcomes = ", ".join(f"{k} {v}" for k, v in s["statuses"].items())
            lines.append(f"| {name} | {_secs(s['median_s'])} | {_secs(s['mean_s'])} | {_secs(s['max_s'])} | "
                         f"{s['ratio_of_medians']} | {s['ratio_of_means']} | {s['median_per_scene_ratio']} | "
                         f"{s['timeouts']} | {outcomes} | {s.get('executable', '–')} |")
        lines += ["", f"LLM calls of C0 on {SUITE} (replayed; latency recorded on this machine when the cache was "
                  f"made): {llm['calls']} calls for {llm['pairs']} pairs ({llm['calls_per_pair']} per pair), "
                  f"{llm['total_latency_s']} s in all, {llm['mean_latency_per_call_s']} s per call."]
    titles = {"scaling": "noisy-truth Observation, the default perception, as on bench100",
              "scaling_exact": "exact Observation (the truth), every size solvable"}
    for key, title in titles.items():
        lines += _scaling_markdown(report.get(key) or [], title, timeout_s)
    return "\n".join(lines) + "\n"


def _scaling_markdown(rows: Sequence[Mapping[str, Any]], title: str, timeout_s: float) -> list[str]:
    """The tables of one observation regime of the generated scenes."""
    if not rows:
        return []
    names = list(rows[0]["planners"])
    lines = ["", f"## Generated scenes, {title}", "",
             "Seconds per scene (tiled generated scenes, every pair a goal; `C0-excl` here is C0 without a "
             "language model, `C0-incl` is estimated):", "",
             "| pairs | parts | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for row in rows:
        lines.append(f"| {row['pairs']} | {row['parts']} | "
                     + " | ".join(_cell(row["planners"][n], timeout_s) for n in names) + " |")
    lines += ["", "Ratio against C0 (LLM excluded) at the same size (growth against the smallest size):", "",
              "| pairs | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for row in rows:
        cells = [row["planners"][n] for n in names]
        lines.append(f"| {row['pairs']} | " + " | ".join(
            f"{c['ratio_vs_c0_excl']} (x{c['growth_vs_smallest']})" if c["seconds"] is not None else "–"
            for c in cells) + " |")
    scored = [(r["pairs"], n, c["executable"]) for r in rows for n, c in r["planners"].items() if "executable" in c]
    if scored:
        failed = [f"{name} at {n} pairs" for n, name, ok in scored if not ok]
        lines += ["", f"Dry run on the truth: {len(scored) - len(failed)} of {len(scored)} plans executable"
                  + (f" (not: {', '.join(failed)})." if failed else ".")]
    lines += ["", "Estimated LLM calls of C0 (pairs C0 selected x calls per pair on bench100): " + ", ".join(
        f"{r['pairs']} pairs: {r['planners'][INCLUDED].get('llm_calls_estimated')} "
        f"(at least {r['planners'][INCLUDED].get('llm_calls_lower_bound')})" for r in rows) + "."]
    return lines


def definitions(timeout_s: float) -> dict[str, str]:
    """What every reported quantity means (written into the results)."""
    return {
        **DESCRIPTIONS,
        "planning time": "wall seconds of the planner call from the Observation to a global plan (stage P, the "
                         "scoring dry run and C2's validator excluded)",
        "LLM excluded": "bench100: stage D runs C0's real sanity loop with every LLM call replayed from the "
                        "committed response cache (replay mode: a miss is CACHE_MISS, the model is never loaded; "
                        "each call costs one cache-file read); generated scenes: D fallback-only (no LLM at all)",
        "LLM included": "bench100: LLM-excluded time + the sum of the recorded latency_s of the scene's calls "
                        "(measured on this machine when the cache was recorded); generated scenes: estimated as "
                        "LLM-excluded time + pairs x calls per pair x mean latency per call, both from bench100",
        "TIMEOUT": f"the call hit the {timeout_s:g} s timeout; counted, never used as a time",
        "noisy / exact": "the generated scenes' Observation: the default perception (noisy-truth, as on "
                         "bench100) or the true scene (oracle_observation); with noisy-truth a large scene is often "
                         "misperceived into an unsolvable one (a part seen covered with nothing seen on it), and C1 "
                         "and C2 then answer NO_PLAN: a time to refuse, not to plan",
        "NOT_RUN": "the planner timed out at a smaller generated scene and was not run at this size",
        "ratios": "against C0-excl on the scenes where both answered: ratio of medians, ratio of means, median of "
                  "per-scene ratios; generated scenes: the ratio at each size and growth against the smallest",
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write the JSON and markdown reports."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=str, default=",".join(map(str, DEFAULT_SIZES)),
                        help="pair counts of the generated scenes, comma-separated ('' for none)")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="per planner call, seconds")
    parser.add_argument("--limit", type=int, default=None, help=f"first N {SUITE} scenes only (0: none)")
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS, help="calls per planner and scene (best of)")
    parser.add_argument("--json", type=Path, default=RESULTS_DIR / "performance.json")
    parser.add_argument("--observations", type=str, default=",".join(OBSERVATIONS),
                        help=f"Observations of the generated scenes, comma-separated from {', '.join(OBSERVATIONS)}")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        parser.error(f"--sizes needs comma-separated pair counts, got {args.sizes!r}")
    kinds = [k.strip() for k in args.observations.split(",") if k.strip()]
    if not set(kinds) <= set(OBSERVATIONS):
        parser.error(f"--observations takes {', '.join(OBSERVATIONS)}, got {args.observations!r}")
    if any(n <= 0 for n in sizes) or args.timeout <= 0 or args.repeats <= 0 or (args.limit or 0) < 0:
        parser.error("--sizes, --timeout and --repeats must be positive, --limit not negative")
    # The stages log their FAIL lines (stage S on a fallback plan) as warnings: not this benchmark's output.
    logging.basicConfig(level=logging.ERROR)
    console = Console(stderr=True)
    scenes = list(load_suite(SUITE).scenes[: args.limit])
    tiled_scene = _sibling("bench_pddl").tiled_scene
    suite = suite_planners()
    scaling = scaling_planners()

    warm = scenes[0] if scenes else (tiled_scene(sizes[0]) if sizes else None)
    if warm is not None:  # untimed: imports, JS-Trans weights, Fast Downward's first start
        observation = observe(warm)
        for name, planner in (suite if scenes else scaling).items():
            planner(observation, warm.task.instruction, args.timeout)
            LOG.info("warmed up %s", name)

    total = args.repeats * (len(scenes) * len(suite) + len(kinds) * len(sizes) * len(scaling))
    progress = Progress(TextColumn("{task.description:<32}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        console=console, disable=args.no_progress)
    started = time.perf_counter()
    load_before = os.getloadavg()
    with progress:
        task = progress.add_task("timing", total=total)

        def advance(what: str) -> None:
            progress.update(task, advance=1, description=what)
            if not console.is_terminal and not args.no_progress:
                # Rich draws nothing into a file or pipe until the end: one line per call keeps a log readable.
                done = int(progress.tasks[0].completed)
                console.print(f"[{done}/{total}] {what} {time.perf_counter() - started:.0f} s", highlight=False)

        rows = run_suite(scenes, suite, args.timeout, args.repeats, advance)
        llm = llm_stats(rows) if rows else {}
        scale_rows = {kind: run_scaling(sizes, scaling, args.timeout, args.repeats, llm, advance, kind)
                      for kind in kinds}
    config = {"suite": SUITE, "limit": args.limit, "scenes": [s.id for s in scenes], "sizes": sizes,
              "timeout_s": args.timeout, "repeats": args.repeats,
              "repeat_below_s": REPEAT_BELOW_S, "scaling_observations": kinds,
              "perception": c0_config().perception.key_config(),
              "c2_variant": C2_VARIANT, "c2_engines": C2_ENGINES, "htn_max_nodes": DEFAULT_MAX_NODES,
              "scaling_scenes": "bench_pddl.tiled_scene", "warmup": "one untimed call per planner on the first scene"}
    seeds = {"perception": c0_config().perception.options.get("seed"),
             "scaling": _sibling("bench_pddl").SCALING_SEED}
    report: dict[str, Any] = {
        "manifest": manifest(config, seeds),
        "definitions": definitions(args.timeout),
        "wall_s": round(time.perf_counter() - started, 1),
        # The machine is shared: its load (1, 5, 15 min) says how contended the times are; the ratios are not.
        "load_average": {"before": [round(x, 2) for x in load_before],
                         "after": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()},
        "bench100": {"summary": summarise(rows, [*suite, INCLUDED]) if rows else {}, "llm": llm, "rows": rows},
        "scaling": scale_rows.get("noisy", []),
        "scaling_exact": scale_rows.get("exact", []),
    }
    atomic_write_text(args.json, json.dumps(report, indent=1) + "\n")
    atomic_write_text(args.json.with_suffix(".md"), markdown(report))
    sys.stdout.write(markdown(report) + f"\nwrote {args.json} and {args.json.with_suffix('.md')}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
