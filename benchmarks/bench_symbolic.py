"""The symbolic upper bounds of a suite, on the true state (no perception, no language model):

- ``oracle``: the oracle's minimal global plan (:func:`pegboard.world.oracle.global_plan`), dry-run;
- ``topo_on_oracle_locals``: the oracle's minimal local plan of every pair the task needs (its goal pairs plus
  their prerequisite closure, :func:`pegboard.world.goals.prerequisite_closure`), merged by TOPO and dry-run.

The second row isolates the global stage: every local plan is right, so a failure is TOPO's. Usage::

    .venv/bin/python benchmarks/bench_symbolic.py --suite bench100
    .venv/bin/python benchmarks/bench_symbolic.py --suite stress

Writes ``benchmarks/results/symbolic_<suite>.json`` with a provenance manifest and one row per scene.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pegboard.io import atomic_write_text
from pegboard.model import Scene
from pegboard.planning.topo import merge
from pegboard.planning.topo.commands import oracle_local_plans
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.world import dry_run, initial_state, part_kinds
from pegboard.world.oracle import global_plan

RESULTS = Path(__file__).parent / "results"


def scene_row(scene: Scene) -> dict[str, object]:
    """Both rows for one scene: executability, step counts and wall times."""
    started = time.perf_counter()
    oracle = global_plan(scene)
    oracle_s = time.perf_counter() - started
    oracle_report = dry_run(scene, [s.step for s in oracle.steps])
    locals_ = oracle_local_plans(scene)
    started = time.perf_counter()
    merged = merge(locals_, initial_state(scene), part_kinds(scene), scene.id)
    topo_s = time.perf_counter() - started
    topo_report = dry_run(scene, [s.step for s in merged.plan.steps], gids=[s.gid for s in merged.plan.steps])
    return {
        "scene_id": scene.id,
        "pairs_needed": len(locals_),
        "prerequisites": len(locals_) - len(scene.goal_pairs),
        "oracle_executable": oracle_report.executable,
        "oracle_steps": len(oracle.steps),
        "oracle_s": round(oracle_s, 4),
        "topo_executable": topo_report.executable,
        "topo_steps": len(merged.plan.steps),
        "topo_s": round(topo_s, 4),
        "topo_unmet": [u.step + ": " + ", ".join(u.missing) for u in topo_report.unmet][:5],
    }


def summary(rows: list[dict[str, object]]) -> dict[str, object]:
    """Counts and means over the scenes."""
    def mean(key: str) -> float:
        return round(statistics.fmean(float(r[key]) for r in rows), 3)  # type: ignore[arg-type]

    return {
        "scenes": len(rows),
        "oracle_executable": sum(bool(r["oracle_executable"]) for r in rows),
        "oracle_steps_mean": mean("oracle_steps"),
        "oracle_s_mean": mean("oracle_s"),
        "oracle_s_max": max(float(r["oracle_s"]) for r in rows),  # type: ignore[arg-type]
        "topo_on_oracle_locals_executable": sum(bool(r["topo_executable"]) for r in rows),
        "topo_steps_mean": mean("topo_steps"),
        "topo_s_mean": mean("topo_s"),
        "topo_failures": [r["scene_id"] for r in rows if not r["topo_executable"]],
        "oracle_failures": [r["scene_id"] for r in rows if not r["oracle_executable"]],
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--out", type=Path, default=None, help="default: results/symbolic_<suite>.json")
    args = parser.parse_args(argv)
    scenes = load_suite(args.suite).scenes[: args.limit]
    rows: list[dict[str, object]] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns) as progress:
        task = progress.add_task(args.suite, total=len(scenes))
        for scene in scenes:
            rows.append(scene_row(scene))
            progress.advance(task)
    result = {"manifest": manifest({"suite": args.suite, "limit": args.limit}, {}), "summary": summary(rows),
              "scenes": rows}
    out = args.out or RESULTS / f"symbolic_{args.suite}.json"
    atomic_write_text(out, json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
