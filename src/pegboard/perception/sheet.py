"""Pictures of an RGB-D observation for people: a contact sheet, and the image files of ``pegboard render``.

:func:`contact_sheet` lays out, side by side, the RGB image, the depth image colourised with a millimetre scale
(pixels with no reading in black), the instance segmentation coloured per instance when one is given (the
renderer's labels, or later perception's own masks), and optionally boxes with captions drawn over the RGB
(detections, perceived instances). It draws with matplotlib's object API on an Agg canvas, so it needs no display
and keeps no global pyplot state.

:func:`write_render_files` writes a render as the files a person or another tool can open: ``rgb.png``,
``depth.png`` (16-bit, millimetres, 0 = no reading, as a D435i writes it), ``seg.png`` (16-bit, instance index + 1
per pixel, 0 = background), ``seg.json`` (what each value of ``seg.png`` is), ``camera.json`` (intrinsics and
pose) and ``sheet.png``.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle
from PIL import Image

from pegboard.execution.render import Render
from pegboard.model import Scene
from pegboard.model.frame import DEPTH_INVALID_MM, CameraModel, RGBDFrame
from pegboard.perception.standin import category_of

Box = tuple[float, float, float, float]
"""x0, y0, x1, y1 in pixels (columns, rows; the far corner exclusive)."""

PANEL_INCHES = (6.4, 4.8)
"""Size of one panel: at :data:`SHEET_DPI` a 640x480 frame is drawn at about its own resolution."""
SHEET_DPI = 100
DEPTH_RANGE_PERCENTILES = (1.0, 99.0)
"""The depth colour scale spans these percentiles of the valid readings, so a few far or near outliers do not
flatten the contrast on the table."""
DEPTH_CMAP = "turbo"
INSTANCE_CMAP = "tab20"
SEG_BACKGROUND_GREY = 0.35
"""Background of the segmentation panel: the RGB image as dimmed grey, so the instances stand out in place."""
BOX_COLOUR = "#ffee00"
MAX_LEGEND_ENTRIES = 20
"""Instances named in the segmentation legend; more would cover the image."""

RGB_FILE = "rgb.png"
DEPTH_FILE = "depth.png"
SEG_FILE = "seg.png"
SEG_INDEX_FILE = "seg.json"
CAMERA_FILE = "camera.json"
SHEET_FILE = "sheet.png"
RENDER_FILES = (RGB_FILE, DEPTH_FILE, SEG_FILE, SEG_INDEX_FILE, CAMERA_FILE, SHEET_FILE)
"""Every file :func:`write_render_files` writes."""


def instance_colours(n: int) -> np.ndarray:
    """``n`` distinct RGB colours in [0, 1], one per instance index (tab20, repeating after 20)."""
    base = colormaps[INSTANCE_CMAP]
    return np.asarray([base(k % base.N)[:3] for k in range(n)], dtype=np.float64).reshape(n, 3)


def depth_range_mm(depth_mm: np.ndarray) -> tuple[float, float]:
    """The millimetre range the depth colours span (:data:`DEPTH_RANGE_PERCENTILES` of the valid readings)."""
    valid = depth_mm[depth_mm != DEPTH_INVALID_MM]
    if valid.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(valid, DEPTH_RANGE_PERCENTILES))
    return lo, max(hi, lo + 1.0)


def contact_sheet(
    frame: RGBDFrame,
    instance_map: np.ndarray | None = None,
    *,
    instance_names: Sequence[str] | None = None,
    boxes: Sequence[tuple[Box, str]] = (),
    title: str | None = None,
) -> np.ndarray:
    """A human-readable picture of one frame, as an (H, W, 3) uint8 RGB image (write it as a PNG).

    Panels: the RGB image; the depth colourised with a scale in millimetres; when ``instance_map`` is given (an
    (H, W) integer map, instance index per pixel and negative for background), each instance in its own colour,
    named from ``instance_names`` (one per index) in a legend; when ``boxes`` is given, the RGB image with each
    ``(box_px, text)`` drawn over it (for detections or perceived instances).

    Raises:
        ValueError: ``instance_map`` does not have the frame's height and width, or ``instance_names`` is too short
            for its largest index.
    """
    h, w = frame.depth_mm.shape
    if instance_map is not None:
        if instance_map.shape != (h, w):
            raise ValueError(f"instance_map must be ({h}, {w}) like the frame, got {instance_map.shape}")
        top = int(instance_map.max(initial=-1))
        if instance_names is not None and top >= len(instance_names):
            raise ValueError(f"instance_map has index {top} but only {len(instance_names)} instance names")
    panels = 2 + (instance_map is not None) + bool(boxes)
    cols = 2 if panels == 4 else panels
    rows = math.ceil(panels / cols)
    fig = Figure(figsize=(PANEL_INCHES[0] * cols, PANEL_INCHES[1] * rows + (0.4 if title else 0.0)), dpi=SHEET_DPI)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes:
        ax.set_axis_off()

    axes[0].imshow(frame.rgb, interpolation="nearest")
    axes[0].set_title(f"RGB {w}x{h}")

    lo, hi = depth_range_mm(frame.depth_mm)
    missing = float((frame.depth_mm == DEPTH_INVALID_MM).mean())
    cmap = colormaps[DEPTH_CMAP].with_extremes(bad="black")
    shown = axes[1].imshow(np.ma.masked_equal(frame.depth_mm.astype(np.float64), DEPTH_INVALID_MM), cmap=cmap,
                           vmin=lo, vmax=hi, interpolation="nearest")
    axes[1].set_title(f"depth, {missing:.1%} no reading (black)")
    bar = fig.colorbar(shown, ax=axes[1], fraction=0.035, pad=0.02)
    bar.set_label("depth (mm)")

    k = 2
    if instance_map is not None:
        _draw_instances(axes[k], frame, instance_map, instance_names)
        k += 1
    if boxes:
        _draw_boxes(axes[k], frame, boxes)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _draw_instances(ax: Axes, frame: RGBDFrame, instance_map: np.ndarray,
                    names: Sequence[str] | None) -> None:
    grey = frame.rgb.astype(np.float64).mean(axis=2, keepdims=True) / 255.0 * SEG_BACKGROUND_GREY
    image = np.repeat(grey, 3, axis=2)
    present = [int(i) for i in np.unique(instance_map) if i >= 0]
    colours = instance_colours(max(present, default=-1) + 1)
    for i in present:
        image[instance_map == i] = colours[i]
    ax.imshow(image, interpolation="nearest")
    ax.set_title(f"instances: {len(present)} with pixels")
    handles = [Patch(color=colours[i], label=f"{names[i] if names else f'instance {i}'} "
                     f"({int((instance_map == i).sum())} px)") for i in present[:MAX_LEGEND_ENTRIES]]
    if handles:
        ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.7)


def _draw_boxes(ax: Axes, frame: RGBDFrame, boxes: Sequence[tuple[Box, str]]) -> None:
    ax.imshow(frame.rgb, interpolation="nearest")
    ax.set_title(f"detections: {len(boxes)}")
    for (x0, y0, x1, y1), text in boxes:
        # Pixel (c, r) is drawn centred on (c, r): a box over columns x0..x1-1 spans x0-0.5 to x1-0.5.
        ax.add_patch(Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False,
                               edgecolor=BOX_COLOUR, linewidth=1.2))
        ax.text(x0 - 0.5, y0 - 2.0, text, color="black", fontsize=7, va="bottom",
                bbox={"facecolor": BOX_COLOUR, "alpha": 0.8, "pad": 1.0, "edgecolor": "none"})


def camera_dict(camera: CameraModel) -> dict[str, object]:
    """The camera as JSON data: OpenCV pinhole intrinsics (pixels) and the camera-to-table pose (metres)."""
    return {
        "width": camera.width, "height": camera.height,
        "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
        "K": [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]],
        "position_m": list(camera.position_m),
        "rotation": [list(row) for row in camera.rotation],
        "convention": "OpenCV camera axes (x right, y down, z forward); rotation maps camera axes to the table "
                      "frame; a table point p projects to K @ rotation.T @ (p - position_m)",
        "depth": "z-depth in millimetres, 16-bit, 0 = no reading",
    }


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 image or an (H, W) uint16 image (written 16-bit)."""
    if image.dtype == np.uint16 and image.ndim == 2:
        pil = Image.fromarray(image)  # mode I;16: PNG's 16-bit greyscale
    elif image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        pil = Image.fromarray(image)
    else:
        raise ValueError(f"expected (H, W, 3) uint8 or (H, W) uint16, got {image.shape} {image.dtype}")
    buf = io.BytesIO()
    pil.save(buf, format="PNG")
    return buf.getvalue()


