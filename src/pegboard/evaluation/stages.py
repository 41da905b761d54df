"""Stage backends with the pipeline's calling convention, and the default registry and C0 configuration.

Each adapter takes the stage's typed inputs plus keyword options (the options are part of the cache key) and
returns a typed artifact. Heavy imports (torch, llama.cpp) happen inside the adapter, when the stage runs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from pegboard.evaluation.choices import LEARNED_PERCEPTION, PERCEPTION_CHOICES
from pegboard.evaluation.pipeline import PipelineConfig, PipelineError, StageChoice, StageRegistry
from pegboard.model import GlobalPlan, LocalPlanSet, Observation, Scene
from pegboard.planning.decompose.loop import PAIR_DEADLINE_S


def perceive_noisy_truth(scene: Scene, *, profile: str = "finetuned", seed: int = 0) -> Observation:
    """P: the calibrated perception stand-in (``noisy-truth``)."""
    from pegboard.perception import NoisyTruthPerception

    return NoisyTruthPerception(profile=profile, seed=seed).observe(scene)


DETECTORS = ("maskrcnn", "masks")
"""Detectors of the ``learned`` P backend; ``masks`` is the renderer's masks (an oracle detector, upper bound)."""
SEMANTIC_STAGES = ("finetuned", "pretrained")
"""CLIP stages of the ``learned`` P backend; ``pretrained`` is ablation A1."""


def perceive_learned(scene: Scene, *, detector: str = "maskrcnn", semantic: str = "finetuned",
                     seed: int = 0) -> Observation:
    """P from pixels: render the scene from the observation camera (the simulator's side, the only reader of the
    scene), then detector -> CLIP semantic groups -> geometry from depth on the frame alone. ``seed`` drives the
    depth noise of the render. ``detector="masks"`` swaps in the renderer's masks (oracle detector)."""
    from pegboard.execution.render import ObservationRenderer
    from pegboard.perception.learned.pipeline import FramePerception
    from pegboard.perception.oracle import truth_detections

    if detector not in DETECTORS:
        raise PipelineError(f"unknown detector {detector!r}; known: {', '.join(DETECTORS)}")
    if semantic not in SEMANTIC_STAGES:
        raise PipelineError(f"unknown semantic stage {semantic!r}; known: {', '.join(SEMANTIC_STAGES)}")
    models = perception_models(detector, semantic)
    with ObservationRenderer() as renderer:
        render = renderer.render(scene, seed=seed, alone_counts=False)
    detections: Any
    if detector == "masks":
        detections = truth_detections(scene, render.truth.instance_map, render.truth.part_ids)
    else:
        detections = models.detector.detect(render.frame)
    perception = FramePerception(semantic=models.semantic, calibration=models.calibration,
                                 backend=f"learned:{detector}:{semantic}")
    return perception.observe(render.frame, detections, scene_id=scene.id, seed=seed)


@dataclass(frozen=True)
class _PerceptionModels:
    detector: Any
    semantic: Any
    calibration: Any


@functools.lru_cache(maxsize=4)
def perception_models(detector: str, semantic: str) -> _PerceptionModels:
    """The shipped perception weights, loaded once per process (read-only after loading)."""
    from pegboard.perception.learned.pipeline import SizeCalibration
    from pegboard.perception.learned.semantic import SemanticModel

    det = None
    if detector == "maskrcnn":
        from pegboard.perception.learned.detector import MaskRCNNDetector

        det = MaskRCNNDetector.load()
    return _PerceptionModels(detector=det, semantic=SemanticModel.load(stage=semantic),
                             calibration=SizeCalibration.load())


def perceive_oracle(scene: Scene, **_: Any) -> Observation:
    """P as an oracle (upper-bound rows only): the true scene as an Observation, with the scene's ids."""
    from pegboard.perception import oracle_observation

    return oracle_observation(scene)


