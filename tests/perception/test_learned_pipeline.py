"""Learned perception's assembly on real renders: geometry from depth, relations, hidden shafts, ids, boundaries.

The semantic stage is replaced here by a clearly named test fake that answers with labels the test gives it,
so these tests check what the assembly does with masks, depth and labels (the CLIP model has its own tests).
"""

from __future__ import annotations

import ast
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pegboard.evaluation.association import associate
from pegboard.model import SEMANTIC_GROUPS, Category, Observation, Scene
from pegboard.model.frame import RGBDFrame
from pegboard.perception.learned.geometry import filtered_depth_m, measure, min_width
from pegboard.perception.learned.pipeline import FramePerception, SizeCalibration, hidden_shaft
from pegboard.perception.oracle import truth_detections
from pegboard.perception.standin import true_labels
from pegboard.scenes.suites import load_suite

pytest.importorskip("mujoco")

LEARNED_DIR = Path(__file__).resolve().parents[2] / "src" / "pegboard" / "perception" / "learned"


@dataclass(frozen=True)
class _Sem:
    groups: dict[str, dict[str, float]]
    logits: dict[str, dict[str, float]]
    embedding: list[float]


class FakeSemanticFromLabels:
    """Test fake for the CLIP stage: one-hot distributions of the labels it was constructed with, in order."""

    def __init__(self, labels: list[dict[str, str]], soft: dict[int, dict[str, dict[str, float]]] | None = None
                 ) -> None:
        self.labels = labels
        self.soft = soft or {}
        """Item index -> group -> a distribution to answer instead of the one-hot label."""

    def classify(self, frame: RGBDFrame, items: list[tuple[np.ndarray, Category]]) -> list[_Sem]:
        assert len(items) == len(self.labels)
        out = []
        for k, labels in enumerate(self.labels):
            g = {n: {lab: (1.0 if lab == v else 0.0) for lab in SEMANTIC_GROUPS[n].labels} for n, v in labels.items()}
            g.update(self.soft.get(k, {}))
            out.append(_Sem(g, g, [0.0, 1.0]))
        return out


def _scene(scene_id: str) -> Scene:
    return next(s for s in load_suite("train").scenes if s.id == scene_id)


@pytest.fixture(scope="module")
def renders() -> dict[str, object]:
    from pegboard.execution.render import ObservationRenderer

    with ObservationRenderer() as r:
        return {sid: r.render(_scene(sid), seed=3, alone_counts=False)
                for sid in ("train_var01", "train_var03", "train_var02", "train_var19")}


def _observe(scene: Scene, render: object, calibration: SizeCalibration | None = None,  # type: ignore[no-untyped-def]
             soft: dict[str, dict[str, dict[str, float]]] | None = None, pairing_prior: float | None = None):
    """Observe a render with the labels of the truth; ``soft`` replaces some parts' (by part id) distributions."""
    truth = render.truth  # type: ignore[attr-defined]
    dets = truth_detections(scene, truth.instance_map, truth.part_ids)
    seen = [p for k, p in enumerate(scene.parts) if int((truth.instance_map == k).sum()) >= 12]
    soft_by_index = {k: soft[p.id] for k, p in enumerate(seen) if soft and p.id in soft}
    sem = FakeSemanticFromLabels([true_labels(scene, p) for p in seen], soft_by_index)
    perception = FramePerception(sem, calibration or SizeCalibration.load(), backend="test")
    if pairing_prior is not None:
        perception = FramePerception(sem, perception.calibration, backend="test", pairing_prior_nats=pairing_prior)
    return perception.observe(render.frame, dets, scene_id=scene.id)  # type: ignore[attr-defined]


def test_positions_from_depth_are_within_a_few_millimetres(renders: dict[str, object]) -> None:
    scene = _scene("train_var03")
    obs = _observe(scene, renders["train_var03"])
    ids = associate(obs, scene)
    parts = {p.id: p for p in scene.parts}
    assert len(ids) == len(scene.parts)
    for inst in obs.instances:
        part = parts[ids[inst.id]]
        if part.kind.value == "gripper":
            continue
        err = math.hypot(inst.pose.x_m - part.pose.x_m, inst.pose.y_m - part.pose.y_m) * 1000.0
        assert err < 3.0, (part.id, err)


def test_stacked_part_rests_on_what_depth_shows_under_it(renders: dict[str, object]) -> None:
    scene = _scene("train_var03")  # peg_2 rests on another part
    obs = _observe(scene, renders["train_var03"])
    ids = associate(obs, scene)
    inv = {v: k for k, v in ids.items()}
    stacked = next(p for p in scene.parts if p.rests_on)
    inst = obs.instance(inv[stacked.id])
    assert inst.rests_on == inv[stacked.rests_on]
    assert inst.pose.z_m > 0.01  # it stands on the other part's top, not the table
    others = [i for i in obs.instances if i.id != inst.id]
    assert all(i.rests_on is None for i in others)


