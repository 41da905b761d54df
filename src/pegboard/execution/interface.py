"""The sensing boundary: what a real cell gives the robot side (skills, behaviour tree), and nothing more.

:class:`RobotInterface` is the only handle the skills and the behaviour tree hold. Through it they get

- the wrist RGB-D camera's frames and the detector's output on them (:class:`MaskDetection`: a detector
  *category* and the mask's back-projected point cloud, never a body id or a part id);
- F/T samples (tared, noisy, clipped), the safety latch;
- joint state and the TCP pose by forward kinematics of the joint state;
- the gripper's registers (finger opening, gOBJ object-detected) and its commands;
- motion, impedance-stiffness and feed-forward commands to the arm controller;
- the simulated clock;
- the Observation the plan was made from, and the plan (its steps' bound parameters).

Part geometry on the robot side is *perceived*: each Observation instance's perceived kind and shape
(:func:`pegboard.world.perceived_part`) and estimated size, mapped to the nearest entry of the robot's CAD
catalogue (:data:`pegboard.scenes.catalogue.CATALOGUE`), see :func:`perceived_parts`. The scene's truth (part
ids, true catalogue ids, true poses) lives behind :class:`pegboard.execution.oracle.SimOracle`.

The mask detector stands in for a learned instance-segmentation model: it groups the renderer's segmentation
pixels into instances and labels each with the detector category of what it sees; the category table is
built once when the detector is made, so nothing the skills receive can name a simulator body.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Mapping
from dataclasses import dataclass, field

import numpy as np

from pegboard.execution.cell import Cell
from pegboard.execution.geometry import MM, PartGeometry, part_geometry
from pegboard.execution.runtime import CellRuntime, FTSample
from pegboard.execution.vision import Detection, WristCamera, estimate_pose
from pegboard.model import Category, GlobalPlan, Instance, Observation, PartKind, Shape
from pegboard.scenes.catalogue import CATALOGUE, CatalogueEntry
from pegboard.world.perceived import perceived_part

KIND_CATEGORY: dict[PartKind, Category] = {
    PartKind.PEG: Category.PEG,
    PartKind.SHAFT: Category.PEG,  # shafts are detected as circle pegs with a gear shaft
    PartKind.HOLE: Category.HOLE,
    PartKind.GEAR: Category.GEAR,
}
"""Detector category of each physical part kind (what the mask detector labels a mask with)."""


# ---------------------------------------------------------------------------------------------- perceived parts
@dataclass(frozen=True)
class PerceivedPart:
    """The robot's model of one Observation instance: perceived identity mapped onto its CAD catalogue."""

    id: str
    """The Observation instance id (perception's own id, not a simulator name)."""
    category: Category
    kind: PartKind
    shape: Shape
    entry: CatalogueEntry
    """Nearest catalogue entry of the perceived kind and shape to the perceived size."""
    geometry: PartGeometry

    @property
    def footprint_radius_m(self) -> float:
        """Half the footprint's bounding-square width."""
        return self.entry.footprint_mm * MM / 2

    @property
    def clearance_radius_m(self) -> float:
        """Radius of the disc a finger must stay out of: square hole fixtures by their circumscribed circle."""
        return self.entry.footprint_mm * MM / (math.sqrt(2.0) if self.kind is PartKind.HOLE else 2.0)


def nearest_entry(kind: PartKind, shape: Shape, size_mm: float | None, stub_mm: float | None = None,
                  catalogue: Mapping[str, CatalogueEntry] = CATALOGUE) -> CatalogueEntry:
    """The catalogue entry of ``kind``/``shape`` whose nominal size (and stub, for hub gears) is nearest.

    Raises ``LookupError`` when the catalogue has no part of that kind and shape.
    """
    candidates = [e for e in catalogue.values() if e.kind is kind and e.shape is shape]
    if not candidates:
        raise LookupError(f"the catalogue has no {shape.value} {kind.value}")
    size = size_mm if size_mm is not None else float(np.median([e.nominal_mm for e in candidates]))

    def cost(e: CatalogueEntry) -> float:
        c = abs(e.nominal_mm - size)
        if stub_mm is not None and e.stub_mm is not None:
            c += abs(e.stub_mm - stub_mm)
        return c

    return min(candidates, key=lambda e: (cost(e), e.id))


