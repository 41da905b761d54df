"""Plain functions behind the stage-T command line (the CLI wires them; they print nothing)."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

from pegboard.model import LocalPlan, Scene
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.topo.graph import TopoError
from pegboard.planning.topo.pipeline import ABLATIONS, TopoConfig, merge
from pegboard.scenes import load_suite
from pegboard.world.checker import dry_run
from pegboard.world.goals import prerequisite_closure
from pegboard.world.oracle import local_plan
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.state import initial_state, part_kinds

LOG = logging.getLogger(__name__)


def oracle_local_plans(scene: Scene) -> list[LocalPlan]:
    """Ground-truth local plans of every pair the task needs: its goal pairs, then their prerequisites (the hub
    mount a requested gear-on-gear pair needs first, asked for or not)."""
    return [local_plan(scene, p) for p in prerequisite_closure(scene)]


def evaluate_on_scenes(
    scenes: Sequence[Scene],
    plans: dict[str, list[LocalPlan]],
    config: TopoConfig,
    *,
    perception_seed: int | None = None,
) -> dict[str, object]:
    """Merge each scene's local plans and dry-run the result on the true scene (Table A4 columns).

    ``perception_seed`` None uses the true initial state as S0_init; an int uses the noisy-truth stand-in's
    perceived state (what the pipeline sees). The stand-in names instances its own way, so the (scene-id)
    plans are then translated to instance ids, and the merged plan back, through the evaluation's association.
    """
    from pegboard.evaluation.association import associate, translate_local_plan, translate_step

    counts = {"independent": [0, 0], "dependent": [0, 0]}
    unmet = steps = inputs = 0
    failures: list[dict[str, object]] = []
    elapsed = 0.0
    for scene in scenes:
        to_scene: dict[str, str] = {}
        local = plans[scene.id]
        if perception_seed is None:
            s0, kinds = initial_state(scene), part_kinds(scene)
        else:
            obs = NoisyTruthPerception(seed=perception_seed).observe(scene)
            s0, kinds = perceived_state(obs), perceived_kinds(obs)
            to_scene = associate(obs, scene)
            to_instance = {part: inst for inst, part in to_scene.items()}
            local = [translate_local_plan(p, to_instance) for p in local]
        group = counts[scene.dependency.value]
        group[1] += 1
        start = time.perf_counter()
        try:
            result = merge(local, s0, kinds, scene.id, config)
        except TopoError as err:
            failures.append({"scene": scene.id, "error": str(err)})
            continue
        finally:
            elapsed += time.perf_counter() - start
        inputs += result.input_steps
        report = dry_run(scene, [translate_step(s.step, to_scene) for s in result.plan.steps],
                         gids=[s.gid for s in result.plan.steps])
        unmet += report.unmet_count
        steps += len(result.plan.steps)
        if report.executable:
            group[0] += 1
        else:
            failures.append({"scene": scene.id, "unmet": [f"{u.gid}: {', '.join(u.missing)}" for u in report.unmet],
                             "errors": report.errors})
    n = len(scenes)
    return {
        "scenes": n,
        "success_rate": round(100.0 * (counts["independent"][0] + counts["dependent"][0]) / n, 2),
        "independent": f"{counts['independent'][0]}/{counts['independent'][1]}",
        "dependent": f"{counts['dependent'][0]}/{counts['dependent'][1]}",
        "avg_unmet": round(unmet / n, 3),
        "avg_steps": round(steps / n, 2),
        "reduction_ratio_pct": round(100.0 * (1 - steps / inputs), 2) if inputs else 0.0,
        "topo_ms_per_scene": round(1000 * elapsed / n, 3),
        "failures": failures,
    }


def evaluate_oracle_topo(
    suite: str = "bench100", variants: Sequence[str] = tuple(ABLATIONS), perception_seed: int | None = None
) -> dict[str, dict[str, object]]:
    """Oracle local plans + TOPO (each A4 variant), dry-run on the truth: the TOPO-only upper bound."""
    scenes = load_suite(suite).scenes
    plans = {s.id: oracle_local_plans(s) for s in scenes}
    return {
        name: evaluate_on_scenes(scenes, plans, ABLATIONS[name], perception_seed=perception_seed) for name in variants
    }
