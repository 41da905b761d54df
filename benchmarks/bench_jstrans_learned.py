"""Ablation A3 on learned perception: JS-Trans with each feature kind, trained and tested on Observations from
pixels, beside the stand-in-trained checkpoints and the argmax rule on the same bench100 goal pairs.

    .venv/bin/python benchmarks/bench_jstrans_learned.py [--json benchmarks/results/jstrans_learned.json] \\
        [--save-embedding src/pegboard/data/models/jstrans_embedding]

Only learned perception reports image embeddings, so A3.1 (embedding features) exists only here. Every row is
trained on the train split's cross-paired scenes observed by learned perception (render -> Mask R-CNN -> CLIP ->
geometry) under perception seeds 1-3 and tested on all bench100 goal pairs observed under seed 0, with oracle
labels (Table V). The shipped checkpoints trained on the stand-in are evaluated on the same learned
observations: that is what C0 on learned perception uses. One observer serves every row, so each (scene, seed)
is rendered and perceived once (about 700 of them, a second each). ``--save-embedding`` writes the A3.1
checkpoint exactly as ``pegboard train jstrans --features embedding --perception learned --out DIR`` does.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path
from typing import Any

from pegboard.io import atomic_write_text
from pegboard.planning.augment.commands import train_jstrans
from pegboard.planning.augment.dataset import Observer
from pegboard.planning.augment.network import JSTransModel, shipped_model_dir
from pegboard.planning.augment.training import LEARNED_TRAIN_SEEDS, TEST_SEED, evaluate
from pegboard.provenance import manifest


def _row(metrics: dict[str, Any]) -> dict[str, Any]:
    keep = ("micro_f1", "macro_f1", "per_action", "feature_kind", "perception", "thresholds")
    return {k: metrics[k] for k in keep if k in metrics}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "jstrans_learned.json")
    parser.add_argument("--save-embedding", type=Path, default=None, help="write the A3.1 checkpoint here")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    observer = Observer("learned")
    rows: dict[str, Any] = {}
    argmax: dict[str, Any] | None = None
    for kind in ("embedding", "js", "logits"):
        with tempfile.TemporaryDirectory() as tmp:
            out_dir = args.save_embedding if kind == "embedding" and args.save_embedding else Path(tmp) / kind
            metrics = train_jstrans(out_dir, feature_kind=kind, perception="learned", observer=observer)
        rows[f"{kind} (trained on learned)"] = _row(metrics)
        argmax = metrics["argmax_rule"]  # type: ignore[assignment]
        print(f"{kind:9s} trained on learned: micro-F1 {metrics['micro_f1']} macro-F1 {metrics['macro_f1']}")
    for kind, name in (("js", "jstrans"), ("logits", "jstrans_logits")):
        model = JSTransModel.load(shipped_model_dir().parent / name)
        metrics = evaluate(model, "bench100", TEST_SEED, observer=observer)
        rows[f"{kind} (shipped, trained on the stand-in)"] = _row(metrics)
        print(f"{kind:9s} shipped:            micro-F1 {metrics['micro_f1']} macro-F1 {metrics['macro_f1']}")
    rows["argmax rule"] = argmax
    out = {"manifest": manifest({"suite": "bench100", "perception": "learned",
                                 "train_seeds": list(LEARNED_TRAIN_SEEDS)}, {"test_perception_seed": TEST_SEED}),
           "rows": rows, "observations": len(observer.memo)}
    atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