def seg_image(instance_map: np.ndarray) -> np.ndarray:
    """The 16-bit segmentation image: instance index + 1 per pixel, 0 for background."""
    if int(instance_map.max(initial=-1)) + 1 > np.iinfo(np.uint16).max:
        raise ValueError("too many instances for a 16-bit segmentation image")
    return (np.maximum(instance_map, -1) + 1).astype(np.uint16)


def write_render_files(directory: Path, scene: Scene, render: Render) -> None:
    """Write every file of :data:`RENDER_FILES` for ``render`` of ``scene`` into the existing ``directory``.

    The caller makes ``directory`` atomic (a temporary directory renamed into place), so this writes plainly.
    """
    frame, truth = render.frame, render.truth
    by_id = {p.id: p for p in scene.parts}
    instances = []
    for k, pid in enumerate(truth.part_ids):
        part = by_id[pid]
        instances.append({"value": k + 1, "index": k, "part_id": pid, "kind": part.kind.value,
                          "category": category_of(part).value, "visible_px": truth.visible_px[k]})
    seg_index = {"scene_id": scene.id, "background": 0,
                 "note": "seg.png holds instance index + 1 per pixel; the renderer's segmentation is for labels "
                         "only (perception never sees it)",
                 "instances": instances}
    names = [f"{pid} ({by_id[pid].kind.value})" for pid in truth.part_ids]
    sheet = contact_sheet(frame, truth.instance_map, instance_names=names, title=f"scene {scene.id}")
    (directory / RGB_FILE).write_bytes(png_bytes(frame.rgb))
    (directory / DEPTH_FILE).write_bytes(png_bytes(frame.depth_mm))
    (directory / SEG_FILE).write_bytes(png_bytes(seg_image(truth.instance_map)))
    (directory / SEG_INDEX_FILE).write_text(json.dumps(seg_index, indent=2) + "\n", encoding="utf-8")
    (directory / CAMERA_FILE).write_text(json.dumps(camera_dict(frame.camera), indent=2) + "\n", encoding="utf-8")
    (directory / SHEET_FILE).write_bytes(png_bytes(sheet))
