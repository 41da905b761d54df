"""The observation renderer on a real scene, the contact sheet, and ``pegboard render`` with its bad input.

One module-scoped render of the smallest train scene (a peg, a hole and the gripper) serves most tests; each other
render is about 0.6 s. The CLI runs in process through ``pegboard.cli.main`` (exit code via ``SystemExit``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pegboard.cli import main
from pegboard.execution.cell import build_cell
from pegboard.execution.render import ObservationRenderer, Render, random_appearance
from pegboard.model import PartKind, Scene
from pegboard.model.frame import DEPTH_INVALID_MM
from pegboard.perception.sheet import RENDER_FILES, contact_sheet, write_render_files
from pegboard.scenes import load_suite

WIDTH_PX, HEIGHT_PX = 640, 480
TABLE_DEPTH_MM = (700, 1100)
"""z-depth of the table under the parts: the camera is 0.9 m from the workspace centre, tilted 35 degrees."""
CENTROID_TOL_PX = 2.0
"""A fully visible peg's mask centroid vs its projected mid-height centre (measured: under 0.5 px)."""
BACKPROJECT_TOL_M = 0.006
"""Depth noise is about 3 mm (1 sigma) at 0.8 m; surface points may lie this far outside the part's solid."""
SURFACE_BIAS_TOL_M = 0.003
"""Visible surface points sit on the camera's side of the axis; their median distance from it barely exceeds
the radius (measured 5.1 mm on a 5 mm peg)."""
TABLE_Z_TOL_M = 0.002
"""The median height of back-projected table pixels (zero-mean noise over ~10^5 pixels)."""
JITTER_MAX_PX = 40.0
"""Domain randomisation moves the camera by <= 4 mm and tilts it by <= 1.5 degrees about each axis: at f = 615 px
that shifts the image by at most about 16 px per tilt axis, plus a roll of 1.5 degrees at up to 400 px radius."""
RELATIVE_SHIFT_MAX_PX = 8.0
"""Between two parts, the jitter may change their image offset only a little (the scene itself is unchanged)."""


def _exit_code(args: list[str]) -> int:
    with pytest.raises(SystemExit) as info:
        main(args)
    code = info.value.code
    return code if isinstance(code, int) else 0


@pytest.fixture(scope="module")
def scene() -> Scene:
    return load_suite("train").scenes[0]


@pytest.fixture(scope="module")
def render(scene: Scene) -> Render:
    with ObservationRenderer() as renderer:
        return renderer.render(scene, seed=0, alone_counts=True)


def _index(render: Render, part_id: str) -> int:
    return render.truth.part_ids.index(part_id)


def _fully_visible_peg(scene: Scene, render: Render) -> str:
    truth = render.truth
    pegs = [pid for k, pid in enumerate(truth.part_ids) if scene.part(pid).kind is PartKind.PEG
            and truth.visible_px[k] > 0 and truth.visible_px[k] == truth.alone_px[k]]
    assert pegs, "the test scene needs a peg in full view"
    return pegs[0]