def test_gear_on_an_occluded_shaft_gets_an_inferred_shaft(renders: dict[str, object]) -> None:
    scene = _scene("train_var01")  # gear_1 is mounted on a shaft the gear hides
    render = renders["train_var01"]
    truth = render.truth  # type: ignore[attr-defined]
    gear = next(p for p in scene.parts if p.mounted_on)
    shaft_pixels = int((truth.instance_map == truth.part_ids.index(gear.mounted_on)).sum())
    obs = _observe(scene, render)
    ids = associate(obs, scene)
    inv = {v: k for k, v in ids.items()}
    mounted = obs.instance(inv[gear.id])
    assert mounted.mounted_on is not None
    carrier = obs.instance(mounted.mounted_on)
    assert ids.get(carrier.id) == gear.mounted_on
    if shaft_pixels < 12:  # not detected at all: the shaft was inferred from the gear's height
        assert carrier.score == 0.0
        assert carrier.label("gear_shaft_exist") == "with gear shaft"


def test_a_peg_read_unsure_takes_the_shape_of_the_hole_it_fits(renders: dict[str, object]) -> None:
    scene = _scene("train_var03")  # peg_1 (square L) fits hole_1 (square L); peg_2 (square S) fits no hole
    unsure = {"peg_identity": {"circle peg": 0.5, "hexagon peg": 0.1, "square peg": 0.4}}
    soft = {"peg_1": unsure, "peg_2": unsure}

    def shapes(obs: Observation) -> dict[str, str]:
        ids = associate(obs, scene)
        return {ids[i.id]: i.label("peg_identity") for i in obs.instances if i.id in ids and ids[i.id] in soft}

    alone = _observe(scene, renders["train_var03"], soft=soft, pairing_prior=0.0)
    assert shapes(alone) == {"peg_1": "circle peg", "peg_2": "circle peg"}  # each part read on its own
    paired = _observe(scene, renders["train_var03"], soft=soft)
    assert shapes(paired) == {"peg_1": "square peg", "peg_2": "circle peg"}
    ids = associate(paired, scene)
    peg = next(i for i in paired.instances if ids.get(i.id) == "peg_1")
    assert peg.groups["peg_identity"]["square peg"] == pytest.approx(1.0)  # the product with a sure square hole
    assert peg.size_mm == 22.0  # measured again as a square peg
    hole = next(i for i in paired.instances if ids.get(i.id) == "hole_1")
    assert hole.label("hole_identity") == "square hole"


def test_a_shaft_whose_size_the_pin_leaves_open_takes_the_size_the_gear_bore_fits(
        renders: dict[str, object]) -> None:
    scene = _scene("train_var19")  # gear_1 (spur M, bore 8.5 mm) goes on shaft_1 (M, 8 mm)
    loaded = SizeCalibration.load()
    flat = [r for r in loaded.entries if r[0] == "shaft"][0]
    # every shaft entry measures alike: the pin alone cannot tell the size (nearest-entry ties go to the smallest)
    blind = SizeCalibration(tuple((*r[:4], flat[4], flat[5]) if r[0] == "shaft" else r for r in loaded.entries))

    def shaft_size(obs: Observation) -> float | None:
        ids = associate(obs, scene)
        return next(i.size_mm for i in obs.instances if ids.get(i.id) == "shaft_1")

    assert shaft_size(_observe(scene, renders["train_var19"], blind, pairing_prior=0.0)) == 6.0
    assert shaft_size(_observe(scene, renders["train_var19"], blind)) == 8.0


def test_a_gear_mask_spilling_onto_the_table_still_sits_on_its_hidden_shaft(renders: dict[str, object]) -> None:
    from dataclasses import replace

    from scipy import ndimage

    scene = _scene("train_var01")  # gear_1 (hub) is mounted on shaft_1, which the gear hides
    render = renders["train_var01"]
    truth = render.truth  # type: ignore[attr-defined]
    dets = truth_detections(scene, truth.instance_map, truth.part_ids)
    gear_mask = truth.instance_map == truth.part_ids.index("gear_1")
    # a detector's mask edge: two pixels wider all round, onto the table
    spilled = [replace(d, mask=ndimage.binary_dilation(d.mask, iterations=2)) if np.array_equal(d.mask, gear_mask)
               else d for d in dets]
    seen = [p for k, p in enumerate(scene.parts) if int((truth.instance_map == k).sum()) >= 12]
    perception = FramePerception(FakeSemanticFromLabels([true_labels(scene, p) for p in seen]),
                                 SizeCalibration.load(), backend="test")
    obs = perception.observe(render.frame, spilled, scene_id=scene.id)  # type: ignore[attr-defined]
    ids = associate(obs, scene)
    gear = next(i for i in obs.instances if ids.get(i.id) == "gear_1")
    assert gear.mounted_on is not None and gear.pose.z_m > 0.002


