"""What every skill shares: results with typed failure causes, the robot's belief, the skill context, the
safe-motion layer, and the registry that the behaviour-tree compiler reads.

Skills are generators that command the robot through :class:`~pegboard.execution.interface.RobotInterface`
and yield once per tick; the caller (the behaviour tree, or :func:`~pegboard.execution.runtime.drive`)
advances the physics between yields. A skill returns a :class:`SkillResult`. Skills act on what the robot
*believes* (:class:`Belief`): the Observation's poses, updated by the robot's own localizations, placements
and insertions, never on the simulator's truth.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from pegboard.execution.cell import SAFE_Z_M
from pegboard.execution.insertion.policy import InsertionActor
from pegboard.execution.interface import PerceivedPart, RobotInterface
from pegboard.execution.robot import FINGER_HALF_STROKE_M
from pegboard.model import ActionName, Category, Observation, PlanStep

logger = logging.getLogger(__name__)

PREGRASP_MARGIN_M = 0.016
"""The fingers open to the part's width plus this before descending (2F-85: commanded width)."""
OPENED_TOLERANCE_M = 0.004
"""After a let-go the finger position register must be within this of the commanded opening (else a part
is still jammed between the pads)."""


class SkillStatus(str, Enum):
    """Outcome of a skill."""

    SUCCESS = "success"
    FAILURE = "failure"


@dataclass(frozen=True)
class SkillResult:
    """What a skill reports: status, a failure cause (code from the skill's cause enum, and a message), and
    numbers worth recording."""

    status: SkillStatus
    cause: str | None = None
    detail: dict[str, float] = field(default_factory=dict)
    code: str | None = None
    """Value of the failing skill's failure-cause enum member."""

    @property
    def ok(self) -> bool:
        """True on success."""
        return self.status is SkillStatus.SUCCESS


def success(**detail: float) -> SkillResult:
    """A successful result."""
    return SkillResult(SkillStatus.SUCCESS, None, detail)


def failure(code: Enum, cause: str, **detail: float) -> SkillResult:
    """A failed result with its cause code and message."""
    return SkillResult(SkillStatus.FAILURE, cause, detail, code=str(code.value))


def wrap_failure(code: Enum, inner: SkillResult, **detail: float) -> SkillResult:
    """A failure of a composite skill caused by a sub-skill's failure (keeps the sub-skill's message)."""
    return SkillResult(SkillStatus.FAILURE, inner.cause, {**inner.detail, **detail},
                       code=f"{code.value}/{inner.code}" if inner.code else str(code.value))


SkillGen = Generator[None, None, SkillResult]


@dataclass
class Localized:
    """A measured part pose: footprint centre, top height, yaw (degrees, modulo the part's symmetry)."""

    x_m: float
    y_m: float
    top_z_m: float
    yaw_deg: float
    t_s: float = 0.0
    """Simulated time of the measurement."""


@dataclass
class BelievedPose:
    """Where the robot believes a part is: footprint centre, bottom height, yaw (degrees)."""

    x_m: float
    y_m: float
    z_m: float
    yaw_deg: float


@dataclass
class Belief:
    """What the robot believes about the cell: the Observation, then only what its own skills sensed or did."""

    poses: dict[str, BelievedPose] = field(default_factory=dict)
    """Instance id -> believed pose (from the Observation; updated by localize, release and insert)."""
    localized: dict[str, Localized] = field(default_factory=dict)
    """Poses measured by localize in this trial (dropped once the part is picked)."""
    held: str | None = None
    held_offset_deg: float = 90.0
    """Held part's yaw minus the TCP's yaw (a part held at scene start sits at 90 degrees: pads on its flats)."""
    insert_yaw_deg: dict[str, float] = field(default_factory=dict)
    """Per female: the yaw the held part must have to go in (set by align; default 0, the nominal pose)."""
    last_disturbance_s: float = -1.0
    """Simulated time the robot last put a part down (release, insert): poses measured before may be stale."""

    @classmethod
    def from_observation(cls, observation: Observation, held: str | None) -> Belief:
        """The initial belief: every non-gripper instance at its perceived pose, ``held`` in the fingers."""
        poses = {i.id: BelievedPose(i.pose.x_m, i.pose.y_m, i.pose.z_m, i.pose.yaw_deg)
                 for i in observation.instances if i.category is not Category.GRIPPER}
        return cls(poses=poses, held=held)


