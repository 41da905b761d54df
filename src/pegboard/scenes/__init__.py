"""Parts catalogue, procedural scene generator and the committed benchmark suites."""

from pegboard.scenes.catalogue import CATALOGUE, CLEARANCE_MM, CatalogueEntry
from pegboard.scenes.generator import GenerationError, SceneSpec, generate_scene
from pegboard.scenes.stress import PARAPHRASES, STRESS_CLASSES, structural_variants
from pegboard.scenes.suites import SUITES, generate_suite, load_suite, s0_ref, suite_json, suite_path, suite_stats

__all__ = [
    "CATALOGUE",
    "CLEARANCE_MM",
    "PARAPHRASES",
    "STRESS_CLASSES",
    "SUITES",
    "CatalogueEntry",
    "GenerationError",
    "SceneSpec",
    "generate_scene",
    "generate_suite",
    "load_suite",
    "s0_ref",
    "structural_variants",
    "suite_json",
    "suite_path",
    "suite_stats",
]