def test_held_part_is_seen_between_the_fingers(renders: dict[str, object]) -> None:
    scene = _scene("train_var02")  # peg_2 in the gripper
    obs = _observe(scene, renders["train_var02"])
    ids = associate(obs, scene)
    assert scene.held_part in ids.values()
    held = obs.instance(next(k for k, v in ids.items() if v == scene.held_part))
    assert held.rests_on is None and held.pose.z_m > 0.1


def test_ids_follow_the_shared_scheme_and_raster_order(renders: dict[str, object]) -> None:
    scene = _scene("train_var03")
    obs = _observe(scene, renders["train_var03"])
    assert [int(i.id[-2:]) for i in obs.instances] == list(range(len(obs.instances)))
    assert all(i.id.rstrip("0123456789") in {"peg", "hole", "gear", "shaft", "gripper"} for i in obs.instances)
    assert {i.id for i in obs.instances}.isdisjoint({p.id for p in scene.parts} - {"gripper"})


def test_no_detection_gives_an_empty_observation_and_a_warning(renders: dict[str, object],
                                                               caplog: pytest.LogCaptureFixture) -> None:
    render = renders["train_var03"]
    perception = FramePerception(FakeSemanticFromLabels([]), SizeCalibration.load(), backend="test")
    with caplog.at_level(logging.WARNING):
        obs = perception.observe(render.frame, [], scene_id="x")  # type: ignore[attr-defined]
    assert obs.instances == []
    assert "no part is in view" in caplog.text


def test_measure_returns_none_without_depth(renders: dict[str, object]) -> None:
    render = renders["train_var03"]
    frame = render.frame  # type: ignore[attr-defined]
    depth = filtered_depth_m(frame)
    assert measure(frame, depth, np.zeros_like(frame.depth_mm, dtype=bool)) is None


def test_min_width_of_a_square_is_its_side_at_any_turn() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-8.0, 8.0, (4000, 2))
    for deg in (0.0, 20.0, 45.0):
        a = math.radians(deg)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        assert min_width(pts @ rot.T) == pytest.approx(16.0 * 0.96, abs=0.4)  # 2nd-98th percentile extent


def test_size_calibration_snaps_to_the_nearest_catalogue_entry(renders: dict[str, object]) -> None:
    calib = SizeCalibration(entries=(("peg", "circle", 10.0, None, 7.0, 9.0), ("peg", "circle", 16.0, None, 12.0,
                                                                                14.0)))
    scene = _scene("train_var03")
    obs = _observe(scene, renders["train_var03"], calib)
    for inst in obs.instances:
        if inst.category is Category.PEG and inst.label("peg_identity") == "circle peg" \
                and inst.label("gear_shaft_exist") == "no gear shaft":
            assert inst.size_mm in (10.0, 16.0)


def test_hidden_shaft_is_a_valid_occluded_circle_shaft() -> None:
    from pegboard.model import Instance, Pose

    gear = Instance(id="g", category=Category.GEAR, box_px=(0, 0, 10, 10), pose=Pose(x_m=0.2, y_m=0.1, z_m=0.004),
                    size_mm=8.5, groups={"gear_identity": {"spur gear": 0.0, "hub gear": 1.0},
                                         "visibility": {"visible": 1.0, "occluded": 0.0},
                                         "graspable": {"grasped": 0.0, "free": 1.0}})
    shaft = hidden_shaft(gear)
    assert shaft.score == 0.0 and shaft.size_mm == 8.0 and shaft.pose.z_m == 0.0
    assert shaft.label("visibility") == "occluded" and shaft.label("peg_identity") == "circle peg"


def test_learned_path_never_reads_the_scene() -> None:
    """Static boundary: nothing under perception/learned imports the scene model, the suites, the generator, the
    simulator, the evaluation or the stand-in's truth labels."""
    forbidden_modules = ("pegboard.execution", "pegboard.evaluation", "pegboard.scenes.suites",
                         "pegboard.scenes.generator", "pegboard.perception.oracle", "pegboard.perception.training")
    forbidden_names = {"Scene", "true_labels", "category_of"}
    for path in sorted(LEARNED_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith(forbidden_modules), (path.name, node.module)
                assert not forbidden_names & {a.name for a in node.names}, (path.name, node.module)
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith(forbidden_modules) for a in node.names), path.name
