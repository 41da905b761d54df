"""Baseline C2 (PDDL + Fast Downward through unified-planning): Table II-style success, lengths, validator agreement,
planning time, and scaling on generated scenes of many pairs.

Per scene of a suite (default ``dev``): the Observation comes from ``NoisyTruthPerception(profile="finetuned",
seed=0)`` (``--perception oracle``: the exact truth), the instruction is the scene's own task, and C2 plans it in
four configurations: ``astar-lmcut`` and ``lama-first`` on the complete model, and both on the paper-style model
(``variant="paper"``, no cross-pair stacking; see :mod:`pegboard.baselines.pddl`). Every plan is

- validated by unified-planning's plan validator on the generated problem (``valid_up``);
- dry-run by pegboard's checker on the *same* initial state the problem was built from, in perception's ids,
  with the problem's exact goal (``dry_model``): the two must agree, and every disagreement is listed;
- translated to scene ids by data association and dry-run on the true scene (``executable``: Table II's success).

Plan length is compared with the oracle's minimal plan (:func:`pegboard.world.oracle.global_plan`). Times are wall
seconds of the whole call (model building, compilation, Fast Downward's translator and search, plan parsing) and
Fast Downward's own search time from its log.

``--scaling 5,10,20,50,100`` also times both engines on scenes of N pairs tiled from generated scenes (as in
``benchmarks/bench_topo.py``: tiles of at most 10 pairs with prefixed ids, merged), planned from the truth with the
exact goal pairs, with a per-call timeout, to record where search explodes. Usage::

    .venv/bin/python benchmarks/bench_pddl.py [--suite dev] [--perception noisy|oracle] [--timeout 30]
        [--scaling 5,10,20,50,100] [--scale-timeout 60] [--json benchmarks/results/pddl_dev.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pegboard.baselines.pddl import (
    DEFAULT_TIMEOUT_S,
    ENGINES,
    VARIANTS,
    PddlInputError,
    PddlModel,
    build_problem,
    model_for,
    plan_pddl,
    solve_model,
    steps_from_up_plan,
    up_plan_from_steps,
    validate,
)
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.model import Observation, Pair, Part, PartKind, PlanStep, Scene, Task, TaskMode
from pegboard.perception import NoisyTruthPerception
from pegboard.perception.oracle import oracle_observation
from pegboard.provenance import manifest
from pegboard.scenes.generator import SceneSpec, generate_scene
from pegboard.scenes.rename import renamed_parts
from pegboard.scenes.suites import load_suite
from pegboard.world.checker import check_global_plan, simulate
from pegboard.world.oracle import OracleError, global_plan
from pegboard.world.state import initial_state, part_kinds
from pegboard.world.tokens import tok

LOG = logging.getLogger("bench_pddl")

PERCEPTION_SEED = 0
"""Seed of the noisy-truth perception stand-in."""
TILE_PAIRS = 10
"""Most pairs per generated tile of a scaling scene (as bench_topo)."""
SCALING_SEED = 4242
"""Base seed of the scaling tiles (tile k uses seed + k, as bench_topo)."""
DEFAULT_SCALE_TIMEOUT_S = 60.0
"""Per-call timeout of a scaling run, seconds."""
DEFAULT_VALIDATE_MAX_PAIRS = 50
"""Largest scaling scene whose plan is validated: unified-planning's validator evaluates the guard's quantifiers
over every part at every step; a 100-pair run (plan, dry run, validation) did not finish in ten minutes."""
CONFIGS: tuple[tuple[str, str], ...] = tuple((e, v) for v in VARIANTS for e in ENGINES)
"""(engine, variant) pairs run per scene."""
MUTATED_CONFIG = "lama-first/complete"
"""The configuration whose plans are also mutated to cross-check the validator against the dry run."""
DEFAULT_MUTATIONS = 4
"""Mutated plans per scene (each costs one validator call, about a second on a 30-step plan)."""


def observe(scene: Scene, perception: str) -> Observation:
    """The Observation C2 plans from."""
    if perception == "oracle":
        return oracle_observation(scene)
    return NoisyTruthPerception(profile="finetuned", seed=PERCEPTION_SEED).observe(scene)


def dry_run_on_model(model: PddlModel, steps: Sequence[PlanStep]) -> tuple[bool, list[str]]:
    """pegboard's dry run of ``steps`` on the model's own initial state and exact goal: (ok, problems)."""
    trace = simulate(steps, model.state, dict(model.kinds))
    problems = [f"step {o.index}: {o.error}" for o in trace if o.error]
    problems += [f"step {o.index} {o.step.describe()}: unmet {', '.join(o.missing)}" for o in trace if o.missing]
    final = trace.final_state
    problems += [f"goal {p.id} unmet" for p in model.goals if tok("inserted", p.male, p.female) not in final]
    return not problems, problems


def mutants(steps: Sequence[PlanStep], count: int) -> list[tuple[str, list[PlanStep]]]:
    """Up to ``count`` deterministic variants of a plan: evenly spaced single steps dropped, and adjacent steps
    swapped, so both checkers see plans that break a precondition or the guard somewhere in the middle."""
    n = len(steps)
    if n < 2:
        return []
    out: list[tuple[str, list[PlanStep]]] = []
    for k in range(count):
        i = (k * n) // count
        if k % 2 == 0:
            out.append((f"drop {i}", [s for j, s in enumerate(steps) if j != i]))
        else:
            i = min(i, n - 2)
            swapped = list(steps)
            swapped[i], swapped[i + 1] = swapped[i + 1], swapped[i]
            out.append((f"swap {i}", swapped))
    return out


def mutation_agreement(model: PddlModel, steps: Sequence[PlanStep], count: int) -> dict[str, Any]:
    """unified-planning's validator vs pegboard's dry run (same initial state, same goal) on mutated plans."""
    agree = 0
    valid = 0
    disagreements: list[str] = []
    cases = mutants(steps, count)
    for label, mutated in cases:
        try:
            up_ok, _ = validate(model, up_plan_from_steps(mutated, model))
        except PddlInputError:
            # Not even expressible as a plan of the problem (align with nothing held binds no ?m): invalid.
            up_ok = False
        dry_ok, problems = dry_run_on_model(model, mutated)
        valid += up_ok
        if up_ok == dry_ok:
            agree += 1
        else:
            disagreements.append(f"{label}: up={up_ok} dry_run={dry_ok} {problems[:2]}")
    return {"cases": len(cases), "agree": agree, "valid_up": valid, "disagreements": disagreements}


def run_scene(scene: Scene, perception: str, timeout_s: float, mutations: int = 0) -> dict[str, Any]:
    """Every configuration on one scene."""
    obs = observe(scene, perception)
    mapping = associate(obs, scene)
    try:
        oracle_len: int | None = len(global_plan(scene).steps)
    except OracleError:
        oracle_len = None
    pair_of = {pid: p.id for p in scene.pairs for pid in (p.male, p.female)}
    stacked = [(t.args[0], t.args[1]) for t in initial_state(scene) if t.key == "on"]
    row: dict[str, Any] = {
        "scene": scene.id, "oracle_len": oracle_len, "on_facts": len(stacked),
        # The paper variant drops every on(x, y); it claims these are all cross-pair: count the exceptions.
        "intra_pair_on_facts": sum(1 for a, b in stacked if a in pair_of and pair_of.get(b) == pair_of[a]),
        "runs": {},
    }
    for engine, variant in CONFIGS:
        key = f"{engine}/{variant}"
        try:
            result = plan_pddl(obs, scene.task.instruction, engine=engine, timeout_s=timeout_s, variant=variant)
        except PddlInputError as err:
            row["runs"][key] = {"status": "INPUT_ERROR", "error": str(err), "executable": False}
            continue
        run: dict[str, Any] = {
            "status": result.status, "solved": result.solved, "valid_up": result.valid,
            "validation_reason": result.validation_reason, "search_s": result.search_s,
            "total_s": round(result.total_s, 4), "validate_s": round(result.validate_s, 4),
            "length": len(result.plan.steps) if result.plan else None,
        }
        if result.plan is not None:
            model = model_for(obs, instruction=scene.task.instruction, variant=variant)
            ok, problems = dry_run_on_model(model, [s.step for s in result.plan.steps])
            run["dry_model"] = ok
            run["dry_model_problems"] = problems[:5]
            report = check_global_plan(scene, translate_global_plan(result.plan, mapping))
            run["executable"] = report.executable
            run["truth_unmet"] = [f"{u.step}: {', '.join(u.missing)}" for u in report.unmet][:3]
            run["truth_errors"] = report.errors[:3]
            if key == MUTATED_CONFIG and mutations:
                run["mutations"] = mutation_agreement(model, [s.step for s in result.plan.steps], mutations)
        else:
            run["executable"] = False
        row["runs"][key] = run
    return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Success, length, agreement and time per configuration."""
    out: dict[str, Any] = {}
    for engine, variant in CONFIGS:
        key = f"{engine}/{variant}"
        runs = [(r, r["runs"][key]) for r in rows]
        planned = [(r, x) for r, x in runs if x.get("length") is not None]
        both = [x for _, x in planned if x.get("valid_up") is not None and x.get("dry_model") is not None]
        ratios = [x["length"] / r["oracle_len"] for r, x in planned if x["executable"] and r["oracle_len"]]
        extra = [x["length"] - r["oracle_len"] for r, x in planned if x["executable"] and r["oracle_len"]]
        totals = [x["total_s"] for _, x in runs if "total_s" in x]
        mutated = [x["mutations"] for _, x in runs if "mutations" in x]
        searches = [x["search_s"] for _, x in runs if x.get("search_s") is not None]
        out[key] = {
            "scenes": len(runs),
            "success_rate": round(sum(bool(x["executable"]) for _, x in runs) / max(len(runs), 1), 4),
            "solved": sum(bool(x.get("solved")) for _, x in runs),
            "statuses": {s: sum(1 for _, x in runs if x["status"] == s)
                         for s in sorted({x["status"] for _, x in runs})},
            "validator_valid": sum(1 for x in both if x["valid_up"]),
            "agree_up_vs_dry_run": sum(1 for x in both if x["valid_up"] == x["dry_model"]),
            "disagree_up_vs_dry_run": [r["scene"] for r, x in planned
                                       if x.get("valid_up") is not None and x["valid_up"] != x.get("dry_model")],
            "mean_length_ratio_vs_oracle": round(statistics.fmean(ratios), 4) if ratios else None,
            "mean_extra_steps_vs_oracle": round(statistics.fmean(extra), 3) if extra else None,
            "optimal_length_count": sum(1 for e in extra if e == 0),
            "mutation_cases": sum(m["cases"] for m in mutated),
            "mutation_agree": sum(m["agree"] for m in mutated),
            "mutation_valid_up": sum(m["valid_up"] for m in mutated),
            "mutation_disagreements": [d for m in mutated for d in m["disagreements"]],
            "median_total_s": round(statistics.median(totals), 4) if totals else None,
            "mean_total_s": round(statistics.fmean(totals), 4) if totals else None,
            "median_search_s": round(statistics.median(searches), 5) if searches else None,
            "max_search_s": max(searches) if searches else None,
        }
    return out


