"""JS-Trans training data: cross-paired scenes, several perception seeds, labels from the oracle.

Cross-pairing. The ``train`` split has 8 baseline and 45 single-variant scenes, so no pair there needs two
supportive actions at once, and misaligned holes appear only in the misalignment variants (so a model could
learn "square hole, so align"). Each scene is therefore also recombined with the gripper state of
:data:`DONORS_PER_SCENE` scenes that start holding a part (round-robin; that part moved into this scene's
gripper, renamed so ids cannot clash), with its own male starting in the gripper (as in cross-holding scenes,
where that pair needs no release), and with its non-circular hole's rotation state flipped. Every resulting scene
is observed under several perception seeds; the label of a pair is which supportive actions its oracle
minimal local plan contains (``world.oracle.local_plan``). Perception names instances its own way, so a goal
pair's instances are found through the evaluation's association of instances to scene parts (training reads
the truth by definition; stage S itself never does).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pegboard.model import Observation, Pair, Part, PartKind, Scene, Variant
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.augment.features import FeatureKind, Reference, features, pair_view
from pegboard.planning.augment.network import ACTIONS
from pegboard.world.oracle import local_plan
from pegboard.world.state import SYMMETRY_DEG, is_misaligned

HELD_PREFIX = "x"
"""Prefix for a part moved into another scene's gripper by cross-pairing."""
FLIPPED_HOLE_YAW_DEG = 25.0
"""Yaw given to an aligned non-circular hole when its rotation state is flipped (beyond the align tolerance)."""
ROTATION_FLIP_SUFFIX = "-rot"
"""Scene-id suffix of a rotation-flipped recombination."""
DONORS_PER_SCENE = 2
"""How many holding scenes lend their held part to each scene (round-robin), to keep the classes balanced."""


@dataclass(frozen=True)
class Sample:
    """One (pair, observation) with its feature vector and oracle label."""

    scene_id: str
    pair_id: str
    seed: int
    x: np.ndarray
    y: np.ndarray


def oracle_labels(scene: Scene, pair: Pair) -> np.ndarray:
    """1 for each supportive action that the pair's minimal local plan contains (order of ACTIONS)."""
    used = {n.action.value for n in local_plan(scene, pair).nodes}
    return np.asarray([1.0 if a in used else 0.0 for a in ACTIONS], dtype=np.float32)


def _with_held(scene: Scene, held: Part, suffix: str) -> Scene | None:
    """``scene`` with ``held`` moved into its gripper (None when its gripper is already busy)."""
    if scene.held_part is not None:
        return None
    part = held.model_copy(update={"id": f"{HELD_PREFIX}{held.id}"})
    variants = sorted({*scene.variants, Variant.GRIPPER_HOLDING} - {Variant.BASELINE}, key=list(Variant).index)
    return Scene(
        id=f"{scene.id}-{suffix}",
        seed=scene.seed,
        parts=[*scene.parts, part],
        pairs=scene.pairs,
        task=scene.task,
        dependency=scene.dependency,
        variants=variants,
    )


def _with_male_held(scene: Scene) -> Scene | None:
    """``scene`` with its first goal pair's male starting in the gripper, if that male is free to be held."""
    if scene.held_part is not None:
        return None
    male = scene.part(scene.goal_pairs[0].male)
    if male.rests_on or male.mounted_on or any(p.rests_on == male.id for p in scene.parts):
        return None
    pose = male.pose.model_copy(update={"z_m": 0.25})
    parts = [p.model_copy(update={"in_gripper": True, "pose": pose}) if p.id == male.id else p for p in scene.parts]
    return scene.model_copy(update={"id": f"{scene.id}-mheld", "parts": parts})


def _with_rotation_flipped(scene: Scene) -> Scene | None:
    """``scene`` with its first goal pair's non-circular hole turned aligned <-> misaligned (None otherwise)."""
    hole = scene.part(scene.goal_pairs[0].female)
    if hole.kind is not PartKind.HOLE or hole.shape not in SYMMETRY_DEG:
        return None
    yaw = 0.0 if is_misaligned(hole) else FLIPPED_HOLE_YAW_DEG
    parts = [p.model_copy(update={"pose": p.pose.model_copy(update={"yaw_deg": yaw})}) if p.id == hole.id else p
             for p in scene.parts]
    return scene.model_copy(update={"id": f"{scene.id}{ROTATION_FLIP_SUFFIX}", "parts": parts})


