"""Stage D on a benchmark suite with a real language model: first-try success, recovery, cost.

Resumable: each finished scene is written to the run directory and every LLM call to the response cache, so
rerunning after an interruption continues, and rerunning a finished run replays it instantly.

    .venv/bin/python benchmarks/bench_decompose.py --llm embedded --run-dir /tmp/pegboard-bench-d
    .venv/bin/python benchmarks/bench_decompose.py --replay   # no model needed once the cache is filled
    .venv/bin/python benchmarks/bench_decompose.py --write-coverage [--prune]

``--write-coverage`` replays every scene of each suite named in ``--suite`` (comma-separated, e.g.
``bench100,stress,bench100@learned``; ``SUITE@KIND`` perceives with the stage-P choice KIND, e.g. ``learned`` for
learned perception from pixels or ``learned-pretrained`` for ablation A1; a bare suite uses the stand-in) from the
committed cache (perception seed 0) and writes the ids of the scenes it covers completely, per suite, to
``COVERAGE.json`` beside the entries (the committed-cache test replays the bench100 ones); ``--prune`` also deletes
entries no covered scene of those suites uses (stale prompts).

``--perception learned`` records or replays stage D on learned perception's Observations (render, Mask R-CNN,
CLIP, depth) instead of the stand-in's; ``learned-pretrained`` (A1) and ``learned-masks`` (the renderer's masks as
detector) are its variants.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from pathlib import Path

from pegboard.evaluation.choices import LEARNED_PERCEPTION, PERCEPTION_CHOICES
from pegboard.io import atomic_write_text
from pegboard.llm import (
    CacheMissError,
    CacheMode,
    Completion,
    LLMRequestError,
    ResponseCache,
    make_llm,
    packaged_cache_dir,
)
from pegboard.llm.cache import CachedBackend
from pegboard.llm.embedded import EmbeddedLlama
from pegboard.model import Observation, Scene
from pegboard.model.decompose import DecomposeResult
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.decompose.commands import run_suite
from pegboard.planning.decompose.pairs import PairSelectionError
from pegboard.planning.decompose.stage import decompose_detailed
from pegboard.provenance import manifest
from pegboard.scenes import load_suite

logger = logging.getLogger("bench_decompose")

PAPER_C0 = {"pairs": 510, "pairs_succeeded": 510, "first_try_success": 0.9118, "recovery_rate": 1.0,
            "avg_extra_attempts": 0.18}
"""The paper's Table III row for C0 (its LLM columns), for side-by-side reporting."""


