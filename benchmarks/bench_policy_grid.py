"""Insertion policies side by side on one training recipe's held-out grid of ``pegboard/PegInsert-v0``.

Usage::

    python benchmarks/bench_policy_grid.py --recipe grasp --policy shipped=DEFAULT --policy grasp=/tmp/ppo_grasp \\
        --out benchmarks/results/policy_grid_grasp.json

Every policy (``NAME=DIR``; ``DEFAULT`` is the shipped policy) and pushing straight down run the same cases with
the same seeds (the recipe's :class:`~pegboard.execution.insertion.training.EvalGrid`, as ``train insertion``
evaluates a run), so a policy trained on one recipe can be compared with one trained on another.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from pegboard.execution.insertion.policy import shipped_policy_dir  # noqa: E402
from pegboard.execution.insertion.training import RECIPES, evaluate_on_grid, summarise  # noqa: E402
from pegboard.io import atomic_write_text  # noqa: E402
from pegboard.provenance import manifest  # noqa: E402


def main() -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recipe", default="grasp", help=f"whose grid: {', '.join(RECIPES)}")
    ap.add_argument("--policy", action="append", default=[], help="NAME=DIR (DIR may be DEFAULT: the shipped one)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.recipe not in RECIPES:
        print(f"error: --recipe {args.recipe!r}: one of {', '.join(RECIPES)}", file=sys.stderr)  # noqa: T201
        return 2
    actors: dict[str, Path | None] = {"push_down": None}
    for spec in args.policy:
        name, sep, where = spec.partition("=")
        if not sep or not name or name in actors:
            print(f"error: --policy {spec!r}: expected a new NAME=DIR", file=sys.stderr)  # noqa: T201
            return 2
        path = shipped_policy_dir() if where == "DEFAULT" else Path(where)
        if not (path / "policy.json").is_file():
            print(f"error: --policy {spec!r}: no policy.json in {path}", file=sys.stderr)  # noqa: T201
            return 2
        actors[name] = path
    grid = RECIPES[args.recipe].eval_grid
    t0 = time.perf_counter()
    records = evaluate_on_grid(actors, grid, workers=args.workers, progress=True)
    doc = {"recipe": args.recipe, "grid": grid.as_dict(), "cases": len(grid.cases()),
           "summary": {name: summarise(recs) for name, recs in records.items()},
           "wall_s": round(time.perf_counter() - t0, 1), "records": records,
           "manifest": manifest({"recipe": args.recipe, "policies": {k: str(v) for k, v in actors.items()}}, {})}
    atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc["summary"], indent=1))  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())