def cross_paired(scenes: Sequence[Scene]) -> list[Scene]:
    """The scenes themselves plus their cross-paired recombinations, in a deterministic order."""
    holders = [s for s in scenes if s.held_part is not None]
    out = list(scenes)
    for k, scene in enumerate(scenes):
        donors = [holders[(k + d) % len(holders)] for d in range(min(DONORS_PER_SCENE, len(holders)))]
        for donor in donors:
            held = scene_part(donor, donor.held_part)
            combo = _with_held(scene, held, f"h{donor.id}")
            if combo is not None:
                out.append(Scene.model_validate(combo.model_dump()))
        for combo in (_with_male_held(scene), _with_rotation_flipped(scene)):
            if combo is not None:
                out.append(Scene.model_validate(combo.model_dump()))
    return out


def scene_part(scene: Scene, part_id: str | None) -> Part:
    """The part with this id (``KeyError`` naming it otherwise)."""
    if part_id is None:
        raise KeyError(f"scene {scene.id}: no part id given")
    return scene.part(part_id)


STANDIN_PROFILES = ("finetuned", "pretrained")
"""Perception profiles of the noisy-truth stand-in (its Table IV calibrations)."""
LEARNED_PROFILE = "learned"
"""Perception from pixels (render -> Mask R-CNN -> CLIP -> geometry): the only one with image embeddings (A3.1)."""
PERCEPTION_PROFILES = (*STANDIN_PROFILES, LEARNED_PROFILE)


@dataclass
class Observer:
    """Observations of (scene, perception seed) under one perception profile, memoised for one run.

    ``learned`` renders each scene from the observation camera and runs the stage-P function from pixels
    (``pegboard.evaluation.stages.perceive_learned``, about a second a scene), so a run observes each (scene,
    seed) once and every later use reads the memo.
    """

    profile: str = "finetuned"
    memo: dict[tuple[str, int], Observation] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.profile not in PERCEPTION_PROFILES:
            raise ValueError(f"unknown perception profile {self.profile!r}; known: {', '.join(PERCEPTION_PROFILES)}")

    def prefetch(self, items: Sequence[tuple[Scene, int]], *, progress: bool = True) -> None:
        """Observe every (scene, seed) not in the memo yet, with a progress bar (the slow part of a learned run)."""
        from rich.progress import Progress

        todo = list(dict.fromkeys((scene.id, seed) for scene, seed in items if (scene.id, seed) not in self.memo))
        scenes = {scene.id: scene for scene, _ in items}
        with Progress(disable=not progress) as bar:
            task = bar.add_task(f"observing ({self.profile} perception)", total=len(todo))
            for scene_id, seed in todo:
                self(scenes[scene_id], seed)
                bar.advance(task)

    def __call__(self, scene: Scene, seed: int) -> Observation:
        """The observation of ``scene`` under perception seed ``seed``."""
        key = (scene.id, seed)
        if key not in self.memo:
            if self.profile == LEARNED_PROFILE:
                from pegboard.evaluation.stages import perceive_learned  # the P stage from pixels, lazily

                self.memo[key] = perceive_learned(scene, seed=seed)
            else:
                self.memo[key] = NoisyTruthPerception(profile=self.profile, seed=seed).observe(scene)
        return self.memo[key]


def samples_for(
    scenes: Sequence[Scene],
    reference: Reference,
    seeds: Sequence[int],
    *,
    kind: FeatureKind = FeatureKind.JS,
    profile: str = "finetuned",
    observer: Observer | None = None,
) -> list[Sample]:
    """One sample per (scene, goal pair, perception seed); ``observer`` (default: a fresh one for ``profile``)
    lets several calls share observations."""
    observe = observer or Observer(profile)
    labels = {(s.id, p.id): oracle_labels(s, p) for s in scenes for p in s.goal_pairs}
    out: list[Sample] = []
    for seed in seeds:
        for scene in scenes:
            obs: Observation = observe(scene, seed)
            instance_of = instance_ids(obs, scene)
            for pair in scene.goal_pairs:
                if pair.male not in instance_of or pair.female not in instance_of:
                    continue  # perception lost a part of this pair: stage S never sees such a pair
                x = features(pair_view(obs, instance_of[pair.male], instance_of[pair.female]), reference, kind)
                out.append(Sample(scene.id, pair.id, seed, x, labels[(scene.id, pair.id)]))
    return out


def instance_ids(observation: Observation, scene: Scene) -> dict[str, str]:
    """Scene part id -> the instance perception reported for it (parts it missed are absent)."""
    from pegboard.evaluation.association import instances_of

    return instances_of(observation, scene)


def stack(samples: Sequence[Sample]) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) arrays."""
    return np.stack([s.x for s in samples]), np.stack([s.y for s in samples])
