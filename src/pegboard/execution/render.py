"""The cell's observation camera: render any Scene as the RGB-D frame perception receives.

The observation view is a fixed camera with D435i-like colour intrinsics (640x480, fx = fy = 615 px), 0.9 m from
the middle of the workspace, in front of it and tilted 35 degrees from straight down (``execution.cell``'s
``OBSERVATION_*`` constants). It is not the paper's eye-in-hand camera, for two measured reasons:

- with the UR3's 0.5 m reach the wrist cannot rise high enough to see the whole 0.36 m x 0.78 m workspace in
  one 640x480 view (at the cell's observation pose the wrist camera sees about 0.33 m x 0.44 m);
- from straight above, the gripper hides the part it holds (0 visible pixels on 7 bench100 scenes with a held
  part), and the arm at its observation pose hides 28 % of the part pixels on the table (12 bench100 scenes).

From the tilted view, with the arm at the cell's observation pose (where execution starts, holding the held part
where the scene says), the arm hides none of the table parts' pixels and about 260-900 pixels of a held part are
seen between the fingers (20 train scenes).

Depth is z-depth in millimetres, quantised to 1 mm, with D435i-like noise: Gaussian with a standard deviation
that grows with the square of the distance (about 2.7 mm at 0.8 m), readings dropped at random and more often on
depth edges. The renderer's instance segmentation is returned as labels for training and evaluation only
(:class:`TruthMasks`); perception receives the :class:`~pegboard.model.frame.RGBDFrame` alone.

:class:`Appearance` is the domain randomisation of training renders: light placement and brightness, part and
table colours from a plausible palette, a procedural table texture, a camera pose jitter of a few millimetres
and degrees, and the depth-noise scale.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from pegboard.execution.cell import (
    OBSERVATION_CAMERA,
    Cell,
    build_cell,
)
from pegboard.execution.cell import OBSERVATION_HEIGHT_PX as HEIGHT_PX
from pegboard.execution.cell import OBSERVATION_WIDTH_PX as WIDTH_PX
from pegboard.execution.gl import new_renderer
from pegboard.model import PartKind, Scene
from pegboard.model.frame import CameraModel, RGBDFrame

DEPTH_SIGMA_MM_AT_1M = 4.2
"""Depth noise standard deviation at 1 m; it scales with z squared (stereo depth error)."""
DEPTH_DROPOUT = 0.004
"""Fraction of pixels with no depth reading anywhere."""
EDGE_DROPOUT = 0.25
"""Probability of no reading on a depth discontinuity (a step over :data:`EDGE_STEP_MM`)."""
EDGE_STEP_MM = 15.0
HEADLIGHT_AMBIENT = 0.3
HEADLIGHT_DIFFUSE = 0.3
LIGHT_SPECULAR = 0.1
LIGHT_CUTOFF_DEG = 80.0
"""Observation lighting: the cell's spot light and specular headlight wash flat tops out to white."""
VISIBILITY_ALONE_MIN_PX = 1
"""An instance that covers no pixel even when rendered alone is out of the view."""

PART_PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.85, 0.45, 0.15), (0.35, 0.45, 0.60), (0.20, 0.65, 0.35), (0.60, 0.60, 0.62), (0.75, 0.72, 0.68),
    (0.15, 0.15, 0.17), (0.80, 0.15, 0.12), (0.95, 0.80, 0.20), (0.25, 0.30, 0.75), (0.55, 0.35, 0.20),
    (0.90, 0.90, 0.88), (0.45, 0.20, 0.55), (0.30, 0.55, 0.60), (0.70, 0.55, 0.35),
)
"""Plausible part colours: anodised aluminium, plastics, brass, steel, black oxide."""
TABLE_PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.82, 0.80, 0.76), (0.60, 0.45, 0.30), (0.35, 0.35, 0.37), (0.90, 0.90, 0.90), (0.55, 0.60, 0.55),
)


