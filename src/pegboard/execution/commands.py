"""Command functions for ``pegboard execute`` and ``pegboard bt`` (typer-compatible signatures).

They parse nothing themselves beyond loading files: each calls one library function and prints with rich.
Bad input raises :class:`pegboard.io.InputError` (the CLI turns it into a clean error message).
"""

from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from pegboard.execution.bt import render_dot, render_text
from pegboard.execution.cell import CELL_CAMERA, Cell
from pegboard.execution.executor import ExecuteOptions, execute_plan, insertion_actor, tree_for
from pegboard.execution.gl import new_renderer
from pegboard.execution.skills.base import HandOff
from pegboard.execution.skills.insert import InsertionMode
from pegboard.io import InputError, load_model, write_model
from pegboard.model import GlobalPlan, Observation, Scene
from pegboard.model.trace import ExecutionTrace

logger = logging.getLogger(__name__)

VIDEO_FPS = 10
VIDEO_W = 320
VIDEO_H = 240


class VideoRecorder:
    """Collects frames of the cell camera and the wrist camera side by side, one per 1/fps of simulated time."""

    def __init__(self, fps: int = VIDEO_FPS) -> None:
        self.fps = fps
        self.frames: list[np.ndarray] = []
        self._next_t = 0.0
        self._renderer: object | None = None
        self._cell: Cell | None = None

    def __call__(self, cell: Cell, t: float) -> None:
        """Frame hook: render when the next frame time is reached."""
        if t < self._next_t:
            return
        import mujoco

        if self._renderer is None or self._cell is not cell:
            self._renderer = new_renderer(cell.model, VIDEO_H, VIDEO_W)
            self._cell = cell
        r = self._renderer
        assert isinstance(r, mujoco.Renderer)
        r.update_scene(cell.data, camera=CELL_CAMERA)
        left = r.render().copy()
        r.update_scene(cell.data, camera="wrist_rgbd")
        right = r.render().copy()
        self.frames.append(np.concatenate([left, right], axis=1))
        self._next_t = t + 1.0 / self.fps

    def write(self, path: Path) -> None:
        """Encode the frames with ffmpeg (raw RGB on stdin); raises InputError if ffmpeg is missing."""
        exe = shutil.which("ffmpeg") or _imageio_ffmpeg()
        if exe is None:
            raise InputError("--video needs ffmpeg on PATH (or the imageio-ffmpeg package)")
        if not self.frames:
            raise InputError("no frames were recorded")
        h, w, _ = self.frames[0].shape
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", str(self.fps), "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)]
        proc = subprocess.run(cmd, input=b"".join(f.tobytes() for f in self.frames), capture_output=True,
                              check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"ffmpeg failed: {proc.stderr.decode(errors='replace')[-400:]}")


def _imageio_ffmpeg() -> str | None:
    try:
        import imageio_ffmpeg  # type: ignore[import-untyped,import-not-found,unused-ignore]
    except ImportError:
        return None
    return str(imageio_ffmpeg.get_ffmpeg_exe())


def load_observation(observation_file: Path | None, scene: Scene) -> Observation:
    """The Observation to execute on: the file's, or (none given) the oracle perception backend's."""
    if observation_file is not None:
        return load_model(observation_file, Observation)
    from pegboard.perception import oracle_observation

    logger.info("no observation given: executing on the oracle observation of %s (ids = scene ids)", scene.id)
    return oracle_observation(scene)