def perceived_parts(observation: Observation) -> dict[str, PerceivedPart]:
    """Instance id -> :class:`PerceivedPart` for every non-gripper instance of ``observation``: the nearest
    catalogue entry to what was perceived, and its CAD geometry (which depends on the part alone)."""
    bases = {inst.id: perceived_part(inst) for inst in observation.instances}
    out: dict[str, PerceivedPart] = {}
    for inst in observation.instances:
        base = bases[inst.id]
        if base.kind is PartKind.GRIPPER:
            continue
        entry = nearest_entry(base.kind, base.shape, inst.size_mm, inst.stub_mm)
        out[inst.id] = PerceivedPart(id=inst.id, category=inst.category, kind=base.kind, shape=base.shape,
                                     entry=entry, geometry=part_geometry(entry))
    return out


# ---------------------------------------------------------------------------------------------- detector
@dataclass(frozen=True)
class MaskDetection:
    """One instance mask the detector found in a wrist frame: its category and its surface points."""

    category: Category
    points: np.ndarray = field(repr=False)
    """(N, 3) world points of the mask's pixels (back-projected with the depth image)."""

    @property
    def pixels(self) -> int:
        """Mask size in pixels."""
        return int(self.points.shape[0])

    @property
    def centre(self) -> np.ndarray:
        """Coarse (x, y, top z) of the mask: mean XY of the points and their highest Z."""
        return np.array([*self.points[:, :2].mean(axis=0), self.points[:, 2].max()])

    def pose(self, shape: Shape) -> Detection:
        """Centroid, top height and yaw of the mask, assuming the part has ``shape``."""
        return estimate_pose(self.points, shape)


class MaskDetector:
    """Instance masks with detector categories from the renderer's segmentation (the detector stand-in)."""

    def __init__(self, camera: WristCamera, body_category: Mapping[int, Category]) -> None:
        self.camera = camera
        self._body_category = dict(body_category)

    @classmethod
    def for_cell(cls, cell: Cell, camera: WristCamera) -> MaskDetector:
        """The detector of a simulated cell: each part body is labelled once with its kind's category."""
        return cls(camera, {h.body_id: KIND_CATEGORY[h.part.kind] for h in cell.parts.values()
                            if h.part.kind in KIND_CATEGORY})

    def detect(self) -> list[MaskDetection]:
        """Every instance mask in the current wrist frame (largest first)."""
        depth, bodies = self.camera.depth_and_segmentation()
        out: list[MaskDetection] = []
        for body in np.unique(bodies):
            category = self._body_category.get(int(body))
            if category is None:
                continue
            rows, cols = np.nonzero(bodies == body)
            out.append(MaskDetection(category, self.camera.back_project(depth, rows, cols)))
        out.sort(key=lambda d: -d.pixels)
        return out