@dataclass(frozen=True)
class Appearance:
    """One draw of the render's domain randomisation. The default is the cell's own look (evaluation renders)."""

    light_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    light_gain: float = 1.0
    part_rgb: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """Part id -> colour; parts not named keep the cell's colour for their kind."""
    table_rgb: tuple[float, float, float] | None = None
    table_texture_seed: int | None = None
    table_texture_amplitude: float = 0.0
    camera_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Small rotations of the camera about its own x, y and z axes."""
    depth_noise_scale: float = 1.0


def _vec3(values: np.ndarray | Sequence[float]) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in values)
    return (a, b, c)


def random_appearance(scene: Scene, rng: np.random.Generator) -> Appearance:
    """A domain-randomised appearance: colours, light, table texture, camera jitter (<= 4 mm, 1.5 deg), noise."""
    keep_cell_colours = rng.random() < 0.25
    part_rgb: dict[str, tuple[float, float, float]] = {}
    if not keep_cell_colours:
        for part in scene.parts:
            if part.kind is PartKind.GRIPPER:
                continue
            base = np.asarray(PART_PALETTE[int(rng.integers(len(PART_PALETTE)))])
            part_rgb[part.id] = _vec3(np.clip(base + rng.normal(0.0, 0.04, 3), 0.02, 0.98))
    return Appearance(
        light_offset_m=_vec3(rng.uniform(-0.4, 0.4, 3)),
        light_gain=float(rng.uniform(0.6, 1.3)),
        part_rgb=part_rgb,
        table_rgb=TABLE_PALETTE[int(rng.integers(len(TABLE_PALETTE)))],
        table_texture_seed=int(rng.integers(2**31)),
        table_texture_amplitude=float(rng.uniform(0.0, 0.18)),
        camera_offset_m=_vec3(rng.uniform(-0.004, 0.004, 3)),
        camera_tilt_deg=_vec3(rng.uniform(-1.5, 1.5, 3)),
        depth_noise_scale=float(rng.uniform(0.5, 1.5)),
    )


@dataclass(frozen=True)
class TruthMasks:
    """Renderer labels (training and evaluation only, never given to perception).

    ``instance_map`` holds, per pixel, the index into ``part_ids`` of the part seen there, or -1 (table, robot,
    background). ``alone_px`` counts each part's pixels when it is rendered with no other part in the cell, so
    ``visible_px / alone_px`` is its visible fraction; ``robot_map`` marks the arm and gripper.
    """

    part_ids: tuple[str, ...]
    instance_map: np.ndarray
    robot_map: np.ndarray
    visible_px: tuple[int, ...]
    alone_px: tuple[int, ...]

    def visible_fraction(self, part_id: str) -> float:
        """Visible pixels over pixels when rendered alone (0 for a part out of the view)."""
        k = self.part_ids.index(part_id)
        return self.visible_px[k] / self.alone_px[k] if self.alone_px[k] >= VISIBILITY_ALONE_MIN_PX else 0.0


@dataclass(frozen=True)
class Render:
    """A rendered observation: the frame perception gets and the labels it does not."""

    frame: RGBDFrame
    truth: TruthMasks


class ObservationRenderer:
    """Renders scenes from the observation camera. Holds one GL context; call :meth:`close` when done."""

    def __init__(self) -> None:
        self._renderer: mujoco.Renderer | None = None
        self._model: mujoco.MjModel | None = None

    def close(self) -> None:
        """Free the GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> ObservationRenderer:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def render(self, scene: Scene, appearance: Appearance | None = None, *, seed: int = 0,
               alone_counts: bool = True) -> Render:
        """Render ``scene`` (built as the execution cell, arm at its observation pose) with ``appearance``.

        ``seed`` drives the depth noise. ``alone_counts`` renders every part on its own as well (one extra
        segmentation pass per part) for the visibility labels; evaluation that needs no labels can skip it.
        """
        look = appearance or Appearance()
        cell = build_cell(scene, check_reach=False)
        self._apply(cell, look)
        mujoco.mj_forward(cell.model, cell.data)
        renderer = new_renderer(cell.model, HEIGHT_PX, WIDTH_PX)
        try:
            cam = int(cell.model.camera(OBSERVATION_CAMERA).id)
            rgb = _render_rgb(renderer, cell, cam)
            depth_m = _render_depth(renderer, cell, cam)
            geom_map = _render_geoms(renderer, cell, cam)
            part_ids = tuple(p.id for p in scene.parts)
            geoms_of = {p.id: _part_geoms(cell, p.id, p.kind) for p in scene.parts}
            instance_map = np.full(geom_map.shape, -1, dtype=np.int32)
            for k, pid in enumerate(part_ids):
                instance_map[np.isin(geom_map, geoms_of[pid])] = k
            body_map = np.where(geom_map >= 0, cell.model.geom_bodyid[np.maximum(geom_map, 0)], -1)
            robot_map = np.isin(body_map, np.fromiter(cell.robot_bodies, dtype=np.int64))
            table_geom = int(cell.model.geom("table").id)
            rgb = _texture_table(rgb, geom_map == table_geom, look)
            visible = tuple(int((instance_map == k).sum()) for k in range(len(part_ids)))
            alone = _alone_counts(renderer, cell, cam, [geoms_of[pid] for pid in part_ids]) if alone_counts \
                else visible
            camera = _camera_model(cell, cam)
        finally:
            renderer.close()
        rng = np.random.default_rng(seed)
        depth_mm = _noisy_depth(depth_m, rng, look.depth_noise_scale)
        return Render(
            frame=RGBDFrame(rgb=rgb, depth_mm=depth_mm, camera=camera),
            truth=TruthMasks(part_ids=part_ids, instance_map=instance_map, robot_map=robot_map,
                             visible_px=visible, alone_px=alone),
        )

    @staticmethod
    def _apply(cell: Cell, look: Appearance) -> None:
        model = cell.model
        model.vis.headlight.ambient[:] = HEADLIGHT_AMBIENT * look.light_gain
        model.vis.headlight.diffuse[:] = HEADLIGHT_DIFFUSE * look.light_gain
        model.vis.headlight.specular[:] = 0.0
        model.light_specular[:] = LIGHT_SPECULAR
        model.light_cutoff[:] = LIGHT_CUTOFF_DEG
        if model.nlight > 0:
            model.light_pos[0] = np.asarray(model.light_pos[0]) + np.asarray(look.light_offset_m)
            model.light_diffuse[0] = np.clip(np.asarray(model.light_diffuse[0]) * look.light_gain, 0.0, 1.0)
        for pid, colour in look.part_rgb.items():
            handle = cell.parts.get(pid)
            if handle is None:
                raise KeyError(f"appearance names part {pid!r}, which is not in scene {cell.scene.id}")
            for g in handle.geom_ids:
                model.geom_rgba[g, :3] = colour
        if look.table_rgb is not None:
            model.geom_rgba[model.geom("table").id, :3] = look.table_rgb
        cam = int(model.camera(OBSERVATION_CAMERA).id)
        model.cam_pos[cam] = np.asarray(model.cam_pos[cam]) + np.asarray(look.camera_offset_m)
        if any(look.camera_tilt_deg):
            jitter = np.zeros(4)
            mujoco.mju_euler2Quat(jitter, np.radians(look.camera_tilt_deg), "xyz")
            out = np.zeros(4)
            mujoco.mju_mulQuat(out, np.asarray(model.cam_quat[cam]), jitter)
            model.cam_quat[cam] = out