def decompose_llm(
    observation: Observation,
    instruction: str,
    *,
    llm: str | None = None,
    max_rounds: int = 5,
    history_window: int = 3,
    seed: int = 0,
    cache_mode: str | None = None,
    fallback: str = "canonical",
    actions: str = "basic",
    pair_deadline_s: float | None = PAIR_DEADLINE_S,
) -> LocalPlanSet:
    """D: LLM local task graphs with the sanity loop; ``llm`` names a backend/profile (default: configured).

    ``fallback`` is what a pair gets after ``max_rounds`` rejected rounds: ``canonical`` (the paper's
    FallbackPlan, C0) or ``bfs`` (a complete search over basic actions; see
    :class:`~pegboard.planning.decompose.loop.FallbackKind`). ``actions="all"`` is ablation A2: the model writes
    the whole local plan with all six actions and nothing is deferred to stage S (see
    :class:`~pegboard.planning.decompose.prompt.ActionSet`). ``pair_deadline_s`` bounds one pair's rounds in
    wall-clock seconds (None: no bound; a recorded benchmark row needs that, or the rounds it records depend on
    the machine's load and a replay asks for a round the recording never made).
    """
    from pegboard.llm import make_llm
    from pegboard.planning.decompose import LoopConfig
    from pegboard.planning.decompose.loop import MAX_NEW_TOKENS, MAX_NEW_TOKENS_ALL_ACTIONS, MAX_PLAN_STEPS_ALL_ACTIONS
    from pegboard.planning.decompose.prompt import MAX_PLAN_STEPS, ActionSet

    try:
        action_set = ActionSet(actions)
    except ValueError:
        raise PipelineError(f"unknown action set {actions!r}; known: "
                            f"{', '.join(a.value for a in ActionSet)}") from None
    backend = make_llm(llm, cache_mode=cache_mode)
    complete = action_set is ActionSet.ALL
    config = LoopConfig(max_rounds=max_rounds, history_window=history_window, seed=seed, record_prompts=False,
                        fallback=_fallback_kind(fallback), actions=action_set, pair_deadline_s=pair_deadline_s,
                        max_tokens=MAX_NEW_TOKENS_ALL_ACTIONS if complete else MAX_NEW_TOKENS,
                        max_steps=MAX_PLAN_STEPS_ALL_ACTIONS if complete else MAX_PLAN_STEPS)
    return _decompose(observation, instruction, backend, config)


def decompose_fallback_only(observation: Observation, instruction: str, *, fallback: str = "canonical",
                            **_: Any) -> LocalPlanSet:
    """D without a language model (the LLM's simplest replacement): every pair gets the fallback plan."""
    from pegboard.planning.decompose import LoopConfig

    return _decompose(observation, instruction, None, LoopConfig(record_prompts=False,
                                                                 fallback=_fallback_kind(fallback)))


def decompose_oracle(observation: Observation, instruction: str, *, scene: Scene, **_: Any) -> LocalPlanSet:
    """D as an oracle (an upper-bound row, never a result of the system): the basic steps of the oracle's
    minimal local plan of every goal pair of the scene's task, in perception's ids (through the evaluation's
    association). A goal pair with a part perception did not report is left out, as no planner could plan it.
    The instruction is not read: the oracle knows the task."""
    from pegboard.evaluation.association import instances_of, translate_local_plan
    from pegboard.model import BASIC_ACTIONS
    from pegboard.world.oracle import local_plan

    instance_of = instances_of(observation, scene)
    plans = []
    for pair in scene.goal_pairs:
        oracle = local_plan(scene, pair)
        male, female = oracle.male or pair.male, oracle.female or pair.female
        if male not in instance_of or female not in instance_of:
            continue
        basic = oracle.model_copy(update={"nodes": [n for n in oracle.nodes if n.action in BASIC_ACTIONS],
                                          "edges": [], "male": male, "female": female,
                                          "pair_id": f"{instance_of[male]}-{instance_of[female]}"})
        plans.append(translate_local_plan(basic, instance_of))
    return LocalPlanSet(scene_id=observation.scene_id, stage="D", plans=plans)


def _fallback_kind(name: str) -> Any:
    from pegboard.planning.decompose.loop import FallbackKind

    try:
        return FallbackKind(name)
    except ValueError:
        raise PipelineError(f"unknown fallback {name!r}; known: {', '.join(k.value for k in FallbackKind)}") from None


def _decompose(observation: Observation, instruction: str, backend: Any, config: Any) -> LocalPlanSet:
    from pegboard.planning.decompose import PairSelectionError
    from pegboard.planning.decompose.stage import decompose_detailed

    try:
        result = decompose_detailed(observation, instruction, backend, config=config)
    except PairSelectionError as err:
        raise PipelineError(f"pair selection: {err}") from err
    # Name each plan's male and female so evaluation can match planner pairs to scene pairs by parts.
    plans = [p.plan.model_copy(update={"male": p.pair.male, "female": p.pair.female}) for p in result.pairs]
    return LocalPlanSet(scene_id=observation.scene_id, stage="D", plans=plans)


