"""The simulated UR3 assembly cell: a :class:`~pegboard.model.Scene` compiled into a MuJoCo model.

:func:`build_cell` assembles, programmatically with :class:`mujoco.MjSpec` (no XML per scene), a table, every
part of the scene from its catalogue entry (hole fixtures, pegs, gears with bores, shafts, pre-mounted hub
gears, stacked parts, the held part between the fingers), the UR3-class arm with its F/T sensor, gripper and
wrist camera, a cell camera for videos, and DESIGN.md's measured contact settings. Fixtures, shafts and
pre-mounted gears are welded to the world; pegs and loose gears are free bodies.

Scenes the cell cannot build (an unknown catalogue id, parts standing on the table that overlap, a part the arm
cannot reach) raise :class:`CellBuildError` before anything is simulated.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import mujoco
import numpy as np

from pegboard.execution.geometry import (
    MM,
    PartGeometry,
    build_part,
    configure_physics,
    yaw_quat,
)
from pegboard.execution.robot import (
    CAMERA_NAME,
    FINGER_HALF_STROKE_M,
    FT_FORCE_SENSOR,
    FT_TORQUE_SENSOR,
    HOME_Q_RAD,
    TCP_SITE,
    ReachError,
    RobotNames,
    add_ur3,
    solve_ik,
)
from pegboard.model import Part, PartKind, Scene
from pegboard.scenes.catalogue import CATALOGUE, CatalogueEntry

logger = logging.getLogger(__name__)

TABLE_HALF_M = 0.7
OBSERVATION_TCP_M = (0.28, 0.0, 0.30)
"""The retreat/observation pose of the TCP (pointing down, yaw 0)."""
SAFE_Z_M = 0.16
"""Height of the TCP for transit moves: clears every part standing on the table, with a held part below."""
OVERLAP_TOLERANCE_M = 0.001
"""Footprints of parts standing on the table may touch but not overlap by more than this."""
REACH_CHECK_Z_M = (0.03, SAFE_Z_M)
"""TCP heights above each part's footprint centre that the arm must reach (grasp/insert, transit)."""
OFFSCREEN_W = 640
OFFSCREEN_H = 480
CELL_CAMERA = "cell_cam"
OBSERVATION_CAMERA = "overview_rgbd"
OBSERVATION_WIDTH_PX = 640
OBSERVATION_HEIGHT_PX = 480
OBSERVATION_FOCAL_PX = 615.0
"""D435i colour stream at 640x480: fx = fy of about 615 px (vertical field of view 42.6 degrees)."""
OBSERVATION_TARGET_M = (0.22, 0.0, 0.0)
"""The point the observation camera looks at: the middle of the workspace (parts lie at x 0.06-0.42 m,
|y| <= 0.39 m)."""
OBSERVATION_DISTANCE_M = 0.90
OBSERVATION_PITCH_DEG = 35.0
"""The camera stands in front of the workspace (+X), tilted 35 degrees from straight down, so that it sees a
held part between the fingers from the side; from straight above the gripper hides it (see execution.render)."""


class CellBuildError(ValueError):
    """The cell cannot be built from this scene (bad geometry, overlap, out of reach)."""


@dataclass
class PartHandle:
    """One part in the compiled model."""

    part: Part
    entry: CatalogueEntry
    geometry: PartGeometry
    body_id: int
    qpos_adr: int | None
    """Start of the free joint's qpos block, or None for parts welded to the world."""
    geom_ids: tuple[int, ...] = ()

    @property
    def movable(self) -> bool:
        """Whether the part is a free body."""
        return self.qpos_adr is not None


