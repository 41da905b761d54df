"""The perception contract on a suite: perceived state against the truth after association, relation errors,
pair selection against the goal classes, and shuffle invariance of pair selection.

    .venv/bin/python benchmarks/bench_perception_contract.py [--suite bench100] [--profile finetuned] [--seed 0]

The stand-in names instances its own way, so every comparison with the truth goes through
``pegboard.evaluation.association.associate`` (evaluation side only). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import random

from pegboard.evaluation.association import associate, translate_state
from pegboard.evaluation.metrics import selection_metrics
from pegboard.model import LocalPlan, Observation, Scene
from pegboard.perception import NoisyTruthPerception
from pegboard.perception.standin import relation_miss_rate
from pegboard.planning.decompose.pairs import PairSelectionError, select_pairs
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.world import initial_state, perceived_state

SHUFFLES_PER_SCENE = 3
"""Shuffled-and-renamed copies of each observation checked for pair-selection invariance."""


def _relations(obs: Observation, scene: Scene, ids: dict[str, str]) -> dict[str, set[tuple[str, str]]]:
    def rel(attr: str) -> set[tuple[str, str]]:
        return {(ids.get(i.id, i.id), ids.get(getattr(i, attr), getattr(i, attr))) for i in obs.instances
                if getattr(i, attr)}

    return {"rests_on": rel("rests_on"), "mounted_on": rel("mounted_on")}


def _shuffled(obs: Observation, rng: random.Random) -> tuple[Observation, dict[str, str]]:
    order = list(obs.instances)
    rng.shuffle(order)
    names = [f"r{n:03d}" for n in range(len(order))]
    rng.shuffle(names)
    rename = {inst.id: name for inst, name in zip(order, names, strict=True)}
    instances = [
        i.model_copy(update={"id": rename[i.id], "rests_on": rename.get(i.rests_on or ""),
                             "mounted_on": rename.get(i.mounted_on or "")})
        for i in order
    ]
    return obs.model_copy(update={"instances": instances}), rename


def main() -> None:
    """Print the figures as JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--profile", default="finetuned")
    parser.add_argument("--seed", type=int, default=0, help="perception seed")
    args = parser.parse_args()
    scenes = load_suite(args.suite).scenes
    perception = NoisyTruthPerception(profile=args.profile, seed=args.seed)
    rng = random.Random(args.seed)
    state_equal = complete_assoc = 0
    counts = {f"{rel}_{kind}": 0 for rel in ("rests_on", "mounted_on") for kind in ("true", "missed", "spurious")}
    selected = correct = goals = scenes_exact = selection_errors = 0
    shuffle_changed = shuffle_checked = 0
    for scene in scenes:
        obs = perception.observe(scene)
        ids = associate(obs, scene)
        complete_assoc += len(ids) == len(scene.parts)
        state_equal += translate_state(perceived_state(obs), ids) == initial_state(scene)
        seen = _relations(obs, scene, ids)
        truth = {"rests_on": {(p.id, p.rests_on) for p in scene.parts if p.rests_on},
                 "mounted_on": {(p.id, p.mounted_on) for p in scene.parts if p.mounted_on}}
        for rel in ("rests_on", "mounted_on"):
            counts[f"{rel}_true"] += len(truth[rel])
            counts[f"{rel}_missed"] += len(truth[rel] - seen[rel])
            counts[f"{rel}_spurious"] += len(seen[rel] - truth[rel])
        goals += len(scene.goal_pairs)
        try:
            pairs = select_pairs(obs, scene.task.instruction)
        except PairSelectionError:
            selection_errors += 1
            continue
        plans = [LocalPlan(pair_id=p.id, male=p.male, female=p.female, nodes=[]) for p in pairs]
        row = selection_metrics(scene, plans, ids)
        selected += row.selected
        correct += row.correct
        scenes_exact += row.missed == 0 and row.spurious == 0
        for _ in range(SHUFFLES_PER_SCENE):
            other, rename = _shuffled(obs, rng)
            again = [(p.male, p.female) for p in select_pairs(other, scene.task.instruction)]
            shuffle_checked += 1
            shuffle_changed += again != [(rename[p.male], rename[p.female]) for p in pairs]
    print(json.dumps({
        "manifest": manifest({"suite": args.suite, "profile": args.profile, "shuffles": SHUFFLES_PER_SCENE},
                             {"perception": args.seed}),
        "suite": args.suite,
        "profile": args.profile,
        "seed": args.seed,
        "scenes": len(scenes),
        "association_complete": complete_assoc,
        "perceived_state_equals_truth_after_association": state_equal,
        "relations": counts,
        "documented_miss_rates": {rel: round(relation_miss_rate(args.profile, rel), 4)
                                  for rel in ("rests_on", "mounted_on")},
        "pair_selection": {
            "goal_pairs": goals,
            "selected": selected,
            "correct": correct,
            "recall": round(correct / goals, 4) if goals else None,
            "precision": round(correct / selected, 4) if selected else None,
            "scenes_exact": scenes_exact,
            "scenes_with_selection_error": selection_errors,
        },
        "shuffle_invariance": {"checked": shuffle_checked, "changed": shuffle_changed},
    }, indent=1))


if __name__ == "__main__":
    main()
