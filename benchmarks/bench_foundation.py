"""Foundation figures quoted in the README: oracle plan lengths and time on a suite, and how often the
perception stand-in's perceived initial state equals the truth (after the evaluation's association of
perception's instance ids to scene part ids).

    .venv/bin/python benchmarks/bench_foundation.py [--suite bench100] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

from pegboard.evaluation.association import associate, translate_state
from pegboard.perception import NoisyTruthPerception
from pegboard.provenance import manifest
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan, global_plan, initial_state, perceived_state


def main() -> None:
    """Print the figures as JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--seed", type=int, default=0, help="perception seed")
    args = parser.parse_args()
    scenes = load_suite(args.suite).scenes
    start = time.perf_counter()
    plans = [global_plan(s) for s in scenes]
    oracle_s = time.perf_counter() - start
    executable = sum(check_global_plan(s, p).executable for s, p in zip(scenes, plans, strict=True))
    agree = {}
    for profile in ("finetuned", "pretrained"):
        perception = NoisyTruthPerception(profile=profile, seed=args.seed)
        agree[profile] = 0
        for s in scenes:
            obs = perception.observe(s)
            agree[profile] += translate_state(perceived_state(obs), associate(obs, s)) == initial_state(s)
    print(
        json.dumps(
            {
                "manifest": manifest({"suite": args.suite}, {"perception": args.seed}),
                "suite": args.suite,
                "scenes": len(scenes),
                "oracle_plans_executable": executable,
                "oracle_avg_steps": round(sum(len(p.steps) for p in plans) / len(plans), 2),
                "oracle_seconds_total": round(oracle_s, 2),
                "perceived_state_equals_truth": agree,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
