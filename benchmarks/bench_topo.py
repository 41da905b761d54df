"""TOPO scaling: merge time and peak memory on scenes of 5, 20, 50, 100 and 200 pairs.

The scene generator places at most about 20 pairs in the UR3 workspace (``generate_scene`` raises
``GenerationError`` beyond that), so larger scenes are *tiled*: independent generated scenes of at most
:data:`TILE_PAIRS` pairs whose part and pair ids are prefixed per tile and merged into one scene (poses
overlap, which TOPO never looks at). Two regimes are timed:

- ``free``: the gripper starts empty, so no cross-pair edge exists and safeguard (i) chains the pairs;
- ``held``: one distractor starts in the gripper, so every pair's local plan releases it and every pair's
  terminal projects ``gripper_free`` onto every other pair (the quadratic worst case of Algorithm 4,
  resolved in input order, then pruned).

Local plans are the oracle's (computed per tile, outside the timing). Each TOPO run is timed over
:data:`REPEATS` repetitions (best of), and peak memory is measured with ``tracemalloc`` on a separate run.
Every merged plan is dry-run on the true scene.

Two baselines are timed in the same run on the same local plans, so the figures that matter are ratios that
do not depend on the machine: ``concat`` (the naive merger: the local plans concatenated in input order, then
one dry run of the result, which is what any planner that checks its output pays at least) and ``kahn``
(TOPO with cross-pair inference, pruning and staging all off: a plain Kahn sort of the union of the local
chains, i.e. the cost of the graph machinery without the token reasoning). Usage::

    .venv/bin/python benchmarks/bench_topo.py [--sizes 5 20 50 100 200] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import tracemalloc
from collections.abc import Callable
from typing import TypeVar

from pegboard.model import LocalPlan, Pair, Part, PartKind, Pose, Scene, Task, TaskMode
from pegboard.planning.topo import TopoConfig, merge
from pegboard.provenance import manifest
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.scenes.generator import SceneSpec, generate_scene
from pegboard.scenes.rename import renamed_parts
from pegboard.world.checker import dry_run
from pegboard.world.oracle import local_plan
from pegboard.world.state import initial_state, part_kinds

LOG = logging.getLogger("bench_topo")

SIZES = (5, 20, 50, 100, 200)
TILE_PAIRS = 10
REPEATS = 5
BASE_SEED = 4242
HELD_ID = "held_distractor"


def _held_part() -> Part:
    cat = CATALOGUE["peg_square_S"]
    return Part(id=HELD_ID, kind=cat.kind, shape=cat.shape, size=cat.size, catalogue_id=cat.id,
                nominal_mm=cat.nominal_mm, pose=Pose(x_m=0.3, z_m=0.25), in_gripper=True)


def _tile(k: int, size: int, *, held: bool, seed: int) -> Scene:
    """Generated tile ``k`` with ids prefixed ``t<k>_`` (and the shared held distractor if ``held``)."""
    tile = generate_scene(SceneSpec(scene_id=f"tile{k}", n_pairs=size, holding_rate=0.0), seed + k)
    prefix = f"t{k}_"
    parts, pairs = renamed_parts(tile, lambda pid: prefix + pid, keep_gripper=False)
    pairs = [p.model_copy(update={"id": prefix + p.id}) for p in pairs]
    if held:
        parts.append(_held_part())
    gripper = next(p for p in tile.parts if p.kind is PartKind.GRIPPER)
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    return Scene(id=f"tile{k}", seed=tile.seed, parts=[*parts, gripper], pairs=pairs, task=task)


def tiled_scene(n_pairs: int, *, held: bool, seed: int = BASE_SEED) -> tuple[Scene, list[LocalPlan]]:
    """An independent scene of ``n_pairs`` pairs built from generated tiles, and its oracle local plans.

    Tiles share no part (only the gripper and, if ``held``, the distractor in it), so a pair's oracle local
    plan computed on its tile is its oracle local plan in the merged scene; computing it per tile keeps the
    oracle's search small.
    """
    parts: list[Part] = []
    pairs: list[Pair] = []
    plans: list[LocalPlan] = []
    k = 0
    while len(pairs) < n_pairs:
        tile = _tile(k, min(TILE_PAIRS, n_pairs - len(pairs)), held=held, seed=seed)
        plans += [local_plan(tile, p) for p in tile.goal_pairs]
        parts += [p for p in tile.parts if p.kind is not PartKind.GRIPPER and p.id != HELD_ID]
        pairs += tile.pairs
        gripper = tile.parts[-1]
        k += 1
    if held:
        parts.append(_held_part())
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    scene = Scene(id=f"scale{n_pairs}{'_held' if held else ''}", seed=seed, parts=[*parts, gripper], pairs=pairs,
                  task=task)
    return scene, plans


T = TypeVar("T")

KAHN = TopoConfig(cross=False, prune=False, staged=False, protect_initial=False, planner="kahn")
"""The graph-only baseline: no token reasoning, no pruning, one FIFO Kahn sort."""


def _best_of(fn: Callable[[], T]) -> tuple[float, T]:
    """Best wall time of :data:`REPEATS` calls, and the last call's value."""
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    return best, value


def measure(scene: Scene, plans: list[LocalPlan]) -> dict[str, object]:
    """Best-of times (TOPO and both baselines), tracemalloc peak, graph sizes and the dry-run verdict."""
    s0, kinds = initial_state(scene), part_kinds(scene)
    best, result = _best_of(lambda: merge(plans, s0, kinds, scene.id))
    concat = [step for lp in plans for step in lp.topological_order()]
    concat_s, concat_report = _best_of(lambda: dry_run(scene, concat))
    kahn_s, _ = _best_of(lambda: merge(plans, s0, kinds, scene.id, KAHN))
    tracemalloc.start()
    merge(plans, s0, kinds, scene.id)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    report = dry_run(scene, [s.step for s in result.plan.steps])
    return {
        "pairs": len(plans),
        "nodes": result.input_steps,
        "cross_edges": len(result.cross.edges),
        "rejected": len(result.cross.rejected),
        "sequential_edges": len(result.cross.sequential),
        "removed_nodes": len(result.pruning.removed_nodes),
        "steps": len(result.plan.steps),
        "time_ms": round(1000 * best, 2),
        "concat_ms": round(1000 * concat_s, 2),
        "kahn_ms": round(1000 * kahn_s, 2),
        "ratio_vs_concat": round(best / concat_s, 2),
        "ratio_vs_kahn": round(best / kahn_s, 2),
        "concat_executable": concat_report.executable,
        "peak_mib": round(peak / 2**20, 3),
        "executable": report.executable,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table (and optionally write JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--json", type=str, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rows: list[dict[str, object]] = []
    for held in (False, True):
        for n in args.sizes:
            scene, plans = tiled_scene(n, held=held)
            row = {"regime": "held" if held else "free", **measure(scene, plans)}
            rows.append(row)
            sys.stdout.write(
                f"{row['regime']:>4} pairs={row['pairs']:>4} nodes={row['nodes']:>5} cross={row['cross_edges']:>6} "
                f"removed={row['removed_nodes']:>4} time={row['time_ms']:>9.2f} ms "
                f"(x{row['ratio_vs_concat']} concat+dry-run, x{row['ratio_vs_kahn']} kahn) "
                f"peak={row['peak_mib']:>7.3f} MiB executable={row['executable']} "
                f"concat executable={row['concat_executable']}\n"
            )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"manifest": manifest({"sizes": args.sizes}, {}), "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
