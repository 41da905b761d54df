"""Reading RGB-D frames from files, and ``pegboard perceive``'s bad input: each a clear line, exit 2."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from pegboard.io import InputError
from pegboard.model.frame import CameraModel, RGBDFrame
from pegboard.perception.frames import read_frame
from pegboard.perception.sheet import camera_dict, png_bytes

CAMERA = CameraModel(width=8, height=6, fx=5.0, fy=5.0, cx=3.5, cy=2.5, position_m=(0.1, 0.0, 0.8),
                     rotation=((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)))


def _write(directory: Path, frame: RGBDFrame) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "rgb.png").write_bytes(png_bytes(frame.rgb))
    (directory / "depth.png").write_bytes(png_bytes(frame.depth_mm))
    (directory / "camera.json").write_text(json.dumps(camera_dict(frame.camera)))


def _frame() -> RGBDFrame:
    rng = np.random.default_rng(0)
    return RGBDFrame(rgb=rng.integers(0, 255, (6, 8, 3), dtype=np.uint8),
                     depth_mm=rng.integers(0, 2000, (6, 8)).astype(np.uint16), camera=CAMERA)


def test_round_trip(tmp_path: Path) -> None:
    frame = _frame()
    _write(tmp_path / "f", frame)
    back = read_frame(tmp_path / "f")
    assert np.array_equal(back.rgb, frame.rgb) and np.array_equal(back.depth_mm, frame.depth_mm)
    assert back.camera == frame.camera


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "rgb.png").write_bytes(b"not a png"), "rgb.png: not a readable image"),
    (lambda d: (d / "depth.png").write_bytes(png_bytes(np.zeros((6, 8, 3), np.uint8))), "16-bit greyscale"),
    (lambda d: (d / "depth.png").unlink(), "depth.png"),
    (lambda d: (d / "camera.json").write_text("{"), "camera.json"),
    (lambda d: (d / "camera.json").write_text(json.dumps({**camera_dict(CAMERA), "width": 9})), "but camera.json"),
    (lambda d: (d / "camera.json").write_text(json.dumps({**camera_dict(CAMERA), "rotation": [[1, 0, 0]] * 3})),
     "not a rotation"),
])
def test_bad_frames_are_one_clear_error(tmp_path: Path, damage, message: str,  # type: ignore[no-untyped-def]
                                        run_cli: Callable[[list[str]], tuple[int, str]]) -> None:
    d = tmp_path / "f"
    _write(d, _frame())
    damage(d)
    with pytest.raises(InputError, match=message):
        read_frame(d)
    code, output = run_cli(["perceive", str(d), "-o", str(tmp_path / "obs.json")])
    assert code == 2, output
    assert message.split(":")[0] in output and "Traceback" not in output
    assert not (tmp_path / "obs.json").exists()


def test_perceive_rejects_unknown_options(tmp_path: Path, run_cli: Callable[[list[str]], tuple[int, str]]) -> None:
    _write(tmp_path / "f", _frame())
    for extra in (["--detector", "masks"], ["--semantic", "nope"]):
        code, output = run_cli(["perceive", str(tmp_path / "f"), "-o", str(tmp_path / "o.json"), *extra])
        assert code == 2 and "unknown" in output