@dataclass
class Cell:
    """A compiled cell: model, data and handles to its parts and robot."""

    scene: Scene
    model: mujoco.MjModel
    data: mujoco.MjData
    parts: dict[str, PartHandle]
    robot: RobotNames
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    finger_qpos: np.ndarray
    finger_dof: np.ndarray
    arm_act: np.ndarray
    finger_act: np.ndarray
    tcp_site: int
    ft_force_adr: int
    ft_torque_adr: int
    gripper_body: int
    body_part: dict[int, str] = field(default_factory=dict)
    """Body id -> part id, for segmentation masks and contact attribution."""
    robot_bodies: frozenset[int] = frozenset()

    @property
    def time(self) -> float:
        """Simulated time in seconds."""
        return float(self.data.time)

    def tcp_pos(self) -> np.ndarray:
        """TCP position in the table frame (copy)."""
        return self.data.site_xpos[self.tcp_site].copy()

    def base_axis_xy(self) -> tuple[float, float]:
        """Table-plane position of the arm's base joint axis (vertical): the robot's own kinematic model."""
        anchor = self.data.xanchor[self.model.dof_jntid[self.arm_dof[0]]]
        return float(anchor[0]), float(anchor[1])

    def tcp_rot(self) -> np.ndarray:
        """TCP rotation matrix (copy)."""
        return self.data.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def tcp_yaw(self) -> float:
        """Yaw (rad) of the TCP's X axis in the table plane."""
        r = self.tcp_rot()
        return math.atan2(r[1, 0], r[0, 0])

    def finger_opening_m(self) -> float:
        """Distance between the pads' inner faces."""
        return float(self.data.qpos[self.finger_qpos].sum())

    def part_pos(self, part_id: str) -> np.ndarray:
        """True position of a part's body origin (bottom centre)."""
        return self.data.xpos[self.parts[part_id].body_id].copy()

    def part_yaw(self, part_id: str) -> float:
        """True yaw (rad) of a part about +Z."""
        r = self.data.xmat[self.parts[part_id].body_id].reshape(3, 3)
        return math.atan2(r[1, 0], r[0, 0])

    def part_tilt_deg(self, part_id: str) -> float:
        """Angle between a part's +Z axis and the world +Z."""
        r = self.data.xmat[self.parts[part_id].body_id].reshape(3, 3)
        return math.degrees(math.acos(max(-1.0, min(1.0, float(r[2, 2])))))

    def raw_wrench(self) -> np.ndarray:
        """Noise-free sensor reading (force N, torque N m) in the sensor frame, as MuJoCo computes it."""
        s = self.data.sensordata
        f, t = self.ft_force_adr, self.ft_torque_adr
        return np.concatenate([s[f:f + 3], s[t:t + 3]])

    def finite(self) -> bool:
        """False once the simulation produced NaN/inf or diverged."""
        return bool(np.isfinite(self.data.qpos).all() and np.isfinite(self.data.qvel).all()
                    and np.abs(self.data.qvel).max(initial=0.0) < 1e3)


def _entry(part: Part, catalogue: Mapping[str, CatalogueEntry] = CATALOGUE) -> CatalogueEntry:
    try:
        return catalogue[part.catalogue_id]
    except KeyError:
        raise CellBuildError(f"parts[{part.id}]: unknown catalogue id {part.catalogue_id!r}") from None


def _footprint_radius_m(entry: CatalogueEntry) -> float:
    return entry.footprint_mm * MM / 2


def check_layout(scene: Scene, catalogue: Mapping[str, CatalogueEntry] = CATALOGUE) -> None:
    """Raise :class:`CellBuildError` if parts standing on the table overlap or catalogue data disagree."""
    standing: list[tuple[Part, CatalogueEntry]] = []
    for part in scene.parts:
        if part.kind is PartKind.GRIPPER:
            continue
        entry = _entry(part, catalogue)
        if entry.kind is not part.kind or entry.shape is not part.shape:
            raise CellBuildError(f"parts[{part.id}]: catalogue {entry.id} is a {entry.shape.value} "
                                 f"{entry.kind.value}, the scene says {part.shape.value} {part.kind.value}")
        if part.rests_on is None and not part.in_gripper and part.mounted_on is None:
            standing.append((part, entry))
    for i, (a, ea) in enumerate(standing):
        for b, eb in standing[i + 1:]:
            gap = math.hypot(a.pose.x_m - b.pose.x_m, a.pose.y_m - b.pose.y_m)
            # Footprints are bounding squares; their inscribed circles are a conservative overlap test.
            need = _footprint_radius_m(ea) * _inscribed(ea) + _footprint_radius_m(eb) * _inscribed(eb)
            if gap + OVERLAP_TOLERANCE_M < need:
                raise CellBuildError(f"parts {a.id} and {b.id} overlap on the table (centres {gap * 1000:.1f} mm "
                                     f"apart, footprints need {need * 1000:.1f} mm)")