# ------------------------------------------------------------------------------------------------- scaling


def _tile(k: int, size: int) -> Scene:
    tile = generate_scene(SceneSpec(scene_id=f"tile{k}", n_pairs=size, holding_rate=0.0), SCALING_SEED + k)
    prefix = f"t{k}_"
    parts, pairs = renamed_parts(tile, lambda pid: prefix + pid, keep_gripper=True)
    pairs = [p.model_copy(update={"id": prefix + p.id}) for p in pairs]
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    return Scene(id=f"tile{k}", seed=tile.seed, parts=parts, pairs=pairs, task=task)


def tiled_scene(n_pairs: int) -> Scene:
    """A scene of ``n_pairs`` pairs (every pair a goal) tiled from generated scenes that share only the gripper."""
    parts: list[Part] = []
    pairs: list[Pair] = []
    gripper: Part | None = None
    k = 0
    while len(pairs) < n_pairs:
        tile = _tile(k, min(TILE_PAIRS, n_pairs - len(pairs)))
        parts += [p for p in tile.parts if p.kind is not PartKind.GRIPPER]
        gripper = next(p for p in tile.parts if p.kind is PartKind.GRIPPER)
        pairs += tile.pairs
        k += 1
    assert gripper is not None
    task = Task(instruction="assemble everything", mode=TaskMode.MACRO, selected_pairs=[p.id for p in pairs])
    return Scene(id=f"scale{n_pairs}", seed=SCALING_SEED, parts=[*parts, gripper], pairs=pairs, task=task)


