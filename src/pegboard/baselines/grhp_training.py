"""Training of baseline C4 (:mod:`pegboard.baselines.grhp`): imitation of the oracle's global plans.

Data. Every scene of the ``train`` split is planned by the oracle (:func:`pegboard.world.oracle.global_plan`, on
the truth) and observed by the noisy-truth perception stand-in (profile ``finetuned``) under each seed of
:data:`TrainConfig.perception_seeds`. The oracle's part ids are mapped to perception's instance ids through the
evaluation's association (:func:`pegboard.evaluation.association.associate`): training reads the truth by
definition, the planner never does. The mapped plan is replayed on the *believed* state with teacher forcing:
at each step the graph of the current believed state and the unmasked candidate set are recorded with the
oracle's step as the label, and the oracle's step is applied. A (scene, seed) sample is dropped whole, and
counted by reason, when perception missed a part the plan names, the instruction selects nothing, an oracle step
is not among the candidates, or the replayed plan does not meet the selected pairs in the believed state
(perception and the truth disagree about the task; imitating it would teach noise).

Merged scenes. The ``train`` split has one pair per scene, and a network that never saw a state with a pair
already assembled, or two pairs to choose between, decodes multi-pair scenes poorly (on dev, teacher-forced
next-step accuracy about 0.1 without them, about 0.65 with them). :func:`merged_scenes` therefore adds
:data:`TrainConfig.merged` scenes that put two or three train scenes side by side (still only train-split parts
and states; nothing of dev or a reporting suite), planned and observed like the others.

Training. Cross-entropy of the oracle's step over each example's candidate set (no masking: the masked and the
unmasked decoding share the weights), Adam, fixed epochs, minibatches of block-diagonal graphs, seeded and
single-threaded (:func:`pegboard.planning.augment.training.deterministic`), so the same seed writes the same
bytes.

Validation on the ``dev`` split (perception seed :data:`DEV_PERCEPTION_SEED`): teacher-forced next-step accuracy
on the oracle's plans, and the plans decoded with and without masking, translated to scene ids and dry-run on
the truth (:func:`pegboard.world.check_global_plan`), as the bench scores them. No choice of the training is
made from these numbers; they are reported in ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from pegboard.baselines.grhp import (
    METRICS_FILE,
    GrhpNet,
    GroundCache,
    Mask,
    NetConfig,
    build_graph,
    candidate_steps,
    candidates,
    decode,
    prepare,
    save_checkpoint,
    write_json,
)
from pegboard.evaluation.association import associate, translate_global_plan, translate_step
from pegboard.model import Dependency, Pair, Part, PartKind, Scene, Task, TaskMode, Variant
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.augment.training import deterministic
from pegboard.planning.decompose.pairs import PairSelectionError, select_pairs
from pegboard.scenes.suites import load_suite
from pegboard.world import check_global_plan, global_plan, perceived_state

PERCEPTION_PROFILE = "finetuned"
"""Noise profile of the perception stand-in that observes the training scenes."""
DEV_PERCEPTION_SEED = 0
"""Perception seed of the dev-split validation (the bench's default observation seed)."""

MERGE_OFFSET_M = 1.0
"""Distance (m) between the members of a merged training scene along y: far beyond any part's footprint."""
MERGED_INSTRUCTION = "assemble everything"

DROP_UNASSOCIATED = "oracle names a part perception missed"
DROP_NO_PAIRS = "instruction selects nothing"
DROP_NOT_CANDIDATE = "oracle step is not a candidate on the believed state"
DROP_GOAL_UNMET = "oracle plan does not meet the selected pairs in the believed state"


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines the trained weights (written into ``config.json``)."""

    seed: int = 0
    perception_seeds: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)
    merged: int = 24
    """Merged multi-pair scenes (:func:`merged_scenes`) added to the train split's own."""
    merge_sizes: tuple[int, ...] = (2, 3)
    merged_perception_seeds: tuple[int, ...] = (0, 1)
    epochs: int = 40
    batch_size: int = 32
    learning_rate: float = 3e-3
    weight_decay: float = 1e-5
    net: NetConfig = field(default_factory=NetConfig)


def merged_scenes(scenes: Sequence[Scene], count: int, sizes: Sequence[int], seed: int) -> list[Scene]:
    """``count`` multi-pair scenes, each the union of ``sizes[k % len(sizes)]`` distinct train scenes side by side.

    The ``train`` split has one pair per scene while the planner must order several, so single-pair scenes are
    recombined (in the spirit of JS-Trans's cross-pairing): member ``j``'s parts and pairs get the prefix
    ``m<j>_`` and are moved :data:`MERGE_OFFSET_M` times ``j`` along y, far enough apart that perception derives
    no relation between members; the scene keeps one gripper, that of the first member, which is the member
    whose gripper holds a part if one does (members are drawn so that at most one does). The task is "assemble
    everything". Deterministic for a seed.
    """
    rng = random.Random(seed)
    out: list[Scene] = []
    for k in range(count):
        size = sizes[k % len(sizes)]
        members: list[Scene] = []
        for scene in rng.sample(list(scenes), len(scenes)):
            if scene.held_part is not None and any(m.held_part is not None for m in members):
                continue
            members.append(scene)
            if len(members) == size:
                break
        members.sort(key=lambda m: m.held_part is None)
        parts: list[Part] = []
        pairs: list[Pair] = []
        selected: list[str] = []
        for j, member in enumerate(members):
            def rename(part_id: str | None, j: int = j) -> str | None:
                return None if part_id is None else f"m{j}_{part_id}"

            for part in member.parts:
                if part.kind is PartKind.GRIPPER:
                    if j == 0:
                        parts.append(part)
                    continue
                pose = part.pose.model_copy(update={"y_m": part.pose.y_m + j * MERGE_OFFSET_M})
                parts.append(part.model_copy(update={"id": rename(part.id), "pose": pose,
                                                     "rests_on": rename(part.rests_on),
                                                     "mounted_on": rename(part.mounted_on)}))
            for pair in member.pairs:
                pairs.append(pair.model_copy(update={"id": rename(pair.id), "male": rename(pair.male),
                                                     "female": rename(pair.female)}))
            selected.extend(f"m{j}_{pid}" for pid in member.task.selected_pairs)
        task = Task(instruction=MERGED_INSTRUCTION, mode=TaskMode.MACRO, selected_pairs=selected)
        out.append(Scene(id=f"grhp_merge{k + 1:03d}", seed=seed, parts=parts, pairs=pairs, task=task,
                         variants=sorted({v for m in members for v in m.variants}, key=list(Variant).index)))
    return out


@dataclass(frozen=True)
class Example:
    """One teacher-forced decoding step: the graph, the candidates and the index of the oracle's step."""

    x: torch.Tensor
    src: torch.Tensor
    dst: torch.Tensor
    etype: torch.Tensor
    action: torch.Tensor
    target: torch.Tensor
    second: torch.Tensor
    rel: torch.Tensor
    label: int


def collect(scenes: Sequence[Scene], seeds: Sequence[int]) -> tuple[list[Example], Counter[str]]:
    """Teacher-forced examples from the oracle plans of ``scenes`` under each perception seed, and the number
    of (scene, seed) samples dropped per reason (see the module docstring)."""
    examples: list[Example] = []
    dropped: Counter[str] = Counter()
    for scene in scenes:
        plan = global_plan(scene)
        for seed in seeds:
            sample, reason = _sample(scene, [s.step for s in plan.steps], seed)
            if reason is not None:
                dropped[reason] += 1
            else:
                examples.extend(sample)
    return examples, dropped


def _sample(scene: Scene, oracle_steps: Sequence[Any], seed: int) -> tuple[list[Example], str | None]:
    observation = NoisyTruthPerception(profile=PERCEPTION_PROFILE, seed=seed).observe(scene)
    to_instance = {part: inst for inst, part in associate(observation, scene).items()}
    named = {s.target for s in oracle_steps} | {v for s in oracle_steps for v in s.params.values()
                                                if isinstance(v, str)}
    if not named <= set(to_instance):
        return [], DROP_UNASSOCIATED
    try:
        pairs = select_pairs(observation, scene.task.instruction)
    except PairSelectionError:
        return [], DROP_NO_PAIRS
    static = prepare(observation, pairs)
    steps = candidate_steps(static)
    state = perceived_state(observation)
    out: list[Example] = []
    cache: GroundCache = {}
    for step in oracle_steps:
        cands = candidates(static, state, steps, cache)
        k = cands.index(translate_step(step, to_instance))
        if k is None:
            return [], DROP_NOT_CANDIDATE
        graph = build_graph(static, state)
        out.append(Example(graph.x, graph.src, graph.dst, graph.etype, cands.action, cands.target, cands.second,
                           cands.rel, k))
        state = cands.grounded[k].apply(state)
    if not static.goal.met(state):
        return [], DROP_GOAL_UNMET
    return out, None


def _batch(examples: Sequence[Example]) -> tuple[torch.Tensor, ...]:
    """Block-diagonal batch: concatenated nodes, offset edges and candidates, and (example, slot) positions."""
    xs, srcs, dsts, etypes, acts, tgts, secs, rels, tasks, rows, slots = ([] for _ in range(11))
    offset = 0
    for b, ex in enumerate(examples):
        n = ex.x.shape[0]
        c = ex.action.shape[0]
        xs.append(ex.x)
        srcs.append(ex.src + offset)
        dsts.append(ex.dst + offset)
        etypes.append(ex.etype)
        acts.append(ex.action)
        tgts.append(ex.target + offset)
        secs.append(torch.where(ex.second >= 0, ex.second + offset, ex.second))
        rels.append(ex.rel)
        tasks.append(torch.full((c,), offset + n - 1, dtype=torch.long))
        rows.append(torch.full((c,), b, dtype=torch.long))
        slots.append(torch.arange(c, dtype=torch.long))
        offset += n
    labels = torch.tensor([ex.label for ex in examples], dtype=torch.long)
    cat = torch.cat
    return (cat(xs), cat(srcs), cat(dsts), cat(etypes), cat(acts), cat(tgts), cat(secs), cat(rels), cat(tasks),
            cat(rows), cat(slots), labels)


def _logits(net: GrhpNet, batch: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """(padded candidate scores, shape (examples, most candidates), -inf where no candidate; labels)."""
    x, src, dst, etype, act, tgt, sec, rel, task, rows, slots, labels = batch
    h = net.encode(x, src, dst, etype)
    # The batch's "none" node would sit at h.shape[0]; score() maps -1 there itself.
    scores = net.score(h, act, tgt, sec, task, rel)
    padded = torch.full((labels.shape[0], int(slots.max()) + 1), -math.inf)
    padded = padded.index_put((rows, slots), scores)
    return padded, labels


def fit(examples: Sequence[Example], cfg: TrainConfig) -> tuple[GrhpNet, list[float]]:
    """Train a network on ``examples`` (seeded, single-threaded, deterministic); returns it and the mean training
    loss of every epoch."""
    if not examples:
        raise ValueError("GRHP training: no training examples (every sample was dropped)")
    with deterministic(cfg.seed):
        net = GrhpNet(cfg.net)
        optimiser = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        generator = torch.Generator().manual_seed(cfg.seed)
        history: list[float] = []
        for _ in range(cfg.epochs):
            net.train()
            order = torch.randperm(len(examples), generator=generator).tolist()
            total, count = 0.0, 0
            for start in range(0, len(order), cfg.batch_size):
                chunk = [examples[k] for k in order[start:start + cfg.batch_size]]
                padded, labels = _logits(net, _batch(chunk))
                loss = torch.nn.functional.cross_entropy(padded, labels)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                total += float(loss.detach()) * len(chunk)
                count += len(chunk)
            history.append(total / count)
        net.eval()
    return net, history


def accuracy(net: GrhpNet, examples: Sequence[Example], *, batch_size: int = 64) -> float:
    """Fraction of examples whose top-scored candidate (unmasked) is the oracle's step."""
    if not examples:
        return float("nan")
    hits = 0
    with torch.no_grad():
        for start in range(0, len(examples), batch_size):
            padded, labels = _logits(net, _batch(examples[start:start + batch_size]))
            hits += int((padded.argmax(dim=1) == labels).sum())
    return hits / len(examples)


def plan_success(net: GrhpNet, scenes: Sequence[Scene], *, mask: Mask, seed: int = DEV_PERCEPTION_SEED
                 ) -> dict[str, Any]:
    """Decode every scene (perception seed ``seed``), dry-run the plan on the truth as the bench does, and
    report the global success rate overall and for independent and dependent scenes, in percent."""
    ok: dict[str, bool] = {}
    failures: Counter[str] = Counter()
    unmet = 0
    lengths: list[int] = []
    for scene in scenes:
        observation = NoisyTruthPerception(profile=PERCEPTION_PROFILE, seed=seed).observe(scene)
        try:
            pairs = select_pairs(observation, scene.task.instruction)
        except PairSelectionError:
            ok[scene.id] = False
            failures["no_pairs"] += 1
            continue
        result = decode(net, observation, pairs, mask=mask)
        if result.plan is None:
            ok[scene.id] = False
            failures[result.failure or "no_plan"] += 1
            continue
        report = check_global_plan(scene, translate_global_plan(result.plan, associate(observation, scene)))
        ok[scene.id] = report.executable
        unmet += report.unmet_count
        lengths.append(len(result.plan.steps))
        if not report.executable:
            failures["rejected_by_dry_run"] += 1

    def rate(ids: list[str]) -> float | None:
        return round(100.0 * sum(ok[i] for i in ids) / len(ids), 2) if ids else None

    independent = [s.id for s in scenes if s.dependency is Dependency.INDEPENDENT]
    dependent = [s.id for s in scenes if s.dependency is Dependency.DEPENDENT]
    return {
        "scenes": len(scenes),
        "success_rate_global": rate([s.id for s in scenes]),
        "success_rate_independent": rate(independent),
        "success_rate_dependent": rate(dependent),
        "unmet_total": unmet,
        "avg_plan_steps": round(sum(lengths) / len(lengths), 2) if lengths else None,
        "failures": dict(sorted(failures.items())),
    }


def train_grhp(out_dir: Path, *, seed: int = 0, config: TrainConfig | None = None) -> dict[str, Any]:
    """Train C4 on the ``train`` split, validate on ``dev`` and write ``weights.safetensors``, ``config.json``
    and ``metrics.json`` into ``out_dir``; returns the metrics (as written, plus ``wall_s``, the training's wall
    time, which is not written so that the files are byte-for-byte functions of the seed).

    With the default configuration and ``seed=0`` this reproduces the shipped checkpoint byte for byte.
    """
    start = time.perf_counter()
    cfg = TrainConfig(seed=seed) if config is None else dataclasses.replace(config, seed=seed)
    train_scenes = load_suite("train").scenes
    dev_scenes = load_suite("dev").scenes
    examples, dropped = collect(train_scenes, cfg.perception_seeds)
    merged = merged_scenes(train_scenes, cfg.merged, cfg.merge_sizes, cfg.seed)
    merged_examples, merged_dropped = collect(merged, cfg.merged_perception_seeds)
    examples += merged_examples
    dropped += merged_dropped
    dev_examples, dev_dropped = collect(dev_scenes, (DEV_PERCEPTION_SEED,))
    net, history = fit(examples, cfg)
    with deterministic(cfg.seed):
        metrics: dict[str, Any] = {
            "train": {
                "scenes": len(train_scenes),
                "merged_scenes": len(merged),
                "perception_seeds": list(cfg.perception_seeds),
                "examples": len(examples),
                "dropped_samples": dict(sorted(dropped.items())),
                "final_loss": round(history[-1], 5),
                "next_step_accuracy": round(accuracy(net, examples), 4),
            },
            "dev": {
                "perception_seed": DEV_PERCEPTION_SEED,
                "examples": len(dev_examples),
                "dropped_samples": dict(sorted(dev_dropped.items())),
                "next_step_accuracy": round(accuracy(net, dev_examples), 4),
                **{f"mask={m.value}": plan_success(net, dev_scenes, mask=m) for m in Mask},
            },
            "parameters": sum(p.numel() for p in net.parameters()),
            "loss_history": [round(v, 5) for v in history],
        }
    training = {k: v for k, v in asdict(cfg).items() if k != "net"}
    training["perception_profile"] = PERCEPTION_PROFILE
    metrics["weights_sha256"] = save_checkpoint(out_dir, net, training)
    write_json(out_dir / METRICS_FILE, metrics)
    return {**metrics, "wall_s": round(time.perf_counter() - start, 2)}
