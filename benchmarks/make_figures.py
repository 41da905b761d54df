"""Evaluation figures (paper Figs. 8-13) and the morphology numbers of C0 and the A4 ablations on a suite.

Replays C0, A4-cross, A4-prune, A4-stage and A4-poor (T0 on S3's pass-through plans) from the stage caches on
the noisy-truth stand-in, with stage D's language model replaying from the response cache only
(``PEGBOARD_LLM_CACHE_MODE=replay``: a scene whose responses are missing is skipped and counted, never sent to
a model). Writes the PNGs of :mod:`pegboard.evaluation.figures` into
``benchmarks/results/figures/evaluation/`` and ``benchmarks/results/morphology_<suite>.json`` (switch rate,
chunk length and unmet tokens per configuration and split, skipped scenes, a provenance manifest). Usage::

    .venv/bin/python benchmarks/make_figures.py [--suite bench100] [--cache-dir DIR] [--limit N]
        [--bench-work-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--cache-dir", type=Path, default=None, help="stage cache (default: the user cache's)")
    parser.add_argument("--figure-dir", type=Path, default=RESULTS / "figures" / "evaluation")
    parser.add_argument("--json", type=Path, default=None, help="default: results/morphology_<suite>.json")
    parser.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    parser.add_argument("--bench-work-dir", type=Path, default=None,
                        help="compare success and unmet with a bench run's per-scene files")
    args = parser.parse_args(argv)
    # Never call a language model from here: recorded responses only.
    os.environ["PEGBOARD_LLM_CACHE_MODE"] = "replay"
    os.environ.setdefault("MUJOCO_GL", "egl")
    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.figures import regenerate_figures
    from pegboard.io import user_cache_dir

    cache = StageCache(args.cache_dir or user_cache_dir() / "stages")
    json_path = args.json or RESULTS / f"morphology_{args.suite}.json"
    result = regenerate_figures(args.suite, cache=cache, figure_dir=args.figure_dir, json_path=json_path,
                                limit=args.limit, bench_work_dir=args.bench_work_dir)
    overview = {c: {s: {k: v[k] for k in ("scenes", "success_rate", "switch_rate_mean", "chunk_length_mean",
                                          "unmet_mean")} for s, v in splits.items()}
                for c, splits in result["morphology"].items()}
    print(json.dumps({"skipped": {c: s["count"] for c, s in result["skipped"].items()}, "morphology": overview,
                      "wall_s": result["wall_s"]}, indent=1))
    print(f"wrote {json_path} and {len(result['figures'])} figures in {args.figure_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