class HandOff(str, Enum):
    """Where hybrid insertion hands the male to the policy (spiral-only has no hand-off)."""

    DROP = "drop"
    """At the spiral's depth drop, the male pressed into the edge of the opening under the spiral's push."""
    LIFTED = "lifted"
    """As the insertion environment starts its episodes: from the depth drop, lifted to the environment's gap
    above the sensed contact plane, settled and tared."""
    CONFIRMED = "confirmed"
    """After spiral-only's capture confirmation: the male has kept sinking under the push to the confirmation
    depth, i.e. it is in the opening (the paper's "once the peg is captured")."""


@dataclass
class Skills:
    """The skill library bound to one robot interface and belief (methods run the registered skills)."""

    robot: RobotInterface
    belief: Belief
    insertion_actor: InsertionActor | None = None
    """The insertion policy insert hands over to at capture (hybrid insertion); None: spiral-only."""
    hand_off: HandOff = HandOff.DROP
    """With an insertion actor: where insert hands over to it."""

    # ------------------------------------------------------------------ perceived geometry
    def part(self, part_id: str) -> PerceivedPart:
        """The perceived geometry of an Observation instance (``KeyError`` naming it otherwise)."""
        try:
            return self.robot.perceived[part_id]
        except KeyError:
            raise KeyError(f"the observation has no part instance {part_id!r}") from None

    def others(self, exclude: str) -> list[tuple[float, float, PerceivedPart]]:
        """Believed (x, y, part) of every instance except ``exclude`` and the held part."""
        return [(b.x_m, b.y_m, self.robot.perceived[pid]) for pid, b in self.belief.poses.items()
                if pid != exclude and pid != self.belief.held and pid in self.robot.perceived]

    # ------------------------------------------------------------------ skills by name (tests, benchmarks)
    def localize(self, part_id: str) -> SkillGen:
        """Run the registered localize skill."""
        return self.run(PlanStep(id="localize", action=ActionName.LOCALIZE, target=part_id))

    def pick(self, part_id: str) -> SkillGen:
        """Run the registered pick skill."""
        return self.run(PlanStep(id="pick", action=ActionName.PICK, target=part_id))

    def insert(self, male_id: str, female_id: str) -> SkillGen:
        """Run the registered insert skill."""
        return self.run(PlanStep(id="insert", action=ActionName.INSERT, target=male_id, params={"into": female_id}))

    def release(self, part_id: str) -> SkillGen:
        """Run the registered release skill."""
        return self.run(PlanStep(id="release", action=ActionName.RELEASE, target=part_id))

    def remove(self, target_id: str, blocker_id: str) -> SkillGen:
        """Run the registered remove skill."""
        return self.run(PlanStep(id="remove", action=ActionName.REMOVE, target=target_id,
                                 params={"blocker": blocker_id}))

    def align(self, female_id: str) -> SkillGen:
        """Run the registered align skill."""
        return self.run(PlanStep(id="align", action=ActionName.ALIGN, target=female_id))

    def recover(self) -> SkillGen:
        """Run the recovery skill."""
        return RECOVERY.run(self)

    def run(self, step: PlanStep) -> SkillGen:
        """The registered skill of a plan step's action, on this context."""
        return skill_spec(step.action).run(self, step)

    # ------------------------------------------------------------------ shared motion layer
    def current_yaw(self) -> float:
        """TCP yaw (rad), from forward kinematics."""
        return self.robot.tcp_yaw()

    def grasp_ok(self) -> bool:
        """gOBJ stays set while the fingers hold; a brief transient while moving is tolerated by the stall test."""
        return self.robot.finger_opening_m() > 0.002 and self.robot.gripper_closing()

    def move(self, pos: np.ndarray | tuple[float, ...], yaw: float, speed: float | None = None,
             guard: bool = True, around_base: bool = False) -> Generator[None, None, str | None]:
        """Move with the drop guard armed while holding (``around_base``: along an arc about the arm's base axis,
        for travel between far poses); returns a failure cause or None."""
        holding = self.belief.held is not None and guard
        gen = self.robot.move(np.asarray(pos, dtype=float), yaw, speed_m_s=speed, around_base=around_base)
        try:
            while True:
                next(gen)
                if holding and not self.grasp_ok():
                    gen.close()
                    self.lost_held_part()
                    return f"drop guard: lost {self.belief.held} (gOBJ cleared)"
                yield
        except StopIteration as stop:
            ok = stop.value
        if not ok:
            return self.robot.overload or "motion interrupted"
        return None

    def lost_held_part(self) -> None:
        """The held part left the fingers: believe it fell on the table below where the TCP is now (the
        gripper state itself is reset by recovery, which reads gOBJ)."""
        held = self.belief.held
        if held is None:
            return
        tcp = self.robot.tcp_pos()
        yaw = math.degrees(self.current_yaw()) + self.belief.held_offset_deg
        self.belief.poses[held] = BelievedPose(float(tcp[0]), float(tcp[1]), 0.0, yaw)
        self.belief.localized.pop(held, None)

    def transit(self, target: np.ndarray, yaw: float) -> Generator[None, None, str | None]:
        """Lift to the safe plane, travel, descend: the safe motion layer between two poses. The travel is an arc
        about the arm's base axis, so it never passes close to that axis (the shoulder singularity)."""
        here = self.robot.tcp_pos()
        safe = max(SAFE_Z_M, float(target[2]))
        if here[2] < safe - 0.005:
            cause = yield from self.move((here[0], here[1], safe), self.current_yaw())
            if cause:
                return cause
        cause = yield from self.move((target[0], target[1], safe), yaw, around_base=True)
        if cause:
            return cause
        if safe > target[2] + 0.001:
            cause = yield from self.move(target, yaw)
        return cause

    @staticmethod
    def opening_around(part: PerceivedPart) -> float:
        """Finger opening just clear of a part: its grasp width plus the pre-grasp margin, within the stroke."""
        return min(part.geometry.grasp_width_m + PREGRASP_MARGIN_M, 2 * FINGER_HALF_STROKE_M)

    def let_go(self, held: PerceivedPart) -> float:
        """Open the fingers just clear of the held part, as before the grasp: opened fully (85 mm), they would
        sweep over the neighbours of a part set down low (a gear at the foot of its shaft) and knock them over.
        Returns the commanded opening."""
        opening = self.opening_around(held)
        self.robot.grip(close=False, opening_m=opening)
        return opening

    def fingers_opened(self, opening_m: float) -> bool:
        """Sensed let-go check: gOBJ cleared and the finger position register reached the commanded opening."""
        return (not self.robot.object_detected()
                and self.robot.finger_opening_m() >= opening_m - OPENED_TOLERANCE_M)


