"""Reading an RGB-D frame from files: ``rgb.png``, a 16-bit ``depth.png`` in millimetres and ``camera.json``.

This is the layout ``pegboard render`` writes, and what a real camera's driver can be made to write, so that
``pegboard perceive DIR`` runs learned perception on any frame. Every failure is a
:class:`~pegboard.io.InputError` naming the file and what was wrong with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pegboard.io import InputError, read_bytes_limited, read_json
from pegboard.model.frame import CameraModel, RGBDFrame
from pegboard.perception.sheet import CAMERA_FILE, DEPTH_FILE, RGB_FILE

MAX_IMAGE_BYTES = 64 * 1024 * 1024
MAX_IMAGE_PIXELS = 4096 * 4096


def _image(path: Path) -> np.ndarray:
    import io

    from PIL import Image, UnidentifiedImageError

    data = read_bytes_limited(path, max_bytes=MAX_IMAGE_BYTES)
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.width * img.height > MAX_IMAGE_PIXELS:
                raise InputError(f"{path}: image of {img.width}x{img.height} pixels is larger than allowed")
            img.load()
            if path.name == DEPTH_FILE:
                if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
                    raise InputError(f"{path}: depth must be a 16-bit greyscale PNG in millimetres, "
                                     f"got mode {img.mode}")
                arr = np.asarray(img)
                if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
                    raise InputError(f"{path}: depth values outside 0-65535 mm")
                return arr.astype(np.uint16)
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except InputError:
        raise
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise InputError(f"{path}: not a readable image ({err})") from None


def _number(doc: dict[str, object], key: str, path: Path) -> float:
    value = doc.get(key)
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise InputError(f"{path}: {key} must be a finite number")
    return float(value)


def read_camera(path: Path) -> CameraModel:
    """A camera model from ``camera.json`` (the layout of :func:`pegboard.perception.sheet.camera_dict`)."""
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object")
    width, height = _number(doc, "width", path), _number(doc, "height", path)
    if width < 1 or height < 1 or width != int(width) or height != int(height):
        raise InputError(f"{path}: width and height must be positive integers")
    pos = doc.get("position_m")
    rot = doc.get("rotation")
    if not (isinstance(pos, list) and len(pos) == 3 and all(isinstance(v, int | float) for v in pos)):
        raise InputError(f"{path}: position_m must be a list of 3 numbers")
    if not (isinstance(rot, list) and len(rot) == 3 and all(isinstance(r, list) and len(r) == 3 and
                                                            all(isinstance(v, int | float) for v in r) for r in rot)):
        raise InputError(f"{path}: rotation must be a 3x3 list of numbers")
    matrix = np.asarray(rot, dtype=np.float64)
    if not np.all(np.isfinite(matrix)) or not np.allclose(matrix @ matrix.T, np.eye(3), atol=1e-4):
        raise InputError(f"{path}: rotation is not a rotation matrix")
    fx, fy = _number(doc, "fx", path), _number(doc, "fy", path)
    if fx <= 0 or fy <= 0:
        raise InputError(f"{path}: fx and fy must be positive")
    return CameraModel(width=int(width), height=int(height), fx=fx, fy=fy, cx=_number(doc, "cx", path),
                       cy=_number(doc, "cy", path), position_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                       rotation=tuple(tuple(float(v) for v in r) for r in rot))  # type: ignore[arg-type]


def read_frame(directory: Path) -> RGBDFrame:
    """The RGB-D frame in ``directory`` (``rgb.png``, ``depth.png``, ``camera.json``)."""
    if not directory.is_dir():
        raise InputError(f"{directory}: not a directory (expected {RGB_FILE}, {DEPTH_FILE} and {CAMERA_FILE})")
    camera = read_camera(directory / CAMERA_FILE)
    rgb = _image(directory / RGB_FILE)
    depth = _image(directory / DEPTH_FILE)
    for name, arr in ((RGB_FILE, rgb), (DEPTH_FILE, depth)):
        if arr.shape[:2] != (camera.height, camera.width):
            raise InputError(f"{directory / name}: {arr.shape[1]}x{arr.shape[0]} pixels, but {CAMERA_FILE} says "
                             f"{camera.width}x{camera.height}")
    return RGBDFrame(rgb=rgb, depth_mm=depth, camera=camera)
