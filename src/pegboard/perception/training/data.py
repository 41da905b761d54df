"""Rendered training and evaluation data for learned perception: frames plus labels from the scene truth.

Splits:

- ``train``: scenes generated for perception only, from seed :data:`PERCEPTION_TRAIN_SEED`, rendered with domain
  randomisation (:func:`~pegboard.execution.render.random_appearance`). Used to fit the weights.
- ``val``: the same recipe from seed :data:`PERCEPTION_VAL_SEED`. Used for model selection and detector AP.
- ``bench100`` (and any other frozen suite): the reporting scenes rendered with the cell's own look. Used only
  to report Table IV; never to fit or select anything. :func:`check_disjoint` proves no such scene (nor a copy of
  one under another id) is in ``train`` or ``val``.

A sample is one ``.npz`` per scene: ``rgb`` (H, W, 3) uint8, ``depth_mm`` (H, W) uint16, ``instance_map`` (H, W)
int16 (index into the instance list, -1 elsewhere) and ``meta`` (JSON text: the camera model and, per instance,
its part id, detector category, box, visible pixels and the true label of every Table I group). Files are
written atomically and a run skips the scenes already written, so generation resumes after Ctrl-C.

Labels. Categories and group labels come from the scene truth through
:func:`pegboard.perception.standin.true_labels` (the same rule Table IV is scored with). ``visibility`` is
"occluded" when another part rests on the instance or is inserted in it, which is what the planner needs to know;
the rendered visible fraction is kept beside it (``visible_px``) for analysis. Instances with fewer than
:data:`MIN_LABELLED_PX` visible pixels are not labelled (no detector can be asked to find them).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from pegboard.model import Category, Dependency, Scene
from pegboard.model.frame import CameraModel, RGBDFrame
from pegboard.perception.standin import category_of, true_labels
from pegboard.perception.training.beside import run_beside

PERCEPTION_TRAIN_SEED = 6200
PERCEPTION_VAL_SEED = 6300
SPLIT_SEEDS: dict[str, int] = {"train": PERCEPTION_TRAIN_SEED, "val": PERCEPTION_VAL_SEED}
MAX_SCENES_PER_SPLIT = 1000
"""Scene k of a split uses generator seed ``split_seed * 1000 + k``, so k stays below 1000 to keep the seed
ranges of the splits and the suites (bench100 20260000+, trials60 3060000+, ...) apart."""
MIN_LABELLED_PX = 12
"""Visible pixels below which an instance gets no label (a sliver behind another part)."""
CATEGORY_IDS: dict[Category, int] = {Category.PEG: 1, Category.HOLE: 2, Category.GEAR: 3, Category.GRIPPER: 4}
"""Detector class ids (0 is background)."""


@dataclass(frozen=True)
class InstanceLabel:
    """The labels of one instance of a rendered sample."""

    index: int
    part_id: str
    category: Category
    box_px: tuple[int, int, int, int]
    """x0, y0, x1, y1 of the visible mask (inclusive-exclusive)."""
    visible_px: int
    labels: dict[str, str]


@dataclass(frozen=True)
class RenderSample:
    """One rendered scene with its labels."""

    scene_id: str
    frame: RGBDFrame
    instance_map: np.ndarray
    instances: tuple[InstanceLabel, ...]

    def mask(self, index: int) -> np.ndarray:
        """Boolean visible mask of instance ``index``."""
        return self.instance_map == index


def perception_scenes(split: str, n: int) -> list[Scene]:
    """``n`` scenes of a perception split: bench100-like mixes of 1-8 pairs, more variants and held parts."""
    if split not in SPLIT_SEEDS:
        raise KeyError(f"unknown perception split {split!r}; known: {', '.join(SPLIT_SEEDS)}")
    if not 0 < n <= MAX_SCENES_PER_SPLIT:
        raise ValueError(f"a perception split has 1 to {MAX_SCENES_PER_SPLIT} scenes, asked for {n}")
    from pegboard.scenes.generator import GenerationError, SceneSpec, generate_scene

    seed = SPLIT_SEEDS[split]
    rng = random.Random(seed)
    scenes: list[Scene] = []
    k = 0
    while len(scenes) < n:
        if k >= MAX_SCENES_PER_SPLIT:
            raise RuntimeError(f"perception split {split}: could not generate {n} scenes")
        spec = SceneSpec(
            scene_id=f"p{split}_{len(scenes):04d}",
            n_pairs=rng.choice((1, 2, 3, 4, 5, 6, 7, 8)),
            dependency=Dependency.DEPENDENT if rng.random() < 0.3 else Dependency.INDEPENDENT,
            variant_rate=rng.uniform(0.3, 0.8),
            holding_rate=rng.uniform(0.1, 0.5),
        )
        try:
            scenes.append(generate_scene(spec, seed * 1000 + k))
        except GenerationError:
            pass
        k += 1
    return scenes


def scene_fingerprint(scene: Scene) -> str:
    """A digest of a scene's content (parts by catalogue entry, pose and relations), independent of its id and
    of its part ids and their order: two scenes with the same fingerprint are copies of each other."""
    rows = sorted(
        (p.catalogue_id, round(p.pose.x_m, 4), round(p.pose.y_m, 4), round(p.pose.z_m, 4),
         round(p.pose.yaw_deg, 1), p.in_gripper, p.rests_on is not None)
        for p in scene.parts
    )
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()


def check_disjoint(training: Iterable[Scene], reporting: Iterable[Scene]) -> None:
    """Raise ``ValueError`` naming the first training scene that is a reporting scene or a copy of one."""
    forbidden = {scene_fingerprint(s): s.id for s in reporting}
    for scene in training:
        hit = forbidden.get(scene_fingerprint(scene))
        if hit is not None:
            raise ValueError(f"perception training scene {scene.id} is a copy of reporting scene {hit}")


def label_render(scene: Scene, instance_map: np.ndarray, part_ids: Sequence[str]) -> tuple[InstanceLabel, ...]:
    """Labels of every part with at least :data:`MIN_LABELLED_PX` visible pixels."""
    by_id = {p.id: p for p in scene.parts}
    out: list[InstanceLabel] = []
    for k, pid in enumerate(part_ids):
        mask = instance_map == k
        count = int(mask.sum())
        if count < MIN_LABELLED_PX:
            continue
        rows, cols = np.nonzero(mask)
        part = by_id[pid]
        out.append(InstanceLabel(
            index=k, part_id=pid, category=category_of(part),
            box_px=(int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1),
            visible_px=count, labels=true_labels(scene, part),
        ))
    return tuple(out)


def write_sample(path: Path, sample: RenderSample) -> None:
    """Write one sample atomically (a temporary file renamed into place)."""
    cam = sample.frame.camera
    meta = {
        "scene_id": sample.scene_id,
        "camera": {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx,
                   "cy": cam.cy, "position_m": list(cam.position_m), "rotation": [list(r) for r in cam.rotation]},
        "instances": [{"index": i.index, "part_id": i.part_id, "category": i.category.value,
                       "box_px": list(i.box_px), "visible_px": i.visible_px, "labels": i.labels}
                      for i in sample.instances],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, rgb=sample.frame.rgb, depth_mm=sample.frame.depth_mm,
                            instance_map=sample.instance_map.astype(np.int16), meta=np.array(json.dumps(meta)))
    os.replace(tmp, path)


def read_sample(path: Path) -> RenderSample:
    """Read a sample written by :func:`write_sample`; ``ValueError`` naming the file if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            rgb, depth, imap, meta_text = z["rgb"], z["depth_mm"], z["instance_map"], str(z["meta"])
        meta = json.loads(meta_text)
        c = meta["camera"]
        camera = CameraModel(width=int(c["width"]), height=int(c["height"]), fx=float(c["fx"]), fy=float(c["fy"]),
                             cx=float(c["cx"]), cy=float(c["cy"]),
                             position_m=tuple(float(v) for v in c["position_m"]),  # type: ignore[arg-type]
                             rotation=tuple(tuple(float(v) for v in r) for r in c["rotation"]))  # type: ignore[arg-type]
        instances = tuple(
            InstanceLabel(index=int(i["index"]), part_id=str(i["part_id"]), category=Category(i["category"]),
                          box_px=tuple(int(v) for v in i["box_px"]),  # type: ignore[arg-type]
                          visible_px=int(i["visible_px"]), labels={str(k): str(v) for k, v in i["labels"].items()})
            for i in meta["instances"]
        )
        return RenderSample(scene_id=str(meta["scene_id"]), frame=RGBDFrame(rgb=rgb, depth_mm=depth, camera=camera),
                            instance_map=imap.astype(np.int32), instances=instances)
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise ValueError(f"{path}: not a perception sample ({err})") from err