def motion_code(cause: str, motion: Enum, dropped: Enum | None = None) -> Enum:
    """The cause code of a motion-layer failure message: a drop-guard trip or any other interruption."""
    return dropped if dropped is not None and cause.startswith("drop guard") else motion


# ---------------------------------------------------------------------------------------------- registry
SkillFn = Callable[[Skills, PlanStep], SkillGen]


@dataclass(frozen=True)
class SkillSpec:
    """A registered skill: the action it executes, its simulated-time budget per attempt, its failure causes."""

    action: ActionName
    timeout_s: float
    causes: type[Enum]
    run: SkillFn
    summary: str = ""


@dataclass(frozen=True)
class RecoverySpec:
    """The recovery behaviour (not a plan action): its simulated-time budget and failure causes."""

    timeout_s: float
    causes: type[Enum]
    run: Callable[[Skills], SkillGen]


REGISTRY: dict[ActionName, SkillSpec] = {}
"""ActionName -> registered skill (filled by importing :mod:`pegboard.execution.skills`)."""
_RECOVERY: list[RecoverySpec] = []


def register(action: ActionName, *, timeout_s: float, causes: type[Enum]) -> Callable[[SkillFn], SkillFn]:
    """Decorator registering a skill function for ``action``."""

    def deco(fn: SkillFn) -> SkillFn:
        if action in REGISTRY:
            raise ValueError(f"a skill for {action.value} is already registered ({REGISTRY[action].run.__name__})")
        if not (issubclass(causes, str) and issubclass(causes, Enum)):
            raise TypeError(f"skill {fn.__name__}: the failure-cause enum must be a (str, Enum)")
        REGISTRY[action] = SkillSpec(action, timeout_s, causes, fn, (fn.__doc__ or "").strip().split("\n")[0])
        return fn

    return deco


def register_recovery(*, timeout_s: float, causes: type[Enum]) -> Callable[[Callable[[Skills], SkillGen]],
                                                                              Callable[[Skills], SkillGen]]:
    """Decorator registering the recovery behaviour."""

    def deco(fn: Callable[[Skills], SkillGen]) -> Callable[[Skills], SkillGen]:
        _RECOVERY[:] = [RecoverySpec(timeout_s, causes, fn)]
        return fn

    return deco


def skill_spec(action: ActionName) -> SkillSpec:
    """The registered skill of an action (``KeyError`` naming it otherwise)."""
    try:
        return REGISTRY[action]
    except KeyError:
        raise KeyError(f"no skill registered for action {action.value}") from None


class _Recovery:
    """Late-bound access to the registered recovery spec."""

    @property
    def spec(self) -> RecoverySpec:
        if not _RECOVERY:
            raise KeyError("no recovery behaviour registered")
        return _RECOVERY[0]

    def run(self, skills: Skills) -> SkillGen:
        return self.spec.run(skills)


RECOVERY = _Recovery()
"""The registered recovery behaviour."""