def test_frame_shapes_dtypes_and_depth_range(scene: Scene, render: Render) -> None:
    frame = render.frame
    assert frame.rgb.shape == (HEIGHT_PX, WIDTH_PX, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_mm.shape == (HEIGHT_PX, WIDTH_PX) and frame.depth_mm.dtype == np.uint16
    assert (frame.camera.width, frame.camera.height) == (WIDTH_PX, HEIGHT_PX)
    assert render.truth.instance_map.shape == (HEIGHT_PX, WIDTH_PX)
    assert frame.rgb.std() > 5.0, "the image is blank"
    truth = render.truth
    valid = frame.depth_mm != DEPTH_INVALID_MM
    gripper = truth.instance_map == _index(render, "gripper")
    parts = (truth.instance_map >= 0) & ~gripper
    on_parts = frame.depth_mm[parts & valid]
    assert TABLE_DEPTH_MM[0] < on_parts.min() and on_parts.max() < TABLE_DEPTH_MM[1]
    # The gripper waits above the table, nearer the camera than any part on it.
    assert np.median(frame.depth_mm[gripper & valid]) < on_parts.min()
    assert 0.0 < 1.0 - valid.mean() < 0.05, "some but few pixels have no reading"


def test_instance_map_labels_every_part(scene: Scene, render: Render) -> None:
    truth = render.truth
    assert truth.part_ids == tuple(p.id for p in scene.parts)
    for k, pid in enumerate(truth.part_ids):
        assert truth.visible_px[k] == int((truth.instance_map == k).sum()) > 0, pid
    assert set(np.unique(truth.instance_map)) == {-1, *range(len(truth.part_ids))}
    assert all(a >= v for a, v in zip(truth.alone_px, truth.visible_px, strict=True))
    # The gripper hides part of itself behind the arm's wrist: alone it shows strictly more.
    g = _index(render, "gripper")
    assert truth.alone_px[g] > truth.visible_px[g]


def test_projected_centre_lands_on_mask_centroid(scene: Scene, render: Render) -> None:
    pid = _fully_visible_peg(scene, render)
    handle = build_cell(scene, check_reach=False).parts[pid]
    part = scene.part(pid)
    centre = np.array([part.pose.x_m, part.pose.y_m, part.pose.z_m + handle.geometry.height_m / 2.0])
    col, row = render.frame.camera.project(centre)[0]
    rows, cols = np.nonzero(render.truth.instance_map == _index(render, pid))
    assert np.hypot(col - cols.mean(), row - rows.mean()) < CENTROID_TOL_PX


def test_back_projected_mask_lies_on_the_part(scene: Scene, render: Render) -> None:
    pid = _fully_visible_peg(scene, render)
    cell = build_cell(scene, check_reach=False)
    handle = cell.parts[pid]
    part = scene.part(pid)
    radius = handle.entry.footprint_mm / 2000.0
    height = handle.geometry.height_m
    frame = render.frame
    mask = (render.truth.instance_map == _index(render, pid)) & (frame.depth_mm != DEPTH_INVALID_MM)
    rows, cols = np.nonzero(mask)
    pts = frame.camera.back_project(rows, cols, frame.depth_mm[mask] / 1000.0)
    off_axis = np.hypot(pts[:, 0] - part.pose.x_m, pts[:, 1] - part.pose.y_m)
    inside = (off_axis <= radius + BACKPROJECT_TOL_M) & (pts[:, 2] >= -BACKPROJECT_TOL_M) \
        & (pts[:, 2] <= height + BACKPROJECT_TOL_M)
    assert inside.mean() > 0.95
    assert np.median(off_axis) <= radius + SURFACE_BIAS_TOL_M  # the side that faces the camera, and the top
    # A camera pose off by a few mm or the wrong axis convention would put the table well away from z = 0.
    table = (render.truth.instance_map < 0) & ~render.truth.robot_map & (frame.depth_mm != DEPTH_INVALID_MM)
    rows, cols = np.nonzero(table)
    z = frame.camera.back_project(rows, cols, frame.depth_mm[table] / 1000.0)[:, 2]
    assert abs(float(np.median(z))) < TABLE_Z_TOL_M


def test_depth_noise_is_seeded(scene: Scene, render: Render) -> None:
    with ObservationRenderer() as renderer:
        again = renderer.render(scene, seed=0, alone_counts=False)
        other = renderer.render(scene, seed=1, alone_counts=False)
    assert np.array_equal(again.frame.depth_mm, render.frame.depth_mm)
    assert np.array_equal(again.frame.rgb, render.frame.rgb)
    assert not np.array_equal(other.frame.depth_mm, render.frame.depth_mm)
    assert np.array_equal(other.truth.instance_map, render.truth.instance_map)


def test_domain_randomisation_changes_look_not_geometry(scene: Scene, render: Render) -> None:
    look = random_appearance(scene, np.random.default_rng(0))
    with ObservationRenderer() as renderer:
        varied = renderer.render(scene, look, seed=0, alone_counts=False)
    assert np.abs(varied.frame.rgb.astype(np.int32) - render.frame.rgb).mean() > 10.0
    base, moved = render.truth, varied.truth
    assert moved.part_ids == base.part_ids
    centroids = []
    for k, pid in enumerate(base.part_ids):
        assert moved.visible_px[k] == pytest.approx(base.visible_px[k], rel=0.1), pid
        a = np.argwhere(base.instance_map == k).mean(axis=0)
        b = np.argwhere(moved.instance_map == k).mean(axis=0)
        assert np.linalg.norm(a - b) < JITTER_MAX_PX, pid
        centroids.append((a, b))
    for i in range(len(centroids)):
        for j in range(i + 1, len(centroids)):
            before = centroids[j][0] - centroids[i][0]
            after = centroids[j][1] - centroids[i][1]
            assert np.linalg.norm(after - before) < RELATIVE_SHIFT_MAX_PX


def test_contact_sheet_layouts(render: Render) -> None:
    frame, imap = render.frame, render.truth.instance_map
    plain = contact_sheet(frame)
    with_seg = contact_sheet(frame, imap, instance_names=list(render.truth.part_ids), title="t")
    with_boxes = contact_sheet(frame, imap, boxes=[((10.0, 10.0, 60.0, 50.0), "peg 0.93")])
    for sheet in (plain, with_seg, with_boxes):
        assert sheet.dtype == np.uint8 and sheet.ndim == 3 and sheet.shape[2] == 3
        assert sheet.shape[0] >= HEIGHT_PX and sheet.shape[1] >= WIDTH_PX
    assert with_seg.shape[1] > plain.shape[1]  # a third panel beside the two
    assert with_boxes.shape[0] > with_seg.shape[0]  # four panels: two rows
    with pytest.raises(ValueError, match="instance_map"):
        contact_sheet(frame, imap[:, :-1])
    with pytest.raises(ValueError, match="instance names"):
        contact_sheet(frame, imap, instance_names=["only one"])


def test_empty_table_renders(scene: Scene, tmp_path: Path) -> None:
    # The Scene model needs a pair, so an empty table cannot come from a file; the library still renders one.
    gripper_only = Scene.model_construct(**{**dict(scene), "parts": [scene.part("gripper")], "pairs": []})
    with ObservationRenderer() as renderer:
        result = renderer.render(gripper_only, alone_counts=False)
    assert result.truth.part_ids == ("gripper",)
    write_render_files(tmp_path, gripper_only, result)
    assert sorted(os.listdir(tmp_path)) == sorted(RENDER_FILES)


def test_cli_writes_every_file(scene: Scene, render: Render, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "stale.txt").write_text("old")
    assert _exit_code(["render", f"train:{scene.id}", "-o", str(out_dir)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out_dir / "stale.txt").exists()
    assert _exit_code(["render", f"train:{scene.id}", "-o", str(out_dir), "--replace"]) == 0
    assert sorted(os.listdir(out_dir)) == sorted(RENDER_FILES)
    with Image.open(out_dir / "depth.png") as im:
        depth = np.asarray(im)
    assert depth.dtype == np.uint16 and np.array_equal(depth, render.frame.depth_mm)
    with Image.open(out_dir / "rgb.png") as im:
        assert np.array_equal(np.asarray(im.convert("RGB")), render.frame.rgb)
    with Image.open(out_dir / "seg.png") as im:
        seg = np.asarray(im)
    assert seg.dtype == np.uint16 and np.array_equal(seg.astype(np.int32) - 1, render.truth.instance_map)
    index = json.loads((out_dir / "seg.json").read_text())
    assert index["background"] == 0
    assert [(i["value"], i["part_id"]) for i in index["instances"]] == \
        [(k + 1, pid) for k, pid in enumerate(render.truth.part_ids)]
    assert {i["part_id"]: i["category"] for i in index["instances"]}["hole_1"] == "hole"
    camera = json.loads((out_dir / "camera.json").read_text())
    assert camera["fx"] == render.frame.camera.fx and camera["position_m"] == list(render.frame.camera.position_m)
    with Image.open(out_dir / "sheet.png") as im:
        assert im.width > WIDTH_PX and im.height >= HEIGHT_PX
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temp directory was left behind"


def _write_scene(path: Path, scene: Scene, **moves: tuple[float, float]) -> Path:
    parts = [p.model_copy(update={"pose": p.pose.model_copy(update={"x_m": moves[p.id][0], "y_m": moves[p.id][1]})})
             if p.id in moves else p for p in scene.parts]
    path.write_text(scene.model_copy(update={"parts": parts}).model_dump_json())
    return path


def test_cli_parts_out_of_view_warns_and_writes(scene: Scene, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    away = {p.id: (2.0, 0.2 * k) for k, p in enumerate(scene.parts) if p.kind is not PartKind.GRIPPER}
    path = _write_scene(tmp_path / "away.json", scene, **away)
    assert _exit_code(["render", str(path), "-o", str(tmp_path / "out")]) == 0
    captured = capsys.readouterr()
    assert "warning: no part is in view" in captured.err and "Traceback" not in captured.err
    assert sorted(os.listdir(tmp_path / "out")) == sorted(RENDER_FILES)
    with Image.open(tmp_path / "out" / "seg.png") as im:
        seg = np.asarray(im)
    gripper_value = [p.id for p in scene.parts].index("gripper") + 1
    assert set(np.unique(seg)) <= {0, gripper_value}


def _bad_scene_json(tmp_path: Path, scene: Scene, name: str) -> Path:
    data = json.loads(scene.model_dump_json())
    if name == "no_parts":
        data["parts"] = []
    elif name == "gripper_only":
        data["parts"] = [p for p in data["parts"] if p["kind"] == "gripper"]
        data["pairs"] = []
    elif name == "bad_field":
        data["parts"][0]["pose"]["x_m"] = "far"
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(("case", "message"), [
    ("unknown_suite", "unknown suite 'nosuite'"),
    ("unknown_scene", "has no scene 'nothere'"),
    ("unknown_id", "no such scene file, and no scene with that id"),
    ("missing_file", "no such file"),
    ("no_parts", "parts"),
    ("gripper_only", "selected_pairs"),
    ("bad_field", "parts[0].pose.x_m"),
    ("output_is_file", "exists and is not a directory"),
    ("overlap", "cannot build the cell to render"),
])
def test_cli_bad_input_is_one_line_exit_2(case: str, message: str, scene: Scene, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "out"
    ref = {
        "unknown_suite": "nosuite:x",
        "unknown_scene": "train:nothere",
        "unknown_id": "nothere",
        "missing_file": str(tmp_path / "missing.json"),
    }.get(case, f"train:{scene.id}")
    if case in ("no_parts", "gripper_only", "bad_field"):
        ref = str(_bad_scene_json(tmp_path, scene, case))
    if case == "output_is_file":
        out_dir = tmp_path / "a_file"
        out_dir.write_text("keep me")
    if case == "overlap":
        ref = str(_write_scene(tmp_path / "overlap.json", scene, peg_1=(0.25, 0.28), hole_1=(0.25, 0.28)))
    assert _exit_code(["render", ref, "-o", str(out_dir)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], lines
    if case == "output_is_file":
        assert out_dir.read_text() == "keep me"
    else:
        assert not out_dir.exists(), "nothing may be written on bad input"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temp directory was left behind"
