"""Geometry from depth: where an instance is, how big it is, how it is turned, and what it rests on.

Everything here reads an :class:`~pegboard.model.frame.RGBDFrame` and a mask, never a Scene. Each instance's
depth is median filtered over its own pixels (:func:`masked_median`; the D435i-like noise is about 3.4 mm per
pixel at 0.9 m), then the mask's pixels are back-projected to table coordinates:

- the *top* is a high percentile of the points' heights, the *bottom* a low one (the tilted camera sees a part's
  near side down to what it stands on);
- the top face is the points within :data:`TOP_BAND_MM` of the top; its centre is the instance's position, its
  width across the narrowest direction (:func:`min_width`) its measured width, and that direction its yaw;
- ``rests_on`` and ``mounted_on`` come from these measurements alone, through the same geometric rule the
  stand-in uses (:func:`pegboard.perception.standin.derive_relations`): footprints that overlap with one part's
  bottom at the other's top, and gears concentric with a carrier that reaches into their bore.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pegboard.model.frame import DEPTH_INVALID_MM, RGBDFrame

DEPTH_MEDIAN_PX = 5
TOP_PERCENTILE = 95.0
PEAK_PERCENTILE = 99.5
"""The highest point of an instance (a hub gear's stub is a small part of its pixels, so the top misses it)."""
BOTTOM_PERCENTILE = 3.0
TOP_BAND_MM = 3.0
"""Points within this of the top form the top face."""
MIN_DEPTH_PX = 8
"""Mask pixels with a depth reading needed to measure an instance."""
YAW_STEP_DEG = 1.0


@dataclass(frozen=True)
class Measured:
    """What depth says about one instance (table frame, millimetres and degrees)."""

    x_mm: float
    y_mm: float
    top_mm: float
    bottom_mm: float
    peak_mm: float
    top_width_mm: float
    """Narrowest width of the top face (a peg's diameter or across-flats, a hub gear's stub, a shaft's pin)."""
    outer_width_mm: float
    """Narrowest width of everything seen of the instance, projected on the table plane."""
    top_xy_mm: np.ndarray
    """The top face's points (N, 2), for the yaw of polygonal parts."""

    def yaw_deg(self, period_deg: float) -> float:
        """In-plane yaw of a polygon with this symmetry period: the flat normal nearest +X, in
        [-period/2, period/2)."""
        return flat_yaw(self.top_xy_mm, period_deg)


def filtered_depth_m(frame: RGBDFrame) -> np.ndarray:
    """The frame's depth in metres, NaN where the camera gave no reading (filtering happens per instance, in
    :func:`measure`, so that no pixel borrows depth from a neighbouring surface)."""
    depth = frame.depth_mm.astype(np.float64) / 1000.0
    depth[frame.depth_mm == DEPTH_INVALID_MM] = np.nan
    return depth


def masked_median(depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per mask pixel, the median depth of the mask's own valid pixels in its DEPTH_MEDIAN_PX square window
    (NaN where the window holds none). A 5x5 median brings the ~3.4 mm per-pixel noise under 1 mm; restricting it
    to the mask keeps a peg over a hole opening from reaching down into the hole."""
    rows, cols = np.nonzero(mask)
    r = DEPTH_MEDIAN_PX // 2
    r0, c0 = max(0, int(rows.min()) - r), max(0, int(cols.min()) - r)
    r1, c1 = min(mask.shape[0], int(rows.max()) + r + 1), min(mask.shape[1], int(cols.max()) + r + 1)
    crop = np.where(mask[r0:r1, c0:c1], depth_m[r0:r1, c0:c1], np.nan)
    padded = np.pad(crop, r, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (DEPTH_MEDIAN_PX, DEPTH_MEDIAN_PX))
    local = windows[rows - r0, cols - c0].reshape(rows.size, -1)
    out = np.full(rows.size, np.nan)
    has = np.isfinite(local).any(axis=1)
    with np.errstate(all="ignore"):
        out[has] = np.nanmedian(local[has], axis=1)
    return out


def measure(frame: RGBDFrame, depth_m: np.ndarray, mask: np.ndarray) -> Measured | None:
    """Measure one instance from its mask and the depth of :func:`filtered_depth_m`; None when too few of its
    pixels have depth."""
    if not mask.any():
        return None
    all_rows, all_cols = np.nonzero(mask)
    smooth = masked_median(depth_m, mask)
    ok = np.isfinite(smooth)
    if int(ok.sum()) < MIN_DEPTH_PX:
        return None
    rows, cols = all_rows[ok], all_cols[ok]
    pts = frame.camera.back_project(rows, cols, smooth[ok]) * 1000.0
    z = pts[:, 2]
    top = float(np.percentile(z, TOP_PERCENTILE))
    bottom = float(np.percentile(z, BOTTOM_PERCENTILE))
    face = pts[z > top - TOP_BAND_MM]
    if face.shape[0] < 3:
        face = pts
    centre = _centre(face[:, :2])
    return Measured(x_mm=float(centre[0]), y_mm=float(centre[1]), top_mm=top, bottom_mm=bottom,
                    peak_mm=max(top, float(np.percentile(z, PEAK_PERCENTILE))),
                    top_width_mm=min_width(face[:, :2]), outer_width_mm=min_width(pts[:, :2]),
                    top_xy_mm=face[:, :2])


def min_width(xy: np.ndarray) -> float:
    """Narrowest extent of 2-D points over directions (1-degree steps), with the 2nd/98th percentiles as the
    extent so that a few stray pixels do not widen it."""
    centred = xy - xy.mean(axis=0)
    angles = np.radians(np.arange(0.0, 180.0, YAW_STEP_DEG))
    proj = centred @ np.stack([np.cos(angles), np.sin(angles)])
    lo, hi = np.percentile(proj, [2.0, 98.0], axis=0)
    return float((hi - lo).min())


def flat_yaw(xy: np.ndarray, period_deg: float) -> float:
    """Direction (degrees, in [-period/2, period/2)) of the narrowest extent within one symmetry period."""
    centred = xy - xy.mean(axis=0)
    angles = np.radians(np.arange(0.0, period_deg, YAW_STEP_DEG))
    proj = centred @ np.stack([np.cos(angles), np.sin(angles)])
    lo, hi = np.percentile(proj, [2.0, 98.0], axis=0)
    yaw = float(np.degrees(angles[int(np.argmin(hi - lo))]))
    return yaw - period_deg if yaw >= period_deg / 2 else yaw


def _centre(xy: np.ndarray) -> np.ndarray:
    """Centre of a face as the mid-point of its robust extents in X and Y (the mean would lean towards the side
    of the face the camera sees more densely)."""
    lo, hi = np.percentile(xy, [2.0, 98.0], axis=0)
    return np.asarray((lo + hi) / 2.0)


def half_width_mm(m: Measured) -> float:
    """Half the footprint used for overlap tests."""
    return 0.5 * max(m.outer_width_mm, m.top_width_mm)


def distance_mm(a: Measured, b: Measured) -> float:
    """Centre distance in the table plane."""
    return math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)


MOUNT_CONCENTRIC_MM = 5.0
"""A gear is mounted on a carrier whose centre is within this of its own (a bore is 6.5-10.5 mm)."""
MOUNT_SEAT_MARGIN_MM = 3.0
"""...whose top reaches at least this far above the gear's bottom (into the bore)..."""
MOUNT_MAX_PROTRUSION_MM = 10.0
"""...and not more than this above the gear's top (a shaft pin is flush with a seated gear; a hub stub stands
4 mm proud of a spur gear seated on it)."""


def mounted_on(measured: list[Measured], is_gear: list[bool], is_peg: list[bool]) -> list[int | None]:
    """For each gear, the index of the carrier it is mounted on (or None), from depth alone.

    A carrier is a peg-category instance (a shaft; only its pin may be visible through the bore, so its own
    bottom is not used) or a gear whose bottom is below this gear's (the hub gear under a spur gear on its stub).
    The nearest concentric carrier whose highest point reaches into the bore wins.
    """
    out: list[int | None] = [None] * len(measured)
    for i, a in enumerate(measured):
        if not is_gear[i]:
            continue
        best: tuple[float, int] | None = None
        for j, b in enumerate(measured):
            if j == i or not (is_peg[j] or is_gear[j]):
                continue
            if is_gear[j] and not b.bottom_mm < a.bottom_mm - MOUNT_SEAT_MARGIN_MM:
                continue
            d = distance_mm(a, b)
            if (d <= MOUNT_CONCENTRIC_MM and b.peak_mm >= a.bottom_mm + MOUNT_SEAT_MARGIN_MM
                    and b.peak_mm <= a.peak_mm + MOUNT_MAX_PROTRUSION_MM and (best is None or d < best[0])):
                best = (d, j)
        if best is not None:
            out[i] = best[1]
    return out


HIDDEN_CARRIER_MIN_TOP_MM = 12.0
HIDDEN_CARRIER_MAX_TOP_MM = 20.0
"""A gear whose top face is this high above the table, with nothing seen under it, stands on a hidden carrier: a
shaft's collar is 4 mm high under the 8 mm disk and the gear hides the shaft completely (1-3 visible pixels).
The top, a high percentile of the instance's heights, is read the same from a detector's mask as from the true
one; the bottom is not (a mask edge that spills a pixel or two onto the table pulls a low percentile down to the
table). Chosen on val renders (the first 60 scenes), 5th-95th percentiles of the measured top: gears on the
table 8.7-11.2 mm (true masks and Mask R-CNN alike), hub gears on a hidden shaft 13.5-15.7 mm; their bottoms
overlap under Mask R-CNN (2.1-8.8 mm mounted against 1.0-5.2 mm on the table)."""


def on_hidden_carrier(m: Measured) -> bool:
    """Whether a gear with no visible support stands at a shaft collar's height (see the constants above)."""
    return HIDDEN_CARRIER_MIN_TOP_MM <= m.top_mm <= HIDDEN_CARRIER_MAX_TOP_MM