def _render(renderer: mujoco.Renderer, cell: Cell, cam: int, *, depth: bool = False,
            segmentation: bool = False) -> np.ndarray:
    """One frame of camera ``cam``: RGB, depth (metres) or segmentation, leaving the renderer in RGB mode."""
    renderer.disable_depth_rendering()
    renderer.disable_segmentation_rendering()
    if depth:
        renderer.enable_depth_rendering()
    if segmentation:
        renderer.enable_segmentation_rendering()
    renderer.update_scene(cell.data, camera=cam)
    frame = renderer.render().copy()
    renderer.disable_depth_rendering()
    renderer.disable_segmentation_rendering()
    return frame


def _render_rgb(renderer: mujoco.Renderer, cell: Cell, cam: int) -> np.ndarray:
    return _render(renderer, cell, cam)


def _render_depth(renderer: mujoco.Renderer, cell: Cell, cam: int) -> np.ndarray:
    return _render(renderer, cell, cam, depth=True)


def _render_geoms(renderer: mujoco.Renderer, cell: Cell, cam: int) -> np.ndarray:
    """Per-pixel geom id, -1 where no geom is seen."""
    seg = _render(renderer, cell, cam, segmentation=True)
    return np.where(seg[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM, seg[:, :, 0], -1).astype(np.int64)


def _part_geoms(cell: Cell, part_id: str, kind: PartKind) -> np.ndarray:
    """Geom ids of a part; the gripper 'part' is every geom of the gripper body and the bodies below it."""
    if kind is not PartKind.GRIPPER:
        return np.asarray(cell.parts[part_id].geom_ids, dtype=np.int64)
    model = cell.model
    below: set[int] = set()
    for b in range(model.nbody):
        a = b
        while a > 0 and a != cell.gripper_body:
            a = int(model.body_parentid[a])
        if a == cell.gripper_body:
            below.add(b)
    return np.nonzero(np.isin(model.geom_bodyid, sorted(below)))[0].astype(np.int64)


def _alone_counts(renderer: mujoco.Renderer, cell: Cell, cam: int,
                  part_geoms: Sequence[np.ndarray]) -> tuple[int, ...]:
    """Pixels of each part rendered with every other geom hidden (MuJoCo does not draw alpha-0 geoms)."""
    model = cell.model
    saved = model.geom_rgba.copy()
    counts: list[int] = []
    try:
        for geoms_of_part in part_geoms:
            model.geom_rgba[:, 3] = 0.0
            model.geom_rgba[geoms_of_part, 3] = 1.0
            geoms = _render_geoms(renderer, cell, cam)
            counts.append(int(np.isin(geoms, geoms_of_part).sum()))
    finally:
        model.geom_rgba[:] = saved
    return tuple(counts)


def _camera_model(cell: Cell, cam: int) -> CameraModel:
    """The OpenCV-convention camera model of MuJoCo camera ``cam`` as posed now."""
    fovy = math.radians(float(cell.model.cam_fovy[cam]))
    f = 0.5 * HEIGHT_PX / math.tan(fovy / 2.0)
    mj_axes = np.asarray(cell.data.cam_xmat[cam]).reshape(3, 3)
    rot = mj_axes @ np.diag([1.0, -1.0, -1.0])  # MuJoCo (x right, y up, looks -z) -> OpenCV (y down, looks +z)
    pos = tuple(float(v) for v in cell.data.cam_xpos[cam])
    rows = tuple(tuple(float(v) for v in row) for row in rot)
    return CameraModel(width=WIDTH_PX, height=HEIGHT_PX, fx=f, fy=f, cx=(WIDTH_PX - 1) / 2.0,
                       cy=(HEIGHT_PX - 1) / 2.0, position_m=(pos[0], pos[1], pos[2]),
                       rotation=(rows[0], rows[1], rows[2]))  # type: ignore[arg-type]


def _noisy_depth(depth_m: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
    """D435i-like 16-bit depth: z-squared Gaussian noise, 1 mm quantisation, random and edge dropouts."""
    z_mm = depth_m.astype(np.float64) * 1000.0
    sigma = scale * DEPTH_SIGMA_MM_AT_1M * (depth_m.astype(np.float64) ** 2)
    noisy = z_mm + rng.normal(0.0, 1.0, z_mm.shape) * sigma
    gy, gx = np.gradient(z_mm)
    edge = np.hypot(gx, gy) > EDGE_STEP_MM
    drop = (rng.random(z_mm.shape) < DEPTH_DROPOUT) | (edge & (rng.random(z_mm.shape) < EDGE_DROPOUT))
    out = np.clip(np.rint(noisy), 1, 65535).astype(np.uint16)
    out[drop] = 0
    return out


def _texture_table(rgb: np.ndarray, table: np.ndarray, look: Appearance) -> np.ndarray:
    """Multiply the table's pixels by a smooth procedural grain (wood or speckle), as a textured table top."""
    if look.table_texture_seed is None or look.table_texture_amplitude <= 0.0:
        return rgb
    rng = np.random.default_rng(look.table_texture_seed)
    h, w = table.shape
    coarse = rng.normal(0.0, 1.0, (h // 16 + 2, w // 16 + 2))
    grain = np.kron(coarse, np.ones((16, 16)))[:h, :w]
    stripes = np.sin(np.arange(w)[None, :] * rng.uniform(0.05, 0.4) + rng.uniform(0, 2 * np.pi)
                     + 0.5 * grain)
    pattern = 1.0 + look.table_texture_amplitude * np.clip(0.6 * grain + 0.4 * stripes, -2.0, 2.0)
    out = rgb.astype(np.float64)
    out[table] *= pattern[table][:, None]
    return np.clip(out, 0, 255).astype(np.uint8)
