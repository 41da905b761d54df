"""``pegboard/PegInsert-v0``: the fine-insertion phase on the real cell physics, as a Gymnasium environment.

The cell is the one every trial runs on, reduced to one female fixture and the held male:
:func:`~pegboard.execution.cell.build_cell` compiles it (same MjSpec builder, same contact settings), and
:class:`~pegboard.execution.runtime.CellRuntime` steps it (the same 1 kHz impedance controller, 100 Hz tared
noisy F/T samples and the same F/T safety stop). Per (shape, size, clearance) the cell is built once per
environment instance, the arm is brought by IK to the hand-off pose above the female and the grasp settles;
that state is the snapshot every episode of that configuration starts from.

An episode is one hand-off to the policy after capture (paper V-B): the male hangs just above the female's
opening with

* an XY error: the female sits ``xy_error_mm`` from where the robot believes it (the hand-off pose), in
  direction ``xy_error_dir_deg``;
* a tilt: the male is tilted ``tilt_deg`` in the grasp, about the fingers' closing axis through its bottom
  centre (the way a captured male pivots between the pads);
* a yaw error: the female is turned ``yaw_error_deg`` from the insertion yaw;
* an in-grasp offset: the male is held ``grasp_offset_mm`` off its centre along the pads (tool X), as a pick
  after a localization error leaves it, and the female is moved with it, so that the XY error stays the
  male's own: the spiral captured the opening with the male, and the TCP is off the female's axis by the
  offset (default 0: the male centred between the pads);
* a friction coefficient (sliding) of the male and female geoms, for domain randomisation.

Each decision step the policy's action (:mod:`pegboard.execution.insertion.spaces`) moves the controller's
target in equal parts over ``samples_per_step`` F/T samples (10 ms each), and the observation is the 12-D
fusion of those samples: nothing else, in particular nothing from the simulator's truth. The truth (the male's
bottom relative to the female's seat and axis) is read only for the reward and for the episode's verdict:
seated (the reward's indicator) ends the episode as a success. The F/T hard limit, a simulation divergence or
a lost grasp end it as a failure (``info["failure"]``); the F/T limit wins over a simultaneous seat, as on the
cell, where the safety stop aborts the skill. The step budget truncates.

``info`` carries the truth for metrics (depth, XY error, seated fraction, the episode's case): it is for
verdicts and logging, never an input to a policy.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import numbers
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pegboard.execution.cell import Cell, CellBuildError, build_cell
from pegboard.execution.geometry import MM, yaw_quat
from pegboard.execution.insertion.reward import RewardTerms, RewardWeights, shaped_reward
from pegboard.execution.insertion.spaces import (
    ACTION_DIM,
    HAND_OFF_GAP_M,
    HAND_OFF_SETTLE_S,
    HAND_OFF_TILT_ALLOWANCE_DEG,
    INSERTION_STIFFNESS,
    MAX_FUSION_SAMPLES,
    OBS_DIM,
    ActionMapping,
    Envelope,
    ToolTarget,
    fuse_wrenches,
    observation_bounds,
    quat_wxyz,
    rotation_from_wxyz,
    wrench_array,
)
from pegboard.execution.oracle import SimOracle
from pegboard.execution.robot import ReachError, solve_ik
from pegboard.execution.runtime import (
    CLOSED_OPENING_M,
    CONTROL_DT_S,
    SAFETY_FORCE_N,
    SAFETY_TORQUE_NM,
    TICK_S,
    CellRuntime,
    FTSample,
    SimulationError,
)
from pegboard.model import Pair, PairType, Part, PartKind, Pose, Scene, Shape, SizeClass, Task, TaskMode
from pegboard.scenes.catalogue import CATALOGUE, PEG_WIDTH_MM, CatalogueEntry
from pegboard.world.state import yaw_offset_deg

logger = logging.getLogger(__name__)

FIXTURE_XY_M = (0.30, 0.0)
"""Where the female stands (well inside the UR3's reach, straight in front of the base)."""
MAX_TILT_DEG = HAND_OFF_TILT_ALLOWANCE_DEG
"""Largest in-grasp tilt an episode may ask for (the hand-off gap allows for it)."""
MAX_XY_ERROR_MM = 10.0
"""Largest XY error an episode may ask for (the spiral search's radius)."""
MAX_YAW_ERROR_DEG = 10.0
MAX_GRASP_OFFSET_MM = 4.0
"""Largest in-grasp offset along the pads an episode may ask for (the small pegs are 10 mm wide)."""
FRICTION_RANGE = (0.05, 2.0)
"""Sliding friction coefficients an episode may ask for."""
CLEARANCE_RANGE_MM = (0.1, 3.0)
"""Diametral clearances the environment builds (the issue's grid is 0.5, 1 and 2 mm)."""
SETUP_SETTLE_S = 0.3
"""Simulated time the grasp settles at the hand-off pose before the snapshot is taken."""
RESET_SETTLE_TICKS = round(HAND_OFF_SETTLE_S / TICK_S)
"""F/T samples (10 ms each) the re-posed male settles in the grasp before the sensor is tared."""
DEFAULT_SAMPLES_PER_STEP = 10
"""F/T samples per decision: 10 Hz decisions (the paper fuses up to 20)."""
DEFAULT_MAX_STEPS = 100
"""Decision budget of an episode (10 s of simulated time at 10 samples per step)."""
DEFAULT_CACHE_SIZE = 48
"""Compiled cells kept per environment instance (every shape x size x clearance of the issue's grid: 36)."""


class PairShape(str, Enum):
    """Which mating pair an episode inserts."""

    CIRCLE = "circle"
    HEXAGON = "hexagon"
    SQUARE = "square"
    GEAR = "gear"
    """A spur gear onto a shaft."""


_PAIR_TYPE = {
    PairShape.CIRCLE: PairType.CIRCLE_PEG_IN_HOLE,
    PairShape.HEXAGON: PairType.HEXAGON_PEG_IN_HOLE,
    PairShape.SQUARE: PairType.SQUARE_PEG_IN_HOLE,
    PairShape.GEAR: PairType.GEAR_ON_SHAFT,
}
_SIZE_BY_WIDTH_MM = {w: s for s, w in PEG_WIDTH_MM.items()}


def _size(value: object) -> SizeClass:
    """A size class from "S"/"M"/"L" or a peg width in mm (10/16/22; for gears the same class)."""
    if isinstance(value, SizeClass):
        return value
    if isinstance(value, str) and value in SizeClass.__members__:
        return SizeClass(value)
    if isinstance(value, numbers.Real) and not isinstance(value, bool) and float(value) in _SIZE_BY_WIDTH_MM:
        return _SIZE_BY_WIDTH_MM[float(value)]
    raise ValueError(f"size must be S, M, L or a peg width of {sorted(_SIZE_BY_WIDTH_MM)} mm, got {value!r}")


@dataclass(frozen=True)
class InsertionCase:
    """The parameters of one episode (module docstring)."""

    shape: PairShape = PairShape.CIRCLE
    size: SizeClass = SizeClass.M
    clearance_mm: float = 0.5
    """Diametral clearance: hole width (or gear bore) minus peg width (or shaft diameter)."""
    xy_error_mm: float = 0.0
    xy_error_dir_deg: float = 0.0
    tilt_deg: float = 0.0
    """Signed in-grasp tilt about the fingers' closing axis."""
    yaw_error_deg: float = 0.0
    """Signed yaw of the female away from the insertion yaw."""
    friction: float = 0.4
    grasp_offset_mm: float = 0.0
    """Signed offset of the held male from the pads' centre along the pads (tool X); the female moves with it."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", PairShape(self.shape))
        object.__setattr__(self, "size", _size(self.size))
        for name in ("clearance_mm", "xy_error_mm", "xy_error_dir_deg", "tilt_deg", "yaw_error_deg", "friction",
                     "grasp_offset_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"insertion case: {name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        checks = (
            ("clearance_mm", CLEARANCE_RANGE_MM[0] <= self.clearance_mm <= CLEARANCE_RANGE_MM[1],
             f"in {list(CLEARANCE_RANGE_MM)} mm"),
            ("xy_error_mm", 0.0 <= self.xy_error_mm <= MAX_XY_ERROR_MM, f"in [0, {MAX_XY_ERROR_MM}] mm"),
            ("tilt_deg", abs(self.tilt_deg) <= MAX_TILT_DEG, f"within +-{MAX_TILT_DEG} degrees"),
            ("yaw_error_deg", abs(self.yaw_error_deg) <= MAX_YAW_ERROR_DEG, f"within +-{MAX_YAW_ERROR_DEG} degrees"),
            ("friction", FRICTION_RANGE[0] <= self.friction <= FRICTION_RANGE[1], f"in {list(FRICTION_RANGE)}"),
            ("grasp_offset_mm", abs(self.grasp_offset_mm) <= MAX_GRASP_OFFSET_MM,
             f"within +-{MAX_GRASP_OFFSET_MM} mm"),
        )
        for name, ok, bound in checks:
            if not ok:
                raise ValueError(f"insertion case: {name}={getattr(self, name)} must be {bound}")

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly fields."""
        d = dataclasses.asdict(self)
        d["shape"] = self.shape.value
        d["size"] = self.size.value
        return d


@dataclass(frozen=True)
class CaseDistribution:
    """What :meth:`PegInsertEnv.reset` samples episodes from: choices and (low, high) ranges.

    Magnitudes are uniform in their range; the XY error's direction is uniform, and the tilt's, the yaw
    error's and the grasp offset's signs are equally likely.
    """

    shapes: tuple[PairShape, ...] = tuple(PairShape)
    sizes: tuple[SizeClass, ...] = tuple(SizeClass)
    clearances_mm: tuple[float, ...] = (0.5, 1.0, 2.0)
    xy_error_mm: tuple[float, float] = (0.0, 1.0)
    """Residual XY error after capture."""
    tilt_deg: tuple[float, float] = (0.0, 2.0)
    yaw_error_deg: tuple[float, float] = (0.0, 2.0)
    friction: tuple[float, float] = (0.3, 0.5)
    """Around the parts' nominal 0.4 (plastic on aluminium)."""
    grasp_offset_mm: tuple[float, float] = (0.0, 0.0)
    """Magnitude of the in-grasp offset along the pads. Drawn only when the range is not (0, 0), so that a
    distribution without offsets draws exactly the cases it drew before the offset existed."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "shapes", tuple(PairShape(s) for s in self.shapes))
        object.__setattr__(self, "sizes", tuple(_size(s) for s in self.sizes))
        object.__setattr__(self, "clearances_mm", tuple(float(c) for c in self.clearances_mm))
        if not self.shapes or not self.sizes or not self.clearances_mm:
            raise ValueError("case distribution: shapes, sizes and clearances_mm must not be empty")
        for name in ("xy_error_mm", "tilt_deg", "yaw_error_deg", "friction", "grasp_offset_mm"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not lo <= hi:
                raise ValueError(f"case distribution: {name} must be a (low, high) range, got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))
        # Fail at construction, not mid-training, on a range no case may take (InsertionCase validates).
        for clearance in self.clearances_mm:
            for i in (0, 1):
                InsertionCase(self.shapes[0], self.sizes[0], clearance, self.xy_error_mm[i], 0.0, self.tilt_deg[i],
                              self.yaw_error_deg[i], self.friction[i], self.grasp_offset_mm[i])

    def sample(self, rng: np.random.Generator, fixed: Mapping[str, object] | None = None) -> InsertionCase:
        """A case drawn from ``rng``; ``fixed`` sets any :class:`InsertionCase` field instead.

        Every draw happens whether or not the field is fixed, so one seed gives the same error directions and
        signs whatever the fixed fields are (a grid benchmark's seeds stay comparable across its cells).
        """
        fixed = dict(fixed or {})
        unknown = set(fixed) - {f.name for f in dataclasses.fields(InsertionCase)}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; known: "
                             f"{[f.name for f in dataclasses.fields(InsertionCase)]}")
        drawn: dict[str, object] = {
            "shape": self.shapes[int(rng.integers(len(self.shapes)))],
            "size": self.sizes[int(rng.integers(len(self.sizes)))],
            "clearance_mm": self.clearances_mm[int(rng.integers(len(self.clearances_mm)))],
            "xy_error_mm": float(rng.uniform(*self.xy_error_mm)),
            "xy_error_dir_deg": float(rng.uniform(0.0, 360.0)),
            "tilt_deg": float(rng.uniform(*self.tilt_deg)) * (1.0 if rng.random() < 0.5 else -1.0),
            "yaw_error_deg": float(rng.uniform(*self.yaw_error_deg)) * (1.0 if rng.random() < 0.5 else -1.0),
            "friction": float(rng.uniform(*self.friction)),
        }
        if self.grasp_offset_mm != (0.0, 0.0):
            drawn["grasp_offset_mm"] = (float(rng.uniform(*self.grasp_offset_mm))
                                        * (1.0 if rng.random() < 0.5 else -1.0))
        drawn.update(fixed)
        return InsertionCase(**drawn)  # type: ignore[arg-type]


@dataclass
class _Fixture:
    """One compiled configuration: the cell, its snapshot at the hand-off pose and the ids the env needs."""

    cell: Cell
    oracle: SimOracle
    snapshot: np.ndarray
    female_body: int
    female_pos0: np.ndarray
    female_yaw0_rad: float
    contact_geoms: np.ndarray
    hand_off_pos: np.ndarray
    hand_off_quat: np.ndarray
    pads_axis: np.ndarray
    """The TCP's X axis in the snapshot (along the pads): the direction of an in-grasp offset."""
    full_depth_mm: float
    """Insertion depth from the female's top to its seat."""
    female_top_z_m: float


MALE_ID = "male"
FEMALE_ID = "female"
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def _entries(shape: PairShape, size: SizeClass, clearance_mm: float) -> tuple[CatalogueEntry, CatalogueEntry]:
    """(male, female) catalogue entries with the requested diametral clearance."""
    tag = f"c{clearance_mm:g}".replace(".", "p")
    if shape is PairShape.GEAR:
        female = CATALOGUE[f"shaft_{size.value}"]
        base = CATALOGUE[f"gear_spur_{size.value}"]
        male = dataclasses.replace(base, id=f"{base.id}_{tag}", nominal_mm=female.nominal_mm + clearance_mm)
        return male, female
    male = CATALOGUE[f"peg_{shape.value}_{size.value}"]
    base = CATALOGUE[f"hole_{shape.value}_{size.value}"]
    return male, dataclasses.replace(base, id=f"{base.id}_{tag}", nominal_mm=male.nominal_mm + clearance_mm)


def _part(pid: str, entry: CatalogueEntry, pose: Pose, *, in_gripper: bool = False) -> Part:
    return Part(id=pid, kind=entry.kind, shape=entry.shape, size=entry.size, catalogue_id=entry.id,
                nominal_mm=entry.nominal_mm, stub_mm=entry.stub_mm, pose=pose, in_gripper=in_gripper)


def insertion_scene(shape: PairShape, size: SizeClass, clearance_mm: float
                    ) -> tuple[Scene, dict[str, CatalogueEntry]]:
    """The one-pair scene (female on the table, male in the gripper) and the catalogue that builds it."""
    male, female = _entries(shape, size, clearance_mm)
    catalogue = dict(CATALOGUE)
    catalogue[male.id] = male
    catalogue[female.id] = female
    parts = [
        _part(MALE_ID, male, Pose(x_m=FIXTURE_XY_M[0], y_m=FIXTURE_XY_M[1]), in_gripper=True),
        _part(FEMALE_ID, female, Pose(x_m=FIXTURE_XY_M[0], y_m=FIXTURE_XY_M[1])),
        Part(id="gripper", kind=PartKind.GRIPPER, shape=Shape.JAW, catalogue_id="gripper_2f85", nominal_mm=85.0,
             pose=Pose(x_m=0.3, z_m=0.3)),
    ]
    scene = Scene(id=f"peginsert_{shape.value}_{size.value}_{clearance_mm:g}".replace(".", "p"), parts=parts,
                  pairs=[Pair(id="p1", type=_PAIR_TYPE[shape], male=MALE_ID, female=FEMALE_ID)],
                  task=Task(instruction="insert the held part", mode=TaskMode.MACRO, selected_pairs=["p1"]))
    return scene, catalogue


def tilt_in_grasp(cell: Cell, part_id: str, tilt_deg: float) -> None:
    """Turn the held part ``part_id`` by ``tilt_deg`` about the fingers' closing axis (tool Y) through its
    bottom centre: a disturbance of the simulated world (episode set-up, benchmarks), never a robot action."""
    male = cell.parts[part_id]
    adr = male.qpos_adr
    assert adr is not None
    axis = cell.tcp_rot()[:, 1]
    cur = rotation_from_wxyz(cell.data.qpos[adr + 3:adr + 7])
    cell.data.qpos[adr + 3:adr + 7] = quat_wxyz(Rotation.from_rotvec(axis * math.radians(tilt_deg)) * cur)
    mujoco.mj_forward(cell.model, cell.data)


def offset_in_grasp(cell: Cell, part_id: str, offset_mm: float) -> None:
    """Slide the held part ``part_id`` by ``offset_mm`` along the pads (tool X, across the fingers' closing axis):
    a disturbance of the simulated world (episode set-up, benchmarks), never a robot action."""
    adr = cell.parts[part_id].qpos_adr
    assert adr is not None
    cell.data.qpos[adr:adr + 3] += cell.tcp_rot()[:, 0] * offset_mm * MM
    mujoco.mj_forward(cell.model, cell.data)


def grasp_state(cell: Cell, part_id: str) -> tuple[float, float]:
    """Simulator truth of how the held part ``part_id`` sits in the grasp: (the TCP's height above the part's
    bottom along the TCP's axis in mm, the angle between the part's axis and the TCP's in degrees). For the
    reward and diagnoses only: no policy or skill input."""
    rot = cell.tcp_rot()  # its Z axis points from the TCP along the tool, down at the part
    height = float(rot[:, 2] @ (cell.part_pos(part_id) - cell.tcp_pos())) * 1000.0
    male_axis = cell.data.xmat[cell.parts[part_id].body_id].reshape(3, 3)[:, 2]
    angle = math.degrees(math.acos(min(1.0, abs(float(rot[:, 2] @ male_axis)))))
    return height, angle


def _insertion_yaw_rad(cell: Cell) -> float:
    """TCP yaw that brings the held male's cross-section onto the female's (the grasp turns it 90 degrees)."""
    male = cell.parts[MALE_ID]
    held = math.degrees(cell.part_yaw(MALE_ID) - cell.tcp_yaw())
    female_yaw = math.degrees(cell.part_yaw(FEMALE_ID))
    return math.radians(yaw_offset_deg(male.part.shape, female_yaw - held))


def _tcp_rotation(cell: Cell) -> Rotation:
    """The TCP's measured orientation (forward kinematics), via MuJoCo's quaternion (scipy's from_matrix is
    ~10x slower and runs every F/T sample)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, cell.data.site_xmat[cell.tcp_site])
    return rotation_from_wxyz(q)


def _frame(pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


def _build_fixture(shape: PairShape, size: SizeClass, clearance_mm: float, stiffness: tuple[float, ...]) -> _Fixture:
    scene, catalogue = insertion_scene(shape, size, clearance_mm)
    cell = build_cell(scene, check_reach=False, catalogue=catalogue)
    m, d = cell.model, cell.data
    male, female = cell.parts[MALE_ID], cell.parts[FEMALE_ID]
    assert male.qpos_adr is not None  # the held part is a free body (build_cell checks)
    female_top = float(d.xpos[female.body_id][2]) + female.geometry.height_m
    # hand_off_gap_m's two terms, added in this order so the hand-off pose is bit for bit the one the shipped
    # policy was trained from.
    allowance = male.entry.footprint_mm * MM / 2 * math.sin(math.radians(HAND_OFF_TILT_ALLOWANCE_DEG))
    yaw = _insertion_yaw_rad(cell)
    start = np.array([FIXTURE_XY_M[0], FIXTURE_XY_M[1],
                      female_top + HAND_OFF_GAP_M + allowance + male.geometry.grasp_height_m])
    try:
        q = solve_ik(m, start, yaw, d.qpos[cell.arm_qpos].copy())
    except ReachError as err:
        raise CellBuildError(f"insertion cell {scene.id}: hand-off pose out of reach: {err}") from err
    # Carry the held male with the tool: same pose relative to the TCP before and after the IK jump.
    rel = np.linalg.inv(_frame(cell.tcp_pos(), cell.tcp_rot())) @ _frame(d.xpos[male.body_id],
                                                                         d.xmat[male.body_id].reshape(3, 3))
    d.qpos[cell.arm_qpos] = q
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    world = _frame(cell.tcp_pos(), cell.tcp_rot()) @ rel
    adr = male.qpos_adr
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, world[:3, :3].reshape(-1))
    d.qpos[adr:adr + 3] = world[:3, 3]
    d.qpos[adr + 3:adr + 7] = quat
    mujoco.mj_forward(m, d)
    rt = CellRuntime(cell)
    rt.controller.set_target(start, yaw)
    rt.set_stiffness(stiffness)
    for _ in range(round(SETUP_SETTLE_S / TICK_S)):
        rt.advance(TICK_S)
    if rt.overload or cell.finger_opening_m() < CLOSED_OPENING_M:
        raise CellBuildError(f"insertion cell {scene.id}: the grasp did not settle at the hand-off pose "
                             f"({rt.overload or 'fingers closed on nothing'})")
    misalign = abs(yaw_offset_deg(male.part.shape, math.degrees(cell.part_yaw(MALE_ID) - cell.part_yaw(FEMALE_ID))))
    if misalign > 1.0:
        raise CellBuildError(f"insertion cell {scene.id}: held male is {misalign:.1f} degrees off the female's yaw")
    snapshot = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, snapshot, _STATE)
    return _Fixture(
        cell=cell,
        oracle=SimOracle(scene, cell),
        snapshot=snapshot,
        female_body=female.body_id,
        female_pos0=m.body_pos[female.body_id].copy(),
        female_yaw0_rad=math.radians(female.part.pose.yaw_deg),
        contact_geoms=np.array([*male.geom_ids, *female.geom_ids], dtype=int),
        hand_off_pos=rt.controller.target_pos.copy(),
        hand_off_quat=rt.controller.target_quat.copy(),
        pads_axis=cell.tcp_rot()[:, 0].copy(),
        full_depth_mm=(female.geometry.height_m - female.geometry.seat_m) * 1000.0,
        female_top_z_m=female_top,
    )


@dataclass
class _Episode:
    case: InsertionCase
    fixture: _Fixture
    runtime: CellRuntime
    target: ToolTarget
    prev_z_m: float
    last_obs: np.ndarray
    t0_s: float
    grasp0: tuple[float, float]
    """:func:`grasp_state` at the hand-off (after the settle): the reward's in-grasp terms count from it."""
    steps: int = 0
    done: bool = False
    physics_steps: int = 0


class PegInsertEnv(gym.Env[np.ndarray, np.ndarray]):
    """Fine insertion on the simulated cell (module docstring). Keyword-only construction.

    ``reset(seed=..., options={...})``: ``options`` fixes any :class:`InsertionCase` field for that episode
    (``shape``, ``size``, ``clearance_mm``, ``xy_error_mm``, ``xy_error_dir_deg``, ``tilt_deg``,
    ``yaw_error_deg``, ``friction``); the others are drawn from ``distribution``.
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": 10}

    def __init__(self, *, distribution: CaseDistribution | None = None, weights: RewardWeights | None = None,
                 mapping: ActionMapping | None = None, envelope: Envelope | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS, samples_per_step: int = DEFAULT_SAMPLES_PER_STEP,
                 stiffness: tuple[float, ...] = INSERTION_STIFFNESS, safety_force_n: float = SAFETY_FORCE_N,
                 safety_torque_nm: float = SAFETY_TORQUE_NM, cache_size: int = DEFAULT_CACHE_SIZE,
                 render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"PegInsertEnv renders nothing (render_mode must be None, got {render_mode!r})")
        if not 1 <= samples_per_step <= MAX_FUSION_SAMPLES:
            raise ValueError(f"samples_per_step must be 1..{MAX_FUSION_SAMPLES}, got {samples_per_step}")
        if max_steps < 1 or cache_size < 1:
            raise ValueError(f"max_steps and cache_size must be positive, got {max_steps}, {cache_size}")
        if len(stiffness) != 6:
            raise ValueError(f"stiffness needs 6 values (N/m x3, N m/rad x3), got {len(stiffness)}")
        self.distribution = distribution or CaseDistribution()
        self.weights = weights or RewardWeights()
        self.mapping = mapping or ActionMapping()
        self.envelope = envelope or Envelope()
        self.max_steps = max_steps
        self.samples_per_step = samples_per_step
        self.stiffness = tuple(float(s) for s in stiffness)
        self.safety_force_n = safety_force_n
        self.safety_torque_nm = safety_torque_nm
        self.cache_size = cache_size
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        low, high = observation_bounds()
        self.observation_space = gym.spaces.Box(low, high, shape=(OBS_DIM,), dtype=np.float32)
        self._fixtures: OrderedDict[tuple[PairShape, SizeClass, float], _Fixture] = OrderedDict()
        self._ep: _Episode | None = None

    # ------------------------------------------------------------------ configuration cache
    def fixture_count(self) -> int:
        """How many compiled cells this instance holds."""
        return len(self._fixtures)

    def _fixture(self, case: InsertionCase) -> _Fixture:
        key = (case.shape, case.size, case.clearance_mm)
        fx = self._fixtures.get(key)
        if fx is None:
            fx = _build_fixture(case.shape, case.size, case.clearance_mm, self.stiffness)
            self._fixtures[key] = fx
            while len(self._fixtures) > self.cache_size:
                self._fixtures.popitem(last=False)
        else:
            self._fixtures.move_to_end(key)
        return fx

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (class docstring); returns the fused F/T window of the tared, settled hand-off."""
        super().reset(seed=seed)
        rng = self.np_random
        case = self.distribution.sample(rng, options)
        noise_seed = int(rng.integers(2**31))
        fx = self._fixture(case)
        cell = fx.cell
        m, d = cell.model, cell.data
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, fx.snapshot, _STATE)
        err = case.xy_error_mm * MM
        a = math.radians(case.xy_error_dir_deg)
        # The female follows an in-grasp offset (module docstring): the XY error stays the male's own.
        along_pads = fx.pads_axis * case.grasp_offset_mm * MM
        m.body_pos[fx.female_body] = (fx.female_pos0 + np.array([err * math.cos(a), err * math.sin(a), 0.0])
                                      + np.array([along_pads[0], along_pads[1], 0.0]))
        m.body_quat[fx.female_body] = yaw_quat(fx.female_yaw0_rad + math.radians(case.yaw_error_deg))
        m.geom_friction[fx.contact_geoms, 0] = case.friction
        mujoco.mj_forward(m, d)
        if case.grasp_offset_mm:
            offset_in_grasp(cell, MALE_ID, case.grasp_offset_mm)
        if case.tilt_deg:
            tilt_in_grasp(cell, MALE_ID, case.tilt_deg)
        rt = CellRuntime(cell, seed=noise_seed, safety_force_n=self.safety_force_n,
                         safety_torque_nm=self.safety_torque_nm)
        rt.controller.target_pos = fx.hand_off_pos.copy()
        rt.controller.target_quat = fx.hand_off_quat.copy()
        rt.set_stiffness(self.stiffness)
        for _ in range(RESET_SETTLE_TICKS):
            rt.advance(TICK_S)
        rt.tare()
        samples: list[FTSample] = []
        for _ in range(self.samples_per_step):
            rt.advance(TICK_S)
            samples.append(rt.ft())
        if rt.overload:
            raise RuntimeError(f"PegInsertEnv.reset: the hand-off state tripped the F/T limit ({rt.overload}); "
                               f"case {case.as_dict()}")
        obs = fuse_wrenches(samples)
        target = ToolTarget(fx.hand_off_pos, rotation_from_wxyz(fx.hand_off_quat), self.envelope)
        self._ep = _Episode(case=case, fixture=fx, runtime=rt, target=target,
                            prev_z_m=float(cell.part_pos(MALE_ID)[2]), last_obs=obs, t0_s=cell.time,
                            grasp0=grasp_state(cell, MALE_ID))
        return obs, {"case": case.as_dict(), **self._truth(fx)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One decision: move the target over ``samples_per_step`` F/T samples, fuse them, judge the state."""
        ep = self._ep
        if ep is None or ep.done:
            raise RuntimeError("PegInsertEnv.step called before reset() or after the episode ended")
        cell, rt = ep.fixture.cell, ep.runtime
        inc = self.mapping.increment(action).scaled(1.0 / self.samples_per_step)
        samples: list[FTSample] = []
        failure = ""
        steps_per_tick = round(TICK_S / CONTROL_DT_S) * max(1, round(CONTROL_DT_S / cell.model.opt.timestep))
        for _ in range(self.samples_per_step):
            # The robot-side loop: the target moves on the measured pose (forward kinematics) only.
            ep.target.apply(inc, cell.tcp_pos(), _tcp_rotation(cell))
            rt.controller.target_pos = ep.target.pos.copy()
            rt.controller.target_quat = ep.target.quat
            try:
                rt.advance(TICK_S)
            except SimulationError as exc:
                logger.warning("PegInsertEnv: %s (case %s)", exc, ep.case.as_dict())
                failure = "diverged"
                break
            ep.physics_steps += steps_per_tick
            samples.append(rt.ft())
            if rt.overload:
                # The hard interrupt: the runtime froze the controller within this cycle; stop commanding.
                failure = "overload"
                break
        ep.steps += 1
        obs = fuse_wrenches(samples) if samples else ep.last_obs
        ep.last_obs = obs
        if not failure and cell.finger_opening_m() < CLOSED_OPENING_M:
            failure = "dropped"
        truth = self._truth(ep.fixture) if failure != "diverged" else {}
        z = float(cell.part_pos(MALE_ID)[2]) if truth else ep.prev_z_m
        # The reward's indicator: the male's bottom within the tolerance of the seat, over the opening.
        seat_fraction = 1.0 - self.weights.seat_tolerance_mm / ep.fixture.full_depth_mm
        seated = bool(truth) and not failure and bool(truth["seated_fraction"] >= seat_fraction)
        w = wrench_array(samples) if samples else np.zeros((1, 6))
        terms: RewardTerms = shaped_reward(
            self.weights, depth_gain_mm=(ep.prev_z_m - z) * 1000.0,
            xy_error_mm=float(truth.get("xy_error_mm", 0.0)), mean_wrench=w.mean(axis=0),
            peak_wrench=np.abs(w).max(axis=0), seated=seated, overload=failure in ("overload", "diverged"),
            grasp_slip_mm=max(0.0, ep.grasp0[0] - truth["grasp_height_mm"]) if truth else 0.0,
            grasp_pivot_deg=max(0.0, truth["grasp_angle_deg"] - ep.grasp0[1]) if truth else 0.0)
        ep.prev_z_m = z
        terminated = seated or bool(failure)
        truncated = not terminated and ep.steps >= self.max_steps
        ep.done = terminated or truncated
        reward = terms.total
        info: dict[str, Any] = {
            **truth,
            "seated": seated,
            "failure": failure,
            "overload": rt.overload or "",
            "peak_force_n": float(np.linalg.norm(w[:, :3], axis=1).max()),
            "sim_time_s": cell.time - ep.t0_s,
            "physics_steps": ep.physics_steps,
            "reward_terms": terms.as_dict(),
        }
        if ep.done:
            info["is_success"] = seated
            info["episode_steps"] = ep.steps
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------ helpers
    @property
    def case(self) -> InsertionCase | None:
        """The running episode's case (None before the first reset)."""
        return self._ep.case if self._ep else None

    @property
    def runtime(self) -> CellRuntime | None:
        """The running episode's cell runtime: simulator side, for verdicts, metrics and tests (a policy gets
        only the observation)."""
        return self._ep.runtime if self._ep else None

    def _truth(self, fx: _Fixture) -> dict[str, float]:
        """Privileged state for the reward, the verdict and metrics."""
        cell = fx.cell
        male = cell.part_pos(MALE_ID)
        female = cell.part_pos(FEMALE_ID)
        height, angle = grasp_state(cell, MALE_ID)
        return {
            "depth_mm": (fx.female_top_z_m - float(male[2])) * 1000.0,
            "xy_error_mm": float(np.hypot(*(male[:2] - female[:2]))) * 1000.0,
            "seated_fraction": float(fx.oracle.insert_fraction(MALE_ID, FEMALE_ID)),
            "tilt_deg": float(cell.part_tilt_deg(MALE_ID)),
            "grasp_height_mm": height,
            "grasp_angle_deg": angle,
        }

