"""JS-Trans on bench100: Table V metrics, the A3.2 feature ablation, and stages S+T end to end.

1. Table V: the shipped S0 checkpoint's micro/macro F1 and per-action TP/TN/FP/FN on every bench100 goal
   pair (perception seed 0, oracle labels), next to the paper's S0 row.
2. A3.2 (``--ablation``): the same training recipe with raw logit-difference features (S2), evaluated the
   same way. A3.1 (raw image embeddings) cannot run: the noisy-truth perception stand-in has no image encoder.
3. S+T: each pair's oracle plan stripped to its basic actions (what a perfect basic-action stage D would
   emit), augmented by the shipped JS-Trans, merged by TOPO against the *perceived* S0_init, dry-run on the
   true scene; reported as Table A4 columns, independent vs dependent, for T0 and every A4 variant.
   Perception names instances its own way: the oracle plans are translated to instance ids, and the merged
   plan back to scene ids, through the evaluation's association.

4. Supportive coverage (``--coverage``): per goal pair, the supportive needs the truth gives it (every link of the
   blocker chain above its male and female, a held part in its way, a misaligned female), and whether stage S
   covers each with an edit, or leaves it uncovered but says so in a ``FAIL:`` line of its report, or leaves
   it uncovered silently; under the stand-in perception (the system's) and the oracle perception.

Table V carries the argmax rule's row (JS-Trans's simplest replacement) on the same samples.

Usage::

    .venv/bin/python benchmarks/bench_jstrans.py [--ablation] [--coverage] [--suite NAME] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from pegboard.evaluation.association import associate, translate_local_plan, translate_step
from pegboard.model import BASIC_ACTIONS, ActionName, LocalPlan, Observation, Pair, Scene
from pegboard.perception import oracle_observation
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.augment.commands import PAPER_TABLE_V_S0
from pegboard.planning.augment.features import FeatureKind
from pegboard.planning.augment.network import load_shipped
from pegboard.planning.augment.pipeline import augment, augment_with_report
from pegboard.planning.augment.training import TrainConfig, evaluate, train
from pegboard.planning.topo import ABLATIONS, merge
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.world.checker import dry_run
from pegboard.world.goals import prerequisite_closure
from pegboard.world.oracle import OracleError, local_plan
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.state import initial_state
from pegboard.world.tokens import tok

PERCEPTION_SEED = 0


def basic_only(plan: LocalPlan) -> LocalPlan:
    """The oracle plan without its supportive steps (implicit chain over the remaining basic steps)."""
    return LocalPlan(pair_id=plan.pair_id, nodes=[n for n in plan.nodes if n.action in BASIC_ACTIONS])


def stages_s_and_t(suite: str = "bench100", variant: str = "T0") -> dict[str, object]:
    """Basic plans -> JS-Trans -> TOPO (one A4 variant) -> dry run, over a suite."""
    model = load_shipped()
    counts = {"independent": [0, 0], "dependent": [0, 0]}
    unmet = steps = inputs = 0
    aug_ms = topo_ms = 0.0
    failures: list[str] = []
    scenes = load_suite(suite).scenes
    for scene in scenes:
        obs = NoisyTruthPerception(seed=PERCEPTION_SEED).observe(scene)
        to_scene = associate(obs, scene)
        to_instance = {part: inst for inst, part in to_scene.items()}
        needed = prerequisite_closure(scene)  # stage D's role: the goal pairs and the prerequisites it adds
        plans = [translate_local_plan(basic_only(local_plan(scene, p)), to_instance) for p in needed]
        t0 = time.perf_counter()
        augmented = augment(plans, obs, model)
        t1 = time.perf_counter()
        result = merge(augmented, perceived_state(obs), perceived_kinds(obs), scene.id, ABLATIONS[variant])
        t2 = time.perf_counter()
        inputs += result.input_steps
        aug_ms += 1000 * (t1 - t0)
        topo_ms += 1000 * (t2 - t1)
        report = dry_run(scene, [translate_step(s.step, to_scene) for s in result.plan.steps],
                         gids=[s.gid for s in result.plan.steps])
        group = counts[scene.dependency.value]
        group[1] += 1
        group[0] += report.executable
        unmet += report.unmet_count
        steps += len(result.plan.steps)
        if not report.executable:
            failures.append(f"{scene.id}: " + "; ".join(f"{u.gid} {','.join(u.missing)}" for u in report.unmet[:3]))
    n = len(scenes)
    return {
        "success_rate": round(100 * (counts["independent"][0] + counts["dependent"][0]) / n, 2),
        "independent": f"{counts['independent'][0]}/{counts['independent'][1]}",
        "dependent": f"{counts['dependent'][0]}/{counts['dependent'][1]}",
        "avg_unmet": round(unmet / n, 3),
        "avg_steps": round(steps / n, 2),
        "reduction_ratio_pct": round(100 * (1 - steps / inputs), 2) if inputs else 0.0,
        "augment_ms_per_scene": round(aug_ms / n, 2),
        "topo_ms_per_scene": round(topo_ms / n, 2),
        "failures": failures,
    }


def true_needs(scene: Scene, pair: Pair, picks_male: bool) -> list[tuple[str, str]]:
    """The supportive needs the truth gives a pair, as (kind, step that covers it, in scene ids): a remove per
    link of the blocker chain above its male and female (not the male lying on its own female: its pick lifts
    it off), a release of a held part in its way (the pair's own male only when the pair needs the gripper
    first or its plan picks it again), an align of a misaligned female."""
    on_top: dict[str, list[str]] = {}
    for part in scene.parts:
        if part.rests_on:
            on_top.setdefault(part.rests_on, []).append(part.id)
    links: list[tuple[str, str]] = []
    frontier = [pair.male, pair.female]
    while frontier:
        lower = frontier.pop(0)
        for upper in sorted(on_top.get(lower, [])):
            if (lower, upper) != (pair.female, pair.male) and (lower, upper) not in links:
                links.append((lower, upper))
                frontier.append(upper)
    needs = [("remove", f"remove({lower}, blocker={upper})") for lower, upper in links]
    held = scene.held_part
    if held is not None and (held != pair.male or links or picks_male):
        needs.append(("release", f"release({held})"))
    if tok("misaligned", pair.female) in initial_state(scene):
        needs.append(("align", f"align({pair.female})"))
    return needs


def supportive_coverage(suite: str, perception: str) -> dict[str, object]:
    """How stage S (shipped JS-Trans) covers each true supportive need of every goal pair of a suite, on each
    pair's oracle plan stripped to basic actions (see the module docstring, item 4)."""
    model = load_shipped()
    counts = {"pairs": 0, "pairs_with_need": 0, "pairs_uncovered": 0, "pairs_uncovered_reported": 0,
              "pairs_uncovered_silent": 0, "pairs_lost_by_perception": 0, "pairs_without_oracle_plan": 0}
    by_kind: dict[str, dict[str, int]] = {}
    silent: list[str] = []
    for scene in load_suite(suite).scenes:
        obs: Observation = (oracle_observation(scene) if perception == "oracle"
                            else NoisyTruthPerception(seed=PERCEPTION_SEED).observe(scene))
        to_scene = associate(obs, scene)
        to_instance = {part: inst for inst, part in to_scene.items()}
        kept = [p for p in scene.goal_pairs if p.male in to_instance and p.female in to_instance]
        counts["pairs"] += len(scene.goal_pairs)
        counts["pairs_lost_by_perception"] += len(scene.goal_pairs) - len(kept)
        oracle: dict[str, LocalPlan] = {}
        for pair in kept:
            try:
                oracle[pair.id] = local_plan(scene, pair)
            except OracleError:
                counts["pairs_without_oracle_plan"] += 1
        kept = [p for p in kept if p.id in oracle]
        plans = [translate_local_plan(basic_only(oracle[p.id]), to_instance) for p in kept]
        augmented, report = augment_with_report(plans, obs, model)
        for pair, before, after in zip(kept, plans, augmented, strict=True):
            steps = [translate_step(n, to_scene).describe() for n in after.nodes]
            picks = any(n.action is ActionName.PICK and n.target == to_instance[pair.male] for n in before.nodes)
            needs = true_needs(scene, pair, picks)
            fail = [line for line in report.fail if f": {pair.id} " in line]
            missed = [(kind, step) for kind, step in needs if step not in steps]
            for kind, step in needs:
                row = by_kind.setdefault(kind, {"needs": 0, "edit": 0, "uncovered": 0})
                row["needs"] += 1
                row["edit" if step in steps else "uncovered"] += 1
            counts["pairs_with_need"] += bool(needs)
            if missed:
                counts["pairs_uncovered"] += 1
                counts["pairs_uncovered_reported" if fail else "pairs_uncovered_silent"] += 1
                if not fail:
                    silent.append(f"{scene.id}/{pair.id}: " + ", ".join(step for _, step in missed))
    return {"suite": suite, "perception": perception, **counts, "by_need": by_kind, "silent": silent}


def main(argv: list[str] | None = None) -> int:
    """Run and print the three reports (and optionally write JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ablation", action="store_true", help="also train and evaluate A3.2 (logit features)")
    parser.add_argument("--coverage", action="store_true", help="also report supportive-need coverage")
    parser.add_argument("--suite", type=str, default="bench100", help="suite for Table V, S+T and coverage")
    parser.add_argument("--json", type=str, default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    config = {"suite": args.suite, "ablation": args.ablation, "coverage": args.coverage}
    out: dict[str, object] = {
        "manifest": manifest(config, {"perception": PERCEPTION_SEED}),
        "table_v_s0": evaluate(load_shipped(), args.suite), "paper_s0": PAPER_TABLE_V_S0,
    }
    if args.ablation:
        out["table_v_s2_logits"] = evaluate(train(TrainConfig(feature_kind=FeatureKind.LOGITS)), args.suite)
    out["stages_s_t"] = {variant: stages_s_and_t(args.suite, variant) for variant in ABLATIONS}
    if args.coverage:
        out["coverage"] = {p: supportive_coverage(args.suite, p) for p in ("standin", "oracle")}
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