JSTRANS_CHECKPOINTS = {"js": "jstrans", "logits": "jstrans_logits", "embedding": "jstrans_embedding"}
"""Shipped JS-Trans checkpoints by feature kind: the paper's S0 (Delta_JS + Delta_prob), A3.2's raw logits
(``pegboard train jstrans --features logits --out src/pegboard/data/models/jstrans_logits``) and A3.1's image
embeddings, trained on learned perception (``pegboard train jstrans --features embedding --perception learned
--out src/pegboard/data/models/jstrans_embedding``; it needs an Observation with embeddings)."""


def augment_jstrans(plans: LocalPlanSet, observation: Observation, *, checkpoint: str = "js",
                    **_: Any) -> LocalPlanSet:
    """S: JS-Trans with a shipped checkpoint (``checkpoint`` names its feature kind, see JSTRANS_CHECKPOINTS)."""
    from pegboard.planning.augment import augment
    from pegboard.planning.augment.network import JSTransModel, shipped_model_dir

    if checkpoint not in JSTRANS_CHECKPOINTS:
        raise PipelineError(f"unknown JS-Trans checkpoint {checkpoint!r}; known: {', '.join(JSTRANS_CHECKPOINTS)}")
    model = None
    if checkpoint != "js":
        model = JSTransModel.load(shipped_model_dir().parent / JSTRANS_CHECKPOINTS[checkpoint])
    return LocalPlanSet(scene_id=plans.scene_id, stage="S", plans=augment(plans.plans, observation, model))


def augment_argmax_rule(plans: LocalPlanSet, observation: Observation, **_: Any) -> LocalPlanSet:
    """S with JS-Trans replaced by its simplest replacement, the argmax rule (same Table III edits)."""
    from pegboard.planning.augment.pipeline import augment_argmax_rule as rule

    return LocalPlanSet(scene_id=plans.scene_id, stage="S", plans=rule(plans.plans, observation))


def augment_identity(plans: LocalPlanSet, observation: Observation, **_: Any) -> LocalPlanSet:
    """S bypassed (ablation A2's S3: Aug(pi) = pi)."""
    return LocalPlanSet(scene_id=plans.scene_id, stage="S", plans=list(plans.plans))


def topo_merge(
    plans: LocalPlanSet, observation: Observation, *, cross: bool = True, prune: bool = True, staged: bool = True
) -> GlobalPlan:
    """T: TOPO; ``cross``/``prune``/``staged`` off give the A4 ablations w.o. cross / prune / stage."""
    from pegboard.planning.topo import TopoConfig, TopoError, topo

    try:
        return topo(plans.plans, observation, plans.scene_id, TopoConfig(cross=cross, prune=prune, staged=staged))
    except TopoError as err:
        raise PipelineError(f"TOPO: {err}") from err


def default_registry() -> StageRegistry:
    """A fresh registry with every built-in stage backend."""
    registry = StageRegistry()
    registry.register("P", "noisy-truth", perceive_noisy_truth)
    registry.register("P", "learned", perceive_learned)
    registry.register("P", "oracle", perceive_oracle)  # every P backend is given the scene; this one copies it
    registry.register("D", "llm", decompose_llm)
    registry.register("D", "fallback-only", decompose_fallback_only)
    registry.register("D", "oracle", decompose_oracle, reads_truth=True)
    registry.register("S", "jstrans", augment_jstrans)
    registry.register("S", "identity", augment_identity)
    registry.register("S", "argmax-rule", augment_argmax_rule)
    registry.register("T", "topo", topo_merge)
    return registry




def perception_choice(name: str, *, profile: str = "finetuned", seed: int = 0) -> StageChoice:
    """The stage-P choice of a name in :data:`PERCEPTION_CHOICES`; ``seed`` is the stand-in's noise seed or the
    render's depth-noise seed. ``profile`` is the stand-in's noise profile."""
    if name == "noisy-truth":
        return StageChoice("noisy-truth", {"profile": profile, "seed": seed})
    if name not in LEARNED_PERCEPTION:
        raise PipelineError(f"unknown perception {name!r}; known: {', '.join(PERCEPTION_CHOICES)}")
    detector, semantic = LEARNED_PERCEPTION[name]
    return StageChoice("learned", {"detector": detector, "semantic": semantic, "seed": seed})


def c0_config(
    *, llm: str | None = None, perception_profile: str = "finetuned", perception_seed: int = 0,
    perception: str = "noisy-truth",
) -> PipelineConfig:
    """The paper's C0 / A0 configuration: P0 -> D0 -> S0 -> T0 (``perception`` names stage P's choice)."""
    return PipelineConfig(
        perception=perception_choice(perception, profile=perception_profile, seed=perception_seed),
        decompose=StageChoice("llm", {"llm": llm} if llm else {}),
        augment=StageChoice("jstrans"),
        topo=StageChoice("topo"),
    )
