"""Baseline C1 (HTN on GTPyhop): success rate, plan length against the oracle, failures by reason, planning time.

    .venv/bin/python benchmarks/bench_htn.py                          # the dev suite
    .venv/bin/python benchmarks/bench_htn.py --suite train --limit 10
    .venv/bin/python benchmarks/bench_htn.py --scaling 5,10,20,50,100  # generated scenes of N pairs

Suite run: every scene gets the Observation of ``NoisyTruthPerception(profile="finetuned", seed=0)`` (built
outside the timing), :func:`pegboard.baselines.htn.plan_htn` plans it with the scene's instruction, and the plan is
dry-run on the truth after association (``associate`` + ``translate_global_plan`` + ``check_global_plan``). A scene
succeeds when that dry run calls the plan executable. A failure is counted by reason: the planner's failure code
when it found no plan, else ``dry_run:<token>`` for the first precondition the truth did not meet, or
``dry_run:goal_unmet`` when every step applied but a goal was not assembled (perception selected the wrong pair).
Plan length is compared with the oracle's minimal plan on the truth (``world.oracle.global_plan``) on the scenes
that succeeded. ``--observation oracle`` plans on the exact truth instead, which separates the methods' own
misses from perception's.

Scaling run: scenes of N pairs tiled from generated scenes of at most :data:`TILE_PAIRS` pairs (ids prefixed per
tile, as in ``bench_topo.py``; poses overlap, which symbolic planning never looks at), with the generator's
variants (stacking, misaligned holes, non-standard poses) and one distractor in the gripper, observed exactly
(``oracle_observation``, since tiles overlap and pose-based association could not tell them apart). Each size
is timed best of :data:`REPEATS` and its plan dry-run on the truth. A second regime, ``missed_rest``, drops one
perceived rests-on relation (the part below is still seen covered, nothing is seen on it) and times how long
the planner takes to refuse the scene (or to route around it with an identical part, when one exists).

Writes ``benchmarks/results/htn_<suite>.json`` (or ``htn_scaling.json``) with a provenance manifest.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter
from pathlib import Path

from pegboard.baselines.htn import DEFAULT_MAX_NODES, DEFAULT_MAX_SECONDS, HtnResult, plan_htn
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.io import atomic_write_text
from pegboard.model import CheckReport, Observation, Pair, Part, PartKind, Pose, Scene, Task, TaskMode
from pegboard.perception import NoisyTruthPerception
from pegboard.perception.oracle import oracle_observation
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.scenes.generator import SceneSpec, generate_scene
from pegboard.scenes.rename import renamed_parts
from pegboard.world import check_global_plan
from pegboard.world.oracle import OracleError, global_plan

RESULTS_DIR = Path(__file__).parent / "results"
PERCEPTION_SEED = 0
TILE_PAIRS = 10
REPEATS = 3
BASE_SEED = 4242
HELD_ID = "held_distractor"
SCALING_SIZES = (5, 10, 20, 50, 100)


def failure_reason(result: HtnResult, report: CheckReport | None) -> str | None:
    """The reason a scene failed (see the module docstring), or None when it succeeded."""
    if not result.success:
        return result.failure or "no_plan"
    assert report is not None
    if report.executable:
        return None
    if report.errors:
        return "dry_run:error"
    if report.unmet:
        return f"dry_run:{report.unmet[0].missing[0].split('(')[0]}"
    return "dry_run:goal_unmet"


def _summary(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "median": None, "max": None}
    return {"mean": statistics.fmean(values), "median": statistics.median(values), "max": max(values)}


def run_suite(
    suite: str, limit: int | None, max_seconds: float, max_nodes: int, *, observation: str = "noisy"
) -> dict[str, object]:
    """Plan every scene of ``suite`` (the first ``limit``) and score it on the truth; ``observation`` is
    ``noisy`` (NoisyTruthPerception, the comparison with C0) or ``oracle`` (the truth, to separate the methods'
    misses from perception's)."""
    scenes = load_suite(suite).scenes[:limit]
    perception = NoisyTruthPerception(profile="finetuned", seed=PERCEPTION_SEED)
    rows: list[dict[str, object]] = []
    for scene in scenes:
        obs = perception.observe(scene) if observation == "noisy" else oracle_observation(scene)
        result = plan_htn(obs, scene.task.instruction, max_seconds=max_seconds, max_nodes=max_nodes)
        report = None
        if result.plan is not None:
            report = check_global_plan(scene, translate_global_plan(result.plan, associate(obs, scene)))
        try:
            oracle_steps: int | None = len(global_plan(scene).steps)
        except OracleError:
            oracle_steps = None
        reason = failure_reason(result, report)
        rows.append({
            "scene": scene.id,
            "dependency": scene.dependency.value,
            "pairs": len(result.pairs),
            "success": reason is None,
            "planned": result.success,
            "failure": reason,
            "detail": result.reason if not result.success else (
                "; ".join(f"{u.step}: {', '.join(u.missing)}" for u in report.unmet) if report else None),
            "steps": len(result.plan.steps) if result.plan else None,
            "oracle_steps": oracle_steps,
            "unmet": report.unmet_count if report else None,
            "seconds": result.seconds,
            "nodes": result.nodes,
        })
        sys.stdout.write(
            f"{scene.id:>14} pairs={len(result.pairs):>2} {'OK  ' if reason is None else 'FAIL'} "
            f"steps={rows[-1]['steps']} oracle={oracle_steps} nodes={result.nodes:>6} "
            f"t={1000 * result.seconds:8.2f} ms {reason or ''}\n"
        )
    ok = [r for r in rows if r["success"]]
    ratios = [r["steps"] / r["oracle_steps"] for r in ok if r["oracle_steps"]]  # type: ignore[operator]
    extra = [r["steps"] - r["oracle_steps"] for r in ok if r["oracle_steps"] is not None]  # type: ignore[operator]
    by_dep = {
        dep: 100.0 * sum(1 for r in rows if r["dependency"] == dep and r["success"])
        / max(1, sum(1 for r in rows if r["dependency"] == dep))
        for dep in sorted({str(r["dependency"]) for r in rows})
    }
    return {
        "suite": suite,
        "scenes": len(rows),
        "success_rate": 100.0 * len(ok) / max(1, len(rows)),
        "success_rate_by_dependency": by_dep,
        "planned_rate": 100.0 * sum(1 for r in rows if r["planned"]) / max(1, len(rows)),
        "failures": dict(Counter(str(r["failure"]) for r in rows if not r["success"]).most_common()),
        "avg_steps": statistics.fmean([float(r["steps"]) for r in ok]) if ok else None,  # type: ignore[arg-type]
        "length_ratio_vs_oracle": _summary(ratios),
        "extra_steps_vs_oracle": _summary([float(e) for e in extra]),
        "optimal_rate": 100.0 * sum(1 for e in extra if e == 0) / max(1, len(extra)),
        "seconds_per_scene": _summary([float(r["seconds"]) for r in rows]),  # type: ignore[arg-type]
        "rows": rows,
    }


def _held_part() -> Part:
    cat = CATALOGUE["peg_square_S"]
    return Part(id=HELD_ID, kind=cat.kind, shape=cat.shape, size=cat.size, catalogue_id=cat.id,
                nominal_mm=cat.nominal_mm, pose=Pose(x_m=0.3, z_m=0.25), in_gripper=True)


def tiled_scene(n_pairs: int, *, seed: int = BASE_SEED) -> Scene:
    """A scene of ``n_pairs`` pairs tiled from generated scenes, plus a distractor in the gripper."""
    parts: list[Part] = []
    pairs: list[Pair] = []
    gripper: Part | None = None
    k = 0
    while len(pairs) < n_pairs:
        size = min(TILE_PAIRS, n_pairs - len(pairs))
        tile = generate_scene(SceneSpec(scene_id=f"tile{k}", n_pairs=size, holding_rate=0.0), seed + k)
        prefix = f"t{k}_"

        def rename(pid: str, prefix: str = prefix) -> str:
            return prefix + pid

        tile_parts, tile_pairs = renamed_parts(tile, rename, keep_gripper=False)
        parts += tile_parts
        pairs += [p.model_copy(update={"id": prefix + p.id}) for p in tile_pairs]
        gripper = next(p for p in tile.parts if p.kind is PartKind.GRIPPER)
        k += 1
    assert gripper is not None
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    return Scene(id=f"htn_scale{n_pairs}", seed=seed, parts=[*parts, _held_part(), gripper], pairs=pairs, task=task)


def missed_rest(scene: Scene, obs: Observation) -> Observation:
    """``obs`` with perception missing one rests-on relation onto a pair's part (the last such instance): the
    part below is still seen covered, but nothing is seen on it, so no plan uses that part."""
    parts = {part for pair in scene.pairs for part in (pair.male, pair.female)}
    victim = [i for i in obs.instances if i.rests_on in parts][-1]
    instances = [i.model_copy(update={"rests_on": None}) if i.id == victim.id else i for i in obs.instances]
    return obs.model_copy(update={"instances": instances})


def run_scaling(sizes: list[int], max_seconds: float, max_nodes: int) -> dict[str, object]:
    """Time the HTN on tiled scenes of each size (best of :data:`REPEATS`) and dry-run each plan on the truth.

    Two regimes: ``solvable`` (the exact observation) and ``missed_rest`` (one rests-on relation missed, see
    :func:`missed_rest`: mostly the time to refuse a scene without a plan).
    """
    rows: list[dict[str, object]] = []
    for regime in ("solvable", "missed_rest"):
        for n in sizes:
            scene = tiled_scene(n)
            obs = oracle_observation(scene)
            if regime == "missed_rest":
                obs = missed_rest(scene, obs)
            results = [plan_htn(obs, "assemble everything", max_seconds=max_seconds, max_nodes=max_nodes)
                       for _ in range(REPEATS)]
            best = min(results, key=lambda r: r.seconds)
            report = check_global_plan(scene, best.plan) if best.plan is not None else None
            reason = failure_reason(best, report)
            row: dict[str, object] = {
                "regime": regime,
                "pairs": n,
                "parts": len(scene.parts),
                "success": reason is None,
                "failure": reason,
                "steps": len(best.plan.steps) if best.plan else None,
                "nodes": best.nodes,
                "seconds": best.seconds,
                "ms_per_pair": 1000 * best.seconds / n,
            }
            rows.append(row)
            sys.stdout.write(
                f"{regime:>8} pairs={n:>4} parts={row['parts']:>4} {'OK  ' if reason is None else 'FAIL'} "
                f"steps={row['steps']} nodes={best.nodes:>7} t={1000 * best.seconds:9.2f} ms "
                f"({row['ms_per_pair']:.2f} ms/pair) {reason or ''}\n"
            )
    for regime in ("solvable", "missed_rest"):
        mine = [r for r in rows if r["regime"] == regime]
        base = float(mine[0]["seconds"]) if mine else 0.0  # type: ignore[arg-type]
        for row in mine:
            row["time_ratio_vs_smallest"] = float(row["seconds"]) / base if base else None  # type: ignore[arg-type]
    return {"sizes": sizes, "tile_pairs": TILE_PAIRS, "repeats": REPEATS, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    """Run the suite or the scaling benchmark and write its JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="dev", help="suite to plan (default: dev)")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--observation", choices=("noisy", "oracle"), default="noisy",
                        help="noisy: NoisyTruthPerception seed 0 (default); oracle: the exact truth")
    parser.add_argument("--scaling", type=str, default=None, help="comma-separated pair counts, e.g. 5,10,20,50,100")
    parser.add_argument("--max-seconds", type=float, default=DEFAULT_MAX_SECONDS)
    parser.add_argument("--max-nodes", type=int, default=DEFAULT_MAX_NODES)
    parser.add_argument("--json", type=Path, default=None, help="output path (default: benchmarks/results/htn_*.json)")
    args = parser.parse_args(argv)
    config = {"max_seconds": args.max_seconds, "max_nodes": args.max_nodes}
    if args.scaling:
        sizes = [int(x) for x in args.scaling.split(",") if x.strip()]
        if not sizes or min(sizes) <= 0:
            parser.error(f"--scaling needs positive pair counts, got {args.scaling!r}")
        result = run_scaling(sizes, args.max_seconds, args.max_nodes)
        out = args.json or RESULTS_DIR / "htn_scaling.json"
        seeds: dict[str, object] = {"generator_base_seed": BASE_SEED}
        config |= {"mode": "scaling", "observation": "oracle_observation", "held_distractor": True}
    else:
        result = run_suite(args.suite, args.limit, args.max_seconds, args.max_nodes, observation=args.observation)
        suffix = "" if args.observation == "noisy" else "_oracle_obs"
        out = args.json or RESULTS_DIR / f"htn_{args.suite}{suffix}.json"
        seeds = {"perception": PERCEPTION_SEED}
        config |= {"mode": "suite", "suite": args.suite, "limit": args.limit, "observation": (
            "NoisyTruthPerception(profile='finetuned')" if args.observation == "noisy" else "oracle_observation")}
        sys.stdout.write(
            f"C1 HTN on {args.suite}: success {result['success_rate']:.1f} % of {result['scenes']} "
            f"(planned {result['planned_rate']:.1f} %), failures {result['failures']}, "
            f"length/oracle {result['length_ratio_vs_oracle']}, s/scene {result['seconds_per_scene']}\n"
        )
    atomic_write_text(out, json.dumps({"manifest": manifest(config, seeds), **result}, indent=1) + "\n")
    sys.stdout.write(f"wrote {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
