"""Planner benchmark: the paper's Table II and Table III for C0 and its simplest replacements, beside the paper.

    .venv/bin/python benchmarks/bench_planner.py --replay                       # C0, fallback-only, oracle rows
    .venv/bin/python benchmarks/bench_planner.py --rows fallback-only,oracle --seeds 0,1,2,3,4
    .venv/bin/python benchmarks/bench_planner.py --suite dev --limit 10         # quick look on the dev split

Rows (each is P -> D -> S -> T -> dry run on the true scene; only stage D differs):
- ``C0``: stage D with the configured language model (the paper's configuration);
- ``fallback-only``: stage D without a language model, every pair gets the canonical FallbackPlan;
- ``fallback-bfs``: the same with the complete basic-action search as the fallback (what C0 used before);
- ``oracle``: the basic steps of the oracle's minimal local plans (an upper bound, reads the truth).

Table III is computed on stage D's output, before stage S (see :mod:`pegboard.evaluation.metrics`): a
fallback plan is a stage-D failure. Each row runs over every perception seed given; the summary is the mean
and a 95 % confidence interval over seeds (Student t) when there are at least two, plus a 95 % bootstrap
interval over scenes for each seed. Language-model responses come from the response cache; ``--replay``
makes a miss skip the scene (counted), so a row without cached responses for a seed reports what it has.
Stage outputs go to ``--cache-dir`` (default: a fresh temp dir); rerun with the same directory after Ctrl-C
to resume.

Writes ``benchmarks/results/planner_<suite>.json`` and ``.md`` with a provenance manifest.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from scipy import stats

from pegboard.evaluation.association import associate
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.choices import PERCEPTION_CHOICES
from pegboard.evaluation.metrics import (
    PairMetrics,
    SceneMetrics,
    pair_metrics,
    scene_metrics,
    selection_metrics,
    table2,
    table3,
)
from pegboard.evaluation.pipeline import Pipeline, PipelineConfig, PipelineError, StageChoice
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.io import atomic_write_text
from pegboard.llm import CacheMissError, packaged_cache_dir
from pegboard.model import CheckReport, GlobalPlan
from pegboard.provenance import manifest
from pegboard.scenes import load_suite

PAPER_C0_TABLE2 = {
    "success_rate_global": 97.00,
    "avg_unmet": 0.03,
    "avg_out_steps": 20.59,
    "success_rate_independent": 97.40,
    "success_rate_dependent": 95.65,
}
PAPER_C0_TABLE3 = {
    "pairs_succeeded": "510/510",
    "first_try_success_rate": 91.18,
    "recovery_rate": 100.00,
    "avg_extra_attempts": 0.18,
    "optimal_prune_rate": 100.00,
    "avg_over_pruned_steps": 0.00,
    "avg_under_pruned_steps": 0.00,
}
RESULTS_DIR = Path(__file__).parent / "results"
ROWS = ("C0", "fallback-only", "fallback-bfs", "oracle")
DEFAULT_ROWS = ("C0", "fallback-only", "oracle")
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95


def row_config(row: str, *, llm: str | None, seed: int, perception: str = "noisy-truth") -> PipelineConfig:
    """The pipeline configuration of a row (C0 with stage D swapped; ``perception`` names stage P)."""
    c0 = c0_config(llm=llm, perception_seed=seed, perception=perception)
    decompose = {
        "C0": c0.decompose,
        "fallback-only": StageChoice("fallback-only", {"fallback": "canonical"}),
        "fallback-bfs": StageChoice("fallback-only", {"fallback": "bfs"}),
        "oracle": StageChoice("oracle"),
    }[row]
    return PipelineConfig(perception=c0.perception, decompose=decompose, augment=c0.augment, topo=c0.topo)


def bootstrap_ci(values: Sequence[float], *, samples: int = BOOTSTRAP_SAMPLES) -> tuple[float, float] | None:
    """95 % percentile bootstrap interval of the mean over scenes (None for fewer than two values)."""
    if len(values) < 2:
        return None
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    arr = np.asarray(values, dtype=float)
    means = arr[rng.integers(0, len(arr), size=(samples, len(arr)))].mean(axis=1)
    lo, hi = np.percentile(means, [100 * (1 - CONFIDENCE) / 2, 100 * (1 + CONFIDENCE) / 2])
    return round(float(lo), 2), round(float(hi), 2)


def seed_ci(values: Sequence[float]) -> dict[str, float | None]:
    """Mean and 95 % Student-t interval over perception seeds (half-width None for one seed)."""
    clean = [v for v in values if not math.isnan(v)]
    if not clean:
        return {"mean": None, "ci95_half_width": None, "seeds": 0}
    mean = statistics.fmean(clean)
    half = None
    if len(clean) >= 2:
        t_crit = stats.t.ppf((1 + CONFIDENCE) / 2, len(clean) - 1)
        half = float(t_crit * statistics.stdev(clean) / math.sqrt(len(clean)))
    return {"mean": round(mean, 2), "ci95_half_width": round(half, 2) if half is not None else None,
            "seeds": len(clean)}


def _ratio(text: str) -> float:
    num, den = text.split("/")
    return 100.0 * int(num) / int(den) if int(den) else float("nan")


def run_row(row: str, seed: int, scenes: list, cache: StageCache, llm: str | None,
            progress: Progress, perception: str = "noisy-truth") -> dict[str, object]:
    """One row on one perception seed: Table II, Table III, pair selection, skipped scenes, timing."""
    pipeline = Pipeline(row_config(row, llm=llm, seed=seed, perception=perception), default_registry(), cache)
    scene_rows: list[SceneMetrics] = []
    pair_rows: list[PairMetrics] = []
    selection = {"expected": 0, "correct": 0, "missed": 0, "spurious": 0}
    skipped: list[str] = []
    errors: dict[str, str] = {}
    llm_pairs = llm_dead_pairs = 0
    failures: dict[str, str] = {}
    """Scene id -> why it failed: the first unmet precondition, the first error, or over-selection."""
    task = progress.add_task(f"{row} seed {seed}", total=len(scenes))
    started = time.perf_counter()
    for scene in scenes:
        try:
            result = pipeline.run(scene)
        except CacheMissError:
            skipped.append(scene.id)
            progress.advance(task)
            continue
        except PipelineError as err:
            # A stage refused the scene (e.g. stage D rejects an instruction it cannot read): a failed scene
            # with its reason, never a skipped one.
            errors[scene.id] = failures[scene.id] = str(err)
            scene_rows.append(SceneMetrics(scene_id=scene.id, dependency=scene.dependency.value, success=False,
                                           unmet=0, out_steps=0, executable=False, over_selected=0,
                                           prerequisites_added=0))
            selection["expected"] += len(scene.goal_pairs)
            selection["missed"] += len(scene.goal_pairs)
            progress.advance(task)
            continue
        plan = result.global_plan or GlobalPlan(scene_id=scene.id, planner="failed", steps=[])
        report = result.report or CheckReport(
            scene_id=scene.id, step_count=0, unmet=[], goals=[], errors=[result.error or "no plan"], executable=False,
        )
        if result.error:
            errors[scene.id] = result.error
        ids = associate(result.observation, scene)
        scene_rows.append(scene_metrics(scene, plan, report, ids, selected=result.local_plans.plans))
        if not scene_rows[-1].success:
            first = report.unmet[0] if report.unmet else None
            failures[scene.id] = (
                f"{first.step} missing {', '.join(first.missing)}" if first is not None
                else "; ".join(report.errors[:1]) or
                (f"{scene_rows[-1].over_selected} pair(s) over-selected" if scene_rows[-1].over_selected
                 else "goals not met")
            )
        sel = selection_metrics(scene, result.local_plans.plans, ids)
        selection["expected"] += sel.correct + sel.missed
        selection["correct"] += sel.correct
        selection["missed"] += sel.missed
        selection["spurious"] += sel.spurious
        llm_pairs += sum(1 for lp in result.local_plans.plans if lp.attempts)
        llm_dead_pairs += sum(1 for lp in result.local_plans.plans
                              if lp.attempts and all(a.llm_failed for a in lp.attempts))
        finals = {p.pair_id: p for p in result.augmented.plans}
        for lp in result.local_plans.plans:
            try:
                pair_rows.append(pair_metrics(scene, lp, ids, final=finals.get(lp.pair_id)))
            except KeyError:
                pass  # a spuriously selected pair: counted by the selection metrics
        progress.advance(task)
    if llm_pairs and llm_dead_pairs == llm_pairs:
        progress.console.print(f"[bold red]warning:[/] {row} seed {seed}: the language model failed on every call of "
                               f"every one of {llm_pairs} pairs; this row measured the fallback, not the model")
    per_scene_success = [100.0 * s.success for s in scene_rows]
    return {
        "row": row,
        "perception_seed": seed,
        "scenes": len(scene_rows),
        "table2": table2(scene_rows),
        "table2_success_bootstrap_ci95": bootstrap_ci(per_scene_success),
        "table3": table3(pair_rows),
        "pair_selection": selection,
        "skipped_not_in_llm_cache": skipped,
        "errors": errors,
        "failures": failures,
        "llm_pairs": llm_pairs,
        "llm_failed_every_call_pairs": llm_dead_pairs,
        "wall_seconds": round(time.perf_counter() - started, 1),
    }


def summarise(runs: list[dict[str, object]]) -> dict[str, object]:
    """Mean and 95 % CI over seeds of the headline numbers of one row."""
    t2 = [r["table2"] for r in runs]
    t3 = [r["table3"] for r in runs]
    return {
        "seeds": [r["perception_seed"] for r in runs],
        "success_rate_global": seed_ci([float(t["success_rate_global"]) for t in t2]),  # type: ignore[index]
        "success_rate_independent": seed_ci([float(t["success_rate_independent"]) for t in t2]),  # type: ignore[index]
        "success_rate_dependent": seed_ci([float(t["success_rate_dependent"]) for t in t2]),  # type: ignore[index]
        "avg_unmet": seed_ci([float(t["avg_unmet"]) for t in t2]),  # type: ignore[index]
        "pairs_succeeded_pct": seed_ci([_ratio(str(t["pairs_succeeded"])) for t in t3]),  # type: ignore[index]
        "first_try_success_rate": seed_ci([float(t["first_try_success_rate"]) for t in t3]),  # type: ignore[index]
        "optimal_prune_rate": seed_ci([float(t["optimal_prune_rate"]) for t in t3]),  # type: ignore[index]
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma-separated, from {', '.join(ROWS)}")
    parser.add_argument("--seeds", default="0,1,2,3,4", help="perception seeds (comma-separated)")
    parser.add_argument("--c0-seeds", default=None, help="perception seeds for C0 (default: --seeds)")
    parser.add_argument("--llm", default=None, help="LLM backend/profile name (default: configured)")
    parser.add_argument("--perception", default="noisy-truth", choices=PERCEPTION_CHOICES,
                        help="stage P: the stand-in, or learned perception from pixels (and its variants)")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--covered", action="store_true",
                        help="only the scenes the committed LLM cache covers (its COVERAGE.json), for every row")
    parser.add_argument("--cache-dir", type=Path, default=None, help="stage cache (default: a fresh temp dir)")
    parser.add_argument("--replay", action="store_true",
                        help="LLM responses only from the response cache; scenes with a miss are skipped and counted")
    parser.add_argument("--out", type=Path, default=None, help="results JSON (default: results/planner_<suite>.json)")
    args = parser.parse_args(argv)
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    unknown = sorted(set(rows) - set(ROWS))
    if unknown:
        parser.error(f"unknown rows {', '.join(unknown)}; known: {', '.join(ROWS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    c0_seeds = [int(s) for s in args.c0_seeds.split(",")] if args.c0_seeds else seeds
    if args.replay:
        os.environ["PEGBOARD_LLM_CACHE_MODE"] = "replay"

    console = Console()
    scenes = list(load_suite(args.suite).scenes[: args.limit])
    if args.covered:
        coverage = json.loads((packaged_cache_dir() / "COVERAGE.json").read_text(encoding="utf-8"))
        # Coverage is per perception: learned perception's prompts are recorded as SUITE@learned.
        spec = args.suite if args.perception == "noisy-truth" else f"{args.suite}@{args.perception}"
        if spec not in coverage["suites"]:
            parser.error(f"the committed LLM cache covers {sorted(coverage['suites'])}, not {spec}")
        keep = set(coverage["suites"][spec])
        scenes = [s for s in scenes if s.id in keep]
    cache = StageCache(args.cache_dir or Path(tempfile.mkdtemp(prefix="pegboard-bench-planner-")))
    runs: dict[str, list[dict[str, object]]] = {}
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        console=console)
    with progress:
        for row in rows:
            for seed in (c0_seeds if row == "C0" else seeds):
                runs.setdefault(row, []).append(run_row(row, seed, scenes, cache, args.llm, progress,
                                                        args.perception))
    report = {
        "manifest": manifest({"suite": args.suite, "rows": rows, "scenes": [s.id for s in scenes], "llm": args.llm,
                              "replay": args.replay, "covered_only": args.covered,
                              "perception": args.perception},
                             {"perception": seeds, "perception_c0": c0_seeds, "bootstrap": BOOTSTRAP_SEED}),
        "suite": args.suite,
        "summary": {row: summarise(r) for row, r in runs.items()},
        "runs": runs,
        "table2_paper_c0": PAPER_C0_TABLE2,
        "table3_paper_c0": PAPER_C0_TABLE3,
    }
    out = args.out or RESULTS_DIR / f"planner_{args.suite}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(report, indent=1) + "\n")
    atomic_write_text(out.with_suffix(".md"), markdown(report))
    console.print(markdown(report))
    return 0


def _fmt(ci: dict[str, float | None]) -> str:
    if ci["mean"] is None:
        return "n/a"
    return f"{ci['mean']}" + (f" ± {ci['ci95_half_width']}" if ci["ci95_half_width"] is not None else "")


def markdown(r: dict) -> str:
    """The report as markdown tables (mean ± 95 % CI half-width over seeds; seed 0's full rows below)."""
    lines = [f"# Planner benchmark: {r['suite']}", "", "Produced by `benchmarks/bench_planner.py`. "
             "Mean ± 95 % CI half-width over perception seeds (no ± with one seed).", "",
             "| row | seeds | global success % | independent % | dependent % | avg unmet | stage-D pairs succeeded % "
             "| first-try % | optimal prune % |", "|---|---|---|---|---|---|---|---|---|"]
    for row, s in r["summary"].items():
        lines.append(f"| {row} | {len(s['seeds'])} | {_fmt(s['success_rate_global'])} | "
                     f"{_fmt(s['success_rate_independent'])} | {_fmt(s['success_rate_dependent'])} | "
                     f"{_fmt(s['avg_unmet'])} | {_fmt(s['pairs_succeeded_pct'])} | "
                     f"{_fmt(s['first_try_success_rate'])} | {_fmt(s['optimal_prune_rate'])} |")
    lines += ["", "| paper C0 | | 97.0 | 97.4 | 95.65 | 0.03 | 100 | 91.18 | 100 |", ""]
    for row, runs in r["runs"].items():
        first = runs[0]
        lines += [f"## {row}, perception seed {first['perception_seed']} ({first['scenes']} scenes)", "",
                  "Table II: " + json.dumps(first["table2"]),
                  f"(global success 95 % bootstrap CI over scenes: {first['table2_success_bootstrap_ci95']})", "",
                  "Table III: " + json.dumps(first["table3"]), "",
                  "Pair selection: " + json.dumps(first["pair_selection"]),
                  f"Skipped (LLM cache miss): {len(first['skipped_not_in_llm_cache'])}", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
