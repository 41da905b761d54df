"""Planner benchmark: the paper's Table II and Table III rows for C0 on bench100, beside the paper's numbers.

    .venv/bin/python benchmarks/bench_planner.py                 # C0 with the configured LLM (default: embedded)
    .venv/bin/python benchmarks/bench_planner.py --limit 10      # first 10 scenes
    .venv/bin/python benchmarks/bench_planner.py --llm openai    # any configured backend

Language-model responses come from the response cache (the committed bench100 cache makes the embedded run
instant); misses call the model and are added to the user cache. Stage outputs go to a fresh stage cache each
run, so the per-stage times measure planning itself. Interrupt with Ctrl-C and rerun with the same
``--cache-dir`` to resume: finished scenes replay from the stage cache.

Writes ``benchmarks/results/planner_<config>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.metrics import pair_metrics, scene_metrics, selection_metrics, table2, table3
from pegboard.evaluation.pipeline import Pipeline
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.io import atomic_write_text
from pegboard.llm import CacheMissError
from pegboard.model import CheckReport, GlobalPlan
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--llm", default=None, help="LLM backend/profile name (default: configured)")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--perception-seed", type=int, default=0)
    parser.add_argument("--cache-dir", type=Path, default=None, help="stage cache (default: a fresh temp dir)")
    parser.add_argument("--name", default="c0", help="name of this configuration in the results files")
    parser.add_argument(
        "--replay", action="store_true",
        help="LLM responses only from the response cache; scenes with a cache miss are skipped and counted",
    )
    args = parser.parse_args(argv)
    if args.replay:
        os.environ["PEGBOARD_LLM_CACHE_MODE"] = "replay"

    console = Console()
    scenes = load_suite(args.suite).scenes[: args.limit]
    config = c0_config(llm=args.llm, perception_seed=args.perception_seed)
    cache_root = args.cache_dir or Path(tempfile.mkdtemp(prefix="pegboard-bench-planner-"))
    pipeline = Pipeline(config, default_registry(), StageCache(cache_root))

    scene_rows, pair_rows, selection_rows = [], [], []
    stage_seconds: dict[str, list[float]] = {"P": [], "D": [], "S": [], "T": []}
    llm_seconds: list[float] = []
    calls_per_pair: list[int] = []
    tokens_per_pair: list[int] = []
    errors: dict[str, str] = {}
    skipped: list[str] = []
    progress = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    )
    started = time.perf_counter()
    with progress:
        task = progress.add_task("planning", total=len(scenes))
        for scene in scenes:
            progress.update(task, description=f"planning {scene.id}")
            try:
                result = pipeline.run(scene)
            except CacheMissError:
                skipped.append(scene.id)
                progress.advance(task)
                continue
            plan = result.global_plan or GlobalPlan(scene_id=scene.id, planner="failed", steps=[])
            report = result.report or CheckReport(
                scene_id=scene.id, step_count=0, unmet=[], goals=[], errors=[result.error or "no plan"],
                executable=False,
            )
            if result.error:
                errors[scene.id] = result.error
            scene_rows.append(scene_metrics(scene, plan, report))
            selection_rows.append(selection_metrics(scene, result.augmented.plans))
            scene_llm = 0.0
            for lp in result.augmented.plans:
                try:
                    pair_rows.append(pair_metrics(scene, lp))
                except KeyError:
                    pass  # a spuriously selected pair: counted by the selection metrics
                # Calls, tokens and seconds as recorded when each response was made (a replayed response keeps
                # its original cost); only live calls count against this run's stage-D time.
                calls_per_pair.append(sum(1 for a in lp.attempts if a.response is not None))
                tokens_per_pair.append(sum((a.prompt_tokens or 0) + (a.completion_tokens or 0) for a in lp.attempts))
                llm_seconds.append(sum(a.latency_s or 0.0 for a in lp.attempts))
                scene_llm += sum(a.latency_s or 0.0 for a in lp.attempts if not a.cached)
            for stage, seconds in result.seconds.items():
                if not result.replayed.get(stage):
                    # Stage D's time without the language model's own time: planning latency excluding LLM.
                    stage_seconds[stage].append(max(0.0, seconds - scene_llm) if stage == "D" else seconds)
            progress.advance(task)
    wall = time.perf_counter() - started

    t2, t3 = table2(scene_rows), table3(pair_rows)
    planning_ms = [
        1000 * (p + d + s + t)
        for p, d, s, t in zip(
            stage_seconds["P"], stage_seconds["D"], stage_seconds["S"], stage_seconds["T"], strict=False
        )
    ]
    selection = {
        "pairs_expected": sum(r.correct + r.missed for r in selection_rows),
        "pairs_selected_correctly": sum(r.correct for r in selection_rows),
        "pairs_missed": sum(r.missed for r in selection_rows),
        "pairs_spurious": sum(r.spurious for r in selection_rows),
    }
    cost = {
        "planning_ms_per_scene_median": round(statistics.median(planning_ms), 2) if planning_ms else None,
        "stage_ms_median": {k: round(1000 * statistics.median(v), 2) if v else None for k, v in stage_seconds.items()},
        "llm_calls_per_pair": round(statistics.mean(calls_per_pair), 2) if calls_per_pair else None,
        "llm_tokens_per_pair": round(statistics.mean(tokens_per_pair), 1) if tokens_per_pair else None,
        "llm_seconds_per_pair_recorded": round(statistics.mean(llm_seconds), 3) if llm_seconds else None,
        "wall_seconds": round(wall, 1),
    }
    report_json = {
        "suite": args.suite,
        "scenes": len(scenes) - len(skipped),
        "config": {s: config.choice(s).key_config() for s in ("P", "D", "S", "T")},
        "table2": t2,
        "table2_paper_c0": PAPER_C0_TABLE2,
        "table3": t3,
        "table3_paper_c0": PAPER_C0_TABLE3,
        "pair_selection": selection,
        "cost": cost,
        "errors": errors,
        "skipped_not_in_llm_cache": skipped,
        "stage_cache": str(cache_root),
    }
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS_DIR / f"planner_{args.name}.json", json.dumps(report_json, indent=2) + "\n")
    atomic_write_text(RESULTS_DIR / f"planner_{args.name}.md", _markdown(report_json))

    table = Table("metric", "pegboard", "paper C0", box=None)
    for key, value in t2.items():
        table.add_row(key, str(value), str(PAPER_C0_TABLE2.get(key, "")))
    for key, value in t3.items():
        table.add_row(key, str(value), str(PAPER_C0_TABLE3.get(key, "")))
    console.print(table)
    console.print(json.dumps({"pair_selection": selection, "cost": cost}, indent=1))
    return 0


def _markdown(r: dict) -> str:
    lines = [
        f"# Planner benchmark: {r['suite']} ({r['scenes']} scenes)",
        "",
        "Produced by `benchmarks/bench_planner.py`. Configuration: "
        + ", ".join(f"{k}={v['backend']}" for k, v in r["config"].items()),
        "",
        "| Table II | pegboard | paper C0 |",
        "|---|---|---|",
    ]
    lines += [f"| {k} | {v} | {r['table2_paper_c0'].get(k, '')} |" for k, v in r["table2"].items()]
    lines += ["", "| Table III | pegboard | paper C0 |", "|---|---|---|"]
    lines += [f"| {k} | {v} | {r['table3_paper_c0'].get(k, '')} |" for k, v in r["table3"].items()]
    lines += ["", "Pair selection: " + json.dumps(r["pair_selection"]), "", "Cost: " + json.dumps(r["cost"]), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