def sample_paths(root: Path, split: str) -> list[Path]:
    """The sample files of a split under ``root``, sorted by name."""
    return sorted((root / split).glob("*.npz"))


def render_split(root: Path, split: str, scenes: Sequence[Scene], *, randomise: bool, seed: int,
                 progress: bool = True, jobs: int = 1) -> list[Path]:
    """Render ``scenes`` into ``root/split`` (skipping scenes already there) and return every sample path.

    ``randomise`` draws a domain-randomised appearance per scene from ``seed`` and the scene's index;
    otherwise the cell's own look is used. Depth noise is seeded the same way. ``jobs=2`` renders every other
    scene in a spawned worker process (the renderer uses one core): each sample is a function of ``seed``, the
    scene and its index only, so the files are the same either way.
    """
    from rich.progress import Progress

    if jobs not in (1, 2):
        raise ValueError(f"jobs={jobs}: rendering runs in 1 or 2 processes")
    out = root / split
    paths = [out / f"{s.id}.npz" for s in scenes]
    todo = [(k, s, p) for k, (s, p) in enumerate(zip(scenes, paths, strict=True)) if not p.exists()]
    with Progress(disable=not progress) as bar:
        task = bar.add_task(f"render {split}", total=len(todo))
        if jobs == 1 or len(todo) < 2:
            _render_samples(todo, randomise=randomise, seed=seed, advance=lambda: bar.advance(task))
        else:
            run_beside([partial(_render_samples, todo[1::2], randomise=randomise, seed=seed)],
                       partial(_render_samples, todo[0::2], randomise=randomise, seed=seed,
                               advance=lambda: bar.advance(task, 2)))
            bar.update(task, completed=len(todo))
    return paths


def _render_samples(todo: Sequence[tuple[int, Scene, Path]], *, randomise: bool, seed: int,
                    advance: Callable[[], None] | None = None) -> None:
    """Render and write the ``(index, scene, path)`` items of :func:`render_split` (module level for a worker)."""
    from pegboard.execution.render import ObservationRenderer, random_appearance

    with ObservationRenderer() as renderer:
        for k, scene, path in todo:
            rng = np.random.default_rng([seed, k])
            look = random_appearance(scene, rng) if randomise else None
            render = renderer.render(scene, look, seed=int(rng.integers(2**31)), alone_counts=False)
            labels = label_render(scene, render.truth.instance_map, render.truth.part_ids)
            write_sample(path, RenderSample(scene.id, render.frame, render.truth.instance_map, labels))
            if advance is not None:
                advance()