# ---------------------------------------------------------------------------------------------- the interface
class RobotInterface:
    """The robot side's only handle on the cell (see the module docstring)."""

    def __init__(self, runtime: CellRuntime, camera: WristCamera, detector: MaskDetector,
                 observation: Observation, plan: GlobalPlan | None = None) -> None:
        self._runtime = runtime
        self._cell = runtime.cell
        self._camera = camera
        self._detector = detector
        self.observation = observation
        """The Observation the plan was made from."""
        self.plan = plan
        """The plan being executed (its steps carry the bound parameters)."""
        self.perceived = perceived_parts(observation)
        """Instance id -> perceived part geometry (from the Observation and the catalogue)."""

    @classmethod
    def for_cell(cls, runtime: CellRuntime, camera: WristCamera, observation: Observation,
                 plan: GlobalPlan | None = None) -> RobotInterface:
        """The interface of a simulated cell with the segmentation-mask detector."""
        return cls(runtime, camera, MaskDetector.for_cell(runtime.cell, camera), observation, plan)

    # ------------------------------------------------------------------ observation and plan
    def instance(self, instance_id: str) -> Instance:
        """An Observation instance by id (``KeyError`` naming it otherwise)."""
        return self.observation.instance(instance_id)

    def step_params(self, gid: str) -> dict[str, object]:
        """The bound parameters of the plan step with global id ``gid``."""
        if self.plan is None:
            raise KeyError(f"no plan: cannot read the parameters of step {gid!r}")
        for gs in self.plan.steps:
            if gs.gid == gid:
                return dict(gs.step.params)
        raise KeyError(f"plan has no step {gid!r}")

    # ------------------------------------------------------------------ clock
    @property
    def time(self) -> float:
        """Simulated time in seconds."""
        return self._cell.time

    # ------------------------------------------------------------------ proprioception
    def joint_positions(self) -> np.ndarray:
        """The arm's six joint angles (rad)."""
        return self._cell.data.qpos[self._cell.arm_qpos].copy()

    def tcp_pos(self) -> np.ndarray:
        """TCP position in the table frame, by forward kinematics of the joint state."""
        return self._cell.tcp_pos()

    def tcp_yaw(self) -> float:
        """TCP yaw (rad) in the table plane, by forward kinematics."""
        return self._cell.tcp_yaw()

    def tcp_rot(self) -> np.ndarray:
        """TCP orientation (3x3 rotation matrix, table frame), by forward kinematics."""
        return self._cell.tcp_rot()

    # ------------------------------------------------------------------ gripper registers and commands
    def finger_opening_m(self) -> float:
        """Finger position register: distance between the pads' inner faces."""
        return self._cell.finger_opening_m()

    def object_detected(self) -> bool:
        """gOBJ: commanded closed, fingers stalled before closing fully."""
        return self._runtime.object_detected()

    def gripper_closing(self) -> bool:
        """Whether the fingers are commanded closed."""
        return self._runtime.gripper_closing()

    def grip(self, close: bool, opening_m: float | None = None) -> None:
        """Close (force-limited) or open to ``opening_m`` (default: the full stroke)."""
        if opening_m is None:
            self._runtime.grip(close=close)
        else:
            self._runtime.grip(close=close, opening_m=opening_m)

    # ------------------------------------------------------------------ F/T
    def ft(self) -> FTSample:
        """Latest F/T sample (table frame, tared)."""
        return self._runtime.ft()

    def tare(self) -> None:
        """Zero the F/T sensor at the current load."""
        self._runtime.tare()

    def within_limits(self) -> bool:
        """Whether the latest F/T sample is inside the safety thresholds."""
        return self._runtime.within_limits()

    @property
    def overload(self) -> str | None:
        """The latched safety stop's description, or None."""
        return self._runtime.overload

    def clear_overload(self) -> None:
        """Re-arm the safety stop."""
        self._runtime.clear_overload()

    # ------------------------------------------------------------------ motion
    def move(self, pos: np.ndarray, yaw: float, *, speed_m_s: float | None = None,
             settle: bool = True, around_base: bool = False) -> Generator[None, None, bool]:
        """TCP motion, a straight line or (``around_base``) an arc about the arm's base axis (yields once per
        tick); False if a safety stop interrupted it."""
        return self._runtime.move(pos, yaw, speed_m_s=speed_m_s, settle=settle, around_base=around_base)

    def wait(self, seconds: float) -> Generator[None, None, None]:
        """Hold the current references for ``seconds`` of simulated time."""
        return self._runtime.wait(seconds)

    def stop_motion(self) -> None:
        """Drop the running motion segment (the controller keeps its last target)."""
        self._runtime.segment = None

    def hold_current(self) -> None:
        """Make the current TCP pose the controller's target (and clear the feed-forward wrench)."""
        self._runtime.controller.hold_current(self._cell.data)

    def set_target(self, pos: np.ndarray, yaw: float) -> None:
        """Set the impedance controller's pose target directly."""
        self._runtime.controller.set_target(pos, yaw)

    def set_target_pose(self, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Set the controller's full pose target: position and orientation (unit quaternion w, x, y, z), for
        motions that tilt the tool (the insertion policy)."""
        self._runtime.controller.target_pos = np.asarray(pos, dtype=float).copy()
        self._runtime.controller.target_quat = np.asarray(quat_wxyz, dtype=float).copy()

    def set_target_pos(self, pos: np.ndarray) -> None:
        """Set only the controller's position target (yaw unchanged)."""
        self._runtime.controller.target_pos = np.asarray(pos, dtype=float).copy()

    def clear_feedforward(self) -> None:
        """Zero the controller's feed-forward wrench."""
        self._runtime.controller.wrench_ff[:] = 0.0

    def set_stiffness(self, stiffness: tuple[float, ...]) -> None:
        """Per-axis impedance stiffness (N/m x3, N m/rad x3)."""
        self._runtime.set_stiffness(stiffness)

    # ------------------------------------------------------------------ camera
    def detect(self) -> list[MaskDetection]:
        """The detector's instance masks in the current wrist RGB-D frame."""
        return self._detector.detect()

    def rgb(self) -> np.ndarray:
        """The wrist camera's RGB frame."""
        return self._camera.rgb()

    def depth(self) -> np.ndarray:
        """The wrist camera's depth frame (metres)."""
        return self._camera.depth_and_segmentation()[0]