def main() -> None:
    """Parse arguments, run (or resume / replay) the suite, print the metrics as JSON."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="bench100")
    parser.add_argument("--llm", default=None, help="backend or profile name (default: $PEGBOARD_LLM or embedded)")
    parser.add_argument("--cache-dir", type=Path, default=packaged_cache_dir(),
                        help="response cache to read and fill (default: the committed package cache)")
    parser.add_argument("--run-dir", type=Path, default=Path("/tmp/pegboard-bench-decompose"))
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--scenes", nargs="*", default=None)
    parser.add_argument("--replay", action="store_true", help="serve only from the cache; a miss is an error")
    parser.add_argument("--perception-profile", default="finetuned", help="noisy-truth stand-in profile")
    parser.add_argument("--perception-seed", type=int, default=0)
    parser.add_argument("--perception", default="noisy-truth", choices=PERCEPTION_CHOICES,
                        help="stage P: the stand-in, or learned perception from pixels (and its variants)")
    parser.add_argument("--write-coverage", action="store_true", help="write COVERAGE.json of the cache (see above)")
    parser.add_argument("--prune", action="store_true", help="with --write-coverage: delete unused entries")
    args = parser.parse_args()
    if args.write_coverage:
        write_coverage(args.suite, args.cache_dir, args.perception_profile, args.perception_seed, prune=args.prune)
        return
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    llm = make_llm(args.llm, cache_dir=args.cache_dir, cache_mode=CacheMode.REPLAY if args.replay else None,
                   use_packaged_cache=False)

    def progress(result: DecomposeResult, seconds: float) -> None:
        first = sum(p.first_try for p in result.pairs)
        logger.info("%s: %d pairs, %d first-try, %.1f s (cache hits %d, misses %d)", result.scene_id,
                    len(result.pairs), first, seconds, llm.hits, llm.misses)

    perceive = _perceiver(args.perception, args.perception_profile, args.perception_seed)
    metrics = run_suite(args.suite, llm, perceive, args.run_dir, scene_ids=args.scenes, limit=args.limit,
                        on_scene=progress)
    report = {"manifest": manifest({"suite": args.suite, "llm": args.llm, "replay": args.replay,
                                    "perception_profile": args.perception_profile,
                                    "perception": args.perception},
                                   {"perception": args.perception_seed}),
              "measured": metrics.as_dict(), "paper_c0_table_iii": PAPER_C0, "llm": f"{llm.name}/{llm.model}",
              "cache": {"hits": llm.hits, "misses": llm.misses}}
    print(json.dumps(report, indent=1))  # noqa: T201 - a benchmark script reports on stdout


def _perceiver(kind: str, profile: str, seed: int) -> Callable[[Scene], Observation]:
    """Scene -> Observation for a stage-P choice (one of ``PERCEPTION_CHOICES``)."""
    if kind in LEARNED_PERCEPTION:
        from pegboard.evaluation.stages import perceive_learned

        detector, semantic = LEARNED_PERCEPTION[kind]
        return lambda scene: perceive_learned(scene, detector=detector, semantic=semantic, seed=seed)
    if kind != "noisy-truth":
        raise SystemExit(f"unknown perception {kind!r}; known: {', '.join(PERCEPTION_CHOICES)}")
    return NoisyTruthPerception(profile=profile, seed=seed).observe


class _RecordingCache(ResponseCache):
    """A read-only response cache that remembers which keys were read (completions and recorded refusals alike:
    both are entries a covered scene needs)."""

    def __init__(self, directory: Path) -> None:
        super().__init__(None, [directory])
        self.used: set[str] = set()

    def lookup(self, key: str) -> Completion | LLMRequestError | None:
        """The entry for ``key`` (see :meth:`ResponseCache.lookup`), remembering the key when there is one.
        ``CachedBackend`` reads through ``lookup``, so this is the method that must record."""
        found = super().lookup(key)
        if found is not None:
            self.used.add(key)
        return found


def write_coverage(suites: str, cache_dir: Path, profile: str, seed: int, *, prune: bool) -> None:
    """Replay each suite (comma-separated names) from ``cache_dir``; write the fully covered scene ids per suite;
    optionally prune the entries none of them uses."""
    cache = _RecordingCache(cache_dir)
    llm = CachedBackend(EmbeddedLlama(), cache, mode=CacheMode.REPLAY)
    covered: dict[str, list[str]] = {}
    for spec in suites.split(","):
        suite, _, kind = spec.partition("@")
        perceive = _perceiver(kind or "noisy-truth", profile, seed)
        covered[spec] = []
        for scene in load_suite(suite).scenes:
            try:
                decompose_detailed(perceive(scene), scene.task.instruction, llm)
            except CacheMissError:
                continue
            except PairSelectionError:
                pass  # stage D plans nothing for an instruction it rejects: nothing to cover, nothing missing
            covered[spec].append(scene.id)
    removed = 0
    if prune:
        for entry in cache_dir.glob("*/*.json"):
            if entry.stem not in cache.used:
                entry.unlink()
                removed += 1
    doc = {"perception_profile": profile, "perception_seed": seed, "suites": covered,
           "entries_used": len(cache.used)}
    atomic_write_text(cache_dir / "COVERAGE.json", json.dumps(doc, indent=1) + "\n")
    print(json.dumps({"covered": {k: len(v) for k, v in covered.items()}, "entries_used": len(cache.used),  # noqa: T201
                      "pruned": removed}))


if __name__ == "__main__":
    main()