def run_scaling(sizes: Sequence[int], timeout_s: float, validate_max_pairs: int = DEFAULT_VALIDATE_MAX_PAIRS
                ) -> list[dict[str, Any]]:
    """Both engines (complete model, exact goal pairs, from the truth) on tiled scenes of each size; plans of
    scenes above ``validate_max_pairs`` pairs are dry-run but not validated (the validator is the slow part)."""
    rows: list[dict[str, Any]] = []
    exploded: set[str] = set()
    for n in sizes:
        scene = tiled_scene(n)
        state = initial_state(scene)
        t0 = time.perf_counter()
        model = build_problem(state, part_kinds(scene), scene.goal_pairs, name=scene.id)
        build_s = time.perf_counter() - t0
        stacked = sum(1 for t in state if t.key == "on")
        for engine in ENGINES:
            row: dict[str, Any] = {"pairs": n, "parts": len(model.kinds), "on_facts": stacked, "engine": engine,
                                   "build_s": round(build_s, 4)}
            if engine in exploded:
                row.update(status="SKIPPED (timed out at a smaller size)")
                rows.append(row)
                continue
            t0 = time.perf_counter()
            plan, status, search_s = solve_model(model, engine=engine, timeout_s=timeout_s)
            row.update(status=status, search_s=search_s, solve_s=round(time.perf_counter() - t0, 4),
                       length=len(plan.actions) if plan else None)
            if plan is not None:
                steps = steps_from_up_plan(plan, model)
                t0 = time.perf_counter()
                row["dry_run_truth"] = check_global_plan(scene, _as_global(scene, steps)).executable
                row["dry_run_s"] = round(time.perf_counter() - t0, 4)
                if n <= validate_max_pairs:
                    t0 = time.perf_counter()
                    row["valid_up"], _ = validate(model, plan)
                    row["validate_s"] = round(time.perf_counter() - t0, 4)
                else:
                    row["valid_up"] = f"not run (> {validate_max_pairs} pairs)"
            else:
                exploded.add(engine)
            rows.append(row)
            sys.stdout.write(f"scale n={n:>3} {engine:<12} {status:<20} solve={row['solve_s']:>8.2f}s "
                             f"search={search_s} len={row['length']} validate={row.get('validate_s')}s "
                             f"valid={row.get('valid_up')} dry_run={row.get('dry_run_truth')}\n")
            sys.stdout.flush()
    return rows


