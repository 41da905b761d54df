"""Benchmark suites: how each is generated, and loading the committed copies from ``data/suites``.

The committed JSON files are the benchmark; the generator only reproduces them. A test regenerates every suite
and compares bytes, so a code change that would silently shift the benchmark fails loudly instead.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from pegboard.model import Dependency, PairType, Scene, Suite, TaskMode, Variant
from pegboard.scenes.generator import SceneSpec, generate_scene
from pegboard.scenes.stress import stress_scenes

BENCH100_SEED = 20260
TRAIN_SEED = 7100
TRIALS_SEED = 3060
DEV_SEED = 4404
"""The dev suite: for prompt work, TOPO extensions and skill debugging (never bench100 or the trial suites)."""
HOLDOUT_SEED = 5917
"""The held-out execution suite, drawn before any further tuning; report on it, never debug on it."""
STRESS_SEED = 9119
"""The stress reporting suite (:mod:`pegboard.scenes.stress`): hard cases by class; report on it, never tune on it."""
S0_REF_ID = "S0_ref"


def s0_ref() -> Scene:
    """The canonical baseline scene S0_ref: one independent circle peg-in-hole in the standard state."""
    spec = SceneSpec(
        scene_id=S0_REF_ID,
        n_pairs=1,
        pair_types=(PairType.CIRCLE_PEG_IN_HOLE,),
        forced_variant=Variant.BASELINE,
    )
    return generate_scene(spec, seed=0)


def _planning_suite(seed: int, prefix: str, n_macro: int, n_category: int, n_attribute: int,
                    n_dependent: int) -> list[Scene]:
    """A bench100-like mix: independent scenes by task mode, then dependent scenes (ids ``<prefix>_i01`` ...)."""
    rng = random.Random(seed)
    specs: list[SceneSpec] = []
    # Independent scenes: mostly "assemble everything", some same-category and attribute-paired tasks.
    modes = [TaskMode.MACRO] * n_macro + [TaskMode.CATEGORY] * n_category + [TaskMode.ATTRIBUTE] * n_attribute
    rng.shuffle(modes)
    for i, mode in enumerate(modes):
        n = {
            TaskMode.MACRO: rng.choice((4, 5, 6, 6, 7)),
            TaskMode.CATEGORY: rng.choice((5, 6, 7)),
            TaskMode.ATTRIBUTE: rng.choice((3, 4)),
        }[mode]
        specs.append(SceneSpec(scene_id=f"{prefix}_i{i + 1:02d}", n_pairs=n, mode=mode))
    for i in range(n_dependent):
        specs.append(
            SceneSpec(
                scene_id=f"{prefix}_d{i + 1:02d}", n_pairs=rng.choice((3, 4, 5, 5, 6)), dependency=Dependency.DEPENDENT
            )
        )
    return [generate_scene(spec, seed * 1000 + k) for k, spec in enumerate(specs)]


def _bench100(seed: int) -> list[Scene]:
    """The frozen reporting suite: 77 independent (55 macro, 14 category, 8 attribute) and 23 dependent scenes."""
    return _planning_suite(seed, "b100", 55, 14, 8, 23)


def _dev(seed: int) -> list[Scene]:
    """The dev suite (30 scenes in bench100's proportions, its own seed): tune and debug here, not on bench100."""
    return _planning_suite(seed, "dev", 16, 4, 3, 7)


def _train(seed: int) -> list[Scene]:
    """The paper's training set for JS-Trans: 8 baseline and 45 variant single-pair scenes."""
    rng = random.Random(seed)
    scenes: list[Scene] = []
    for i in range(8):
        spec = SceneSpec(
            scene_id=f"train_base{i + 1:02d}",
            n_pairs=1,
            forced_variant=Variant.BASELINE,
            pair_types=(PairType.CIRCLE_PEG_IN_HOLE,),
        )
        scenes.append(generate_scene(spec, seed * 1000 + i))
    variants = [Variant.NONSTANDARD_POSE, Variant.GRIPPER_HOLDING, Variant.STACKING, Variant.MISALIGNED]
    for i in range(45):
        variant = variants[i % len(variants)]
        types = (
            (PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE)
            if variant is Variant.MISALIGNED
            else tuple(PairType)
        )
        spec = SceneSpec(
            scene_id=f"train_var{i + 1:02d}",
            n_pairs=1,
            forced_variant=variant,
            pair_types=tuple(rng.sample(types, len(types))),
        )
        scenes.append(generate_scene(spec, seed * 1000 + 100 + i))
    return scenes


TRIAL_SUBGROUPS: dict[str, dict[str, object]] = {
    # The paper's VI-C subgroups: planning dominated by pruning the LLM's basic plan, by supportive actions,
    # and mixed edge cases. Small scenes (2-3 pairs) so a full simulated trial stays affordable.
    "llm": {"pair_variants": (Variant.NONSTANDARD_POSE,), "variant_rate": 0.8, "holding_rate": 0.0},
    "supp": {"pair_variants": (Variant.STACKING, Variant.MISALIGNED), "variant_rate": 0.9, "holding_rate": 0.5},
    "mixed": {"variant_rate": 0.6, "holding_rate": 0.3},
}


def _trials(seed: int, per_subgroup: int, prefix: str = "trial") -> list[Scene]:
    """Execution trial scenes: independent and dependent groups, each in the three subgroups of
    ``per_subgroup`` scenes (ids ``<prefix>_<i|d>_<subgroup><nn>``)."""
    rng = random.Random(seed)
    scenes: list[Scene] = []
    k = 0
    for dependency, tag in ((Dependency.INDEPENDENT, "i"), (Dependency.DEPENDENT, "d")):
        for subgroup, options in TRIAL_SUBGROUPS.items():
            for n in range(per_subgroup):
                spec = SceneSpec(
                    scene_id=f"{prefix}_{tag}_{subgroup}{n + 1:02d}",
                    n_pairs=rng.choice((2, 3)),
                    dependency=dependency,
                    **options,  # type: ignore[arg-type]
                )
                scenes.append(generate_scene(spec, seed * 1000 + k))
                k += 1
    return scenes


def _trials60(seed: int) -> list[Scene]:
    """The execution trial suite mirroring the paper's real-robot evaluation (VI-C): 30 independent and
    30 dependent scenes, each group in three subgroups of 10."""
    return _trials(seed, 10)


def _holdout30(seed: int) -> list[Scene]:
    """The held-out execution suite: trials60's recipe with its own seed, 5 scenes per subgroup."""
    return _trials(seed, 5, prefix="hold")


SUITES: dict[str, tuple[int, Callable[[int], list[Scene]]]] = {
    "bench100": (BENCH100_SEED, _bench100),
    "train": (TRAIN_SEED, _train),
    "dev": (DEV_SEED, _dev),
    "trials60": (TRIALS_SEED, _trials60),
    "holdout30": (HOLDOUT_SEED, _holdout30),
    "stress": (STRESS_SEED, stress_scenes),
    "s0_ref": (0, lambda _seed: [s0_ref()]),
}
"""Suite name -> (seed, scene factory)."""

FROZEN_SUITES = ("bench100", "trials60", "holdout30", "stress")
"""Reporting suites: never choose prompts, thresholds, examples or skill fixes by looking at them."""
TUNING_SUITES = ("train", "dev")
"""What may be used to train, tune and debug."""


def generate_suite(name: str, seed: int | None = None) -> Suite:
    """Regenerate a suite (the committed copy is what benchmarks use; see :func:`load_suite`)."""
    default_seed, factory = SUITES[_known_suite(name)]
    used = default_seed if seed is None else seed
    return Suite(
        name=name,
        seed=used,
        generator=f"pegboard scenes generate {name} --seed {used}",
        scenes=factory(used),
    )


def _known_suite(name: str) -> str:
    """``name`` if it is a registered suite; a KeyError listing the known ones otherwise.

    Suite names come from the command line: checking them against the registry (never joining an unchecked name
    into a path) keeps ``../models/jstrans/metrics`` from loading an arbitrary file as a suite.
    """
    if name not in SUITES:
        raise KeyError(f"unknown suite {name!r}; known: {', '.join(SUITES)}")
    return name


def suite_path(name: str) -> Path:
    """Where the committed copy of a registered suite lives (inside the installed package's data).

    Raises:
        KeyError: ``name`` is not a registered suite.
    """
    return Path(str(resources.files("pegboard") / "data" / "suites" / f"{_known_suite(name)}.json"))


def load_suite(name: str) -> Suite:
    """Load the committed copy of a registered suite.

    Raises:
        KeyError: ``name`` is not a registered suite, or its committed copy is missing.
    """
    path = suite_path(name)
    if not path.exists():
        raise KeyError(f"suite {name!r}: its committed copy {path} does not exist; "
                       f"run 'pegboard scenes generate {name}'")
    return Suite.model_validate_json(path.read_text(encoding="utf-8"))


def suite_json(suite: Suite) -> str:
    """Canonical JSON text of a suite (what is committed; stable across runs)."""
    return suite.model_dump_json(indent=1) + "\n"


def suite_stats(suite: Suite) -> dict[str, object]:
    """Counts that describe a suite: scenes, dependency split, goal pairs by type, variants, task modes."""
    pair_types: Counter[str] = Counter()
    variants: Counter[str] = Counter()
    modes: Counter[str] = Counter()
    deps: Counter[str] = Counter()
    parts = 0
    for scene in suite.scenes:
        deps[scene.dependency.value] += 1
        modes[scene.task.mode.value] += 1
        parts += len(scene.parts)
        for v in scene.variants:
            variants[v.value] += 1
        for pair in scene.goal_pairs:
            pair_types[pair.type.value] += 1
    n_pairs = sum(pair_types.values())
    return {
        "suite": suite.name,
        "scenes": len(suite.scenes),
        "independent": deps.get("independent", 0),
        "dependent": deps.get("dependent", 0),
        "goal_pairs": n_pairs,
        "pairs_per_scene": round(n_pairs / max(1, len(suite.scenes)), 2),
        "parts": parts,
        "pair_types": dict(sorted(pair_types.items())),
        "variants": dict(sorted(variants.items())),
        "task_modes": dict(sorted(modes.items())),
    }
