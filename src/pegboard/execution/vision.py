"""The wrist RGB-D camera and the segmentation-mask detector that stands in for learned perception.

The camera renders offscreen (EGL) at a reduced resolution for the servo loop. A target's pixels are the
segmentation pixels whose geom belongs to the target's body; back-projecting them with the depth image gives a
point cloud on the target's visible surface, from which :func:`estimate_pose` takes the centroid and, for
square and hexagonal parts, the in-plane yaw (the direction of minimum width is a flat's normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from pegboard.execution.cell import Cell, wrist_camera_id
from pegboard.execution.gl import new_renderer
from pegboard.model import Shape
from pegboard.world.state import SYMMETRY_DEG

SERVO_W = 320
SERVO_H = 240
"""Servo-loop frame size: half the D435i's 640x480 in each direction keeps a frame near 10 ms."""
YAW_STEP_DEG = 1.0
CAP_BAND_M = 0.001
"""Points within this of the top height form the top face (side faces seen obliquely would bias the centre)."""


@dataclass(frozen=True)
class Detection:
    """What the detector saw of one target."""

    x_m: float
    y_m: float
    top_z_m: float
    yaw_deg: float
    pixels: int


class WristCamera:
    """Offscreen renderer bound to the cell's eye-in-hand camera."""

    def __init__(self, cell: Cell, width: int = SERVO_W, height: int = SERVO_H) -> None:
        self.cell = cell
        self.width = width
        self.height = height
        self._renderer = new_renderer(cell.model, height, width)
        self._cam = wrist_camera_id(cell)

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()

    def rgb(self, camera: int | str | None = None) -> np.ndarray:
        """An RGB frame (H, W, 3) uint8 from the wrist camera (or the named camera)."""
        r = self._renderer
        r.disable_depth_rendering()
        r.disable_segmentation_rendering()
        r.update_scene(self.cell.data, camera=self._cam if camera is None else camera)
        return r.render().copy()

    def depth_and_segmentation(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth in metres (H, W) and per-pixel body ids (H, W), -1 for background."""
        r = self._renderer
        r.disable_segmentation_rendering()
        r.enable_depth_rendering()
        r.update_scene(self.cell.data, camera=self._cam)
        depth = r.render().copy()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(self.cell.data, camera=self._cam)
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = seg[:, :, 0]
        is_geom = (seg[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM) & (geom >= 0)
        bodies = np.full(geom.shape, -1, dtype=np.int64)
        bodies[is_geom] = self.cell.model.geom_bodyid[geom[is_geom]]
        return depth, bodies

    def back_project(self, depth: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World points (N, 3) of pixels given their z-depth."""
        d = self.cell.data
        f = 0.5 * self.height / math.tan(math.radians(self.cell.model.cam_fovy[self._cam]) / 2)
        cx, cy = (self.width - 1) / 2, (self.height - 1) / 2
        z = depth[rows, cols]
        pts_cam = np.stack([(cols - cx) / f * z, -(rows - cy) / f * z, -z], axis=1)
        rot = d.cam_xmat[self._cam].reshape(3, 3)
        return pts_cam @ rot.T + d.cam_xpos[self._cam]

    def detect(self, body_id: int, shape: Shape) -> Detection | None:
        """Detect a body: its visible surface's centroid, top height and yaw; None when not in view."""
        depth, bodies = self.depth_and_segmentation()
        rows, cols = np.nonzero(bodies == body_id)
        if rows.size == 0:
            return None
        pts = self.back_project(depth, rows, cols)
        return estimate_pose(pts, shape)


def estimate_pose(points: np.ndarray, shape: Shape) -> Detection:
    """Centroid, top height and (for squares and hexagons) yaw of a point cloud on a part's surface.

    Yaw is reported in [-period/2, period/2): the direction, among the shape's symmetric copies, of the flat
    normal nearest +X.
    """
    top = float(points[:, 2].max())
    # The top face carries the footprint outline; side faces seen at an angle would bias the centroid.
    cap = points[points[:, 2] > top - CAP_BAND_M]
    if cap.shape[0] < 10:
        cap = points
    period = SYMMETRY_DEG.get(shape)
    yaw = 0.0
    if period is not None and cap.shape[0] >= 10:
        xy = cap[:, :2] - cap[:, :2].mean(axis=0)
        angles = np.radians(np.arange(0.0, period, YAW_STEP_DEG))
        normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        proj = xy @ normals.T
        widths = proj.max(axis=0) - proj.min(axis=0)
        yaw = float(np.degrees(angles[int(np.argmin(widths))]))
        if yaw >= period / 2:
            yaw -= period
    # Round parts: the mean of the top face (a disk, or a hole's ring) is its centre to sub-pixel accuracy.
    centre = cap[:, :2].mean(axis=0) if period is None else _centre_along_flats(cap[:, :2], yaw, period)
    return Detection(float(centre[0]), float(centre[1]), top, yaw, int(points.shape[0]))


def _centre_along_flats(xy: np.ndarray, yaw_deg: float, period: float) -> np.ndarray:
    """Centre of a polygon's outline as the mid-point of its extents along two flat normals."""
    a = math.radians(yaw_deg)
    b = a + math.radians(90.0 if period == 90.0 else 60.0)
    n1, n2 = np.array([math.cos(a), math.sin(a)]), np.array([math.cos(b), math.sin(b)])
    p1, p2 = xy @ n1, xy @ n2
    c1, c2 = (p1.max() + p1.min()) / 2, (p2.max() + p2.min()) / 2
    # Solve c = [n1; n2] x for the centre x.
    return np.linalg.solve(np.stack([n1, n2]), np.array([c1, c2]))