def _as_global(scene: Scene, steps: Sequence[PlanStep]) -> Any:
    from pegboard.baselines.pddl import global_plan_of

    return global_plan_of(steps, scene.goal_pairs, scene_id=scene.id, planner="c2")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print a summary and write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="dev")
    parser.add_argument("--perception", choices=("noisy", "oracle"), default="noisy")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="per planner call, seconds")
    parser.add_argument("--limit", type=int, default=None, help="first N scenes only")
    parser.add_argument("--scaling", type=str, default=None, help="comma-separated pair counts, e.g. 5,10,20")
    parser.add_argument("--scale-timeout", type=float, default=DEFAULT_SCALE_TIMEOUT_S)
    parser.add_argument("--mutations", type=int, default=DEFAULT_MUTATIONS,
                        help=f"mutated plans per scene to cross-check the validator ({MUTATED_CONFIG})")
    parser.add_argument("--scale-validate-max-pairs", type=int, default=DEFAULT_VALIDATE_MAX_PAIRS)
    parser.add_argument("--skip-suite", action="store_true", help="only the scaling run")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rows: list[dict[str, Any]] = []
    if not args.skip_suite:
        scenes = load_suite(args.suite).scenes[: args.limit]
        for scene in scenes:
            row = run_scene(scene, args.perception, args.timeout, args.mutations)
            rows.append(row)
            cells = " ".join(f"{k}={'OK' if v['executable'] else 'x'}({v.get('length')})"
                             for k, v in row["runs"].items())
            sys.stdout.write(f"{scene.id:<14} oracle={row['oracle_len']} {cells}\n")
            sys.stdout.flush()
    summary = summarise(rows) if rows else {}
    for key, val in summary.items():
        sys.stdout.write(f"{key:<24} success={val['success_rate']:.3f} agree={val['agree_up_vs_dry_run']} "
                         f"disagree={val['disagree_up_vs_dry_run']} len_ratio={val['mean_length_ratio_vs_oracle']} "
                         f"median_total={val['median_total_s']}s median_search={val['median_search_s']}s\n")
    sizes = [int(x) for x in args.scaling.split(",")] if args.scaling else []
    scaling = run_scaling(sizes, args.scale_timeout, args.scale_validate_max_pairs) if sizes else []
    if args.json:
        config = {"suite": args.suite, "mutations": args.mutations, "perception": args.perception,
                  "timeout_s": args.timeout,
                  "limit": args.limit, "scaling": sizes, "scale_timeout_s": args.scale_timeout,
                  "scale_validate_max_pairs": args.scale_validate_max_pairs,
                  "configs": [f"{e}/{v}" for e, v in CONFIGS]}
        seeds = {"perception": PERCEPTION_SEED, "scaling": SCALING_SEED}
        payload = {"manifest": manifest(config, seeds), "summary": summary, "scenes": rows, "scaling": scaling}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