def _inscribed(entry: CatalogueEntry) -> float:
    # Round parts fill their bounding square's inscribed circle; others are at least that large.
    return 1.0 if entry.kind in (PartKind.GEAR, PartKind.SHAFT) else 0.9


def _add_scene_parts(spec: mujoco.MjSpec, scene: Scene, catalogue: Mapping[str, CatalogueEntry]
                     ) -> dict[str, tuple[Part, CatalogueEntry, PartGeometry]]:
    built: dict[str, tuple[Part, CatalogueEntry, PartGeometry]] = {}
    for part in scene.parts:
        if part.kind is PartKind.GRIPPER:
            continue
        entry = _entry(part, catalogue)
        body = spec.worldbody.add_body()
        body.name = part.id
        body.pos = [part.pose.x_m, part.pose.y_m, part.pose.z_m]
        body.quat = yaw_quat(math.radians(part.pose.yaw_deg))
        static = part.kind in (PartKind.HOLE, PartKind.SHAFT) or part.mounted_on is not None
        if not static:
            fj = body.add_freejoint()
            fj.name = f"{part.id}_free"
        geo = build_part(spec, body, part.id, entry)
        built[part.id] = (part, entry, geo)
    return built


def _add_environment(spec: mujoco.MjSpec) -> None:
    spec.visual.global_.offwidth = OFFSCREEN_W
    spec.visual.global_.offheight = OFFSCREEN_H
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_PLANE
    table.size = [TABLE_HALF_M, TABLE_HALF_M, 0.01]
    table.rgba = [0.82, 0.8, 0.76, 1.0]
    light = spec.worldbody.add_light()
    light.pos = [0.3, 0.0, 1.5]
    light.dir = [0.0, 0.0, -1.0]
    cam = spec.worldbody.add_camera()
    cam.name = CELL_CAMERA
    cam.pos = [0.95, -0.55, 0.75]
    # Look at roughly (0.28, 0, 0.05).
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
    cam.targetbody = "ur3_base"
    cam.fovy = 45.0
    add_observation_camera(spec)


def add_observation_camera(spec: mujoco.MjSpec) -> None:
    """Add the fixed observation camera (the view :mod:`pegboard.execution.render` renders)."""
    pitch = math.radians(OBSERVATION_PITCH_DEG)
    target = np.asarray(OBSERVATION_TARGET_M)
    cam = spec.worldbody.add_camera()
    cam.name = OBSERVATION_CAMERA
    cam.pos = list(target + OBSERVATION_DISTANCE_M * np.array([math.sin(pitch), 0.0, math.cos(pitch)]))
    # MuJoCo cameras look along their -Z with +Y up in the image. A +90 degree turn about Z puts image columns
    # along table +Y; the tilt about the camera's own X then turns the view back towards the robot.
    turn = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    tilt = np.array([math.cos(pitch / 2), math.sin(pitch / 2), 0.0, 0.0])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, turn, tilt)
    cam.quat = list(quat)
    cam.fovy = math.degrees(2.0 * math.atan(0.5 * OBSERVATION_HEIGHT_PX / OBSERVATION_FOCAL_PX))


def build_cell(scene: Scene, *, check_reach: bool = True,
               catalogue: Mapping[str, CatalogueEntry] = CATALOGUE) -> Cell:
    """Compile ``scene`` into a cell with the arm at its observation pose (holding the held part, if any).

    ``catalogue`` overrides part dimensions (the clearance benchmark builds holes with other clearances).
    Raises :class:`CellBuildError` for scenes the cell cannot build.
    """
    check_layout(scene, catalogue)
    spec = mujoco.MjSpec()
    configure_physics(spec)
    names = add_ur3(spec)  # first, so its dofs come first
    _add_environment(spec)
    built = _add_scene_parts(spec, scene, catalogue)
    try:
        model = spec.compile()
    except Exception as err:  # MuJoCo raises a plain ValueError with its compiler message.
        raise CellBuildError(f"scene {scene.id}: MuJoCo could not compile the cell: {err}") from err
    data = mujoco.MjData(model)
    cell = _handles(scene, model, data, names, built)
    home = solve_ik(model, np.array(OBSERVATION_TCP_M), 0.0, np.array(HOME_Q_RAD))
    data.qpos[cell.arm_qpos] = home
    data.qpos[cell.finger_qpos] = FINGER_HALF_STROKE_M
    data.ctrl[cell.finger_act] = FINGER_HALF_STROKE_M
    mujoco.mj_forward(model, data)
    if check_reach:
        _check_reach(cell, home)
    held = scene.held_part
    if held is not None:
        _place_in_gripper(cell, held)
    mujoco.mj_forward(model, data)
    return cell


