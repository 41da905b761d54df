"""What a camera hands to perception: an RGB-D frame with its camera model, and nothing about the scene.

Learned perception takes an :class:`RGBDFrame` and returns an Observation; it never sees the Scene. The frame
carries the pinhole intrinsics and the camera's pose in the table frame, so depth pixels back-project to table
coordinates. Arrays are numpy (not pydantic) because frames are large and never cached as JSON.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEPTH_INVALID_MM = 0
"""Depth value of a pixel with no reading (the D435i's holes), as in its 16-bit depth PNGs."""


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics in pixels plus the camera pose: ``rotation`` maps camera axes to the table frame.

    Camera axes follow the OpenCV convention: +x to the image right (columns), +y down (rows), +z along the
    optical axis. A table point p projects to ``K @ R.T @ (p - t)``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position_m: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]

    def rotation_matrix(self) -> np.ndarray:
        """The 3x3 camera-to-table rotation."""
        return np.asarray(self.rotation, dtype=np.float64)

    def back_project(self, rows: np.ndarray, cols: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Table-frame points (N, 3) of pixels (row, col) with z-depths in metres."""
        x = (cols.astype(np.float64) - self.cx) / self.fx * depth_m
        y = (rows.astype(np.float64) - self.cy) / self.fy * depth_m
        pts = np.stack([x, y, depth_m.astype(np.float64)], axis=-1)
        return pts @ self.rotation_matrix().T + np.asarray(self.position_m)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) as (col, row) of table-frame points (N, 3)."""
        cam = (np.atleast_2d(points_m) - np.asarray(self.position_m)) @ self.rotation_matrix()
        z = np.maximum(cam[:, 2], 1e-9)
        return np.stack([self.fx * cam[:, 0] / z + self.cx, self.fy * cam[:, 1] / z + self.cy], axis=1)


@dataclass(frozen=True)
class RGBDFrame:
    """One RGB-D view: ``rgb`` (H, W, 3) uint8, ``depth_mm`` (H, W) uint16 z-depth in millimetres (0 = no
    reading), and the camera that took it."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    camera: CameraModel

    def __post_init__(self) -> None:
        h, w = self.camera.height, self.camera.width
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be ({h}, {w}, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.depth_mm.shape != (h, w) or self.depth_mm.dtype != np.uint16:
            raise ValueError(f"depth_mm must be ({h}, {w}) uint16, got {self.depth_mm.shape} {self.depth_mm.dtype}")