def run_execute(scene_file: Path, plan_file: Path, *, observation_file: Path | None = None, seed: int = 0,
                video: Path | None = None, trace: Path | None = None, repair: bool = False,
                insertion: str = "spiral", policy_dir: Path | None = None,
                hand_off: str = "drop") -> ExecutionTrace:
    """Load, execute and (optionally) write the trace and video. Returns the trace.

    The robot side gets the Observation (``observation_file``, default: the oracle observation of the scene)
    and the plan; the scene only builds the simulated cell and its oracle.
    """
    scene = load_model(scene_file, Scene)
    plan = load_model(plan_file, GlobalPlan)
    observation = load_observation(observation_file, scene)
    try:
        point = HandOff(hand_off)
    except ValueError as err:
        raise InputError(f"--hand-off {hand_off}: {err}") from None
    try:
        options = ExecuteOptions(seed=seed, record_trace=trace is not None, repair=repair,
                                 insertion=InsertionMode(insertion), policy_dir=policy_dir, hand_off=point)
        actor = insertion_actor(options)
    except (ValueError, FileNotFoundError) as err:  # an unknown mode, a missing or unusable policy directory
        raise InputError(f"--insertion {insertion}: {err}") from None
    recorder = VideoRecorder() if video is not None else None
    result = execute_plan(scene, observation, plan, options, frame_hook=recorder, actor=actor)
    if trace is not None:
        write_model(trace, result)
    if recorder is not None and video is not None:
        recorder.write(video)
    return result


def print_trace(result: ExecutionTrace, console: Console) -> None:
    """Print the tree, each step's outcome, the final assembled state and the verdict."""
    console.print(result.tree)
    table = Table(title=f"execution of {result.scene_id} ({result.planner} plan, "
                        f"{result.observation_backend or '?'} observation)")
    for col in ("step", "action", "status", "tries", "sim s", "cause"):
        table.add_column(col)
    for s in result.steps:
        colour = {"success": "green", "failure": "red"}.get(s.status.value, "dim")
        table.add_row(s.gid, s.description, f"[{colour}]{s.status.value}[/]", str(s.attempts),
                      f"{s.sim_duration_s:.1f}", s.cause or "")
    console.print(table)
    for p in result.pairs:
        mark = "[green]assembled[/]" if p.assembled else "[red]not assembled[/]"
        twin = (f", met by {p.met_by_male} -> {p.seated_in}"
                if p.assembled and (p.met_by_male, p.seated_in) != (p.male, p.female) else "")
        console.print(f"  {p.pair_id}: {p.male} -> {p.female}: {mark} ({p.seated_fraction:.0%} seated{twin})")
    verdict = "[bold green]SUCCESS[/]" if result.success else f"[bold red]FAILURE[/]: {result.cause}"
    console.print(f"verdict: {verdict}")
    console.print(f"simulated {result.sim_time_s:.1f} s in {result.wall_time_s:.1f} s wall "
                  f"(real-time factor {result.real_time_factor:.2f}), peak |F| {result.peak_force_n:.1f} N, "
                  f"{result.recoveries} recoveries, {result.repairs} repairs")


def execute(scene_file: Path, plan_file: Path, video: Path | None = None, trace: Path | None = None,
            seed: int = 0, observation_file: Path | None = None, repair: bool = False,
            insertion: str = "spiral", policy_dir: Path | None = None, hand_off: str = "drop") -> ExecutionTrace:
    """Execute PLAN_FILE in the simulated cell built from SCENE_FILE; print the tree, outcomes and verdict.

    Returns the trace (typer ignores it; a caller can map ``trace.success`` to the exit status).
    """
    result = run_execute(scene_file, plan_file, observation_file=observation_file, seed=seed, video=video,
                         trace=trace, repair=repair, insertion=insertion, policy_dir=policy_dir,
                         hand_off=hand_off)
    print_trace(result, Console())
    return result


def bt(plan_file: Path, dot: Path | None = None, png: Path | None = None) -> None:
    """Render the behaviour tree compiled from PLAN_FILE as text, and optionally as dot / PNG."""
    plan = load_model(plan_file, GlobalPlan)
    root = tree_for(plan)
    Console().print(render_text(root))
    if dot is not None:
        dot.write_text(render_dot(root), encoding="utf-8")
    if png is not None:
        import py_trees

        if shutil.which("dot") is None:
            raise InputError("--png needs Graphviz's `dot` on PATH")
        graph = py_trees.display.dot_tree(root)
        graph.write(str(png), format="png")