def _handles(scene: Scene, model: mujoco.MjModel, data: mujoco.MjData, names: RobotNames,
             built: dict[str, tuple[Part, CatalogueEntry, PartGeometry]]) -> Cell:
    parts: dict[str, PartHandle] = {}
    body_part: dict[int, str] = {}
    for pid, (part, entry, geo) in built.items():
        bid = model.body(pid).id
        adr: int | None = None
        if model.body_jntnum[bid] > 0:
            adr = int(model.jnt_qposadr[model.body_jntadr[bid]])
        geoms = tuple(int(g) for g in np.nonzero(model.geom_bodyid == bid)[0])
        parts[pid] = PartHandle(part, entry, geo, bid, adr, geoms)
        body_part[bid] = pid
    arm_j = [model.joint(j).id for j in names.joints]
    fin_j = [model.joint(f"{f}_slide").id for f in names.fingers]
    grip = model.body(names.gripper_body).id
    robot_bodies = frozenset(b for b in range(model.nbody) if _is_robot(model, b))
    return Cell(
        scene=scene,
        model=model,
        data=data,
        parts=parts,
        robot=names,
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_j]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm_j]),
        finger_qpos=np.array([model.jnt_qposadr[j] for j in fin_j]),
        finger_dof=np.array([model.jnt_dofadr[j] for j in fin_j]),
        arm_act=np.array([model.actuator(a).id for a in names.arm_actuators]),
        finger_act=np.array([model.actuator(a).id for a in names.finger_actuators]),
        tcp_site=model.site(TCP_SITE).id,
        ft_force_adr=int(model.sensor_adr[model.sensor(FT_FORCE_SENSOR).id]),
        ft_torque_adr=int(model.sensor_adr[model.sensor(FT_TORQUE_SENSOR).id]),
        gripper_body=grip,
        body_part=body_part,
        robot_bodies=robot_bodies,
    )


def _is_robot(model: mujoco.MjModel, body: int) -> bool:
    root = model.body("ur3_base").id
    b = body
    while b > 0:
        if b == root:
            return True
        b = int(model.body_parentid[b])
    return False


def _check_reach(cell: Cell, home: np.ndarray) -> None:
    for pid, handle in cell.parts.items():
        if handle.part.in_gripper:
            continue
        top = float(cell.data.xpos[handle.body_id][2]) + handle.geometry.height_m
        for dz in REACH_CHECK_Z_M:
            target = np.array([handle.part.pose.x_m, handle.part.pose.y_m, max(top, 0.0) + dz])
            try:
                solve_ik(cell.model, target, 0.0, home)
            except ReachError as err:
                raise CellBuildError(f"parts[{pid}] at ({handle.part.pose.x_m:.3f}, {handle.part.pose.y_m:.3f}) "
                                     f"m is out of the arm's reach: {err}") from None


def _place_in_gripper(cell: Cell, part_id: str) -> None:
    """Put a held part between the pads at its grasp height, with the fingers closed on it."""
    handle = cell.parts[part_id]
    if handle.qpos_adr is None:
        raise CellBuildError(f"parts[{part_id}]: a held part must be movable")
    tcp = cell.tcp_pos()
    yaw = cell.tcp_yaw()
    pos = tcp - np.array([0.0, 0.0, handle.geometry.grasp_height_m])
    # Fingers close along the tool Y axis; a part's flats face its +X at yaw 0, so turn it by 90 degrees.
    q = np.array(yaw_quat(yaw + math.pi / 2))
    adr = handle.qpos_adr
    cell.data.qpos[adr:adr + 3] = pos
    cell.data.qpos[adr + 3:adr + 7] = q
    half = handle.geometry.grasp_width_m / 2
    cell.data.qpos[cell.finger_qpos] = min(half, FINGER_HALF_STROKE_M)
    cell.data.ctrl[cell.finger_act] = 0.0


def wrist_camera_id(cell: Cell) -> int:
    """Id of the eye-in-hand camera."""
    return int(cell.model.camera(CAMERA_NAME).id)
