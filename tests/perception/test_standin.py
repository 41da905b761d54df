"""The noisy-truth stand-in owns identity: its own ids and order, relations derived from noisy geometry and
missed at the documented rates, hub stubs measured with noise."""

from __future__ import annotations

import math

import pytest

from pegboard.evaluation.association import associate
from pegboard.model import Observation, Scene, Suite
from pegboard.perception import NoisyTruthPerception, oracle_observation
from pegboard.perception.standin import INSTANCE_ID_FORMAT, PROFILES, SIZE_NOISE_MM, relation_miss_rate
from pegboard.world.perceived import perceived_part


def _relations(obs: Observation, scene: Scene) -> tuple[set[tuple[str, str]], set[tuple[str, str]]]:
    """Perceived (rests_on, mounted_on) relations in scene ids."""
    ids = associate(obs, scene)
    rests = {(ids[i.id], ids[i.rests_on]) for i in obs.instances if i.rests_on}
    mounts = {(ids[i.id], ids[i.mounted_on]) for i in obs.instances if i.mounted_on}
    return rests, mounts


def _truth(scene: Scene) -> tuple[set[tuple[str, str]], set[tuple[str, str]]]:
    return ({(p.id, p.rests_on) for p in scene.parts if p.rests_on},
            {(p.id, p.mounted_on) for p in scene.parts if p.mounted_on})


def test_ids_are_perceptions_own_and_order_is_not_the_scenes(bench100: Suite) -> None:
    perception = NoisyTruthPerception(seed=0)
    reordered = 0
    for scene in bench100.scenes:
        obs = perception.observe(scene)
        ids = [i.id for i in obs.instances]
        assert ids == [INSTANCE_ID_FORMAT.format(category=perceived_part(i).kind.value, index=n)
                       for n, i in enumerate(obs.instances)]
        assert not set(ids) & {p.id for p in scene.parts}
        mapping = associate(obs, scene)
        assert len(mapping) == len(scene.parts), scene.id
        reordered += [mapping[i] for i in ids] != [p.id for p in scene.parts]
        # Raster order of the box centres: row bands top to bottom.
        rows = [0.5 * (i.box_px[1] + i.box_px[3]) // 24 for i in obs.instances]
        assert rows == sorted(rows)
    assert reordered >= 95


def test_observation_is_deterministic_per_seed_and_scene(bench100: Suite) -> None:
    scene = bench100.scenes[3]
    a = NoisyTruthPerception(seed=4).observe(scene)
    b = NoisyTruthPerception(seed=4).observe(scene)
    c = NoisyTruthPerception(seed=5).observe(scene)
    assert a.model_dump_json() == b.model_dump_json()
    assert a.model_dump_json() != c.model_dump_json()


def test_relations_come_from_geometry_when_nothing_is_missed(bench100: Suite) -> None:
    perception = NoisyTruthPerception(seed=0, rests_miss_rate=0.0, mount_miss_rate=0.0)
    wrong = 0
    for scene in bench100.scenes:
        wrong += _relations(perception.observe(scene), scene) != _truth(scene)
    assert wrong == 0


def test_documented_miss_rates_follow_the_profiles() -> None:
    for profile, groups in PROFILES.items():
        assert relation_miss_rate(profile, "rests_on") == pytest.approx(1.0 - groups["visibility"].accuracy)
        assert relation_miss_rate(profile, "mounted_on") == pytest.approx(1.0 - groups["gear_shaft_exist"].accuracy)
    assert relation_miss_rate("finetuned", "rests_on") == pytest.approx(0.005)
    with pytest.raises(ValueError, match="probability"):
        NoisyTruthPerception(rests_miss_rate=1.5)


@pytest.mark.parametrize("rate", [0.3, 0.137])
def test_relations_are_missed_at_the_set_rate_over_a_suite(bench100: Suite, rate: float) -> None:
    true_rel = missed = spurious = 0
    for seed in range(3):
        perception = NoisyTruthPerception(seed=seed, rests_miss_rate=rate, mount_miss_rate=rate)
        for scene in bench100.scenes:
            rests, mounts = _relations(perception.observe(scene), scene)
            t_rests, t_mounts = _truth(scene)
            true_rel += len(t_rests) + len(t_mounts)
            missed += len(t_rests - rests) + len(t_mounts - mounts)
            spurious += len(rests - t_rests) + len(mounts - t_mounts)
    assert spurious == 0
    sd = math.sqrt(true_rel * rate * (1 - rate))
    assert abs(missed - rate * true_rel) < 4 * sd, (missed, true_rel)


def test_hub_stubs_are_measured_with_noise(bench100: Suite) -> None:
    errors = []
    for scene in bench100.scenes[:40]:
        obs = NoisyTruthPerception(seed=0).observe(scene)
        for inst_id, part_id in associate(obs, scene).items():
            part = scene.part(part_id)
            if part.stub_mm is not None:
                errors.append(obs.instance(inst_id).stub_mm - part.stub_mm)
    assert errors and all(abs(e) < 6 * SIZE_NOISE_MM for e in errors)
    assert sum(e != 0 for e in errors) > len(errors) // 2


def test_oracle_backend_is_the_truth_under_scene_ids(bench100: Suite) -> None:
    scene = bench100.scenes[0]
    obs = oracle_observation(scene)
    assert obs.backend == "oracle" and [i.id for i in obs.instances] == [p.id for p in scene.parts]
    assert _relations(obs, scene) == _truth(scene)
